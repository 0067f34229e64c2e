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
