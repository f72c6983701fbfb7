//! babble (in progress).
