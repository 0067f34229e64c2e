//! Loader throughput: pairs per second from Scene Flow-sized PNG + PFM files to normalised,
//! cropped 320 x 640 batches of 8, for several worker counts, without augmentation and with
//! the `aanet` and `raft` presets. Prints a table.
//!
//! `cargo bench -p ednet-data --bench loader` (uses a temporary synthetic tree of 960 x 540
//! pairs; set `EDNET_BENCH_PAIRS` to change its size).

use std::time::Instant;

use ednet_data::augment::config::Preset;
use ednet_data::dataset::{DatasetSpec, Pass, Split};
use ednet_data::loader::{BatchLoader, LoaderConfig};
use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};

fn main() {
    let pairs: usize = std::env::var("EDNET_BENCH_PAIRS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let dir = tempfile::tempdir().expect("temporary folder");
    write_tree(&SynthRequest {
        layout: SynthLayout::SceneFlow,
        out: dir.path().to_path_buf(),
        pairs,
        height: 540,
        width: 960,
        seed: 1,
    })
    .expect("synthetic tree");
    let spec = DatasetSpec::Sceneflow {
        root: dir.path().into(),
        pass: Pass::Final,
        exclude: None,
    };
    let samples = spec.index(Split::Train).expect("index");
    println!(
        "loader: {} Scene Flow-sized pairs (960 x 540 PNG + PFM), crop 320 x 640, batch 8",
        samples.len()
    );
    println!("| augment | workers | batches | pairs/s | ms per batch of 8 |");
    println!("| --- | --- | --- | --- | --- |");
    let presets = [
        ("none", Preset::None),
        ("aanet", Preset::Aanet),
        ("raft", Preset::Raft),
    ];
    for ((name, preset), workers) in presets
        .into_iter()
        .flat_map(|p| [0, 1, 2].map(move |w| (p, w)))
    {
        let loader = BatchLoader::new(
            samples.clone(),
            LoaderConfig {
                batch_size: 8,
                crop: Some((320, 640)),
                shuffle: true,
                drop_last: true,
                workers,
                prefetch: 4,
                seed: 0,
                augment: preset.parameters(),
            },
        )
        .expect("loader");
        // Warm the page cache once.
        let _ = loader.epoch(0, 0).count();
        let start = Instant::now();
        let mut count = 0;
        for epoch in 1..=3 {
            for batch in loader.epoch(epoch, 0) {
                count += batch.expect("batch").len();
            }
        }
        let secs = start.elapsed().as_secs_f64();
        let batches = count / 8;
        println!(
            "| {name} | {workers} | {batches} | {:.1} | {:.0} |",
            count as f64 / secs,
            1000.0 * secs / batches as f64
        );
    }
}
