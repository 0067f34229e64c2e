//! Embedding EDNet in a Rust program: load weights once, predict a stereo pair, and turn
//! the disparity into depths and a point cloud.
//!
//! ```sh
//! cargo run --release -p ednet-eval --example predict -- WEIGHTS LEFT RIGHT [FOCAL_PX BASELINE_M]
//! ```
//!
//! WEIGHTS is a checkpoint directory, a `.safetensors` or a PyTorch `.pth`. Without
//! arguments it runs an untrained EDNet-F on a test pair of the shipped tiny dataset with
//! Scene Flow's camera (focal length 1050 px, baseline 1 unit): its numbers show that the
//! pipeline runs, not what a trained network predicts.

use std::path::PathBuf;

use anyhow::{Context, Result};
use burn::tensor::Device;
use ednet_backend::device::BackendKind;
use ednet_data::image_io::read_rgb;
use ednet_eval::camera::{Calibration, LengthUnit};
use ednet_eval::predictor::Predictor;
use ednet_model::{EdNet, EdNetConfig};

fn main() -> Result<()> {
    // The CPU pool, as the binaries start it: one thread per core, subnormals flushed.
    ednet_backend::cpu::configure_cpu_threads(0)?;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let tiny_pair = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../datasets/tiny-sceneflow/FlyingThings3D/frames_cleanpass/TEST/A/0000");
    let (predictor, left, right) = match args.as_slice() {
        [weights, left, right, ..] => (
            Predictor::load(weights, BackendKind::Flex)?,
            PathBuf::from(left),
            PathBuf::from(right),
        ),
        [] => {
            eprintln!("no weights given: an untrained EDNet-F on the tiny dataset's test pair");
            let (config, device) = (EdNetConfig::default(), Device::flex());
            let model = EdNet::new(&config, &device);
            let predictor = Predictor::from_model(model, config, device);
            let pair = |side: &str| tiny_pair.join(side).join("0006.png");
            (predictor, pair("left"), pair("right"))
        }
        _ => anyhow::bail!("usage: predict [WEIGHTS LEFT RIGHT [FOCAL_PX BASELINE_M]]"),
    };
    let number = |i: usize, default: f64| -> Result<f64> {
        args.get(i).map_or(Ok(default), |text| {
            text.parse()
                .with_context(|| format!("argument {}: {text:?} is not a number", i + 1))
        })
    };
    let (focal, baseline) = (number(3, 1050.0)?, number(4, 1.0)?);

    let (left, right) = (read_rgb(&left)?, read_rgb(&right)?);
    let disparity = predictor.predict(&left, &right)?;
    let size = (disparity.width(), disparity.height());
    let calibration =
        Calibration::given(focal, baseline, LengthUnit::Metre, (None, None), None, size)?;
    let depth = disparity.depth(&calibration);
    let points = disparity.point_cloud(&left, &calibration, Default::default());

    let (x, y) = (size.0 / 2, size.1 / 2);
    println!(
        "{} x {} pair: disparity {:.2} px and depth {:.3} m at the centre pixel; {} points",
        size.0,
        size.1,
        disparity.get(y, x),
        depth.get(y, x),
        points.len()
    );
    Ok(())
}
