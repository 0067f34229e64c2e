//! Training-time augmentation: AANet's recipe (colour jitter on the 8-bit views, a vertical
//! flip) and the options of later stereo trainers (colour drawn per view, an eraser on the
//! right view, spatial scale and stretch, a vertical jitter of the right view, a horizontal
//! flip with the views swapped).
//!
//! [`Augmentation`] holds the parameters; [`Augmentation::draw`] turns a random generator
//! into one sample's [`Draw`] (every random choice, so that a sample's augmentation is a
//! function of its seed alone); the loader applies a draw between decoding and
//! normalisation, in this order: scale, crop (the right view's window shifted by the
//! vertical jitter), colour, eraser, vertical flip, horizontal flip.

pub mod config;
pub mod geometry;
pub mod grid;
pub mod ops;
pub mod pil;

use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::disparity::DisparityMap;
use crate::image_io::RgbImage;
use geometry::Rect;

/// One of the five colour operations of AANet's `RandomColor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColorOp {
    /// torchvision `adjust_contrast`.
    Contrast,
    /// torchvision `adjust_gamma` (gain 1).
    Gamma,
    /// torchvision `adjust_brightness`.
    Brightness,
    /// torchvision `adjust_hue`.
    Hue,
    /// torchvision `adjust_saturation`.
    Saturation,
}

impl ColorOp {
    /// The five, in AANet's list order.
    pub const ALL: [ColorOp; 5] = [
        ColorOp::Contrast,
        ColorOp::Gamma,
        ColorOp::Brightness,
        ColorOp::Hue,
        ColorOp::Saturation,
    ];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ColorOp::Contrast => "contrast",
            ColorOp::Gamma => "gamma",
            ColorOp::Brightness => "brightness",
            ColorOp::Hue => "hue",
            ColorOp::Saturation => "saturation",
        }
    }

    /// The operation of that name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|op| op.name() == name)
    }

    /// The factor that leaves an image unchanged (0 for hue, 1 otherwise).
    pub fn identity(self) -> f64 {
        match self {
            ColorOp::Hue => 0.0,
            _ => 1.0,
        }
    }

    /// Applies the operation with `factor` to an 8-bit image, as torchvision does to a PIL
    /// image (the blend factors pass to Pillow as `f32`, gamma and hue stay `f64`).
    pub fn apply(self, image: &mut RgbImage, factor: f64) {
        match self {
            ColorOp::Contrast => pil::contrast(image, factor as f32),
            ColorOp::Gamma => pil::gamma(image, factor),
            ColorOp::Brightness => pil::brightness(image, factor as f32),
            ColorOp::Hue => pil::hue(image, factor),
            ColorOp::Saturation => pil::saturation(image, factor as f32),
        }
    }
}

/// A uniform draw from `[range[0], range[1])` (the value itself when both ends agree).
fn uniform(rng: &mut impl Rng, range: [f64; 2]) -> f64 {
    range[0] + (range[1] - range[0]) * rng.random::<f64>()
}

/// Whether an event of probability `p` happens (one draw, even for 0 and 1, so that the
/// stream of later draws does not depend on `p`).
fn chance(rng: &mut impl Rng, p: f64) -> bool {
    rng.random::<f64>() < p
}

/// The colour jitter: AANet's `RandomColor` with its defaults; torchvision's `ColorJitter`
/// with `single = 0`, `each = 1` and gamma's range at the identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColorJitter {
    /// Probability of applying one operation chosen uniformly; otherwise all of them, in a
    /// random order.
    pub single: f64,
    /// Probability that each chosen operation fires (it then draws its factor).
    pub each: f64,
    /// Contrast factor range.
    pub contrast: [f64; 2],
    /// Gamma range.
    pub gamma: [f64; 2],
    /// Brightness factor range.
    pub brightness: [f64; 2],
    /// Hue shift range (fractions of the colour circle, within `[-0.5, 0.5]`).
    pub hue: [f64; 2],
    /// Saturation factor range.
    pub saturation: [f64; 2],
    /// Probability that each view draws its own jitter; otherwise both share one.
    pub asymmetric: f64,
}

/// One view's colour jitter: whether the one-operation branch was taken, and the operations
/// that fired, in order, with their factors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ColorDraw {
    /// The one-operation branch.
    pub single: bool,
    /// Operations applied in this order.
    pub steps: Vec<(ColorOp, f64)>,
}

impl ColorDraw {
    /// Applies the steps to `image`.
    pub fn apply(&self, image: &mut RgbImage) {
        for &(op, factor) in &self.steps {
            op.apply(image, factor);
        }
    }
}

