//! The steps of `ednet-data augment --ops`: each augmentation operation with its parameters
//! given, applied in the order written, so that any step of training can be reproduced on a
//! pair and compared with another implementation.

use super::geometry::{self, Rect};
use super::{ColorOp, StereoViews};

/// The accepted forms, for error messages and `--help`.
pub const FORMS: &str = "contrast=F, gamma=G, brightness=B, hue=H, saturation=S (a colour op \
                         prefixed left: or right: applies to that view alone), vflip, \
                         scale=SX:SY, eraser=X:Y:W:H, yjitter=DY";

/// Which views a colour step changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Views {
    /// Both.
    Both,
    /// The left view.
    Left,
    /// The right view.
    Right,
}

/// One step.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// A colour operation with its factor.
    Color {
        /// The operation.
        op: ColorOp,
        /// Its factor.
        factor: f64,
        /// The views it changes.
        views: Views,
    },
    /// Both views and the disparity upside down.
    VerticalFlip,
    /// Both views resized by `(x, y)`, the disparity too (and multiplied by `x`).
    Scale {
        /// Horizontal factor.
        x: f64,
        /// Vertical factor.
        y: f64,
    },
    /// A rectangle of the right view filled with the view's mean colour.
    Eraser(Rect),
    /// The right view moved down by this many rows (up when negative), edge rows repeated.
    VerticalJitter(isize),
}

fn number<T: std::str::FromStr>(op: &str, text: &str) -> Result<T, String> {
    text.trim()
        .parse()
        .map_err(|_| format!("`{op}`: `{text}` is not a number; the accepted forms are {FORMS}"))
}

/// Parses a comma-separated list of steps; an error names the step and the accepted forms.
pub fn parse_ops(text: &str) -> Result<Vec<Step>, String> {
    text.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(parse_step)
        .collect()
}

fn parse_step(step: &str) -> Result<Step, String> {
    let unknown = || format!("unknown op `{step}`; the accepted forms are {FORMS}");
    let (views, rest) = match step.split_once(':') {
        Some(("left", rest)) => (Views::Left, rest),
        Some(("right", rest)) => (Views::Right, rest),
        _ => (Views::Both, step),
    };
    let (name, value) = match rest.split_once('=') {
        Some((n, v)) => (n.trim(), Some(v)),
        None => (rest.trim(), None),
    };
    if let Some(op) = ColorOp::from_name(name) {
        let value = value.ok_or_else(unknown)?;
        let factor: f64 = number(step, value)?;
        let ok = match op {
            ColorOp::Hue => (-0.5..=0.5).contains(&factor),
            ColorOp::Gamma => factor > 0.0 && factor.is_finite(),
            _ => factor >= 0.0 && factor.is_finite(),
        };
        if !ok {
            return Err(format!(
                "`{step}`: {name} must be {}",
                match op {
                    ColorOp::Hue => "in [-0.5, 0.5]",
                    ColorOp::Gamma => "above 0",
                    _ => "at least 0",
                }
            ));
        }
        return Ok(Step::Color { op, factor, views });
    }
    if views != Views::Both {
        return Err(format!(
            "`{step}`: only a colour op takes a left: or right: prefix; the accepted forms \
             are {FORMS}"
        ));
    }
    let parts = |value: Option<&str>, n: usize| -> Result<Vec<String>, String> {
        let parts: Vec<String> = value
            .ok_or_else(unknown)?
            .split(':')
            .map(String::from)
            .collect();
        if parts.len() == n {
            Ok(parts)
        } else {
            Err(unknown())
        }
    };
    match name {
        "vflip" if value.is_none() => Ok(Step::VerticalFlip),
        "scale" => {
            let p = parts(value, 2)?;
            let (x, y): (f64, f64) = (number(step, &p[0])?, number(step, &p[1])?);
            if !(x > 0.0 && x <= 8.0 && y > 0.0 && y <= 8.0) {
                return Err(format!("`{step}`: each factor must be in (0, 8]"));
            }
            Ok(Step::Scale { x, y })
        }
        "eraser" => {
            let p = parts(value, 4)?;
            let rect = Rect {
                left: number(step, &p[0])?,
                top: number(step, &p[1])?,
                width: number(step, &p[2])?,
                height: number(step, &p[3])?,
            };
            Ok(Step::Eraser(rect))
        }
        "yjitter" => Ok(Step::VerticalJitter(number(
            step,
            value.ok_or_else(unknown)?,
        )?)),
        _ => Err(unknown()),
    }
}

impl Step {
    /// Applies the step.
    pub fn apply(&self, views: &mut StereoViews) {
        match *self {
            Step::Color {
                op,
                factor,
                views: which,
            } => {
                if which != Views::Right {
                    op.apply(&mut views.left, factor);
                }
                if which != Views::Left {
                    op.apply(&mut views.right, factor);
                }
            }
            Step::VerticalFlip => super::Draw {
                vflip: true,
                ..Default::default()
            }
            .finish(views)
            .expect("a vertical flip needs nothing"),
            Step::Scale { x, y } => super::Draw {
                scale: Some((x, y)),
                ..Default::default()
            }
            .scale_views(views),
            Step::Eraser(rect) => {
                let colour = geometry::mean_colour(&views.right);
                geometry::fill(&mut views.right, rect, colour);
            }
            Step::VerticalJitter(rows) => geometry::shift_rows(&mut views.right, rows),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_parses_and_bad_ones_name_themselves() {
        let steps = parse_ops(
            "contrast=1.1, right:hue=-0.05, vflip, scale=1.5:1.2, eraser=1:2:30:40, yjitter=-2",
        )
        .unwrap();
        assert_eq!(steps.len(), 6);
        assert_eq!(
            steps[1],
            Step::Color {
                op: ColorOp::Hue,
                factor: -0.05,
                views: Views::Right
            }
        );
        assert_eq!(steps[3], Step::Scale { x: 1.5, y: 1.2 });
        for (bad, says) in [
            ("contrst=1.1", "unknown op `contrst=1.1`"),
            ("hue=0.7", "in [-0.5, 0.5]"),
            ("gamma=abc", "`abc` is not a number"),
            ("left:vflip", "only a colour op"),
            ("scale=2", "unknown op `scale=2`"),
        ] {
            let err = parse_ops(bad).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
            assert!(
                err.contains("accepted forms") || !says.contains("unknown"),
                "{err}"
            );
        }
    }
}
