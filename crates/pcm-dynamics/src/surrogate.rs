//! surrogate (in progress).
