//! The photometric loss against PyTorch (`scripts/photometric_reference.py`, the same
//! definition written independently): the loss and its gradient with respect to each of the
//! four predictions, with the default constants and with others, within 1e-4 (relative).

use std::collections::HashMap;

use burn::tensor::{Device, Tensor, TensorData};
use ednet_train::photometric::{PhotometricConstants, photometric_loss, unit_range};

/// The fixture's tensors by name: shape and values.
fn fixture() -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/photometric.safetensors"
    );
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    tensors
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, (view.shape().to_vec(), values))
        })
        .collect()
}

fn tensor(
    fixture: &HashMap<String, (Vec<usize>, Vec<f32>)>,
    name: &str,
    device: &Device,
) -> Tensor<4> {
    let (shape, values) = &fixture[name];
    Tensor::from_data(TensorData::new(values.clone(), shape.clone()), device)
}

fn relative_l2(got: &[f32], expected: &[f32]) -> f64 {
    let diff: f64 = got
        .iter()
        .zip(expected)
        .map(|(a, b)| f64::from(a - b).powi(2))
        .sum();
    let norm: f64 = expected.iter().map(|b| f64::from(*b).powi(2)).sum();
    (diff / norm).sqrt()
}

#[test]
fn the_photometric_loss_and_its_gradients_equal_pytorch_s() {
    let fixture = fixture();
    let device = Device::flex().autodiff();
    let custom = &fixture["custom_constants"].1;
    let constants = [
        ("default", PhotometricConstants::default()),
        (
            "custom",
            PhotometricConstants {
                alpha: f64::from(custom[0]),
                smoothness: f64::from(custom[1]),
                ssim_c1: f64::from(custom[2]),
                ssim_c2: f64::from(custom[3]),
            },
        ),
    ];
    let left = unit_range(tensor(&fixture, "left", &device));
    let right = unit_range(tensor(&fixture, "right", &device));
    for (name, constants) in constants {
        let predictions: [Tensor<4>; 4] =
            std::array::from_fn(|k| tensor(&fixture, &format!("pr{k}"), &device).require_grad());
        let loss = photometric_loss(
            predictions.clone(),
            &left,
            &right,
            [1.0, 0.8, 0.8, 0.6],
            &constants,
        );
        let value = f64::from(loss.clone().into_scalar::<f32>());
        let expected = f64::from(fixture[&format!("loss_{name}")].1[0]);
        assert!(
            (value - expected).abs() <= 1e-4 * expected.abs(),
            "{name}: loss {value} vs PyTorch's {expected}"
        );
        let grads = loss.backward();
        for (k, prediction) in predictions.iter().enumerate() {
            let got = prediction
                .grad(&grads)
                .unwrap()
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap();
            let expected = &fixture[&format!("grad_{name}{k}")].1;
            let error = relative_l2(&got, expected);
            assert!(
                error <= 1e-4,
                "{name}: gradient of output {k}: relative L2 {error:e}"
            );
        }
    }
}

/// Four pairs of the tiny dataset as a two-column file list (no ground truth) and a
/// photometric configuration without validation: 2 epochs of 2 steps on 64 x 64 crops.
fn photometric_config(dir: &std::path::Path, extra: &[&str]) -> ednet_train::config::TrainConfig {
    let root =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/tiny-sceneflow");
    let pairs = [
        "Driving/frames_finalpass/15mm_focallength/scene_forwards/fast",
        "Driving/frames_finalpass/35mm_focallength/scene_forwards/fast",
    ]
    .iter()
    .map(|d| format!("{d}/left/0001.png {d}/right/0001.png\n"))
    .chain(["0006", "0007"].iter().map(|n| {
        let d = "FlyingThings3D/frames_finalpass/TRAIN/A/0000";
        format!("{d}/left/{n}.png {d}/right/{n}.png\n")
    }))
    .collect::<String>();
    let list = dir.join("pairs.txt");
    std::fs::write(&list, pairs).unwrap();
    let config = dir.join("camera.toml");
    std::fs::write(
        &config,
        format!(
            "[dataset]\nkind = \"list\"\nroot = {root:?}\ntrain = {list:?}\n\n\
             [train]\nepochs = 2\nbatch_size = 2\ncrop = [64, 64]\nseed = 0\nworkers = 1\n\
             threads = 2\n\n[loss]\nkind = \"photometric\"\n\n\
             [schedule]\nkind = \"constant\"\nlr = 1e-4\n\n\
             [validation]\nevery_epochs = 0\n\n[checkpoint]\nevery_steps = 0\nkeep_last = 0\n"
        ),
    )
    .unwrap();
    let overrides: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
    ednet_train::config::TrainConfig::load(&config, &overrides).unwrap()
}

/// What a run wrote that resuming must reproduce: `metrics.jsonl` and the latest weights.
fn written(run: &std::path::Path) -> (String, Vec<u8>) {
    let latest = ednet_train::checkpoint::find(&run.join("checkpoints"), "latest").unwrap();
    (
        std::fs::read_to_string(run.join("metrics.jsonl")).unwrap(),
        std::fs::read(latest.join(ednet_model::weights::CHECKPOINT_WEIGHTS_FILE)).unwrap(),
    )
}

/// A photometric run on pairs without ground truth (and no validation split) trains, and a
/// run stopped after 3 of its 4 steps and resumed writes the uninterrupted run's losses and
/// weights to the bit.
#[test]
fn a_photometric_run_without_ground_truth_resumes_exactly() {
    use ednet_train::run::{Ending, RunOptions, resume_config, train};
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let summary = train(
        &photometric_config(dir.path(), &[]),
        &whole,
        &RunOptions::default(),
    )
    .unwrap();
    assert_eq!((summary.steps, summary.ending), (4, Ending::Finished));
    let expected = written(&whole);
    let losses = expected
        .0
        .lines()
        .filter(|l| l.contains("\"loss\""))
        .count();
    assert_eq!(losses, 4, "{}", expected.0);

    let stopped = dir.path().join("stopped");
    let first = train(
        &photometric_config(dir.path(), &["train.max_steps=3"]),
        &stopped,
        &RunOptions::default(),
    )
    .unwrap();
    assert_eq!((first.steps, first.ending), (3, Ending::StepLimit));
    let config = resume_config(&stopped, &["train.max_steps=0".to_string()]).unwrap();
    let options = RunOptions {
        resume: true,
        ..RunOptions::default()
    };
    let resumed = train(&config, &stopped, &options).unwrap();
    assert_eq!((resumed.steps, resumed.ending), (4, Ending::Finished));
    assert!(written(&stopped) == expected, "the resumed run differs");
}
