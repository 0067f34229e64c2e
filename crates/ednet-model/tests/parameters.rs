//! Parameter counts and tensor layout against the spec's reference numbers.

use burn::tensor::Device;
use ednet_model::summary::{ParameterSummary, tensors};
use ednet_model::{EdNet, EdNetConfig, Variant};

#[test]
fn ednet_f_has_the_reference_parameter_count() {
    let model = EdNet::new(&EdNetConfig::default(), &Device::flex());
    let summary = ParameterSummary::of(&model);
    println!("{summary}");
    assert_eq!(summary.trainable, 73_223_600);
    assert_eq!(summary.trainable_tensors, 232);
    assert_eq!(summary.running_statistics, 27_712);
    for t in tensors(&model).iter().take(400) {
        println!("{} {:?}", t.path, t.shape);
    }
}

#[test]
fn ednet_ns_drops_the_squeezed_volume() {
    let model = EdNet::new(&EdNetConfig::with_variant(Variant::Ns), &Device::flex());
    assert_eq!(ParameterSummary::of(&model).trainable, 72_986_800);
}

fn trainable(variant: Variant) -> usize {
    ParameterSummary::of(&EdNet::new(
        &EdNetConfig::with_variant(variant),
        &Device::flex(),
    ))
    .trainable
}

#[test]
fn every_variants_parameter_count_follows_from_ednet_f_by_hand() {
    const F: usize = 73_223_600;
    // The attention branch of one residual module: Conv1x1(10, 16) + BN (16 weights, 16
    // biases), Conv3x3(16, 16) + BN, Conv1x1(16, 1).
    let attention = 10 * 16 + 32 + 16 * 16 * 9 + 32 + 16;
    // One attention-based residual module over C feature channels (hourglass P = 32).
    let attention_module = |c: usize| {
        let cin = c + 10;
        attention
            + cin * 32 * 9 + 64 // c1 + BN
            + 32 * 64 * 9 + 128 // c2
            + 64 * 128 * 9 + 256 // c3
            + 128 * 128 * 9 + 256 // c4
            + 128 * 64 * 9 + 128 // c5 (transposed) + BN
            + 64 * 32 * 9 + 64 // c6
            + cin * 32 // redir1
            + 64 * 64 // redir2
            + 32 // res
    };
    // The normal module: no attention, c1 2P wide, c2 2P -> 2P.
    let normal_module =
        |c: usize| attention_module(c) - attention + (c + 10) * 32 * 9 + 64 + 32 * 64 * 9;
    let residual_modules = attention_module(64) + 2 * attention_module(32);
    let direct_heads = 64 * 9 + 32 * 9 + 32 * 9;
    // The squeezed concatenation: conv_compress ResBlock(256, 32), three Conv3d + two BN3d,
    // and 24 more conv3_1 input channels (its 3x3 convolution and its 1x1 shortcut).
    let res_block_256_32 = 256 * 32 * 9 + 32 + 64 + 32 * 32 * 9 + 32 + 64 + 256 * 32 + 32 + 64;
    let squeezed =
        res_block_256_32 + 64 * 32 * 27 + 64 + 32 * 32 * 27 + 64 + 32 * 27 + 24 * 256 * 10;
    let correlation = 24 * 256 * 10;
    let no_residual = F - residual_modules + direct_heads;
    assert_eq!(trainable(Variant::F), F);
    assert_eq!(trainable(Variant::Ns), F - squeezed);
    assert_eq!(trainable(Variant::Nr), no_residual);
    assert_eq!(trainable(Variant::Nrs), no_residual - squeezed);
    assert_eq!(trainable(Variant::NrCo), no_residual - correlation);
    assert_eq!(
        trainable(Variant::Na),
        F - residual_modules + normal_module(64) + 2 * normal_module(32)
    );
    // The independent PyTorch implementation's counts (scripts/pytorch_reference.py --keys).
    assert_eq!(trainable(Variant::Nrs), 71_919_360);
    assert_eq!(trainable(Variant::NrCo), 72_094_720);
    assert_eq!(trainable(Variant::Nr), 72_156_160);
    assert_eq!(trainable(Variant::Na), 73_316_960);
}

/// Collects `(path, id)` of every float parameter.
#[derive(Default)]
struct Ids {
    path: Vec<String>,
    ids: Vec<(String, u64)>,
}

impl burn::module::ModuleVisitor for Ids {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(
        &mut self,
        param: &burn::module::Param<burn::tensor::Tensor<D>>,
    ) {
        // Batch-norm running statistics are visited as temporary parameters with fresh ids;
        // only the trainable tensors carry optimiser state.
        if !self.path.last().is_some_and(|p| p.starts_with("running_")) {
            self.ids.push((self.path.join("."), param.id.val()));
        }
    }
}

#[test]
fn parameter_ids_depend_only_on_module_paths() {
    use burn::module::Module;
    let device = Device::flex();
    let collect = |model: &EdNet| {
        let mut ids = Ids::default();
        model.visit(&mut ids);
        ids.ids
    };
    let a = collect(&EdNet::new_seeded(&EdNetConfig::default(), &device, 1));
    let b = collect(&EdNet::new_seeded(&EdNetConfig::default(), &device, 2));
    assert_eq!(a.len(), 232);
    assert!(a == b, "ids differ between two networks");
    let unique: std::collections::HashSet<u64> = a.iter().map(|(_, id)| *id).collect();
    assert_eq!(unique.len(), a.len(), "ids collide");
    // A fresh, unmapped network draws other ids.
    let fresh = collect(&EdNet::new(&EdNetConfig::default(), &device));
    assert!(fresh != a, "a fresh network has path-derived ids");
}

/// A seeded network is drawn on burn-flex and moved to its device: on another autodiff
/// device its weights must arrive as trainable leaves (they once arrived untracked, and
/// training on wgpu failed in its first backward pass). That the values are flex's is tested
/// in the GPU suite (the global generator is shared by this binary's parallel tests).
#[cfg(feature = "ndarray")]
#[test]
fn a_seeded_network_moved_to_another_autodiff_device_stays_trainable() {
    #[allow(deprecated)]
    let other = Device::ndarray().autodiff();
    let model = EdNet::new_seeded(&EdNetConfig::default(), &other, 4);
    let weight = model.disp3.weight.val();
    assert!(weight.is_autodiff() && weight.is_require_grad());
    let grads = (weight.clone() * weight.clone()).sum().backward();
    let grad = weight.grad(&grads).expect("the weight gets a gradient");
    let twice: Vec<f32> = (weight.clone().inner() * 2.0)
        .into_data()
        .try_to_vec()
        .unwrap();
    assert_eq!(grad.into_data().try_to_vec::<f32>().unwrap(), twice);
}
