//! The benchmarks' official evaluation protocols: KITTI's as their devkits compute them,
//! Middlebury 2014's and ETH3D's as the modern stereo repositories (RAFT-Stereo, IGEV,
//! OpenStereo) report them.
//!
//! - Every ground-truth pixel > 0 counts (no `max_disp` cap).
//! - A prediction may have holes (a KITTI PNG value of 0; a negative or non-finite PFM
//!   value). They are filled as the devkits' `interpolateBackground` does
//!   ([`fill_holes`]) before errors are counted, and `density` reports the percentage of
//!   ground-truth pixels whose prediction was valid.
//! - KITTI 2015: D1 outliers (error > 3 px and > 5 % of the ground truth) split into
//!   background (`obj_map == 0`) and foreground (`obj_map > 0`), and EPE, **pooled over the
//!   pixels** of all images, for `disp_occ_0` (all) and `disp_noc_0` (noc).
//! - KITTI 2012: outliers at 2, 3, 4, 5 px and the mean error, computed **per image and then
//!   averaged over images**, for `disp_occ` (all) and `disp_noc` (noc).
//! - Middlebury 2014 (bad 2.0) and ETH3D two-view (bad 1.0): the percentage of pixels with
//!   an error above the threshold and the EPE, per image then averaged over images, on the
//!   non-occluded pixels (`mask0nocc == 255`) and on all pixels with finite ground truth.
//!   Predictions are taken as they are (no hole filling: a non-finite value is an infinite
//!   error).

use std::fmt::Write;
use std::path::PathBuf;

use ednet_data::dataset::{DatasetSpec, KittiGroundTruth, MiddleburyResolution};
use serde_json::{Map, Value, json};

use crate::metrics::{ErrorCounts, SizeMismatch};

/// The benchmarks with an official protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Benchmark {
    /// KITTI 2015 (`data_scene_flow`).
    Kitti2015,
    /// KITTI 2012 (`data_stereo_flow`).
    Kitti2012,
    /// Middlebury 2014 (MiddEval3), at the chosen resolution.
    Middlebury,
    /// ETH3D two-view.
    Eth3d,
}

ednet_cli::value_enum!(Benchmark);

impl Benchmark {
    /// Every benchmark.
    pub const ALL: [Benchmark; 4] = [
        Benchmark::Kitti2015,
        Benchmark::Kitti2012,
        Benchmark::Middlebury,
        Benchmark::Eth3d,
    ];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Benchmark::Kitti2015 => "kitti2015",
            Benchmark::Kitti2012 => "kitti2012",
            Benchmark::Middlebury => "middlebury",
            Benchmark::Eth3d => "eth3d",
        }
    }

    /// The benchmark's dataset under `root`: KITTI with its `disp_occ*` ground truth (the
    /// devkits' "all"), Middlebury at `resolution` (else the one present, else H).
    pub fn dataset(self, root: PathBuf, resolution: Option<MiddleburyResolution>) -> DatasetSpec {
        let ground_truth = KittiGroundTruth::Occ;
        match self {
            Benchmark::Kitti2015 => DatasetSpec::Kitti2015 { root, ground_truth },
            Benchmark::Kitti2012 => DatasetSpec::Kitti2012 { root, ground_truth },
            Benchmark::Middlebury => DatasetSpec::Middlebury { root, resolution },
            Benchmark::Eth3d => DatasetSpec::Eth3d { root },
        }
    }

    /// Whether this is a KITTI benchmark (with a devkit and a submission layout).
    pub fn is_kitti(self) -> bool {
        matches!(self, Benchmark::Kitti2015 | Benchmark::Kitti2012)
    }

    /// Whether holes in predictions are filled before counting (the KITTI devkits do).
    pub fn fills_holes(self) -> bool {
        self.is_kitti()
    }

    /// The "bad N" threshold of Middlebury (2.0 px) and ETH3D (1.0 px).
    fn bad_threshold(self) -> Option<usize> {
        match self {
            Benchmark::Middlebury => Some(2),
            Benchmark::Eth3d => Some(1),
            _ => None,
        }
    }
}

impl std::str::FromStr for Benchmark {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Benchmark::ALL
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown benchmark {s:?}: expected one of {}",
                    Benchmark::ALL.map(Benchmark::name).join(", ")
                )
            })
    }
}

