//! Helpers shared by the integration tests: the state-dict layouts written by the
//! independent PyTorch implementation (`scripts/pytorch_reference.py --keys`).

use std::collections::BTreeMap;
use std::path::Path;

use ednet_model::Variant;

/// The public layout's state-dict keys of `variant` and their shapes (BN
/// `num_batches_tracked` counters included, as scalars).
pub fn reference_keys(variant: Variant) -> BTreeMap<String, Vec<usize>> {
    let file = format!(
        "tests/fixtures/pytorch-keys-ednet-{}.txt",
        variant.name().to_ascii_lowercase()
    );
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let (key, shape) = l.split_once(' ').unwrap();
            let shape = if shape == "scalar" {
                vec![]
            } else {
                shape.split('x').map(|d| d.parse().unwrap()).collect()
            };
            (key.to_string(), shape)
        })
        .collect()
}

/// Whether a key is a BN running statistic (or its counter) rather than a trainable tensor.
pub fn is_running_statistic(key: &str) -> bool {
    ["running_mean", "running_var", "num_batches_tracked"]
        .iter()
        .any(|s| key.ends_with(s))
}
