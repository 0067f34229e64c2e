//! The shipped configurations: they parse, carry the paper's recipe, and the KITTI one
//! trains on a (synthetic) KITTI 2015 tree with sparse ground truth.

use std::path::{Path, PathBuf};

use ednet_data::dataset::{DatasetSpec, Split};
use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};
use ednet_train::config::{BestMetric, TrainConfig};
use ednet_train::loss::{KITTI_WEIGHTS, SCENEFLOW_WEIGHTS};
use ednet_train::run::{Ending, RunOptions, train};
use ednet_train::schedule::Schedule;

fn config_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs")
        .join(name)
}

#[test]
fn the_sceneflow_config_spells_out_the_defaults() {
    let config = TrainConfig::load(&config_path("sceneflow.toml"), &[]).unwrap();
    let minimal = TrainConfig::parse(
        "[dataset]\nkind = \"sceneflow\"\nroot = \"../datasets/sceneflow\"\n",
        Path::new("minimal.toml"),
        &config_path(""),
        &[],
    )
    .unwrap();
    assert_eq!(config, minimal);
    assert_eq!(config.train.loss_weights, SCENEFLOW_WEIGHTS);
    assert_eq!(config.schedule.lr(19), 1e-3);
    assert_eq!(config.schedule.lr(69), 1e-3 / 32.0);
}

#[test]
fn the_kitti_configs_follow_the_fine_tuning_recipe() {
    for (name, epochs) in [
        ("kitti.toml", 1000),
        ("kitti2015.toml", 400),
        ("kitti2012.toml", 400),
    ] {
        let c = TrainConfig::load(&config_path(name), &[]).unwrap();
        assert_eq!(c.train.epochs, epochs, "{name}");
        assert_eq!(c.train.crop, [256, 512], "{name}");
        assert_eq!(c.train.loss_weights, KITTI_WEIGHTS, "{name}");
        assert_eq!(c.train.split, Split::TrainAll, "{name}");
        assert_eq!(c.schedule, Schedule::kitti(), "{name}");
        assert_eq!(c.checkpoint.best_metric, BestMetric::D1All, "{name}");
    }
    let mixed = TrainConfig::load(&config_path("kitti.toml"), &[]).unwrap();
    assert!(matches!(mixed.dataset, DatasetSpec::KittiMixed { .. }));
}

#[test]
fn kitti_fine_tuning_trains_on_sparse_ground_truth() {
    let data = tempfile::tempdir().unwrap();
    write_tree(&SynthRequest {
        layout: SynthLayout::Kitti2015,
        out: data.path().to_path_buf(),
        pairs: 5,
        height: 64,
        width: 128,
        seed: 3,
    })
    .unwrap();
    let root = format!("dataset.root={:?}", data.path().display().to_string());
    let overrides = [
        root.as_str(),
        "train.crop=[64, 128]",
        "train.batch_size=2",
        "train.epochs=1",
        "train.threads=0",
        "validation.max_images=1",
        "validation.every_epochs=1",
        "checkpoint.keep_last=0",
    ]
    .map(String::from);
    let config = TrainConfig::load(&config_path("kitti2015.toml"), &overrides).unwrap();
    let run = tempfile::tempdir().unwrap();
    let summary = train(&config, run.path(), &RunOptions::default()).unwrap();
    assert_eq!((summary.steps, summary.ending), (2, Ending::Finished));
    let last = summary.last.unwrap();
    assert!(last.d1_all.is_some() && last.pixels > 0, "{last:?}");
    assert!(
        run.path()
            .join("checkpoints/best/model.safetensors")
            .is_file()
    );
    // The validation line carries the devkit's values, as `ednet-eval --checkpoint` reports
    // them (the object map gives foreground and background; noc is there too).
    let log = std::fs::read_to_string(run.path().join("metrics.jsonl")).unwrap();
    let validation: serde_json::Value = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v.get("pixels").is_some())
        .expect("a validation line");
    assert_eq!(validation["benchmark"], "kitti2015", "{validation}");
    for key in ["d1_bg", "d1_fg", "d1_all", "epe", "density"] {
        assert!(validation[key].is_number(), "{key}: {validation}");
        assert!(
            validation["noc"][key].is_number(),
            "noc {key}: {validation}"
        );
    }
    assert_eq!(validation["density"], 100.0);
}

