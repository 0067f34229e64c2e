//! Training checkpoints: directories holding the weights, the optimiser state, the training
//! position and the resolved configuration, replaced atomically.
//!
//! A checkpoint `NAME` is built in `.NAME.tmp`, every file fsynced, `state.json` last; the
//! previous `NAME` is renamed to `.NAME.old`, the new one renamed into place, and the old one
//! removed. A process killed at any moment leaves either `NAME` complete, or (between the two
//! renames) `.NAME.old` complete: [`find`] returns whichever exists, so the last complete
//! checkpoint is never lost.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Bytes;
use ednet_data::fs::write_file_atomically;
use ednet_model::EdNet;
use ednet_model::weights::{CHECKPOINT_WEIGHTS_FILE, load_weights, save_pytorch_safetensors};
use serde::{Deserialize, Serialize};

/// The training position and bookkeeping (`state.json`).
pub const STATE_FILE: &str = "state.json";
/// Adam's moments and step counts (burnpack).
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
/// The resolved configuration of the run.
pub const CONFIG_FILE: &str = "config.toml";
/// Version of the `state.json` layout.
pub const STATE_FORMAT: u32 = 1;

/// Why a checkpoint cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A file of the checkpoint is missing or malformed.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The weights could not be written or read.
    #[error(transparent)]
    Weights(#[from] ednet_model::weights::WeightsError),
    /// An atomic write failed.
    #[error(transparent)]
    Data(#[from] ednet_data::DataError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The best validation result so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestRecord {
    /// `epe` or `d1_all`.
    pub metric: String,
    /// Its value (lower is better).
    pub value: f64,
    /// The epoch it was reached at.
    pub epoch: usize,
}

/// Where training stands. Together with the seed (the loader's order and crops depend only
/// on seed, epoch and batch index) this is the whole random state of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingState {
    /// Layout version ([`STATE_FORMAT`]).
    pub format: u32,
    /// The epoch in progress or just finished (1-based; 0 before the first step).
    pub epoch: usize,
    /// Batches of `epoch` already trained on.
    pub batches_done: usize,
    /// Whether the end-of-epoch work (validation, epoch checkpoints) of `epoch` is done.
    pub epoch_complete: bool,
    /// Optimisation steps taken in the whole run.
    pub step: usize,
    /// The run's seed.
    pub seed: u64,
    /// The learning rate of the last step.
    pub lr: f64,
    /// Best validation so far.
    pub best: Option<BestRecord>,
    /// Lines of `metrics.jsonl` that belong to the run up to this checkpoint.
    pub metrics_lines: usize,
}

impl TrainingState {
    /// The state of a run before its first step.
    pub fn start(seed: u64) -> Self {
        TrainingState {
            format: STATE_FORMAT,
            epoch: 0,
            batches_done: 0,
            epoch_complete: true,
            step: 0,
            seed,
            lr: 0.0,
            best: None,
            metrics_lines: 0,
        }
    }

    /// The epoch and batch index where training continues.
    pub fn next_position(&self) -> (usize, usize) {
        if self.epoch_complete {
            (self.epoch + 1, 0)
        } else {
            (self.epoch, self.batches_done)
        }
    }
}

/// What a checkpoint holds besides the weights.
pub struct CheckpointContents<'a> {
    /// The network (saved in eval form, which syncs the batch-norm statistics).
    pub model: &'a EdNet,
    /// The optimiser, when the checkpoint must allow resuming.
    pub optimizer: Option<&'a ModuleOptimizer>,
    /// The training position.
    pub state: &'a TrainingState,
    /// The resolved configuration (TOML).
    pub config_toml: &'a str,
}

fn tmp_path(root: &Path, name: &str) -> PathBuf {
    root.join(format!(".{name}.tmp"))
}

fn old_path(root: &Path, name: &str) -> PathBuf {
    root.join(format!(".{name}.old"))
}

fn remove_dir_if_present(dir: &Path) -> Result<(), CheckpointError> {
    match std::fs::remove_dir_all(dir) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io_err(dir)(e)),
        _ => Ok(()),
    }
}

fn sync_file(path: &Path) -> Result<(), CheckpointError> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io_err(path))
}

/// Makes the renames inside `dir` durable (a no-op where directories cannot be opened).
fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Moves the complete directory `tmp` to `root/name`, keeping the previous one until the new
/// one is in place.
fn swap_into_place(root: &Path, name: &str, tmp: &Path) -> Result<PathBuf, CheckpointError> {
    let target = root.join(name);
    let old = old_path(root, name);
    if target.exists() {
        remove_dir_if_present(&old)?;
        std::fs::rename(&target, &old).map_err(io_err(&target))?;
    }
    std::fs::rename(tmp, &target).map_err(io_err(&target))?;
    sync_dir(root);
    remove_dir_if_present(&old)?;
    Ok(target)
}

