//! Training on the GPU against burn-flex, after [`crate::gradients`]' step test: data-parallel
//! steps on two device handles, and the smoke run end to end (steps, a resume, evaluation and
//! inference of its checkpoint; in this process, and through `ednet-train --backend`
//! processes); and the helpers of both files' step comparisons.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use ednet_backend::testing::{gpu_backend_under_test, gpu_or_skip};
use ednet_data::dataset::{DatasetSpec, Pass, Split};
use ednet_data::loader::Batch;
use ednet_eval::evaluate::{ModelEvalOptions, evaluate_model};
use ednet_eval::inference::predict_pair;
use ednet_model::weights::load_weights;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::config::TrainConfig;
use ednet_train::loss::{MaskedTarget, SCENEFLOW_WEIGHTS, multiscale_loss};
use ednet_train::run::{Ending, RunOptions, resume_config, train};
use ednet_train::step::{batch_views, data_parallel_gradients};

use crate::common;
use crate::{relative_l2, values};

pub(crate) fn gpu() -> Option<Device> {
    gpu_or_skip(true)
}

/// The GPU tests on the network's training and evaluation shapes take turns: the first of
/// them, the step test, has CubeCL compile (and in the `wgpu` build tune) the kernels, and the
/// others reuse them (two tests meeting a new kernel at once would both compile or tune it,
/// and on a software device each would slow the other).
pub(crate) static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Every float parameter of a module by id, as values.
struct Collect<'a> {
    grads: Option<&'a GradientsParams>,
    out: BTreeMap<ParamId, Vec<f32>>,
}

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let tensor = match self.grads {
            Some(grads) => match grads.get::<D>(param.id) {
                Some(g) => g,
                None => return,
            },
            None => param.val(),
        };
        self.out.insert(param.id, values(tensor));
    }
}

pub(crate) fn parameters(
    model: &EdNet,
    grads: Option<&GradientsParams>,
) -> BTreeMap<ParamId, Vec<f32>> {
    let mut collect = Collect {
        grads,
        out: BTreeMap::new(),
    };
    model.visit(&mut collect);
    collect.out
}

/// One training forward and backward pass.
pub(crate) struct StepPass {
    pub(crate) loss: f64,
    pub(crate) grads: GradientsParams,
    /// The full-resolution prediction, as values.
    pub(crate) prediction: Vec<f32>,
}

/// The loss, gradients and prediction of `batch` on `model` at `device`.
pub(crate) fn training_pass(model: &EdNet, batch: &Batch, device: &Device) -> StepPass {
    let gt = batch.disparity.as_ref().unwrap();
    let target = MaskedTarget::new(gt, [batch.len(), batch.height, batch.width], 192.0, device);
    let (left, right) = batch_views(batch, device);
    let out = model.forward_multiscale(left, right);
    let prediction = values(out.full.clone());
    let loss = multiscale_loss(
        [out.full, out.half, out.quarter, out.eighth],
        &target,
        SCENEFLOW_WEIGHTS,
    );
    StepPass {
        loss: f64::from(loss.clone().into_scalar::<f32>()),
        grads: GradientsParams::from_grads(loss.backward(), model),
        prediction,
    }
}

/// Every float parameter's dotted module path (`conv4.conv2.weight`, ...), by id.
pub(crate) fn names(model: &EdNet) -> BTreeMap<ParamId, String> {
    struct Names {
        path: Vec<String>,
        out: BTreeMap<ParamId, String>,
    }
    impl ModuleVisitor for Names {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out.insert(param.id, self.path.join("."));
        }
    }
    let mut names = Names {
        path: Vec::new(),
        out: BTreeMap::new(),
    };
    model.visit(&mut names);
    names.out
}

/// Per tensor, how far `got` is from `expected`, in relative L2.
pub(crate) fn errors(
    got: &BTreeMap<ParamId, Vec<f32>>,
    expected: &BTreeMap<ParamId, Vec<f32>>,
) -> BTreeMap<ParamId, f64> {
    assert_eq!(got.len(), expected.len(), "tensor count");
    expected
        .iter()
        .map(|(id, b)| {
            let a = got.get(id).unwrap_or_else(|| panic!("{id} missing"));
            (*id, relative_l2(a, b))
        })
        .collect()
}