/// The README's first set-up command, `cargo run --release -p ednet-train -- --config
/// configs/smoke.toml ...`, must pick the trainer among the package's binaries, and the
/// config it names must exist.
#[test]
fn the_readme_main_command_runs_the_trainer() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml");
    let manifest: toml::Table = manifest.parse().expect("valid Cargo.toml");
    let package = manifest["package"].as_table().expect("[package]");
    assert_eq!(
        package.get("default-run").and_then(|v| v.as_str()),
        Some("ednet-train"),
        "ednet-train has several binaries: `cargo run -p ednet-train` needs default-run"
    );
    let readme = std::fs::read_to_string(root.join("../../README.md")).expect("README.md");
    assert!(
        readme.contains("cargo run --release -p ednet-train -- --config configs/smoke.toml"),
        "the README's main command changed: update this test"
    );
    assert!(config_path("smoke.toml").is_file());
}

/// `--config FILE --resume RUN_DIR`: accepted when FILE resolves to the recorded
/// configuration (the same `--set` applied to both), refused with the differing keys
/// otherwise.
#[test]
fn a_config_given_with_resume_must_match_the_recorded_one() {
    use ednet_train::run::resume_config_matching;
    let dir = tempfile::tempdir().unwrap();
    let smoke = config_path("smoke.toml");
    let overrides = ["train.epochs=3".to_string()];
    // The run records its configuration as the trainer does: dataset paths made absolute.
    let mut recorded = TrainConfig::load(&smoke, &overrides).unwrap();
    let cwd = std::env::current_dir().unwrap();
    recorded.dataset = recorded.dataset.resolved_against(&cwd);
    std::fs::write(dir.path().join("config.toml"), recorded.to_toml()).unwrap();

    let resumed = resume_config_matching(dir.path(), &smoke, &overrides).unwrap();
    assert_eq!(resumed, recorded);
    // A key --set changes on resume applies to both sides.
    let more = [
        "train.epochs=3".to_string(),
        "train.max_steps=9".to_string(),
    ];
    let resumed = resume_config_matching(dir.path(), &smoke, &more).unwrap();
    assert_eq!(resumed.train.max_steps, 9);
    // Without the run's --set, the file differs in train.epochs; another file in more.
    let err = resume_config_matching(dir.path(), &smoke, &[])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("train.epochs") && err.contains("config.toml"),
        "{err}"
    );
    let other = dir.path().join("other.toml");
    let text = std::fs::read_to_string(&smoke).unwrap();
    std::fs::write(&other, format!("{text}\n[model]\nvariant = \"NS\"\n")).unwrap();
    let err = resume_config_matching(dir.path(), &other, &overrides)
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.variant"), "{err}");
    assert!(
        err.contains("dataset.root"),
        "relative to another folder: {err}"
    );
}

/// The ablation configs are `sceneflow.toml` with their variant, 10 epochs and one
/// validation at the end.
#[test]
fn the_ablation_configs_are_the_sceneflow_recipe_for_ten_epochs() {
    let reference = TrainConfig::load(&config_path("sceneflow.toml"), &[]).unwrap();
    for variant in ednet_model::Variant::ALL {
        let file = format!("ablation/{}.toml", variant.name().to_ascii_lowercase());
        let mut config = TrainConfig::load(&config_path(&file), &[]).unwrap();
        assert_eq!(config.model.variant, variant, "{file}");
        assert_eq!(config.train.epochs, 10, "{file}");
        assert_eq!(config.validation.every_epochs, 10, "{file}");
        config.model.variant = reference.model.variant;
        config.train.epochs = reference.train.epochs;
        config.validation.every_epochs = reference.validation.every_epochs;
        // Dataset paths are relative to each file: both name datasets/sceneflow.
        let canonical = |c: &TrainConfig| match &c.dataset {
            DatasetSpec::Sceneflow { root, .. } => root
                .components()
                .filter(|c| c.as_os_str() != "..")
                .collect::<PathBuf>(),
            other => panic!("{other:?}"),
        };
        assert!(canonical(&config).ends_with("datasets/sceneflow"), "{file}");
        config.dataset = reference.dataset.clone();
        assert_eq!(config, reference, "{file}");
    }
}
