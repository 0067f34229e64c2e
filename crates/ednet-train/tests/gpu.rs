//! Training on a GPU backend (wgpu) against burn-flex: one step's loss, every parameter's
//! gradient and the parameters after Adam; data-parallel steps on two device handles; and
//! the smoke run end to end on the GPU (steps, a resume, evaluation and inference of its
//! checkpoint; in this process, and through `ednet-train --backend wgpu` processes). Runs
//! when built with `--features wgpu` and a Vulkan device exists (lavapipe in CI); says why
//! it skipped otherwise.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use ednet_backend::testing::{gpu_backend_under_test, gpu_or_skip};
use ednet_data::dataset::{DatasetSpec, Pass, Split};
use ednet_data::loader::Batch;
use ednet_eval::evaluate::{ModelEvalOptions, evaluate_model};
use ednet_eval::inference::predict_pair;
use ednet_model::weights::load_weights;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::config::TrainConfig;
use ednet_train::loss::{MaskedTarget, SCENEFLOW_WEIGHTS, multiscale_loss};
use ednet_train::optim::adam;
use ednet_train::run::{Ending, RunOptions, resume_config, train};
use ednet_train::step::{batch_views, data_parallel_gradients};

fn gpu() -> Option<Device> {
    gpu_or_skip(true)
}

/// The slow GPU tests run one at a time (each keeps the software device busy), and all on the
/// training shapes that the first of them has CubeCL tune.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let diff: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (diff / norm.max(1e-30)).sqrt()
}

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

fn parameters(model: &EdNet, grads: Option<&GradientsParams>) -> BTreeMap<ParamId, Vec<f32>> {
    let mut collect = Collect {
        grads,
        out: BTreeMap::new(),
    };
    model.visit(&mut collect);
    collect.out
}

/// One training forward and backward pass.
struct StepPass {
    loss: f64,
    grads: GradientsParams,
    /// The full-resolution prediction, as values.
    prediction: Vec<f32>,
}