/// Every tensor of `got` within `floor`, or within 5 times the noise of that tensor (`noise`:
/// how far the reference itself moves it under perturbations that change nothing in exact
/// arithmetic), of `expected`; a failure lists every tensor out of bounds, and the log the
/// tensors furthest out relative to their noise. Returns how many tensors met `floor`
/// outright.
pub(crate) fn assert_within_noise(
    what: &str,
    names: &BTreeMap<ParamId, String>,
    got: &BTreeMap<ParamId, Vec<f32>>,
    expected: &BTreeMap<ParamId, Vec<f32>>,
    noise: &BTreeMap<ParamId, f64>,
    floor: f64,
) -> usize {
    let mut within_floor = 0;
    let mut outside = Vec::new();
    let mut by_ratio = Vec::new();
    for (id, error) in errors(got, expected) {
        let line = format!(
            "{}: relative L2 {error:.2e} (spread {:.2e})",
            names[&id], noise[&id]
        );
        if error > floor.max(5.0 * noise[&id]) {
            outside.push(line.clone());
        }
        within_floor += usize::from(error <= floor);
        by_ratio.push((error / noise[&id].max(1e-30), line));
    }
    // The tensors furthest from burn-flex relative to its own noise, for the log.
    by_ratio.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (ratio, line) in by_ratio.iter().take(8) {
        eprintln!("{what}: {ratio:.1} x noise: {line}");
    }
    assert!(
        outside.is_empty(),
        "{what}: {} of {} tensors out of bounds:\n{}",
        outside.len(),
        expected.len(),
        outside.join("\n")
    );
    within_floor
}
/// `train.devices = 2` on the GPU backend (two handles of one device): the tiny batch twice
/// (`[a, b, a, b]`), split across the two handles, gives the loss and the gradients of the tiny
/// batch `[a, b]` on one handle. Each half has that batch's samples, so its batch statistics,
/// and its loss is weighted by its share of the valid pixels, exactly 1/2: the halves' sum is
/// that batch's gradient in f32 too, so every tensor must agree within 1e-5 (relative L2), or
/// within 5 times the GPU's own run-to-run spread where that is larger. The halves have the
/// step test's shapes (batch 2, 64 x 128), which the process then has tuned already. Ignored
/// on CI (about 3 minutes on lavapipe, after the step test): the split itself is tested on
/// burn-flex (`parallel::` of the integration tests); what this adds is two handles of one
/// GPU, which `scripts/gpu-check.sh` runs.
#[test]
#[ignore = "3 minutes on lavapipe; the split is tested on burn-flex; scripts/gpu-check.sh runs it"]
fn two_gpu_device_handles_give_the_loss_and_gradients_of_one() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let halves = common::tiny_batch(2, (64, 128), 1);
    let model = EdNet::new_seeded(&EdNetConfig::default(), &gpu, 21);
    let one = training_pass(&model, &halves, &gpu);
    let again = training_pass(&model, &halves, &gpu);
    let (split, parts) = data_parallel_gradients(
        &model,
        &common::twice(&halves),
        SCENEFLOW_WEIGHTS,
        192.0,
        &[gpu.clone(), gpu.clone()],
    )
    .unwrap();
    assert!(
        (one.loss - split).abs() <= 1e-6 * one.loss,
        "{} vs {split}",
        one.loss
    );
    assert_eq!(parts.grads.len(), 2, "one gradient set per handle");
    let mut summed = BTreeMap::new();
    for (grads, _) in &parts.grads {
        for (id, part) in parameters(&model, Some(grads)) {
            let sum = summed.entry(id).or_insert_with(|| vec![0.0f32; part.len()]);
            sum.iter_mut().zip(&part).for_each(|(s, p)| *s += p);
        }
    }
    let expected = parameters(&model, Some(&one.grads));
    let spread = errors(&parameters(&model, Some(&again.grads)), &expected);
    let within = assert_within_noise(
        "split gradient",
        &names(&model),
        &summed,
        &expected,
        &spread,
        1e-5,
    );
    eprintln!(
        "split gradients within 1e-5: {within} of {}",
        expected.len()
    );
}

