//! Key layout, export / import round trips and refusal of mismatched checkpoints.

use std::collections::BTreeMap;

use burn::tensor::{Device, Tensor, TensorData};
use ednet_model::summary::tensors;
use ednet_model::weights::{
    WeightsError, burn_to_pytorch_key, load_pytorch_weights, pytorch_to_burn_key,
    save_pytorch_safetensors,
};
use ednet_model::{EdNet, EdNetConfig, Variant};

use crate::common::reference_keys;

#[test]
fn every_variants_tensors_map_to_the_public_keys_with_their_shapes_and_back() {
    for variant in Variant::ALL {
        let model = EdNet::new(&EdNetConfig::with_variant(variant), &Device::flex());
        let ours: BTreeMap<String, Vec<usize>> = tensors(&model)
            .into_iter()
            .map(|t| {
                let key = burn_to_pytorch_key(&t.path);
                assert_eq!(
                    pytorch_to_burn_key(&key),
                    t.path,
                    "round trip of {}",
                    t.path
                );
                (key, t.shape)
            })
            .collect();
        let reference: BTreeMap<String, Vec<usize>> = reference_keys(variant)
            .into_iter()
            .filter(|(k, _)| !k.ends_with("num_batches_tracked"))
            .collect();
        assert_eq!(ours, reference, "EDNet-{}", variant.name());
    }
    // The spec's own listing of EDNet-F: 400 keys, 56 of them BN num_batches_tracked.
    let f = reference_keys(Variant::F);
    assert_eq!(f.len(), 400);
    assert_eq!(
        f.keys()
            .filter(|k| k.ends_with("num_batches_tracked"))
            .count(),
        56
    );
}

#[test]
fn the_variants_differ_from_ednet_f_exactly_in_their_modules() {
    let f = reference_keys(Variant::F);
    let keys = |v| {
        reference_keys(v)
            .into_keys()
            .collect::<std::collections::BTreeSet<_>>()
    };
    // No-residual variants: no res_submodule_*, and the three direct heads instead.
    for v in [Variant::Nrs, Variant::NrCo, Variant::Nr] {
        let k = keys(v);
        assert!(!k.iter().any(|k| k.starts_with("res_submodule")), "{v:?}");
        for head in ["disp2.weight", "disp1.weight", "disp0.weight"] {
            assert!(k.contains(head), "{v:?} lacks {head}");
        }
    }
    // NA: EDNet-F's keys without the attention ones (its hourglass keys are the same names).
    let na = keys(Variant::Na);
    let f_without_attention: std::collections::BTreeSet<_> = f
        .keys()
        .filter(|k| !k.contains(".attention."))
        .cloned()
        .collect();
    assert_eq!(na, f_without_attention);
    let na_shapes = reference_keys(Variant::Na);
    assert_eq!(
        na_shapes["res_submodule_2.conv1.0.weight"],
        vec![64, 74, 3, 3]
    );
    assert_eq!(
        na_shapes["res_submodule_0.conv2.0.weight"],
        vec![64, 64, 3, 3]
    );
}

fn small_input(device: &Device) -> (Tensor<4>, Tensor<4>) {
    let n: usize = 3 * 64 * 128;
    let left: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let right: Vec<f32> = (0..n)
        .map(|i| ((i * 104729) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    (
        Tensor::from_data(TensorData::new(left, [1, 3, 64, 128]), device),
        Tensor::from_data(TensorData::new(right, [1, 3, 64, 128]), device),
    )
}

#[test]
fn export_then_import_reproduces_the_network_exactly() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ednet.safetensors");
    let original = EdNet::new(&EdNetConfig::default(), &device);
    save_pytorch_safetensors(&original, &path).unwrap();
    // The file is in the public layout, with num_batches_tracked for PyTorch's strict loading.
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    names.sort();
    let mut expected: Vec<String> = reference_keys(Variant::F).into_keys().collect();
    expected.sort();
    assert_eq!(names, expected);

    let fresh = EdNet::new(&EdNetConfig::default(), &device);
    let loaded = load_pytorch_weights(fresh, &path).unwrap();
    let (l, r) = small_input(&device);
    let a = original.forward(l.clone(), r.clone()).into_data();
    let b = loaded.forward(l, r).into_data();
    assert_eq!(a, b);
}

#[test]
fn a_checkpoint_of_another_variant_is_refused_with_the_offending_keys() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.safetensors");
    save_pytorch_safetensors(&EdNet::new(&EdNetConfig::default(), &device), &path).unwrap();
    let err = load_pytorch_weights(
        EdNet::new(&EdNetConfig::with_variant(Variant::Ns), &device),
        &path,
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, WeightsError::Mismatch { .. }));
    assert!(msg.contains("f.safetensors"), "{msg}");
    assert!(
        msg.contains("unexpected: conv_compress.conv1.weight"),
        "{msg}"
    );
    assert!(
        msg.contains(
            "wrong shape: conv3_1.conv1.weight is [256, 80, 3, 3], expected [256, 56, 3, 3]"
        ),
        "{msg}"
    );
    // The other way round: keys missing from the file.
    let ns_path = dir.path().join("ns.safetensors");
    save_pytorch_safetensors(
        &EdNet::new(&EdNetConfig::with_variant(Variant::Ns), &device),
        &ns_path,
    )
    .unwrap();
    let msg = load_pytorch_weights(EdNet::new(&EdNetConfig::default(), &device), &ns_path)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("missing: conv3d.0.0.weight (expected shape [32, 64, 3, 3, 3])"),
        "{msg}"
    );
}

#[test]
fn unreadable_files_are_errors_naming_them() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.pth");
    std::fs::write(&garbage, b"not a pickle").unwrap();
    for path in [
        garbage,
        dir.path().join("absent.safetensors"),
        dir.path().join("weights.bin"),
    ] {
        let msg = load_pytorch_weights(EdNet::new(&EdNetConfig::default(), &device), &path)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains(path.file_name().unwrap().to_str().unwrap()),
            "{msg}"
        );
    }
}
