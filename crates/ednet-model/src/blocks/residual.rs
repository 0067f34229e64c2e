//! The residual module `Residual_s`: refines an upsampled disparity with the photometric
//! error of warping the right image onto the left. Two kinds: the attention-based module of
//! Section III-C (EDNet-F, EDNet-NS) and the authors' "normal" module (EDNet-NA).

use burn::module::Module;
use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;
use burn::tensor::{Device, Tensor};

use super::attention::SpatialAttention;
use super::hourglass::{HOURGLASS_WIDTH, Hourglass};
use super::warp::warp_right_to_left;

/// Channels of the query: left (3), right (3), error (3), disparity (1).
pub const QUERY_CHANNELS: usize = 10;

/// The two residual modules of the paper's ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResidualKind {
    /// Section III-C: spatial attention over `cat(feature, query)`, hourglass `P` wide at c1.
    Attention,
    /// The public code's `res_submodule` with `res_type = 'normal'`: no attention, input
    /// `cat(left, right, d, error, feature)`, hourglass `2P` wide at c1 and c2.
    Normal,
}

/// The residual module of one scale.
#[derive(Module, Debug)]
pub struct ResidualModule {
    /// Spatial attention; `None` in the normal module ([`ResidualKind::Normal`], EDNet-NA),
    /// which also orders its input differently.
    pub attention: Option<SpatialAttention>,
    /// c1 .. c6 of the hourglass.
    pub hourglass: Hourglass,
    /// The scale `s` (the module works at 1 / 2^s).
    pub scale: usize,
    /// Whether the photometric error map is computed at this scale (zeros otherwise).
    pub use_error_map: bool,
}

/// How a [`ResidualModule`] is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResidualSpec {
    /// The scale `s`: the module works at 1 / 2^s.
    pub scale: usize,
    /// Channels of the decoder feature at this scale.
    pub feature_channels: usize,
    /// Attention-based or normal.
    pub kind: ResidualKind,
    /// Whether the photometric error map is computed (zeros otherwise).
    pub error_map: bool,
}

impl ResidualSpec {
    /// The module.
    pub fn init(&self, device: &Device) -> ResidualModule {
        let in_channels = self.feature_channels + QUERY_CHANNELS;
        let (attention, first_width) = match self.kind {
            ResidualKind::Attention => (
                Some(SpatialAttention::new(QUERY_CHANNELS, device)),
                HOURGLASS_WIDTH,
            ),
            ResidualKind::Normal => (None, 2 * HOURGLASS_WIDTH),
        };
        ResidualModule {
            attention,
            hourglass: Hourglass::new(in_channels, first_width, device),
            scale: self.scale,
            use_error_map: self.error_map,
        }
    }
}

impl ResidualModule {
    /// The residual to add to `up` (both `[N, 1, h, w]`, full-resolution pixel units).
    ///
    /// `left` and `right` are the full-resolution normalised images `[N, 3, H, W]`,
    /// `feature` the decoder feature at this scale `[N, C, h, w]`.
    pub fn forward(
        &self,
        left: Tensor<4>,
        right: Tensor<4>,
        up: Tensor<4>,
        feature: Tensor<4>,
    ) -> Tensor<4> {
        let f = 1usize << self.scale;
        let (left, right) = if f > 1 {
            let pool = |t| avg_pool2d(t, AvgPoolOptions::new([f, f]));
            (pool(left), pool(right))
        } else {
            (left, right)
        };
        let d = up.div_scalar(f as f64);
        let error = if self.use_error_map {
            warp_right_to_left(right.clone(), d.clone()) - left.clone()
        } else {
            left.zeros_like()
        };
        let x = match &self.attention {
            Some(attention) => {
                let query = Tensor::cat(vec![left, right, error, d], 1);
                Tensor::cat(vec![feature, query.clone()], 1) * attention.forward(query)
            }
            None => Tensor::cat(vec![left, right, d, error, feature], 1),
        };
        self.hourglass.forward(x).mul_scalar(f as f64)
    }
}
