//! Weights in the public PyTorch layout: import from `.pth` / `.pt` (optionally nested under
//! `state_dict`, optionally `module.`-prefixed) and `.safetensors`, export to `.safetensors`.
//!
//! Burn module paths and PyTorch keys differ only where PyTorch uses `nn.Sequential`
//! indices; [`burn_to_pytorch_key`] and [`pytorch_to_burn_key`] translate both ways. Imports
//! are strict: a file whose keys or shapes differ from the chosen variant is refused with
//! the list of offending keys. BN `num_batches_tracked` entries are ignored on import and
//! written as 0 on export (so that PyTorch's strict `load_state_dict` accepts the file).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::LazyLock;

use burn_store::{ModuleSnapshot, ModuleStore, PytorchStore, SafetensorsStore};
use ednet_data::fs::write_file_atomically;
use regex::Regex;

use crate::model::EdNet;

/// Why weights could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file could not be read or parsed.
    #[error("{path}: cannot read weights: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The file's tensors do not match the network.
    #[error("{path}: the weights do not match this EDNet variant:{details}")]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// Missing, unexpected and wrongly shaped keys, one per line.
        details: String,
    },
    /// The file could not be written.
    #[error("{path}: cannot write weights: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// The key map: `(Burn path piece, PyTorch key piece)`, the only place where the two names
/// differ (PyTorch's `nn.Sequential` indices). A piece is literal text with placeholders
/// that match one path segment: `{res}` a residual module (`res_submodule_N`), `{up}` an
/// `upconvN`, `{conv}` a `convN`, `{redir}` a `redirN`. A piece starting with `^` matches at
/// the start of a key, any other at a segment boundary. Both directions are generated from
/// this one table.
const KEY_MAP: &[(&str, &str)] = &[
    ("^conv1.conv.", "^conv1.0."),
    ("^{up}.conv.", "^{up}.0."),
    (".shortcut.conv.", ".shortcut.0."),
    (".shortcut.bn.", ".shortcut.1."),
    ("^conv3d.block1.conv.", "^conv3d.0.0."),
    ("^conv3d.block1.bn.", "^conv3d.0.1."),
    ("^conv3d.block2.conv.", "^conv3d.2.0."),
    ("^conv3d.block2.bn.", "^conv3d.2.1."),
    ("^conv3d.project.", "^conv3d.4."),
    (".attention.reduce.conv.", ".attention.attention_value.0."),
    (".attention.reduce.bn.", ".attention.attention_value.1."),
    (".attention.mix.conv.", ".attention.attention_value.3."),
    (".attention.mix.bn.", ".attention.attention_value.4."),
    (".attention.project.", ".attention.attention_value.6."),
    ("^{res}.hourglass.{conv}.conv.", "^{res}.{conv}.0."),
    ("^{res}.hourglass.{conv}.bn.", "^{res}.{conv}.1."),
    ("^{res}.hourglass.{redir}.", "^{res}.{redir}.0."),
    ("^{res}.hourglass.res.", "^{res}.res."),
];

/// The placeholders of [`KEY_MAP`] and the segments they match.
const PLACEHOLDERS: [(&str, &str); 4] = [
    ("res", r"res_submodule_\d+"),
    ("up", r"upconv\d+"),
    ("conv", r"conv\d+"),
    ("redir", r"redir\d+"),
];

/// Compiled rules of one direction: a pattern and its replacement.
type Rules = Vec<(Regex, String)>;

/// The regular expression and the replacement text of a [`KEY_MAP`] piece.
fn compile_piece(piece: &str) -> (String, String) {
    let (anchor, mut rest) = match piece.strip_prefix('^') {
        Some(rest) => ("^", rest),
        None => ("", piece),
    };
    let (mut pattern, mut replacement) = (anchor.to_string(), String::new());
    while let Some(open) = rest.find('{') {
        let close = open + rest[open..].find('}').expect("a closed placeholder");
        let name = &rest[open + 1..close];
        let segment = PLACEHOLDERS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| *s)
            .expect("a known placeholder");
        pattern.push_str(&regex::escape(&rest[..open]));
        pattern.push_str(&format!("(?P<{name}>{segment})"));
        replacement.push_str(&rest[..open].replace('$', "$$"));
        replacement.push_str(&format!("${{{name}}}"));
        rest = &rest[close + 1..];
    }
    pattern.push_str(&regex::escape(rest));
    replacement.push_str(rest);
    (pattern, replacement)
}

/// The rules rewriting the first column of [`KEY_MAP`] into the second (`forward`) or back.
fn compile_rules(forward: bool) -> Rules {
    KEY_MAP
        .iter()
        .map(|&(burn, pytorch)| {
            let (from, to) = if forward {
                (burn, pytorch)
            } else {
                (pytorch, burn)
            };
            let (pattern, _) = compile_piece(from);
            let (_, replacement) = compile_piece(to);
            (Regex::new(&pattern).expect("a valid key rule"), replacement)
        })
        .collect()
}

