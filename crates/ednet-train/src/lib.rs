//! `ednet-train`: training EDNet.
//!
//! - [`loss`]: the multi-scale smooth-L1 loss of the paper.
//! - [`schedule`]: the AANet multi-step learning-rate schedule and the constant schedule.
//! - [`step`]: one optimisation step (forward, loss, backward, Adam), refusing non-finite losses.

pub mod config;
pub mod loss;
pub mod run;
pub mod schedule;
pub mod step;
