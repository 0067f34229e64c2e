//! The model crate's integration tests, one binary: it links the whole Burn stack once, and
//! the slow tests of different files run beside each other. `seeding.rs` is a binary of its
//! own (the backend's random generator is global).

mod common;

mod batch_consistency;
mod blocks;
mod forward;
mod parameters;
mod pytorch_reference;
mod weights;
