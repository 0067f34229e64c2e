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