/// The protocol of a configured dataset: KITTI 2015 and 2012, Middlebury and ETH3D have
/// one; Scene Flow, file lists and the mixed KITTI set (two protocols) have none.
pub fn benchmark_of(dataset: &DatasetSpec) -> Option<Benchmark> {
    match dataset {
        DatasetSpec::Kitti2015 { .. } => Some(Benchmark::Kitti2015),
        DatasetSpec::Kitti2012 { .. } => Some(Benchmark::Kitti2012),
        DatasetSpec::Middlebury { .. } => Some(Benchmark::Middlebury),
        DatasetSpec::Eth3d { .. } => Some(Benchmark::Eth3d),
        _ => None,
    }
}

/// Where a prediction was read from, which decides what a hole is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PredictionSource {
    /// A KITTI 16-bit PNG: 0 is a hole.
    KittiPng,
    /// A PFM: negative and non-finite values are holes.
    Pfm,
}

/// Marks the holes of a prediction read from `source` as NaN, the one hole marker that
/// [`fill_holes`] and [`RegionCounts::of_image`] know.
pub fn mark_holes(values: &mut [f32], source: PredictionSource) {
    for v in values {
        let hole = match source {
            PredictionSource::KittiPng => *v == 0.0,
            PredictionSource::Pfm => !v.is_finite() || *v < 0.0,
        };
        if hole {
            *v = f32::NAN;
        }
    }
}

/// The value the devkits leave where nothing could be filled: their invalid marker, -1.
pub const UNFILLED: f32 = -1.0;

/// Fills the holes (NaN) of a `width x height` row-major prediction as the KITTI devkits'
/// `interpolateBackground`: in each row, a run of holes with a valid pixel on both sides
/// takes the smaller of the two; then each row is extrapolated left of its first and right of
/// its last valid pixel; then each column up from its first and down from its last valid
/// pixel. What is left (rows without a valid pixel between valid rows, or an image without
/// any) becomes the devkits' invalid value [`UNFILLED`], whose error is `gt + 1`.
pub fn fill_holes(values: &mut [f32], width: usize, height: usize) {
    assert_eq!(values.len(), width * height, "a width x height map");
    let valid = |v: f32| !v.is_nan();
    for row in values.chunks_exact_mut(width) {
        let mut run_start = None;
        for u in 0..width {
            if !valid(row[u]) {
                run_start.get_or_insert(u);
                continue;
            }
            if let Some(start) = run_start.take()
                && start > 0
            {
                let fill = row[start - 1].min(row[u]);
                row[start..u].fill(fill);
            }
        }
        if let Some(first) = row.iter().position(|&v| valid(v)) {
            let value = row[first];
            row[..first].fill(value);
        }
        if let Some(last) = row.iter().rposition(|&v| valid(v)) {
            let value = row[last];
            row[last + 1..].fill(value);
        }
    }
    for u in 0..width {
        let at = |v: usize| v * width + u;
        if let Some(first) = (0..height).find(|&v| valid(values[at(v)])) {
            let value = values[at(first)];
            (0..first).for_each(|v| values[at(v)] = value);
        }
        if let Some(last) = (0..height).rev().find(|&v| valid(values[at(v)])) {
            let value = values[at(last)];
            (last + 1..height).for_each(|v| values[at(v)] = value);
        }
    }
    for v in values.iter_mut().filter(|v| v.is_nan()) {
        *v = UNFILLED;
    }
}

/// One image's counts against one ground-truth map (all or noc).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RegionCounts {
    /// Pixels with `obj_map == 0` (every pixel when there is no object map).
    pub background: ErrorCounts,
    /// Pixels with `obj_map > 0`.
    pub foreground: ErrorCounts,
    /// Ground-truth pixels whose prediction was valid before filling.
    pub valid_predictions: u64,
    /// Whether an object map split the pixels.
    pub has_objects: bool,
}

