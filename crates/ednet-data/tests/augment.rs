//! The augmentation against independent references: torchvision's colour ops on PIL images
//! of a real photograph (fixtures of `scripts/make_augment_fixtures.py`), a real KITTI 2015
//! ground truth for the sparse scale, index loops for the flips, and the presets' definitions
//! over 10,000 draws; and the loader's determinism with augmentation on.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use ednet_data::augment::config::Preset;
use ednet_data::augment::{Augmentation, ColorOp, Draw, StereoViews, geometry};
use ednet_data::dataset::{DatasetSpec, Pass, Split};
use ednet_data::disparity::{DisparityMap, read_kitti_disparity};
use ednet_data::image_io::{RgbImage, read_rgb};
use ednet_data::loader::{Batch, BatchLoader, LoaderConfig};
use ednet_data::seed::rng_for;
use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/augment")
        .join(name)
}

/// The colour cases of the fixture: each a list of (operation, factor).
fn colour_cases() -> Vec<Vec<(ColorOp, f64)>> {
    let text = std::fs::read_to_string(fixture("colour_cases.json")).unwrap();
    let meta: serde_json::Value = serde_json::from_str(&text).unwrap();
    meta["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|case| {
            case.as_array()
                .unwrap()
                .iter()
                .map(|step| {
                    let op = ColorOp::from_name(step[0].as_str().unwrap()).unwrap();
                    (op, step[1].as_f64().unwrap())
                })
                .collect()
        })
        .collect()
}

#[test]
fn colour_ops_equal_torchvision_on_pil_images_of_a_photograph() {
    let photo = read_rgb(fixture("colour.png")).unwrap();
    let expected = read_rgb(fixture("colour_expected.png")).unwrap();
    let cases = colour_cases();
    let band = photo.data.len();
    assert_eq!(expected.data.len(), band * cases.len());
    for (k, case) in cases.iter().enumerate() {
        let mut image = photo.clone();
        for &(op, factor) in case {
            op.apply(&mut image, factor);
        }
        let want = &expected.data[k * band..(k + 1) * band];
        let diffs: Vec<u8> = image
            .data
            .iter()
            .zip(want)
            .map(|(a, b)| a.abs_diff(*b))
            .collect();
        let within_one = diffs.iter().filter(|&&d| d <= 1).count() as f64 / band as f64;
        let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / band as f64;
        let exact = diffs.iter().filter(|&&d| d == 0).count();
        // The bounds (>= 99.5 % within one level; a chain's mean <= 0.75), and the
        // integer arithmetic makes it exact: every value equal.
        assert!(
            within_one >= 0.995,
            "{case:?}: {within_one} within one level"
        );
        assert!(mean <= 0.75, "{case:?}: mean difference {mean}");
        assert_eq!(
            exact, band,
            "{case:?}: {exact} of {band} values equal (mean {mean})"
        );
    }
    // The photograph has colour (the hue cases move most values).
    let moved = photo
        .data
        .iter()
        .zip(&expected.data[6 * band..7 * band])
        .filter(|(a, b)| a != b)
        .count();
    assert!(moved > band / 2, "hue moved only {moved} values");
}

fn ramp_image(width: usize, height: usize, salt: usize) -> RgbImage {
    RgbImage {
        width,
        height,
        data: (0..width * height * 3)
            .map(|i| ((i * 7 + salt) % 256) as u8)
            .collect(),
    }
}

fn ramp_map(width: usize, height: usize, salt: f32) -> DisparityMap {
    DisparityMap {
        width,
        height,
        data: (0..width * height).map(|i| i as f32 * 0.5 + salt).collect(),
    }
}

