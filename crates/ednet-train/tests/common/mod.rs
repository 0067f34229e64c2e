//! Helpers shared by the training tests.

use std::path::Path;

use ednet_data::dataset::{DatasetSpec, Pass, Split};
use ednet_data::loader::{Batch, BatchLoader, LoaderConfig};

/// The first batch of epoch 0 of the shipped tiny Scene Flow set.
pub fn tiny_batch(batch_size: usize, crop: (usize, usize), seed: u64) -> Batch {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/tiny-sceneflow");
    let spec = DatasetSpec::Sceneflow {
        root,
        pass: Pass::Final,
        exclude: None,
    };
    let loader = BatchLoader::new(
        spec.index(Split::Train).unwrap(),
        LoaderConfig {
            batch_size,
            crop: Some(crop),
            workers: 0,
            seed,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    loader.epoch(0, 0).next().unwrap().unwrap()
}

/// A batch of one sample, twice: each half then has the whole batch's batch-norm
/// statistics, so splitting it must not change the loss or the gradient. The crop is
/// 128 x 256 because at 64 x 128 the 1/64 features are 1 x 2 pixels, where batch norm of
/// one sample is degenerate (its output does not depend on its input) and gradients through
/// it are rounding noise.
pub fn doubled_batch() -> Batch {
    let one = tiny_batch(1, (128, 256), 2);
    let twice = |v: &Vec<f32>| [v.clone(), v.clone()].concat();
    Batch {
        index: 0,
        names: vec![one.names[0].clone(), one.names[0].clone()],
        height: one.height,
        width: one.width,
        left: twice(&one.left),
        right: twice(&one.right),
        disparity: one.disparity.as_ref().map(twice),
    }
}
