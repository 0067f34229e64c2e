//! Inference on stereo pairs of any size: normalise, pad to a multiple of 64 (zeros at the
//! top and on the right), predict, and crop back to the input's size.

use burn::tensor::{Device, Tensor, TensorData};
use ednet_data::disparity::DisparityMap;
use ednet_data::image_io::RgbImage;
use ednet_data::transforms::{Padding, normalize_imagenet, pad_planar, unpad_planar};

use ednet_model::EdNet;

/// The spatial multiple EDNet's encoder needs.
pub const SIZE_MULTIPLE: usize = 64;

/// Why a pair cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum InferenceError {
    /// Left and right views differ in size.
    #[error(
        "left view is {left:?} (w x h) but right view is {right:?}: a stereo pair must have one size"
    )]
    SizeMismatch {
        /// Left size.
        left: (usize, usize),
        /// Right size.
        right: (usize, usize),
    },
    /// An empty image.
    #[error("empty image ({0} x {1})")]
    Empty(usize, usize),
}

/// ImageNet-normalised, padded `[1, 3, H', W']` tensor of a view, and the padding used.
pub fn prepare_view(image: &RgbImage, device: &Device) -> (Tensor<4>, Padding) {
    let (h, w) = (image.height, image.width);
    let pad = Padding::to_multiple(h, w, SIZE_MULTIPLE);
    let padded = pad_planar(&normalize_imagenet(image), 3, h, w, pad);
    let shape = [1, 3, h + pad.top, w + pad.right];
    (
        Tensor::from_data(TensorData::new(padded, shape), device),
        pad,
    )
}

/// Crops a padded `[1, 1, H', W']` prediction back to the unpadded size.
pub fn crop_prediction(prediction: Tensor<4>, pad: Padding) -> DisparityMap {
    let [_, _, ph, pw] = prediction.dims();
    let values = prediction
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("a float prediction");
    DisparityMap {
        width: pw - pad.right,
        height: ph - pad.top,
        data: unpad_planar(&values, 1, ph, pw, pad),
    }
}

/// The full-resolution eval-mode disparity of the left view, at the input's exact size.
pub fn predict_pair(
    model: &EdNet,
    left: &RgbImage,
    right: &RgbImage,
    device: &Device,
) -> Result<DisparityMap, InferenceError> {
    if (left.width, left.height) != (right.width, right.height) {
        return Err(InferenceError::SizeMismatch {
            left: (left.width, left.height),
            right: (right.width, right.height),
        });
    }
    if left.width == 0 || left.height == 0 {
        return Err(InferenceError::Empty(left.width, left.height));
    }
    let (l, pad) = prepare_view(left, device);
    let (r, _) = prepare_view(right, device);
    // On a worker of the CPU pool, so that its parallel kernels share work directly.
    let prediction = ednet_backend::cpu::on_worker(|| model.forward(l, r));
    Ok(crop_prediction(prediction, pad))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ednet_model::EdNetConfig;

    /// A `width x height` test image of arbitrary but fixed colours.
    pub(crate) fn image(width: usize, height: usize, seed: u8) -> RgbImage {
        RgbImage {
            width,
            height,
            data: (0..width * height * 3)
                .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
                .collect(),
        }
    }

    #[test]
    fn output_has_the_input_size_with_and_without_padding() {
        let device = Device::flex();
        let model = EdNet::new(&EdNetConfig::default(), &device);
        for (w, h) in [(128, 64), (100, 50)] {
            let map = predict_pair(&model, &image(w, h, 1), &image(w, h, 2), &device).unwrap();
            assert_eq!((map.width, map.height, map.data.len()), (w, h, w * h));
        }
        // With zero padding the prediction is the network's output itself.
        let (l, pad) = prepare_view(&image(128, 64, 1), &device);
        let (r, _) = prepare_view(&image(128, 64, 2), &device);
        assert_eq!(pad, Padding { top: 0, right: 0 });
        let direct = model
            .forward(l, r)
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        let map = predict_pair(&model, &image(128, 64, 1), &image(128, 64, 2), &device).unwrap();
        assert_eq!(map.data, direct);
    }

    #[test]
    fn a_pair_of_two_sizes_is_refused() {
        let device = Device::flex();
        let model = EdNet::new(&EdNetConfig::default(), &device);
        let err = predict_pair(&model, &image(64, 64, 0), &image(32, 64, 0), &device).unwrap_err();
        assert!(err.to_string().contains("one size"));
    }
}
