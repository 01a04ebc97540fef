//! Integration tests that start the real binaries; see `tests/`.
