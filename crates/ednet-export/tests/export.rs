//! The exported ONNX file against our own network: ONNX Runtime (through
//! `scripts/onnx_check.py`) must give `ednet-infer`'s prediction on a real photograph, for
//! every variant and at both ends of the supported operator sets; and `ednet-export` as a
//! user runs it.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::tensor::Device;
use ednet_data::image_io::{RgbImage, read_rgb};
use ednet_data::transforms::normalize_imagenet;
use ednet_eval::Predictor;
use ednet_export::{ExportOptions, export_onnx};
use ednet_model::weights::save_pytorch_safetensors;
use ednet_model::{EdNet, EdNetConfig, Variant};

/// The largest relative L2 distance between ONNX Runtime's disparity and ours.
const TOLERANCE: f64 = 1e-4;

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The `rows x cols` window at the top left of `image`.
fn crop(image: &RgbImage, rows: usize, cols: usize) -> RgbImage {
    let data = (0..rows)
        .flat_map(|y| image.data[y * image.width * 3..(y * image.width + cols) * 3].to_vec())
        .collect();
    RgbImage {
        width: cols,
        height: rows,
        data,
    }
}

fn write_floats(path: &Path, values: &[f32]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

/// `python3` when it can run the check: with `onnx`, `onnxruntime` and `numpy`. Without
/// them the check is skipped with a line saying why, except under `EDNET_REQUIRE_ONNX=1`
/// (CI), where their absence fails the test.
fn python_with_onnx_runtime() -> Option<&'static str> {
    let required = std::env::var("EDNET_REQUIRE_ONNX").is_ok_and(|v| v == "1");
    let skip = |why: &str| {
        assert!(!required, "EDNET_REQUIRE_ONNX=1 but {why}");
        eprintln!("ONNX Runtime check skipped: {why}");
        None
    };
    let probe = Command::new("python3")
        .args(["-c", "import onnx, onnxruntime, numpy"])
        .output();
    match probe {
        Err(_) => skip("no python3 on PATH"),
        Ok(o) if !o.status.success() => {
            skip("python3 lacks onnx, onnxruntime or numpy (pip install onnx onnxruntime numpy)")
        }
        Ok(_) => Some("python3"),
    }
}

#[test]
fn onnx_runtime_gives_our_prediction_for_every_variant() {
    let Some(python) = python_with_onnx_runtime() else {
        return;
    };
    let fixtures = repository().join("tests/fixtures/real-pair");
    // The real 160 x 90 pair, cropped to the largest multiple-of-64 window.
    let (h, w) = (64, 128);
    let left = crop(&read_rgb(fixtures.join("left.png")).unwrap(), h, w);
    let right = crop(&read_rgb(fixtures.join("right.png")).unwrap(), h, w);
    let dir = tempfile::tempdir().unwrap();
    let (left_path, right_path) = (dir.path().join("left.f32"), dir.path().join("right.f32"));
    write_floats(&left_path, &normalize_imagenet(&left));
    write_floats(&right_path, &normalize_imagenet(&right));
    let device = Device::flex();
    let mut cases = Vec::new();
    let opsets = Variant::ALL
        .iter()
        .map(|&v| (v, ednet_export::DEFAULT_OPSET))
        .chain([(Variant::F, 16), (Variant::F, 20)]);
    for (variant, opset) in opsets {
        let config = EdNetConfig::with_variant(variant);
        let model = EdNet::new_seeded(&config, &device, 11);
        let predictor = Predictor::from_model(model, config, device.clone());
        let ours = predictor.predict(&left, &right).unwrap();
        let options = ExportOptions {
            height: h,
            width: w,
            opset,
        };
        let bytes = export_onnx(predictor.model(), &options).unwrap();
        let stem = format!("{}-{opset}", variant.name());
        let model_path = dir.path().join(format!("{stem}.onnx"));
        std::fs::write(&model_path, bytes).unwrap();
        let expected = dir.path().join(format!("{stem}.f32"));
        write_floats(&expected, &ours.map().data);
        let paths = [&model_path, &left_path, &right_path, &expected];
        let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
        cases.push(format!("{},{h},{w}", names.join(",")));
    }
    let mut command = Command::new(python);
    command.arg(repository().join("scripts/onnx_check.py"));
    for case in &cases {
        command.args(["--case", case]);
    }
    let output = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "scripts/onnx_check.py failed: {stderr}"
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&output.stdout)
        .lines()
        .map(|line| serde_json::from_str(line).unwrap())
        .collect();
    assert_eq!(lines.len(), cases.len(), "{stderr}");
    for line in &lines {
        eprintln!("{line}");
        let distance = line["relative_l2"].as_f64().unwrap();
        assert!(distance <= TOLERANCE, "{line}");
    }
}

#[test]
fn the_binary_writes_a_file_and_names_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("w.safetensors");
    let config = EdNetConfig::with_variant(Variant::Na);
    save_pytorch_safetensors(&EdNet::new(&config, &Device::flex()), &weights).unwrap();
    let out = dir.path().join("deploy/model.onnx");
    let export = |extra: &[&str]| {
        let mut args = vec![
            "--weights",
            weights.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_ednet-export"))
            .args(&args)
            .output()
            .unwrap()
    };
    let o = export(&["--height", "64", "--width", "128", "--variant", "NA"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("EDNet-NA") && stderr.contains("[1, 64, 128]"),
        "{stderr}"
    );
    let bytes = std::fs::read(&out).unwrap();
    // A ModelProto starts with its IR version (field 1, varint) and names its producer.
    assert_eq!(bytes[0], 0x08);
    assert!(bytes.windows(12).any(|w| w == b"ednet-export"));
    for (extra, expected) in [
        (vec!["--height", "100", "--width", "128"], "--height 100"),
        (vec!["--height", "64", "--width", "0"], "--width 0"),
        (
            vec!["--height", "64", "--width", "64", "--opset", "13"],
            "--opset 13",
        ),
        // The file holds EDNet-NA's weights: F's layers are missing.
        (vec!["--height", "64", "--width", "64"], "w.safetensors"),
    ] {
        let o = export(&extra);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{extra:?} succeeded");
        assert!(stderr.contains(expected), "{extra:?}: {stderr}");
    }
}
