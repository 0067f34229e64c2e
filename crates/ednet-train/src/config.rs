//! The training configuration file (TOML). Every key has a default matching the paper's
//! Scene Flow recipe; unknown keys are refused with their name and line.

use std::path::{Path, PathBuf};

use ednet_backend::device::BackendKind;
use ednet_data::augment::Augmentation;
use ednet_data::augment::config::AugmentSection;
use ednet_data::dataset::{DatasetSpec, Split};
use ednet_model::EdNetConfig;
use serde::{Deserialize, Serialize};

use crate::photometric::PhotometricConstants;
use crate::schedule::Schedule;

/// Why a configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line, column and key).
        message: String,
    },
    /// A `--set` override is malformed.
    #[error("--set {0}: expected section.key=value")]
    Override(String),
    /// A value is out of range.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the key.
        message: String,
    },
}

/// `[train]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSection {
    /// Epochs to train (default 70).
    pub epochs: usize,
    /// Split trained on (default `train`; `train_all` for KITTI submissions).
    pub split: Split,
    /// Batch size (default 8).
    pub batch_size: usize,
    /// Random crop `[height, width]` (default `[320, 640]`).
    pub crop: [usize; 2],
    /// Seed of initialisation, shuffling and crops (default 0).
    pub seed: u64,
    /// Loader worker threads (default 2).
    pub workers: usize,
    /// Loss weights of the full, 1/2, 1/4, 1/8 outputs (default 1.0, 0.8, 0.8, 0.6).
    pub loss_weights: [f64; 4],
    /// Backend (default `flex`).
    pub backend: BackendKind,
    /// CPU threads for the backend (0 = all cores; default 0).
    pub threads: usize,
    /// Devices to split each batch across (data parallel; default 1). GPU backends use
    /// devices 0..N; on the CPU the parts run one after another.
    pub devices: usize,
    /// Stop, with a checkpoint, once the run has taken this many steps (0 = no limit;
    /// default 0). A later `--resume` continues from there.
    pub max_steps: usize,
    /// Run directory when `--out` is not given (default `runs/<config file name>`),
    /// relative to the working directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out_dir: Option<PathBuf>,
}

impl Default for TrainSection {
    fn default() -> Self {
        TrainSection {
            epochs: 70,
            split: Split::Train,
            batch_size: 8,
            crop: [320, 640],
            seed: 0,
            workers: 2,
            loss_weights: crate::loss::SCENEFLOW_WEIGHTS,
            backend: BackendKind::Flex,
            threads: 0,
            devices: 1,
            max_steps: 0,
            out_dir: None,
        }
    }
}

/// What the network is trained against.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// The paper's multi-scale smooth-L1 against the ground truth.
    #[default]
    Supervised,
    /// The photometric loss of the left view against the warped right view, no ground truth
    /// needed ([`crate::photometric`]).
    Photometric,
}

/// `[loss]`: which loss, and the photometric loss's constants (the scale weights are
/// `train.loss_weights`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossSection {
    /// `supervised` (default) or `photometric`.
    pub kind: LossKind,
    /// The SSIM share of the photometric error (default 0.85).
    pub alpha: f64,
    /// The weight of the edge-aware smoothness (default 1e-3).
    pub smoothness: f64,
    /// SSIM's C1 (default 0.01^2).
    pub ssim_c1: f64,
    /// SSIM's C2 (default 0.03^2).
    pub ssim_c2: f64,
}

impl Default for LossSection {
    fn default() -> Self {
        let c = PhotometricConstants::default();
        LossSection {
            kind: LossKind::Supervised,
            alpha: c.alpha,
            smoothness: c.smoothness,
            ssim_c1: c.ssim_c1,
            ssim_c2: c.ssim_c2,
        }
    }
}

impl LossSection {
    /// The photometric loss's constants.
    pub fn photometric(&self) -> PhotometricConstants {
        PhotometricConstants {
            alpha: self.alpha,
            smoothness: self.smoothness,
            ssim_c1: self.ssim_c1,
            ssim_c2: self.ssim_c2,
        }
    }
}

