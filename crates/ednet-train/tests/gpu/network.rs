//! The network on the GPU against burn-flex: the same weights and input give the same
//! outputs, at every scale (every variant: [`crate::variants`]); seeded initialisation is the
//! same network on every backend; the warp reads its grid correctly; every operation of the
//! training graph has burn-flex's gradient (ignored on CI, a diagnostic).

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use ednet_backend::testing::gpu_or_skip;
use ednet_model::blocks::warp::warp_right_to_left;
use ednet_model::{EdNet, EdNetConfig, Variant};

use crate::{relative_l2, values};

pub(crate) fn gpu() -> Option<Device> {
    gpu_or_skip(false)
}

/// The network's tests take turns on the device. On lavapipe most of their time is CubeCL
/// tuning the shapes they share, and two tests that meet an untuned shape at once both tune
/// it (measured: EDNet-NA's forward took 200 s beside EDNet-F's, 14 s after it). The tests
/// on the training shapes take their own turns (`crate::training::SERIAL`), so one test of
/// each runs at a time.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TURN.lock().unwrap_or_else(|e| e.into_inner())
}

/// `draw()` (seeding burn-flex's one global generator and drawing from it) while no other
/// test draws, or a test running beside it takes numbers from its sequence (the
/// seeded-network test failed so, while the one-channel test drew its inputs). The turn ends
/// before the test goes on: the slow GPU work of one test runs beside another's.
fn drawn<T>(draw: impl FnOnce() -> T) -> T {
    ednet_backend::random::exclusive_draws(draw)
}

/// Each output scale of the GPU (`got`) within a relative L2 of 1e-4 of burn-flex's.
fn assert_every_scale_agrees(got: Vec<Tensor<4>>, expected: Vec<Tensor<4>>, what: &str) {
    assert_eq!(got.len(), expected.len());
    for (scale, (a, b)) in got.into_iter().zip(expected).enumerate() {
        let error = relative_l2(&values(a), &values(b));
        assert!(
            error < 1e-4,
            "{what}, output {scale}: relative L2 {error:e}"
        );
    }
}

fn input(batch: usize, h: usize, w: usize, seed: u64) -> Tensor<4> {
    let cpu = Device::flex();
    cpu.seed(seed);
    Tensor::random([batch, 3, h, w], Distribution::Normal(0.0, 1.0), &cpu)
}

/// The default variant at a second size, a batch of one (every variant at 64 x 128:
/// [`crate::variants`]). Ignored on CI, as are the other 128 x 256 tests (the training
/// forward, the checkpoint's evaluation): CubeCL tunes each new shape afresh, minutes on
/// lavapipe, and CI's time budget holds the 64 x 128 ones only.
#[test]
#[ignore = "CubeCL tunes the 128 x 256 shapes for minutes on lavapipe; scripts/gpu-check.sh runs it"]
fn f_predicts_on_the_gpu_what_it_predicts_on_the_cpu_at_128_x_256() {
    let Some(gpu) = gpu() else { return };
    let _turn = one_at_a_time();
    eval_forward_agrees(&gpu, Variant::F, 1, (128, 256));
}

/// The eval-mode forward of `variant` on `batch` random pairs of `h` x `w` on `gpu` (without
/// autodiff) against burn-flex: every output scale within a relative L2 of 1e-4. The caller
/// takes its turn on the device.
pub(crate) fn eval_forward_agrees(
    gpu: &Device,
    variant: Variant,
    batch: usize,
    (h, w): (usize, usize),
) {
    let cpu = Device::flex();
    let started = std::time::Instant::now();
    let (model, left, right) = drawn(|| {
        let config = EdNetConfig::with_variant(variant);
        (
            EdNet::new_seeded(&config, &cpu, 11),
            input(batch, h, w, 1),
            input(batch, h, w, 2),
        )
    });
    let on_gpu = model.clone().fork(gpu);
    let expected = model.forward_multiscale(left.clone(), right.clone());
    let got = on_gpu.forward_multiscale(left.to_device(gpu), right.to_device(gpu));
    let what = format!("{} at {batch} x {h} x {w}", variant.name());
    assert_every_scale_agrees(got.into_vec(), expected.into_vec(), &what);
    eprintln!("{what}: {:.1} s", started.elapsed().as_secs_f64());
}

