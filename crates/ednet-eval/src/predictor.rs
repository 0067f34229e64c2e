//! The entry point for Rust programs that embed EDNet: load a network once, then predict
//! the disparity of any number of stereo pairs, and turn a prediction into depths and a
//! point cloud with a camera's [`Calibration`]. `ednet-infer` is built on this module.
//!
//! ```no_run
//! use ednet_backend::device::BackendKind;
//! use ednet_data::image_io::read_rgb;
//! use ednet_eval::camera::read_calibration;
//! use ednet_eval::predictor::Predictor;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let predictor = Predictor::load("runs/sceneflow/checkpoints/best", BackendKind::Flex)?;
//! let (left, right) = (read_rgb("left.png")?, read_rgb("right.png")?);
//! let disparity = predictor.predict(&left, &right)?; // pixels, at the input's size
//! let calibration = read_calibration("calib.txt".as_ref())?;
//! let depth = disparity.depth(&calibration); // the baseline's unit, +inf where invalid
//! let points = disparity.point_cloud(&left, &calibration, Default::default());
//! # Ok(()) }
//! ```

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use ednet_backend::device::{BackendError, BackendKind, inference_device};
use ednet_data::disparity::DisparityMap;
use ednet_data::image_io::RgbImage;
use ednet_model::weights::{WeightsError, load_weights};
use ednet_model::{EdNet, EdNetConfig, Variant};

use crate::camera::Calibration;
use crate::camera::depth::{DepthMap, Point, PointSelection, depth_map, point_cloud};
use crate::config::{EvalConfig, EvalConfigError};
use crate::consistency::predict_right_disparity;
use crate::inference::{InferenceError, predict_pair};

/// The file of a checkpoint directory that records its network (`[model]`).
pub const CHECKPOINT_CONFIG_FILE: &str = "config.toml";

/// Why a network could not be loaded or a pair predicted.
#[derive(Debug, thiserror::Error)]
pub enum PredictorError {
    /// The backend has no usable device.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// The weights could not be read or do not fit the network.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A checkpoint's `config.toml` could not be read.
    #[error(transparent)]
    CheckpointConfig(#[from] EvalConfigError),
    /// A requested network setting differs from the checkpoint's own.
    #[error("{asked} contradicts the checkpoint: {file} records {recorded}")]
    Contradiction {
        /// What was asked, e.g. `--variant C`.
        asked: String,
        /// The checkpoint's `config.toml`.
        file: PathBuf,
        /// What it records, e.g. `model.variant = "F"`.
        recorded: String,
    },
    /// The network's settings are not valid.
    #[error("invalid network: {0}")]
    Network(String),
    /// The pair cannot be run.
    #[error(transparent)]
    Input(#[from] InferenceError),
}

/// The network to build where the weights alone do not say: a checkpoint directory records
/// its own (`config.toml`), a bare weights file does not. `None` means the checkpoint's value,
/// else EDNet-F / 192.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NetworkChoice {
    /// The variant.
    pub variant: Option<Variant>,
    /// The maximum disparity, a multiple of 8.
    pub max_disp: Option<usize>,
}

impl NetworkChoice {
    /// The network of `weights`: a checkpoint directory's recorded `[model]` (variant,
    /// `max_disp`, `error_maps_at`), with which a given setting must agree; else the given
    /// settings over the defaults.
    pub fn resolve(&self, weights: &Path) -> Result<EdNetConfig, PredictorError> {
        let recorded = weights.join(CHECKPOINT_CONFIG_FILE);
        if !(weights.is_dir() && recorded.is_file()) {
            return Ok(EdNetConfig {
                variant: self.variant.unwrap_or_default(),
                max_disp: self.max_disp.unwrap_or(ednet_model::DEFAULT_MAX_DISP),
                ..EdNetConfig::default()
            });
        }
        let config = EvalConfig::load(&recorded)?.model;
        let contradiction = |asked: String, recorded_value: String| {
            Err(PredictorError::Contradiction {
                asked,
                file: recorded.clone(),
                recorded: recorded_value,
            })
        };
        if let Some(v) = self.variant.filter(|&v| v != config.variant) {
            return contradiction(
                format!("--variant {}", v.name()),
                format!("model.variant = {:?}", config.variant.name()),
            );
        }
        if let Some(m) = self.max_disp.filter(|&m| m != config.max_disp) {
            return contradiction(
                format!("--max-disp {m}"),
                format!("model.max_disp = {}", config.max_disp),
            );
        }
        Ok(config)
    }
}

/// An eval-mode EDNet on a device, ready for any number of pairs.
#[derive(Debug)]
pub struct Predictor {
    model: EdNet,
    config: EdNetConfig,
    device: Device,
}

impl Predictor {
    /// Loads `weights` (a checkpoint directory of ours, a `.safetensors` in the public layout
    /// or a PyTorch `.pth` / `.pt`) onto `backend`; the network is the checkpoint's own, else
    /// EDNet-F with a maximum disparity of 192.
    pub fn load(weights: impl AsRef<Path>, backend: BackendKind) -> Result<Self, PredictorError> {
        Self::load_with(weights, backend, NetworkChoice::default())
    }

