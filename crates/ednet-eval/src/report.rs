//! The result of an evaluation: pooled metrics, per-image rows, timing and memory; as a
//! table, as JSON (`epe`, `bad1`, `bad3`, `d1_all`, `images`, `pixels`, `per_image`, ...)
//! and as CSV.

use std::fmt::Write;

use crate::devkit::BenchmarkReport;
use crate::metrics::Metrics;

/// One evaluated image.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageResult {
    /// The sample's name (or the file's relative path without extension).
    pub name: String,
    /// Its metrics.
    pub metrics: Metrics,
    /// Inference time in milliseconds (evaluations of a network only).
    pub time_ms: Option<f64>,
}

/// An evaluation over a split or a folder of predictions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalReport {
    /// Pooled metrics: errors and counts summed over the images, then divided.
    pub pooled: Metrics,
    /// Per image, in evaluation order.
    pub per_image: Vec<ImageResult>,
    /// Ground-truth files without a prediction (`--allow-missing`).
    pub missing: Vec<String>,
    /// Peak resident memory of the process in MB.
    pub peak_rss_mb: Option<f64>,
    /// The benchmark's official values (KITTI), when the dataset has a protocol; its keys
    /// are added to the JSON (overriding `epe` and `d1_all` with the devkit's values).
    pub benchmark: Option<BenchmarkReport>,
}

fn json_metric(v: Option<f64>) -> serde_json::Value {
    v.map_or(serde_json::Value::Null, serde_json::Value::from)
}

/// Adds (or replaces) `values` in the JSON object `object`.
fn merge(object: &mut serde_json::Value, values: serde_json::Map<String, serde_json::Value>) {
    if let Some(object) = object.as_object_mut() {
        object.extend(values);
    }
}

fn csv_metric(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.6}"))
}

impl EvalReport {
    /// Mean inference time per image, when timed.
    pub fn mean_time_ms(&self) -> Option<f64> {
        let times: Vec<f64> = self.per_image.iter().filter_map(|r| r.time_ms).collect();
        (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64)
    }

    /// The JSON object of `--json`.
    pub fn to_json(&self) -> serde_json::Value {
        let m = &self.pooled;
        let per_image: Vec<serde_json::Value> = self
            .per_image
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut row = serde_json::json!({
                    "name": r.name,
                    "epe": json_metric(r.metrics.epe),
                    "bad1": json_metric(r.metrics.bad1),
                    "bad3": json_metric(r.metrics.bad3),
                    "d1_all": json_metric(r.metrics.d1_all),
                    "pixels": r.metrics.pixels,
                    "time_ms": r.time_ms,
                });
                if let Some(b) = self.benchmark.as_ref().filter(|b| i < b.images.len()) {
                    merge(&mut row, b.image_values(i));
                }
                row
            })
            .collect();
        let mut json = serde_json::json!({
            "epe": json_metric(m.epe),
            "bad1": json_metric(m.bad1),
            "bad2": json_metric(m.bad2),
            "bad3": json_metric(m.bad3),
            "bad4": json_metric(m.bad4),
            "bad5": json_metric(m.bad5),
            "d1_all": json_metric(m.d1_all),
            "images": self.per_image.len(),
            "pixels": m.pixels,
            "missing": self.missing.len(),
            "missing_names": self.missing,
            "mean_time_ms": self.mean_time_ms(),
            "peak_rss_mb": self.peak_rss_mb,
            "per_image": per_image,
        });
        if let Some(b) = &self.benchmark {
            json["benchmark"] = b.benchmark.name().into();
            merge(&mut json, b.values());
        }
        json
    }

    /// The per-image CSV: `name,epe,bad1,bad3,d1_all,pixels,time_ms`.
    pub fn to_csv(&self) -> String {
        let mut out = String::from("name,epe,bad1,bad3,d1_all,pixels,time_ms\n");
        for r in &self.per_image {
            let name = if r.name.contains([',', '"']) {
                format!("\"{}\"", r.name.replace('"', "\"\""))
            } else {
                r.name.clone()
            };
            let _ = writeln!(
                out,
                "{name},{},{},{},{},{},{}",
                csv_metric(r.metrics.epe),
                csv_metric(r.metrics.bad1),
                csv_metric(r.metrics.bad3),
                csv_metric(r.metrics.d1_all),
                r.metrics.pixels,
                r.time_ms.map_or(String::new(), |t| format!("{t:.1}"))
            );
        }
        out
    }

    /// A human-readable summary table.
    pub fn table(&self) -> String {
        let m = &self.pooled;
        let f = |v: Option<f64>, unit: &str| v.map_or("-".into(), |v| format!("{v:.3}{unit}"));
        let mut out = String::new();
        let _ = writeln!(out, "| metric | value |\n| --- | --- |");
        let _ = writeln!(out, "| EPE (px) | {} |", f(m.epe, ""));
        let _ = writeln!(out, "| >1px | {} |", f(m.bad1, " %"));
        let _ = writeln!(out, "| >3px | {} |", f(m.bad3, " %"));
        let _ = writeln!(out, "| D1-all | {} |", f(m.d1_all, " %"));
        if let Some(b) = &self.benchmark {
            out.push_str(&b.table_rows());
        }
        let _ = writeln!(out, "| images | {} |", self.per_image.len());
        let _ = writeln!(out, "| valid pixels | {} |", m.pixels);
        if !self.missing.is_empty() {
            let _ = writeln!(out, "| missing predictions | {} |", self.missing.len());
        }
        if let Some(t) = self.mean_time_ms() {
            let _ = writeln!(out, "| mean inference time | {t:.0} ms |");
        }
        if let Some(r) = self.peak_rss_mb {
            let _ = writeln!(out, "| peak memory (RSS) | {r:.0} MB |");
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics(epe: f64, pixels: u64) -> Metrics {
        Metrics {
            epe: Some(epe),
            bad1: Some(50.0),
            bad3: Some(25.0),
            d1_all: Some(20.0),
            pixels,
            ..Metrics::default()
        }
    }

    #[test]
    fn json_and_csv_carry_every_image() {
        let report = EvalReport {
            pooled: metrics(1.5, 30),
            per_image: vec![
                ImageResult {
                    name: "a".into(),
                    metrics: metrics(1.0, 10),
                    time_ms: Some(10.0),
                },
                ImageResult {
                    name: "b,c".into(),
                    metrics: metrics(2.0, 20),
                    time_ms: Some(30.0),
                },
            ],
            missing: vec!["d".into()],
            peak_rss_mb: Some(100.0),
            benchmark: None,
        };
        let j = report.to_json();
        assert_eq!(j["epe"], 1.5);
        assert_eq!(j["images"], 2);
        assert_eq!(j["pixels"], 30);
        assert_eq!(j["missing"], 1);
        assert_eq!(j["mean_time_ms"], 20.0);
        assert_eq!(j["per_image"][1]["name"], "b,c");
        assert_eq!(j["per_image"][1]["pixels"], 20);
        assert!(j["bad2"].is_null());
        let csv = report.to_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "name,epe,bad1,bad3,d1_all,pixels,time_ms");
        assert_eq!(lines[1], "a,1.000000,50.000000,25.000000,20.000000,10,10.0");
        assert!(lines[2].starts_with("\"b,c\",2.000000"));
        assert!(report.table().contains("| missing predictions | 1 |"));
    }
}
