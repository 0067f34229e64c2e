//! EDNet: encoder, combined volume, aggregation, decoder, residual refinement.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use ednet_backend::device::initialisation_device;
use ednet_backend::ops::bilinear_resize;

use crate::blocks::conv::{ConvLeaky, UpConv, iconv};
use crate::blocks::cost_volume::{SqueezedConcatenation, correlation_volume};
use crate::blocks::layers::{Conv2d, ConvSpec, ConvTranspose2d, relu};
use crate::blocks::res_block::ResBlock;
use crate::blocks::residual::{ResidualKind, ResidualModule, ResidualSpec};
use crate::config::EdNetConfig;
use crate::param_ids::{Materialise, PathDerivedIds};

/// The four predictions of a training forward, all `[N, 1, h, w]` in full-resolution
/// pixel units.
#[derive(Debug, Clone)]
pub struct MultiScale {
    /// Full resolution.
    pub full: Tensor<4>,
    /// 1/2 resolution.
    pub half: Tensor<4>,
    /// 1/4 resolution.
    pub quarter: Tensor<4>,
    /// 1/8 resolution.
    pub eighth: Tensor<4>,
}

impl MultiScale {
    /// The predictions from full to 1/8 resolution.
    pub fn into_vec(self) -> Vec<Tensor<4>> {
        vec![self.full, self.half, self.quarter, self.eighth]
    }
}

/// The EDNet network. Field names follow the public PyTorch implementation's modules.
#[derive(Module, Debug)]
pub struct EdNet {
    /// conv(3, 64, k7, s2).
    pub conv1: ConvLeaky,
    /// ResBlock(64, 128, s2).
    pub conv2: ResBlock,
    /// ResBlock(128, 256, s2).
    pub conv3: ResBlock,
    /// ResBlock(256, 32) on the left conv3 features.
    pub conv_redir: ResBlock,
    /// ResBlock(256, 32) compressing both views before the concatenation volume.
    pub conv_compress: Option<ResBlock>,
    /// 3-D aggregation of the concatenation volume.
    pub conv3d: Option<SqueezedConcatenation>,
    /// ResBlock(80, 256) on the combined volume.
    pub conv3_1: ResBlock,
    /// ResBlock(256, 512, s2).
    pub conv4: ResBlock,
    /// ResBlock(512, 512).
    pub conv4_1: ResBlock,
    /// ResBlock(512, 512, s2).
    pub conv5: ResBlock,
    /// ResBlock(512, 512).
    pub conv5_1: ResBlock,
    /// ResBlock(512, 1024, s2).
    pub conv6: ResBlock,
    /// ResBlock(1024, 1024).
    pub conv6_1: ResBlock,
    /// upconv(1024, 512).
    pub upconv5: UpConv,
    /// upconv(512, 256).
    pub upconv4: UpConv,
    /// upconv(256, 128).
    pub upconv3: UpConv,
    /// upconv(128, 64).
    pub upconv2: UpConv,
    /// upconv(64, 32).
    pub upconv1: UpConv,
    /// upconv(32, 16).
    pub upconv0: UpConv,
    /// iconv(1024, 512).
    pub iconv5: ConvTranspose2d,
    /// iconv(768, 256).
    pub iconv4: ConvTranspose2d,
    /// iconv(384, 128).
    pub iconv3: ConvTranspose2d,
    /// iconv(192, 64).
    pub iconv2: ConvTranspose2d,
    /// iconv(96, 32).
    pub iconv1: ConvTranspose2d,
    /// iconv(19, 32).
    pub iconv0: ConvTranspose2d,
    /// Conv2d(128, 1, k3, no bias): the 1/8 prediction.
    pub disp3: Conv2d,
    /// Conv2d(64, 1, k3, no bias): the direct 1/4 prediction of the variants without
    /// residual modules (NRS, NRCo, NR).
    pub disp2: Option<Conv2d>,
    /// Conv2d(32, 1, k3, no bias): the direct 1/2 prediction (NRS, NRCo, NR).
    pub disp1: Option<Conv2d>,
    /// Conv2d(32, 1, k3, no bias): the direct full-resolution prediction (NRS, NRCo, NR).
    pub disp0: Option<Conv2d>,
    /// Residual module at 1/4.
    pub res_submodule_2: Option<ResidualModule>,
    /// Residual module at 1/2.
    pub res_submodule_1: Option<ResidualModule>,
    /// Residual module at full resolution.
    pub res_submodule_0: Option<ResidualModule>,
    /// Disparity levels at 1/8 (`max_disp / 8`).
    pub levels: usize,
    /// Whether the correlation volume is used.
    pub use_correlation: bool,
}

