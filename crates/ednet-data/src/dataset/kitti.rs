//! KITTI 2012 (`data_stereo_flow`) and KITTI 2015 (`data_scene_flow`).
//!
//! ```text
//! 2012: {training,testing}/{colored_0,colored_1}/NNNNNN_10.png, training/{disp_occ,disp_noc}/NNNNNN_10.png
//! 2015: {training,testing}/{image_2,image_3}/NNNNNN_10.png,     training/{disp_occ_0,disp_noc_0}/NNNNNN_10.png
//! ```
//! Only the `_10` frames have ground truth; the `_11` frames of the multi-view releases are
//! ignored.

use std::path::Path;

use serde::Deserialize;

use super::walk::sorted_files_with_ext;
use crate::error::{DataError, Result};
use crate::sample::{EvaluationFiles, GroundTruthDensity, StereoSample};

/// Which KITTI stereo benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KittiYear {
    /// KITTI 2012 (194 training, 195 test pairs).
    K2012,
    /// KITTI 2015 (200 training, 200 test pairs).
    K2015,
}

/// Which subset of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KittiSplit {
    /// Training images whose id is not in the validation split (160 for 2015, 154 for 2012).
    Train,
    /// The common validation split: ids divisible by 5 (plus 000193 for 2012).
    Val,
    /// All training images (200 / 194).
    TrainAll,
    /// The test images, without ground truth.
    Test,
}

/// Which ground truth to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum KittiGroundTruth {
    /// `disp_occ*`: all pixels with ground truth (the benchmark's "all").
    #[default]
    Occ,
    /// `disp_noc*`: non-occluded pixels only.
    Noc,
}

struct Folders {
    left: &'static str,
    right: &'static str,
    occ: &'static str,
    noc: &'static str,
    object_map: Option<&'static str>,
}

fn folders(year: KittiYear) -> Folders {
    match year {
        KittiYear::K2012 => Folders {
            left: "colored_0",
            right: "colored_1",
            occ: "disp_occ",
            noc: "disp_noc",
            object_map: None,
        },
        KittiYear::K2015 => Folders {
            left: "image_2",
            right: "image_3",
            occ: "disp_occ_0",
            noc: "disp_noc_0",
            object_map: Some("obj_map"),
        },
    }
}

/// Whether a training image id belongs to the common validation split.
pub fn is_kitti_validation_id(year: KittiYear, id: u32) -> bool {
    id.is_multiple_of(5) || (year == KittiYear::K2012 && id == 193)
}

/// The numeric id of a `NNNNNN_10.png` file name.
fn frame_id(file_name: &str) -> Option<u32> {
    let stem = file_name.strip_suffix("_10.png")?;
    (stem.len() == 6 && stem.bytes().all(|b| b.is_ascii_digit())).then(|| stem.parse().ok())?
}

