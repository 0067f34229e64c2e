//! Numerical agreement with an independent PyTorch implementation
//! (`scripts/pytorch_reference.py`): eval-mode outputs for the same weights and inputs, and
//! the batch-norm running statistics after training-mode steps.
//!
//! The residual-module fixtures are committed (`tests/fixtures`; the training-step one from
//! `--block residual-train`). The whole-network fixture
//! is 290 MB, so it is generated on demand:
//!
//! ```sh
//! python3 scripts/pytorch_reference.py --out target/pytorch-fixture
//! cargo test -p ednet-model --test integration pytorch_reference:: -- --ignored
//! python3 scripts/pytorch_reference.py --out target/pytorch-fixture --verify-export
//! ```
//!
//! Another variant: `--variant NA` for the script and `EDNET_PYTORCH_VARIANT=NA` for the test.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use ednet_model::blocks::residual::{ResidualKind, ResidualSpec};
use ednet_model::weights::{burn_to_pytorch_key, load_pytorch_module, load_pytorch_weights};
use ednet_model::{EdNet, EdNetConfig, Variant};

fn read_io(path: &Path) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, view.shape().to_vec(), values)
        })
        .collect()
}

fn get<const D: usize>(
    io: &[(String, Vec<usize>, Vec<f32>)],
    name: &str,
    device: &Device,
) -> Tensor<D> {
    let (_, shape, values) = io
        .iter()
        .find(|(n, _, _)| n == name)
        .unwrap_or_else(|| panic!("no {name}"));
    Tensor::from_data(TensorData::new(values.clone(), shape.clone()), device)
}

fn relative_l2(ours: Tensor<4>, reference: Tensor<4>) -> f64 {
    let a = ours
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap();
    let b = reference
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap();
    assert_eq!(a.len(), b.len());
    let num: f64 = a
        .iter()
        .zip(&b)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum();
    let den: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (num / den).sqrt()
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn check_residual_module(kind: ResidualKind, prefix: &str) {
    let device = Device::flex();
    let module = ResidualSpec {
        scale: 1,
        feature_channels: 32,
        kind,
        error_map: true,
    }
    .init(&device);
    // The same key translation and strict checks as whole checkpoints.
    let module = load_pytorch_module(
        module,
        &fixtures().join(format!("{prefix}_weights.safetensors")),
        "res_submodule_1.",
    )
    .unwrap();
    let io = read_io(&fixtures().join(format!("{prefix}_io.safetensors")));
    let out = module.forward(
        get(&io, "left", &device),
        get(&io, "right", &device),
        get(&io, "up", &device),
        get(&io, "feature", &device),
    );
    let err = relative_l2(out, get(&io, "residual", &device));
    assert!(err < 1e-5, "{kind:?}: relative L2 error {err}");
}

/// Four training-mode forward passes of the residual module (8 batch-norm layers), the
/// steps alternating between two thread pools: every running mean and variance afterwards
/// is PyTorch's after the same steps.
#[test]
fn running_statistics_after_training_steps_agree_with_pytorch() {
    use burn_store::ModuleSnapshot;
    let device = Device::flex().autodiff();
    let module = ResidualSpec {
        scale: 1,
        feature_channels: 32,
        kind: ResidualKind::Attention,
        error_map: true,
    }
    .init(&device);
    let prefix = "res_submodule_1.";
    let module = load_pytorch_module(
        module,
        &fixtures().join("residual_weights.safetensors"),
        prefix,
    )
    .unwrap();
    let io = read_io(&fixtures().join("residual_train_steps.safetensors"));
    let pools: Vec<rayon::ThreadPool> = (0..2)
        .map(|_| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap()
        })
        .collect();
    for step in 0..4 {
        pools[step % 2].install(|| {
            let out = module.forward(
                get(&io, &format!("left{step}"), &device),
                get(&io, &format!("right{step}"), &device),
                get(&io, &format!("up{step}"), &device),
                get(&io, &format!("feature{step}"), &device),
            );
            let _ = out.sum().backward();
        });
    }
    // Read as checkpoints read them: from the evaluation-mode copy.
    let mut compared = 0;
    for t in burn::module::Module::valid(&module).collect(None, None, true) {
        let key = burn_to_pytorch_key(&format!("{prefix}{}", t.name));
        let key = key.strip_prefix(prefix).unwrap();
        if !(key.ends_with(".running_mean") || key.ends_with(".running_var")) {
            continue;
        }
        let ours: Vec<f32> = t
            .to_bytes()
            .unwrap()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let (_, _, reference) = io
            .iter()
            .find(|(n, _, _)| *n == format!("after.{key}"))
            .unwrap_or_else(|| panic!("no after.{key} in the fixture"));
        let n = ours.len();
        let err = relative_l2(
            Tensor::from_data(TensorData::new(ours, [1, 1, 1, n]), &Device::flex()),
            Tensor::from_data(
                TensorData::new(reference.clone(), [1, 1, 1, n]),
                &Device::flex(),
            ),
        );
        assert!(err < 1e-5, "{key}: relative L2 error {err}");
        compared += 1;
    }
    assert_eq!(compared, 16, "8 layers' means and variances");
}

#[test]
fn the_residual_module_agrees_with_pytorch() {
    check_residual_module(ResidualKind::Attention, "residual");
}

/// EDNet-NA's module: the public code's `res_submodule` with `res_type = 'normal'`, in its
/// own key layout (`scripts/pytorch_reference.py --block residual --res-type normal`).
#[test]
fn the_normal_residual_module_agrees_with_pytorch() {
    check_residual_module(ResidualKind::Normal, "normal_residual");
}

#[test]
#[ignore = "needs the 290 MB fixture of scripts/pytorch_reference.py in target/pytorch-fixture"]
fn the_whole_network_agrees_with_pytorch_from_pth_and_safetensors() {
    let dir = std::env::var("EDNET_PYTORCH_FIXTURE")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/pytorch-fixture")
        });
    // The variant the fixture was written for (`--variant`), F unless told.
    let variant: Variant = std::env::var("EDNET_PYTORCH_VARIANT")
        .map(|v| v.parse().unwrap())
        .unwrap_or_default();
    let device = Device::flex();
    let io = read_io(&dir.join("io.safetensors"));
    for file in ["weights.pth", "weights.safetensors"] {
        let model = load_pytorch_weights(
            EdNet::new(&EdNetConfig::with_variant(variant), &device),
            &dir.join(file),
        )
        .unwrap();
        let out = model.forward_multiscale(get(&io, "left", &device), get(&io, "right", &device));
        for (name, ours) in [
            ("pr0", out.full),
            ("pr1", out.half),
            ("pr2", out.quarter),
            ("pr3", out.eighth),
        ] {
            let err = relative_l2(ours, get(&io, name, &device));
            println!("{file} {name}: relative L2 error {err:.3e}");
            assert!(err < 1e-4, "{file} {name}: relative L2 error {err}");
        }
        if file == "weights.pth" {
            // For `scripts/pytorch_reference.py --verify-export`: PyTorch loads this strictly.
            ednet_model::weights::save_pytorch_safetensors(
                &model,
                &dir.join("exported.safetensors"),
            )
            .unwrap();
        }
    }
}
