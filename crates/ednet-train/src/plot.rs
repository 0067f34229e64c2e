//! `curves.svg`: the training loss per step and the validation EPE per epoch, as two
//! panels of a plain SVG file (no plotting dependency).

use std::fmt::Write;

/// Width and height of one panel, in SVG units.
const PANEL: (f64, f64) = (480.0, 300.0);
/// Margins: left, right, top, bottom.
const MARGIN: (f64, f64, f64, f64) = (60.0, 20.0, 30.0, 40.0);
/// At most this many points are drawn per curve (means of equal runs of steps).
const MAX_POINTS: usize = 1000;

/// Averages consecutive runs of points so that at most `max` remain.
pub fn downsample(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max || max == 0 {
        return points.to_vec();
    }
    let run = points.len().div_ceil(max);
    points
        .chunks(run)
        .map(|c| {
            let n = c.len() as f64;
            (
                c.iter().map(|p| p.0).sum::<f64>() / n,
                c.iter().map(|p| p.1).sum::<f64>() / n,
            )
        })
        .collect()
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

/// One panel at horizontal offset `x0`.
fn panel(svg: &mut String, x0: f64, title: &str, x_label: &str, points: &[(f64, f64)]) {
    let (w, h) = PANEL;
    let (ml, mr, mt, mb) = MARGIN;
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    let (xmin, xmax) = range(points.iter().map(|p| p.0));
    let (ymin, ymax) = range(points.iter().map(|p| p.1));
    let sx = |x: f64| x0 + ml + (x - xmin) / (xmax - xmin) * pw;
    let sy = |y: f64| mt + ph - (y - ymin) / (ymax - ymin) * ph;
    let _ = writeln!(
        svg,
        r##"<rect x="{:.1}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>"##,
        x0 + ml
    );
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="20" font-size="14" text-anchor="middle">{title}</text>"#,
        x0 + w / 2.0
    );
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle">{x_label}</text>"#,
        x0 + ml + pw / 2.0,
        h - 8.0
    );
    for (value, anchor_y) in [(ymax, mt + 4.0), (ymin, mt + ph)] {
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{anchor_y:.1}" font-size="11" text-anchor="end">{}</text>"#,
            x0 + ml - 4.0,
            format_tick(value)
        );
    }
    for (value, anchor) in [(xmin, "start"), (xmax, "end")] {
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="{anchor}">{}</text>"#,
            sx(value),
            mt + ph + 14.0,
            format_tick(value)
        );
    }
    let path: Vec<String> = points
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
        .collect();
    match path.len() {
        0 => {}
        1 => {
            let _ = writeln!(
                svg,
                r##"<circle cx="{}" r="3" fill="#1f77b4"/>"##,
                path[0].replacen(',', "\" cy=\"", 1)
            );
        }
        _ => {
            let _ = writeln!(
                svg,
                r##"<polyline fill="none" stroke="#1f77b4" stroke-width="1.5" points="{}"/>"##,
                path.join(" ")
            );
        }
    }
}

fn format_tick(v: f64) -> String {
    if v.abs() >= 1000.0 || v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    }
}

/// The SVG document: training loss against step, validation EPE against epoch.
pub fn curves_svg(losses: &[(f64, f64)], epes: &[(f64, f64)]) -> String {
    let (w, h) = PANEL;
    let mut svg = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{h}" viewBox="0 0 {} {h}" font-family="sans-serif">"#,
        2.0 * w,
        2.0 * w
    );
    svg.push('\n');
    panel(
        &mut svg,
        0.0,
        "training loss",
        "step",
        &downsample(losses, MAX_POINTS),
    );
    panel(&mut svg, w, "validation EPE (px)", "epoch", epes);
    svg.push_str("</svg>\n");
    svg
}

/// Points of a curve, `(x, y)`.
pub type Curve = Vec<(f64, f64)>;

/// The curves of a `metrics.jsonl` text: `(step, loss)` and `(epoch, epe)` pairs.
pub fn curves_from_metrics(text: &str) -> (Curve, Curve) {
    let mut losses = Vec::new();
    let mut epes = Vec::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if let (Some(step), Some(loss)) = (v["step"].as_f64(), v["loss"].as_f64()) {
            losses.push((step, loss));
        } else if let (Some(epoch), Some(epe)) = (v["epoch"].as_f64(), v["epe"].as_f64()) {
            epes.push((epoch, epe));
        }
    }
    (losses, epes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsampling_averages_runs_of_points() {
        let points: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 2.0 * i as f64)).collect();
        assert_eq!(downsample(&points, 20), points);
        let d = downsample(&points, 5);
        assert_eq!(
            d,
            [(0.5, 1.0), (2.5, 5.0), (4.5, 9.0), (6.5, 13.0), (8.5, 17.0)]
        );
        assert_eq!(downsample(&points, 3).len(), 3);
    }

    #[test]
    fn metrics_lines_become_curves() {
        let text = concat!(
            "{\"epoch\":0,\"epe\":10.5,\"d1_all\":90.0}\n",
            "{\"step\":1,\"epoch\":1,\"loss\":4.0,\"lr\":0.001}\n",
            "{\"step\":2,\"epoch\":1,\"loss\":3.0,\"lr\":0.001}\n",
            "{\"epoch\":1,\"epe\":7.25,\"d1_all\":60.0}\n",
        );
        let (losses, epes) = curves_from_metrics(text);
        assert_eq!(losses, [(1.0, 4.0), (2.0, 3.0)]);
        assert_eq!(epes, [(0.0, 10.5), (1.0, 7.25)]);
        let svg = curves_svg(&losses, &epes);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        // The loss axis is labelled with its extremes.
        assert!(svg.contains(">4<") && svg.contains(">3<"), "{svg}");
    }

    #[test]
    fn a_single_validation_is_a_point_and_empty_curves_still_draw() {
        let svg = curves_svg(&[], &[(0.0, 5.0)]);
        assert_eq!(svg.matches("<circle").count(), 1);
        assert_eq!(svg.matches("<polyline").count(), 0);
    }
}
