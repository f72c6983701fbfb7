//! ik (in progress).