static BURN_TO_PYTORCH: LazyLock<Rules> = LazyLock::new(|| compile_rules(true));
static PYTORCH_TO_BURN: LazyLock<Rules> = LazyLock::new(|| compile_rules(false));

fn apply_rules(rules: &Rules, key: &str) -> String {
    let mut out = key.to_string();
    for (pattern, replacement) in rules {
        out = pattern.replace(&out, replacement.as_str()).into_owned();
    }
    out
}

/// The PyTorch state-dict key of a Burn module path (e.g. `conv1.conv.weight` ->
/// `conv1.0.weight`).
pub fn burn_to_pytorch_key(path: &str) -> String {
    apply_rules(&BURN_TO_PYTORCH, path)
}

/// The Burn module path of a PyTorch state-dict key (the inverse of [`burn_to_pytorch_key`]).
pub fn pytorch_to_burn_key(key: &str) -> String {
    apply_rules(&PYTORCH_TO_BURN, key)
}

/// Nesting levels under which training scripts store the state dict next to other entries
/// (optimizer state, epoch, ...).
const STATE_DICT_NESTINGS: [&str; 2] = ["state_dict.", "model_state_dict."];

/// Keeps the network's tensors of a file and strips the wrappers real checkpoints carry: a
/// `state_dict` nesting level (whose siblings, such as optimizer state, are ignored) and the
/// `module.` prefix of `DataParallel`.
fn strip_wrappers(keys: impl Iterator<Item = String>) -> Vec<(String, String)> {
    let keys: Vec<String> = keys.collect();
    let nesting = STATE_DICT_NESTINGS
        .into_iter()
        .find(|n| keys.iter().any(|k| k.starts_with(n)));
    keys.into_iter()
        .filter_map(|key| {
            let inner = match nesting {
                Some(n) => key.strip_prefix(n)?.to_string(),
                None => key.clone(),
            };
            let inner = inner.strip_prefix("module.").unwrap_or(&inner).to_string();
            Some((key, inner))
        })
        .collect()
}

/// The file formats weights can be read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WeightsFormat {
    Pytorch,
    Safetensors,
}

fn format_of(path: &Path) -> Result<WeightsFormat, WeightsError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("pth" | "pt" | "tar" | "ckpt") => Ok(WeightsFormat::Pytorch),
        Some("safetensors") => Ok(WeightsFormat::Safetensors),
        _ => Err(WeightsError::Read {
            path: path.to_path_buf(),
            reason: "unknown weights format: expected .pth, .pt or .safetensors".into(),
        }),
    }
}

/// Reads every tensor of a weights file, keyed by its PyTorch key without wrappers.
fn read_tensors(path: &Path) -> Result<BTreeMap<String, burn_pack::Tensor>, WeightsError> {
    let read_err = |reason: String| WeightsError::Read {
        path: path.to_path_buf(),
        reason,
    };
    if !path.is_file() {
        return Err(read_err("no such file".into()));
    }
    let raw = match format_of(path)? {
        WeightsFormat::Pytorch => {
            let mut store = PytorchStore::from_file(path).map_indices_contiguous(false);
            store
                .get_all_tensors()
                .map_err(|e| read_err(e.to_string()))?
                .clone()
        }
        WeightsFormat::Safetensors => {
            let mut store = SafetensorsStore::from_file(path).map_indices_contiguous(false);
            store
                .get_all_tensors()
                .map_err(|e| read_err(e.to_string()))?
                .clone()
        }
    };
    let mut raw = raw;
    Ok(strip_wrappers(raw.keys().cloned())
        .into_iter()
        .filter_map(|(original, key)| {
            let mut tensor = raw.remove(&original)?;
            tensor.name = key.clone();
            Some((key, tensor))
        })
        .collect())
}

/// Loads weights in the public PyTorch layout into `model` (which fixes the variant),
/// including BN running statistics. Refuses files whose keys or shapes differ.
pub fn load_pytorch_weights(model: EdNet, path: &Path) -> Result<EdNet, WeightsError> {
    load_pytorch_module(model, path, "")
}

/// Loads a PyTorch-layout file into any part of the network: `key_prefix` is the part's
/// path in [`EdNet`] (e.g. `res_submodule_1.`), absent from the file's keys. Strict like
/// [`load_pytorch_weights`].
pub fn load_pytorch_module<M: ModuleSnapshot>(
    module: M,
    path: &Path,
    key_prefix: &str,
) -> Result<M, WeightsError> {
    let file = read_tensors(path)?;
    // Collecting and replacing lazily initialised parameters draws their initial values from
    // the process's generator: one thread at a time, so that a network seeded on another
    // thread meanwhile stays the seed's.
    ednet_backend::random::exclusive_draws(|| apply_tensors(module, file, path, key_prefix))
}