/// What the encoder computes for one view: its features at 1/2, 1/4 and 1/8.
#[derive(Debug, Clone)]
pub struct Features {
    /// `conv1`: `[N, 64, H/2, W/2]`.
    pub conv1: Tensor<4>,
    /// `conv2`: `[N, 128, H/4, W/4]`.
    pub conv2: Tensor<4>,
    /// `conv3`: `[N, 256, H/8, W/8]`.
    pub conv3: Tensor<4>,
}

/// The 2-D aggregation encoder's outputs, from 1/8 to 1/64 (the decoder's skips).
#[derive(Debug, Clone)]
pub struct Aggregated {
    /// `conv3_1`: `[N, 256, H/8, W/8]`.
    pub conv3_1: Tensor<4>,
    /// `conv4_1`: `[N, 512, H/16, W/16]`.
    pub conv4_1: Tensor<4>,
    /// `conv5_1`: `[N, 512, H/32, W/32]`.
    pub conv5_1: Tensor<4>,
    /// `conv6_1`: `[N, 1024, H/64, W/64]`.
    pub conv6_1: Tensor<4>,
}

/// What the decoder hands to the refinement: the 1/8 prediction and the decoder features
/// of the three finer scales.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// The 1/8 prediction `[N, 1, H/8, W/8]` (full-resolution pixel units).
    pub eighth: Tensor<4>,
    /// `iconv2`: `[N, 64, H/4, W/4]`.
    pub iconv2: Tensor<4>,
    /// `iconv1`: `[N, 32, H/2, W/2]`.
    pub iconv1: Tensor<4>,
    /// `iconv0`: `[N, 32, H, W]`.
    pub iconv0: Tensor<4>,
}

/// Bilinear x2 upsampling with `align_corners = false`; values are not rescaled. Written as
/// matrix products ([`bilinear_resize`]) so that it has a backward on every backend.
pub fn upsample2(t: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = t.dims();
    bilinear_resize(t, [2 * h, 2 * w])
}

impl EdNet {
    /// A freshly initialised network (Kaiming-normal 2-D convolutions, zero biases).
    ///
    /// # Panics
    /// If `config` is invalid (see [`EdNetConfig::validate`]).
    pub fn new(config: &EdNetConfig, device: &Device) -> Self {
        if let Err(e) = config.validate() {
            panic!("invalid EDNet configuration: {e}");
        }
        let v = config.variant;
        let residual = |scale: usize, feature_channels: usize| {
            v.residual().then(|| {
                ResidualSpec {
                    scale,
                    feature_channels,
                    kind: if v.attention() {
                        ResidualKind::Attention
                    } else {
                        ResidualKind::Normal
                    },
                    error_map: config.error_maps_at.contains(&scale),
                }
                .init(device)
            })
        };
        let head = |channels: usize| {
            v.direct_heads()
                .then(|| ConvSpec::new(channels, 1, 3).without_bias().init(device))
        };
        EdNet {
            conv1: ConvLeaky::new(3, 64, 7, 2, device),
            conv2: ResBlock::new(64, 128, 2, device),
            conv3: ResBlock::new(128, 256, 2, device),
            conv_redir: ResBlock::new(256, 32, 1, device),
            conv_compress: v
                .squeezed_concatenation()
                .then(|| ResBlock::new(256, 32, 1, device)),
            conv3d: v
                .squeezed_concatenation()
                .then(|| SqueezedConcatenation::new(64, device)),
            conv3_1: ResBlock::new(config.combined_channels(), 256, 1, device),
            conv4: ResBlock::new(256, 512, 2, device),
            conv4_1: ResBlock::new(512, 512, 1, device),
            conv5: ResBlock::new(512, 512, 2, device),
            conv5_1: ResBlock::new(512, 512, 1, device),
            conv6: ResBlock::new(512, 1024, 2, device),
            conv6_1: ResBlock::new(1024, 1024, 1, device),
            upconv5: UpConv::new(1024, 512, device),
            upconv4: UpConv::new(512, 256, device),
            upconv3: UpConv::new(256, 128, device),
            upconv2: UpConv::new(128, 64, device),
            upconv1: UpConv::new(64, 32, device),
            upconv0: UpConv::new(32, 16, device),
            iconv5: iconv(1024, 512, device),
            iconv4: iconv(768, 256, device),
            iconv3: iconv(384, 128, device),
            iconv2: iconv(192, 64, device),
            iconv1: iconv(96, 32, device),
            iconv0: iconv(19, 32, device),
            disp3: ConvSpec::new(128, 1, 3).without_bias().init(device),
            disp2: head(64),
            disp1: head(32),
            disp0: head(32),
            res_submodule_2: residual(2, 64),
            res_submodule_1: residual(1, 32),
            res_submodule_0: residual(0, 32),
            levels: config.levels(),
            use_correlation: v.correlation(),
        }
    }

