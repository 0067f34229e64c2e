//! Middlebury 2014 (MiddEval3) and ETH3D two-view: one folder per scene.
//!
//! ```text
//! Middlebury: {trainingQ,trainingH,trainingF}/<Scene>/im0.png, im1.png, calib.txt, disp0GT.pfm, mask0nocc.png
//!             {testQ,testH,testF}/<Scene>/im0.png, im1.png, calib.txt
//! ETH3D:      two_view_training/<scene>/im0.png, im1.png, calib.txt
//!             two_view_training_gt/<scene>/disp0GT.pfm, mask0nocc.png
//!             two_view_test/<scene>/im0.png, im1.png, calib.txt
//! ```
//! Ground truth is PFM with `inf` where unknown; `mask0nocc.png` is 255 on non-occluded
//! pixels. Neither benchmark has a validation split: `train`, `train_all` and `val` are the
//! training scenes, `test` the test scenes (without ground truth).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::sample::{EvaluationFiles, GroundTruthDensity, StereoSample};

/// A Middlebury 2014 resolution: quarter, half or full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
pub enum MiddleburyResolution {
    /// Quarter resolution (`trainingQ`).
    Q,
    /// Half resolution (`trainingH`), the default where several are present.
    H,
    /// Full resolution (`trainingF`).
    F,
}

impl MiddleburyResolution {
    /// Every resolution.
    pub const ALL: [MiddleburyResolution; 3] = [Self::Q, Self::H, Self::F];
    /// The resolution's name on command lines (Q, H or F).
    pub fn name(self) -> &'static str {
        self.letter()
    }

    /// The letter of the folder names (`trainingQ`).
    pub fn letter(self) -> &'static str {
        match self {
            Self::Q => "Q",
            Self::H => "H",
            Self::F => "F",
        }
    }
}

ednet_cli::value_enum!(MiddleburyResolution);

impl std::str::FromStr for MiddleburyResolution {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|r| r.letter().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown Middlebury resolution {s:?}: expected Q, H or F"))
    }
}

/// The resolution to read under `root`: `requested`, else the only one whose training or
/// test folder exists, else H.
pub fn middlebury_resolution(
    root: &Path,
    requested: Option<MiddleburyResolution>,
) -> MiddleburyResolution {
    requested.unwrap_or_else(|| {
        let present: Vec<MiddleburyResolution> = MiddleburyResolution::ALL
            .into_iter()
            .filter(|r| {
                ["training", "test"]
                    .iter()
                    .any(|base| root.join(format!("{base}{}", r.letter())).is_dir())
            })
            .collect();
        match present.as_slice() {
            [only] => *only,
            _ => MiddleburyResolution::H,
        }
    })
}

/// The scene folders of `dir`, sorted by name.
fn scene_folders(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let entries = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut scenes = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| DataError::io(dir, e))?.path();
        if let (true, Some(name)) = (path.is_dir(), path.file_name().and_then(|n| n.to_str())) {
            scenes.push((name.to_string(), path));
        }
    }
    scenes.sort();
    if scenes.is_empty() {
        return Err(DataError::Empty {
            path: dir.to_path_buf(),
            reason: "no scene folders".into(),
        });
    }
    Ok(scenes)
}

/// Samples of the scenes under `image_dir`; ground truth under `gt_dir/<scene>` (the
/// same folder for Middlebury), none for test sets.
fn scene_samples(image_dir: &Path, gt_dir: Option<&Path>) -> Result<Vec<StereoSample>> {
    Ok(scene_folders(image_dir)?
        .into_iter()
        .map(|(name, folder)| {
            let gt = gt_dir.map(|d| d.join(&name));
            let mask = gt
                .as_ref()
                .map(|g| g.join("mask0nocc.png"))
                .filter(|m| m.is_file());
            StereoSample {
                left: folder.join("im0.png"),
                right: folder.join("im1.png"),
                disparity: gt.map(|g| g.join("disp0GT.pfm")),
                right_disparity: None,
                density: GroundTruthDensity::Dense,
                evaluation: EvaluationFiles {
                    noc_mask: mask,
                    ..EvaluationFiles::default()
                },
                name,
            }
        })
        .collect())
}