#[test]
fn flips_move_every_value_where_index_loops_put_it() {
    let (w, h) = (7, 5);
    let views = StereoViews {
        left: ramp_image(w, h, 0),
        right: ramp_image(w, h, 3),
        disparity: Some(ramp_map(w, h, 1.0)),
        right_disparity: Some(ramp_map(w, h, 100.0)),
        sparse: false,
    };
    let px =
        |im: &RgbImage, x: usize, y: usize| im.data[(y * w + x) * 3..(y * w + x) * 3 + 3].to_vec();
    let at = |m: &DisparityMap, x: usize, y: usize| m.data[y * w + x];

    let mut flipped = views.clone();
    let vflip = Draw {
        vflip: true,
        ..Draw::default()
    };
    vflip.finish(&mut flipped).unwrap();
    let mut mirrored = views.clone();
    let hflip = Draw {
        hflip: true,
        ..Draw::default()
    };
    hflip.finish(&mut mirrored).unwrap();
    for y in 0..h {
        for x in 0..w {
            let (fy, fx) = (h - 1 - y, w - 1 - x);
            assert_eq!(px(&flipped.left, x, y), px(&views.left, x, fy));
            assert_eq!(px(&flipped.right, x, y), px(&views.right, x, fy));
            let (d, d0) = (
                flipped.disparity.as_ref().unwrap(),
                views.disparity.as_ref().unwrap(),
            );
            assert_eq!(at(d, x, y), at(d0, x, fy));
            // Mirrored: the new left view is the old right one, mirrored, with its ground truth.
            assert_eq!(px(&mirrored.left, x, y), px(&views.right, fx, y));
            assert_eq!(px(&mirrored.right, x, y), px(&views.left, fx, y));
            let (m, r0) = (
                mirrored.disparity.as_ref().unwrap(),
                views.right_disparity.as_ref().unwrap(),
            );
            assert_eq!(at(m, x, y), at(r0, fx, y));
        }
    }
    let mut no_right = views.clone();
    no_right.right_disparity = None;
    let err = hflip.finish(&mut no_right).unwrap_err();
    assert!(
        err.contains("augment.hflip") && err.contains("right view"),
        "{err}"
    );
}

#[test]
fn sparse_scaling_of_a_kitti_ground_truth_moves_values_and_never_invents_any() {
    let gt = read_kitti_disparity(fixture("kitti_gt.png")).unwrap();
    let valid = |m: &DisparityMap| m.data.iter().filter(|d| **d > 0.0).count();
    let input_valid = valid(&gt);
    let input_density = input_valid as f64 / gt.data.len() as f64;
    assert!(input_density > 0.3, "{input_density}");
    for (sx, sy) in [
        (1.32, 1.32),
        (1.0, 1.0),
        (1.5, 1.1),
        (0.87, 0.87),
        (1.2, 0.9),
    ] {
        let factor = sx as f32;
        let scaled_values: BTreeSet<u32> = gt
            .data
            .iter()
            .filter(|d| **d > 0.0)
            .map(|d| (d * factor).to_bits())
            .collect();
        let out = geometry::resize_sparse_disparity(&gt, sx, sy);
        let (w, h) = geometry::scaled_size(gt.width, gt.height, sx, sy);
        assert_eq!((out.width, out.height), (w, h));
        for (i, d) in out.data.iter().enumerate() {
            assert!(
                *d == 0.0 || scaled_values.contains(&d.to_bits()),
                "scale {sx} x {sy}: output {d} at {i} is not {sx} x an input value"
            );
        }
        let out_valid = valid(&out);
        assert!(
            out_valid <= input_valid,
            "{sx} x {sy}: {out_valid} > {input_valid}"
        );
        let density = out_valid as f64 / out.data.len() as f64;
        if sx >= 1.0 && sy >= 1.0 {
            assert!(density <= input_density, "{sx} x {sy}: density {density}");
        }
        // Every valid pixel moves: none is lost to the border, few to collisions.
        if sx >= 1.0 && sy >= 1.0 {
            assert_eq!(out_valid, input_valid, "{sx} x {sy}");
        }
    }
    // The dense resize of the same map would invent values between valid pixels.
    let dense = geometry::resize_dense_disparity(&gt, 1.32, 1.32);
    assert!(valid(&dense) > input_valid);
}

/// `n` draws of `augment` for a 540 x 960 image cropped to 320 x 640.
fn draws(augment: &Augmentation, n: u64) -> Vec<Draw> {
    (0..n)
        .map(|i| augment.draw(&mut rng_for(&[7, i]), (540, 960), Some((320, 640))))
        .collect()
}

fn fraction(draws: &[Draw], f: impl Fn(&Draw) -> bool) -> f64 {
    draws.iter().filter(|d| f(d)).count() as f64 / draws.len() as f64
}

fn assert_near(what: &str, got: f64, want: f64) {
    assert!(
        (got - want).abs() <= 0.02,
        "{what}: {got} (want {want} +- 0.02)"
    );
}

