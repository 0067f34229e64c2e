//! A batch of two identical samples must give each sample half the input gradient of a
//! batch of one (the loss of the pair is halved): a check of the batch handling of every
//! op's backward on the default backend.

use burn::tensor::{Device, Tensor, TensorData};
use ednet_model::blocks::cost_volume::{SqueezedConcatenation, correlation_volume};
use ednet_model::blocks::layers::{ConvSpec, ConvTransposeSpec};
use ednet_model::blocks::warp::warp_right_to_left;
use ednet_model::model::upsample2;

/// A two-input block under test.
type Block<'a> = Box<dyn Fn(Tensor<4>, Tensor<4>) -> Tensor<4> + 'a>;

fn values(n: usize, seed: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i + seed) * 2654435761) % 2000) as f32 / 1000.0 - 1.0)
        .collect()
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// Relative L2 distance between the gradients of (a, b) for N = 1 and twice those of the
/// first copy for N = 2.
fn batch_error(shape: [usize; 4], f: impl Fn(Tensor<4>, Tensor<4>) -> Tensor<4>) -> (f64, f64) {
    let device = Device::flex().autodiff();
    let n = shape.iter().product::<usize>();
    let (a, b) = (values(n, 1), values(n, 2));
    let twice = |v: &Vec<f32>| [v.clone(), v.clone()].concat();
    let one = |v: &Vec<f32>| Tensor::<4>::from_data(TensorData::new(v.clone(), shape), &device);
    let [_, c, h, w] = shape;
    let two =
        |v: &Vec<f32>| Tensor::<4>::from_data(TensorData::new(twice(v), [2, c, h, w]), &device);
    let (a1, b1) = (one(&a).require_grad(), one(&b).require_grad());
    let (a2, b2) = (two(&a).require_grad(), two(&b).require_grad());
    let y1 = f(a1.clone(), b1.clone());
    let weights = values(y1.dims().iter().product(), 3);
    let [_, yc, yh, yw] = y1.dims();
    let c1 = Tensor::<4>::from_data(TensorData::new(weights.clone(), [1, yc, yh, yw]), &device);
    let c2 = Tensor::<4>::from_data(TensorData::new(twice(&weights), [2, yc, yh, yw]), &device);
    let g1 = (y1 * c1).sum().backward();
    let g2 = ((f(a2.clone(), b2.clone()) * c2).sum() * 0.5).backward();
    let err = |x1: &Tensor<4>, x2: &Tensor<4>, g1, g2| -> f64 {
        let single = to_vec(x1.grad(g1).unwrap());
        let double = to_vec(x2.grad(g2).unwrap());
        let (first, second) = double.split_at(single.len());
        let diff: f64 = single
            .iter()
            .zip(first.iter().zip(second))
            .map(|(s, (p, q))| f64::from(s - (p + q)).powi(2) + f64::from(p - q).powi(2))
            .sum();
        let norm: f64 = single.iter().map(|s| f64::from(*s).powi(2)).sum();
        (diff / norm.max(1e-30)).sqrt()
    };
    (err(&a1, &a2, &g1, &g2), err(&b1, &b2, &g1, &g2))
}

#[test]
fn every_block_handles_batches_in_its_backward() {
    let device = Device::flex().autodiff();
    let conv = ConvSpec::new(4, 6, 3).with_stride(2).init(&device);
    let deconv = ConvTransposeSpec {
        in_channels: 4,
        out_channels: 3,
        kernel: 4,
        stride: 2,
        padding: 1,
        output_padding: 0,
        bias: true,
    }
    .init(&device);
    let squeezed = SqueezedConcatenation::new(16, &device);
    let cases: Vec<(&str, [usize; 4], Block)> = vec![
        (
            "conv2d",
            [1, 4, 8, 12],
            Box::new(|a, b| conv.forward(a + b)),
        ),
        (
            "conv_transpose2d",
            [1, 4, 8, 12],
            Box::new(|a, b| deconv.forward(a * b)),
        ),
        (
            "upsample2",
            [1, 3, 8, 12],
            Box::new(|a, b| upsample2(a * b)),
        ),
        (
            "correlation",
            [1, 4, 8, 12],
            Box::new(|a, b| correlation_volume(a, b, 4)),
        ),
        (
            "warp",
            [1, 1, 8, 12],
            Box::new(|a, b| warp_right_to_left(a, b.abs() * 3.0)),
        ),
        (
            "squeezed concatenation",
            [1, 8, 8, 12],
            Box::new(|a, b| squeezed.forward(a, b, 4)),
        ),
    ];
    let mut errors = Vec::new();
    for (name, shape, f) in cases {
        errors.push((name, batch_error(shape, f)));
    }
    assert!(
        errors.iter().all(|(_, (a, b))| *a < 1e-4 && *b < 1e-4),
        "{errors:?}"
    );
}
