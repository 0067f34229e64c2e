//! One seed, thread count and build give the same run whatever else the machine is doing:
//! a run beside a competing CPU-bound thread writes exactly the files of a run without one
//! (metrics, checkpoints with their batch-norm running statistics, the plot).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use ednet_train::config::TrainConfig;
use ednet_train::run::{RunOptions, train};

/// The smoke config cut to 2 epochs of 4 steps on 64 x 64 crops, validated on one pair
/// after each epoch: eval-mode numbers after steps that ran on any worker.
fn config() -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml");
    let overrides = [
        "train.epochs=2",
        "train.crop=[64, 64]",
        "validation.every_epochs=1",
        "validation.at_start=false",
        "validation.max_images=1",
        "checkpoint.keep_last=1",
    ]
    .map(String::from);
    TrainConfig::load(&path, &overrides).unwrap()
}

/// Runs `f` while one thread spins on the CPU.
fn beside_a_busy_thread<R>(f: impl FnOnce() -> R) -> R {
    let stop = Arc::new(AtomicBool::new(false));
    let spinner = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        })
    };
    let result = f();
    stop.store(true, Ordering::Relaxed);
    spinner.join().unwrap();
    result
}

#[test]
fn a_run_beside_a_busy_thread_writes_the_same_files() {
    let config = config();
    let idle = tempfile::tempdir().unwrap();
    train(&config, idle.path(), &RunOptions::default()).unwrap();
    let expected = files_under(idle.path());
    // The first run's checkpoints (~2 GB) leave the disk before the second writes its own.
    drop(idle);
    let loaded = tempfile::tempdir().unwrap();
    beside_a_busy_thread(|| train(&config, loaded.path(), &RunOptions::default()).unwrap());
    let got = files_under(loaded.path());
    assert!(expected.contains_key("checkpoints/latest/model.safetensors"));
    assert!(expected.contains_key("metrics.jsonl"));
    assert_eq!(
        expected.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &expected {
        assert!(got[name] == *bytes, "{name} differs between the two runs");
    }
}

/// Every file under `dir` (recursively), by its path relative to `dir`, with its bytes.
fn files_under(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut files = std::collections::BTreeMap::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(next) = pending.pop() {
        for entry in std::fs::read_dir(&next).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                pending.push(path);
            } else {
                let name = path.strip_prefix(dir).unwrap().display().to_string();
                files.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    files
}