impl ColorJitter {
    /// The range of `op`.
    pub fn range(&self, op: ColorOp) -> [f64; 2] {
        match op {
            ColorOp::Contrast => self.contrast,
            ColorOp::Gamma => self.gamma,
            ColorOp::Brightness => self.brightness,
            ColorOp::Hue => self.hue,
            ColorOp::Saturation => self.saturation,
        }
    }

    /// The operations taking part: those whose range is not the identity at both ends.
    pub fn enabled(&self) -> Vec<ColorOp> {
        ColorOp::ALL
            .into_iter()
            .filter(|&op| self.range(op) != [op.identity(); 2])
            .collect()
    }

    /// One view's draw.
    pub fn draw(&self, rng: &mut impl Rng) -> ColorDraw {
        let mut ops = self.enabled();
        if ops.is_empty() {
            return ColorDraw::default();
        }
        let single = chance(rng, self.single);
        if single {
            let one = ops[rng.random_range(0..ops.len())];
            ops = vec![one];
        } else {
            ops.shuffle(rng);
        }
        let mut steps = Vec::with_capacity(ops.len());
        for op in ops {
            if chance(rng, self.each) {
                steps.push((op, uniform(rng, self.range(op))));
            }
        }
        ColorDraw { single, steps }
    }

    /// Range checks, naming the key under `augment.`.
    fn validate(&self) -> Result<(), String> {
        probability("augment.color_single", self.single)?;
        probability("augment.color_each", self.each)?;
        probability("augment.asymmetric", self.asymmetric)?;
        for op in ColorOp::ALL {
            let [lo, hi] = self.range(op);
            let key = format!("augment.{}", op.name());
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(format!(
                    "{key} = [{lo}, {hi}] must be finite with low <= high"
                ));
            }
            let allowed = match op {
                ColorOp::Hue => (-0.5..=0.5).contains(&lo) && (-0.5..=0.5).contains(&hi),
                ColorOp::Gamma => lo > 0.0,
                _ => lo >= 0.0,
            };
            if !allowed {
                let rule = match op {
                    ColorOp::Hue => "inside [-0.5, 0.5]",
                    ColorOp::Gamma => "above 0",
                    _ => "at least 0",
                };
                return Err(format!("{key} = [{lo}, {hi}] must be {rule}"));
            }
        }
        Ok(())
    }
}

/// Spatial scale and stretch (RAFT-Stereo's), applied before the crop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpatialScale {
    /// Probability of resizing at all.
    pub prob: f64,
    /// Range of `log2` of the scale (both axes).
    pub log2_range: [f64; 2],
    /// Probability of stretching the axes apart.
    pub stretch_prob: f64,
    /// Largest `|log2|` of each axis' extra stretch.
    pub max_log2_stretch: f64,
}

/// The eraser (RAFT-Stereo's): rectangles of the right view filled with its mean colour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Eraser {
    /// Probability of erasing at all.
    pub prob: f64,
    /// Least and most rectangles (inclusive).
    pub count: [usize; 2],
    /// Least and most width and height of a rectangle in pixels (inclusive).
    pub size: [usize; 2],
}

/// Every augmentation parameter of a training run. [`Augmentation::none`] changes nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Augmentation {
    /// The colour jitter.
    pub color: ColorJitter,
    /// Probability of flipping both views and the disparity upside down.
    pub vflip: f64,
    /// Probability of mirroring left to right with the views swapped (needs the right
    /// view's ground truth).
    pub hflip: f64,
    /// The eraser.
    pub eraser: Eraser,
    /// Spatial scale and stretch.
    pub scale: SpatialScale,
    /// Largest vertical offset of the right view's crop window, in rows (drawn uniformly
    /// in `-yjitter..=yjitter`).
    pub yjitter: usize,
}

/// Every random choice of one sample's augmentation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Draw {
    /// `(scale_x, scale_y)` when the sample is resized.
    pub scale: Option<(f64, f64)>,
    /// The right view's crop window offset in rows.
    pub y_offset: isize,
    /// Whether each view drew its own colour jitter.
    pub asymmetric: bool,
    /// The left view's colour jitter.
    pub left_color: ColorDraw,
    /// The right view's (the left one's unless `asymmetric`).
    pub right_color: ColorDraw,
    /// Rectangles of the right view to erase.
    pub erase: Vec<Rect>,
    /// Flip upside down.
    pub vflip: bool,
    /// Mirror with the views swapped.
    pub hflip: bool,
}

fn probability(key: &str, p: f64) -> Result<(), String> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(format!("{key} = {p} must be a probability in [0, 1]"))
    }
}

