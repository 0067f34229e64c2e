//! Building blocks against naive loop implementations and finite differences.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use ednet_model::blocks::batch_norm::BatchNormConfig;
use ednet_model::blocks::cost_volume::{
    SqueezedConcatenation, concatenation_volume, correlation_volume,
};
use ednet_model::blocks::warp::warp_right_to_left;
use ednet_model::model::upsample2;

/// A small deterministic pseudo-random generator (no dependency needed).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    fn vec(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.next()).collect()
    }
}

fn tensor4(values: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// `|a - b| / |b|` (L2 norms); `b` must not be all zeros.
fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let diff: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    assert!(norm > 0.0, "a reference to compare with");
    (diff / norm).sqrt()
}

fn assert_close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "index {i}: {x} vs {y}"
        );
    }
}

/// Both the burn-flex kernel and the volume built from Burn's operations (the path of every
/// other backend) against the definition.
#[test]
fn correlation_matches_the_loop_definition() {
    let device = Device::flex();
    let (n, c, h, w, levels) = (2, 5, 3, 9, 4);
    let mut rng = Lcg(1);
    let l = rng.vec(n * c * h * w);
    let r = rng.vec(n * c * h * w);
    let volume = || {
        values(correlation_volume(
            tensor4(l.clone(), [n, c, h, w], &device),
            tensor4(r.clone(), [n, c, h, w], &device),
            levels,
        ))
    };
    let got = volume();
    let from_tensor_ops = ednet_backend::kernels::with_burn_ops(volume);
    let at = |v: &[f32], b: usize, ch: usize, y: usize, x: usize| v[((b * c + ch) * h + y) * w + x];
    let mut expected = vec![0f32; n * levels * h * w];
    for b in 0..n {
        for d in 0..levels {
            for y in 0..h {
                for x in d..w {
                    let s: f32 = (0..c)
                        .map(|ch| at(&l, b, ch, y, x) * at(&r, b, ch, y, x - d))
                        .sum();
                    expected[((b * levels + d) * h + y) * w + x] = s / c as f32;
                }
            }
        }
    }
    assert_close(&got, &expected, 1e-6);
    assert_close(&from_tensor_ops, &expected, 1e-6);
}

/// On autodiff burn-flex the kernel's gradients (its own backward) are those of the volume
/// built from Burn's operations, for a volume with more levels than some rows have columns.
#[test]
fn the_correlation_gradient_is_that_of_the_tensor_operations() {
    let device = Device::flex().autodiff();
    let (n, c, h, w, levels) = (2, 6, 3, 7, 9);
    let mut rng = Lcg(5);
    let (l, r) = (rng.vec(n * c * h * w), rng.vec(n * c * h * w));
    let weights = rng.vec(n * levels * h * w);
    let gradients = || {
        let left = tensor4(l.clone(), [n, c, h, w], &device).require_grad();
        let right = tensor4(r.clone(), [n, c, h, w], &device).require_grad();
        let volume = correlation_volume(left.clone(), right.clone(), levels);
        let loss = (volume.clone() * tensor4(weights.clone(), [n, levels, h, w], &device)).sum();
        let grads = loss.backward();
        let grad = |t: &Tensor<4>| values(t.grad(&grads).expect("a gradient"));
        (values(volume), grad(&left), grad(&right))
    };
    let (volume, d_left, d_right) = gradients();
    let (volume_ref, d_left_ref, d_right_ref) = ednet_backend::kernels::with_burn_ops(gradients);
    assert_close(&volume, &volume_ref, 1e-6);
    assert_close(&d_left, &d_left_ref, 1e-5);
    assert_close(&d_right, &d_right_ref, 1e-5);
    assert!(
        d_right.iter().any(|g| g.abs() > 1e-3),
        "a gradient to check"
    );
}

#[test]
fn concatenation_volume_matches_the_loop_definition() {
    let device = Device::flex();
    let (n, c, h, w, levels) = (1, 3, 2, 7, 5);
    let mut rng = Lcg(2);
    let l = rng.vec(n * c * h * w);
    let r = rng.vec(n * c * h * w);
    let v = concatenation_volume(
        tensor4(l.clone(), [n, c, h, w], &device),
        tensor4(r.clone(), [n, c, h, w], &device),
        levels,
    );
    assert_eq!(v.dims(), [n, 2 * c, levels, h, w]);
    let got = values(v);
    let at = |v: &[f32], ch: usize, y: usize, x: usize| v[(ch * h + y) * w + x];
    for ch in 0..2 * c {
        for d in 0..levels {
            for y in 0..h {
                for x in 0..w {
                    let expected = if x < d {
                        0.0
                    } else if ch < c {
                        at(&l, ch, y, x)
                    } else {
                        at(&r, ch - c, y, x - d)
                    };
                    assert_eq!(
                        got[((ch * levels + d) * h + y) * w + x],
                        expected,
                        "ch {ch} d {d} y {y} x {x}"
                    );
                }
            }
        }
    }
}