/// Writes checkpoint `name` under `root` atomically and returns its directory.
pub fn write(
    root: &Path,
    name: &str,
    contents: &CheckpointContents,
) -> Result<PathBuf, CheckpointError> {
    std::fs::create_dir_all(root).map_err(io_err(root))?;
    let tmp = tmp_path(root, name);
    remove_dir_if_present(&tmp)?;
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let weights = tmp.join(CHECKPOINT_WEIGHTS_FILE);
    save_pytorch_safetensors(&contents.model.valid(), &weights)?;
    sync_file(&weights)?;
    if let Some(optimizer) = contents.optimizer {
        let path = tmp.join(OPTIMIZER_FILE);
        let bytes = optimizer
            .into_bytes()
            .map_err(|e| format!("{e:?}"))
            .and_then(|bytes| in_name_order(bytes).map_err(|e| e.to_string()))
            .map_err(|e| CheckpointError::Invalid {
                path: path.clone(),
                reason: format!("serialising the optimiser state: {e}"),
            })?;
        write_file_atomically(&path, &bytes)?;
    }
    write_file_atomically(&tmp.join(CONFIG_FILE), contents.config_toml.as_bytes())?;
    let state = serde_json::to_string_pretty(contents.state).expect("the state serialises");
    write_file_atomically(&tmp.join(STATE_FILE), state.as_bytes())?;
    sync_dir(&tmp);
    swap_into_place(root, name, &tmp)
}

/// A burnpack file's bytes with its tensors in name order. Burn writes an optimiser's
/// tensors in the iteration order of a hash map, which differs from one optimiser to the
/// next, so the same state would give other bytes in every run.
fn in_name_order(bytes: burn_pack::Bytes) -> Result<burn_pack::Bytes, burn_pack::Error> {
    let reader = burn_pack::Reader::from_bytes(bytes)?;
    let (scalars, metadata) = (reader.scalars().clone(), reader.metadata().clone());
    let mut tensors = reader.into_tensors()?;
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut writer = burn_pack::Writer::new(tensors);
    for (key, value) in &scalars {
        writer = writer.with_scalar(key, *value);
    }
    for (key, value) in &metadata {
        writer = writer.with_metadata(key, value);
    }
    writer.into_bytes()
}

/// Makes `root/to` a copy of the complete checkpoint `root/from` (hard links where the file
/// system allows: files of a checkpoint are never modified in place).
pub fn copy(root: &Path, from: &str, to: &str) -> Result<PathBuf, CheckpointError> {
    let source = root.join(from);
    let tmp = tmp_path(root, to);
    remove_dir_if_present(&tmp)?;
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    for entry in std::fs::read_dir(&source).map_err(io_err(&source))? {
        let entry = entry.map_err(io_err(&source))?;
        let dest = tmp.join(entry.file_name());
        if std::fs::hard_link(entry.path(), &dest).is_err() {
            std::fs::copy(entry.path(), &dest).map_err(io_err(&dest))?;
            sync_file(&dest)?;
        }
    }
    sync_dir(&tmp);
    swap_into_place(root, to, &tmp)
}

/// The complete checkpoint `name` under `root`: the directory itself, or the previous
/// version left by a process killed while replacing it. `None` when there is neither.
pub fn find(root: &Path, name: &str) -> Option<PathBuf> {
    [root.join(name), old_path(root, name)]
        .into_iter()
        .find(|dir| dir.join(STATE_FILE).is_file())
}

/// Reads `state.json` of a checkpoint directory.
pub fn read_state(dir: &Path) -> Result<TrainingState, CheckpointError> {
    let path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    let state: TrainingState =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Invalid {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    if state.format != STATE_FORMAT {
        return Err(CheckpointError::Invalid {
            path,
            reason: format!(
                "state format {} (this version reads {STATE_FORMAT})",
                state.format
            ),
        });
    }
    Ok(state)
}

/// Loads the weights of a checkpoint directory into `model`.
pub fn read_model(dir: &Path, model: EdNet) -> Result<EdNet, CheckpointError> {
    Ok(load_weights(model, dir)?.with_stable_param_ids())
}

/// Loads the optimiser state of a checkpoint directory into `optimizer`.
pub fn read_optimizer(
    dir: &Path,
    optimizer: ModuleOptimizer,
) -> Result<ModuleOptimizer, CheckpointError> {
    let path = dir.join(OPTIMIZER_FILE);
    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
    optimizer
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| CheckpointError::Invalid {
            path,
            reason: format!("not an optimiser state: {e:?}"),
        })
}

