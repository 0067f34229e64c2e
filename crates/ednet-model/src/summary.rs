//! Parameter summary: tensors and parameter counts per top-level block.

use std::collections::BTreeMap;
use std::fmt;

use burn_store::ModuleSnapshot;

use crate::model::EdNet;

/// One tensor of the model: its path (Burn names), shape and whether it is trained.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    /// Dotted module path, e.g. `conv2.bn1.weight`.
    pub path: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// `false` for BN running statistics.
    pub trainable: bool,
}

impl TensorInfo {
    /// Number of values.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Every tensor of `model`, in module order.
pub fn tensors(model: &EdNet) -> Vec<TensorInfo> {
    model
        .collect(None, None, true)
        .into_iter()
        .map(|t| TensorInfo {
            trainable: !(t.name.ends_with(".running_mean") || t.name.ends_with(".running_var")),
            shape: t.shape.to_vec(),
            path: t.name,
        })
        .collect()
}

/// Parameter counts of a model, per top-level block.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParameterSummary {
    /// Trainable parameters per block (`conv1`, `conv2`, ..., `res_submodule_0`).
    pub blocks: BTreeMap<String, usize>,
    /// Trainable parameters in total.
    pub trainable: usize,
    /// Number of trainable tensors.
    pub trainable_tensors: usize,
    /// BN running-statistic values (not trained).
    pub running_statistics: usize,
}

impl ParameterSummary {
    /// Counts the parameters of `model`.
    pub fn of(model: &EdNet) -> Self {
        let mut summary = ParameterSummary {
            blocks: BTreeMap::new(),
            trainable: 0,
            trainable_tensors: 0,
            running_statistics: 0,
        };
        for t in tensors(model) {
            if t.trainable {
                let block = t.path.split('.').next().unwrap_or_default().to_string();
                *summary.blocks.entry(block).or_default() += t.numel();
                summary.trainable += t.numel();
                summary.trainable_tensors += 1;
            } else {
                summary.running_statistics += t.numel();
            }
        }
        summary
    }
}

impl fmt::Display for ParameterSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<18} {:>12}", "block", "parameters")?;
        for (block, count) in &self.blocks {
            writeln!(f, "{block:<18} {count:>12}")?;
        }
        writeln!(
            f,
            "{:<18} {:>12}  ({} tensors)",
            "trainable", self.trainable, self.trainable_tensors
        )?;
        write!(
            f,
            "{:<18} {:>12}",
            "BN running stats", self.running_statistics
        )
    }
}
