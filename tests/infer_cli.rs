//! `ednet-infer` as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

use burn::tensor::Device;
use ednet_data::disparity::read_disparity;
use ednet_data::image_io::{RgbImage, read_rgb, write_rgb_png};
use ednet_data::synth::render_pair;
use ednet_model::weights::save_pytorch_safetensors;
use ednet_model::{EdNet, EdNetConfig};

pub(crate) fn infer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ednet-infer"))
        .args(args)
        .output()
        .expect("the binary runs")
}

pub(crate) fn setup(dir: &Path, height: usize, width: usize) -> (String, String, String) {
    let weights = dir.join("weights.safetensors");
    save_pytorch_safetensors(
        &EdNet::new(&EdNetConfig::default(), &Device::flex()),
        &weights,
    )
    .unwrap();
    let pair = render_pair(5, width, height);
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    write_rgb_png(&l, &pair.left).unwrap();
    write_rgb_png(&r, &pair.right).unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    (s(&weights), s(&l), s(&r))
}

#[test]
fn writes_pfm_kitti_png_and_colour_png_at_the_input_size() {
    let dir = tempfile::tempdir().unwrap();
    // 70 x 130 is not a multiple of 64: the pair is padded to 128 x 192 and cropped back.
    let (weights, left, right) = setup(dir.path(), 70, 130);
    let prefix = dir.path().join("out/pred");
    let o = infer(&[
        "--weights",
        &weights,
        "--left",
        &left,
        "--right",
        &right,
        "--out",
        prefix.to_str().unwrap(),
        "--threads",
        "2",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pfm = read_disparity(dir.path().join("out/pred.pfm")).unwrap();
    assert_eq!((pfm.width, pfm.height), (130, 70));
    assert!(pfm.data.iter().all(|d| d.is_finite() && *d >= 0.0));
    let png = read_disparity(dir.path().join("out/pred.png")).unwrap();
    assert_eq!((png.width, png.height), (130, 70));
    for (a, b) in png.data.iter().zip(&pfm.data) {
        assert!((a - b.max(1.0 / 256.0)).abs() <= 1.0 / 256.0 + 1e-6);
    }
    let color = read_rgb(dir.path().join("out/pred-color.png")).unwrap();
    assert_eq!((color.width, color.height), (130, 70));
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, left, right) = setup(dir.path(), 64, 64);
    let small_path = dir.path().join("small.png");
    write_rgb_png(
        &small_path,
        &RgbImage {
            width: 32,
            height: 32,
            data: vec![0; 32 * 32 * 3],
        },
    )
    .unwrap();
    let out = dir.path().join("o");
    let out = out.to_str().unwrap();
    let small = small_path.to_str().unwrap();
    // The valid command line with some arguments replaced or added.
    let with = |changes: &[(&str, &str)]| -> Vec<String> {
        let mut args: Vec<(String, String)> = [
            ("--weights", weights.as_str()),
            ("--left", &left),
            ("--right", &right),
            ("--out", out),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        for (key, value) in changes {
            match args.iter_mut().find(|(k, _)| k == key) {
                Some(entry) => entry.1 = value.to_string(),
                None => args.push((key.to_string(), value.to_string())),
            }
        }
        args.into_iter().flat_map(|(k, v)| [k, v]).collect()
    };
    let cases = vec![
        (with(&[("--right", small)]), "must have one size"),
        (
            with(&[("--weights", "nope.safetensors")]),
            "nope.safetensors",
        ),
        (with(&[("--left", "missing.png")]), "missing.png"),
        (
            with(&[("--backend", "tpu")]),
            "invalid value 'tpu' for '--backend",
        ),
        (with(&[("--variant", "NS")]), "unexpected: conv_compress"),
        (with(&[("--max-disp", "100")]), "multiple of 8"),
    ];
    for (args, expected) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = infer(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(expected), "{args:?}: {err}");
    }
    if !cfg!(feature = "wgpu-untuned") {
        let args = with(&[("--backend", "wgpu")]);
        let o = infer(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(String::from_utf8_lossy(&o.stderr).contains("not compiled"));
    }
}

#[test]
fn folders_and_globs_of_pairs_are_matched_by_file_name() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, _, _) = setup(dir.path(), 64, 64);
    for (name, (h, w), seed) in [("a.png", (64, 96), 1), ("b.png", (70, 64), 2)] {
        let pair = render_pair(seed, w, h);
        write_rgb_png(dir.path().join("left").join(name), &pair.left).unwrap();
        write_rgb_png(dir.path().join("right").join(name), &pair.right).unwrap();
    }
    let left_dir = dir.path().join("left");
    let right_dir = dir.path().join("right");
    let glob = format!("{}/*.png", left_dir.display());
    for (left, out) in [
        (left_dir.display().to_string(), "by-folder"),
        (glob, "by-glob"),
    ] {
        let out_dir = dir.path().join(out);
        let o = infer(&[
            "--weights",
            &weights,
            "--left",
            &left,
            "--right",
            right_dir.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let a = read_disparity(out_dir.join("a.pfm")).unwrap();
        let b = read_disparity(out_dir.join("b.pfm")).unwrap();
        assert_eq!((a.width, a.height, b.width, b.height), (96, 64, 64, 70));
        assert!(out_dir.join("b-color.png").is_file() && out_dir.join("a.png").is_file());
    }
    // A left view without its right view is named.
    std::fs::remove_file(right_dir.join("b.png")).unwrap();
    let o = infer(&[
        "--weights",
        &weights,
        "--left",
        left_dir.to_str().unwrap(),
        "--right",
        right_dir.to_str().unwrap(),
        "--out",
        dir.path().join("x").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("b.png") && err.contains("no right view"),
        "{err}"
    );
}

/// `--checkpoint` is another name for `--weights`, `--variant` takes the paper's names with
/// or without `EDNet-`, and `--help` lists the backends and variants.
#[test]
fn weights_aliases_and_typed_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, left, right) = setup(dir.path(), 64, 64);
    let run = |weights_flag: &str, variant: &str, out: &str| {
        let prefix = dir.path().join(out);
        let o = infer(&[
            weights_flag,
            &weights,
            "--left",
            &left,
            "--right",
            &right,
            "--out",
            prefix.to_str().unwrap(),
            "--variant",
            variant,
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        read_disparity(dir.path().join(format!("{out}.pfm")))
            .unwrap()
            .data
    };
    assert_eq!(
        run("--weights", "F", "a"),
        run("--checkpoint", "EDNet-F", "b")
    );
    let help = String::from_utf8_lossy(&infer(&["--help"]).stdout).into_owned();
    assert!(help.contains("flex, ndarray, wgpu, vulkan, cuda"), "{help}");
    assert!(help.contains("NRS, NRCo, NR, NA, NS, F"), "{help}");
    let o = infer(&[
        "--weights",
        &weights,
        "--left",
        &left,
        "--right",
        &right,
        "--out",
        "x",
        "--variant",
        "G",
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("NRS"));
}

/// A checkpoint directory builds the network from its own `config.toml`: another
/// `error_maps_at` or variant than the defaults is honoured, and a contradicting flag is an
/// error naming both values.
#[test]
fn a_checkpoint_directory_brings_its_own_network_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let (_, left, right) = setup(dir.path(), 64, 128);
    let config = EdNetConfig {
        variant: ednet_model::Variant::Ns,
        error_maps_at: vec![0],
        ..EdNetConfig::default()
    };
    let device = Device::flex();
    let model = EdNet::new_seeded(&config, &device, 3);
    let checkpoint = dir.path().join("checkpoint");
    std::fs::create_dir_all(&checkpoint).unwrap();
    save_pytorch_safetensors(&model, &checkpoint.join("model.safetensors")).unwrap();
    std::fs::write(
        checkpoint.join("config.toml"),
        "[dataset]\nkind = \"sceneflow\"\nroot = \"x\"\n\
         [model]\nvariant = \"NS\"\nerror_maps_at = [0]\n[train]\nepochs = 1\n",
    )
    .unwrap();
    let prefix = dir.path().join("pred");
    let run = |flags: &[&str]| {
        let mut args = vec![
            "--weights",
            checkpoint.to_str().unwrap(),
            "--left",
            &left,
            "--right",
            &right,
            "--out",
            prefix.to_str().unwrap(),
        ];
        args.extend_from_slice(flags);
        infer(&args)
    };
    let o = run(&[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ours = read_disparity(dir.path().join("pred.pfm")).unwrap();
    let expected = ednet_eval::inference::predict_pair(
        &model,
        &read_rgb(&left).unwrap(),
        &read_rgb(&right).unwrap(),
        &device,
    )
    .unwrap();
    assert_eq!(ours.data, expected.data);
    // The same weights in a network with error maps at every scale predict otherwise.
    let defaults = ednet_model::weights::load_weights(
        EdNet::new(
            &EdNetConfig::with_variant(ednet_model::Variant::Ns),
            &device,
        ),
        &checkpoint,
    )
    .unwrap();
    let other = ednet_eval::inference::predict_pair(
        &defaults,
        &read_rgb(&left).unwrap(),
        &read_rgb(&right).unwrap(),
        &device,
    )
    .unwrap();
    assert_ne!(other.data, expected.data);
    for (flag, value, names) in [
        ("--variant", "F", ["--variant F", "\"NS\""]),
        ("--max-disp", "96", ["--max-disp 96", "max_disp = 192"]),
    ] {
        let o = run(&[flag, value]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{flag} {value} accepted");
        for name in names {
            assert!(err.contains(name) && err.contains("config.toml"), "{err}");
        }
    }
}

/// A folder run reads each pair ahead of the network: every frame's prediction is the one
/// the library gives for that frame, a bad frame stops the run with its name after the
/// earlier frames' outputs (and the JSON report of them) are written, and the run reports
/// its speed.
#[test]
fn a_stream_of_pairs_is_predicted_in_order_and_reports_its_speed() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, _, _) = setup(dir.path(), 64, 64);
    let predictor =
        ednet_eval::Predictor::load(&weights, ednet_backend::device::BackendKind::Flex).unwrap();
    let (left_dir, right_dir) = (dir.path().join("left"), dir.path().join("right"));
    let mut expected = Vec::new();
    for (i, name) in ["a", "b", "c"].iter().enumerate() {
        let pair = render_pair(10 + i as u64, 64, 64);
        write_rgb_png(left_dir.join(format!("{name}.png")), &pair.left).unwrap();
        write_rgb_png(right_dir.join(format!("{name}.png")), &pair.right).unwrap();
        expected.push(predictor.predict(&pair.left, &pair.right).unwrap());
    }
    let run = |out: &str| {
        let json = dir.path().join(format!("{out}.json"));
        let o = infer(&[
            "--weights",
            &weights,
            "--left",
            left_dir.to_str().unwrap(),
            "--right",
            right_dir.to_str().unwrap(),
            "--out",
            dir.path().join(out).to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]);
        (o, json)
    };
    let (o, json) = run("all");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    for (name, want) in ["a", "b", "c"].iter().zip(&expected) {
        let got = read_disparity(dir.path().join(format!("all/{name}.pfm"))).unwrap();
        assert_eq!(&got.data, &want.map().data, "{name}");
    }
    assert!(
        err.contains("3 pairs in ") && err.contains("pairs per second"),
        "{err}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let summary = &report["summary"];
    assert_eq!(summary["pairs"], 3);
    let per_pair = summary["mean_ms_per_pair"].as_f64().unwrap();
    let network = summary["mean_network_ms_per_pair"].as_f64().unwrap();
    let seconds = summary["seconds"].as_f64().unwrap();
    assert!(network > 0.0 && network <= per_pair, "{summary}");
    let rate = summary["pairs_per_second"].as_f64().unwrap();
    assert!((rate * seconds - 3.0).abs() < 1e-9, "{summary}");
    // A corrupt second frame: the first frame's outputs are written, the run names the file.
    std::fs::write(left_dir.join("b.png"), b"\x89PNG\r\n\x1a\n truncated").unwrap();
    let (o, json) = run("broken");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a corrupt frame was accepted");
    assert!(err.contains("b.png"), "{err}");
    // The report keeps the frame that was written and says why the run stopped.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["pairs"].as_array().unwrap().len(), 1, "{report}");
    assert_eq!(report["summary"]["pairs"], 1);
    assert!(
        report["error"].as_str().unwrap().contains("b.png"),
        "{report}"
    );
    let first = read_disparity(dir.path().join("broken/a.pfm")).unwrap();
    assert_eq!(first.data, expected[0].map().data);
    assert!(!dir.path().join("broken/c.pfm").exists());
}
