//! Progress reporting: an indicatif bar on terminals, periodic plain lines for logs, or
//! nothing.

use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProgressMode {
    /// A bar when stderr is a terminal, plain lines otherwise.
    Auto,
    /// An indicatif progress bar.
    Bar,
    /// One line every few steps (for log files and CI).
    Plain,
    /// Only the end-of-epoch validation lines.
    Quiet,
}

impl ProgressMode {
    /// Every mode.
    pub const ALL: [ProgressMode; 4] = [
        ProgressMode::Auto,
        ProgressMode::Bar,
        ProgressMode::Plain,
        ProgressMode::Quiet,
    ];
    /// The mode's name on command lines.
    pub fn name(self) -> &'static str {
        match self {
            ProgressMode::Auto => "auto",
            ProgressMode::Bar => "bar",
            ProgressMode::Plain => "plain",
            ProgressMode::Quiet => "quiet",
        }
    }
}

ednet_cli::value_enum!(ProgressMode);

impl std::str::FromStr for ProgressMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!("unknown progress mode {s:?}: expected auto, bar, plain or quiet")
            })
    }
}

/// One training step's numbers.
pub struct StepReport {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Step of the whole run (1-based).
    pub step: usize,
    /// The step's loss.
    pub loss: f64,
    /// Its learning rate.
    pub lr: f64,
}

/// The progress display of a run.
pub struct Progress {
    mode: ProgressMode,
    bar: ProgressBar,
    epochs: usize,
    total_steps: usize,
    pairs_per_step: usize,
    plain_every: usize,
    started: Instant,
    first_step: usize,
}

impl Progress {
    /// A display for a run of `total_steps` steps of `pairs_per_step` pairs over `epochs`
    /// epochs, `done_steps` of them already taken (a resumed run).
    pub fn new(
        mode: ProgressMode,
        epochs: usize,
        total_steps: usize,
        done_steps: usize,
        pairs_per_step: usize,
    ) -> Self {
        let mode = match mode {
            ProgressMode::Auto if std::io::IsTerminal::is_terminal(&std::io::stderr()) => {
                ProgressMode::Bar
            }
            ProgressMode::Auto => ProgressMode::Plain,
            m => m,
        };
        let bar = if mode == ProgressMode::Bar {
            let bar = ProgressBar::new(total_steps as u64);
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix} [{bar:30}] {pos}/{len} steps, {msg}, eta {eta}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar.set_position(done_steps as u64);
            bar.reset_eta();
            bar
        } else {
            ProgressBar::hidden()
        };
        Progress {
            mode,
            bar,
            epochs,
            total_steps,
            pairs_per_step,
            plain_every: 10,
            started: Instant::now(),
            first_step: done_steps,
        }
    }

    /// Pairs per second since this display started.
    fn pairs_per_second(&self, step: usize) -> f64 {
        let steps = step.saturating_sub(self.first_step) as f64;
        steps * self.pairs_per_step as f64 / self.started.elapsed().as_secs_f64().max(1e-9)
    }

    fn eta(&self, step: usize) -> String {
        let steps = step.saturating_sub(self.first_step);
        if steps == 0 {
            return "-".into();
        }
        let per_step = self.started.elapsed().as_secs_f64() / steps as f64;
        let left = (per_step * self.total_steps.saturating_sub(step) as f64) as u64;
        format!("{}h{:02}m{:02}s", left / 3600, left / 60 % 60, left % 60)
    }

    /// Records a finished step.
    pub fn step(&self, r: &StepReport) {
        let rate = self.pairs_per_second(r.step);
        match self.mode {
            ProgressMode::Bar => {
                self.bar
                    .set_prefix(format!("epoch {}/{}", r.epoch, self.epochs));
                self.bar.set_message(format!(
                    "loss {:.3}, lr {:.2e}, {rate:.2} pairs/s",
                    r.loss, r.lr
                ));
                self.bar.set_position(r.step as u64);
            }
            ProgressMode::Plain
                if r.step.is_multiple_of(self.plain_every) || r.step == self.total_steps =>
            {
                eprintln!(
                    "epoch {}/{} step {}/{} loss {:.4} lr {:.2e} {rate:.2} pairs/s eta {}",
                    r.epoch,
                    self.epochs,
                    r.step,
                    self.total_steps,
                    r.loss,
                    r.lr,
                    self.eta(r.step)
                );
            }
            _ => {}
        }
    }

    /// Prints a line above the bar (or on stderr).
    pub fn println(&self, line: &str) {
        if self.mode == ProgressMode::Bar {
            self.bar.println(line);
        } else {
            eprintln!("{line}");
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
