//! `ednet-train`: training EDNet.
//!
//! - [`config`]: the TOML configuration with the paper's defaults.
//! - [`loss`]: the multi-scale smooth-L1 loss of the paper.
//! - [`photometric`]: the self-supervised photometric loss, for pairs without ground truth.
//! - [`schedule`]: the AANet multi-step learning-rate schedule and the constant schedule.
//! - [`optim`]: Adam (fused on burn-flex) and its constructors.
//! - [`step`]: one optimisation step (forward, loss, backward, Adam), refusing non-finite losses.
//! - [`run`]: the training loop ([`run::Run`]), validation, metrics and resumption.
//! - [`run_dir`]: the run directory's layout and its metrics log.
//! - [`checkpoint`]: atomic checkpoint directories.
//! - [`progress`], [`plot`]: progress display and the loss / EPE curves.

pub mod checkpoint;
pub mod config;
pub mod loss;
pub mod optim;
pub mod photometric;
pub mod plot;
pub mod progress;
pub mod run;
pub mod run_dir;
pub mod schedule;
pub mod step;