/// `[optimizer]`: Adam.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerSection {
    /// Adam beta1 (default 0.9).
    pub beta1: f32,
    /// Adam beta2 (default 0.999).
    pub beta2: f32,
    /// L2 weight decay added to the gradients, as PyTorch's `Adam(weight_decay=...)`
    /// (default 0: the paper uses none).
    pub weight_decay: f32,
}

impl Default for OptimizerSection {
    fn default() -> Self {
        OptimizerSection {
            beta1: 0.9,
            beta2: 0.999,
            weight_decay: 0.0,
        }
    }
}

/// `[validation]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationSection {
    /// Validate every N epochs (0 = never; default 1).
    pub every_epochs: usize,
    /// Also validate the untrained network before the first step (default false).
    pub at_start: bool,
    /// Split to validate on (default `val`: FlyingThings3D TEST for Scene Flow).
    pub split: Split,
    /// Validate on at most this many images (0 = all; default 0).
    pub max_images: usize,
}

impl Default for ValidationSection {
    fn default() -> Self {
        ValidationSection {
            every_epochs: 1,
            at_start: false,
            split: Split::Val,
            max_images: 0,
        }
    }
}

/// Which validation metric selects the `best` checkpoint (lower is better).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BestMetric {
    /// End-point error.
    Epe,
    /// D1-all (percent).
    D1All,
}

impl BestMetric {
    /// The metric's key in metrics.jsonl.
    pub fn key(self) -> &'static str {
        match self {
            BestMetric::Epe => "epe",
            BestMetric::D1All => "d1_all",
        }
    }
}

/// `[checkpoint]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointSection {
    /// Also checkpoint `latest` every N steps within an epoch (0 = at epoch ends only;
    /// default 500), so that an interrupted run loses at most N steps.
    pub every_steps: usize,
    /// Epoch checkpoints `epoch-NNNN` to keep besides `latest` and `best` (default 3).
    pub keep_last: usize,
    /// Metric selecting `best` (default `epe`).
    pub best_metric: BestMetric,
}

impl Default for CheckpointSection {
    fn default() -> Self {
        CheckpointSection {
            every_steps: 500,
            keep_last: 3,
            best_metric: BestMetric::Epe,
        }
    }
}

/// A whole training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// `[dataset]`: which dataset (paths relative to the config file).
    pub dataset: DatasetSpec,
    /// `[model]`: variant, max_disp, error_maps_at.
    #[serde(default)]
    pub model: EdNetConfig,
    /// `[train]`.
    #[serde(default)]
    pub train: TrainSection,
    /// `[loss]` (default: the paper's supervised loss).
    #[serde(default)]
    pub loss: LossSection,
    /// `[optimizer]`.
    #[serde(default)]
    pub optimizer: OptimizerSection,
    /// `[schedule]` (default: 1e-3 halved at epochs 20, 30, 40, 50, 60).
    #[serde(default = "Schedule::sceneflow")]
    pub schedule: Schedule,
    /// `[validation]`.
    #[serde(default)]
    pub validation: ValidationSection,
    /// `[checkpoint]`.
    #[serde(default)]
    pub checkpoint: CheckpointSection,
    /// `[augment]` (default: the `aanet` preset, the paper's recipe).
    #[serde(default)]
    pub augment: AugmentSection,
}

/// Applies `section.key=value` overrides to a TOML document. The value is parsed as TOML
/// (a number, a boolean, an array) and taken as a string when that fails.
fn apply_override(doc: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let (path, raw) = assignment
        .split_once('=')
        .ok_or_else(|| ConfigError::Override(assignment.into()))?;
    let keys: Vec<&str> = path.trim().split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(ConfigError::Override(assignment.into()));
    }
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.trim().to_string()));
    let mut table = doc;
    for key in &keys[..keys.len() - 1] {
        table = table
            .entry(key.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| ConfigError::Override(assignment.into()))?;
    }
    table.insert(keys[keys.len() - 1].to_string(), value);
    Ok(())
}

