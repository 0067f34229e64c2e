//! One training step on the GPU against burn-flex: the loss, every parameter's gradient and
//! the parameters after Adam. The first of the suite's tests (by name, so that it starts at
//! once beside the network's tests): it has CubeCL tune the training shapes, which
//! [`crate::training`]'s and [`crate::variants`]' tests then reuse.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use ednet_data::loader::Batch;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::optim::adam;
use ednet_train::step::batch_views;

use crate::common;
use crate::training::{
    SERIAL, StepPass, assert_within_noise, errors, gpu, names, parameters, training_pass,
};
use crate::{relative_l2, values};

/// Moves every value by -`ulps`, 0 or +`ulps` ulp (relative; a pattern chosen by `k`).
fn nudge<'a>(values: impl Iterator<Item = &'a mut f32>, k: usize, ulps: f32) {
    for (i, v) in values.enumerate() {
        // Up, down or unchanged, in a pseudo-random pattern of its own for each `k`.
        let mixed = (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (k as u64 + 1).wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
        let step = ((mixed >> 40) % 3) as f32 - 1.0;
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

/// How many nudge patterns sample burn-flex's spread at the GPU's rounding level.
const ROUNDING_PATTERNS: usize = 4;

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
/// gives (the outputs' relative L2 change and the gradients) for [`ROUNDING_PATTERNS`] nudge
/// patterns of that size.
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
            let rest = (1..ROUNDING_PATTERNS).map(|k| run(ulps, k).1);
            return std::iter::once(first).chain(rest).collect();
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
/// reverse sample order (every sum over the batch taken in another order), the step on rayon
/// pools of 1 and 3 threads (the kernels' tiles and partial sums cut otherwise), two one-ulp
/// perturbations of the images, and four nudges of the images that move burn-flex's prediction as far as the GPU's rounding
/// moves it ([`at_gpu_rounding_level`]); the batch-norm running statistics after the pass
/// within 1e-4 or 5 times that spread; and the trained parameters after Adam within 1e-6 of
/// the CPU's Adam of the same gradients. burn-flex's spread is large for two kinds of tensors of
/// an untrained EDNet: the biases of convolutions followed by batch normalisation (their exact
/// gradient is zero, so what is left is rounding; relative spread ~1.5) and the weights at
/// 1/64 scale, where batch statistics are taken over a few values. Without the rounding-level
/// nudges, five tensors of the conv4 block were 7.5 to 9.6 x outside the spread (a rectifier
/// flipping, see [`at_gpu_rounding_level`]); without the matrix-form bilinear resize this
/// panicked in the backward pass (no bilinear interpolate backward on CubeCL); without the
/// plain strides of one-channel convolution outputs the loss read 279.3 on wgpu against 44.2
/// on burn-flex; with autotuned kernels on lavapipe it read 44.375 in some runs (kernels
/// picked by timings that swing with the machine's load), hence the suite's fixed kernels
/// (`wgpu-untuned`). On lavapipe (2 cores) this test, the first of the suite's to take
/// [`SERIAL`], takes about 200 s on those kernels (13 minutes in the autotuned build, most of
/// it tuning the training shapes, 64 x 128, batch 2, which the other tests then reuse).
#[test]
fn a_training_step_on_the_gpu_equals_the_cpu_step() {
    let Some(gpu) = gpu() else { return };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cpu = Device::flex().autodiff();
    let batch = common::tiny_batch(2, (64, 128), 1);
    let model = EdNet::new_seeded(&EdNetConfig::default(), &cpu, 21);
    let on_gpu = model.clone().fork(&gpu);
    // Each training-mode forward updates the batch-norm running statistics, and `model` and
    // `on_gpu` are compared after one pass each: the passes that measure burn-flex's spread
    // run on copies of their own (a fork's statistics are its own), each from the
    // statistics before any pass.
    let pristine = model.clone().fork(&cpu);
    let spread_pass = |batch: &Batch| {
        let copy = pristine.clone().fork(&cpu);
        let pass = training_pass(&copy, batch, &cpu);
        (pass, running_statistics(&copy))
    };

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
    // burn-flex's own spread, from burn-flex against itself: the batch summed in another
    // order, the step on pools of 1 and 3 threads (other tiles and partial sums), under
    // one-ulp nudges, and under nudges that move its prediction as far as the GPU's rounding
    // moves it. (Our kernels against Burn's own operations is not part of it: a fault in our
    // CPU gradients would widen the bound it is checked by. Those are compared with Burn's
    // on their own, in ednet-backend's and ednet-model's tests.)
    let mut perturbed: Vec<(GradientsParams, Statistics)> = [
        reversed(&batch),
        nudged(&batch, 0, 1.0),
        nudged(&batch, 1, 1.0),
    ]
    .iter()
    .map(|b| {
        let (pass, statistics) = spread_pass(b);
        (pass.grads, statistics)
    })
    .collect();
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        perturbed.push(pool.install(|| {
            let (pass, statistics) = spread_pass(&batch);
            (pass.grads, statistics)
        }));
    }
    let gpu_deviation = relative_l2(&gpu_prediction, &cpu_prediction);
    perturbed.extend(at_gpu_rounding_level(
        "prediction",
        gpu_deviation,
        |ulps, k| {
            let (pass, statistics) = spread_pass(&nudged(&batch, k, ulps));
            (
                relative_l2(&pass.prediction, &cpu_prediction),
                (pass.grads, statistics),
            )
        },
    ));
    let names = names(&model);
    let expected = parameters(&model, Some(&cpu_grads));
    let noise = largest(
        perturbed
            .iter()
            .map(|(g, _)| errors(&parameters(&model, Some(g)), &expected))
            .collect(),
    );
    let got = parameters(&on_gpu, Some(&gpu_grads));
    let within = assert_within_noise("gradient", &names, &got, &expected, &noise, 1e-3);
    eprintln!("gradients within 1e-3: {within} of {}", expected.len());

    // The running statistics after one training forward: within the forward tolerance of
    // 1e-4, or 5 times burn-flex's spread (the mean of a channel whose values nearly cancel
    // carries the rounding of all of them).
    let expected_statistics = running_statistics(&model);
    let statistics_noise = largest(
        perturbed
            .iter()
            .map(|(_, s)| errors(s, &expected_statistics))
            .collect(),
    );
    let within = assert_within_noise(
        "running statistic",
        &names,
        &running_statistics(&on_gpu),
        &expected_statistics,
        &statistics_noise,
        1e-4,
    );
    eprintln!(
        "running statistics within 1e-4: {within} of {}",
        expected_statistics.len()
    );

    // One Adam step, as `train_step` takes it, on each backend from the GPU's gradients: the
    // GPU's parameters after it are the CPU's Adam of the same gradients. (Not of the CPU's
    // gradients: Adam's first step moves each parameter by about the learning rate times the
    // sign of its gradient, so an entry whose gradient is within rounding of zero moves the
    // other way: measured on lavapipe, one of the 32 of `conv_compress.bn1.bias`, 0.35
    // relative L2 for the tensor. The gradients themselves are compared above.) The trained
    // tensors only: Adam leaves the running statistics as they are, compared above.
    let trained = |all: BTreeMap<ParamId, Vec<f32>>| -> BTreeMap<ParamId, Vec<f32>> {
        all.into_iter()
            .filter(|(id, _)| expected.contains_key(id))
            .collect()
    };
    let adam_step = |model: EdNet, grads: GradientsParams| {
        trained(parameters(&adam(0.9, 0.999).step(1e-3, model, grads), None))
    };
    let before = trained(parameters(&model, None));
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

/// A model's batch-norm running statistics, by id.
type Statistics = BTreeMap<ParamId, Vec<f32>>;

/// The tensors of `model` named `running_mean` or `running_var`, as values.
fn running_statistics(model: &EdNet) -> Statistics {
    let names = names(model);
    parameters(model, None)
        .into_iter()
        .filter(|(id, _)| {
            let name = &names[id];
            name.ends_with(".running_mean") || name.ends_with(".running_var")
        })
        .collect()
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
/// Values in [-1, 1) from a fixed formula: the same on every backend, no generator drawn.
fn fixed_pattern(len: usize, salt: f32) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as f32 * 0.7548 + salt).sin() * 43_758.547).fract())
        .collect()
}

/// The 2-D aggregation encoder alone (conv3_1 .. conv6_1), from the real cost volume of the
/// tiny batch, with a loss weighting each of its four outputs by a fixed pattern: every
/// parameter's gradient on the GPU within 1e-4 or 5 times burn-flex's own spread (a one-ulp
/// nudge of the volume, and nudges that move the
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
    let mut spread = vec![errors(
        &gradients(&model, &cpu, &nudged(0, 1.0)).0,
        &expected,
    )];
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
