//! What evaluation reads from a training configuration: `[dataset]` and `[model]`. The
//! training sections are accepted (and checked by `ednet-train`); anything else is refused
//! with its name and line.

use std::path::{Path, PathBuf};

use ednet_data::dataset::DatasetSpec;
use ednet_model::EdNetConfig;
use serde::Deserialize;

/// Why a configuration cannot be used for evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown section, or a bad `[dataset]` / `[model]`.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and key).
        message: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Raw {
    dataset: DatasetSpec,
    #[serde(default)]
    model: EdNetConfig,
    train: Option<toml::Value>,
    optimizer: Option<toml::Value>,
    schedule: Option<toml::Value>,
    validation: Option<toml::Value>,
    checkpoint: Option<toml::Value>,
}

/// The dataset (paths resolved against the config file's folder) and the network.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// `[dataset]`.
    pub dataset: DatasetSpec,
    /// `[model]`.
    pub model: EdNetConfig,
}

impl EvalConfig {
    /// Reads `path`.
    pub fn load(path: &Path) -> Result<Self, EvalConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| EvalConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let parse_err = |message: String| EvalConfigError::Parse {
            path: path.to_path_buf(),
            message,
        };
        let raw: Raw = toml::from_str(&text).map_err(|e| parse_err(e.to_string()))?;
        raw.model.validate().map_err(parse_err)?;
        let base = path.parent().unwrap_or(Path::new("."));
        Ok(EvalConfig {
            dataset: raw.dataset.resolved_against(base),
            model: raw.model,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<EvalConfig, EvalConfigError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("eval.toml");
        std::fs::write(&path, text).unwrap();
        EvalConfig::load(&path)
    }

    #[test]
    fn training_sections_are_accepted_and_typos_refused() {
        let c = load(
            "[dataset]\nkind = \"kitti2015\"\nroot = \"/data/k15\"\n[model]\nvariant = \"NS\"\n\
             [train]\nepochs = 3\n[schedule]\nkind = \"constant\"\nlr = 1e-4\n",
        )
        .unwrap();
        assert_eq!(c.model.variant, ednet_model::Variant::Ns);
        assert!(matches!(c.dataset, DatasetSpec::Kitti2015 { .. }));
        let err = load("[dataset]\nkind = \"kitti2015\"\nroot = \"/k\"\n\n[modle]\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("eval.toml") && err.contains("modle") && err.contains("line 5"),
            "{err}"
        );
        let err = load("[dataset]\nkind = \"kitti2015\"\nroot = \"/k\"\n[model]\nmax_disp = 100\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("max_disp"), "{err}");
    }
}