    /// A network initialised from `seed`: the same seed gives the same weights on every
    /// device, because they are drawn on the CPU ([`initialisation_device`]) and then moved
    /// to `device`. Parameters are materialised in module order right away, so the values do
    /// not depend on what the caller does first, and their ids are path-derived
    /// ([`EdNet::with_stable_param_ids`]). Safe to call from several threads at once: the
    /// draws hold [`ednet_backend::random::exclusive_draws`].
    pub fn new_seeded(config: &EdNetConfig, device: &Device, seed: u64) -> Self {
        // Another device than the CPU one draws there and moves the weights over.
        // Drawn with `device`'s autodiff context: a tensor moved to another device keeps its
        // own, so weights drawn without it would reach an autodiff GPU device untracked.
        let cpu = initialisation_device()
            .filter(|cpu| cpu != device)
            .map(|cpu| {
                if device.is_autodiff() {
                    cpu.autodiff()
                } else {
                    cpu
                }
            });
        let draw_on = cpu.clone().unwrap_or_else(|| device.clone());
        // The generator is the process's: no other thread draws between the seed and the
        // last weight.
        let model = ednet_backend::random::exclusive_draws(|| {
            draw_on.seed(seed);
            let model = Self::new(config, &draw_on);
            model.visit(&mut Materialise);
            model
        });
        let model = if cpu.is_some() {
            model.fork(device)
        } else {
            model
        };
        model.with_stable_param_ids()
    }

    /// The same network with parameter ids derived from the parameters' module paths
    /// (`conv1.0.weight`, ...), so that optimiser state saved by one process applies to the
    /// parameters of another. [`EdNet::new_seeded`] already does this.
    pub fn with_stable_param_ids(self) -> Self {
        self.map(&mut PathDerivedIds { path: Vec::new() })
    }

    /// Stage 1, the encoder (weights shared by both views): `[N, 3, H, W]` to features at
    /// 1/2, 1/4 and 1/8.
    pub fn features(&self, image: Tensor<4>) -> Features {
        let conv1 = self.conv1.forward(image);
        let conv2 = self.conv2.forward(conv1.clone());
        let conv3 = self.conv3.forward(conv2.clone());
        Features {
            conv1,
            conv2,
            conv3,
        }
    }

    /// Stage 2, the combined cost volume of Section III-B at 1/8: [redir (32), correlation
    /// (D), squeezed concatenation (D)] of the two views' `conv3` features.
    pub fn cost_volume(&self, left: Tensor<4>, right: Tensor<4>) -> Tensor<4> {
        let mut parts = vec![self.conv_redir.forward(left.clone())];
        if self.use_correlation {
            parts.push(correlation_volume(left.clone(), right.clone(), self.levels));
        }
        if let (Some(compress), Some(aggregate)) = (&self.conv_compress, &self.conv3d) {
            parts.push(aggregate.forward(
                compress.forward(left),
                compress.forward(right),
                self.levels,
            ));
        }
        Tensor::cat(parts, 1)
    }