/// The smoke config's overrides of the GPU runs but the backend: batches of one 64 x 128 crop
/// (a software device's time goes with the pixels), no validation, `steps` steps.
fn smoke_overrides(steps: usize) -> Vec<String> {
    vec![
        "train.batch_size=1".into(),
        "train.crop=[64, 128]".into(),
        "validation.at_start=false".into(),
        "validation.every_epochs=0".into(),
        format!("train.max_steps={steps}"),
    ]
}

fn smoke_config() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml")
}

/// The loss of every step record of a run's `metrics.jsonl`, in order.
fn step_losses(run: &Path) -> Vec<f64> {
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    metrics
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v.get("step").is_some())
        .map(|v| v["loss"].as_f64().unwrap())
        .collect()
}

/// A run's latest checkpoint evaluated on a pair of the validation split and run on the
/// other pair on the GPU (`gpu`, without autodiff) agrees with the same on burn-flex: EPE
/// within 1e-3 (relative), the prediction within 1e-4 relative L2. (One pair each: each
/// 128 x 256 forward takes ~20 s on lavapipe.)
fn assert_checkpoint_agrees_with_the_cpu(run: &Path, gpu: &Device) {
    let checkpoint = run.join("checkpoints/latest");
    let cpu = Device::flex();
    let load = |device: &Device| {
        load_weights(EdNet::new(&EdNetConfig::default(), device), &checkpoint).unwrap()
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/tiny-sceneflow");
    let samples = DatasetSpec::Sceneflow {
        root,
        pass: Pass::Final,
        exclude: None,
    }
    .index(Split::Val)
    .unwrap();
    assert!(
        samples.len() >= 2,
        "the tiny validation split has two pairs"
    );
    let (predicted, evaluated) = (&samples[0], &samples[1..2]);
    let options = ModelEvalOptions {
        max_disp: 192.0,
        benchmark: None,
        visualize: None,
    };
    let on_gpu = evaluate_model(&load(gpu), evaluated, gpu, &options, |_| {}).unwrap();
    let on_cpu = evaluate_model(&load(&cpu), evaluated, &cpu, &options, |_| {}).unwrap();
    let (a, b) = (on_gpu.pooled.epe.unwrap(), on_cpu.pooled.epe.unwrap());
    assert!((a - b).abs() <= 1e-3 * b.max(1.0), "EPE {a} vs {b}");
    let left = ednet_data::image_io::read_rgb(&predicted.left).unwrap();
    let right = ednet_data::image_io::read_rgb(&predicted.right).unwrap();
    let p = predict_pair(&load(gpu), &left, &right, gpu).unwrap();
    let q = predict_pair(&load(&cpu), &left, &right, &cpu).unwrap();
    let error = relative_l2(&p.data, &q.data);
    eprintln!("checkpoint on the GPU: EPE {a} (burn-flex {b}), prediction relative L2 {error:e}");
    assert!(error < 1e-4, "prediction relative L2 {error:e}");
}

/// The smoke run on the GPU through the calls `ednet-train` makes (`TrainConfig::load` with
/// `--backend`'s override, `run::train`, `run::resume_config` for `--resume`), in this
/// process so that the step test's compiled kernels are reused (a new `ednet-train` process
/// compiles, and in the `wgpu` build tunes, every kernel again: see the CLI test below), on
/// batches of one ([`smoke_overrides`]): one step, resumed for two more, gives the losses of three
/// uninterrupted steps (within 1e-5). The second step's loss reads the weights and the data
/// order that the resume restored, the third also the Adam moments (the second step's update
/// reads them). (The checkpoint's evaluation on the GPU: the next test.) Without the
/// matrix-form resize the first step panicked (no bilinear interpolate backward on CubeCL).
/// The weights themselves are not compared: the GPU does not
/// repeat a step to the bit in one process (measured: the two runs' second losses 1.1e-7
/// apart), the biases of convolutions followed by batch norm have a gradient of pure
/// rounding, and Adam's step is about the learning rate times its sign, so such a bias moves
/// the other way (measured: `conv_redir.conv1.bias` 0.48 relative L2 apart after the second
/// step); the losses do not depend on those biases.
#[test]
fn the_smoke_run_trains_and_resumes_on_the_gpu() {
    if gpu().is_none() {
        return;
    }
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (run, whole) = (dir.path().join("run"), dir.path().join("whole"));
    // What `--backend` adds to the overrides.
    let on_gpu = |steps| {
        let mut overrides = smoke_overrides(steps);
        overrides.push(format!(
            "train.backend={:?}",
            gpu_backend_under_test().name()
        ));
        overrides
    };
    let first = TrainConfig::load(&smoke_config(), &on_gpu(1)).unwrap();
    let summary = train(&first, &run, &RunOptions::default()).unwrap();
    assert_eq!((summary.steps, summary.ending), (1, Ending::StepLimit));
    let resumed = resume_config(&run, &["train.max_steps=3".into()]).unwrap();
    let options = RunOptions {
        resume: true,
        ..RunOptions::default()
    };
    let summary = train(&resumed, &run, &options).unwrap();
    assert_eq!((summary.steps, summary.ending), (3, Ending::StepLimit));
    let uninterrupted = TrainConfig::load(&smoke_config(), &on_gpu(3)).unwrap();
    train(&uninterrupted, &whole, &RunOptions::default()).unwrap();

    let (got, expected) = (step_losses(&run), step_losses(&whole));
    eprintln!("losses: resumed {got:?}, uninterrupted {expected:?}");
    assert_eq!(got.len(), 3);
    assert_eq!(expected.len(), 3);
    for (a, b) in got.iter().zip(&expected) {
        assert!(
            a.is_finite() && (a - b).abs() <= 1e-5 * b.abs(),
            "{got:?} vs {expected:?}"
        );
    }
}

/// A checkpoint of the smoke run (two steps on burn-flex) evaluated and run on the GPU agrees
/// with burn-flex ([`assert_checkpoint_agrees_with_the_cpu`]). Ignored on CI: the validation
/// pairs' 128 x 256 shapes are tuned afresh (minutes on lavapipe).
#[test]
#[ignore = "CubeCL tunes the 128 x 256 evaluation shapes for minutes on lavapipe; \
            scripts/gpu-check.sh runs it"]
fn a_checkpoint_evaluates_and_predicts_on_the_gpu_as_on_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let config = TrainConfig::load(&smoke_config(), &smoke_overrides(2)).unwrap();
    train(&config, &run, &RunOptions::default()).unwrap();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    assert_checkpoint_agrees_with_the_cpu(&run, &gpu.inner());
}