/// The loss, gradients and prediction of `batch` on `model` at `device`.
fn training_pass(model: &EdNet, batch: &Batch, device: &Device) -> StepPass {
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
fn names(model: &EdNet) -> BTreeMap<ParamId, String> {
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
fn errors(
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
fn assert_within_noise(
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

/// Moves every value by -`ulps`, 0 or +`ulps` ulp (relative; a pattern chosen by `k`).
fn nudge<'a>(values: impl Iterator<Item = &'a mut f32>, k: usize, ulps: f32) {
    for (i, v) in values.enumerate() {
        let step = ((i * 7 + k * 3) % 3) as f32 - 1.0;
        *v *= 1.0 + step * ulps * f32::EPSILON;
    }
}

/// The batch with every image value nudged by `ulps` ([`nudge`]); one ulp is what f32
/// rounding alone does to the inputs.
fn nudged(batch: &Batch, k: usize, ulps: f32) -> Batch {
    let mut nudged = batch.clone();
    nudge(
        nudged.left.iter_mut().chain(nudged.right.iter_mut()),
        k,
        ulps,
    );
    nudged
}

/// burn-flex's spread at the GPU's own rounding level. A GPU computes every operation with
/// other roundings, so its activations differ from burn-flex's by more than a one-ulp nudge
/// of the inputs makes them differ, and the gradient of a network of rectifiers is not smooth
/// in its inputs: where a nudge flips which side of zero a rectifier's input lies on, a
/// gradient jumps. (Measured on the aggregation encoder's input on burn-flex: `conv4.bn1.bias`'s
/// gradient moves by 2.5e-5 under a 1-ulp relative nudge and by 1.5e-2 under 1e-6 and 1e-5
/// alike: a jump, not a slope.) This finds the smallest nudge of the inputs, 4, 8, 16 ... ulps,
/// under which burn-flex's outputs move at least as far as the GPU's are from them
/// (`gpu_deviation`, relative L2, required within the forward tolerance 1e-4, so that a GPU
/// fault in the forward pass cannot widen the bound), and returns what `run(ulps, pattern)`
/// gives (the outputs' relative L2 change and the gradients) for two nudge patterns of that
/// size.
fn at_gpu_rounding_level<T>(
    what: &str,
    gpu_deviation: f64,
    mut run: impl FnMut(f32, usize) -> (f64, T),
) -> Vec<T> {
    assert!(
        gpu_deviation <= 1e-4,
        "{what}: the GPU's outputs are {gpu_deviation:.2e} (relative L2) from burn-flex's, \
         beyond the forward tolerance of 1e-4"
    );
    let mut ulps = 4.0;
    loop {
        let (deviation, first) = run(ulps, 0);
        if deviation >= gpu_deviation || ulps >= 1024.0 {
            eprintln!(
                "{what}: a {ulps}-ulp nudge of the inputs moves burn-flex's outputs by \
                 {deviation:.2e} (relative L2); the GPU's are {gpu_deviation:.2e} from them"
            );
            let (_, second) = run(ulps, 1);
            return vec![first, second];
        }
        ulps *= 2.0;
    }
}

/// The batch with its samples in reverse order: the same loss and gradients in exact
/// arithmetic, every sum over the batch (batch statistics, weight gradients) taken in another
/// order, as a GPU's reductions take them.
fn reversed(batch: &Batch) -> Batch {
    let image = batch.height * batch.width * 3;
    let map = batch.height * batch.width;
    let reverse = |v: &[f32], sample: usize| -> Vec<f32> {
        v.chunks(sample).rev().flatten().copied().collect()
    };
    let mut names = batch.names.clone();
    names.reverse();
    Batch {
        index: batch.index,
        names,
        height: batch.height,
        width: batch.width,
        left: reverse(&batch.left, image),
        right: reverse(&batch.right, image),
        disparity: batch.disparity.as_deref().map(|d| reverse(d, map)),
    }
}

/// Per tensor, the largest of `errors` over several maps.
fn largest(maps: Vec<BTreeMap<ParamId, f64>>) -> BTreeMap<ParamId, f64> {
    let mut out = BTreeMap::new();
    for map in maps {
        for (id, e) in map {
            let entry = out.entry(id).or_insert(0.0f64);
            *entry = entry.max(e);
        }
    }
    out
}

/// One step from the same weights on the same batch (forward and backward once on each
/// backend, then Adam, as `train_step` does): the loss agrees within 1e-4 (relative); every
/// gradient within 1e-3 (relative L2 per tensor) or, where burn-flex itself is less stable
/// than that, within 5 times burn-flex's own spread, measured in the same test: the batch in
/// reverse sample order (every sum over the batch taken in another order), two one-ulp
/// perturbations of the images, the step with Burn's own operations in place of
/// `ednet_backend::kernels` (a second CPU implementation of every convolution and batch norm),
/// and two nudges of the images that move burn-flex's prediction as far as the GPU's rounding
/// moves it ([`at_gpu_rounding_level`]); and the parameters after Adam within 1e-6 of the
/// CPU's Adam of the same gradients. burn-flex's spread is large for two kinds of tensors of
/// an untrained EDNet: the biases of convolutions followed by batch normalisation (their exact
/// gradient is zero, so what is left is rounding; relative spread ~1.5) and the weights at
/// 1/64 scale, where batch statistics are taken over a few values. Without the rounding-level
/// nudges, five tensors of the conv4 block were 7.5 to 9.6 x outside the spread (a rectifier
/// flipping, see [`at_gpu_rounding_level`]); without the matrix-form bilinear resize this
/// panicked in the backward pass (no bilinear interpolate backward on CubeCL); without the
/// plain strides of one-channel convolution outputs the loss read 279.3 on wgpu against 44.2
/// on burn-flex. On lavapipe (2 cores) the first of this file's GPU tests to take [`SERIAL`]
/// spends about 10 minutes with CubeCL tuning the training shapes (64 x 128, batch 2); the
/// others reuse the tuning.
#[test]
fn a_training_step_on_the_gpu_equals_the_cpu_step() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cpu = Device::flex().autodiff();
    let batch = common::tiny_batch(2, (64, 128), 1);
    let model = EdNet::new_seeded(&EdNetConfig::default(), &cpu, 21);
    let on_gpu = model.clone().fork(&gpu);

    let StepPass {
        loss: cpu_loss,
        grads: cpu_grads,
        prediction: cpu_prediction,
    } = training_pass(&model, &batch, &cpu);
    let StepPass {
        loss: gpu_loss,
        grads: gpu_grads,
        prediction: gpu_prediction,
    } = training_pass(&on_gpu, &batch, &gpu);
    assert!(
        (cpu_loss - gpu_loss).abs() <= 1e-4 * cpu_loss,
        "{cpu_loss} vs {gpu_loss}"
    );
    // burn-flex's own spread: the batch summed in another order, under one-ulp nudges, with
    // Burn's own operations in place of ours (other blocking, other summation order), and
    // under nudges that move its prediction as far as the GPU's rounding moves it.
    let mut perturbed: Vec<GradientsParams> = [
        reversed(&batch),
        nudged(&batch, 0, 1.0),
        nudged(&batch, 1, 1.0),
    ]
    .iter()
    .map(|b| training_pass(&model, b, &cpu).grads)
    .collect();
    perturbed.push(ednet_backend::kernels::with_burn_ops(|| {
        training_pass(&model, &batch, &cpu).grads
    }));
    let gpu_deviation = relative_l2(&gpu_prediction, &cpu_prediction);
    perturbed.extend(at_gpu_rounding_level(
        "prediction",
        gpu_deviation,
        |ulps, k| {
            let pass = training_pass(&model, &nudged(&batch, k, ulps), &cpu);
            (relative_l2(&pass.prediction, &cpu_prediction), pass.grads)
        },
    ));
    let names = names(&model);
    let expected = parameters(&model, Some(&cpu_grads));
    let noise = largest(
        perturbed
            .iter()
            .map(|g| errors(&parameters(&model, Some(g)), &expected))
            .collect(),
    );
    let got = parameters(&on_gpu, Some(&gpu_grads));
    let within = assert_within_noise("gradient", &names, &got, &expected, &noise, 1e-3);
    eprintln!("gradients within 1e-3: {within} of {}", expected.len());

    // One Adam step, as `train_step` takes it, on each backend from the GPU's gradients: the
    // GPU's parameters after it are the CPU's Adam of the same gradients. (Not of the CPU's
    // gradients: Adam's first step moves each parameter by about the learning rate times the
    // sign of its gradient, so an entry whose gradient is within rounding of zero moves the
    // other way: measured on lavapipe, one of the 32 of `conv_compress.bn1.bias`, 0.35
    // relative L2 for the tensor. The gradients themselves are compared above.)
    let adam_step = |model: EdNet, grads: GradientsParams| {
        parameters(&adam(0.9, 0.999).step(1e-3, model, grads), None)
    };
    let before = parameters(&model, None);
    let after_cpu = adam_step(
        model.clone(),
        copied_to(&cpu.clone().inner(), &model, &gpu_grads),
    );
    let after_gpu = adam_step(on_gpu, gpu_grads);
    let moved = errors(&after_cpu, &before)
        .values()
        .filter(|e| **e > 0.0)
        .count();
    assert!(
        moved > before.len() / 2,
        "Adam moved only {moved} of {} tensors",
        before.len()
    );
    let (worst, error) = errors(&after_gpu, &after_cpu)
        .into_iter()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    assert!(
        error <= 1e-6,
        "parameter after Adam: {} is {error:.2e} (relative L2) from the CPU's Adam of the same \
         gradients",
        names[&worst]
    );
    eprintln!(
        "parameters after Adam: {moved} of {} tensors moved; the furthest from the CPU's Adam \
         of the same gradients: {} at {error:.2e}",
        before.len(),
        names[&worst]
    );
}

/// `grads` copied to `device`, tensor by tensor (the parameter ids are `model`'s).
fn copied_to(device: &Device, model: &EdNet, grads: &GradientsParams) -> GradientsParams {
    struct Copy<'a> {
        from: &'a GradientsParams,
        to: GradientsParams,
        device: &'a Device,
    }
    impl ModuleVisitor for Copy<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(grad) = self.from.get::<D>(param.id) {
                self.to.register(param.id, grad.to_device(self.device));
            }
        }
    }
    let mut copy = Copy {
        from: grads,
        to: GradientsParams::new(),
        device,
    };
    model.visit(&mut copy);
    copy.to
}