/// Indexes Middlebury 2014 below `root` (the folder holding `trainingH`, ...).
pub fn index_middlebury(
    root: &Path,
    resolution: Option<MiddleburyResolution>,
    test: bool,
) -> Result<Vec<StereoSample>> {
    let r = middlebury_resolution(root, resolution).letter();
    if test {
        scene_samples(&root.join(format!("test{r}")), None)
    } else {
        let dir = root.join(format!("training{r}"));
        scene_samples(&dir, Some(&dir))
    }
}

/// Indexes ETH3D two-view below `root` (the folder holding `two_view_training`, ...).
pub fn index_eth3d(root: &Path, test: bool) -> Result<Vec<StereoSample>> {
    if test {
        scene_samples(&root.join("two_view_test"), None)
    } else {
        scene_samples(
            &root.join("two_view_training"),
            Some(&root.join("two_view_training_gt")),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::walk::touch;
    use super::*;

    #[test]
    fn middlebury_scenes_at_the_only_resolution_present() {
        let dir = tempfile::tempdir().unwrap();
        let r = dir.path();
        for scene in ["Teddy", "Adirondack"] {
            for f in [
                "im0.png",
                "im1.png",
                "calib.txt",
                "disp0GT.pfm",
                "mask0nocc.png",
            ] {
                touch(r, &format!("trainingQ/{scene}/{f}"));
            }
            for f in ["im0.png", "im1.png", "calib.txt"] {
                touch(r, &format!("testQ/{scene}/{f}"));
            }
        }
        assert_eq!(middlebury_resolution(r, None), MiddleburyResolution::Q);
        let train = index_middlebury(r, None, false).unwrap();
        assert_eq!(train.len(), 2);
        assert_eq!(train[0].name, "Adirondack");
        assert_eq!(train[0].left, r.join("trainingQ/Adirondack/im0.png"));
        assert_eq!(train[0].right, r.join("trainingQ/Adirondack/im1.png"));
        assert_eq!(
            train[0].disparity.as_deref(),
            Some(r.join("trainingQ/Adirondack/disp0GT.pfm").as_path())
        );
        assert_eq!(
            train[1].evaluation.noc_mask.as_deref(),
            Some(r.join("trainingQ/Teddy/mask0nocc.png").as_path())
        );
        let test = index_middlebury(r, None, true).unwrap();
        assert!(test.iter().all(|s| s.disparity.is_none()));
        // Another resolution asked for is looked for, and its absence named.
        let msg = index_middlebury(r, Some(MiddleburyResolution::F), false)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("trainingF"), "{msg}");
        // Two resolutions present: H unless told.
        touch(r, "trainingH/Teddy/im0.png");
        assert_eq!(middlebury_resolution(r, None), MiddleburyResolution::H);
        assert_eq!(
            "f".parse::<MiddleburyResolution>(),
            Ok(MiddleburyResolution::F)
        );
    }

    #[test]
    fn eth3d_ground_truth_lives_in_its_own_tree() {
        let dir = tempfile::tempdir().unwrap();
        let r = dir.path();
        for f in ["im0.png", "im1.png", "calib.txt"] {
            touch(r, &format!("two_view_training/delivery_area_1l/{f}"));
            touch(r, &format!("two_view_test/lakeside_1l/{f}"));
        }
        for f in ["disp0GT.pfm", "mask0nocc.png"] {
            touch(r, &format!("two_view_training_gt/delivery_area_1l/{f}"));
        }
        let train = index_eth3d(r, false).unwrap();
        assert_eq!(train.len(), 1);
        assert_eq!(
            train[0].disparity.as_deref(),
            Some(
                r.join("two_view_training_gt/delivery_area_1l/disp0GT.pfm")
                    .as_path()
            )
        );
        assert!(train[0].evaluation.noc_mask.is_some());
        assert!(super::super::missing_files(&train).is_empty());
        let test = index_eth3d(r, true).unwrap();
        assert_eq!(test[0].name, "lakeside_1l");
        assert!(test[0].disparity.is_none());
    }
}