/// Indexes a KITTI split below `root` (the folder holding `training` and `testing`).
pub fn index_kitti(
    root: &Path,
    year: KittiYear,
    split: KittiSplit,
    ground_truth: KittiGroundTruth,
) -> Result<Vec<StereoSample>> {
    let f = folders(year);
    let base = root.join(if split == KittiSplit::Test {
        "testing"
    } else {
        "training"
    });
    let left_dir = base.join(f.left);
    let mut samples = Vec::new();
    for left in sorted_files_with_ext(&left_dir, "png")? {
        let file_name = left
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        let Some(id) = frame_id(&file_name) else {
            continue;
        };
        let keep = match split {
            KittiSplit::Train => !is_kitti_validation_id(year, id),
            KittiSplit::Val => is_kitti_validation_id(year, id),
            KittiSplit::TrainAll | KittiSplit::Test => true,
        };
        if !keep {
            continue;
        }
        let disparity = (split != KittiSplit::Test).then(|| {
            let gt_dir = match ground_truth {
                KittiGroundTruth::Occ => f.occ,
                KittiGroundTruth::Noc => f.noc,
            };
            base.join(gt_dir).join(&file_name)
        });
        let existing = |dir: Option<&str>| {
            dir.map(|d| base.join(d).join(&file_name))
                .filter(|p| split != KittiSplit::Test && p.is_file())
        };
        let evaluation = EvaluationFiles {
            noc_disparity: existing(Some(f.noc)),
            object_map: existing(f.object_map),
            noc_mask: None,
        };
        samples.push(StereoSample {
            name: file_name.trim_end_matches(".png").to_string(),
            right: base.join(f.right).join(&file_name),
            left,
            disparity,
            right_disparity: None,
            density: GroundTruthDensity::Sparse,
            evaluation,
        });
    }
    if samples.is_empty() {
        return Err(DataError::Empty {
            path: left_dir,
            reason: "no KITTI NNNNNN_10.png images found for this split".into(),
        });
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::super::walk::touch;
    use super::*;

    fn tree(year: KittiYear, train: u32, test: u32) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let f = folders(year);
        for id in 0..train {
            for sub in [f.left, f.right, f.occ, f.noc] {
                touch(dir.path(), &format!("training/{sub}/{id:06}_10.png"));
            }
            touch(dir.path(), &format!("training/{}/{id:06}_11.png", f.left));
        }
        for id in 0..test {
            for sub in [f.left, f.right] {
                touch(dir.path(), &format!("testing/{sub}/{id:06}_10.png"));
            }
        }
        dir
    }

    #[test]
    fn kitti2015_split_sizes_and_paths() {
        let dir = tree(KittiYear::K2015, 200, 200);
        let r = dir.path();
        let count = |split| {
            index_kitti(r, KittiYear::K2015, split, KittiGroundTruth::Occ)
                .unwrap()
                .len()
        };
        assert_eq!(count(KittiSplit::TrainAll), 200);
        assert_eq!(count(KittiSplit::Train), 160);
        assert_eq!(count(KittiSplit::Val), 40);
        assert_eq!(count(KittiSplit::Test), 200);
        let val = index_kitti(r, KittiYear::K2015, KittiSplit::Val, KittiGroundTruth::Noc).unwrap();
        assert_eq!(val[1].name, "000005_10");
        assert_eq!(val[1].left, r.join("training/image_2/000005_10.png"));
        assert_eq!(val[1].right, r.join("training/image_3/000005_10.png"));
        assert_eq!(
            val[1].disparity.as_deref(),
            Some(r.join("training/disp_noc_0/000005_10.png").as_path())
        );
        assert_eq!(val[1].density, GroundTruthDensity::Sparse);
        // The noc map is found; the tree has no obj_map folder, so there is none.
        assert_eq!(
            val[1].evaluation.noc_disparity.as_deref(),
            Some(r.join("training/disp_noc_0/000005_10.png").as_path())
        );
        assert_eq!(val[1].evaluation.object_map, None);
        let test =
            index_kitti(r, KittiYear::K2015, KittiSplit::Test, KittiGroundTruth::Occ).unwrap();
        assert!(test.iter().all(|s| s.disparity.is_none()));
        assert!(super::super::missing_files(&val).is_empty());
    }

    #[test]
    fn kitti2012_validation_adds_000193() {
        let dir = tree(KittiYear::K2012, 194, 195);
        let r = dir.path();
        let val = index_kitti(r, KittiYear::K2012, KittiSplit::Val, KittiGroundTruth::Occ).unwrap();
        let train = index_kitti(
            r,
            KittiYear::K2012,
            KittiSplit::Train,
            KittiGroundTruth::Occ,
        )
        .unwrap();
        assert_eq!((val.len(), train.len()), (40, 154));
        assert_eq!(val.last().unwrap().name, "000193_10");
        assert_eq!(
            val[0].disparity.as_deref(),
            Some(r.join("training/disp_occ/000000_10.png").as_path())
        );
        assert_eq!(val[0].right, r.join("training/colored_1/000000_10.png"));
        let test =
            index_kitti(r, KittiYear::K2012, KittiSplit::Test, KittiGroundTruth::Occ).unwrap();
        assert_eq!(test.len(), 195);
    }

    #[test]
    fn frame_ids_parse_only_the_exact_pattern() {
        assert_eq!(frame_id("000042_10.png"), Some(42));
        assert_eq!(frame_id("000042_11.png"), None);
        assert_eq!(frame_id("42_10.png"), None);
        assert_eq!(frame_id("00004a_10.png"), None);
    }

    #[test]
    fn missing_folder_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let msg = index_kitti(
            dir.path(),
            KittiYear::K2015,
            KittiSplit::Train,
            KittiGroundTruth::Occ,
        )
        .unwrap_err()
        .to_string();
        assert!(
            msg.contains("training/image_2") || msg.contains("training\\image_2"),
            "{msg}"
        );
    }
}