impl RegionCounts {
    /// The counts of `prediction` (NaN = hole, filled here when `fill`, else an infinite
    /// error) against `ground_truth` (valid where finite and > 0), split by `foreground` when
    /// given. All are `width x height`.
    pub fn of_image(
        prediction: &[f32],
        ground_truth: &[f32],
        foreground: Option<&[bool]>,
        width: usize,
        fill: bool,
    ) -> Result<Self, SizeMismatch> {
        let mismatch = |n: usize| SizeMismatch {
            prediction: n,
            ground_truth: ground_truth.len(),
        };
        if prediction.len() != ground_truth.len() || width == 0 {
            return Err(mismatch(prediction.len()));
        }
        if let Some(f) = foreground
            && f.len() != ground_truth.len()
        {
            return Err(mismatch(f.len()));
        }
        let mut filled = prediction.to_vec();
        if fill {
            fill_holes(&mut filled, width, prediction.len() / width);
        }
        let mut counts = RegionCounts {
            has_objects: foreground.is_some(),
            ..RegionCounts::default()
        };
        for (i, &gt) in ground_truth.iter().enumerate() {
            if !(gt.is_finite() && gt > 0.0) {
                continue;
            }
            if !prediction[i].is_nan() {
                counts.valid_predictions += 1;
            }
            let region = match foreground {
                Some(f) if f[i] => &mut counts.foreground,
                _ => &mut counts.background,
            };
            region.add_pixel(filled[i], gt);
        }
        Ok(counts)
    }

    /// Background and foreground together.
    pub fn all(&self) -> ErrorCounts {
        let mut all = self.background;
        all.add(&self.foreground);
        all
    }

    fn add(&mut self, other: &RegionCounts) {
        self.background.add(&other.background);
        self.foreground.add(&other.foreground);
        self.valid_predictions += other.valid_predictions;
        self.has_objects &= other.has_objects;
    }

    /// Percent of ground-truth pixels with a valid prediction.
    pub fn density(&self) -> Option<f64> {
        let pixels = self.all().pixels;
        (pixels > 0).then(|| 100.0 * self.valid_predictions as f64 / pixels as f64)
    }
}

/// One image under a benchmark's protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchmarkImage {
    /// The sample's name (`000012_10`).
    pub name: String,
    /// Against the "all" ground truth (`disp_occ*`).
    pub all: RegionCounts,
    /// Against the non-occluded ground truth (`disp_noc*`), when there is one.
    pub noc: Option<RegionCounts>,
}

fn percent(count: u64, pixels: u64) -> Option<f64> {
    (pixels > 0).then(|| 100.0 * count as f64 / pixels as f64)
}

fn mean(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let values: Vec<f64> = values.flatten().collect();
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// KITTI 2015's values of pooled counts: `d1_bg`, `d1_fg`, `d1_all`, `epe`, `density`.
fn kitti2015_values(c: &RegionCounts) -> Map<String, Value> {
    let all = c.all();
    let split = |counts: &ErrorCounts| {
        c.has_objects
            .then(|| percent(counts.d1_outliers, counts.pixels))
            .flatten()
    };
    let mut m = Map::new();
    m.insert("d1_bg".into(), json!(split(&c.background)));
    m.insert("d1_fg".into(), json!(split(&c.foreground)));
    m.insert("d1_all".into(), json!(percent(all.d1_outliers, all.pixels)));
    m.insert(
        "epe".into(),
        json!((all.pixels > 0).then(|| all.error_sum / all.pixels as f64)),
    );
    m.insert("density".into(), json!(c.density()));
    m
}

/// KITTI 2012's per-image values: outliers at 2..5 px and the mean error.
fn kitti2012_values(c: &RegionCounts) -> ([Option<f64>; 4], Option<f64>) {
    let all = c.all();
    let outliers = [1, 2, 3, 4].map(|i| percent(all.over[i], all.pixels));
    let avg = (all.pixels > 0).then(|| all.error_sum / all.pixels as f64);
    (outliers, avg)
}

/// A split evaluated under a benchmark's protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchmarkReport {
    /// The protocol.
    pub benchmark: Benchmark,
    /// Every image, in evaluation order.
    pub images: Vec<BenchmarkImage>,
}

impl BenchmarkReport {
    /// An empty report.
    pub fn new(benchmark: Benchmark) -> Self {
        BenchmarkReport {
            benchmark,
            images: Vec::new(),
        }
    }

    fn pooled(&self, noc: bool) -> Option<RegionCounts> {
        let mut regions = self
            .images
            .iter()
            .map(|i| if noc { i.noc } else { Some(i.all) });
        let mut total = regions.next()??;
        for r in regions {
            total.add(&r?);
        }
        Some(total)
    }

