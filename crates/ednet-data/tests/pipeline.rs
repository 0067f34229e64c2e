//! End-to-end checks of the data pipeline on generated trees in the exact published layouts.

use std::path::Path;

use ednet_data::augment::Augmentation;
use ednet_data::check::check_samples;
use ednet_data::dataset::{DatasetSpec, KittiGroundTruth, Pass, Split, missing_files};
use ednet_data::disparity::read_disparity;
use ednet_data::image_io::read_rgb;
use ednet_data::loader::{BatchLoader, LoaderConfig};
use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};
use ednet_data::{DataError, GroundTruthDensity};

fn synth(layout: SynthLayout, out: &Path, pairs: usize, height: usize, width: usize, seed: u64) {
    write_tree(&SynthRequest {
        layout,
        out: out.to_path_buf(),
        pairs,
        height,
        width,
        seed,
    })
    .unwrap();
}

#[test]
fn sceneflow_tree_indexes_in_both_passes_with_consistent_files() {
    let dir = tempfile::tempdir().unwrap();
    synth(SynthLayout::SceneFlow, dir.path(), 12, 48, 80, 3);
    for pass in [Pass::Final, Pass::Clean] {
        let spec = DatasetSpec::Sceneflow {
            root: dir.path().into(),
            pass,
            exclude: None,
        };
        let train = spec.index(Split::Train).unwrap();
        let test = spec.index(Split::Test).unwrap();
        // 12 pairs: indices 4 and 9 are TEST.
        assert_eq!((train.len(), test.len()), (10, 2));
        assert!(missing_files(&train).is_empty() && missing_files(&test).is_empty());
        let subsets: Vec<&str> = train
            .iter()
            .map(|s| s.name.split('/').next().unwrap())
            .collect();
        assert_eq!(
            subsets.iter().filter(|s| **s == "FlyingThings3D").count(),
            4
        );
        assert_eq!(subsets.iter().filter(|s| **s == "Monkaa").count(), 3);
        assert_eq!(subsets.iter().filter(|s| **s == "Driving").count(), 3);
        let report = check_samples(&train, 192.0, 2);
        assert!(!report.has_problems(), "{report:?}");
        assert_eq!(report.disparity.valid, 10 * 48 * 80);
    }
    // The first training pair sits exactly where FlyingThings3D puts it.
    let left = dir
        .path()
        .join("FlyingThings3D/frames_finalpass/TRAIN/A/0000/left/0006.png");
    let gt = dir
        .path()
        .join("FlyingThings3D/disparity/TRAIN/A/0000/left/0006.pfm");
    assert_eq!(read_rgb(&left).unwrap().width, 80);
    assert_eq!(read_disparity(&gt).unwrap().height, 48);
    // Final pass differs from clean pass; the ground truth is shared.
    let clean = dir
        .path()
        .join("FlyingThings3D/frames_cleanpass/TRAIN/A/0000/left/0006.png");
    assert_ne!(read_rgb(&left).unwrap(), read_rgb(&clean).unwrap());
}

#[test]
fn synthetic_trees_are_byte_identical_for_a_seed() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    synth(SynthLayout::Kitti2015, a.path(), 2, 40, 96, 9);
    synth(SynthLayout::Kitti2015, b.path(), 2, 40, 96, 9);
    let report = write_tree(&SynthRequest {
        layout: SynthLayout::Kitti2015,
        out: a.path().to_path_buf(),
        pairs: 2,
        height: 40,
        width: 96,
        seed: 9,
    })
    .unwrap();
    for rel in &report.files {
        assert_eq!(
            std::fs::read(a.path().join(rel)).unwrap(),
            std::fs::read(b.path().join(rel)).unwrap(),
            "{}",
            rel.display()
        );
    }
}