/// `train.devices = 2` on the GPU backend (two handles of one device): the tiny batch twice
/// (`[a, b, a, b]`), split across the two handles, gives the loss and the gradients of the tiny
/// batch `[a, b]` on one handle. Each half has that batch's samples, so its batch statistics,
/// and its loss is weighted by its share of the valid pixels, exactly 1/2: the halves' sum is
/// that batch's gradient in f32 too, so every tensor must agree within 1e-5 (relative L2), or
/// within 5 times the GPU's own run-to-run spread where that is larger. The halves have the
/// step test's shapes (batch 2, 64 x 128), which the process then has tuned already.
#[test]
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

/// The smoke config's overrides of the GPU runs but the backend: 64 x 128 crops (the step
/// test's shapes, which this process has tuned by then), no validation, `steps` steps.
fn smoke_overrides(steps: usize) -> Vec<String> {
    vec![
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

/// A run's latest checkpoint evaluated on the validation split and run on a pair on the GPU
/// (`gpu`, without autodiff) agrees with the same on burn-flex: EPE within 1e-3 (relative),
/// the prediction within 1e-4 relative L2.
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
    let options = ModelEvalOptions {
        max_disp: 192.0,
        benchmark: None,
        visualize: None,
    };
    let on_gpu = evaluate_model(&load(gpu), &samples, gpu, &options, |_| {}).unwrap();
    let on_cpu = evaluate_model(&load(&cpu), &samples, &cpu, &options, |_| {}).unwrap();
    let (a, b) = (on_gpu.pooled.epe.unwrap(), on_cpu.pooled.epe.unwrap());
    assert!((a - b).abs() <= 1e-3 * b.max(1.0), "EPE {a} vs {b}");
    let left = ednet_data::image_io::read_rgb(&samples[0].left).unwrap();
    let right = ednet_data::image_io::read_rgb(&samples[0].right).unwrap();
    let p = predict_pair(&load(gpu), &left, &right, gpu).unwrap();
    let q = predict_pair(&load(&cpu), &left, &right, &cpu).unwrap();
    let error = relative_l2(&p.data, &q.data);
    eprintln!("checkpoint on the GPU: EPE {a} (burn-flex {b}), prediction relative L2 {error:e}");
    assert!(error < 1e-4, "prediction relative L2 {error:e}");
}

/// The smoke run on the GPU through the calls `ednet-train` makes (`TrainConfig::load` with
/// `--backend`'s override, `run::train`, `run::resume_config` for `--resume`), in this
/// process so that the step test's tuning is reused (a new `ednet-train` process tunes every
/// shape again: see the next test): two steps, resumed for two more, give the losses of four
/// uninterrupted steps (within 1e-5; on one device the same kernels run, measured equal);
/// then the checkpoint's evaluation and prediction on the GPU agree with burn-flex's.
/// Without the matrix-form resize the first step panicked (no bilinear interpolate backward
/// on CubeCL).
#[test]
fn the_smoke_run_trains_resumes_and_evaluates_on_the_gpu() {
    let Some(gpu) = gpu() else { return };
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
    let first = TrainConfig::load(&smoke_config(), &on_gpu(2)).unwrap();
    let summary = train(&first, &run, &RunOptions::default()).unwrap();
    assert_eq!((summary.steps, summary.ending), (2, Ending::StepLimit));
    let resumed = resume_config(&run, &["train.max_steps=4".into()]).unwrap();
    let options = RunOptions {
        resume: true,
        ..RunOptions::default()
    };
    let summary = train(&resumed, &run, &options).unwrap();
    assert_eq!((summary.steps, summary.ending), (4, Ending::StepLimit));
    let uninterrupted = TrainConfig::load(&smoke_config(), &on_gpu(4)).unwrap();
    train(&uninterrupted, &whole, &RunOptions::default()).unwrap();

    let (got, expected) = (step_losses(&run), step_losses(&whole));
    eprintln!("losses: resumed {got:?}, uninterrupted {expected:?}");
    assert_eq!(got.len(), 4);
    assert_eq!(expected.len(), 4);
    for (a, b) in got.iter().zip(&expected) {
        assert!(
            a.is_finite() && (a - b).abs() <= 1e-5 * b.abs(),
            "{got:?} vs {expected:?}"
        );
    }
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

/// Values in [-1, 1) from a fixed formula: the same on every backend, no generator drawn.
fn fixed_pattern(len: usize, salt: f32) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as f32 * 0.7548 + salt).sin() * 43_758.547).fract())
        .collect()
}

