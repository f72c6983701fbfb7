//! twin (in progress).