#[test]
fn the_aanet_preset_draws_what_aanets_transforms_draw() {
    let a = Augmentation::aanet();
    let d = draws(&a, 10_000);
    assert_near(
        "one-operation branch",
        fraction(&d, |d| d.left_color.single),
        0.5,
    );
    assert_near("vertical flip", fraction(&d, |d| d.vflip), 0.5);
    let singles: Vec<&Draw> = d.iter().filter(|d| d.left_color.single).collect();
    let all: Vec<&Draw> = d.iter().filter(|d| !d.left_color.single).collect();
    // One branch: at most one operation, which fired with probability 0.5.
    assert!(singles.iter().all(|d| d.left_color.steps.len() <= 1));
    let fired = singles
        .iter()
        .filter(|d| d.left_color.steps.len() == 1)
        .count();
    assert_near("single fires", fired as f64 / singles.len() as f64, 0.5);
    for op in ColorOp::ALL {
        let chosen = singles
            .iter()
            .filter(|d| d.left_color.steps.first().is_some_and(|s| s.0 == op))
            .count();
        assert_near(op.name(), chosen as f64 / singles.len() as f64, 0.1);
        let fired = all
            .iter()
            .filter(|d| d.left_color.steps.iter().any(|s| s.0 == op))
            .count();
        assert_near(op.name(), fired as f64 / all.len() as f64, 0.5);
    }
    // All five in a random order: each first equally often among full chains.
    let full: Vec<&&Draw> = all
        .iter()
        .filter(|d| d.left_color.steps.len() == 5)
        .collect();
    for op in ColorOp::ALL {
        let first = full
            .iter()
            .filter(|d| d.left_color.steps[0].0 == op)
            .count();
        assert!(
            (first as f64 / full.len() as f64 - 0.2).abs() < 0.1,
            "{} first in {first} of {} full chains",
            op.name(),
            full.len()
        );
    }
    for draw in &d {
        assert_eq!(
            draw.left_color, draw.right_color,
            "one factor for both views"
        );
        for &(op, factor) in &draw.left_color.steps {
            let [lo, hi] = a.color.range(op);
            assert!((lo..hi).contains(&factor), "{} = {factor}", op.name());
        }
        assert!(draw.scale.is_none() && draw.erase.is_empty() && !draw.hflip);
        assert_eq!(draw.y_offset, 0);
    }
}

#[test]
fn the_raft_preset_draws_what_raft_stereos_augmentor_draws() {
    let a = Augmentation::raft();
    let d = draws(&a, 10_000);
    assert_near("asymmetric colour", fraction(&d, |d| d.asymmetric), 0.2);
    assert_near("eraser", fraction(&d, |d| !d.erase.is_empty()), 0.5);
    assert_near("no flips", fraction(&d, |d| d.vflip || d.hflip), 0.0);
    let stretched = fraction(&d, |d| d.scale.is_some_and(|(x, y)| x != y));
    assert_near("stretch", stretched, 0.8);
    let least = ((320.0 + 8.0) / 540.0f64).max((640.0 + 8.0) / 960.0);
    for draw in &d {
        // ColorJitter: all four (no gamma), each once, in some order.
        let ops: BTreeSet<&str> = draw.left_color.steps.iter().map(|s| s.0.name()).collect();
        assert_eq!(ops.len(), 4);
        assert!(!ops.contains("gamma"));
        if !draw.asymmetric {
            assert_eq!(draw.left_color, draw.right_color);
        }
        let (sx, sy) = draw.scale.expect("scale probability 1");
        for s in [sx, sy] {
            let top = (0.4f64 + 0.2).exp2();
            let bottom = (-0.2f64 - 0.2).exp2().max(least);
            assert!(s >= bottom - 1e-12 && s <= top + 1e-12, "scale {s}");
        }
        assert!((-2..=2).contains(&draw.y_offset));
        assert!(draw.erase.len() <= 2);
        for r in &draw.erase {
            assert!((50..=100).contains(&r.width) && (50..=100).contains(&r.height));
            assert!(r.left < 640 && r.top < 320);
        }
    }
    for offset in -2..=2 {
        assert_near("y offset", fraction(&d, |d| d.y_offset == offset), 0.2);
    }
}

fn tiny_sceneflow(dir: &Path, pairs: usize) -> Vec<ednet_data::StereoSample> {
    write_tree(&SynthRequest {
        layout: SynthLayout::SceneFlow,
        out: dir.to_path_buf(),
        pairs,
        height: 48,
        width: 80,
        seed: 11,
    })
    .unwrap();
    DatasetSpec::Sceneflow {
        root: dir.to_path_buf(),
        pass: Pass::Final,
        exclude: None,
    }
    .index(Split::Train)
    .unwrap()
}

