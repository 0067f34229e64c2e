//! Reading what a run directory holds, for the tests that compare runs.

use std::path::Path;

use ednet_model::weights::CHECKPOINT_WEIGHTS_FILE;
use ednet_train::checkpoint;

/// The validation records of a run's `metrics.jsonl` and the bytes of its latest
/// checkpoint's weights (running statistics included): what a run leaves for evaluation.
pub(crate) fn eval_mode_state(run_dir: &Path) -> (Vec<String>, Vec<u8>) {
    let records = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .filter(|l| !l.contains("\"loss\""))
        .map(String::from)
        .collect();
    let weights = checkpoint::find(&run_dir.join("checkpoints"), "latest")
        .unwrap_or_else(|| panic!("{}: no latest checkpoint", run_dir.display()))
        .join(CHECKPOINT_WEIGHTS_FILE);
    (records, std::fs::read(weights).unwrap())
}