/// The strict key and shape check of [`load_pytorch_module`], then the tensors applied.
fn apply_tensors<M: ModuleSnapshot>(
    mut module: M,
    file: BTreeMap<String, burn_pack::Tensor>,
    path: &Path,
    key_prefix: &str,
) -> Result<M, WeightsError> {
    let to_file_key = |burn_path: &str| {
        let key = burn_to_pytorch_key(&format!("{key_prefix}{burn_path}"));
        key.strip_prefix(key_prefix).unwrap_or(&key).to_string()
    };
    let to_burn_path = |file_key: &str| {
        let path = pytorch_to_burn_key(&format!("{key_prefix}{file_key}"));
        path.strip_prefix(key_prefix).unwrap_or(&path).to_string()
    };
    let expected: BTreeMap<String, Vec<usize>> = module
        .collect(None, None, true)
        .into_iter()
        .map(|t| (to_file_key(&t.name), t.shape.to_vec()))
        .collect();
    let mut problems = Vec::new();
    for (key, shape) in &expected {
        match file.get(key) {
            None => problems.push(format!("missing: {key} (expected shape {shape:?})")),
            Some(t) if t.shape.to_vec() != *shape => problems.push(format!(
                "wrong shape: {key} is {:?}, expected {shape:?}",
                t.shape.to_vec()
            )),
            Some(_) => {}
        }
    }
    for key in file.keys() {
        if !expected.contains_key(key) && !key.ends_with(".num_batches_tracked") {
            problems.push(format!("unexpected: {key}"));
        }
    }
    if !problems.is_empty() {
        let shown = problems.len().min(40);
        let mut details: String = problems[..shown]
            .iter()
            .map(|p| format!("\n  {p}"))
            .collect();
        if problems.len() > shown {
            details.push_str(&format!("\n  ... and {} more", problems.len() - shown));
        }
        return Err(WeightsError::Mismatch {
            path: path.to_path_buf(),
            details,
        });
    }
    let tensors = file
        .into_iter()
        .filter(|(key, _)| expected.contains_key(key))
        .map(|(key, mut t)| {
            t.name = to_burn_path(&key);
            t
        })
        .collect();
    let result = module.apply(tensors, None, None, true);
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(WeightsError::Mismatch {
            path: path.to_path_buf(),
            details: format!("\n{result}"),
        });
    }
    Ok(module)
}

/// Serialises `model` as safetensors bytes in the public PyTorch layout.
pub fn pytorch_safetensors_bytes(model: &EdNet) -> Result<Vec<u8>, String> {
    let mut buffers: Vec<(String, Vec<usize>, safetensors::Dtype, Vec<u8>)> = Vec::new();
    for t in model.collect(None, None, true) {
        let key = burn_to_pytorch_key(&t.name);
        let shape = t.shape.to_vec();
        if t.dtype != burn::tensor::DType::F32 {
            return Err(format!(
                "{key}: only float32 weights are exported, found {:?}",
                t.dtype
            ));
        }
        let bytes = t.to_bytes().map_err(|e| format!("{key}: {e}"))?.to_vec();
        if key.ends_with(".running_var") {
            let counter = key.replace(".running_var", ".num_batches_tracked");
            buffers.push((
                counter,
                vec![],
                safetensors::Dtype::I64,
                0i64.to_le_bytes().to_vec(),
            ));
        }
        buffers.push((key, shape, safetensors::Dtype::F32, bytes));
    }
    let views = buffers
        .iter()
        .map(|(k, shape, dtype, data)| {
            safetensors::tensor::TensorView::new(*dtype, shape.clone(), data)
                .map(|v| (k.clone(), v))
                .map_err(|e| format!("{k}: {e}"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let metadata = HashMap::from([("format".to_string(), "pt".to_string())]);
    safetensors::serialize(views, Some(metadata)).map_err(|e| e.to_string())
}

/// Writes `model` to a `.safetensors` file in the public PyTorch layout, atomically
/// (temporary file, fsync, rename).
pub fn save_pytorch_safetensors(model: &EdNet, path: &Path) -> Result<(), WeightsError> {
    let write_err = |reason: String| WeightsError::Write {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = pytorch_safetensors_bytes(model).map_err(write_err)?;
    write_file_atomically(path, &bytes).map_err(|e| write_err(e.to_string()))
}

/// The file name of the network's weights inside a checkpoint directory of ours.
pub const CHECKPOINT_WEIGHTS_FILE: &str = "model.safetensors";

/// Loads weights from a PyTorch file (`.pth` / `.pt`), a `.safetensors` file in the public
/// layout, or a checkpoint directory of ours (its `model.safetensors`).
pub fn load_weights(model: EdNet, path: &Path) -> Result<EdNet, WeightsError> {
    if path.is_dir() {
        let inner = path.join(CHECKPOINT_WEIGHTS_FILE);
        if !inner.is_file() {
            return Err(WeightsError::Read {
                path: path.to_path_buf(),
                reason: format!("a checkpoint directory must contain {CHECKPOINT_WEIGHTS_FILE}"),
            });
        }
        return load_pytorch_weights(model, &inner);
    }
    load_pytorch_weights(model, path)
}
