//! The training crate's integration tests (its GPU suite is `tests/gpu/`), one binary: it
//! links the whole Burn stack once, and the slow tests of different files run beside each
//! other (each mostly keeps one core busy on small inputs).

mod common;

mod ablation;
mod cli;
mod configs;
mod determinism;
mod overfit;
mod parallel;
mod photometric;
mod resume;
mod run;
mod run_files;
