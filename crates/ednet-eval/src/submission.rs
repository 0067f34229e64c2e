//! KITTI benchmark submissions: test-set predictions at their exact sizes, KITTI 16-bit
//! PNG, in the devkit's layout (2015: `disp_0/NNNNNN_10.png`; 2012: flat `NNNNNN_10.png`).

use std::path::{Path, PathBuf};

use crate::inference::predict_pair;
use burn::tensor::Device;
use ednet_data::dataset::Split;
use ednet_data::disparity::write_kitti_disparity;
use ednet_data::image_io::read_rgb;
use ednet_data::sample::StereoSample;
use ednet_model::EdNet;

use crate::devkit::Benchmark;
use crate::evaluate::EvalError;
use crate::predictions::for_kitti_png;

/// The benchmarks with a submission layout here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SubmissionKind {
    /// KITTI 2015 (`disp_0/NNNNNN_10.png`).
    Kitti2015,
    /// KITTI 2012 (flat `NNNNNN_10.png`).
    Kitti2012,
}

impl SubmissionKind {
    /// Both kinds.
    pub const ALL: [SubmissionKind; 2] = [SubmissionKind::Kitti2015, SubmissionKind::Kitti2012];

    /// The name on command lines (the benchmark's).
    pub fn name(self) -> &'static str {
        self.benchmark().name()
    }

    /// The benchmark submitted to.
    pub fn benchmark(self) -> Benchmark {
        match self {
            SubmissionKind::Kitti2015 => Benchmark::Kitti2015,
            SubmissionKind::Kitti2012 => Benchmark::Kitti2012,
        }
    }
}

ednet_cli::value_enum!(SubmissionKind);

/// The test images of a submission, from the KITTI tree under `root` (`testing/`).
pub fn submission_samples(
    kind: SubmissionKind,
    root: &Path,
) -> Result<Vec<StereoSample>, EvalError> {
    Ok(kind
        .benchmark()
        .dataset(root.to_path_buf(), None)
        .index(Split::Test)?)
}

/// Where the prediction for the test image named `name` (`NNNNNN_10`) goes under `out`
/// (KITTI 2015: `disp_0/`; KITTI 2012: flat).
pub fn submission_file(out: &Path, benchmark: Benchmark, name: &str) -> PathBuf {
    let file = format!("{name}.png");
    match benchmark {
        Benchmark::Kitti2015 => out.join("disp_0").join(file),
        _ => out.join(file),
    }
}

/// Predicts every sample and writes the submission under `out`; returns the files written.
/// Zero predictions are lifted to 1/256 so that the devkit counts every pixel as predicted.
pub fn write_submission(
    model: &EdNet,
    samples: &[StereoSample],
    benchmark: Benchmark,
    out: &Path,
    device: &Device,
    mut on_image: impl FnMut(&Path),
) -> Result<Vec<PathBuf>, EvalError> {
    if !benchmark.is_kitti() {
        return Err(EvalError::Empty(format!(
            "no submission layout for {}: --submit takes kitti2015 or kitti2012",
            benchmark.name()
        )));
    }
    if samples.is_empty() {
        return Err(EvalError::Empty("the test split has no samples".into()));
    }
    let mut written = Vec::with_capacity(samples.len());
    for sample in samples {
        let (left, right) = (read_rgb(&sample.left)?, read_rgb(&sample.right)?);
        let prediction =
            predict_pair(model, &left, &right, device).map_err(|source| EvalError::Inference {
                name: sample.name.clone(),
                source,
            })?;
        let path = submission_file(out, benchmark, &sample.name);
        write_kitti_disparity(&path, &for_kitti_png(&prediction))?;
        on_image(&path);
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_follow_the_devkit() {
        let out = Path::new("/sub");
        assert_eq!(
            submission_file(out, Benchmark::Kitti2015, "000007_10"),
            Path::new("/sub/disp_0/000007_10.png")
        );
        assert_eq!(
            submission_file(out, Benchmark::Kitti2012, "000194_10"),
            Path::new("/sub/000194_10.png")
        );
        assert!("kitti2016".parse::<Benchmark>().is_err());
    }

    #[test]
    fn the_samples_of_a_submission_are_the_test_images_of_its_tree() {
        use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};
        let tmp = tempfile::tempdir().unwrap();
        for (layout, kind) in [
            (SynthLayout::Kitti2015, SubmissionKind::Kitti2015),
            (SynthLayout::Kitti2012, SubmissionKind::Kitti2012),
        ] {
            let root = tmp.path().join(kind.name());
            let request = SynthRequest {
                layout,
                out: root.clone(),
                pairs: 3,
                height: 24,
                width: 40,
                seed: 1,
            };
            let tree = write_tree(&request).unwrap();
            let samples = submission_samples(kind, &root).unwrap();
            assert_eq!(samples.len(), tree.test_pairs, "{}", kind.name());
            assert!(
                samples
                    .iter()
                    .all(|s| s.left.starts_with(root.join("testing")))
            );
        }
        let err = submission_samples(SubmissionKind::Kitti2015, &tmp.path().join("none"));
        assert!(err.unwrap_err().to_string().contains("none"));
    }
}
