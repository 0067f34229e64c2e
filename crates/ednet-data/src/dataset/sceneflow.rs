//! Scene Flow (FlyingThings3D, Monkaa, Driving) in the layout it is published in.
//!
//! ```text
//! FlyingThings3D/frames_finalpass/{TRAIN,TEST}/{A,B,C}/NNNN/{left,right}/00FF.png
//! FlyingThings3D/disparity/{TRAIN,TEST}/{A,B,C}/NNNN/left/00FF.pfm
//! Monkaa/frames_finalpass/<scene>/{left,right}/NNNN.png
//! Driving/frames_finalpass/{15mm,35mm}_focallength/scene_{forwards,backwards}/{fast,slow}/{left,right}/NNNN.png
//! ```
//! The disparity path is the image path with the pass folder replaced by `disparity` and
//! `.png` by `.pfm`; the right view replaces the `left` folder by `right`.

use std::path::{Component, Path, PathBuf};

use serde::Deserialize;

use super::walk::{find_dirs_named, relative_slash, sorted_files_with_ext};
use crate::error::{DataError, Result};
use crate::fs::read_file;
use crate::sample::{GroundTruthDensity, StereoSample};

/// The rendering pass of the images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pass {
    /// `frames_finalpass` (motion blur, depth of field): the common default.
    #[default]
    Final,
    /// `frames_cleanpass`.
    Clean,
}

ednet_cli::value_enum!(Pass);

impl Pass {
    /// Both passes.
    pub const ALL: [Pass; 2] = [Pass::Final, Pass::Clean];

    /// The pass's name in configs and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Pass::Final => "final",
            Pass::Clean => "clean",
        }
    }

    /// The folder name of this pass.
    pub fn folder(self) -> &'static str {
        match self {
            Pass::Final => "frames_finalpass",
            Pass::Clean => "frames_cleanpass",
        }
    }
}

/// The standard Scene Flow split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneFlowSplit {
    /// FlyingThings3D TRAIN + Monkaa + Driving (35,454 pairs in the full dataset).
    Train,
    /// FlyingThings3D TEST (4,370 pairs).
    Test,
}

/// One of the three Scene Flow subsets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneFlowSubset {
    /// FlyingThings3D (both splits).
    FlyingThings3D,
    /// Monkaa (training only).
    Monkaa,
    /// Driving (training only).
    Driving,
}

impl SceneFlowSubset {
    /// The folder name of the subset under the dataset root.
    pub fn folder(self) -> &'static str {
        match self {
            SceneFlowSubset::FlyingThings3D => "FlyingThings3D",
            SceneFlowSubset::Monkaa => "Monkaa",
            SceneFlowSubset::Driving => "Driving",
        }
    }
}

/// Reads an exclusion list: one left-image path per line (blank lines and `#` comments
/// ignored). A sample is excluded when its left image path, relative to the dataset root
/// and written with `/`, ends with one of the lines (e.g. `TRAIN/A/0004/left/0009.png`).
pub fn read_exclusion_list(path: &Path) -> Result<Vec<String>> {
    let bytes = read_file(path)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| DataError::format(path, "exclusion list is not UTF-8 text"))?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.replace('\\', "/"))
        .collect())
}

/// Replaces the last path component equal to `from` by `to`.
fn replace_component(path: &Path, from: &str, to: &str) -> Option<PathBuf> {
    let comps: Vec<Component> = path.components().collect();
    let idx = comps.iter().rposition(|c| c.as_os_str() == from)?;
    let mut out = PathBuf::new();
    for (i, c) in comps.iter().enumerate() {
        if i == idx {
            out.push(to);
        } else {
            out.push(c.as_os_str());
        }
    }
    Some(out)
}

/// Left images (sorted) of the folders named `left` below `frames_dir`.
fn left_images(frames_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut left_dirs = Vec::new();
    find_dirs_named(frames_dir, "left", &mut left_dirs)?;
    let mut images = Vec::new();
    for dir in left_dirs {
        images.extend(sorted_files_with_ext(&dir, "png")?);
    }
    Ok(images)
}