/// Naive warp: linear interpolation along x at `x - d`, coordinate clamped to the border.
fn naive_warp(img: &[f32], disp: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; c * h * w];
    for ch in 0..c {
        for y in 0..h {
            for x in 0..w {
                let xs = (x as f32 - disp[y * w + x]).clamp(0.0, (w - 1) as f32);
                let x0 = xs.floor() as usize;
                let x1 = (x0 + 1).min(w - 1);
                let t = xs - x0 as f32;
                let row = &img[(ch * h + y) * w..][..w];
                out[(ch * h + y) * w + x] = row[x0] * (1.0 - t) + row[x1] * t;
            }
        }
    }
    out
}

#[test]
fn warp_matches_linear_interpolation_with_border_padding() {
    let device = Device::flex();
    let (c, h, w) = (3, 4, 11);
    let mut rng = Lcg(3);
    let img = rng.vec(c * h * w);
    // Disparities from -2 to 14: some samples leave the image on both sides.
    let disp: Vec<f32> = rng.vec(h * w).into_iter().map(|v| 6.0 + 8.0 * v).collect();
    let got = values(warp_right_to_left(
        tensor4(img.clone(), [1, c, h, w], &device),
        tensor4(disp.clone(), [1, 1, h, w], &device),
    ));
    assert_close(&got, &naive_warp(&img, &disp, c, h, w), 1e-5);
}

#[test]
fn warp_gradients_match_finite_differences() {
    let device = Device::flex().autodiff();
    let (c, h, w) = (2, 3, 10);
    let mut rng = Lcg(4);
    let img = rng.vec(c * h * w);
    // Inside the image and away from integer positions, where the warp is smooth.
    let disp: Vec<f32> = (0..h * w)
        .map(|i| {
            let x = (i % w) as f32;
            let d = 0.3 + (rng.next() * 0.5 + 0.5) * 0.4 + (i % 3) as f32;
            d.min(x - 0.2).max(-(w as f32 - 1.0 - x) + 0.2)
        })
        .collect();
    let weights = rng.vec(c * h * w);
    let loss_of = |img: &[f32], disp: &[f32]| -> f64 {
        naive_warp(img, disp, c, h, w)
            .iter()
            .zip(&weights)
            .map(|(a, b)| f64::from(a * b))
            .sum()
    };
    let img_t = tensor4(img.clone(), [1, c, h, w], &device).require_grad();
    let disp_t = tensor4(disp.clone(), [1, 1, h, w], &device).require_grad();
    let weights_t = tensor4(weights.clone(), [1, c, h, w], &device);
    let loss = (warp_right_to_left(img_t.clone(), disp_t.clone()) * weights_t).sum();
    let grads = loss.backward();
    let g_img = values(img_t.grad(&grads).unwrap());
    let g_disp = values(disp_t.grad(&grads).unwrap());
    let eps = 1e-2f32;
    for i in 0..disp.len() {
        // Skip pixels whose sample sits at the clamped border (zero derivative there).
        let xs = (i % w) as f32 - disp[i];
        if xs <= eps || xs >= (w - 1) as f32 - eps || (xs - xs.round()).abs() < 2.0 * eps {
            continue;
        }
        let (mut plus, mut minus) = (disp.clone(), disp.clone());
        plus[i] += eps;
        minus[i] -= eps;
        let fd = (loss_of(&img, &plus) - loss_of(&img, &minus)) / (2.0 * f64::from(eps));
        assert!(
            (f64::from(g_disp[i]) - fd).abs() < 1e-3,
            "disp {i}: {} vs {fd}",
            g_disp[i]
        );
    }
    for i in 0..img.len() {
        let (mut plus, mut minus) = (img.clone(), img.clone());
        plus[i] += eps;
        minus[i] -= eps;
        let fd = (loss_of(&plus, &disp) - loss_of(&minus, &disp)) / (2.0 * f64::from(eps));
        assert!(
            (f64::from(g_img[i]) - fd).abs() < 1e-3,
            "img {i}: {} vs {fd}",
            g_img[i]
        );
    }
}

#[test]
fn upsampling_is_bilinear_without_corner_alignment_and_keeps_values() {
    let device = Device::flex();
    // One row [0, 4]: align_corners = false gives [0, 1, 3, 4] (PyTorch's default).
    let t = tensor4(vec![0.0, 4.0], [1, 1, 1, 2], &device);
    let up = upsample2(t);
    assert_eq!(up.dims(), [1, 1, 2, 4]);
    assert_close(&values(up), &[0.0, 1.0, 3.0, 4.0, 0.0, 1.0, 3.0, 4.0], 1e-6);
}

