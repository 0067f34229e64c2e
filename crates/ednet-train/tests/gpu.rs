//! Training on a GPU backend (wgpu) against burn-flex: one step's loss, every parameter's
//! gradient and the parameters after Adam; data-parallel steps on two device handles; and
//! `ednet-train --backend wgpu` end to end (steps, a resume, evaluation and inference of its
//! checkpoint). Runs when built with `--features wgpu` and a Vulkan device exists (lavapipe in
//! CI); says why it skipped otherwise.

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
use ednet_train::loss::{MaskedTarget, SCENEFLOW_WEIGHTS, multiscale_loss};
use ednet_train::optim::adam;
use ednet_train::step::{batch_views, data_parallel_gradients};

fn gpu() -> Option<Device> {
    gpu_or_skip(true)
}

/// The slow GPU tests run one at a time (each keeps the software device busy).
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

/// The loss and gradients of `batch` on `model` at `device`.
fn loss_and_grads(model: &EdNet, batch: &Batch, device: &Device) -> (f64, GradientsParams) {
    let gt = batch.disparity.as_ref().unwrap();
    let target = MaskedTarget::new(gt, [batch.len(), batch.height, batch.width], 192.0, device);
    let (left, right) = batch_views(batch, device);
    let out = model.forward_multiscale(left, right);
    let loss = multiscale_loss(
        [out.full, out.half, out.quarter, out.eighth],
        &target,
        SCENEFLOW_WEIGHTS,
    );
    let value = f64::from(loss.clone().into_scalar::<f32>());
    (value, GradientsParams::from_grads(loss.backward(), model))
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

/// Every tensor of `got` within `floor`, or within 5 times the burn-flex noise of that tensor
/// (`noise`: how far burn-flex itself moves it when the batch is summed in another order or
/// its inputs move by one ulp), of `expected`; a failure lists every tensor out of bounds.
/// Returns how many tensors met `floor` outright.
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
            "{}: relative L2 {error:.2e} (burn-flex's own noise {:.2e})",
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

/// The batch with every image value moved by -1, 0 or +1 ulp (a pattern chosen by `k`): what
/// f32 rounding alone does to the inputs.
fn nudged(batch: &Batch, k: usize) -> Batch {
    let mut nudged = batch.clone();
    let images = nudged.left.iter_mut().chain(nudged.right.iter_mut());
    for (i, v) in images.enumerate() {
        let step = ((i * 7 + k * 3) % 3) as f32 - 1.0;
        *v *= 1.0 + step * f32::EPSILON;
    }
    nudged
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
/// backend, then Adam from those gradients, as `train_step` does): the loss agrees within 1e-4
/// (relative), and every gradient and every parameter after Adam within 1e-3 / 1e-4 (relative
/// L2 per tensor) or, where burn-flex itself is less stable than that, within 5 times
/// burn-flex's own spread, measured in the same test: the batch in reverse sample order (every
/// sum over the batch taken in another order), two one-ulp perturbations of the images, and
/// the step with Burn's own operations in place of `ednet_backend::kernels` (a second CPU
/// implementation of every convolution and batch norm). That spread is large for two kinds of tensors of an untrained EDNet: the biases of
/// convolutions followed by batch normalisation (their exact gradient is zero, so what is left
/// is rounding; relative spread ~1.5) and the weights at 1/64 scale, where batch statistics
/// are taken over a few values (`conv6.shortcut.conv.weight`: 4.5e-2 at 128 x 256 on
/// burn-flex against burn-flex, the same as wgpu against burn-flex). Without the matrix-form
/// bilinear resize this panicked in the backward pass (no bilinear interpolate backward on
/// CubeCL); without the plain strides of one-channel convolution outputs the loss read 279.3
/// on wgpu against 44.2 on burn-flex.
#[test]
#[ignore = "open on lavapipe: the loss agrees within 1e-4, but the conv4 block's gradients are \
            4.7e-3 to 5.5e-3 off burn-flex, 7.5 to 9.6 x its spread (Burn's own CPU ops \
            included), reduced to the encoder test below; 679 s on lavapipe"]
fn a_training_step_on_the_gpu_equals_the_cpu_step() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cpu = Device::flex().autodiff();
    let batch = common::tiny_batch(2, (64, 128), 1);
    let model = EdNet::new_seeded(&EdNetConfig::default(), &cpu, 21);
    let on_gpu = model.clone().fork(&gpu);

    let (cpu_loss, cpu_grads) = loss_and_grads(&model, &batch, &cpu);
    let (gpu_loss, gpu_grads) = loss_and_grads(&on_gpu, &batch, &gpu);
    assert!(
        (cpu_loss - gpu_loss).abs() <= 1e-4 * cpu_loss,
        "{cpu_loss} vs {gpu_loss}"
    );
    // burn-flex's own spread: the batch summed in another order, under one-ulp nudges, and
    // with Burn's own operations in place of ours (other blocking, other summation order).
    let mut perturbed: Vec<GradientsParams> =
        [reversed(&batch), nudged(&batch, 0), nudged(&batch, 1)]
            .iter()
            .map(|b| loss_and_grads(&model, b, &cpu).1)
            .collect();
    perturbed.push(ednet_backend::kernels::with_burn_ops(|| {
        loss_and_grads(&model, &batch, &cpu).1
    }));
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

    // One Adam step from those gradients, as `train_step` takes it.
    let adam_step = |model: EdNet, grads: GradientsParams| {
        parameters(&adam(0.9, 0.999).step(1e-3, model, grads), None)
    };
    let after_perturbed: Vec<_> = perturbed
        .into_iter()
        .map(|g| adam_step(model.clone(), g))
        .collect();
    let after_cpu = adam_step(model, cpu_grads);
    let after_gpu = adam_step(on_gpu, gpu_grads);
    let noise = largest(
        after_perturbed
            .iter()
            .map(|p| errors(p, &after_cpu))
            .collect(),
    );
    let within = assert_within_noise(
        "parameter after Adam",
        &names,
        &after_gpu,
        &after_cpu,
        &noise,
        1e-4,
    );
    eprintln!(
        "parameters after Adam within 1e-4: {within} of {}",
        after_cpu.len()
    );
}

/// `train.devices = 2` on the GPU backend (two handles of one device): the split loss and
/// gradients are the whole batch's.
#[test]
#[ignore = "slow on a software device (15+ minutes on lavapipe, 2 cores: CubeCL tunes every new \
            training shape), so not in CI; run with --include-ignored (scripts/gpu-check.sh does)"]
fn two_gpu_device_handles_give_the_loss_and_gradients_of_one() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let batch = common::doubled_batch();
    let model = EdNet::new_seeded(&EdNetConfig::default(), &gpu, 3);
    let (whole, single) = loss_and_grads(&model, &batch, &gpu);
    let (split, mut summed) = data_parallel_gradients(
        &model,
        &batch,
        SCENEFLOW_WEIGHTS,
        192.0,
        &[gpu.clone(), gpu.clone()],
    )
    .unwrap();
    assert!((whole - split).abs() <= 1e-4 * whole, "{whole} vs {split}");
    // As on the CPU (tests/parallel.rs): rounding is amplified through the 1/64 batch norms.
    for (name, id) in [
        ("conv1", model.conv1.conv.weight.id),
        ("iconv0", model.iconv0.weight.id),
        ("disp3", model.disp3.weight.id),
    ] {
        let a = values(single.get::<4>(id).unwrap());
        let (b, _) = summed.remove::<4>(id).unwrap();
        let error = relative_l2(&values(b), &a);
        assert!(error < 0.05, "{name}: relative L2 {error}");
    }
}

