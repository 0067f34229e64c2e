//! `ednet-train`: training EDNet.
//!
//! - [`config`]: the TOML configuration with the paper's defaults.
//! - [`loss`]: the multi-scale smooth-L1 loss of the paper.
//! - [`schedule`]: the AANet multi-step learning-rate schedule and the constant schedule.
//! - [`step`]: one optimisation step (forward, loss, backward, Adam), refusing non-finite losses.
//! - [`run`]: the training loop, validation, metrics and resumption.
//! - [`checkpoint`]: atomic checkpoint directories.
//! - [`progress`], [`plot`]: progress display and the loss / EPE curves.

pub mod checkpoint;
pub mod config;
pub mod loss;
pub mod optim;
pub mod plot;
pub mod progress;
pub mod run;
pub mod schedule;
pub mod step;
