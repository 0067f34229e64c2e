//! EDNet model crate.
pub mod backend;
