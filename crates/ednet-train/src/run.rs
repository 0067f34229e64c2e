//! The training loop: epochs of steps, validation with the evaluation metrics, JSONL
//! metrics and the latest checkpoint in the run directory.
//!
//! Run directory layout: `config.toml` (the resolved configuration), `metrics.jsonl`
//! (`{"step", "epoch", "loss", "lr"}` per step, `{"epoch", "epe", "d1_all", ...}` per
//! validation), `checkpoints/latest/model.safetensors` (public PyTorch layout).

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::Device;
use ednet_data::image_io::read_rgb;
use ednet_data::loader::{BatchLoader, LoaderConfig, read_sample};
use ednet_data::sample::StereoSample;
use ednet_eval::metrics::{Metrics, MetricsAccumulator};
use ednet_model::EdNet;
use ednet_model::backend::training_device;
use ednet_model::inference::predict_pair;
use ednet_model::weights::{CHECKPOINT_WEIGHTS_FILE, save_pytorch_safetensors};
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::TrainConfig;
use crate::step::{adam, train_step};

/// Appends JSON lines to `metrics.jsonl`.
struct MetricsLog {
    file: std::fs::File,
}

impl MetricsLog {
    fn open(path: &Path) -> Result<Self> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("{}", path.display()))?;
        Ok(MetricsLog { file })
    }

    fn write(&mut self, value: serde_json::Value) -> Result<()> {
        writeln!(self.file, "{value}").context("writing metrics.jsonl")?;
        self.file.flush().context("writing metrics.jsonl")
    }
}

/// Pooled metrics of `model` (in eval mode) on `samples`, full images padded to 64.
pub fn validate(
    model: &EdNet,
    samples: &[StereoSample],
    max_disp: f32,
    device: &Device,
) -> Result<Metrics> {
    let model = model.valid();
    let eval_device = device.clone().inner();
    let mut acc = MetricsAccumulator::default();
    for sample in samples {
        let (_, _, gt) = read_sample(sample)?;
        let gt = gt.with_context(|| format!("{}: validation needs ground truth", sample.name))?;
        let (left, right) = (read_rgb(&sample.left)?, read_rgb(&sample.right)?);
        let prediction = predict_pair(&model, &left, &right, &eval_device)?;
        acc.add_image(&sample.name, &prediction.data, &gt.data, max_disp)?;
    }
    Ok(acc.pooled())
}

fn validation_record(epoch: usize, m: &Metrics) -> serde_json::Value {
    serde_json::json!({
        "epoch": epoch, "epe": m.epe, "bad1": m.bad1, "bad3": m.bad3, "d1_all": m.d1_all, "pixels": m.pixels,
    })
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Validation before the first step (when `validation.at_start`).
    pub initial: Option<Metrics>,
    /// The last validation.
    pub last: Option<Metrics>,
    /// Steps taken.
    pub steps: usize,
    /// The run directory.
    pub run_dir: PathBuf,
}

/// Trains according to `config`, writing into `run_dir`.
pub fn train(config: &TrainConfig, run_dir: &Path, quiet: bool) -> Result<RunSummary> {
    let checkpoint_dir = run_dir.join("checkpoints/latest");
    std::fs::create_dir_all(&checkpoint_dir)
        .with_context(|| format!("{}", checkpoint_dir.display()))?;
    std::fs::write(run_dir.join("config.toml"), config.to_toml()).context("writing config.toml")?;
    let mut log = MetricsLog::open(&run_dir.join("metrics.jsonl"))?;

    let t = &config.train;
    let device = training_device(t.backend)?;
    let max_disp = config.model.max_disp as f32;
    let train_samples = config.dataset.index(ednet_data::dataset::Split::Train)?;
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
    let mut model = EdNet::new_seeded(&config.model, &device, t.seed);
    let mut optimizer = adam(config.optimizer.beta1, config.optimizer.beta2);

    let initial = if config.validation.at_start {
        let m = validate(&model, &val_samples, max_disp, &device)?;
        log.write(validation_record(0, &m))?;
        Some(m)
    } else {
        None
    };
    let per_epoch = loader.batches_per_epoch();
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new((per_epoch * t.epochs) as u64)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} steps, {per_sec}, eta {eta} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let mut step = 0;
    let mut last = initial;
    for epoch in 1..=t.epochs {
        let lr = config.schedule.lr(epoch - 1);
        bar.set_prefix(format!("epoch {epoch}/{}", t.epochs));
        for batch in loader.epoch(epoch as u64, 0) {
            let batch = batch?;
            let (next, loss) = train_step(
                model,
                &mut optimizer,
                &batch,
                t.loss_weights,
                max_disp,
                lr,
                &device,
            );
            model = next;
            let loss = loss.with_context(|| format!("epoch {epoch}, step {}", step + 1))?;
            step += 1;
            log.write(serde_json::json!({ "step": step, "epoch": epoch, "loss": loss, "lr": lr }))?;
            bar.set_message(format!("loss {loss:.3}, lr {lr:.2e}"));
            bar.inc(1);
        }
        save_pytorch_safetensors(
            &model.valid(),
            &checkpoint_dir.join(CHECKPOINT_WEIGHTS_FILE),
        )?;
        let every = config.validation.every_epochs;
        if every > 0 && (epoch % every == 0 || epoch == t.epochs) {
            let m = validate(&model, &val_samples, max_disp, &device)?;
            log.write(validation_record(epoch, &m))?;
            bar.println(format!(
                "epoch {epoch}: validation EPE {:.3}, D1-all {:.2} %",
                m.epe.unwrap_or(f64::NAN),
                m.d1_all.unwrap_or(f64::NAN)
            ));
            last = Some(m);
        }
    }
    bar.finish_and_clear();
    Ok(RunSummary {
        initial,
        last,
        steps: step,
        run_dir: run_dir.to_path_buf(),
    })
}