impl Augmentation {
    /// No augmentation at all.
    pub fn none() -> Self {
        Augmentation {
            color: ColorJitter {
                single: 0.0,
                each: 0.0,
                contrast: [1.0; 2],
                gamma: [1.0; 2],
                brightness: [1.0; 2],
                hue: [0.0; 2],
                saturation: [1.0; 2],
                asymmetric: 0.0,
            },
            vflip: 0.0,
            hflip: 0.0,
            eraser: Eraser {
                prob: 0.0,
                count: [1, 2],
                size: [50, 100],
            },
            scale: SpatialScale {
                prob: 0.0,
                log2_range: [0.0; 2],
                stretch_prob: 0.0,
                max_log2_stretch: 0.0,
            },
            yjitter: 0,
        }
    }

    /// AANet's training transforms (its `dataloader/transforms.py`): `RandomColor` (one of
    /// the five operations with probability 0.5, otherwise all five in a random order; each
    /// fires with probability 0.5, one factor for both views) and `RandomVerticalFlip`
    /// (probability 0.5). The paper's recipe.
    pub fn aanet() -> Self {
        Augmentation {
            color: ColorJitter {
                single: 0.5,
                each: 0.5,
                contrast: [0.8, 1.2],
                gamma: [0.7, 1.5],
                brightness: [0.5, 2.0],
                hue: [-0.1, 0.1],
                saturation: [0.8, 1.2],
                asymmetric: 0.0,
            },
            vflip: 0.5,
            ..Self::none()
        }
    }

    /// RAFT-Stereo's augmentor for Scene Flow: torchvision's `ColorJitter(brightness 0.4,
    /// contrast 0.4, saturation [0, 1.4], hue 0.5 / 3.14)` (all four, random order), drawn
    /// per view with probability 0.2; the eraser (probability 0.5, 1-2 rectangles of 50-100
    /// pixels); scale `2^U(-0.2, 0.4)` with a stretch of `2^U(-0.2, 0.2)` per axis with
    /// probability 0.8; the right view's crop jittered by up to 2 rows; no flips.
    pub fn raft() -> Self {
        // RAFT-Stereo's own constant: 0.5 / 3.14, not 0.5 / pi.
        #[allow(clippy::approx_constant)]
        let hue = 0.5 / 3.14;
        Augmentation {
            color: ColorJitter {
                single: 0.0,
                each: 1.0,
                contrast: [0.6, 1.4],
                gamma: [1.0; 2],
                brightness: [0.6, 1.4],
                hue: [-hue, hue],
                saturation: [0.0, 1.4],
                asymmetric: 0.2,
            },
            vflip: 0.0,
            hflip: 0.0,
            eraser: Eraser {
                prob: 0.5,
                count: [1, 2],
                size: [50, 100],
            },
            scale: SpatialScale {
                prob: 1.0,
                log2_range: [-0.2, 0.4],
                stretch_prob: 0.8,
                max_log2_stretch: 0.2,
            },
            yjitter: 2,
        }
    }

    /// One sample's random choices, from its own generator. `image` is the decoded
    /// `(height, width)`, `crop` the training crop (the scale is floored so that the crop
    /// fits with 8 pixels to spare, as RAFT-Stereo does).
    pub fn draw(
        &self,
        rng: &mut impl Rng,
        image: (usize, usize),
        crop: Option<(usize, usize)>,
    ) -> Draw {
        let (height, width) = image;
        let scale = chance(rng, self.scale.prob).then(|| {
            let s = uniform(rng, self.scale.log2_range).exp2();
            let (mut sx, mut sy) = (s, s);
            if chance(rng, self.scale.stretch_prob) {
                let st = self.scale.max_log2_stretch;
                sx *= uniform(rng, [-st, st]).exp2();
                sy *= uniform(rng, [-st, st]).exp2();
            }
            if let Some((ch, cw)) = crop {
                let least = ((ch + 8) as f64 / height.max(1) as f64)
                    .max((cw + 8) as f64 / width.max(1) as f64);
                sx = sx.max(least);
                sy = sy.max(least);
            }
            (sx, sy)
        });
        let y_offset = if self.yjitter > 0 {
            let j = self.yjitter as i64;
            rng.random_range(-j..=j) as isize
        } else {
            0
        };
        let left_color = self.color.draw(rng);
        let asymmetric = chance(rng, self.color.asymmetric);
        let right_color = if asymmetric {
            self.color.draw(rng)
        } else {
            left_color.clone()
        };
        let (out_height, out_width) = crop.unwrap_or_else(|| match scale {
            Some((sx, sy)) => {
                let (w, h) = geometry::scaled_size(width, height, sx, sy);
                (h, w)
            }
            None => (height, width),
        });
        let erase = if chance(rng, self.eraser.prob) && out_height > 0 && out_width > 0 {
            let [c0, c1] = self.eraser.count;
            let [s0, s1] = self.eraser.size;
            let n = rng.random_range(c0..=c1);
            (0..n)
                .map(|_| Rect {
                    left: rng.random_range(0..out_width),
                    top: rng.random_range(0..out_height),
                    width: rng.random_range(s0..=s1),
                    height: rng.random_range(s0..=s1),
                })
                .collect()
        } else {
            Vec::new()
        };
        let vflip = chance(rng, self.vflip);
        let hflip = chance(rng, self.hflip);
        Draw {
            scale,
            y_offset,
            asymmetric,
            left_color,
            right_color,
            erase,
            vflip,
            hflip,
        }
    }