    /// Stage 3, the 2-D aggregation encoder: the combined volume down to 1/64.
    pub fn aggregation(&self, volume: Tensor<4>) -> Aggregated {
        let conv3_1 = self.conv3_1.forward(volume);
        let conv4_1 = self.conv4_1.forward(self.conv4.forward(conv3_1.clone()));
        let conv5_1 = self.conv5_1.forward(self.conv5.forward(conv4_1.clone()));
        let conv6_1 = self.conv6_1.forward(self.conv6.forward(conv5_1.clone()));
        Aggregated {
            conv3_1,
            conv4_1,
            conv5_1,
            conv6_1,
        }
    }

    /// Stage 4, the decoder: `upconv` + skip + `iconv` from 1/64 to full resolution, and the
    /// 1/8 prediction. `left_features` and `left` (the normalised left image) give the skips
    /// of the three finest scales.
    pub fn decoder(
        &self,
        aggregated: Aggregated,
        left_features: &Features,
        left: &Tensor<4>,
    ) -> Decoded {
        let step = |up: &UpConv, i: &ConvTranspose2d, x: Tensor<4>, skip: Tensor<4>| {
            i.forward(Tensor::cat(vec![up.forward(x), skip], 1))
        };
        let a = aggregated;
        let iconv5 = step(&self.upconv5, &self.iconv5, a.conv6_1, a.conv5_1);
        let iconv4 = step(&self.upconv4, &self.iconv4, iconv5, a.conv4_1);
        let iconv3 = step(&self.upconv3, &self.iconv3, iconv4, a.conv3_1);
        let eighth = relu(self.disp3.forward(iconv3.clone()));
        let f = left_features;
        let iconv2 = step(&self.upconv2, &self.iconv2, iconv3, f.conv2.clone());
        let iconv1 = step(&self.upconv1, &self.iconv1, iconv2.clone(), f.conv1.clone());
        let iconv0 = step(&self.upconv0, &self.iconv0, iconv1.clone(), left.clone());
        Decoded {
            eighth,
            iconv2,
            iconv1,
            iconv0,
        }
    }

    /// Stage 5, the three finer predictions, coarse to fine: each scale upsamples the
    /// coarser prediction and adds its residual module's output, or, in the variants without
    /// residual modules, predicts directly from its decoder feature (`disp2..0`).
    pub fn refinement(&self, decoded: Decoded, left: &Tensor<4>, right: &Tensor<4>) -> MultiScale {
        let d = decoded;
        let refine = |module: &Option<ResidualModule>,
                      head: &Option<Conv2d>,
                      coarse: Tensor<4>,
                      feature: Tensor<4>| {
            match (module, head) {
                (Some(m), _) => {
                    let up = upsample2(coarse);
                    relu(up.clone() + m.forward(left.clone(), right.clone(), up, feature))
                }
                (None, Some(head)) => relu(head.forward(feature)),
                // Only a network assembled by hand has neither: upsample the coarser map.
                (None, None) => relu(upsample2(coarse)),
            }
        };
        let quarter = refine(
            &self.res_submodule_2,
            &self.disp2,
            d.eighth.clone(),
            d.iconv2,
        );
        let half = refine(
            &self.res_submodule_1,
            &self.disp1,
            quarter.clone(),
            d.iconv1,
        );
        let full = refine(&self.res_submodule_0, &self.disp0, half.clone(), d.iconv0);
        MultiScale {
            full,
            half,
            quarter,
            eighth: d.eighth,
        }
    }

    /// The four predictions (training mode). `left`, `right`: `[N, 3, H, W]`,
    /// ImageNet-normalised, H and W multiples of 64.
    pub fn forward_multiscale(&self, left: Tensor<4>, right: Tensor<4>) -> MultiScale {
        let l = self.features(left.clone());
        let r = self.features(right.clone());
        let volume = self.cost_volume(l.conv3.clone(), r.conv3);
        let aggregated = self.aggregation(volume);
        let decoded = self.decoder(aggregated, &l, &left);
        self.refinement(decoded, &left, &right)
    }

    /// The full-resolution prediction `[N, 1, H, W]` (inference mode).
    pub fn forward(&self, left: Tensor<4>, right: Tensor<4>) -> Tensor<4> {
        self.forward_multiscale(left, right).full
    }
}