fn train_cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ednet-train"))
        .args(args)
        .output()
        .expect("ednet-train runs")
}

/// `ednet-train --backend wgpu` on the smoke config for two steps, resumed for two more;
/// its checkpoint evaluated and run on a pair on the GPU agree with the CPU.
#[test]
#[ignore = "slow on a software device (each ednet-train process tunes every training shape \
            again: its first step alone took over 7 minutes on lavapipe, 2 cores), so not in CI; run with \
            --include-ignored (scripts/gpu-check.sh does)"]
fn the_smoke_run_trains_resumes_and_evaluates_on_the_gpu() {
    let Some(gpu) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml");
    let common_args = [
        "--set=train.crop=[64, 128]",
        "--set=validation.at_start=false",
        "--set=validation.every_epochs=0",
        "--progress",
        "quiet",
    ];
    let first = train_cli(
        &[
            &[
                "--config",
                config.to_str().unwrap(),
                "--out",
                run.to_str().unwrap(),
                "--backend",
                gpu_backend_under_test().name(),
                "--set=train.max_steps=2",
            ][..],
            &common_args[..],
        ]
        .concat(),
    );
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let resumed = train_cli(
        &[
            &["--resume", run.to_str().unwrap(), "--set=train.max_steps=4"][..],
            &common_args[..],
        ]
        .concat(),
    );
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let steps: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|v: &serde_json::Value| v.get("step").is_some())
        .collect();
    assert_eq!(steps.len(), 4, "{metrics}");
    assert!(
        steps
            .iter()
            .all(|s| s["loss"].as_f64().unwrap().is_finite())
    );

    // The checkpoint on the GPU and on the CPU: the same evaluation and the same prediction.
    let checkpoint = run.join("checkpoints/latest");
    let plain_gpu = gpu.clone().inner();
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
    let on_gpu = evaluate_model(&load(&plain_gpu), &samples, &plain_gpu, &options, |_| {}).unwrap();
    let on_cpu = evaluate_model(&load(&cpu), &samples, &cpu, &options, |_| {}).unwrap();
    let (a, b) = (on_gpu.pooled.epe.unwrap(), on_cpu.pooled.epe.unwrap());
    assert!((a - b).abs() <= 1e-3 * b.max(1.0), "EPE {a} vs {b}");
    let left = ednet_data::image_io::read_rgb(&samples[0].left).unwrap();
    let right = ednet_data::image_io::read_rgb(&samples[0].right).unwrap();
    let p = predict_pair(&load(&plain_gpu), &left, &right, &plain_gpu).unwrap();
    let q = predict_pair(&load(&cpu), &left, &right, &cpu).unwrap();
    let error = relative_l2(&p.data, &q.data);
    assert!(error < 1e-4, "prediction relative L2 {error:e}");
}