    /// The benchmark's values as JSON keys: KITTI 2015 `d1_bg`, `d1_fg`, `d1_all`, `epe`,
    /// `density` (all) and the same under `noc`; KITTI 2012 `out_noc_2..5`, `out_all_2..5`,
    /// `avg_noc`, `avg_all`, `density`. Percentages in percent; `null` where undefined
    /// (no object map, no noc ground truth, no valid pixel).
    pub fn values(&self) -> Map<String, Value> {
        match self.benchmark {
            Benchmark::Kitti2015 => {
                let mut m = self
                    .pooled(false)
                    .map(|c| kitti2015_values(&c))
                    .unwrap_or_default();
                m.insert(
                    "noc".into(),
                    self.pooled(true)
                        .map_or(Value::Null, |c| Value::Object(kitti2015_values(&c))),
                );
                m
            }
            Benchmark::Kitti2012 => {
                let mut m = Map::new();
                for (region, pick) in [("noc", true), ("all", false)] {
                    let per_image: Vec<([Option<f64>; 4], Option<f64>)> = self
                        .images
                        .iter()
                        .filter_map(|i| if pick { i.noc } else { Some(i.all) })
                        .map(|c| kitti2012_values(&c))
                        .collect();
                    for (k, tau) in [2, 3, 4, 5].into_iter().enumerate() {
                        m.insert(
                            format!("out_{region}_{tau}"),
                            json!(mean(per_image.iter().map(|(o, _)| o[k]))),
                        );
                    }
                    m.insert(
                        format!("avg_{region}"),
                        json!(mean(per_image.iter().map(|(_, a)| *a))),
                    );
                }
                let density = mean(self.images.iter().map(|i| i.all.density()));
                m.insert("density".into(), json!(density));
                m
            }
            Benchmark::Middlebury | Benchmark::Eth3d => {
                let tau = self.benchmark.bad_threshold().expect("a bad-N benchmark");
                let mut m = Map::new();
                for (region, pick) in [("noc", true), ("all", false)] {
                    let counts: Vec<ErrorCounts> = self
                        .images
                        .iter()
                        .filter_map(|i| if pick { i.noc } else { Some(i.all) })
                        .map(|c| c.all())
                        .collect();
                    let bad = mean(counts.iter().map(|c| percent(c.over[tau - 1], c.pixels)));
                    let epe = mean(
                        counts
                            .iter()
                            .map(|c| (c.pixels > 0).then(|| c.error_sum / c.pixels as f64)),
                    );
                    m.insert(format!("bad{tau}_{region}"), json!(bad));
                    m.insert(format!("epe_{region}"), json!(epe));
                }
                m
            }
        }
    }

    /// One image's values, as [`BenchmarkReport::values`] computes them for a split of one.
    pub fn image_values(&self, index: usize) -> Map<String, Value> {
        BenchmarkReport {
            benchmark: self.benchmark,
            images: vec![self.images[index].clone()],
        }
        .values()
    }

