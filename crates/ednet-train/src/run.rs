//! The training loop: epochs of steps, validation with the evaluation metrics, JSONL
//! metrics, the loss / EPE plot, checkpoints, and exact resumption.
//!
//! Run directory layout:
//! - `config.toml`: the resolved configuration (absolute dataset paths);
//! - `metrics.jsonl`: `{"step", "epoch", "loss", "lr"}` per step and
//!   `{"epoch", "epe", "bad1", "bad3", "d1_all", "pixels"}` per validation;
//! - `curves.svg`: training loss and validation EPE, redrawn after every epoch;
//! - `checkpoints/latest`, `checkpoints/best`, `checkpoints/epoch-NNNN`: see
//!   [`crate::checkpoint`].

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use ednet_data::error::write_file_atomically;
use ednet_data::loader::{BatchLoader, LoaderConfig};
use ednet_data::sample::StereoSample;
use ednet_eval::evaluate::{ModelEvalOptions, evaluate_model};
use ednet_eval::metrics::Metrics;
use ednet_model::EdNet;
use ednet_model::backend::training_devices;
use ednet_model::weights::load_weights;

use crate::checkpoint::{self, BestRecord, CheckpointContents, TrainingState};
use crate::config::TrainConfig;
use crate::plot::{curves_from_metrics, curves_svg};
use crate::progress::{Progress, ProgressMode, StepReport};
use crate::step::{StepError, adam_with_decay, train_step_parallel};

/// The name of the checkpoint that `--resume` continues from.
pub const LATEST: &str = "latest";
/// The name of the checkpoint with the best validation metric.
pub const BEST: &str = "best";

/// Appends JSON lines to `metrics.jsonl`, counting them.
struct MetricsLog {
    path: PathBuf,
    file: std::fs::File,
    lines: usize,
}

impl MetricsLog {
    /// Opens the log of a new run; refuses to append to the log of another run.
    fn create(path: &Path) -> Result<Self> {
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
    fn truncated(path: &Path, lines: usize) -> Result<Self> {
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

    fn write(&mut self, value: serde_json::Value) -> Result<()> {
        writeln!(self.file, "{value}")
            .and_then(|()| self.file.flush())
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.lines += 1;
        Ok(())
    }
}

/// Pooled metrics of `model` (in eval mode) on `samples`, full images padded to 64: the
/// evaluation of `ednet-eval`.
pub fn validate(
    model: &EdNet,
    samples: &[StereoSample],
    max_disp: f32,
    device: &Device,
) -> Result<Metrics> {
    let options = ModelEvalOptions {
        max_disp,
        visualize: None,
    };
    let report = evaluate_model(
        &model.valid(),
        samples,
        &device.clone().inner(),
        &options,
        |_| {},
    )?;
    Ok(report.pooled)
}

fn validation_record(epoch: usize, m: &Metrics) -> serde_json::Value {
    serde_json::json!({
        "epoch": epoch, "epe": m.epe, "bad1": m.bad1, "bad3": m.bad3, "d1_all": m.d1_all, "pixels": m.pixels,
    })
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// All `train.epochs` epochs are done.
    Finished,
    /// `train.max_steps` was reached; `--resume` continues.
    StepLimit,
    /// The stop flag was raised (Ctrl-C); `--resume` continues.
    Interrupted,
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Validation before the first step (when `validation.at_start` on a new run).
    pub initial: Option<Metrics>,
    /// The last validation of this invocation.
    pub last: Option<Metrics>,
    /// Steps taken by the run so far, resumed parts included.
    pub steps: usize,
    /// Best validation so far.
    pub best: Option<BestRecord>,
    /// Why the run stopped.
    pub ending: Ending,
    /// The run directory.
    pub run_dir: PathBuf,
}

/// How to start a run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Progress display.
    pub progress: ProgressMode,
    /// Weights to start from (ours or a PyTorch state dict); the optimiser starts fresh.
    pub init: Option<PathBuf>,
    /// Continue the run in the run directory from its latest checkpoint.
    pub resume: bool,
    /// Raised (by a Ctrl-C handler) to stop after the current step with a checkpoint.
    pub stop: Arc<AtomicBool>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            progress: ProgressMode::Quiet,
            init: None,
            resume: false,
            stop: Arc::new(AtomicBool::new(false)),
        }
    }
}

/// The configuration of the run in `run_dir` (its `config.toml`) with `overrides` applied,
/// for `--resume`.
pub fn resume_config(run_dir: &Path, overrides: &[String]) -> Result<TrainConfig> {
    let path = run_dir.join("config.toml");
    if !path.is_file() {
        bail!(
            "{}: not a run directory (no config.toml)",
            run_dir.display()
        );
    }
    Ok(TrainConfig::load(&path, overrides)?)
}

