//! Workspace integration tests live in `tests/`; this library holds what the binaries' own tests share:
//! [`hostile`], the hostile-input harness.

pub mod hostile;