#[test]
fn kitti_trees_have_sparse_ground_truth_and_the_exact_layout() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    synth(SynthLayout::Kitti2015, &r.join("2015"), 6, 40, 128, 1);
    synth(SynthLayout::Kitti2012, &r.join("2012"), 6, 40, 128, 2);
    assert!(r.join("2015/training/image_2/000005_10.png").is_file());
    assert!(r.join("2015/training/obj_map/000005_10.png").is_file());
    assert!(r.join("2015/testing/image_3/000005_10.png").is_file());
    assert!(r.join("2012/training/colored_1/000003_10.png").is_file());
    assert!(r.join("2012/training/disp_noc/000003_10.png").is_file());

    let k15 = DatasetSpec::Kitti2015 {
        root: r.join("2015"),
        ground_truth: KittiGroundTruth::Occ,
    };
    let val = k15.index(Split::Val).unwrap();
    assert_eq!(
        val.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(),
        ["000000_10", "000005_10"]
    );
    assert!(val.iter().all(|s| s.density == GroundTruthDensity::Sparse));
    let gt = read_disparity(val[0].disparity.as_ref().unwrap()).unwrap();
    let holes = gt.data.iter().filter(|&&v| v == 0.0).count();
    assert!(
        holes > gt.data.len() / 4 && holes < gt.data.len(),
        "holes {holes}"
    );

    let mixed = DatasetSpec::KittiMixed {
        root_2012: r.join("2012"),
        root_2015: r.join("2015"),
        ground_truth: KittiGroundTruth::Noc,
    };
    let all = mixed.index(Split::TrainAll).unwrap();
    assert_eq!(all.len(), 12);
    assert!(all[0].name.starts_with("kitti2012/") && all[11].name.starts_with("kitti2015/"));
    assert!(
        all[0]
            .disparity
            .as_ref()
            .unwrap()
            .to_string_lossy()
            .contains("disp_noc")
    );
    let test = mixed.index(Split::Test).unwrap();
    assert!(test.iter().all(|s| s.disparity.is_none()));
    let report = check_samples(&all, 192.0, 2);
    assert!(!report.has_problems());
    assert!(report.disparity.valid < report.disparity_pixels);
}

fn loader(root: &Path, workers: usize, crop: Option<(usize, usize)>) -> BatchLoader {
    let spec = DatasetSpec::Sceneflow {
        root: root.into(),
        pass: Pass::Final,
        exclude: None,
    };
    BatchLoader::new(
        spec.index(Split::Train).unwrap(),
        LoaderConfig {
            batch_size: 3,
            crop,
            shuffle: true,
            drop_last: false,
            workers,
            prefetch: 2,
            seed: 42,
            augment: Augmentation::none(),
        },
    )
    .unwrap()
}

#[test]
fn loader_output_is_identical_for_any_worker_count_and_changes_per_epoch() {
    let dir = tempfile::tempdir().unwrap();
    synth(SynthLayout::SceneFlow, dir.path(), 9, 40, 72, 5);
    let collect = |workers: usize, epoch: u64| -> Vec<_> {
        loader(dir.path(), workers, Some((32, 48)))
            .epoch(epoch, 0)
            .map(Result::unwrap)
            .collect()
    };
    let reference = collect(0, 1);
    // 9 pairs, 8 for training (index 4 is TEST): batches of 3, 3, 2.
    assert_eq!(
        reference.iter().map(|b| b.len()).collect::<Vec<_>>(),
        [3, 3, 2]
    );
    for b in &reference {
        assert_eq!((b.height, b.width), (32, 48));
        assert_eq!(b.left.len(), b.len() * 3 * 32 * 48);
        assert_eq!(b.disparity.as_ref().unwrap().len(), b.len() * 32 * 48);
    }
    for workers in [1, 2, 5] {
        assert_eq!(collect(workers, 1), reference, "{workers} workers");
    }
    let other_epoch = collect(2, 2);
    let names = |bs: &[ednet_data::loader::Batch]| {
        bs.iter().flat_map(|b| b.names.clone()).collect::<Vec<_>>()
    };
    let (mut a, mut b) = (names(&reference), names(&other_epoch));
    assert_ne!(reference, other_epoch);
    a.sort();
    b.sort();
    assert_eq!(a, b, "every epoch visits every sample once");
}

#[test]
fn an_epoch_started_mid_way_yields_exactly_the_remaining_batches() {
    let dir = tempfile::tempdir().unwrap();
    synth(SynthLayout::SceneFlow, dir.path(), 9, 40, 72, 6);
    let l = loader(dir.path(), 2, Some((32, 32)));
    let full: Vec<_> = l.epoch(3, 0).map(Result::unwrap).collect();
    let tail: Vec<_> = l.epoch(3, 1).map(Result::unwrap).collect();
    assert_eq!(&full[1..], &tail[..]);
    assert_eq!(tail[0].index, 1);
}