impl TrainConfig {
    /// Parses TOML text (`path` names it in errors); relative dataset paths are resolved
    /// against `base`.
    pub fn parse(
        text: &str,
        path: &Path,
        base: &Path,
        overrides: &[String],
    ) -> Result<Self, ConfigError> {
        let parse_err = |message: String| ConfigError::Parse {
            path: path.to_path_buf(),
            message,
        };
        let config: TrainConfig = if overrides.is_empty() {
            // Parse the text itself so that errors point at its lines.
            toml::from_str(text).map_err(|e| parse_err(e.to_string()))?
        } else {
            let mut doc: toml::Table =
                toml::from_str(text).map_err(|e| parse_err(e.to_string()))?;
            // `--set schedule.KEY=...` on a file without `[schedule]` changes the default
            // schedule (whose `kind` the file does not name), unless it names another kind.
            let sets = |prefix: &str| overrides.iter().any(|o| o.trim_start().starts_with(prefix));
            if !doc.contains_key("schedule") && sets("schedule.") && !sets("schedule.kind") {
                let default = toml::Value::try_from(Schedule::sceneflow())
                    .expect("the default schedule serialises");
                doc.insert("schedule".into(), default);
            }
            for o in overrides {
                apply_override(&mut doc, o)?;
            }
            doc.try_into()
                .map_err(|e: toml::de::Error| parse_err(e.to_string()))?
        };
        let mut config = config;
        config.dataset = config.dataset.resolved_against(base);
        config.validate().map_err(|message| ConfigError::Invalid {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(config)
    }

    /// Reads a config file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::parse(&text, path, base, overrides)
    }

    /// Range checks, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        self.model.validate()?;
        self.schedule.validate()?;
        self.augmentation()?;
        let t = &self.train;
        if t.batch_size == 0 {
            return Err("train.batch_size must be at least 1".into());
        }
        if self.loss.kind == LossKind::Photometric {
            if let Some(problem) = self.loss.photometric().problem() {
                return Err(problem);
            }
            if t.devices > 1 {
                return Err(format!(
                    "loss.kind = \"photometric\" trains on one device: train.devices = {} must be 1",
                    t.devices
                ));
            }
        }
        let o = &self.optimizer;
        if !(0.0..1.0).contains(&o.beta1) || !(0.0..1.0).contains(&o.beta2) {
            return Err(format!(
                "optimizer.beta1 = {} and optimizer.beta2 = {} must be in [0, 1)",
                o.beta1, o.beta2
            ));
        }
        if !(o.weight_decay >= 0.0 && o.weight_decay.is_finite()) {
            return Err(format!(
                "optimizer.weight_decay = {} must be finite and >= 0",
                o.weight_decay
            ));
        }
        if t.devices == 0 || t.devices > t.batch_size {
            return Err(format!(
                "train.devices = {} must be between 1 and train.batch_size = {}",
                t.devices, t.batch_size
            ));
        }
        if t.crop.iter().any(|&c| c == 0 || !c.is_multiple_of(64)) {
            return Err(format!(
                "train.crop = {:?} must be positive multiples of 64",
                t.crop
            ));
        }
        if !t.backend.can_train() {
            return Err(format!(
                "train.backend = {}: this backend cannot train (use flex, wgpu or cuda)",
                t.backend
            ));
        }
        Ok(())
    }

    /// The training augmentation: `[augment]`'s preset with its overrides.
    pub fn augmentation(&self) -> Result<Augmentation, String> {
        self.augment.resolve()
    }

    /// The configuration as TOML (what a run directory records).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a config serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[dataset]\nkind = \"sceneflow\"\nroot = \"data\"\n";

    #[test]
    fn defaults_follow_the_paper() {
        let c = TrainConfig::parse(MINIMAL, Path::new("c.toml"), Path::new("/base"), &[]).unwrap();
        assert_eq!(c.train.epochs, 70);
        assert_eq!(c.train.batch_size, 8);
        assert_eq!(c.train.crop, [320, 640]);
        assert_eq!(c.train.loss_weights, [1.0, 0.8, 0.8, 0.6]);
        assert_eq!(
            c.optimizer,
            OptimizerSection {
                beta1: 0.9,
                beta2: 0.999,
                weight_decay: 0.0,
            }
        );
        assert_eq!(c.schedule, Schedule::sceneflow());
        assert_eq!(c.model, EdNetConfig::default());
        assert_eq!(c.augmentation().unwrap(), Augmentation::aanet());
        assert!(
            matches!(&c.dataset, DatasetSpec::Sceneflow { root, .. } if root == Path::new("/base/data"))
        );
    }

