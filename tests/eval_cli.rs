//! `ednet-eval` as a user runs it: saved predictions against ground truth, a checkpoint on
//! a dataset split (against an independent loop over the same predictions), and KITTI
//! submissions.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use burn::tensor::Device;
use ednet_data::dataset::{DatasetSpec, Split};
use ednet_data::disparity::{DisparityMap, read_disparity, write_disparity};
use ednet_data::image_io::read_rgb;
use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};
use ednet_eval::inference::predict_pair;
use ednet_model::weights::{load_weights, save_pytorch_safetensors};
use ednet_model::{EdNet, EdNetConfig};

fn eval(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ednet-eval"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn map(width: usize, data: &[f32]) -> DisparityMap {
    DisparityMap {
        width,
        height: data.len() / width,
        data: data.to_vec(),
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn saved_predictions_are_matched_by_name_across_formats() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, pred) = (dir.path().join("gt"), dir.path().join("pred"));
    // Image a: PFM ground truth with a hole (0) and an out-of-range pixel, KITTI PNG prediction.
    write_disparity(gt.join("a.pfm"), &map(2, &[10.0, 0.0, 200.0, 40.0])).unwrap();
    write_disparity(pred.join("a.png"), &map(2, &[12.0, 5.0, 5.0, 40.5])).unwrap();
    // Image b (in a sub-folder): KITTI PNG ground truth, PFM prediction.
    write_disparity(gt.join("sub/b.png"), &map(2, &[20.0, 50.0])).unwrap();
    write_disparity(pred.join("sub/b.pfm"), &map(2, &[24.0, 50.0])).unwrap();
    let out = dir.path().join("m.json");
    let o = eval(&["--pred", s(&pred), "--gt", s(&gt), "--json", s(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&out);
    // `--json -`: the same object on stdout, instead of the table.
    let o = eval(&["--pred", s(&pred), "--gt", s(&gt), "--json", "-"]);
    let mut stdout: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // Everything but the process's own peak memory.
    let mut same = m.clone();
    for v in [&mut stdout, &mut same] {
        v.as_object_mut().unwrap().remove("peak_rss_mb");
    }
    assert_eq!(stdout, same);
    // Valid pixels: a 10 (e 2), a 40 (e 0.5), b 20 (e 4), b 50 (e 0): EPE 6.5 / 4.
    assert_eq!(m["pixels"], 4);
    assert_eq!(m["images"], 2);
    assert!((m["epe"].as_f64().unwrap() - 1.625).abs() < 1e-9, "{m}");
    assert!((m["bad1"].as_f64().unwrap() - 50.0).abs() < 1e-9);
    assert!((m["bad3"].as_f64().unwrap() - 25.0).abs() < 1e-9);
    // e 4 > 3 and > 5 % of 20: one D1 outlier of 4.
    assert!((m["d1_all"].as_f64().unwrap() - 25.0).abs() < 1e-9);
    assert_eq!(m["per_image"][0]["name"], "a");
    assert_eq!(m["per_image"][1]["name"], "sub/b");
    assert!((m["per_image"][1]["epe"].as_f64().unwrap() - 2.0).abs() < 1e-9);

    // A ground-truth file without prediction: an error naming it, or counted.
    write_disparity(gt.join("c.pfm"), &map(1, &[5.0])).unwrap();
    let o = eval(&["--pred", s(&pred), "--gt", s(&gt)]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("c.pfm") && err.contains("--allow-missing"),
        "{err}"
    );
    let o = eval(&[
        "--pred",
        s(&pred),
        "--gt",
        s(&gt),
        "--allow-missing",
        "--json",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&out)["missing"], 1);
    assert_eq!(json(&out)["images"], 2);

    // A prediction of the wrong size names both files.
    write_disparity(pred.join("c.pfm"), &map(2, &[5.0, 5.0])).unwrap();
    let o = eval(&["--pred", s(&pred), "--gt", s(&gt)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("c.pfm") && err.contains("(2, 1)"),
        "{err}"
    );
}

fn random_weights(dir: &Path) -> PathBuf {
    let weights = dir.join("weights.safetensors");
    let model = EdNet::new_seeded(&EdNetConfig::default(), &Device::flex(), 11);
    save_pytorch_safetensors(&model, &weights).unwrap();
    weights
}

#[test]
fn a_checkpoint_on_a_split_matches_an_independent_loop() {
    let dir = tempfile::tempdir().unwrap();
    let weights = random_weights(dir.path());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/tiny-sceneflow");
    let config = dir.path().join("eval.toml");
    std::fs::write(
        &config,
        format!(
            "[dataset]\nkind = \"sceneflow\"\nroot = {:?}\n[train]\nepochs = 1\n",
            root.display().to_string()
        ),
    )
    .unwrap();
    let (out, csv, vis) = (
        dir.path().join("m.json"),
        dir.path().join("m.csv"),
        dir.path().join("vis"),
    );
    let o = eval(&[
        "--checkpoint",
        s(&weights),
        "--config",
        s(&config),
        "--split",
        "test",
        "--json",
        s(&out),
        "--csv",
        s(&csv),
        "--visualize",
        "1",
        "--vis-dir",
        s(&vis),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&out);

    // The same predictions, metrics by a plain loop.
    let samples = DatasetSpec::Sceneflow {
        root: root.clone(),
        pass: Default::default(),
        exclude: None,
    }
    .index(Split::Test)
    .unwrap();
    let device = Device::flex();
    let model = load_weights(EdNet::new(&EdNetConfig::default(), &device), &weights).unwrap();
    let (mut sum, mut pixels, mut over3) = (0.0f64, 0u64, 0u64);
    for sample in &samples {
        let left = read_rgb(&sample.left).unwrap();
        let right = read_rgb(&sample.right).unwrap();
        let pred = predict_pair(&model, &left, &right, &device).unwrap();
        let gt = read_disparity(sample.disparity.as_ref().unwrap()).unwrap();
        assert_eq!((pred.width, pred.height), (gt.width, gt.height));
        for (d, g) in pred.data.iter().zip(&gt.data) {
            if g.is_finite() && *g > 0.0 && *g < 192.0 {
                let e = f64::from((d - g).abs());
                sum += e;
                pixels += 1;
                over3 += u64::from(e > 3.0);
            }
        }
    }
    assert_eq!(m["images"], samples.len());
    assert_eq!(m["pixels"], pixels);
    let epe = sum / pixels as f64;
    assert!(
        (m["epe"].as_f64().unwrap() - epe).abs() < 1e-6 * epe,
        "{m} vs {epe}"
    );
    let bad3 = 100.0 * over3 as f64 / pixels as f64;
    assert!((m["bad3"].as_f64().unwrap() - bad3).abs() < 1e-9);
    assert_eq!(m["per_image"].as_array().unwrap().len(), samples.len());
    assert!(m["mean_time_ms"].as_f64().unwrap() > 0.0);
    assert!(m["peak_rss_mb"].as_f64().unwrap() > 0.0);
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv.lines().count(), samples.len() + 1);
    // One error panel, twice the image in each direction.
    let panels: Vec<_> = std::fs::read_dir(&vis).unwrap().collect();
    assert_eq!(panels.len(), 1);
    let panel = read_rgb(panels[0].as_ref().unwrap().path()).unwrap();
    let left = read_rgb(&samples[0].left).unwrap();
    assert_eq!(
        (panel.width, panel.height),
        (2 * left.width, 2 * left.height)
    );

    // A config typo is refused with its name.
    std::fs::write(
        &config,
        "[dataset]\nkind = \"sceneflow\"\nroot = \"x\"\n[trian]\n",
    )
    .unwrap();
    let o = eval(&["--checkpoint", s(&weights), "--config", s(&config)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("trian"), "{err}");
}

#[test]
fn kitti_submissions_follow_the_devkit_layout_at_exact_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let weights = random_weights(dir.path());
    for (layout, benchmark, prefix) in [
        (SynthLayout::Kitti2015, "kitti2015", "disp_0/"),
        (SynthLayout::Kitti2012, "kitti2012", ""),
    ] {
        let root = dir.path().join(benchmark);
        write_tree(&SynthRequest {
            layout,
            out: root.clone(),
            pairs: 2,
            height: 70,
            width: 150,
            seed: 4,
        })
        .unwrap();
        let out = dir.path().join(format!("{benchmark}-submission"));
        let o = eval(&[
            "--submit",
            benchmark,
            "--checkpoint",
            s(&weights),
            "--root",
            s(&root),
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let year = if benchmark == "kitti2015" {
            ednet_data::dataset::KittiYear::K2015
        } else {
            ednet_data::dataset::KittiYear::K2012
        };
        let tests = ednet_data::dataset::index_kitti(
            &root,
            year,
            ednet_data::dataset::KittiSplit::Test,
            Default::default(),
        )
        .unwrap();
        assert_eq!(tests.len(), 2);
        let mut written = Vec::new();
        for sample in &tests {
            let name = format!("{prefix}{}.png", sample.name);
            let pred = read_disparity(out.join(&name)).unwrap();
            assert_eq!((pred.width, pred.height), (150, 70), "{name}");
            // Every pixel is a prediction (no 0 = "missing" in the devkit's encoding).
            assert!(pred.data.iter().all(|&d| d >= 1.0 / 256.0));
            written.push(name);
        }
        let mut files: Vec<String> = walk(&out)
            .iter()
            .map(|p| p.strip_prefix(&out).unwrap().display().to_string())
            .collect();
        files.sort();
        written.sort();
        assert_eq!(files, written);
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files.extend(walk(&path));
        } else {
            files.push(path);
        }
    }
    files
}

#[test]
fn kitti_predictions_are_evaluated_under_the_devkit_protocol() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti2015");
    write_tree(&SynthRequest {
        layout: SynthLayout::Kitti2015,
        out: root.clone(),
        pairs: 3,
        height: 40,
        width: 90,
        seed: 11,
    })
    .unwrap();
    let samples = ednet_data::dataset::index_kitti(
        &root,
        ednet_data::dataset::KittiYear::K2015,
        ednet_data::dataset::KittiSplit::TrainAll,
        Default::default(),
    )
    .unwrap();
    // Exact predictions (the ground truth itself, holes where it has none).
    let exact = dir.path().join("exact");
    std::fs::create_dir_all(&exact).unwrap();
    // All-hole predictions: the devkit leaves -1 everywhere, an error of gt + 1.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (mut error_sum, mut pixels) = (0.0f64, 0usize);
    for sample in &samples {
        let gt_path = sample.disparity.as_ref().unwrap();
        std::fs::copy(gt_path, exact.join(format!("{}.png", sample.name))).unwrap();
        let gt = read_disparity(gt_path).unwrap();
        let holes = map(gt.width, &vec![-5.0; gt.data.len()]);
        write_disparity(empty.join(format!("{}.pfm", sample.name)), &holes).unwrap();
        for &g in gt.data.iter().filter(|&&g| g > 0.0) {
            error_sum += f64::from(g) + 1.0;
            pixels += 1;
        }
    }
    let run = |pred: &Path, out: &str| {
        let out = dir.path().join(out);
        let o = eval(&[
            "--pred",
            s(pred),
            "--dataset",
            "kitti2015",
            "--root",
            s(&root),
            "--json",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        json(&out)
    };
    let j = run(&exact, "exact.json");
    assert_eq!(j["benchmark"], "kitti2015");
    assert_eq!(j["images"], 3);
    for key in ["d1_bg", "d1_fg", "d1_all", "epe"] {
        assert_eq!(j[key], 0.0, "{key}: {j}");
        assert_eq!(j["noc"][key], 0.0, "noc {key}: {j}");
    }
    assert_eq!(j["density"], 100.0);
    let j = run(&empty, "empty.json");
    assert_eq!(j["density"], 0.0);
    let epe = j["epe"].as_f64().unwrap();
    let expected = error_sum / pixels as f64;
    assert!(
        (epe - expected).abs() < 1e-6 * expected,
        "{epe} vs {expected}"
    );
    assert_eq!(j["d1_all"], 100.0);
    // A missing prediction is an error naming the file expected.
    std::fs::remove_file(exact.join(format!("{}.png", samples[1].name))).unwrap();
    let o = eval(&[
        "--pred",
        s(&exact),
        "--dataset",
        "kitti2015",
        "--root",
        s(&root),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains(&samples[1].name),
        "{err}"
    );
}

#[test]
fn a_checkpoint_on_a_kitti_config_reports_what_its_saved_predictions_report() {
    let dir = tempfile::tempdir().unwrap();
    let weights = random_weights(dir.path());
    let root = dir.path().join("kitti2015");
    write_tree(&SynthRequest {
        layout: SynthLayout::Kitti2015,
        out: root.clone(),
        pairs: 2,
        height: 40,
        width: 90,
        seed: 5,
    })
    .unwrap();
    let config = dir.path().join("kitti.toml");
    std::fs::write(
        &config,
        format!(
            "[dataset]\nkind = \"kitti2015\"\nroot = {:?}\n[train]\nepochs = 1\n",
            root.display().to_string()
        ),
    )
    .unwrap();
    let from_checkpoint = dir.path().join("checkpoint.json");
    let o = eval(&[
        "--checkpoint",
        s(&weights),
        "--config",
        s(&config),
        "--split",
        "train_all",
        "--json",
        s(&from_checkpoint),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The same network's predictions saved as PFM, evaluated as files.
    let device = Device::flex();
    let model = load_weights(EdNet::new(&EdNetConfig::default(), &device), &weights).unwrap();
    let samples = DatasetSpec::Kitti2015 {
        root: root.clone(),
        ground_truth: Default::default(),
    }
    .index(Split::TrainAll)
    .unwrap();
    let pred_dir = dir.path().join("pred");
    std::fs::create_dir_all(&pred_dir).unwrap();
    for sample in &samples {
        let (l, r) = (
            read_rgb(&sample.left).unwrap(),
            read_rgb(&sample.right).unwrap(),
        );
        let prediction = predict_pair(&model, &l, &r, &device).unwrap();
        write_disparity(pred_dir.join(format!("{}.pfm", sample.name)), &prediction).unwrap();
    }
    let from_files = dir.path().join("files.json");
    let o = eval(&[
        "--pred",
        s(&pred_dir),
        "--dataset",
        "kitti2015",
        "--root",
        s(&root),
        "--json",
        s(&from_files),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (json(&from_checkpoint), json(&from_files));
    for key in ["d1_bg", "d1_fg", "d1_all", "epe", "density"] {
        let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
        assert!(
            (x - y).abs() <= 1e-6 * y.abs().max(1.0),
            "{key}: {x} vs {y}"
        );
        let (x, y) = (
            a["noc"][key].as_f64().unwrap(),
            b["noc"][key].as_f64().unwrap(),
        );
        assert!(
            (x - y).abs() <= 1e-6 * y.abs().max(1.0),
            "noc {key}: {x} vs {y}"
        );
    }
    assert_eq!(a["density"], 100.0);
}

/// Middlebury and ETH3D: bad 2.0 / bad 1.0 and EPE on noc (`mask0nocc == 255`) and on all
/// pixels with finite ground truth, per image then averaged over images, against a loop
/// over the same files.
#[test]
fn middlebury_and_eth3d_predictions_are_averaged_over_images() {
    let dir = tempfile::tempdir().unwrap();
    for (layout, name, tau) in [
        (SynthLayout::Middlebury, "middlebury", 2.0f64),
        (SynthLayout::Eth3d, "eth3d", 1.0),
    ] {
        let root = dir.path().join(name);
        write_tree(&SynthRequest {
            layout,
            out: root.clone(),
            pairs: 3,
            height: 32,
            width: 48,
            seed: 2,
        })
        .unwrap();
        let spec = if name == "middlebury" {
            DatasetSpec::Middlebury {
                root: root.clone(),
                resolution: None,
            }
        } else {
            DatasetSpec::Eth3d { root: root.clone() }
        };
        let samples = spec.index(Split::TrainAll).unwrap();
        assert_eq!(samples.len(), 3);
        let pred_dir = dir.path().join(format!("{name}-pred"));
        std::fs::create_dir_all(&pred_dir).unwrap();
        // Per image: (bad, epe) on all and on noc, from an independent loop.
        let mut expected = [0.0f64; 4];
        for (k, sample) in samples.iter().enumerate() {
            let gt = read_disparity(sample.disparity.as_ref().unwrap()).unwrap();
            let (_, _, mask) =
                ednet_data::image_io::read_gray8_png(sample.evaluation.noc_mask.as_ref().unwrap())
                    .unwrap();
            // Errors that differ per pixel and image: 0, 0.7, 1.4, ... cycling to 3.5.
            let pred: Vec<f32> = gt
                .data
                .iter()
                .enumerate()
                .map(|(i, &g)| {
                    if g.is_finite() {
                        g + 0.7 * ((i + k) % 6) as f32
                    } else {
                        0.0
                    }
                })
                .collect();
            write_disparity(
                pred_dir.join(format!("{}.pfm", sample.name)),
                &map(gt.width, &pred),
            )
            .unwrap();
            for (region, noc) in [(0, false), (2, true)] {
                let errors: Vec<f64> = (0..gt.data.len())
                    .filter(|&i| gt.data[i].is_finite() && (!noc || mask[i] == 255))
                    .map(|i| f64::from((pred[i] - gt.data[i]).abs()))
                    .collect();
                let n = errors.len() as f64;
                expected[region] +=
                    100.0 * errors.iter().filter(|&&e| e > tau).count() as f64 / n / 3.0;
                expected[region + 1] += errors.iter().sum::<f64>() / n / 3.0;
            }
        }
        let out = dir.path().join(format!("{name}.json"));
        let o = eval(&[
            "--pred",
            s(&pred_dir),
            "--dataset",
            name,
            "--root",
            s(&root),
            "--json",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j = json(&out);
        let bad = if name == "middlebury" { "bad2" } else { "bad1" };
        let keys = [
            format!("{bad}_all"),
            "epe_all".to_string(),
            format!("{bad}_noc"),
            "epe_noc".to_string(),
        ];
        for (key, want) in keys.iter().zip(expected) {
            let got = j[key]
                .as_f64()
                .unwrap_or_else(|| panic!("{name} {key}: {j}"));
            assert!(
                (got - want).abs() < 1e-4 * want.max(1.0),
                "{name} {key}: {got} vs {want}"
            );
        }
    }
}
