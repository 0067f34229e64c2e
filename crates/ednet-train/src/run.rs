//! The training loop: epochs of steps, validation with the evaluation metrics, JSONL
//! metrics, the loss / EPE plot, checkpoints, and exact resumption.
//!
//! A [`Run`] is opened (a new run, or a resumed one at its latest checkpoint), then runs
//! epoch after epoch; each epoch is its steps, then its end (validation, `best`, `latest`,
//! the epoch checkpoint, the plot). The run directory's layout is [`crate::run_dir`].

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use ednet_backend::device::{panic_message, training_devices};
use ednet_data::fs::write_file_atomically;
use ednet_data::loader::{BatchLoader, LoaderConfig};
use ednet_data::sample::StereoSample;
use ednet_eval::devkit::{Benchmark, benchmark_of};
use ednet_eval::evaluate::{ModelEvalOptions, evaluate_model};
use ednet_eval::metrics::Metrics;
use ednet_eval::report::EvalReport;
use ednet_model::EdNet;
use ednet_model::weights::load_weights;

use crate::checkpoint::{self, BestRecord, CheckpointContents, TrainingState};
use crate::config::{BestMetric, LossKind, TrainConfig};
use crate::optim::adam_with_decay;
use crate::progress::{Progress, ProgressMode, StepReport};
pub use crate::run_dir::{BEST, LATEST};
use crate::run_dir::{MetricsLog, RunDir};
use crate::step::{StepError, train_step_parallel, train_step_photometric};

/// The evaluation of `ednet-eval` of `model` (in eval mode) on `samples`, full images
/// padded to 64: pooled metrics, and the official values of `benchmark` when given.
pub fn validate(
    model: &EdNet,
    samples: &[StereoSample],
    max_disp: f32,
    benchmark: Option<Benchmark>,
    device: &Device,
) -> Result<EvalReport> {
    let options = ModelEvalOptions {
        max_disp,
        benchmark,
        visualize: None,
    };
    Ok(evaluate_model(
        &model.valid(),
        samples,
        &device.clone().inner(),
        &options,
        |_| {},
    )?)
}

/// The `metrics.jsonl` line of a validation: the pooled metrics, then the benchmark's own
/// keys (KITTI: `d1_bg`, `d1_fg`, ... or `out_noc_3`, ...), which take precedence.
fn validation_record(epoch: usize, report: &EvalReport) -> serde_json::Value {
    let m = &report.pooled;
    let mut record = serde_json::json!({
        "epoch": epoch, "epe": m.epe, "bad1": m.bad1, "bad3": m.bad3, "d1_all": m.d1_all, "pixels": m.pixels,
    });
    if let (Some(b), Some(object)) = (&report.benchmark, record.as_object_mut()) {
        object.insert("benchmark".into(), b.benchmark.name().into());
        object.extend(b.values());
    }
    record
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
    let path = RunDir::new(run_dir).config();
    if !path.is_file() {
        bail!(
            "{}: not a run directory (no config.toml)",
            run_dir.display()
        );
    }
    Ok(TrainConfig::load(&path, overrides)?)
}

/// For `--config FILE --resume RUN_DIR`: the run's recorded configuration, provided that
/// `file` (with the same `overrides`, dataset paths resolved as the run recorded them)
/// resolves to it; otherwise an error listing the keys that differ. `train.out_dir` is not
/// compared (the run directory is given).
pub fn resume_config_matching(
    run_dir: &Path,
    file: &Path,
    overrides: &[String],
) -> Result<TrainConfig> {
    let recorded = resume_config(run_dir, overrides)?;
    let mut given = TrainConfig::load(file, overrides)?;
    let cwd = std::env::current_dir().context("the working directory")?;
    given.dataset = given.dataset.resolved_against(&cwd);
    let as_value = |c: &TrainConfig| toml::Value::try_from(c).expect("a config serialises");
    let mut differing = Vec::new();
    differing_keys("", &as_value(&recorded), &as_value(&given), &mut differing);
    differing.retain(|k| k != "train.out_dir");
    if !differing.is_empty() {
        bail!(
            "--config {} does not match the configuration recorded in {}: {} differ \
             (`--resume {}` alone continues with the recorded one; `--set KEY=VALUE` changes a key)",
            file.display(),
            RunDir::new(run_dir).config().display(),
            differing.join(", "),
            run_dir.display()
        );
    }
    Ok(recorded)
}

