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

/// `batch` followed by itself: each half has the whole batch's batch-norm statistics (the
/// same samples), so splitting the batch in two must not change the loss or the gradients.
pub fn twice(batch: &Batch) -> Batch {
    let twice = |v: &Vec<f32>| [v.clone(), v.clone()].concat();
    Batch {
        index: batch.index,
        names: [batch.names.clone(), batch.names.clone()].concat(),
        height: batch.height,
        width: batch.width,
        left: twice(&batch.left),
        right: twice(&batch.right),
        disparity: batch.disparity.as_ref().map(twice),
    }
}