/// Everything a run writes to.
struct RunFiles {
    run_dir: PathBuf,
    checkpoints: PathBuf,
    config_toml: String,
    log: MetricsLog,
}

impl RunFiles {
    /// Saves `latest` with the log position.
    fn save_latest(
        &self,
        model: &EdNet,
        optimizer: &ModuleOptimizer,
        state: &mut TrainingState,
    ) -> Result<()> {
        state.metrics_lines = self.log.lines;
        checkpoint::write(
            &self.checkpoints,
            LATEST,
            &CheckpointContents {
                model,
                optimizer: Some(optimizer),
                state,
                config_toml: &self.config_toml,
            },
        )?;
        Ok(())
    }

    fn redraw_plot(&self) -> Result<()> {
        let text = std::fs::read_to_string(&self.log.path).context("reading metrics.jsonl")?;
        let (losses, epes) = curves_from_metrics(&text);
        write_file_atomically(
            &self.run_dir.join("curves.svg"),
            curves_svg(&losses, &epes).as_bytes(),
        )?;
        Ok(())
    }
}

/// The value of the best-checkpoint metric in `m`, if it has one.
fn best_value(config: &TrainConfig, m: &Metrics) -> Option<f64> {
    match config.checkpoint.best_metric {
        crate::config::BestMetric::Epe => m.epe,
        crate::config::BestMetric::D1All => m.d1_all,
    }
}

