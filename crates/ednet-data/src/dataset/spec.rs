//! A dataset as a configuration file names it, and the split names shared by all datasets.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{
    KittiGroundTruth, KittiSplit, KittiYear, MiddleburyResolution, Pass, SceneFlowSplit,
    index_eth3d, index_file_list, index_kitti, index_middlebury, index_sceneflow,
    read_exclusion_list,
};
use crate::error::{DataError, Result};
use crate::sample::StereoSample;

/// A split, as training and evaluation ask for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training pairs (Scene Flow train; KITTI training ids outside the validation split).
    Train,
    /// Every pair with ground truth (Scene Flow train; all KITTI training images).
    TrainAll,
    /// Validation (Scene Flow: FlyingThings3D TEST; KITTI: ids divisible by 5).
    Val,
    /// Test (Scene Flow: FlyingThings3D TEST; KITTI: the test images, without ground truth).
    Test,
}

impl Split {
    /// Every split.
    pub const ALL: [Split; 4] = [Split::Train, Split::TrainAll, Split::Val, Split::Test];

    /// The split's name in configs and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::TrainAll => "train_all",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

ednet_cli::value_enum!(Split);

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Split::ALL
            .into_iter()
            .find(|split| split.name() == s)
            .ok_or_else(|| format!("unknown split {s:?}: expected train, train_all, val or test"))
    }
}

/// A dataset and where it lives (the `[dataset]` table of a config file).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DatasetSpec {
    /// Scene Flow; `root` holds `FlyingThings3D`, `Monkaa`, `Driving`.
    Sceneflow {
        /// Dataset root.
        root: PathBuf,
        /// Rendering pass (default `final`).
        #[serde(default)]
        pass: Pass,
        /// Optional exclusion list of left images (see [`read_exclusion_list`]).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        exclude: Option<PathBuf>,
    },
    /// KITTI 2012; `root` holds `training` and `testing`.
    Kitti2012 {
        /// Dataset root.
        root: PathBuf,
        /// `occ` (default) or `noc` ground truth.
        #[serde(default)]
        ground_truth: KittiGroundTruth,
    },
    /// KITTI 2015; `root` holds `training` and `testing`.
    Kitti2015 {
        /// Dataset root.
        root: PathBuf,
        /// `occ` (default) or `noc` ground truth.
        #[serde(default)]
        ground_truth: KittiGroundTruth,
    },
    /// KITTI 2012 + 2015 together ("mixed": 394 training pairs).
    KittiMixed {
        /// KITTI 2012 root.
        root_2012: PathBuf,
        /// KITTI 2015 root.
        root_2015: PathBuf,
        /// `occ` (default) or `noc` ground truth.
        #[serde(default)]
        ground_truth: KittiGroundTruth,
    },
    /// Middlebury 2014 (MiddEval3); `root` holds `trainingQ|H|F` and `testQ|H|F`.
    Middlebury {
        /// Dataset root.
        root: PathBuf,
        /// `"Q"`, `"H"` or `"F"` (default: the one present under `root`, else H).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        resolution: Option<MiddleburyResolution>,
    },
    /// ETH3D two-view; `root` holds `two_view_training`, `two_view_training_gt`,
    /// `two_view_test`.
    Eth3d {
        /// Dataset root.
        root: PathBuf,
    },
    /// File lists, one per split, relative to `root`.
    List {
        /// Root that the listed paths are relative to.
        root: PathBuf,
        /// List for `train` and `train_all`.
        #[serde(default)]
        train: Option<PathBuf>,
        /// List for `val`.
        #[serde(default)]
        val: Option<PathBuf>,
        /// List for `test`.
        #[serde(default)]
        test: Option<PathBuf>,
    },
}