#[test]
fn crops_cut_the_same_window_from_views_and_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    synth(SynthLayout::SceneFlow, dir.path(), 2, 40, 72, 8);
    let spec = DatasetSpec::Sceneflow {
        root: dir.path().into(),
        pass: Pass::Clean,
        exclude: None,
    };
    let samples = spec.index(Split::Train).unwrap();
    let full = read_disparity(samples[0].disparity.as_ref().unwrap()).unwrap();
    let left = read_rgb(&samples[0].left).unwrap();
    let l = BatchLoader::new(
        samples,
        LoaderConfig {
            crop: Some((16, 24)),
            workers: 0,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    let batch = l.epoch(0, 0).next().unwrap().unwrap();
    let crop = batch.disparity.unwrap();
    // Find the window by matching the cropped ground truth in the full map.
    let found = (0..=40 - 16)
        .flat_map(|t| (0..=72 - 24).map(move |x| (t, x)))
        .find(|&(t, x)| {
            (0..16).all(|y| (0..24).all(|c| full.get(t + y, x + c) == crop[y * 24 + c]))
        })
        .expect("cropped ground truth is a window of the full map");
    let (t, x0) = found;
    // The red channel of the left view at the same window, normalised.
    let v = batch.left[5 * 24 + 7];
    let raw = left.data[((t + 5) * 72 + x0 + 7) * 3];
    assert!((v - (raw as f32 / 255.0 - 0.485) / 0.229).abs() < 1e-5);
}

#[test]
fn mismatched_sizes_and_corrupt_files_are_reported_with_their_names() {
    let dir = tempfile::tempdir().unwrap();
    synth(SynthLayout::SceneFlow, dir.path(), 3, 40, 72, 4);
    let spec = DatasetSpec::Sceneflow {
        root: dir.path().into(),
        pass: Pass::Final,
        exclude: None,
    };
    let samples = spec.index(Split::Train).unwrap();
    // Overwrite one right view with a smaller image and truncate one ground truth.
    let small = ednet_data::image_io::RgbImage {
        width: 8,
        height: 8,
        data: vec![0; 192],
    };
    ednet_data::image_io::write_rgb_png(&samples[0].right, &small).unwrap();
    let gt = samples[1].disparity.clone().unwrap();
    let bytes = std::fs::read(&gt).unwrap();
    std::fs::write(&gt, &bytes[..bytes.len() / 2]).unwrap();

    let report = check_samples(&samples, 192.0, 1);
    assert!(report.has_problems());
    assert_eq!(report.size_mismatches.len(), 1);
    assert!(
        report.size_mismatches[0].contains("right"),
        "{:?}",
        report.size_mismatches
    );
    assert_eq!(report.corrupt.len(), 1);
    assert!(report.corrupt[0].contains(".pfm") && report.corrupt[0].contains("truncated"));

    let l = BatchLoader::new(
        samples,
        LoaderConfig {
            workers: 2,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    let results: Vec<_> = l.epoch(0, 0).collect();
    assert!(matches!(results[0], Err(DataError::SizeMismatch { .. })));
    assert!(
        results[1]
            .as_ref()
            .unwrap_err()
            .to_string()
            .contains(".pfm")
    );
}

#[test]
fn an_empty_sample_list_and_an_impossible_crop_are_errors() {
    assert!(BatchLoader::new(Vec::new(), LoaderConfig::default()).is_err());
    let dir = tempfile::tempdir().unwrap();
    synth(SynthLayout::SceneFlow, dir.path(), 2, 40, 72, 4);
    let spec = DatasetSpec::Sceneflow {
        root: dir.path().into(),
        pass: Pass::Final,
        exclude: None,
    };
    let l = BatchLoader::new(
        spec.index(Split::Train).unwrap(),
        LoaderConfig {
            crop: Some((64, 64)),
            workers: 1,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    let err = l.epoch(0, 0).next().unwrap().unwrap_err().to_string();
    assert!(
        err.contains("cannot crop 64 x 64") && err.contains("0006.png"),
        "{err}"
    );
}

#[test]
fn the_shipped_tiny_dataset_is_exactly_what_the_generator_writes() {
    // datasets/tiny-sceneflow was written by
    // `ednet-data synth --layout sceneflow --out datasets/tiny-sceneflow --pairs 10 --height 128 --width 256 --seed 7`.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/tiny-sceneflow");
    let dir = tempfile::tempdir().unwrap();
    let report = write_tree(&SynthRequest {
        layout: SynthLayout::SceneFlow,
        out: dir.path().to_path_buf(),
        pairs: 10,
        height: 128,
        width: 256,
        seed: 7,
    })
    .unwrap();
    assert_eq!(report.files.len(), 50);
    for rel in &report.files {
        let shipped_bytes =
            std::fs::read(shipped.join(rel)).unwrap_or_else(|e| panic!("{}: {e}", rel.display()));
        assert!(
            shipped_bytes == std::fs::read(dir.path().join(rel)).unwrap(),
            "{} differs",
            rel.display()
        );
    }
    let spec = DatasetSpec::Sceneflow {
        root: shipped,
        pass: Pass::Final,
        exclude: None,
    };
    assert_eq!(spec.index(Split::Train).unwrap().len(), 8);
    assert_eq!(spec.index(Split::Test).unwrap().len(), 2);
}