/// Trains according to `config`, writing into `run_dir` (see the module docs). With
/// `options.resume`, continues the run there from `checkpoints/latest` exactly where it
/// stopped: same weights, optimiser moments, schedule position and batch order.
pub fn train(config: &TrainConfig, run_dir: &Path, options: &RunOptions) -> Result<RunSummary> {
    let t = &config.train;
    let checkpoints = run_dir.join("checkpoints");
    let devices = training_devices(t.backend, t.devices)?;
    let device = devices[0].clone();
    let max_disp = config.model.max_disp as f32;
    let mut model = EdNet::new_seeded(&config.model, &device, t.seed);
    let o = &config.optimizer;
    let mut optimizer = adam_with_decay(o.beta1, o.beta2, o.weight_decay);

    std::fs::create_dir_all(run_dir).with_context(|| format!("{}", run_dir.display()))?;
    let metrics_path = run_dir.join("metrics.jsonl");
    let (mut state, log) = if options.resume {
        if options.init.is_some() {
            bail!("--init and --resume exclude each other: a resumed run has its own weights");
        }
        let dir = checkpoint::find(&checkpoints, LATEST).with_context(|| {
            format!(
                "{}: no complete checkpoint to resume from",
                checkpoints.display()
            )
        })?;
        let state = checkpoint::read_state(&dir)?;
        if state.seed != t.seed {
            bail!(
                "{}: the checkpoint was trained with train.seed = {}, the config says {}",
                dir.display(),
                state.seed,
                t.seed
            );
        }
        model = checkpoint::read_model(&dir, model)?;
        optimizer = checkpoint::read_optimizer(&dir, optimizer)?;
        let log = MetricsLog::truncated(&metrics_path, state.metrics_lines)?;
        (state, log)
    } else {
        if checkpoint::find(&checkpoints, LATEST).is_some() {
            bail!(
                "{} already holds checkpoints: continue with --resume {}, or choose another --out",
                run_dir.display(),
                run_dir.display()
            );
        }
        if let Some(init) = &options.init {
            model = load_weights(model, init)
                .with_context(|| format!("--init {}", init.display()))?
                .with_stable_param_ids();
        }
        (
            TrainingState::start(t.seed),
            MetricsLog::create(&metrics_path)?,
        )
    };

    // Record the configuration with absolute dataset paths, so that `--resume` finds the
    // data from any working directory.
    let mut recorded = config.clone();
    let cwd = std::env::current_dir().context("the working directory")?;
    recorded.dataset = recorded.dataset.resolved_against(&cwd);
    let config_toml = recorded.to_toml();
    write_file_atomically(&run_dir.join("config.toml"), config_toml.as_bytes())?;
    let mut files = RunFiles {
        run_dir: run_dir.to_path_buf(),
        checkpoints,
        config_toml,
        log,
    };

    let train_samples = config.dataset.index(t.split)?;
    let mut val_samples = config.dataset.index(config.validation.split)?;
    if config.validation.max_images > 0 {
        val_samples.truncate(config.validation.max_images);
    }
    let loader = BatchLoader::new(
        train_samples,
        LoaderConfig {
            batch_size: t.batch_size,
            crop: Some((t.crop[0], t.crop[1])),
            shuffle: true,
            drop_last: true,
            workers: t.workers,
            prefetch: 4,
            seed: t.seed,
        },
    )?;
    let per_epoch = loader.batches_per_epoch();
    if per_epoch == 0 {
        bail!(
            "the training split has fewer pairs than train.batch_size = {}",
            t.batch_size
        );
    }

    let initial = if config.validation.at_start && !options.resume {
        let m = validate(&model, &val_samples, max_disp, &device)?;
        files.log.write(validation_record(0, &m))?;
        Some(m)
    } else {
        None
    };
    let progress = Progress::new(
        options.progress,
        t.epochs,
        per_epoch * t.epochs,
        state.step,
        t.batch_size,
    );
    let mut last = initial;
    let mut ending = Ending::Finished;
    let (start_epoch, start_batch) = state.next_position();
    'epochs: for epoch in start_epoch..=t.epochs {
        let lr = config.schedule.lr(epoch - 1);
        let first = if epoch == start_epoch { start_batch } else { 0 };
        for batch in loader.epoch(epoch as u64, first) {
            if options.stop.load(Ordering::SeqCst) {
                ending = Ending::Interrupted;
                break 'epochs;
            }
            if t.max_steps > 0 && state.step >= t.max_steps {
                ending = Ending::StepLimit;
                break 'epochs;
            }
            let batch = batch?;
            let (next, loss) = train_step_parallel(
                model,
                &mut optimizer,
                &batch,
                t.loss_weights,
                max_disp,
                lr,
                &devices,
            );
            model = next;
            let loss = match loss {
                Ok(loss) => loss,
                Err(e @ StepError::NonFiniteLoss { .. }) => {
                    // The parameters were left as they were after the last good step.
                    files.save_latest(&model, &optimizer, &mut state)?;
                    progress.finish();
                    bail!(
                        "step {} (epoch {epoch}): {e}; checkpoints/latest holds the state after \
                         step {}",
                        state.step + 1,
                        state.step
                    );
                }
                Err(e) => return Err(e).context(format!("step {}", state.step + 1)),
            };
            state.step += 1;
            state.epoch = epoch;
            state.batches_done = batch.index + 1;
            state.epoch_complete = false;
            state.lr = lr;
            files.log.write(serde_json::json!({
                "step": state.step, "epoch": epoch, "loss": loss, "lr": lr,
            }))?;
            progress.step(&StepReport {
                epoch,
                step: state.step,
                loss,
                lr,
            });
            let every = config.checkpoint.every_steps;
            if every > 0 && state.step.is_multiple_of(every) && state.batches_done < per_epoch {
                files.save_latest(&model, &optimizer, &mut state)?;
            }
        }

        // End of the epoch: validation, `best`, `latest`, the epoch checkpoint, the plot.
        state.epoch = epoch;
        state.batches_done = per_epoch;
        state.epoch_complete = true;
        let every = config.validation.every_epochs;
        let mut improved = false;
        if every > 0 && (epoch.is_multiple_of(every) || epoch == t.epochs) {
            let m = validate(&model, &val_samples, max_disp, &device)?;
            files.log.write(validation_record(epoch, &m))?;
            progress.println(&format!(
                "epoch {epoch}: validation EPE {:.3}, D1-all {:.2} %",
                m.epe.unwrap_or(f64::NAN),
                m.d1_all.unwrap_or(f64::NAN)
            ));
            if let Some(value) = best_value(config, &m)
                && state.best.as_ref().is_none_or(|b| value < b.value)
            {
                state.best = Some(BestRecord {
                    metric: config.checkpoint.best_metric.key().into(),
                    value,
                    epoch,
                });
                improved = true;
            }
            last = Some(m);
        }
        files.save_latest(&model, &optimizer, &mut state)?;
        if improved {
            checkpoint::copy(&files.checkpoints, LATEST, BEST)?;
        }
        if config.checkpoint.keep_last > 0 {
            checkpoint::copy(&files.checkpoints, LATEST, &checkpoint::epoch_name(epoch))?;
            checkpoint::prune_epochs(&files.checkpoints, config.checkpoint.keep_last)?;
        }
        files.redraw_plot()?;
    }
    if ending != Ending::Finished {
        files.save_latest(&model, &optimizer, &mut state)?;
    }
    progress.finish();
    Ok(RunSummary {
        initial,
        last,
        steps: state.step,
        best: state.best,
        ending,
        run_dir: run_dir.to_path_buf(),
    })
}