fn train_cli(args: &[String]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ednet-train"))
        .args(args)
        .output()
        .expect("ednet-train runs")
}

/// The same smoke run as the previous test through `ednet-train --backend ...` processes:
/// two steps, then `--resume` for two more.
#[test]
#[ignore = "slow on a software device: each ednet-train process tunes every training shape \
            again (1,921 s in all on lavapipe, 2 cores: 14 minutes per process), so not in CI \
            (the previous test runs the same calls in-process); run with --include-ignored \
            (scripts/gpu-check.sh does)"]
fn the_smoke_run_of_the_cli_trains_and_resumes_on_the_gpu() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let run_arg = run.to_str().unwrap().to_string();
    let sets = |steps| {
        smoke_overrides(steps)
            .into_iter()
            .map(|s| format!("--set={s}"))
    };
    let backend = gpu_backend_under_test().name().to_string();
    let mut args = vec!["--config".into(), smoke_config().to_str().unwrap().into()];
    args.extend(["--out".into(), run_arg.clone(), "--backend".into(), backend]);
    args.extend(sets(2));
    args.extend(["--progress".into(), "quiet".into()]);
    let first = train_cli(&args);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let mut args = vec!["--resume".into(), run_arg];
    args.extend([
        "--set=train.max_steps=4".into(),
        "--progress".into(),
        "quiet".into(),
    ]);
    let resumed = train_cli(&args);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let losses = step_losses(&run);
    assert_eq!(losses.len(), 4, "{losses:?}");
    assert!(losses.iter().all(|l| l.is_finite()), "{losses:?}");
    assert_checkpoint_agrees_with_the_cpu(&run, &gpu.inner());
}
