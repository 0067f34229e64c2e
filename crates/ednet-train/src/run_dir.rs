//! The layout of a run directory, and its append-only metrics log.
//!
//! - `config.toml`: the resolved configuration (absolute dataset paths);
//! - `metrics.jsonl`: `{"step", "epoch", "loss", "lr"}` per step and
//!   `{"epoch", "epe", "bad1", "bad3", "d1_all", "pixels"}` per validation;
//! - `curves.svg`: training loss and validation EPE, redrawn after every epoch;
//! - `checkpoints/latest`, `checkpoints/best`, `checkpoints/epoch-NNNN`: see
//!   [`crate::checkpoint`].

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ednet_data::fs::write_file_atomically;

use crate::plot::{curves_from_metrics, curves_svg};

/// The checkpoint that `--resume` continues from.
pub const LATEST: &str = "latest";
/// The checkpoint with the best validation metric.
pub const BEST: &str = "best";

/// The paths of a run directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory `root` (nothing is created).
    pub fn new(root: &Path) -> Self {
        RunDir {
            root: root.to_path_buf(),
        }
    }

    /// The directory itself.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `config.toml`: the resolved configuration.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// `metrics.jsonl`.
    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }

    /// `curves.svg`.
    pub fn curves(&self) -> PathBuf {
        self.root.join("curves.svg")
    }

    /// `checkpoints/`, the root of the named checkpoints.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// Redraws `curves.svg` from `metrics.jsonl`.
    pub fn redraw_curves(&self) -> Result<()> {
        let text = std::fs::read_to_string(self.metrics())
            .with_context(|| format!("reading {}", self.metrics().display()))?;
        let (losses, epes) = curves_from_metrics(&text);
        write_file_atomically(&self.curves(), curves_svg(&losses, &epes).as_bytes())?;
        Ok(())
    }
}

/// Appends JSON lines to `metrics.jsonl`, counting them.
pub struct MetricsLog {
    path: PathBuf,
    file: std::fs::File,
    lines: usize,
}

impl MetricsLog {
    /// Opens the log of a new run; refuses to append to the log of another run.
    pub fn create(path: &Path) -> Result<Self> {
        if std::fs::metadata(path).is_ok_and(|m| m.len() > 0) {
            bail!(
                "{} already holds a run's metrics: continue it with --resume {}, or choose \
                 another --out",
                path.display(),
                path.parent().unwrap_or(Path::new(".")).display()
            );
        }
        Self::open(path, 0)
    }

    /// Opens the log of a resumed run, keeping only its first `lines` lines (those written
    /// up to the checkpoint it resumes from).
    pub fn truncated(path: &Path, lines: usize) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let kept: String = text.lines().take(lines).map(|l| format!("{l}\n")).collect();
        if kept.lines().count() < lines {
            bail!(
                "{}: has {} lines, the checkpoint expects at least {lines}",
                path.display(),
                kept.lines().count()
            );
        }
        write_file_atomically(path, kept.as_bytes())?;
        Self::open(path, lines)
    }

    fn open(path: &Path, lines: usize) -> Result<Self> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("{}", path.display()))?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            file,
            lines,
        })
    }

    /// Lines written so far (those of earlier invocations included).
    pub fn lines(&self) -> usize {
        self.lines
    }

    /// Appends one line and flushes it.
    pub fn write(&mut self, value: serde_json::Value) -> Result<()> {
        writeln!(self.file, "{value}")
            .and_then(|()| self.file.flush())
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.lines += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_log_keeps_the_checkpoints_lines_and_a_new_one_refuses_an_old_log() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        let mut log = MetricsLog::create(&run.metrics()).unwrap();
        for step in 1..=3 {
            log.write(serde_json::json!({ "step": step })).unwrap();
        }
        assert_eq!(log.lines(), 3);
        drop(log);
        let err = MetricsLog::create(&run.metrics())
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("--resume"), "{err}");
        let mut log = MetricsLog::truncated(&run.metrics(), 2).unwrap();
        log.write(serde_json::json!({ "step": 3 })).unwrap();
        let text = std::fs::read_to_string(run.metrics()).unwrap();
        assert_eq!(text, "{\"step\":1}\n{\"step\":2}\n{\"step\":3}\n");
        assert!(MetricsLog::truncated(&run.metrics(), 9).is_err());
    }
}
