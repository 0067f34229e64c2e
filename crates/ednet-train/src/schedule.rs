//! Learning-rate schedules, stepped per epoch, with an optional linear warm-up over the first
//! steps (`warmup_steps`, default 0: the paper's recipe has none).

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
        /// Steps of linear warm-up (0: none).
        #[serde(default)]
        warmup_steps: usize,
    },
    /// A constant rate (KITTI fine-tuning).
    Constant {
        /// The rate.
        lr: f64,
        /// Steps of linear warm-up (0: none).
        #[serde(default)]
        warmup_steps: usize,
    },
}

impl Schedule {
    /// The Scene Flow recipe: 1e-3, halved at epochs 20, 30, 40, 50 and 60.
    pub fn sceneflow() -> Self {
        Schedule::MultiStep {
            base_lr: 1e-3,
            milestones: vec![20, 30, 40, 50, 60],
            gamma: 0.5,
            warmup_steps: 0,
        }
    }

    /// The KITTI fine-tuning recipe: constant 1e-4.
    pub fn kitti() -> Self {
        Schedule::Constant {
            lr: 1e-4,
            warmup_steps: 0,
        }
    }

    /// The rate for (0-based) `epoch`, warm-up aside.
    pub fn lr(&self, epoch: usize) -> f64 {
        match self {
            Schedule::MultiStep {
                base_lr,
                milestones,
                gamma,
                ..
            } => {
                let drops = milestones.iter().filter(|&&m| m <= epoch).count();
                base_lr * gamma.powi(drops as i32)
            }
            Schedule::Constant { lr, .. } => *lr,
        }
    }

    /// Steps of linear warm-up.
    pub fn warmup_steps(&self) -> usize {
        match self {
            Schedule::MultiStep { warmup_steps, .. } | Schedule::Constant { warmup_steps, .. } => {
                *warmup_steps
            }
        }
    }

    /// The rate of the step taken after `steps_done` steps, in (0-based) `epoch`: the
    /// epoch's rate, scaled during the warm-up so that it rises linearly from 0 — step `k`
    /// (1-based) of the first `W` uses `k / W` of it.
    pub fn lr_at(&self, epoch: usize, steps_done: usize) -> f64 {
        let warmup = self.warmup_steps();
        let scale = if steps_done < warmup {
            (steps_done + 1) as f64 / warmup as f64
        } else {
            1.0
        };
        self.lr(epoch) * scale
    }

    /// Checks the schedule, naming the offending key.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Schedule::MultiStep {
                base_lr,
                milestones,
                gamma,
                ..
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
            Schedule::Constant { lr, .. } if !(lr.is_finite() && *lr > 0.0) => {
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
    fn warmup_rises_linearly_then_follows_the_schedule() {
        let s = Schedule::MultiStep {
            base_lr: 1e-3,
            milestones: vec![1],
            gamma: 0.5,
            warmup_steps: 4,
        };
        let rates: Vec<f64> = (0..6).map(|k| s.lr_at(0, k)).collect();
        let expected = [0.25e-3, 0.5e-3, 0.75e-3, 1e-3, 1e-3, 1e-3];
        for (r, e) in rates.iter().zip(expected) {
            assert!((r - e).abs() < 1e-18, "{rates:?}");
        }
        // A warm-up longer than an epoch scales the next epoch's (lower) rate.
        assert!((s.lr_at(1, 2) - 0.5e-3 * 0.75).abs() < 1e-18);
        // Without warm-up, lr_at is lr at every step.
        let paper = Schedule::sceneflow();
        assert_eq!(paper.lr_at(0, 0), paper.lr(0));
        // The key is read from configs and defaults to 0.
        let parsed: Schedule =
            toml::from_str("kind = \"constant\"\nlr = 1e-4\nwarmup_steps = 10").unwrap();
        assert_eq!(parsed.warmup_steps(), 10);
        let parsed: Schedule = toml::from_str("kind = \"constant\"\nlr = 1e-4").unwrap();
        assert_eq!(parsed, Schedule::kitti());
        // `--set schedule.warmup_steps=N` on a config without [schedule] changes the default.
        let config = crate::config::TrainConfig::parse(
            "[dataset]\nkind = \"sceneflow\"\nroot = \"x\"\n",
            std::path::Path::new("minimal.toml"),
            std::path::Path::new("."),
            &["schedule.warmup_steps=7".to_string()],
        )
        .unwrap();
        let mut expected = Schedule::sceneflow();
        if let Schedule::MultiStep { warmup_steps, .. } = &mut expected {
            *warmup_steps = 7;
        }
        assert_eq!(config.schedule, expected);
        // Naming another kind starts from nothing but what is set.
        let config = crate::config::TrainConfig::parse(
            "[dataset]\nkind = \"sceneflow\"\nroot = \"x\"\n",
            std::path::Path::new("minimal.toml"),
            std::path::Path::new("."),
            &[
                "schedule.kind=\"constant\"".to_string(),
                "schedule.lr=1e-4".to_string(),
            ],
        )
        .unwrap();
        assert_eq!(config.schedule, Schedule::kitti());
    }

    #[test]
    fn constant_and_validation() {
        assert_eq!(Schedule::kitti().lr(0), 1e-4);
        assert_eq!(Schedule::kitti().lr(999), 1e-4);
        let bad = Schedule::MultiStep {
            base_lr: 1e-3,
            milestones: vec![30, 20],
            gamma: 0.5,
            warmup_steps: 0,
        };
        assert!(bad.validate().unwrap_err().contains("schedule.milestones"));
        assert!(
            Schedule::Constant {
                lr: 0.0,
                warmup_steps: 0
            }
            .validate()
            .unwrap_err()
            .contains("schedule.lr")
        );
        assert!(Schedule::sceneflow().validate().is_ok());
    }
}
