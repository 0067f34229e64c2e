//! Learning-rate schedules, stepped per epoch.

use serde::{Deserialize, Serialize};

/// A learning-rate schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Schedule {
    /// AANet's multi-step schedule: the rate is multiplied by `gamma` at each milestone
    /// epoch (0-based: epoch `m` is the first epoch at the lower rate).
    MultiStep {
        /// Rate of the first epoch.
        base_lr: f64,
        /// Epochs at which the rate drops, increasing.
        milestones: Vec<usize>,
        /// Factor applied at each milestone.
        gamma: f64,
    },
    /// A constant rate (KITTI fine-tuning).
    Constant {
        /// The rate.
        lr: f64,
    },
}

impl Schedule {
    /// The Scene Flow recipe: 1e-3, halved at epochs 20, 30, 40, 50 and 60.
    pub fn sceneflow() -> Self {
        Schedule::MultiStep {
            base_lr: 1e-3,
            milestones: vec![20, 30, 40, 50, 60],
            gamma: 0.5,
        }
    }

    /// The KITTI fine-tuning recipe: constant 1e-4.
    pub fn kitti() -> Self {
        Schedule::Constant { lr: 1e-4 }
    }

    /// The rate for (0-based) `epoch`.
    pub fn lr(&self, epoch: usize) -> f64 {
        match self {
            Schedule::MultiStep {
                base_lr,
                milestones,
                gamma,
            } => {
                let drops = milestones.iter().filter(|&&m| m <= epoch).count();
                base_lr * gamma.powi(drops as i32)
            }
            Schedule::Constant { lr } => *lr,
        }
    }

    /// Checks the schedule, naming the offending key.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Schedule::MultiStep {
                base_lr,
                milestones,
                gamma,
            } => {
                if !(base_lr.is_finite() && *base_lr > 0.0) {
                    return Err(format!("schedule.base_lr = {base_lr} must be positive"));
                }
                if !(gamma.is_finite() && *gamma > 0.0) {
                    return Err(format!("schedule.gamma = {gamma} must be positive"));
                }
                if milestones.windows(2).any(|w| w[0] >= w[1]) {
                    return Err(format!(
                        "schedule.milestones = {milestones:?} must be strictly increasing"
                    ));
                }
                Ok(())
            }
            Schedule::Constant { lr } if !(lr.is_finite() && *lr > 0.0) => {
                Err(format!("schedule.lr = {lr} must be positive"))
            }
            Schedule::Constant { .. } => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sceneflow_rate_at_every_epoch() {
        let s = Schedule::sceneflow();
        for epoch in 0..70 {
            let expected = match epoch {
                0..=19 => 1e-3,
                20..=29 => 5e-4,
                30..=39 => 2.5e-4,
                40..=49 => 1.25e-4,
                50..=59 => 6.25e-5,
                _ => 3.125e-5,
            };
            assert!(
                (s.lr(epoch) - expected).abs() < 1e-15,
                "epoch {epoch}: {}",
                s.lr(epoch)
            );
        }
    }

    #[test]
    fn constant_and_validation() {
        assert_eq!(Schedule::kitti().lr(0), 1e-4);
        assert_eq!(Schedule::kitti().lr(999), 1e-4);
        let bad = Schedule::MultiStep {
            base_lr: 1e-3,
            milestones: vec![30, 20],
            gamma: 0.5,
        };
        assert!(bad.validate().unwrap_err().contains("schedule.milestones"));
        assert!(
            Schedule::Constant { lr: 0.0 }
                .validate()
                .unwrap_err()
                .contains("schedule.lr")
        );
        assert!(Schedule::sceneflow().validate().is_ok());
    }
}
