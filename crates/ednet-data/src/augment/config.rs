//! The `[augment]` section of a training configuration: a preset and per-key overrides.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::Augmentation;
use crate::dataset::DatasetSpec;
use crate::error::{DataError, Result};

/// A named set of augmentation parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// AANet's recipe, the paper's ([`Augmentation::aanet`]).
    #[default]
    Aanet,
    /// RAFT-Stereo's Scene Flow augmentor ([`Augmentation::raft`]).
    Raft,
    /// Nothing ([`Augmentation::none`]).
    None,
}

ednet_cli::value_enum!(Preset);

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Aanet, Preset::Raft, Preset::None];

    /// The preset's name in configs and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Aanet => "aanet",
            Preset::Raft => "raft",
            Preset::None => "none",
        }
    }

    /// The preset's parameters.
    pub fn parameters(self) -> Augmentation {
        match self {
            Preset::Aanet => Augmentation::aanet(),
            Preset::Raft => Augmentation::raft(),
            Preset::None => Augmentation::none(),
        }
    }
}

/// `[augment]`: `preset` (default `aanet`) and any of its parameters overridden.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentSection {
    /// The starting point.
    #[serde(default)]
    pub preset: Preset,
    /// Probability of one colour operation instead of all of them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub color_single: Option<f64>,
    /// Probability that each colour operation fires.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub color_each: Option<f64>,
    /// Contrast factor range.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contrast: Option<[f64; 2]>,
    /// Gamma range.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gamma: Option<[f64; 2]>,
    /// Brightness factor range.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub brightness: Option<[f64; 2]>,
    /// Hue shift range.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hue: Option<[f64; 2]>,
    /// Saturation factor range.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub saturation: Option<[f64; 2]>,
    /// Probability that each view draws its own colour jitter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub asymmetric: Option<f64>,
    /// Probability of the vertical flip.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vflip: Option<f64>,
    /// Probability of the horizontal flip with the views swapped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hflip: Option<f64>,
    /// Probability of the eraser.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eraser: Option<f64>,
    /// Least and most erased rectangles.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eraser_count: Option<[usize; 2]>,
    /// Least and most side of an erased rectangle, in pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eraser_size: Option<[usize; 2]>,
    /// Range of `log2` of the spatial scale.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<[f64; 2]>,
    /// Probability of the spatial scale.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale_prob: Option<f64>,
    /// Largest `|log2|` of each axis' stretch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stretch: Option<f64>,
    /// Probability of the stretch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stretch_prob: Option<f64>,
    /// Largest vertical offset of the right view's crop, in rows.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yjitter: Option<usize>,
}

impl AugmentSection {
    /// A section naming `preset` and overriding nothing.
    pub fn preset(preset: Preset) -> Self {
        AugmentSection {
            preset,
            ..Default::default()
        }
    }

    /// The preset's parameters with the overrides applied, range-checked (the error names
    /// the key).
    pub fn resolve(&self) -> Result<Augmentation, String> {
        let mut a = self.preset.parameters();
        fn set<T: Copy>(target: &mut T, value: Option<T>) {
            if let Some(v) = value {
                *target = v;
            }
        }
        set(&mut a.color.single, self.color_single);
        set(&mut a.color.each, self.color_each);
        set(&mut a.color.contrast, self.contrast);
        set(&mut a.color.gamma, self.gamma);
        set(&mut a.color.brightness, self.brightness);
        set(&mut a.color.hue, self.hue);
        set(&mut a.color.saturation, self.saturation);
        set(&mut a.color.asymmetric, self.asymmetric);
        set(&mut a.vflip, self.vflip);
        set(&mut a.hflip, self.hflip);
        set(&mut a.eraser.prob, self.eraser);
        set(&mut a.eraser.count, self.eraser_count);
        set(&mut a.eraser.size, self.eraser_size);
        set(&mut a.scale.log2_range, self.scale);
        set(&mut a.scale.prob, self.scale_prob);
        set(&mut a.scale.max_log2_stretch, self.stretch);
        set(&mut a.scale.stretch_prob, self.stretch_prob);
        set(&mut a.yjitter, self.yjitter);
        a.validate()?;
        Ok(a)
    }
}

/// What `ednet-data augment --grid` reads from a training configuration: its dataset
/// (paths resolved against the file's folder), `[augment]` and `[train] crop`; every other
/// section and key is left to `ednet-train`, which checks them.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingView {
    /// `[dataset]`.
    pub dataset: DatasetSpec,
    /// `[augment]` (the default section when absent).
    pub augment: AugmentSection,
    /// `[train] crop` (ednet-train's default 320 x 640 when absent).
    pub crop: (usize, usize),
}

impl TrainingView {
    /// Reads the parts of a training configuration file the augmentation needs.
    pub fn load(path: &Path) -> Result<Self> {
        #[derive(Deserialize)]
        struct Train {
            crop: Option<[usize; 2]>,
        }
        #[derive(Deserialize)]
        struct File {
            dataset: DatasetSpec,
            #[serde(default)]
            augment: AugmentSection,
            train: Option<toml::Value>,
        }
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        let file: File =
            toml::from_str(&text).map_err(|e| DataError::format(path, e.to_string()))?;
        let crop = match file.train {
            Some(train) => {
                let train: Train = train.try_into().map_err(|e: toml::de::Error| {
                    DataError::format(path, format!("[train]: {e}"))
                })?;
                train.crop
            }
            None => None,
        }
        .unwrap_or([320, 640]);
        let base = path.parent().unwrap_or(Path::new("."));
        Ok(TrainingView {
            dataset: file.dataset.resolved_against(base),
            augment: file.augment,
            crop: (crop[0], crop[1]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_replace_the_presets_values_and_bad_ones_name_their_key() {
        let section: AugmentSection =
            toml::from_str("preset = \"aanet\"\ngamma = [0.8, 1.2]\nvflip = 0.0").unwrap();
        let a = section.resolve().unwrap();
        assert_eq!(a.color.gamma, [0.8, 1.2]);
        assert_eq!(a.vflip, 0.0);
        assert_eq!(a.color.contrast, Augmentation::aanet().color.contrast);
        let bad: AugmentSection = toml::from_str("hue = [0.0, 0.7]").unwrap();
        assert!(bad.resolve().unwrap_err().contains("augment.hue"));
        let bad: AugmentSection = toml::from_str("vflip = 1.5").unwrap();
        assert!(bad.resolve().unwrap_err().contains("augment.vflip"));
        let typo = toml::from_str::<AugmentSection>("vflp = 0.5").unwrap_err();
        assert!(typo.to_string().contains("vflp"), "{typo}");
        let preset = toml::from_str::<AugmentSection>("preset = \"autoaugment\"").unwrap_err();
        assert!(preset.to_string().contains("aanet"), "{preset}");
    }
}