/// The dotted keys whose values differ between two TOML trees (`prefix` is the path so far).
fn differing_keys(prefix: &str, a: &toml::Value, b: &toml::Value, out: &mut Vec<String>) {
    match (a, b) {
        (toml::Value::Table(a), toml::Value::Table(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for key in keys {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                match (a.get(key), b.get(key)) {
                    (Some(x), Some(y)) => differing_keys(&path, x, y, out),
                    _ => out.push(path),
                }
            }
        }
        (a, b) if a != b => out.push(prefix.to_string()),
        _ => {}
    }
}

/// The value of the best-checkpoint metric in `m`, if it has one.
fn best_value(metric: BestMetric, m: &Metrics) -> Option<f64> {
    match metric {
        BestMetric::Epe => m.epe,
        BestMetric::D1All => m.d1_all,
    }
}

/// Trains according to `config`, writing into `run_dir` (see [`crate::run_dir`]). With
/// `options.resume`, continues the run there from `checkpoints/latest` exactly where it
/// stopped: same weights, optimiser moments, schedule position and batch order.
pub fn train(config: &TrainConfig, run_dir: &Path, options: &RunOptions) -> Result<RunSummary> {
    Run::open(config, run_dir, options)?.run_to_end()
}

/// A training run in progress.
pub struct Run {
    config: TrainConfig,
    dir: RunDir,
    /// The resolved configuration as recorded in `config.toml` and in every checkpoint.
    config_toml: String,
    devices: Vec<Device>,
    /// The network; out of its place only during a step.
    model: Option<EdNet>,
    optimizer: ModuleOptimizer,
    state: TrainingState,
    log: MetricsLog,
    loader: BatchLoader,
    val_samples: Vec<StereoSample>,
    stop: Arc<AtomicBool>,
    progress: Progress,
    initial: Option<Metrics>,
    last: Option<Metrics>,
}

impl Run {
    /// Opens the run in `run_dir`: a new one (refusing a directory that holds another run),
    /// or with `options.resume` the run there at its latest checkpoint. Records the
    /// configuration, indexes the data and, for a new run with `validation.at_start`,
    /// validates the untrained network.
    pub fn open(config: &TrainConfig, run_dir: &Path, options: &RunOptions) -> Result<Self> {
        let t = &config.train;
        let dir = RunDir::new(run_dir);
        let devices = training_devices(t.backend, t.devices)?;
        let mut model = EdNet::new_seeded(&config.model, &devices[0], t.seed);
        let o = &config.optimizer;
        let mut optimizer = adam_with_decay(o.beta1, o.beta2, o.weight_decay);

        std::fs::create_dir_all(run_dir).with_context(|| format!("{}", run_dir.display()))?;
        let checkpoints = dir.checkpoints();
        let (state, log) = if options.resume {
            if options.init.is_some() {
                bail!("--init and --resume exclude each other: a resumed run has its own weights");
            }
            let latest = checkpoint::find(&checkpoints, LATEST).with_context(|| {
                format!(
                    "{}: no complete checkpoint to resume from",
                    checkpoints.display()
                )
            })?;
            let state = checkpoint::read_state(&latest)?;
            if state.seed != t.seed {
                bail!(
                    "{}: the checkpoint was trained with train.seed = {}, the config says {}",
                    latest.display(),
                    state.seed,
                    t.seed
                );
            }
            model = checkpoint::read_model(&latest, model)?;
            optimizer = checkpoint::read_optimizer(&latest, optimizer)?;
            let log = MetricsLog::truncated(&dir.metrics(), state.metrics_lines)?;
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
                MetricsLog::create(&dir.metrics())?,
            )
        };

        // Record the configuration with absolute dataset paths, so that `--resume` finds the
        // data from any working directory.
        let mut recorded = config.clone();
        let cwd = std::env::current_dir().context("the working directory")?;
        recorded.dataset = recorded.dataset.resolved_against(&cwd);
        let config_toml = recorded.to_toml();
        write_file_atomically(&dir.config(), config_toml.as_bytes())?;

        let train_samples = config.dataset.index(t.split)?;
        // A run that never validates needs no validation split (a self-supervised run on a
        // camera's own pairs may have none).
        let validates = config.validation.every_epochs > 0 || config.validation.at_start;
        let mut val_samples = if validates {
            config.dataset.index(config.validation.split)?
        } else {
            Vec::new()
        };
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
                augment: config.augmentation().map_err(anyhow::Error::msg)?,
            },
        )?;
        let per_epoch = loader.batches_per_epoch();
        if per_epoch == 0 {
            bail!(
                "the training split has fewer pairs than train.batch_size = {}",
                t.batch_size
            );
        }
        let progress = Progress::new(
            options.progress,
            t.epochs,
            per_epoch * t.epochs,
            state.step,
            t.batch_size,
        );
        let mut run = Run {
            config: config.clone(),
            dir,
            config_toml,
            devices,
            model: Some(model),
            optimizer,
            state,
            log,
            loader,
            val_samples,
            stop: options.stop.clone(),
            progress,
            initial: None,
            last: None,
        };
        if config.validation.at_start && !options.resume {
            let report = run.validate()?;
            run.log.write(validation_record(0, &report))?;
            let m = report.pooled;
            run.initial = Some(m);
            run.last = Some(m);
        }
        Ok(run)
    }

    fn model(&self) -> &EdNet {
        self.model
            .as_ref()
            .expect("the model is back after every step")
    }

    /// The validation of the network as it is now (pooled metrics, and the benchmark's
    /// official values on a KITTI dataset).
    pub fn validate(&self) -> Result<EvalReport> {
        validate(
            self.model(),
            &self.val_samples,
            self.config.model.max_disp as f32,
            benchmark_of(&self.config.dataset),
            &self.devices[0],
        )
    }

    /// Runs the remaining epochs; stops early at `train.max_steps` or when the stop flag is
    /// raised, with a checkpoint either way.
    pub fn run_to_end(mut self) -> Result<RunSummary> {
        let (start_epoch, start_batch) = self.state.next_position();
        let mut ending = Ending::Finished;
        for epoch in start_epoch..=self.config.train.epochs {
            let first = if epoch == start_epoch { start_batch } else { 0 };
            if let Some(stopped) = self.train_epoch(epoch, first)? {
                ending = stopped;
                break;
            }
            self.end_epoch(epoch)?;
        }
        self.finish(ending)
    }

    /// The steps of `epoch` from batch `first` on. `Some` when the run must stop before the
    /// epoch is over.
    pub fn train_epoch(&mut self, epoch: usize, first: usize) -> Result<Option<Ending>> {
        let t = &self.config.train;
        let (max_steps, every) = (t.max_steps, self.config.checkpoint.every_steps);
        let per_epoch = self.loader.batches_per_epoch();
        for batch in self.loader.epoch(epoch as u64, first) {
            let lr = self.config.schedule.lr_at(epoch - 1, self.state.step);
            if self.stop.load(Ordering::SeqCst) {
                return Ok(Some(Ending::Interrupted));
            }
            if max_steps > 0 && self.state.step >= max_steps {
                return Ok(Some(Ending::StepLimit));
            }
            let batch = batch?;
            let model = self
                .model
                .take()
                .expect("the model is in place between steps");
            // A GPU that runs out of memory or is lost panics inside Burn: turn that into an
            // error naming the backend, the size and what to try (latest is intact).
            // On a worker of the CPU pool, so that its parallel kernels share work directly.
            let (optimizer, devices) = (&mut self.optimizer, &self.devices);
            let (weights, max_disp) = (
                self.config.train.loss_weights,
                self.config.model.max_disp as f32,
            );
            let loss = &self.config.loss;
            let step = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                ednet_backend::cpu::on_worker(|| match loss.kind {
                    LossKind::Supervised => train_step_parallel(
                        model, optimizer, &batch, weights, max_disp, lr, devices,
                    ),
                    LossKind::Photometric => train_step_photometric(
                        model,
                        optimizer,
                        &batch,
                        weights,
                        &loss.photometric(),
                        lr,
                        &devices[0],
                    ),
                })
            }));
            let (next, loss) = match step {
                Ok(outcome) => outcome,
                Err(payload) => {
                    self.progress.finish();
                    let t = &self.config.train;
                    bail!(
                        "step {} (epoch {epoch}) failed on backend {} with batch {} x {} x {}: \
                         {}. If the device ran out of memory, try a smaller train.crop or \
                         train.batch_size (or more train.devices); --resume continues from \
                         the last checkpoint",
                        self.state.step + 1,
                        t.backend,
                        batch.len(),
                        batch.height,
                        batch.width,
                        panic_message(payload.as_ref())
                            .unwrap_or_else(|| "the backend panicked".into()),
                    );
                }
            };
            self.model = Some(next);
            let loss = match loss {
                Ok(loss) => loss,
                Err(e @ StepError::NonFiniteLoss { .. }) => {
                    // The parameters were left as they were after the last good step.
                    self.save_latest()?;
                    self.progress.finish();
                    bail!(
                        "step {} (epoch {epoch}): {e}; checkpoints/latest holds the state after \
                         step {}",
                        self.state.step + 1,
                        self.state.step
                    );
                }
                Err(e) => return Err(e).context(format!("step {}", self.state.step + 1)),
            };
            let state = &mut self.state;
            state.step += 1;
            state.epoch = epoch;
            state.batches_done = batch.index + 1;
            state.epoch_complete = false;
            state.lr = lr;
            let step = state.step;
            self.log.write(serde_json::json!({
                "step": step, "epoch": epoch, "loss": loss, "lr": lr,
            }))?;
            self.progress.step(&StepReport {
                epoch,
                step,
                loss,
                lr,
            });
            if every > 0 && step.is_multiple_of(every) && self.state.batches_done < per_epoch {
                self.save_latest()?;
            }
        }
        Ok(None)
    }

    /// The end of `epoch`: validation when due, `latest`, `best` when it improved, the epoch
    /// checkpoint, the plot.
    pub fn end_epoch(&mut self, epoch: usize) -> Result<()> {
        self.state.epoch = epoch;
        self.state.batches_done = self.loader.batches_per_epoch();
        self.state.epoch_complete = true;
        let every = self.config.validation.every_epochs;
        let mut improved = false;
        if every > 0 && (epoch.is_multiple_of(every) || epoch == self.config.train.epochs) {
            let report = self.validate()?;
            self.log.write(validation_record(epoch, &report))?;
            let m = report.pooled;
            self.progress.println(&format!(
                "epoch {epoch}: validation EPE {:.3}, D1-all {:.2} %",
                m.epe.unwrap_or(f64::NAN),
                m.d1_all.unwrap_or(f64::NAN)
            ));
            let metric = self.config.checkpoint.best_metric;
            if let Some(value) = best_value(metric, &m)
                && self.state.best.as_ref().is_none_or(|b| value < b.value)
            {
                self.state.best = Some(BestRecord {
                    metric: metric.key().into(),
                    value,
                    epoch,
                });
                improved = true;
            }
            self.last = Some(m);
        }
        self.save_latest()?;
        let checkpoints = self.dir.checkpoints();
        if improved {
            checkpoint::copy(&checkpoints, LATEST, BEST)?;
        }
        let keep = self.config.checkpoint.keep_last;
        if keep > 0 {
            checkpoint::copy(&checkpoints, LATEST, &checkpoint::epoch_name(epoch))?;
            checkpoint::prune_epochs(&checkpoints, keep)?;
        }
        self.dir.redraw_curves()
    }

    /// Saves `latest` with the log position.
    fn save_latest(&mut self) -> Result<()> {
        self.state.metrics_lines = self.log.lines();
        checkpoint::write(
            &self.dir.checkpoints(),
            LATEST,
            &CheckpointContents {
                model: self.model(),
                optimizer: Some(&self.optimizer),
                state: &self.state,
                config_toml: &self.config_toml,
            },
        )?;
        Ok(())
    }

    /// Ends the run: a checkpoint when it stopped early, and its summary.
    pub fn finish(mut self, ending: Ending) -> Result<RunSummary> {
        if ending != Ending::Finished {
            self.save_latest()?;
        }
        self.progress.finish();
        Ok(RunSummary {
            initial: self.initial,
            last: self.last,
            steps: self.state.step,
            best: self.state.best,
            ending,
            run_dir: self.dir.root().to_path_buf(),
        })
    }
}