    /// [`Predictor::load`] with the network chosen by `choice` (see [`NetworkChoice::resolve`]).
    pub fn load_with(
        weights: impl AsRef<Path>,
        backend: BackendKind,
        choice: NetworkChoice,
    ) -> Result<Self, PredictorError> {
        let weights = weights.as_ref();
        let config = choice.resolve(weights)?;
        Self::load_network(weights, &config, backend)
    }

    /// Builds the network `config` on `backend` and loads `weights` into it.
    pub fn load_network(
        weights: &Path,
        config: &EdNetConfig,
        backend: BackendKind,
    ) -> Result<Self, PredictorError> {
        config.validate().map_err(PredictorError::Network)?;
        let device = inference_device(backend)?;
        let model = load_weights(EdNet::new(config, &device), weights)?;
        Ok(Self::from_model(model, config.clone(), device))
    }

    /// A predictor of a network already built on `device` (for example one being trained).
    pub fn from_model(model: EdNet, config: EdNetConfig, device: Device) -> Self {
        Self {
            model,
            config,
            device,
        }
    }

    /// The network's settings.
    pub fn config(&self) -> &EdNetConfig {
        &self.config
    }

    /// The device the network runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The network itself.
    pub fn model(&self) -> &EdNet {
        &self.model
    }

    /// The left view's disparity in pixels at the pair's exact size: the views are
    /// ImageNet-normalised, padded to a multiple of 64 (zeros at the top and on the right)
    /// and the prediction cropped back.
    ///
    /// On a test pair of the shipped tiny dataset, with an untrained network's weights:
    ///
    /// ```
    /// # use ednet_backend::device::BackendKind;
    /// # use ednet_data::image_io::read_rgb;
    /// # use ednet_eval::predictor::Predictor;
    /// # use ednet_model::{EdNet, EdNetConfig, weights::save_pytorch_safetensors};
    /// # fn main() -> Result<(), Box<dyn std::error::Error>> {
    /// # let dir = tempfile::tempdir()?;
    /// # let weights = dir.path().join("untrained.safetensors");
    /// # let untrained = EdNet::new(&EdNetConfig::default(), &burn::tensor::Device::flex());
    /// # save_pytorch_safetensors(&untrained, &weights)?;
    /// let predictor = Predictor::load(&weights, BackendKind::Flex)?;
    /// let views = concat!(
    ///     env!("CARGO_MANIFEST_DIR"),
    ///     "/../../datasets/tiny-sceneflow/FlyingThings3D/frames_cleanpass/TEST/A/0000"
    /// );
    /// let left = read_rgb(format!("{views}/left/0006.png"))?;
    /// let right = read_rgb(format!("{views}/right/0006.png"))?;
    /// let disparity = predictor.predict(&left, &right)?;
    /// assert_eq!((disparity.width(), disparity.height()), (256, 128));
    /// assert!(disparity.map().data.iter().all(|d| d.is_finite() && *d >= 0.0));
    /// # Ok(()) }
    /// ```
    pub fn predict(&self, left: &RgbImage, right: &RgbImage) -> Result<Disparity, PredictorError> {
        Ok(Disparity::from_map(predict_pair(
            &self.model,
            left,
            right,
            &self.device,
        )?))
    }

    /// The right view's disparity (the mirrored pair through the same network), for the
    /// left-right consistency check.
    pub fn predict_right(
        &self,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<Disparity, PredictorError> {
        Ok(Disparity::from_map(predict_right_disparity(
            &self.model,
            left,
            right,
            &self.device,
        )?))
    }
}

/// A predicted disparity map: pixels of horizontal shift, row-major, at the pair's size.
#[derive(Debug, Clone, PartialEq)]
pub struct Disparity {
    map: DisparityMap,
}

impl Disparity {
    /// Wraps a disparity map.
    pub fn from_map(map: DisparityMap) -> Self {
        Self { map }
    }

    /// The map.
    pub fn map(&self) -> &DisparityMap {
        &self.map
    }

