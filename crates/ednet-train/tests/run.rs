//! A short training run on the shipped dataset: the run directory's contract.

use std::path::Path;

use burn::tensor::Device;
use ednet_model::weights::load_weights;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::config::TrainConfig;
use ednet_train::run::{Ending, RunOptions, train};

#[test]
fn a_short_run_writes_metrics_and_a_loadable_checkpoint() {
    let config_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml");
    let overrides = [
        "train.epochs=1",
        "validation.max_images=1",
        "train.batch_size=4",
    ]
    .map(String::from);
    let config = TrainConfig::load(&config_path, &overrides).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = train(&config, dir.path(), &RunOptions::default()).unwrap();
    assert_eq!(summary.steps, 2);
    assert_eq!(summary.ending, Ending::Finished);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // Validation at start (epoch 0), two steps, the final validation.
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["epoch"], 0);
    assert!(lines[0]["epe"].as_f64().is_some() && lines[0]["d1_all"].as_f64().is_some());
    for (i, line) in lines[1..3].iter().enumerate() {
        assert_eq!(line["step"], i + 1);
        assert_eq!(line["epoch"], 1);
        assert!(line["loss"].as_f64().unwrap().is_finite());
        assert_eq!(line["lr"], 1e-4);
    }
    assert_eq!(lines[3]["epoch"], 1);
    // The resolved config and a checkpoint that ednet-infer can load.
    let recorded = std::fs::read_to_string(dir.path().join("config.toml")).unwrap();
    assert!(recorded.contains("epochs = 1"));
    let checkpoint = dir.path().join("checkpoints/latest");
    load_weights(
        EdNet::new(&EdNetConfig::default(), &Device::flex()),
        &checkpoint,
    )
    .unwrap();
    // The one validation after training is the best so far; the plot is drawn.
    assert!(
        dir.path()
            .join("checkpoints/best/model.safetensors")
            .is_file()
    );
    assert_eq!(summary.best.unwrap().epoch, 1);
    let svg = std::fs::read_to_string(dir.path().join("curves.svg")).unwrap();
    assert!(svg.contains("<polyline"));
    // A new run initialised from the checkpoint starts from its weights: its validation
    // before any step is the first run's last one.
    let init_config = TrainConfig::load(
        &config_path,
        &[overrides.to_vec(), vec!["train.epochs=0".into()]].concat(),
    )
    .unwrap();
    let second = tempfile::tempdir().unwrap();
    let options = RunOptions {
        init: Some(checkpoint.clone()),
        ..RunOptions::default()
    };
    let initialised = train(&init_config, second.path(), &options).unwrap();
    assert_eq!(
        initialised.initial.unwrap().epe,
        summary.last.unwrap().epe,
        "--init did not load the checkpoint"
    );
    let bad = RunOptions {
        init: Some(dir.path().join("missing.safetensors")),
        ..RunOptions::default()
    };
    let err = train(&init_config, tempfile::tempdir().unwrap().path(), &bad).unwrap_err();
    assert!(
        format!("{err:#}").contains("missing.safetensors"),
        "{err:#}"
    );
    // A second run into the same directory is refused rather than overwriting it.
    let err = train(&config, dir.path(), &RunOptions::default()).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
}

#[test]
fn a_non_finite_loss_stops_the_run_and_keeps_the_last_good_state() {
    let config_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml");
    // A rate that blows the weights up in one step: the second step's loss is not finite.
    let overrides = [
        "train.epochs=1",
        "train.crop=[64, 64]",
        "validation.every_epochs=0",
        "validation.at_start=false",
        "checkpoint.keep_last=0",
        "schedule.lr=1e30",
    ]
    .map(String::from);
    let config = TrainConfig::load(&config_path, &overrides).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let err = format!(
        "{:#}",
        train(&config, dir.path(), &RunOptions::default()).unwrap_err()
    );
    assert!(
        err.contains("step 2") && err.contains("non-finite loss"),
        "{err}"
    );
    let state =
        ednet_train::checkpoint::read_state(&dir.path().join("checkpoints/latest")).unwrap();
    assert_eq!(state.step, 1);
    let steps = std::fs::read_to_string(dir.path().join("metrics.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(steps, 1, "only the good step is logged");
}