impl DatasetSpec {
    /// The same spec with relative paths resolved against `base` (the config file's folder).
    pub fn resolved_against(&self, base: &Path) -> DatasetSpec {
        let fix = |p: &PathBuf| {
            if p.is_absolute() {
                p.clone()
            } else {
                base.join(p)
            }
        };
        let fix_opt = |p: &Option<PathBuf>| p.as_ref().map(fix);
        match self {
            DatasetSpec::Sceneflow {
                root,
                pass,
                exclude,
            } => DatasetSpec::Sceneflow {
                root: fix(root),
                pass: *pass,
                exclude: fix_opt(exclude),
            },
            DatasetSpec::Kitti2012 { root, ground_truth } => DatasetSpec::Kitti2012 {
                root: fix(root),
                ground_truth: *ground_truth,
            },
            DatasetSpec::Kitti2015 { root, ground_truth } => DatasetSpec::Kitti2015 {
                root: fix(root),
                ground_truth: *ground_truth,
            },
            DatasetSpec::KittiMixed {
                root_2012,
                root_2015,
                ground_truth,
            } => DatasetSpec::KittiMixed {
                root_2012: fix(root_2012),
                root_2015: fix(root_2015),
                ground_truth: *ground_truth,
            },
            DatasetSpec::Middlebury { root, resolution } => DatasetSpec::Middlebury {
                root: fix(root),
                resolution: *resolution,
            },
            DatasetSpec::Eth3d { root } => DatasetSpec::Eth3d { root: fix(root) },
            DatasetSpec::List {
                root,
                train,
                val,
                test,
            } => DatasetSpec::List {
                root: fix(root),
                train: fix_opt(train),
                val: fix_opt(val),
                test: fix_opt(test),
            },
        }
    }

    /// Indexes one split of this dataset.
    pub fn index(&self, split: Split) -> Result<Vec<StereoSample>> {
        let kitti_split = match split {
            Split::Train => KittiSplit::Train,
            Split::TrainAll => KittiSplit::TrainAll,
            Split::Val => KittiSplit::Val,
            Split::Test => KittiSplit::Test,
        };
        match self {
            DatasetSpec::Sceneflow {
                root,
                pass,
                exclude,
            } => {
                let exclude = match exclude {
                    Some(path) => read_exclusion_list(path)?,
                    None => Vec::new(),
                };
                let sf_split = match split {
                    Split::Train | Split::TrainAll => SceneFlowSplit::Train,
                    Split::Val | Split::Test => SceneFlowSplit::Test,
                };
                index_sceneflow(root, *pass, sf_split, &exclude)
            }
            DatasetSpec::Kitti2012 { root, ground_truth } => {
                index_kitti(root, KittiYear::K2012, kitti_split, *ground_truth)
            }
            DatasetSpec::Kitti2015 { root, ground_truth } => {
                index_kitti(root, KittiYear::K2015, kitti_split, *ground_truth)
            }
            DatasetSpec::KittiMixed {
                root_2012,
                root_2015,
                ground_truth,
            } => {
                let mut samples =
                    index_kitti(root_2012, KittiYear::K2012, kitti_split, *ground_truth)?;
                for s in &mut samples {
                    s.name = format!("kitti2012/{}", s.name);
                }
                let mut more =
                    index_kitti(root_2015, KittiYear::K2015, kitti_split, *ground_truth)?;
                for s in &mut more {
                    s.name = format!("kitti2015/{}", s.name);
                }
                samples.append(&mut more);
                Ok(samples)
            }
            DatasetSpec::Middlebury { root, resolution } => {
                index_middlebury(root, *resolution, split == Split::Test)
            }
            DatasetSpec::Eth3d { root } => index_eth3d(root, split == Split::Test),
            DatasetSpec::List {
                root,
                train,
                val,
                test,
            } => {
                let list = match split {
                    Split::Train | Split::TrainAll => train,
                    Split::Val => val,
                    Split::Test => test,
                };
                let list = list.as_ref().ok_or_else(|| {
                    DataError::Invalid(format!(
                        "dataset kind \"list\" has no list file for split {split:?} (set dataset.{})",
                        match split {
                            Split::Train | Split::TrainAll => "train",
                            Split::Val => "val",
                            Split::Test => "test",
                        }
                    ))
                })?;
                index_file_list(root, list)
            }
        }
    }
}

#[cfg(test)]
mod split_name_tests {
    use super::*;

    #[test]
    fn every_split_name_parses_to_a_distinct_split() {
        let splits: Vec<Split> = ["train", "train_all", "val", "test"]
            .iter()
            .map(|n| n.parse().unwrap())
            .collect();
        for (i, a) in splits.iter().enumerate() {
            assert!(splits[..i].iter().all(|b| b != a), "{a:?} twice");
        }
        assert!("validation".parse::<Split>().is_err());
    }
}