#[test]
fn batch_norm_normalises_with_batch_statistics_and_tracks_the_unbiased_variance() {
    let device = Device::flex().autodiff();
    let bn = BatchNormConfig::new(1).init(&device);
    // Values 1, 2, 3, 6: mean 3, biased variance 3.5, unbiased 14 / 3.
    let x = tensor4(vec![1.0, 2.0, 3.0, 6.0], [1, 1, 2, 2], &device);
    let y = values(bn.forward(x));
    let std = (3.5f32 + 1e-5).sqrt();
    assert_close(&y, &[-2.0 / std, -1.0 / std, 0.0, 3.0 / std], 1e-5);
    let mean = values(bn.running_mean.value());
    let var = values(bn.running_var.value());
    assert_close(&mean, &[0.1 * 3.0], 1e-6);
    assert_close(&var, &[0.9 + 0.1 * 14.0 / 3.0], 1e-6);
    // Eval mode (plain device) uses the running statistics.
    let eval = BatchNormConfig::new(1).init(&Device::flex());
    let y = values(eval.forward(tensor4(vec![2.0], [1, 1, 1, 1], &Device::flex())));
    assert_close(&y, &[2.0 / (1.0f32 + 1e-5).sqrt()], 1e-6);
}

/// Per-channel mean and biased variance of `x` (`[N, C, H, W]`, row-major) in f64.
fn channel_moments(x: &[f64], [n, c, h, w]: [usize; 4]) -> Vec<(f64, f64)> {
    (0..c)
        .map(|ch| {
            let of_channel =
                || (0..n).flat_map(move |b| (0..h * w).map(move |i| x[(b * c + ch) * h * w + i]));
            let count = (n * h * w) as f64;
            let mean = of_channel().sum::<f64>() / count;
            let var = of_channel().map(|v| (v - mean).powi(2)).sum::<f64>() / count;
            (mean, var)
        })
        .collect()
}

/// Training steps of two batch-norm layers in sequence (forward and backward), each step
/// on a worker of one of two pools in turn, as the training loop's steps land on whichever
/// worker is free, and no read in between (a read can hide a lost update). The running
/// statistics afterwards, as a checkpoint reads them, must be PyTorch's rule applied once
/// per step, `r <- 0.9 r + 0.1 s` with the batch mean and the unbiased batch variance,
/// computed here in f64 from the definition.
#[test]
fn running_statistics_follow_the_closed_form_whichever_thread_runs_each_step() {
    let pools: Vec<rayon::ThreadPool> = (0..2)
        .map(|_| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap()
        })
        .collect();
    let device = Device::flex().autodiff();
    let (first, second) = (
        BatchNormConfig::new(3).init(&device),
        BatchNormConfig::new(3).init(&device),
    );
    let shape = [2, 3, 4, 5];
    let per_channel = (shape[0] * shape[2] * shape[3]) as f64;
    let mut expected = [vec![(0.0f64, 1.0f64); 3], vec![(0.0, 1.0); 3]];
    let mut rng = Lcg(17);
    let mut threads = Vec::new();
    for step in 0..6 {
        let x: Vec<f32> = rng.vec(120).iter().map(|v| 3.0 * v + step as f32).collect();
        let (layers, input) = ((&first, &second), x.clone());
        threads.push(pools[step % 2].install(|| {
            let y = layers
                .1
                .forward(layers.0.forward(tensor4(input, shape, &device)));
            let _ = y.sum().backward();
            std::thread::current().id()
        }));
        // The definition: the first layer sees x, the second its normalised output.
        let mut layer_input: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        for running in &mut expected {
            let moments = channel_moments(&layer_input, shape);
            for (r, (mean, var)) in running.iter_mut().zip(&moments) {
                r.0 = 0.9 * r.0 + 0.1 * mean;
                r.1 = 0.9 * r.1 + 0.1 * var * per_channel / (per_channel - 1.0);
            }
            let hw = shape[2] * shape[3];
            layer_input = layer_input
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    let (mean, var) = moments[(i / hw) % shape[1]];
                    (v - mean) / (var + 1e-5).sqrt()
                })
                .collect();
        }
    }
    for (layer, (bn, running)) in [&first, &second].iter().zip(&expected).enumerate() {
        let means: Vec<f32> = running.iter().map(|r| r.0 as f32).collect();
        let vars: Vec<f32> = running.iter().map(|r| r.1 as f32).collect();
        // Read as checkpoints read them: from the evaluation-mode copy.
        let evaluated = bn.valid();
        let got_mean = values(evaluated.running_mean.value());
        let got_var = values(evaluated.running_var.value());
        for (got, want) in [(&got_mean, &means), (&got_var, &vars)] {
            for (g, w) in got.iter().zip(want.iter()) {
                assert!(
                    (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
                    "layer {layer}: {got:?} vs {want:?}"
                );
            }
        }
    }
    assert_ne!(threads[0], threads[1], "the steps ran on two threads");
}

