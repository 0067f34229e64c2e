//! What evaluation reads from a training configuration: `[dataset]` and `[model]`. The
//! training sections ([`TRAINING_SECTIONS`]) are accepted (and checked by `ednet-train`);
//! anything else is refused with its name and line.

use std::collections::BTreeMap;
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

/// The sections of a training configuration besides `[dataset]` and `[model]`: evaluation
/// accepts and ignores them. The one list of their names (`ednet-train`'s configuration has
/// exactly these, which its tests check).
pub const TRAINING_SECTIONS: [&str; 7] = [
    "train",
    "loss",
    "optimizer",
    "schedule",
    "validation",
    "checkpoint",
    "augment",
];

#[derive(Deserialize)]
struct Raw {
    dataset: DatasetSpec,
    #[serde(default)]
    model: EdNetConfig,
    /// Every other top-level key.
    #[serde(flatten)]
    other: BTreeMap<String, toml::Value>,
}

/// The 1-based line where top-level key or table `name` first appears in `text`.
fn line_of(text: &str, name: &str) -> Option<usize> {
    text.lines()
        .position(|line| {
            let line = line.trim_start();
            let header = line
                .strip_prefix('[')
                .map(|rest| rest.trim_start_matches('[').trim_start());
            let key = header.unwrap_or(line);
            key.strip_prefix(name).is_some_and(|rest| {
                let rest = rest.trim_start();
                rest.starts_with(']') || rest.starts_with('.') || rest.starts_with('=')
            })
        })
        .map(|i| i + 1)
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
        if let Some(unknown) = raw
            .other
            .keys()
            .find(|k| !TRAINING_SECTIONS.contains(&k.as_str()))
        {
            let at = line_of(&text, unknown).map_or(String::new(), |l| format!(" at line {l}"));
            return Err(parse_err(format!(
                "unknown section `{unknown}`{at}: expected dataset, model, {}",
                TRAINING_SECTIONS.join(", ")
            )));
        }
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