/// The name of the checkpoint kept for `epoch`.
pub fn epoch_name(epoch: usize) -> String {
    format!("epoch-{epoch:04}")
}

/// Removes all but the `keep` most recent `epoch-NNNN` checkpoints under `root`.
pub fn prune_epochs(root: &Path, keep: usize) -> Result<(), CheckpointError> {
    let mut epochs: Vec<(usize, PathBuf)> = std::fs::read_dir(root)
        .map_err(io_err(root))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let n = name.strip_prefix("epoch-")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    epochs.sort();
    let excess = epochs.len().saturating_sub(keep);
    for (_, dir) in epochs.into_iter().take(excess) {
        remove_dir_if_present(&dir)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake_checkpoint(dir: &Path, step: usize) {
        std::fs::create_dir_all(dir).unwrap();
        let mut state = TrainingState::start(3);
        state.step = step;
        std::fs::write(dir.join(STATE_FILE), serde_json::to_string(&state).unwrap()).unwrap();
        std::fs::write(dir.join("payload"), format!("step {step}")).unwrap();
    }

    #[test]
    fn a_kill_between_the_renames_leaves_the_previous_checkpoint() {
        let root = tempfile::tempdir().unwrap();
        let root = root.path();
        assert_eq!(find(root, "latest"), None);
        // Killed while building the temporary directory: nothing complete yet.
        std::fs::create_dir_all(tmp_path(root, "latest")).unwrap();
        assert_eq!(find(root, "latest"), None);
        // Killed after moving the old checkpoint aside, before the new one is in place.
        fake_checkpoint(&old_path(root, "latest"), 5);
        let found = find(root, "latest").unwrap();
        assert_eq!(read_state(&found).unwrap().step, 5);
        // The next write replaces the stale directories.
        fake_checkpoint(&tmp_path(root, "latest"), 6);
        swap_into_place(root, "latest", &tmp_path(root, "latest")).unwrap();
        assert_eq!(read_state(&find(root, "latest").unwrap()).unwrap().step, 6);
        assert!(!old_path(root, "latest").exists());
        assert!(!tmp_path(root, "latest").exists());
    }

    #[test]
    fn replacing_keeps_exactly_one_complete_version() {
        let root = tempfile::tempdir().unwrap();
        let root = root.path();
        for step in 1..=3 {
            let tmp = tmp_path(root, "latest");
            fake_checkpoint(&tmp, step);
            swap_into_place(root, "latest", &tmp).unwrap();
            let names: Vec<String> = std::fs::read_dir(root)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            assert_eq!(names, ["latest"]);
            assert_eq!(read_state(&root.join("latest")).unwrap().step, step);
        }
        copy(root, "latest", "best").unwrap();
        assert_eq!(
            std::fs::read_to_string(root.join("best/payload")).unwrap(),
            "step 3"
        );
        // Replacing latest afterwards leaves the copy intact.
        let tmp = tmp_path(root, "latest");
        fake_checkpoint(&tmp, 4);
        swap_into_place(root, "latest", &tmp).unwrap();
        assert_eq!(
            std::fs::read_to_string(root.join("best/payload")).unwrap(),
            "step 3"
        );
    }

    #[test]
    fn pruning_keeps_the_most_recent_epochs() {
        let root = tempfile::tempdir().unwrap();
        for epoch in [1, 2, 3, 10, 11] {
            fake_checkpoint(&root.path().join(epoch_name(epoch)), epoch);
        }
        fake_checkpoint(&root.path().join("best"), 0);
        prune_epochs(root.path(), 2).unwrap();
        let mut names: Vec<String> = std::fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["best", "epoch-0010", "epoch-0011"]);
    }

    #[test]
    fn a_malformed_state_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(STATE_FILE), "{\"format\": 1").unwrap();
        let err = read_state(dir.path()).unwrap_err().to_string();
        assert!(err.contains(STATE_FILE), "{err}");
        let mut state = TrainingState::start(0);
        state.format = 99;
        std::fs::write(
            dir.path().join(STATE_FILE),
            serde_json::to_string(&state).unwrap(),
        )
        .unwrap();
        let err = read_state(dir.path()).unwrap_err().to_string();
        assert!(err.contains("format 99"), "{err}");
    }

    #[test]
    fn positions_continue_after_complete_and_partial_epochs() {
        let mut s = TrainingState::start(0);
        assert_eq!(s.next_position(), (1, 0));
        s.epoch = 2;
        s.batches_done = 3;
        s.epoch_complete = false;
        assert_eq!(s.next_position(), (2, 3));
        s.epoch_complete = true;
        assert_eq!(s.next_position(), (3, 0));
    }
}
