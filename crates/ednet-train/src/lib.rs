//! `ednet-train`: training EDNet.
//!
//! - [`loss`]: the multi-scale smooth-L1 loss of the paper.
//! - [`schedule`]: the AANet multi-step learning-rate schedule and the constant schedule.

pub mod loss;
pub mod schedule;