/// The 2-D aggregation encoder alone (conv3_1 .. conv6_1), from the real cost volume of the
/// tiny batch, with a loss weighting each of its four outputs by a fixed pattern: every
/// parameter's gradient on the GPU within 1e-4 or 5 times burn-flex's own spread (Burn's
/// operations in place of ours, a one-ulp nudge of the volume, and nudges that move the
/// outputs as far as the GPU's rounding does, [`at_gpu_rounding_level`]). The smallest graph
/// that showed the step test's former failure: with one-ulp nudges alone, `conv4.bn1.bias` was
/// 4.0e-3 off (77 x that spread), identically without Burn's kernel fusion, while an 8-ulp
/// nudge moves the outputs by 3.5e-6 (the GPU's: 3.4e-6) and brings every tensor within
/// 1.5 x (lavapipe, 170 s). A diagnostic: the step test covers the same gradients.
#[test]
#[ignore = "a diagnostic for the step test, which covers these gradients; 170 s on lavapipe"]
fn the_aggregation_encoders_gradients_on_the_gpu_equal_the_cpus() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cpu = Device::flex().autodiff();
    let batch = common::tiny_batch(2, (64, 128), 1);
    let model = EdNet::new_seeded(&EdNetConfig::default(), &cpu, 21);
    let (left, right) = batch_views(&batch, &cpu);
    let (l, r) = (model.features(left), model.features(right));
    let volume = model.cost_volume(l.conv3, r.conv3);
    let shape: [usize; 4] = volume.dims();
    let volume = values(volume);
    // The gradients, and the four outputs as one list of values.
    let gradients = |model: &EdNet, device: &Device, volume: &[f32]| {
        let v = Tensor::<4>::from_data(TensorData::new(volume.to_vec(), shape), device);
        let a = model.aggregation(v);
        let outputs = [a.conv3_1, a.conv4_1, a.conv5_1, a.conv6_1];
        let flat: Vec<f32> = outputs.iter().flat_map(|t| values(t.clone())).collect();
        let loss = outputs
            .into_iter()
            .enumerate()
            .map(|(k, t)| {
                let dims: [usize; 4] = t.dims();
                let weights = fixed_pattern(dims.iter().product(), k as f32);
                (t * Tensor::<4>::from_data(TensorData::new(weights, dims), device)).sum()
            })
            .reduce(|a, b| a + b)
            .unwrap();
        let grads = GradientsParams::from_grads(loss.backward(), model);
        (parameters(model, Some(&grads)), flat)
    };
    let nudged = |k: usize, ulps: f32| {
        let mut nudged = volume.clone();
        nudge(nudged.iter_mut(), k, ulps);
        nudged
    };
    let (expected, expected_outputs) = gradients(&model, &cpu, &volume);
    let (got, got_outputs) = gradients(&model.clone().fork(&gpu), &gpu, &volume);
    let mut spread = vec![
        errors(
            &ednet_backend::kernels::with_burn_ops(|| gradients(&model, &cpu, &volume).0),
            &expected,
        ),
        errors(&gradients(&model, &cpu, &nudged(0, 1.0)).0, &expected),
    ];
    let gpu_deviation = relative_l2(&got_outputs, &expected_outputs);
    spread.extend(at_gpu_rounding_level(
        "encoder outputs",
        gpu_deviation,
        |ulps, k| {
            let (grads, outputs) = gradients(&model, &cpu, &nudged(k, ulps));
            (
                relative_l2(&outputs, &expected_outputs),
                errors(&grads, &expected),
            )
        },
    ));
    let spread = largest(spread);
    let within = assert_within_noise("gradient", &names(&model), &got, &expected, &spread, 1e-4);
    eprintln!("gradients within 1e-4: {within} of {}", expected.len());
}