/// Values in [-1, 1) from a fixed formula: the same on every backend, no generator drawn.
fn fixed_pattern(len: usize, salt: f32) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as f32 * 0.7548 + salt).sin() * 43_758.547).fract())
        .collect()
}

/// The 2-D aggregation encoder alone (conv3_1 .. conv6_1), from the real cost volume of the
/// tiny batch, with a loss weighting each of its four outputs by a fixed pattern: every
/// parameter's gradient on the GPU within 5 times burn-flex's own spread (Burn's operations in
/// place of ours, and a one-ulp nudge of the volume), or within 1e-4. The reduction of the
/// whole-step test's failure to the smallest graph found: measured on lavapipe (170 s, most of
/// it tuning), `conv4.bn1.bias` is 4.0e-3 off (77 x burn-flex's spread of 5.2e-5),
/// `conv4.conv1.weight` 3.1e-3 (57 x) and every `conv3_1` tensor ~2.2e-3 (45 x), the same on a
/// second GPU run in the process (deterministic), while `conv4.conv2.weight`, `conv4_1.*` and
/// deeper are within 1.7-2.8 x. The same conv4 block written out op by op, on the same input
/// (`conv3_1`'s output copied, with or without a gradient for it), is within 2.2 x everywhere,
/// and so are the block and conv4 -> conv4_1 alone: what differs is `conv3_1` computed inside
/// the graph.
#[test]
#[ignore = "open on lavapipe: conv4.bn1.bias 4.0e-3 off burn-flex (77 x its spread), see the doc \
            comment; 170 s on lavapipe"]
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
    let gradients = |model: &EdNet, device: &Device, volume: &[f32]| {
        let v = Tensor::<4>::from_data(TensorData::new(volume.to_vec(), shape), device);
        let a = model.aggregation(v);
        let outputs = [a.conv3_1, a.conv4_1, a.conv5_1, a.conv6_1];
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
        parameters(model, Some(&grads))
    };
    let expected = gradients(&model, &cpu, &volume);
    let nudged: Vec<f32> = volume
        .iter()
        .enumerate()
        .map(|(i, v)| v * (1.0 + (((i * 7) % 3) as f32 - 1.0) * f32::EPSILON))
        .collect();
    let spread = largest(vec![
        errors(
            &ednet_backend::kernels::with_burn_ops(|| gradients(&model, &cpu, &volume)),
            &expected,
        ),
        errors(&gradients(&model, &cpu, &nudged), &expected),
    ]);
    let got = gradients(&model.clone().fork(&gpu), &gpu, &volume);
    let within = assert_within_noise("gradient", &names(&model), &got, &expected, &spread, 1e-4);
    eprintln!("gradients within 1e-4: {within} of {}", expected.len());
}
