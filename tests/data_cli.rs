//! The `ednet-data` binary as a user runs it: exit codes, stdout, stderr.

use std::path::Path;
use std::process::{Command, Output};

fn ednet_data(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ednet-data"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn synth(layout: &str, out: &Path) {
    let o = ednet_data(&[
        "synth",
        "--layout",
        layout,
        "--out",
        out.to_str().unwrap(),
        "--pairs",
        "5",
        "--height",
        "32",
        "--width",
        "64",
        "--seed",
        "1",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
}

#[test]
fn synth_then_check_passes_and_json_is_machine_readable() {
    let dir = tempfile::tempdir().unwrap();
    for layout in ["sceneflow", "kitti2012", "kitti2015", "middlebury", "eth3d"] {
        let root = dir.path().join(layout);
        synth(layout, &root);
        let o = ednet_data(&[
            "check",
            "--layout",
            layout,
            "--root",
            root.to_str().unwrap(),
            "--json",
        ]);
        assert!(
            o.status.success(),
            "{layout}: {}{}",
            text(&o.stdout),
            text(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
        assert_eq!(v["ok"], true);
        let splits = v["splits"].as_object().unwrap();
        let total: u64 = splits
            .values()
            .map(|s| s["samples"].as_u64().unwrap())
            .sum();
        assert_eq!(total, if layout == "sceneflow" { 5 } else { 10 });
    }
    // The exact layouts of the two generalisation sets.
    let m = dir.path().join("middlebury");
    for f in [
        "im0.png",
        "im1.png",
        "calib.txt",
        "disp0GT.pfm",
        "mask0nocc.png",
    ] {
        assert!(m.join("trainingH/Scene00").join(f).is_file(), "{f}");
    }
    assert!(m.join("testH/Scene04/calib.txt").is_file());
    assert!(!m.join("testH/Scene04/disp0GT.pfm").exists());
    let e = dir.path().join("eth3d");
    assert!(e.join("two_view_training/scene_00/im0.png").is_file());
    assert!(
        e.join("two_view_training_gt/scene_00/disp0GT.pfm")
            .is_file()
    );
    assert!(
        e.join("two_view_training_gt/scene_00/mask0nocc.png")
            .is_file()
    );
    assert!(e.join("two_view_test/scene_01/im1.png").is_file());
}

#[test]
fn check_fails_and_names_a_missing_or_corrupt_file() {
    let dir = tempfile::tempdir().unwrap();
    synth("kitti2015", dir.path());
    let gt = dir.path().join("training/disp_occ_0/000002_10.png");
    std::fs::write(&gt, b"\x89PNG\r\n\x1a\nnot really").unwrap();
    std::fs::remove_file(dir.path().join("training/image_3/000003_10.png")).unwrap();
    let o = ednet_data(&[
        "check",
        "--layout",
        "kitti2015",
        "--root",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let out = text(&o.stdout);
    assert!(
        out.contains("missing:") && out.contains("image_3/000003_10.png"),
        "{out}"
    );
    assert!(
        out.contains("corrupt:") && out.contains("disp_occ_0/000002_10.png"),
        "{out}"
    );
}

#[test]
fn stats_prints_exactly_one_json_object() {
    let dir = tempfile::tempdir().unwrap();
    synth("kitti2015", dir.path());
    let file = dir.path().join("training/disp_noc_0/000001_10.png");
    let o = ednet_data(&["stats", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert_eq!(stdout.trim().lines().count(), 1);
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for key in ["width", "height", "channels", "valid", "min", "max", "mean"] {
        assert!(v.get(key).is_some(), "missing {key}: {stdout}");
    }
    assert_eq!(
        (
            v["width"].as_u64(),
            v["height"].as_u64(),
            v["channels"].as_u64()
        ),
        (Some(64), Some(32), Some(1))
    );
    // Cross-check with the library: valid = non-zero pixels.
    let map = ednet_data::disparity::read_disparity(&file).unwrap();
    let valid: Vec<f32> = map.data.iter().copied().filter(|&d| d != 0.0).collect();
    assert_eq!(v["valid"].as_u64().unwrap() as usize, valid.len());
    let mean = valid.iter().map(|&d| d as f64).sum::<f64>() / valid.len() as f64;
    assert!((v["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
}

#[test]
fn stats_on_bad_input_fails_on_stderr_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let rgb = dir.path().join("view.png");
    ednet_data::image_io::write_rgb_png(
        &rgb,
        &ednet_data::image_io::RgbImage {
            width: 2,
            height: 2,
            data: vec![9; 12],
        },
    )
    .unwrap();
    let truncated = dir.path().join("cut.pfm");
    std::fs::write(&truncated, b"Pf\n64 64\n-1\n\0\0\0\0").unwrap();
    for (file, reason) in [
        (rgb.to_str().unwrap().to_string(), "16-bit greyscale"),
        (truncated.to_str().unwrap().to_string(), "truncated"),
        (
            dir.path().join("absent.pfm").to_str().unwrap().to_string(),
            "absent.pfm",
        ),
    ] {
        let o = ednet_data(&["stats", &file]);
        assert!(!o.status.success());
        assert!(o.stdout.is_empty());
        let err = text(&o.stderr);
        assert!(
            err.contains(Path::new(&file).file_name().unwrap().to_str().unwrap())
                && err.contains(reason),
            "{err}"
        );
    }
}

/// `--json FILE` writes the report to the file (the table still goes to stdout), `--json -`
/// writes it to stdout alone, and the old bare `--json` still works with a warning.
#[test]
fn check_json_takes_a_path_or_a_dash_and_the_old_form_warns() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti2015");
    synth("kitti2015", &root);
    let report = dir.path().join("report.json");
    let base = [
        "check",
        "--layout",
        "kitti2015",
        "--root",
        root.to_str().unwrap(),
    ];
    let with = |extra: &[&str]| ednet_data(&[&base[..], extra].concat());

    let o = with(&["--json", report.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("OK: no problem found"));
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(file["ok"], true);

    let o = with(&["--json", "-"]);
    let stdout: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
    assert_eq!(stdout, file);
    assert!(!text(&o.stderr).contains("warning"));

    let o = with(&["--json"]);
    let old: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
    assert_eq!(old, file);
    assert!(text(&o.stderr).contains("--json -"), "{}", text(&o.stderr));
}

#[test]
fn augment_ops_apply_in_order_and_bad_ops_name_themselves() {
    use ednet_data::augment::ColorOp;
    use ednet_data::augment::geometry;
    use ednet_data::disparity::read_disparity;
    use ednet_data::image_io::read_rgb;

    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("sf");
    synth("sceneflow", &root);
    let left = root.join("FlyingThings3D/frames_finalpass/TRAIN/A/0000/left/0006.png");
    let right = root.join("FlyingThings3D/frames_finalpass/TRAIN/A/0000/right/0006.png");
    let disp = root.join("FlyingThings3D/disparity/TRAIN/A/0000/left/0006.pfm");
    let out = dir.path().join("out");
    let args = |ops: &str| {
        vec![
            "augment".to_string(),
            "--left".into(),
            left.display().to_string(),
            "--right".into(),
            right.display().to_string(),
            "--disp".into(),
            disp.display().to_string(),
            "--ops".into(),
            ops.into(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    let run = |ops: &str| {
        let a = args(ops);
        ednet_data(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let o = run("right:gamma=1.3, vflip");
    assert!(o.status.success(), "{}", text(&o.stderr));
    // The same two steps by the library: gamma on the right view only, then the flip.
    let (mut l, mut r) = (read_rgb(&left).unwrap(), read_rgb(&right).unwrap());
    let mut d = read_disparity(&disp).unwrap();
    ColorOp::Gamma.apply(&mut r, 1.3);
    geometry::flip_vertical(&mut l);
    geometry::flip_vertical(&mut r);
    geometry::flip_disparity_vertical(&mut d);
    assert_eq!(read_rgb(out.join("left.png")).unwrap(), l);
    assert_eq!(read_rgb(out.join("right.png")).unwrap(), r);
    assert_eq!(read_disparity(out.join("disp.pfm")).unwrap(), d);

    let o = run("scale=2:1.5");
    assert!(o.status.success(), "{}", text(&o.stderr));
    let scaled = read_disparity(out.join("disp.pfm")).unwrap();
    assert_eq!((scaled.width, scaled.height), (128, 48));

    let o = run("gamma=1.1, sharpen=2");
    assert!(!o.status.success());
    let err = text(&o.stderr);
    assert!(
        err.contains("unknown op `sharpen=2`") && err.contains("eraser=X:Y:W:H"),
        "{err}"
    );
}

#[test]
fn augment_grid_draws_the_presets_rows_from_a_training_config() {
    let dir = tempfile::tempdir().unwrap();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml");
    let grid = dir.path().join("grid.png");
    let o = ednet_data(&[
        "augment",
        "--config",
        config.to_str().unwrap(),
        "--preset",
        "aanet",
        "--samples",
        "3",
        "--seed",
        "2",
        "--grid",
        grid.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let picture = ednet_data::image_io::read_rgb(&grid).unwrap();
    // smoke.toml crops 64 x 128: three tiles of 128 and two gaps of 4; three rows of 64.
    assert_eq!((picture.width, picture.height), (3 * 128 + 8, 3 * 64 + 8));
}