#[test]
fn a_seed_is_one_network_on_every_backend() {
    let Some(gpu) = gpu() else { return };
    let _turn = one_at_a_time();
    // Each seeded network is drawn in one turn of the generator.
    let config = EdNetConfig::default();
    let on_cpu = EdNet::new_seeded(&config, &Device::flex(), 5);
    let on_gpu = EdNet::new_seeded(&config, &gpu, 5);
    let weight = |m: &EdNet| values(m.conv6_1.conv2.weight.val());
    assert_eq!(weight(&on_gpu), weight(&on_cpu));
    let head = |m: &EdNet| values(m.disp3.weight.val());
    assert_eq!(head(&on_gpu), head(&on_cpu));
}

/// The warp builds its sampling grid contiguous: CubeCL's grid sampling ignores the strides
/// of a permuted grid (relative error ~1 without the fix).
#[test]
fn the_warp_agrees_with_the_cpu_on_a_real_displacement() {
    let Some(gpu) = gpu() else { return };
    let _turn = one_at_a_time();
    let cpu = Device::flex();
    let (right, disp) = drawn(|| {
        cpu.seed(3);
        (
            Tensor::<4>::random([2, 3, 12, 20], Distribution::Default, &cpu),
            Tensor::<4>::random([2, 1, 12, 20], Distribution::Uniform(0.0, 6.0), &cpu),
        )
    });
    let expected = values(warp_right_to_left(right.clone(), disp.clone()));
    let got = values(warp_right_to_left(
        right.to_device(&gpu),
        disp.to_device(&gpu),
    ));
    let error = relative_l2(&got, &expected);
    assert!(error < 1e-5, "relative L2 {error:e}");
}

/// On a software device (lavapipe in CI) CubeCL's autotuning is cut to one sample per
/// candidate: with CubeCL's defaults the first 64 x 128 forward pass tuned for over 5 minutes.
#[cfg(feature = "wgpu")]
#[test]
fn a_software_device_tunes_lightly_and_a_gpu_as_cubecl_does() {
    let Some(_gpu) = gpu() else { return };
    let _turn = one_at_a_time();
    let kind = ednet_backend::testing::gpu_backend_under_test();
    let described = ednet_backend::device::describe_gpu(kind).unwrap_or_default();
    let software = described.contains("(Cpu,");
    let full_requested =
        std::env::var_os(ednet_backend::autotune::FULL_AUTOTUNE_VARIABLE).is_some();
    assert_eq!(
        ednet_backend::autotune::is_light(),
        software && !full_requested,
        "adapter: {described}"
    );
}

/// Batch normalisation with batch statistics (training mode) on the GPU against burn-flex, on
/// a contiguous input and on a permuted view.
#[test]
fn batch_norm_with_batch_statistics_agrees_with_the_cpu() {
    let Some(gpu) = gpu_or_skip(true) else { return };
    let _turn = one_at_a_time();
    let cpu = Device::flex().autodiff();
    let (x, permuted, gamma, beta, volume, single) = drawn(|| {
        cpu.seed(8);
        let normal = Distribution::Normal(0.5, 2.0);
        (
            Tensor::<4>::random([2, 8, 6, 10], normal, &cpu),
            Tensor::<4>::random([2, 6, 10, 8], normal, &cpu).permute([0, 3, 1, 2]),
            Tensor::<1>::random([8], Distribution::Uniform(0.5, 1.5), &cpu),
            Tensor::<1>::random([8], Distribution::Uniform(-0.5, 0.5), &cpu),
            Tensor::<5>::random([2, 8, 3, 6, 10], normal, &cpu),
            Tensor::<4>::random([1, 8, 6, 10], normal, &cpu),
        )
    });
    let devices = (&cpu, &gpu);
    let affine = (&gamma, &beta);
    batch_norm_agrees("5-D", volume, affine, devices);
    for (name, input) in [
        ("contiguous", x),
        ("permuted", permuted),
        ("batch of one", single),
    ] {
        batch_norm_agrees(name, input, affine, devices);
    }
}

/// Burn's batch norm with batch statistics of `input` on `gpu` against `cpu`: output, mean
/// and variance within a relative L2 of 1e-5.
fn batch_norm_agrees<const D: usize>(
    name: &str,
    input: Tensor<D>,
    (gamma, beta): (&Tensor<1>, &Tensor<1>),
    (cpu, gpu): (&Device, &Device),
) {
    let run = |device: &Device| {
        let out = ednet_backend::kernels::batch_norm_train(
            input.clone().to_device(device),
            gamma.clone().to_device(device),
            beta.clone().to_device(device),
            1e-5,
        );
        (values(out.output), values(out.mean), values(out.variance))
    };
    let (expected, got) = (run(cpu), run(gpu));
    for (what, a, b) in [
        ("output", &got.0, &expected.0),
        ("mean", &got.1, &expected.1),
        ("variance", &got.2, &expected.2),
    ] {
        let error = relative_l2(a, b);
        assert!(error < 1e-5, "{name} {what}: relative L2 {error:e}");
    }
}

