//! Exact resumption: a run stopped part-way (mid-epoch, or at an epoch end) and resumed
//! reproduces an uninterrupted run bit for bit: its per-step losses, its validation records
//! (eval mode, so the batch-norm running statistics too) and its final weights and running
//! statistics.

use std::path::Path;

use ednet_train::checkpoint::{self, read_state};
use ednet_train::config::TrainConfig;
use ednet_train::run::{Ending, RunOptions, train};

use crate::run_files::eval_mode_state;

/// The smoke config with the paper's augmentation (`aanet`), 2 epochs of 4 steps on 64 x 64
/// crops, validated on one pair after each epoch.
fn config(extra: &[&str]) -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml");
    let mut overrides: Vec<String> = [
        "train.epochs=2",
        "train.crop=[64, 64]",
        "validation.every_epochs=1",
        "validation.max_images=1",
        "validation.at_start=false",
        "checkpoint.keep_last=0",
        "checkpoint.every_steps=0",
        "augment.preset=aanet",
    ]
    .map(String::from)
    .to_vec();
    overrides.extend(extra.iter().map(|s| s.to_string()));
    TrainConfig::load(&path, &overrides).unwrap()
}

/// The `(step, epoch, loss bits)` of every step record.
fn losses(run_dir: &Path) -> Vec<(u64, u64, u64)> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v.get("loss").is_some())
        .map(|v| {
            (
                v["step"].as_u64().unwrap(),
                v["epoch"].as_u64().unwrap(),
                v["loss"].as_f64().unwrap().to_bits(),
            )
        })
        .collect()
}

fn resume(run_dir: &Path, overrides: &[&str]) -> ednet_train::run::RunSummary {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let config = ednet_train::run::resume_config(run_dir, &overrides).unwrap();
    let options = RunOptions {
        resume: true,
        ..RunOptions::default()
    };
    train(&config, run_dir, &options).unwrap()
}

#[test]
fn resumed_runs_reproduce_the_uninterrupted_losses() {
    let reference = tempfile::tempdir().unwrap();
    let summary = train(&config(&[]), reference.path(), &RunOptions::default()).unwrap();
    assert_eq!((summary.steps, summary.ending), (8, Ending::Finished));
    let expected = losses(reference.path());
    assert_eq!(expected.len(), 8);
    let expected_eval = eval_mode_state(reference.path());
    assert_eq!(expected_eval.0.len(), 2, "{:?}", expected_eval.0);
    // Each run's checkpoints take ~1-2 GB: only one run at a time stays on the disk.
    drop(reference);

    // Stopped mid-epoch 2 (after step 6, with a step checkpoint at step 3 before it).
    let mid = tempfile::tempdir().unwrap();
    let first = train(
        &config(&["train.max_steps=6", "checkpoint.every_steps=3"]),
        mid.path(),
        &RunOptions::default(),
    )
    .unwrap();
    assert_eq!((first.steps, first.ending), (6, Ending::StepLimit));
    let latest = checkpoint::find(&mid.path().join("checkpoints"), "latest").unwrap();
    let state = read_state(&latest).unwrap();
    assert_eq!(
        (
            state.step,
            state.epoch,
            state.batches_done,
            state.epoch_complete
        ),
        (6, 2, 2, false)
    );
    // Lines written after the checkpoint (as by a process killed before its next one)
    // are dropped on resume.
    let metrics = mid.path().join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&metrics).unwrap();
    text.push_str("{\"step\": 7, \"epoch\": 2, \"loss\": 1.0, \"lr\": 0.0001}\n");
    std::fs::write(&metrics, text).unwrap();
    let second = resume(mid.path(), &["train.max_steps=0"]);
    assert_eq!((second.steps, second.ending), (8, Ending::Finished));
    assert_eq!(losses(mid.path()), expected);
    assert!(eval_mode_state(mid.path()) == expected_eval);
    drop(mid);

    // Stopped at the end of epoch 1, resumed with more epochs.
    let boundary = tempfile::tempdir().unwrap();
    train(
        &config(&["train.epochs=1"]),
        boundary.path(),
        &RunOptions::default(),
    )
    .unwrap();
    let resumed = resume(boundary.path(), &["train.epochs=2"]);
    assert_eq!(resumed.steps, 8);
    assert_eq!(losses(boundary.path()), expected);
    assert!(eval_mode_state(boundary.path()) == expected_eval);
}

#[test]
fn resuming_needs_a_checkpoint_and_the_same_seed() {
    let dir = tempfile::tempdir().unwrap();
    let options = RunOptions {
        resume: true,
        ..RunOptions::default()
    };
    let err = train(&config(&[]), dir.path(), &options).unwrap_err();
    assert!(err.to_string().contains("no complete checkpoint"), "{err}");
    let stopped = train(
        &config(&["train.max_steps=1"]),
        dir.path(),
        &RunOptions::default(),
    )
    .unwrap();
    assert_eq!(stopped.ending, Ending::StepLimit);
    let err = train(&config(&["train.seed=5"]), dir.path(), &options).unwrap_err();
    assert!(err.to_string().contains("train.seed"), "{err}");
}