fn epoch(
    samples: &[ednet_data::StereoSample],
    augment: Augmentation,
    workers: usize,
) -> Vec<Batch> {
    let loader = BatchLoader::new(
        samples.to_vec(),
        LoaderConfig {
            batch_size: 2,
            crop: Some((32, 64)),
            shuffle: true,
            workers,
            seed: 5,
            augment,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    loader.epoch(3, 0).map(Result::unwrap).collect()
}

#[test]
fn augmented_batches_are_identical_for_any_worker_count_and_after_a_resume() {
    let dir = tempfile::tempdir().unwrap();
    let samples = tiny_sceneflow(dir.path(), 10);
    let plain = epoch(&samples, Augmentation::none(), 0);
    for preset in [Preset::Aanet, Preset::Raft] {
        let reference = epoch(&samples, preset.parameters(), 0);
        assert_ne!(reference, plain, "{preset:?} changed nothing");
        assert_eq!(reference.len(), plain.len());
        for workers in [1, 3] {
            assert_eq!(
                epoch(&samples, preset.parameters(), workers),
                reference,
                "{workers}"
            );
        }
        // A resumed epoch (starting at batch 2) yields exactly the remaining batches.
        let loader = BatchLoader::new(
            samples.clone(),
            LoaderConfig {
                batch_size: 2,
                crop: Some((32, 64)),
                shuffle: true,
                workers: 2,
                seed: 5,
                augment: preset.parameters(),
                ..LoaderConfig::default()
            },
        )
        .unwrap();
        let resumed: Vec<Batch> = loader.epoch(3, 2).map(Result::unwrap).collect();
        assert_eq!(resumed, reference[2..].to_vec());
    }
}

#[test]
fn the_horizontal_flip_needs_right_ground_truth_and_mirrors_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let samples = tiny_sceneflow(dir.path(), 4);
    let mut flip = Augmentation::none();
    flip.hflip = 1.0;
    let config = |augment: Augmentation| LoaderConfig {
        batch_size: 1,
        workers: 0,
        augment,
        ..LoaderConfig::default()
    };
    let err = BatchLoader::new(samples.clone(), config(flip.clone()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("augment.hflip") && err.contains("right view"),
        "{err}"
    );
    // Give every sample a right ground truth (the left one, mirrored: any map will do).
    for s in &samples {
        let left_gt = s.disparity.as_ref().unwrap();
        let right_gt = PathBuf::from(left_gt.to_string_lossy().replace("/left/", "/right/"));
        std::fs::create_dir_all(right_gt.parent().unwrap()).unwrap();
        let mut map = ednet_data::disparity::read_disparity(left_gt).unwrap();
        geometry::mirror_disparity(&mut map);
        map.data.iter_mut().for_each(|d| *d += 1.0);
        ednet_data::disparity::write_disparity(&right_gt, &map).unwrap();
    }
    let samples = DatasetSpec::Sceneflow {
        root: dir.path().to_path_buf(),
        pass: Pass::Final,
        exclude: None,
    }
    .index(Split::Train)
    .unwrap();
    assert!(samples.iter().all(|s| s.right_disparity.is_some()));
    let plain: Vec<Batch> = BatchLoader::new(samples.clone(), config(Augmentation::none()))
        .unwrap()
        .epoch(0, 0)
        .map(Result::unwrap)
        .collect();
    let flipped: Vec<Batch> = BatchLoader::new(samples.clone(), config(flip))
        .unwrap()
        .epoch(0, 0)
        .map(Result::unwrap)
        .collect();
    for (p, f) in plain.iter().zip(&flipped) {
        let (h, w) = (p.height, p.width);
        let gt = p.disparity.as_ref().unwrap();
        let fgt = f.disparity.as_ref().unwrap();
        for y in 0..h {
            for x in 0..w {
                // The flipped left view is the right view mirrored; its ground truth is the
                // right map mirrored: the left map plus one (how the maps were written).
                for c in 0..3 {
                    let i = c * h * w + y * w + x;
                    let j = c * h * w + y * w + (w - 1 - x);
                    assert_eq!(f.left[i], p.right[j]);
                    assert_eq!(f.right[i], p.left[j]);
                }
                assert_eq!(fgt[y * w + x], gt[y * w + x] + 1.0);
            }
        }
    }
}