    /// The map, by value.
    pub fn into_map(self) -> DisparityMap {
        self.map
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.map.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.map.height
    }

    /// The disparity at row `y`, column `x`.
    pub fn get(&self, y: usize, x: usize) -> f32 {
        self.map.get(y, x)
    }

    /// The depth of every pixel in the calibration's unit, `Z = focal * baseline / (d +
    /// doffs)`; `+inf` where `d + doffs <= 0`.
    pub fn depth(&self, calibration: &Calibration) -> DepthMap {
        depth_map(&self.map, calibration, None)
    }

    /// The points of the pixels `selection` picks that have a finite depth, coloured from the
    /// `left` view the disparity was predicted for, row by row (X right, Y down, Z forward
    /// from the left camera, in the calibration's unit).
    pub fn point_cloud(
        &self,
        left: &RgbImage,
        calibration: &Calibration,
        selection: PointSelection,
    ) -> Vec<Point> {
        point_cloud(&self.depth(calibration), left, calibration, selection)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::LengthUnit;
    use crate::inference::tests::image;

    #[test]
    fn a_bare_weights_file_takes_the_choice_over_the_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("w.safetensors");
        let default = NetworkChoice::default().resolve(&file).unwrap();
        assert_eq!((default.variant, default.max_disp), (Variant::F, 192));
        let chosen = NetworkChoice {
            variant: Some(Variant::Na),
            max_disp: Some(96),
        };
        let config = chosen.resolve(&file).unwrap();
        assert_eq!((config.variant, config.max_disp), (Variant::Na, 96));
    }

    #[test]
    fn a_checkpoint_records_its_network_and_refuses_a_contradiction() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(CHECKPOINT_CONFIG_FILE),
            "[dataset]\nkind = \"kitti2015\"\nroot = \"/k\"\n[model]\nvariant = \"NA\"\nmax_disp = 96\n",
        )
        .unwrap();
        let config = NetworkChoice::default().resolve(dir.path()).unwrap();
        assert_eq!((config.variant, config.max_disp), (Variant::Na, 96));
        let agreeing = NetworkChoice {
            variant: Some(Variant::Na),
            max_disp: Some(96),
        };
        assert_eq!(agreeing.resolve(dir.path()).unwrap(), config);
        let err = NetworkChoice {
            max_disp: Some(192),
            ..NetworkChoice::default()
        }
        .resolve(dir.path())
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("--max-disp 192") && text.contains("model.max_disp = 96"),
            "{text}"
        );
    }

    #[test]
    fn depth_and_points_follow_the_calibration_pixel_by_pixel() {
        let device = Device::flex();
        let config = EdNetConfig::default();
        let predictor = Predictor::from_model(EdNet::new(&config, &device), config.clone(), device);
        let (left, right) = (image(72, 40, 3), image(72, 40, 9));
        let disparity = predictor.predict(&left, &right).unwrap();
        assert_eq!((disparity.width(), disparity.height()), (72, 40));
        let calibration =
            Calibration::given(700.0, 0.12, LengthUnit::Metre, (None, None), None, (72, 40))
                .unwrap();
        let depth = disparity.depth(&calibration);
        let mut expected_points = 0;
        for y in 0..40 {
            for x in 0..72 {
                let d = f64::from(disparity.get(y, x));
                let z = depth.get(y, x);
                if d > 0.0 {
                    let reference = 700.0 * 0.12 / d;
                    assert!((f64::from(z) - reference).abs() <= 1e-6 * reference, "{z}");
                    expected_points += 1;
                } else {
                    assert_eq!(z, f32::INFINITY);
                }
            }
        }
        let points = disparity.point_cloud(&left, &calibration, PointSelection::default());
        assert_eq!(points.len(), expected_points);
        // The first point is the first pixel with a positive disparity, coloured from it.
        let first = (0..72 * 40)
            .find(|&i| disparity.map().data[i] > 0.0)
            .unwrap();
        assert_eq!(
            points[0].colour,
            [
                left.data[first * 3],
                left.data[first * 3 + 1],
                left.data[first * 3 + 2]
            ]
        );
        let (u, v) = ((first % 72) as f64, (first / 72) as f64);
        let z = 700.0 * 0.12 / f64::from(disparity.map().data[first]);
        let x = (u - 35.5) * z / 700.0;
        let y = (v - 19.5) * z / 700.0;
        for (got, want) in points[0].position.iter().zip([x, y, z]) {
            assert!((f64::from(*got) - want).abs() <= 1e-5 * want.abs().max(1.0));
        }
    }
}