    /// `ednet-eval` accepts a training configuration's sections by the names it lists: they
    /// must be this configuration's sections besides `[dataset]` and `[model]`.
    #[test]
    fn evaluation_knows_every_training_section() {
        let c = TrainConfig::parse(MINIMAL, Path::new("c.toml"), Path::new("/base"), &[]).unwrap();
        let table: toml::Table = c.to_toml().parse().unwrap();
        let mut sections: Vec<&str> = table
            .keys()
            .map(String::as_str)
            .filter(|k| !matches!(*k, "dataset" | "model"))
            .collect();
        let mut listed = ednet_eval::config::TRAINING_SECTIONS.to_vec();
        sections.sort_unstable();
        listed.sort_unstable();
        assert_eq!(sections, listed);
    }

    #[test]
    fn the_loss_section_selects_the_photometric_loss_and_checks_its_constants() {
        let parse = |overrides: &[&str]| {
            let overrides: Vec<String> = overrides.iter().map(|o| o.to_string()).collect();
            TrainConfig::parse(MINIMAL, Path::new("c.toml"), Path::new("."), &overrides)
        };
        assert_eq!(parse(&[]).unwrap().loss.kind, LossKind::Supervised);
        let c = parse(&["loss.kind=photometric", "loss.alpha=0.5"]).unwrap();
        assert_eq!(c.loss.kind, LossKind::Photometric);
        assert_eq!(
            c.loss.photometric(),
            PhotometricConstants {
                alpha: 0.5,
                ..PhotometricConstants::default()
            }
        );
        let refused = [
            (
                &["loss.kind=photometric", "loss.alpha=1.5"][..],
                "loss.alpha",
            ),
            (
                &["loss.kind=photometric", "loss.ssim_c2=0"][..],
                "loss.ssim_c2",
            ),
            (
                &["loss.kind=photometric", "train.devices=2"][..],
                "train.devices",
            ),
            (&["loss.kind=photometrc"][..], "photometrc"),
            (&["loss.smoothnes=1"][..], "smoothnes"),
        ];
        for (overrides, key) in refused {
            let err = parse(overrides).unwrap_err().to_string();
            assert!(err.contains(key), "{overrides:?}: {err}");
        }
    }

    #[test]
    fn unknown_keys_are_refused_with_name_and_line() {
        let text = format!("{MINIMAL}\n[train]\nepochs = 3\nbatch_szie = 4\n");
        let err = TrainConfig::parse(&text, Path::new("my.toml"), Path::new("."), &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("my.toml") && err.contains("batch_szie") && err.contains("line 7"),
            "{err}"
        );
    }

    #[test]
    fn overrides_set_nested_keys_and_values_are_checked() {
        let c = TrainConfig::parse(
            MINIMAL,
            Path::new("c.toml"),
            Path::new("."),
            &["train.epochs=2".into(), "model.variant=NS".into()],
        )
        .unwrap();
        assert_eq!(c.train.epochs, 2);
        assert_eq!(c.model.variant, ednet_model::Variant::Ns);
        let err = TrainConfig::parse(
            MINIMAL,
            Path::new("c.toml"),
            Path::new("."),
            &["train.crop=[100, 64]".into()],
        )
        .unwrap_err();
        assert!(err.to_string().contains("train.crop"), "{err}");
        let err = TrainConfig::parse(
            MINIMAL,
            Path::new("c.toml"),
            Path::new("."),
            &["epochs".into()],
        )
        .unwrap_err();
        assert!(err.to_string().contains("section.key=value"));
        let err = TrainConfig::parse(
            MINIMAL,
            Path::new("c.toml"),
            Path::new("."),
            &["train.backend=ndarray".into()],
        )
        .unwrap_err();
        assert!(err.to_string().contains("cannot train"), "{err}");
        for devices in ["train.devices=0", "train.devices=9"] {
            let err = TrainConfig::parse(
                MINIMAL,
                Path::new("c.toml"),
                Path::new("."),
                &[devices.into()],
            )
            .unwrap_err();
            assert!(err.to_string().contains("train.devices"), "{err}");
        }
    }
}