    /// Range checks, naming the key under `augment.`.
    pub fn validate(&self) -> Result<(), String> {
        self.color.validate()?;
        probability("augment.vflip", self.vflip)?;
        probability("augment.hflip", self.hflip)?;
        probability("augment.eraser", self.eraser.prob)?;
        probability("augment.scale_prob", self.scale.prob)?;
        probability("augment.stretch_prob", self.scale.stretch_prob)?;
        let [c0, c1] = self.eraser.count;
        if c0 > c1 {
            return Err(format!(
                "augment.eraser_count = [{c0}, {c1}] must have low <= high"
            ));
        }
        let [s0, s1] = self.eraser.size;
        if s0 == 0 || s0 > s1 {
            return Err(format!(
                "augment.eraser_size = [{s0}, {s1}] must have 1 <= low <= high"
            ));
        }
        let [lo, hi] = self.scale.log2_range;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= -3.0 && hi <= 3.0) {
            return Err(format!(
                "augment.scale = [{lo}, {hi}] (log2 of the scale) must have -3 <= low <= high <= 3"
            ));
        }
        let st = self.scale.max_log2_stretch;
        if !(0.0..=2.0).contains(&st) {
            return Err(format!(
                "augment.stretch = {st} (largest |log2| of the stretch) must be in [0, 2]"
            ));
        }
        if self.yjitter > 64 {
            return Err(format!(
                "augment.yjitter = {} rows is more than 64: a vertical disparity that large is \
                 not a rectification error",
                self.yjitter
            ));
        }
        Ok(())
    }
}

impl Default for Augmentation {
    /// No augmentation.
    fn default() -> Self {
        Self::none()
    }
}

/// Both views of a sample and their ground truth, as they go through the augmentation.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoViews {
    /// Left view.
    pub left: RgbImage,
    /// Right view.
    pub right: RgbImage,
    /// Left disparity ground truth.
    pub disparity: Option<DisparityMap>,
    /// Right disparity ground truth (read only for the horizontal flip).
    pub right_disparity: Option<DisparityMap>,
    /// Whether the ground truth is sparse (0 = no value), which the scale respects.
    pub sparse: bool,
}

impl Draw {
    /// The step before the crop: resizes both views and the ground truth.
    pub fn scale_views(&self, views: &mut StereoViews) {
        let Some((sx, sy)) = self.scale else { return };
        views.left = geometry::resize_image(&views.left, sx, sy);
        views.right = geometry::resize_image(&views.right, sx, sy);
        let resize = |map: &DisparityMap| {
            if views.sparse {
                geometry::resize_sparse_disparity(map, sx, sy)
            } else {
                geometry::resize_dense_disparity(map, sx, sy)
            }
        };
        let disparity = views.disparity.as_ref().map(resize);
        let right_disparity = views.right_disparity.as_ref().map(resize);
        views.disparity = disparity;
        views.right_disparity = right_disparity;
    }

    /// The steps after the crop: colour, eraser, vertical flip, horizontal flip. Errors when
    /// the horizontal flip needs the right view's ground truth and the sample has none.
    pub fn finish(&self, views: &mut StereoViews) -> Result<(), String> {
        self.left_color.apply(&mut views.left);
        self.right_color.apply(&mut views.right);
        if !self.erase.is_empty() {
            let colour = geometry::mean_colour(&views.right);
            for &rect in &self.erase {
                geometry::fill(&mut views.right, rect, colour);
            }
        }
        if self.vflip {
            geometry::flip_vertical(&mut views.left);
            geometry::flip_vertical(&mut views.right);
            for map in [&mut views.disparity, &mut views.right_disparity]
                .into_iter()
                .flatten()
            {
                geometry::flip_disparity_vertical(map);
            }
        }
        if self.hflip {
            if views.disparity.is_some() && views.right_disparity.is_none() {
                return Err(
                    "augment.hflip needs the right view's disparity ground truth, \
                            which this sample does not have"
                        .into(),
                );
            }
            std::mem::swap(&mut views.left, &mut views.right);
            std::mem::swap(&mut views.disparity, &mut views.right_disparity);
            geometry::mirror(&mut views.left);
            geometry::mirror(&mut views.right);
            for map in [&mut views.disparity, &mut views.right_disparity]
                .into_iter()
                .flatten()
            {
                geometry::mirror_disparity(map);
            }
        }
        Ok(())
    }
}