    /// Table rows (`| metric | value |`) of the benchmark's values.
    pub fn table_rows(&self) -> String {
        let values = self.values();
        let mut out = String::new();
        let mut row = |key: &str, value: &Value| {
            let text = value
                .as_f64()
                .map_or("-".to_string(), |v| format!("{v:.3}"));
            let _ = writeln!(out, "| {} {key} | {text} |", self.benchmark.name());
        };
        for (key, value) in &values {
            match value {
                Value::Object(inner) => {
                    for (k, v) in inner {
                        row(&format!("{key} {k}"), v);
                    }
                }
                Value::Null if key == "noc" => {}
                v => row(key, v),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f32 = f32::NAN;

    #[test]
    fn holes_between_valid_pixels_take_the_smaller_neighbour_then_rows_extrapolate() {
        let mut row = vec![H, 4.0, H, H, 9.0, H, 2.0, H];
        fill_holes(&mut row, 8, 1);
        assert_eq!(row, vec![4.0, 4.0, 4.0, 4.0, 9.0, 2.0, 2.0, 2.0]);
    }

    #[test]
    fn empty_rows_are_filled_from_the_columns_after_the_rows() {
        // 3 x 3: the middle row has no valid pixel; the top row's hole is interior.
        let mut map = vec![5.0, H, 7.0, H, H, H, 1.0, 2.0, H];
        fill_holes(&mut map, 3, 3);
        // Row pass: top [5, 5, 7]; bottom [1, 2, 2] (extrapolated right). The column pass
        // fills only above a column's first and below its last valid pixel, so the empty
        // middle row, between two valid rows, is left invalid as in the devkit (-1).
        assert_eq!(&map[0..3], &[5.0, 5.0, 7.0]);
        assert_eq!(&map[6..9], &[1.0, 2.0, 2.0]);
        assert_eq!(&map[3..6], &[UNFILLED, UNFILLED, UNFILLED]);
    }

    #[test]
    fn an_empty_row_between_empty_rows_is_filled_from_the_column() {
        // 2 x 3: only the bottom row has values; the column pass fills upwards.
        let mut map = vec![H, H, H, H, 3.0, H];
        fill_holes(&mut map, 3, 2);
        assert_eq!(map, vec![3.0, 3.0, 3.0, 3.0, 3.0, 3.0]);
    }

    #[test]
    fn png_zeros_and_pfm_negatives_are_holes() {
        let mut png = vec![0.0, 1.0 / 256.0, 3.0];
        mark_holes(&mut png, PredictionSource::KittiPng);
        assert!(png[0].is_nan() && png[1] == 1.0 / 256.0 && png[2] == 3.0);
        let mut pfm = vec![0.0, -1.0, f32::INFINITY, 2.0];
        mark_holes(&mut pfm, PredictionSource::Pfm);
        assert!(pfm[0] == 0.0 && pfm[1].is_nan() && pfm[2].is_nan() && pfm[3] == 2.0);
    }

    fn image(name: &str, pred: &[f32], gt: &[f32], fg: Option<&[bool]>) -> BenchmarkImage {
        let all = RegionCounts::of_image(pred, gt, fg, pred.len(), true).unwrap();
        BenchmarkImage {
            name: name.into(),
            all,
            noc: None,
        }
    }

    fn value(m: &Map<String, Value>, key: &str) -> f64 {
        m[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} = {}", m[key]))
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn kitti2015_pools_pixels_over_images_split_by_objects_without_a_cap() {
        // Image a: errors 0, 4 (an outlier: > 3 and > 0.5), 0, 6 (> 3 and > 5: outlier);
        // the last two are foreground.
        let a = image(
            "a",
            &[10.0, 14.0, 100.0, 106.0],
            &[10.0, 10.0, 100.0, 100.0],
            Some(&[false, false, true, true]),
        );
        // Image b: ground truth above 192 counts; errors 0, 20 (outlier), 0; background.
        let b = image(
            "b",
            &[200.0, 320.0, 250.0],
            &[200.0, 300.0, 250.0],
            Some(&[false; 3]),
        );
        let report = BenchmarkReport {
            benchmark: Benchmark::Kitti2015,
            images: vec![a, b],
        };
        let v = report.values();
        // Pooled: 3 outliers of 7 pixels (the mean of per-image values would be
        // (2/4 + 1/3) / 2 = 41.67 %).
        assert!(close(value(&v, "d1_all"), 300.0 / 7.0));
        assert!(close(value(&v, "d1_bg"), 200.0 / 5.0));
        assert!(close(value(&v, "d1_fg"), 50.0));
        assert!(close(value(&v, "epe"), 30.0 / 7.0));
        assert!(close(value(&v, "density"), 100.0));
        assert!(v["noc"].is_null(), "no noc ground truth given");
        assert!(close(value(&report.image_values(1), "d1_all"), 100.0 / 3.0));
        // Without object maps, D1-bg and D1-fg are undefined, D1-all is not.
        let no_objects = BenchmarkReport {
            benchmark: Benchmark::Kitti2015,
            images: vec![image("c", &[14.0], &[10.0], None)],
        };
        let v = no_objects.values();
        assert!(v["d1_bg"].is_null() && v["d1_fg"].is_null());
        assert!(close(value(&v, "d1_all"), 100.0));
    }

    #[test]
    fn kitti2012_averages_per_image_values_over_images() {
        // Image a: errors 0, 2.5, 3.5, 6 -> Out-2 75 %, Out-3 50 %, Out-4 25 %, Out-5 25 %,
        // Avg 3. Image b (ground truth 300, no cap): error 2.5 -> 100, 0, 0, 0 %, Avg 2.5.
        let mut a = image("a", &[10.0, 12.5, 13.5, 16.0], &[10.0; 4], None);
        a.noc = Some(
            RegionCounts::of_image(
                &[10.0, 12.5, 13.5, 16.0],
                &[10.0, 10.0, 0.0, 0.0],
                None,
                4,
                true,
            )
            .unwrap(),
        );
        let mut b = image("b", &[302.5], &[300.0], None);
        b.noc = Some(b.all);
        let report = BenchmarkReport {
            benchmark: Benchmark::Kitti2012,
            images: vec![a, b],
        };
        let v = report.values();
        // Means of per-image values (pooled Out-All-2 would be 4/5 = 80 %).
        assert!(close(value(&v, "out_all_2"), 87.5));
        assert!(close(value(&v, "out_all_3"), 25.0));
        assert!(close(value(&v, "out_all_4"), 12.5));
        assert!(close(value(&v, "out_all_5"), 12.5));
        assert!(close(value(&v, "avg_all"), 2.75));
        // Noc: image a has errors 0 and 2.5 there: Out-2 50 %, Avg 1.25; image b as before.
        assert!(close(value(&v, "out_noc_2"), 75.0));
        assert!(close(value(&v, "out_noc_3"), 0.0));
        assert!(close(value(&v, "avg_noc"), (1.25 + 2.5) / 2.0));
    }

    #[test]
    fn holes_are_filled_before_counting_and_reported_as_density() {
        // Holes at 0 (extrapolated from the 5 on its right) and 2 (between 5 and 7: the
        // smaller, 5): filled [5, 5, 5, 7], errors 0, 0, 0, 2; the hole at 4 has no ground
        // truth and does not count towards density.
        let gt = [5.0, 5.0, 5.0, 5.0, 0.0];
        let pred = [H, 5.0, H, 7.0, H];
        let counts = RegionCounts::of_image(&pred, &gt, None, 5, true).unwrap();
        let all = counts.all();
        assert_eq!(all.pixels, 4);
        assert!(close(all.error_sum, 2.0));
        assert_eq!(counts.valid_predictions, 2);
        assert!(close(counts.density().unwrap(), 50.0));
        // A hole counted as a prediction of 0 would have given errors 5 + 5.
        assert!(RegionCounts::of_image(&pred, &gt, Some(&[true]), 5, true).is_err());
    }

    #[test]
    fn middlebury_and_eth3d_average_bad_n_and_epe_over_images_without_filling() {
        // Image a: finite ground truth at 4 pixels (the fifth is unknown, inf), errors 0, 1.5,
        // 2.5, 4; noc = the first two. Image b: one pixel, error 0.5, non-occluded.
        let gt_a = [10.0, 20.0, 30.0, 40.0, f32::INFINITY];
        let pred_a = [10.0, 21.5, 27.5, 44.0, 3.0];
        let noc_a = [10.0, 20.0, H, H, H];
        let make = |benchmark| {
            let a = BenchmarkImage {
                name: "a".into(),
                all: RegionCounts::of_image(&pred_a, &gt_a, None, 5, false).unwrap(),
                noc: Some(RegionCounts::of_image(&pred_a, &noc_a, None, 5, false).unwrap()),
            };
            let b_counts = RegionCounts::of_image(&[5.5], &[5.0], None, 1, false).unwrap();
            let b = BenchmarkImage {
                name: "b".into(),
                all: b_counts,
                noc: Some(b_counts),
            };
            BenchmarkReport {
                benchmark,
                images: vec![a, b],
            }
            .values()
        };
        let m = make(Benchmark::Middlebury);
        // bad 2.0: a 2 of 4 = 50 %, b 0 % -> 25 %; pooled would be 2 of 5 = 40 %.
        assert!(close(value(&m, "bad2_all"), 25.0));
        assert!(close(value(&m, "epe_all"), (8.0 / 4.0 + 0.5) / 2.0));
        assert!(close(value(&m, "bad2_noc"), 0.0));
        assert!(close(value(&m, "epe_noc"), (0.75 + 0.5) / 2.0));
        let e = make(Benchmark::Eth3d);
        // bad 1.0: a 3 of 4 = 75 %, b 0 % -> 37.5 %; noc: a 1 of 2 = 50 % -> 25 %.
        assert!(close(value(&e, "bad1_all"), 37.5));
        assert!(close(value(&e, "bad1_noc"), 25.0));
        // A hole is an infinite error here, not filled.
        let hole = RegionCounts::of_image(&[H, 5.0], &[5.0, 5.0], None, 2, false).unwrap();
        assert_eq!(hole.all().error_sum, f64::INFINITY);
        assert!(close(hole.density().unwrap(), 50.0));
    }

    #[test]
    fn benchmark_names_parse_back() {
        for (b, name) in
            Benchmark::ALL
                .into_iter()
                .zip(["kitti2015", "kitti2012", "middlebury", "eth3d"])
        {
            assert_eq!(name.parse::<Benchmark>(), Ok(b));
        }
        assert!("kitti2016".parse::<Benchmark>().is_err());
    }
}