#[test]
fn the_error_map_switch_zeroes_only_the_photometric_error() {
    use ednet_model::blocks::residual::{ResidualKind, ResidualModule, ResidualSpec};
    let device = Device::flex();
    let with_error = ResidualSpec {
        scale: 1,
        feature_channels: 8,
        kind: ResidualKind::Attention,
        error_map: true,
    }
    .init(&device);
    let mut without_error = with_error.clone();
    without_error.use_error_map = false;
    let mut rng = Lcg(9);
    let (h, w) = (16, 32);
    let left = tensor4(rng.vec(3 * h * w), [1, 3, h, w], &device);
    let feature = tensor4(
        rng.vec(8 * (h / 2) * (w / 2)),
        [1, 8, h / 2, w / 2],
        &device,
    );
    let zero_disp = Tensor::<4>::zeros([1, 1, h / 2, w / 2], &device);
    let run = |m: &ResidualModule, right: Tensor<4>| {
        values(m.forward(left.clone(), right, zero_disp.clone(), feature.clone()))
    };
    // Right == left and zero disparity: the warp reproduces the left view, the error is zero,
    // and the switch makes no difference (up to the warp's float rounding).
    assert_close(
        &run(&with_error, left.clone()),
        &run(&without_error, left.clone()),
        1e-5,
    );
    // A different right view: the error map now matters.
    let right = tensor4(rng.vec(3 * h * w), [1, 3, h, w], &device);
    let (a, b) = (run(&with_error, right.clone()), run(&without_error, right));
    let largest = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert!(largest > 1e-2, "the error map changed nothing: {largest}");
}

/// On plain burn-flex tensors the squeezed volume's first convolution runs without building
/// the volume; the whole squeezed volume equals that of Burn's operations (the dense
/// convolution of the built volume) to f32 rounding, with levels beyond some rows' width.
#[test]
fn the_squeezed_volume_without_its_concatenation_volume_is_the_same() {
    let device = Device::flex();
    let (n, c, h, w) = (2, 6, 5, 10);
    let module = SqueezedConcatenation::new(2 * c, &device);
    let mut rng = Lcg(9);
    let (l, r) = (rng.vec(n * c * h * w), rng.vec(n * c * h * w));
    for levels in [4, 12] {
        let squeezed = || {
            values(module.forward(
                tensor4(l.clone(), [n, c, h, w], &device),
                tensor4(r.clone(), [n, c, h, w], &device),
                levels,
            ))
        };
        let relative = relative_l2(
            &squeezed(),
            &ednet_backend::kernels::with_burn_ops(squeezed),
        );
        assert!(relative < 1e-5, "{levels} levels: relative L2 {relative:e}");
    }
}

/// On autodiff burn-flex (training) the squeezed volume's gradients, to its inputs and to the
/// first convolution's weight, are those of the dense convolution of the built volume.
#[test]
fn the_squeezed_volume_without_its_concatenation_volume_has_the_same_gradients() {
    let device = Device::flex().autodiff();
    let (n, c, h, w, levels) = (2, 4, 4, 9, 6);
    let module = SqueezedConcatenation::new(2 * c, &device);
    let mut rng = Lcg(13);
    let (l, r) = (rng.vec(n * c * h * w), rng.vec(n * c * h * w));
    let weights = rng.vec(n * levels * h * w);
    let gradients = || {
        let left = tensor4(l.clone(), [n, c, h, w], &device).require_grad();
        let right = tensor4(r.clone(), [n, c, h, w], &device).require_grad();
        let out = module.forward(left.clone(), right.clone(), levels);
        let loss = (out * tensor4(weights.clone(), [n, levels, h, w], &device)).sum();
        let grads = loss.backward();
        let weight = module.block1.conv.weight.val();
        vec![
            values(left.grad(&grads).expect("left")),
            values(right.grad(&grads).expect("right")),
            values(weight.grad(&grads).expect("first convolution's weight")),
        ]
    };
    let got = gradients();
    let dense = ednet_backend::kernels::with_burn_ops(gradients);
    for (what, (a, b)) in ["left", "right", "weight"]
        .iter()
        .zip(got.iter().zip(&dense))
    {
        let relative = relative_l2(a, b);
        assert!(relative < 1e-5, "{what}: relative L2 {relative:e}");
    }
}