/// The folders that hold the requested split of one subset.
fn split_dirs(
    root: &Path,
    subset: SceneFlowSubset,
    pass: Pass,
    split: SceneFlowSplit,
) -> Vec<PathBuf> {
    let frames = root.join(subset.folder()).join(pass.folder());
    match (subset, split) {
        (SceneFlowSubset::FlyingThings3D, SceneFlowSplit::Train) => vec![frames.join("TRAIN")],
        (SceneFlowSubset::FlyingThings3D, SceneFlowSplit::Test) => vec![frames.join("TEST")],
        (_, SceneFlowSplit::Train) => vec![frames],
        (_, SceneFlowSplit::Test) => vec![],
    }
}

/// Indexes a Scene Flow split below `root` (the folder holding `FlyingThings3D`, `Monkaa`
/// and `Driving`; absent subsets contribute nothing). Samples are sorted by subset, then
/// path. Errors when the split yields no sample at all.
pub fn index_sceneflow(
    root: &Path,
    pass: Pass,
    split: SceneFlowSplit,
    exclude: &[String],
) -> Result<Vec<StereoSample>> {
    let subsets = [
        SceneFlowSubset::FlyingThings3D,
        SceneFlowSubset::Monkaa,
        SceneFlowSubset::Driving,
    ];
    let mut samples = Vec::new();
    for subset in subsets {
        for dir in split_dirs(root, subset, pass, split) {
            for left in left_images(&dir)? {
                let rel = relative_slash(root, &left);
                if exclude.iter().any(|e| rel.ends_with(e.as_str())) {
                    continue;
                }
                let right = replace_component(&left, "left", "right")
                    .expect("found below a folder named left");
                let disparity = replace_component(&left, pass.folder(), "disparity")
                    .expect("found below the pass folder")
                    .with_extension("pfm");
                let name = rel
                    .replacen(&format!("/{}", pass.folder()), "", 1)
                    .replace("/left/", "/")
                    .trim_end_matches(".png")
                    .to_string();
                let right_disparity =
                    replace_component(&disparity, "left", "right").filter(|path| path.is_file());
                samples.push(StereoSample {
                    name,
                    left,
                    right,
                    disparity: Some(disparity),
                    right_disparity,
                    density: GroundTruthDensity::Dense,
                    evaluation: Default::default(),
                });
            }
        }
    }
    if samples.is_empty() {
        let which = match split {
            SceneFlowSplit::Train => "FlyingThings3D/{0}/TRAIN, Monkaa/{0} or Driving/{0}",
            SceneFlowSplit::Test => "FlyingThings3D/{0}/TEST",
        };
        return Err(DataError::Empty {
            path: root.to_path_buf(),
            reason: format!(
                "no Scene Flow images found below {}",
                which.replace("{0}", pass.folder())
            ),
        });
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::super::walk::touch;
    use super::*;

    /// A tree in the exact published layout, with decoy files that must be ignored.
    fn tree() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let r = dir.path();
        for split in ["TRAIN", "TEST"] {
            for frame in ["0006", "0007"] {
                for view in ["left", "right"] {
                    touch(
                        r,
                        &format!(
                            "FlyingThings3D/frames_finalpass/{split}/A/0000/{view}/{frame}.png"
                        ),
                    );
                    touch(
                        r,
                        &format!(
                            "FlyingThings3D/frames_cleanpass/{split}/A/0000/{view}/{frame}.png"
                        ),
                    );
                }
                touch(
                    r,
                    &format!("FlyingThings3D/disparity/{split}/A/0000/left/{frame}.pfm"),
                );
            }
        }
        touch(
            r,
            "FlyingThings3D/frames_finalpass/TRAIN/B/0001/left/0010.png",
        );
        touch(r, "Monkaa/frames_finalpass/eating_x2/left/0000.png");
        touch(r, "Monkaa/frames_finalpass/eating_x2/right/0000.png");
        touch(
            r,
            "Driving/frames_finalpass/15mm_focallength/scene_forwards/fast/left/0001.png",
        );
        touch(
            r,
            "Driving/frames_cleanpass/35mm_focallength/scene_backwards/slow/left/0002.png",
        );
        // Decoys: not PNG, not under `left`.
        touch(
            r,
            "FlyingThings3D/frames_finalpass/TRAIN/A/0000/left/notes.txt",
        );
        touch(r, "Monkaa/frames_finalpass/eating_x2/right/0001.png");
        dir
    }

    #[test]
    fn train_split_combines_the_three_subsets_with_exact_paths() {
        let dir = tree();
        let r = dir.path();
        let s = index_sceneflow(r, Pass::Final, SceneFlowSplit::Train, &[]).unwrap();
        let names: Vec<&str> = s.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "FlyingThings3D/TRAIN/A/0000/0006",
                "FlyingThings3D/TRAIN/A/0000/0007",
                "FlyingThings3D/TRAIN/B/0001/0010",
                "Monkaa/eating_x2/0000",
                "Driving/15mm_focallength/scene_forwards/fast/0001",
            ]
        );
        assert_eq!(
            s[0].left,
            r.join("FlyingThings3D/frames_finalpass/TRAIN/A/0000/left/0006.png")
        );
        assert_eq!(
            s[0].right,
            r.join("FlyingThings3D/frames_finalpass/TRAIN/A/0000/right/0006.png")
        );
        assert_eq!(
            s[0].disparity.as_deref(),
            Some(
                r.join("FlyingThings3D/disparity/TRAIN/A/0000/left/0006.pfm")
                    .as_path()
            )
        );
        assert_eq!(
            s[3].disparity.as_deref(),
            Some(r.join("Monkaa/disparity/eating_x2/left/0000.pfm").as_path())
        );
        assert!(s.iter().all(|s| s.density == GroundTruthDensity::Dense));
        // Files that are indexed but absent: the B/0001 right view and disparities.
        let missing = super::super::missing_files(&s);
        assert!(
            missing
                .contains(&r.join("FlyingThings3D/frames_finalpass/TRAIN/B/0001/right/0010.png"))
        );
        assert!(!missing.contains(&s[0].left));
    }

    #[test]
    fn test_split_and_cleanpass() {
        let dir = tree();
        let s = index_sceneflow(dir.path(), Pass::Final, SceneFlowSplit::Test, &[]).unwrap();
        assert_eq!(s.len(), 2);
        assert!(s.iter().all(|s| s.name.starts_with("FlyingThings3D/TEST/")));
        let clean = index_sceneflow(dir.path(), Pass::Clean, SceneFlowSplit::Train, &[]).unwrap();
        assert_eq!(clean.len(), 3);
        assert!(clean[0].left.to_string_lossy().contains("frames_cleanpass"));
        assert!(clean[2].name.starts_with("Driving/35mm_focallength"));
    }

    #[test]
    fn exclusion_list_removes_matching_left_images() {
        let dir = tree();
        let list = dir.path().join("exclude.txt");
        std::fs::write(&list, "# bad frames\n\nTRAIN/A/0000/left/0007.png\n  Monkaa/frames_finalpass/eating_x2/left/0000.png \n").unwrap();
        let exclude = read_exclusion_list(&list).unwrap();
        let s = index_sceneflow(dir.path(), Pass::Final, SceneFlowSplit::Train, &exclude).unwrap();
        let names: Vec<&str> = s.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names.len(), 3);
        assert!(!names.contains(&"FlyingThings3D/TRAIN/A/0000/0007"));
        assert!(!names.contains(&"Monkaa/eating_x2/0000"));
    }

    #[test]
    fn an_empty_root_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let err = index_sceneflow(dir.path(), Pass::Final, SceneFlowSplit::Test, &[]).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains(&dir.path().display().to_string()) && msg.contains("TEST"),
            "{msg}"
        );
    }
}