/// The training-mode forward (batch statistics) of EDNet-F on the GPU against burn-flex, at
/// 128 x 256: at 64 x 128 the 1/64-scale batch statistics are taken over two values per
/// channel, where f32 rounding alone moves the outputs by ~1e-3. Ignored on CI: its shapes
/// are its own, and tuning them on lavapipe took 19 minutes beside the step test (which
/// checks the training forward at 64 x 128 through its loss and gradients).
#[test]
#[ignore = "CubeCL tunes its 128 x 256 shapes for 19 minutes on lavapipe; scripts/gpu-check.sh runs it"]
fn the_training_forward_predicts_on_the_gpu_what_it_predicts_on_the_cpu() {
    let Some(gpu) = gpu_or_skip(true) else { return };
    let _turn = one_at_a_time();
    let cpu = Device::flex().autodiff();
    let (model, left, right) = drawn(|| {
        (
            EdNet::new_seeded(&EdNetConfig::default(), &cpu, 21),
            input(1, 128, 256, 1),
            input(1, 128, 256, 2),
        )
    });
    let on_gpu = model.clone().fork(&gpu);
    // Stage by stage, so that a failure names the first stage that differs.
    let stages = |m: &EdNet, device: &Device| {
        let left = left.clone().to_device(device).autodiff();
        let right = right.clone().to_device(device).autodiff();
        let l = m.features(left);
        let r = m.features(right);
        let volume = m.cost_volume(l.conv3.clone(), r.conv3.clone());
        vec![
            ("conv1", values(l.conv1)),
            ("conv2", values(l.conv2)),
            ("conv3", values(l.conv3)),
            ("cost volume", values(volume)),
        ]
    };
    for ((stage, a), (_, b)) in stages(&on_gpu, &gpu).into_iter().zip(stages(&model, &cpu)) {
        let error = relative_l2(&a, &b);
        assert!(
            error < 1e-4,
            "training mode, {stage}: relative L2 {error:e}"
        );
    }
    let expected = model.forward_multiscale(
        left.clone().to_device(&cpu).autodiff(),
        right.clone().to_device(&cpu).autodiff(),
    );
    let got = on_gpu.forward_multiscale(
        left.to_device(&gpu).autodiff(),
        right.to_device(&gpu).autodiff(),
    );
    assert_every_scale_agrees(got.into_vec(), expected.into_vec(), "training");
}

/// A convolution with one output channel and a tracked weight, followed by a fused chain
/// (`relu(4 y)`), on the GPU against burn-flex. Burn's own convolutions return such an output
/// with strides that wgpu's fused kernels misread (relative L2 1 .. 18 on lavapipe, the values
/// shifted and stale); `ednet_backend::kernels` gives it plain strides. The shapes are used by
/// no other test, so that no earlier autotuning run hides the fault.
#[test]
fn one_channel_convolutions_with_a_tracked_weight_feed_fused_operations_correctly() {
    use burn::tensor::activation::relu;
    use burn::tensor::ops::ConvOptions;
    use ednet_backend::kernels::{conv2d, conv3d};
    let Some(gpu) = gpu_or_skip(true) else { return };
    let _turn = one_at_a_time();
    let cpu = Device::flex();
    let draw = |shape: Vec<usize>, seed: u64| {
        cpu.seed(seed);
        let t = Tensor::<1>::random(
            [shape.iter().product::<usize>()],
            Distribution::Normal(0.0, 0.5),
            &cpu,
        );
        t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
    };
    let on = |data: &[f32], shape: [usize; 4], device: &Device| {
        Tensor::<4>::from_data(burn::tensor::TensorData::new(data.to_vec(), shape), device)
    };
    for k in [1, 3] {
        let (x_shape, w_shape) = ([2, 24, 12, 20], [1, 24, k, k]);
        let (x, w) = drawn(|| (draw(x_shape.to_vec(), 31), draw(w_shape.to_vec(), 32)));
        let options = || ConvOptions::new([1, 1], [(k - 1) / 2; 2], [1, 1], 1);
        let expected = relu(
            conv2d(
                on(&x, x_shape, &cpu),
                on(&w, w_shape, &cpu),
                None,
                options(),
            )
            .mul_scalar(4.0),
        );
        let weight = on(&w, w_shape, &gpu).require_grad();
        let got = relu(conv2d(on(&x, x_shape, &gpu), weight, None, options()).mul_scalar(4.0));
        let error = relative_l2(&values(got), &values(expected));
        assert!(error < 1e-5, "2-D, {k} x {k}: relative L2 {error:e}");
    }
    let (x_shape, w_shape) = ([2, 12, 3, 10, 14], [1, 12, 3, 3, 3]);
    let (x, w) = drawn(|| (draw(x_shape.to_vec(), 33), draw(w_shape.to_vec(), 34)));
    let on5 = |data: &[f32], shape: [usize; 5], device: &Device| {
        Tensor::<5>::from_data(burn::tensor::TensorData::new(data.to_vec(), shape), device)
    };
    let options = || ConvOptions::new([1, 1, 1], [1, 1, 1], [1, 1, 1], 1);
    let expected = relu(
        conv3d(
            on5(&x, x_shape, &cpu),
            on5(&w, w_shape, &cpu),
            None,
            options(),
        )
        .mul_scalar(4.0),
    );
    let weight = on5(&w, w_shape, &gpu).require_grad();
    let got = relu(conv3d(on5(&x, x_shape, &gpu), weight, None, options()).mul_scalar(4.0));
    let error = relative_l2(&values(got), &values(expected));
    assert!(error < 1e-5, "3-D: relative L2 {error:e}");
}

/// Deterministic values in [-1, 1) (no generator, so no seeding lock).
fn pattern(len: usize, salt: f32) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as f32 + salt) * 0.7548).sin())
        .collect()
}

/// The gradients of `sum(f(leaves) * pattern)` with respect to every leaf, on `device`
/// (autodiff). Leaves are flat; `f` reshapes them and returns its output flattened.
fn gradients_of(
    device: &Device,
    leaves: &[Vec<f32>],
    f: &dyn Fn(Vec<Tensor<1>>) -> Tensor<1>,
) -> Vec<Vec<f32>> {
    let tracked: Vec<Tensor<1>> = leaves
        .iter()
        .map(|v| Tensor::<1>::from_floats(v.as_slice(), device).require_grad())
        .collect();
    let out = f(tracked.clone());
    let weights = Tensor::<1>::from_floats(pattern(out.dims()[0], 0.5).as_slice(), device);
    let grads = (out * weights).sum().backward();
    tracked
        .iter()
        .map(|leaf| values(leaf.grad(&grads).expect("every leaf has a gradient")))
        .collect()
}

/// The backward pass of every operation the training graph is made of, on the GPU against
/// burn-flex (small shapes: CI's software device tunes each new shape): the convolutions of
/// `ednet_backend::kernels` (2-D at strides 1 and 2, one output channel into a fused chain,
/// 3-D, transposed), batch norm with batch statistics, the activations, the matrix-form
/// bilinear resize, the warp and the correlation volume. Every input's gradient within a
/// relative L2 of 1e-5. A diagnostic that names the operation when the step test fails, which
/// checks every parameter's gradient of the whole graph: not on CI (220-370 s on lavapipe,
/// past its budget), run with `--include-ignored` (as `scripts/gpu-check.sh` does).
#[test]
#[ignore = "a diagnostic for the step test, which covers these gradients; 220-370 s on lavapipe"]
fn every_operation_of_the_training_graph_has_the_cpu_gradient_on_the_gpu() {
    use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};
    use ednet_backend::kernels;
    use ednet_backend::ops::bilinear_resize;
    use ednet_model::blocks::cost_volume::correlation_volume;
    let Some(gpu) = gpu_or_skip(true) else { return };
    let _turn = one_at_a_time();
    let cpu = Device::flex().autodiff();
    let size = |shape: &[usize]| shape.iter().product::<usize>();
    let x4 = [2, 6, 10, 14];
    type Op = Box<dyn Fn(Vec<Tensor<1>>) -> Tensor<1>>;
    let flat = |t: Tensor<4>| t.flatten::<1>(0, 3);
    let cases: Vec<(&str, Vec<Vec<usize>>, Op)> = vec![
        (
            "conv2d 3x3 stride 1 with bias",
            vec![x4.to_vec(), vec![5, 6, 3, 3], vec![5]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let options = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
                let (x, w, b) = (l[0].clone(), l[1].clone(), l[2].clone());
                flat(kernels::conv2d(
                    x.reshape(x4),
                    w.reshape([5, 6, 3, 3]),
                    Some(b),
                    options,
                ))
            }),
        ),
        (
            "conv2d 3x3 stride 2",
            vec![x4.to_vec(), vec![4, 6, 3, 3]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let options = ConvOptions::new([2, 2], [1, 1], [1, 1], 1);
                let (x, w) = (l[0].clone(), l[1].clone());
                flat(kernels::conv2d(
                    x.reshape(x4),
                    w.reshape([4, 6, 3, 3]),
                    None,
                    options,
                ))
            }),
        ),
        (
            "one-channel conv2d into relu(4 y)",
            vec![x4.to_vec(), vec![1, 6, 1, 1]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let options = ConvOptions::new([1, 1], [0, 0], [1, 1], 1);
                let (x, w) = (l[0].clone(), l[1].clone());
                let y = kernels::conv2d(x.reshape(x4), w.reshape([1, 6, 1, 1]), None, options);
                flat(kernels::relu(y.mul_scalar(4.0)))
            }),
        ),
        (
            "conv3d 3x3x3",
            vec![vec![2, 4, 4, 6, 8], vec![3, 4, 3, 3, 3]],
            Box::new(|l: Vec<Tensor<1>>| {
                let options = ConvOptions::new([1, 1, 1], [1, 1, 1], [1, 1, 1], 1);
                let (x, w) = (l[0].clone(), l[1].clone());
                let y = kernels::conv3d(
                    x.reshape([2, 4, 4, 6, 8]),
                    w.reshape([3, 4, 3, 3, 3]),
                    None,
                    options,
                );
                y.flatten::<1>(0, 4)
            }),
        ),
        (
            "conv_transpose2d 4x4 stride 2",
            vec![vec![2, 6, 5, 7], vec![6, 4, 4, 4], vec![4]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let options = ConvTransposeOptions::new([2, 2], [1, 1], [0, 0], [1, 1], 1);
                let (x, w, b) = (l[0].clone(), l[1].clone(), l[2].clone());
                let y = kernels::conv_transpose2d(
                    x.reshape([2, 6, 5, 7]),
                    w.reshape([6, 4, 4, 4]),
                    Some(b),
                    options,
                );
                flat(y)
            }),
        ),
        (
            "batch norm with batch statistics, then leaky relu",
            vec![vec![2, 5, 6, 8], vec![5], vec![5]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let (x, g, b) = (l[0].clone(), l[1].clone(), l[2].clone());
                let y = kernels::batch_norm_train(x.reshape([2, 5, 6, 8]), g, b, 1e-5).output;
                flat(kernels::leaky_relu(y, 0.1))
            }),
        ),
        (
            "bilinear resize x2",
            vec![vec![2, 3, 5, 7]],
            Box::new(move |l: Vec<Tensor<1>>| {
                flat(bilinear_resize(
                    l[0].clone().reshape([2, 3, 5, 7]),
                    [10, 14],
                ))
            }),
        ),
        (
            "warp",
            vec![vec![2, 3, 8, 12], vec![2, 1, 8, 12]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let right = l[0].clone().reshape([2, 3, 8, 12]);
                // Displacements in [0.5, 4.5), off the pixel grid.
                let disp = l[1]
                    .clone()
                    .reshape([2, 1, 8, 12])
                    .mul_scalar(2.0)
                    .add_scalar(2.5);
                flat(warp_right_to_left(right, disp))
            }),
        ),
        (
            "correlation volume",
            vec![vec![2, 4, 6, 10], vec![2, 4, 6, 10]],
            Box::new(move |l: Vec<Tensor<1>>| {
                let left = l[0].clone().reshape([2, 4, 6, 10]);
                let right = l[1].clone().reshape([2, 4, 6, 10]);
                flat(correlation_volume(left, right, 5))
            }),
        ),
    ];
    for (name, shapes, op) in &cases {
        let leaves: Vec<Vec<f32>> = shapes
            .iter()
            .enumerate()
            .map(|(i, shape)| pattern(size(shape), i as f32 * 13.0))
            .collect();
        let expected = gradients_of(&cpu, &leaves, op.as_ref());
        let got = gradients_of(&gpu, &leaves, op.as_ref());
        for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
            let error = relative_l2(g, e);
            assert!(
                error < 1e-5,
                "{name}: gradient of input {i}: relative L2 {error:e}"
            );
        }
    }
}
