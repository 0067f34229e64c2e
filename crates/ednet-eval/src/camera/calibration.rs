//! A rectified stereo camera's calibration: what turns a disparity into depth. Read from a
//! Middlebury 2014 `calib.txt`, a KITTI raw `calib_cam_to_cam.txt` (`P_rect_02` / `P_rect_03`)
//! or a KITTI object / scene-flow calibration (`P2:` / `P3:`), the form detected from the
//! content; or given as numbers.

use std::path::{Path, PathBuf};

/// The unit of a calibration's baseline, and so of the depths computed from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthUnit {
    /// Millimetres (Middlebury).
    Millimetre,
    /// Metres (KITTI).
    Metre,
}

impl LengthUnit {
    /// Millimetres in one unit.
    pub fn millimetres(self) -> f64 {
        match self {
            LengthUnit::Millimetre => 1.0,
            LengthUnit::Metre => 1000.0,
        }
    }

    /// The unit's symbol (`mm`, `m`).
    pub fn symbol(self) -> &'static str {
        match self {
            LengthUnit::Millimetre => "mm",
            LengthUnit::Metre => "m",
        }
    }

    /// The unit named `mm` or `m`.
    pub fn from_symbol(symbol: &str) -> Option<Self> {
        match symbol {
            "mm" => Some(LengthUnit::Millimetre),
            "m" => Some(LengthUnit::Metre),
            _ => None,
        }
    }
}

/// Which file form a calibration came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationSource {
    /// Middlebury 2014 `calib.txt`.
    Middlebury,
    /// KITTI raw `calib_cam_to_cam.txt` (`P_rect_02`, `P_rect_03`).
    KittiRaw,
    /// KITTI object / scene-flow form (`P2:`, `P3:`).
    KittiObject,
    /// Numbers given on the command line.
    Given,
}

/// The left camera's rectified intrinsics and the pair's baseline. Pixel coordinates are
/// 0-based (u the column, v the row): depth `Z = focal * baseline / (d + doffs)`,
/// `X = (u - cx) Z / focal`, `Y = (v - cy) Z / focal`, in the baseline's unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Focal length in pixels.
    pub focal: f64,
    /// Principal point's column, pixels.
    pub cx: f64,
    /// Principal point's row, pixels.
    pub cy: f64,
    /// Distance between the camera centres, in `unit`.
    pub baseline: f64,
    /// Difference of the two cameras' principal points' columns (Middlebury's `doffs`), added
    /// to every disparity; 0 for KITTI.
    pub doffs: f64,
    /// The baseline's unit.
    pub unit: LengthUnit,
    /// Where the numbers came from.
    pub source: CalibrationSource,
}

/// Why a calibration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The calibration file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is none of the known forms.
    #[error(
        "{path}: not a known calibration form (a Middlebury calib.txt with cam0= and \
         baseline=, a KITTI calib_cam_to_cam.txt with P_rect_02: and P_rect_03:, or a KITTI \
         calibration with P2: and P3:)"
    )]
    UnknownForm {
        /// The calibration file.
        path: PathBuf,
    },
    /// A key the form needs is not in the file.
    #[error("{path}: no {key} (a {form} calibration needs it)")]
    Missing {
        /// The calibration file.
        path: PathBuf,
        /// The missing key.
        key: String,
        /// The form detected.
        form: &'static str,
    },
    /// A value is not the numbers it should be.
    #[error("{path}, line {line}: {key}: {reason}")]
    BadValue {
        /// The calibration file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The key on that line.
        key: String,
        /// What is wrong with the value.
        reason: String,
    },
    /// Numbers given directly that cannot describe a camera.
    #[error("{0}")]
    Invalid(String),
}

/// One `key: value` or `key=value` line of a calibration file.
struct Entry<'a> {
    line: usize,
    value: &'a str,
}

/// The file's entries by key (the first of a repeated key wins).
fn entries<'a>(text: &'a str, separator: char) -> Vec<(&'a str, Entry<'a>)> {
    text.lines()
        .enumerate()
        .filter_map(|(i, line)| {
            let (key, value) = line.split_once(separator)?;
            Some((
                key.trim(),
                Entry {
                    line: i + 1,
                    value: value.trim(),
                },
            ))
        })
        .collect()
}

/// Reads and parses a calibration file (see [`parse_calibration`]).
pub fn read_calibration(path: &Path) -> Result<Calibration, CalibrationError> {
    let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_calibration(path, &text)
}

/// Parses a calibration's text (`path` names it in errors), detecting its form: Middlebury
/// when it has `cam0=` and `baseline=`, KITTI raw when it has `P_rect_02:`, KITTI object when
/// it has `P2:`.
pub fn parse_calibration(path: &Path, text: &str) -> Result<Calibration, CalibrationError> {
    let colon = entries(text, ':');
    let has = |key: &str| colon.iter().any(|(k, _)| *k == key);
    let equals = entries(text, '=');
    let calibration = if equals.iter().any(|(k, _)| *k == "cam0")
        && equals.iter().any(|(k, _)| *k == "baseline")
    {
        middlebury(&File::new(path, equals, "Middlebury"))?
    } else if has("P_rect_02") {
        kitti(
            &File::new(path, colon, "KITTI raw"),
            ("P_rect_02", "P_rect_03"),
            CalibrationSource::KittiRaw,
        )?
    } else if has("P2") {
        kitti(
            &File::new(path, colon, "KITTI object"),
            ("P2", "P3"),
            CalibrationSource::KittiObject,
        )?
    } else {
        return Err(CalibrationError::UnknownForm {
            path: path.to_path_buf(),
        });
    };
    Ok(calibration)
}

/// A parsed file: its entries and what errors need to name.
struct File<'a> {
    path: &'a Path,
    entries: Vec<(&'a str, Entry<'a>)>,
    form: &'static str,
}

impl<'a> File<'a> {
    fn new(path: &'a Path, entries: Vec<(&'a str, Entry<'a>)>, form: &'static str) -> Self {
        Self {
            path,
            entries,
            form,
        }
    }

    fn entry(&self, key: &str) -> Result<&Entry<'a>, CalibrationError> {
        self.entries
            .iter()
            .find(|(k, _)| *k == key)
            .map(|(_, e)| e)
            .ok_or_else(|| CalibrationError::Missing {
                path: self.path.to_path_buf(),
                key: key.to_string(),
                form: self.form,
            })
    }

    fn bad(&self, entry: &Entry, key: &str, reason: impl Into<String>) -> CalibrationError {
        CalibrationError::BadValue {
            path: self.path.to_path_buf(),
            line: entry.line,
            key: key.to_string(),
            reason: reason.into(),
        }
    }

    /// The `count` numbers of `key`'s value, separated by spaces (and, in a Middlebury
    /// matrix, `[`, `;` and `]`).
    fn numbers(&self, key: &str, count: usize) -> Result<(Vec<f64>, usize), CalibrationError> {
        let entry = self.entry(key)?;
        let words: Vec<&str> = entry
            .value
            .split(|c: char| c.is_whitespace() || matches!(c, '[' | ']' | ';'))
            .filter(|w| !w.is_empty())
            .collect();
        if words.len() != count {
            return Err(self.bad(
                entry,
                key,
                format!("{} numbers where {count} were expected", words.len()),
            ));
        }
        let numbers = words
            .iter()
            .map(|w| {
                w.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| self.bad(entry, key, format!("{w:?} is not a number")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok((numbers, entry.line))
    }

    /// `value`, which must be positive, as `what` of `key` on `line`.
    fn positive(
        &self,
        key: &str,
        line: usize,
        what: &str,
        value: f64,
    ) -> Result<f64, CalibrationError> {
        if value > 0.0 {
            return Ok(value);
        }
        Err(CalibrationError::BadValue {
            path: self.path.to_path_buf(),
            line,
            key: key.to_string(),
            reason: format!("the {what} is {value}: it must be positive"),
        })
    }
}

fn middlebury(file: &File) -> Result<Calibration, CalibrationError> {
    let (cam0, line) = file.numbers("cam0", 9)?;
    let focal = file.positive("cam0", line, "focal length", cam0[0])?;
    let (baseline, line) = file.numbers("baseline", 1)?;
    let baseline = file.positive("baseline", line, "baseline", baseline[0])?;
    let doffs = file.numbers("doffs", 1)?.0[0];
    Ok(Calibration {
        focal,
        cx: cam0[2],
        cy: cam0[5],
        baseline,
        doffs,
        unit: LengthUnit::Millimetre,
        source: CalibrationSource::Middlebury,
    })
}

/// A KITTI form: the left and right rectified projection matrices (3 x 4, row-major), the
/// baseline from their translations: `(P2[0,3] - P3[0,3]) / f`.
fn kitti(
    file: &File,
    (left, right): (&str, &str),
    source: CalibrationSource,
) -> Result<Calibration, CalibrationError> {
    let (p2, line) = file.numbers(left, 12)?;
    let (p3, right_line) = file.numbers(right, 12)?;
    let focal = file.positive(left, line, "focal length", p2[0])?;
    let baseline = (p2[3] - p3[3]) / focal;
    let baseline = file.positive(
        right,
        right_line,
        &format!("baseline ({left}[0,3] - {right}[0,3]) / f"),
        baseline,
    )?;
    Ok(Calibration {
        focal,
        cx: p2[2],
        cy: p2[6],
        baseline,
        doffs: 0.0,
        unit: LengthUnit::Metre,
        source,
    })
}

impl Calibration {
    /// A calibration from numbers: `cx` and `cy` default to the centre of a `width x height`
    /// image (`(width - 1) / 2`, `(height - 1) / 2` in 0-based pixel coordinates), `doffs` to 0.
    pub fn given(
        focal: f64,
        baseline: f64,
        unit: LengthUnit,
        principal_point: (Option<f64>, Option<f64>),
        doffs: Option<f64>,
        (width, height): (usize, usize),
    ) -> Result<Self, CalibrationError> {
        for (name, value) in [("focal length", focal), ("baseline", baseline)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CalibrationError::Invalid(format!(
                    "the {name} is {value}: it must be a positive number"
                )));
            }
        }
        Ok(Self {
            focal,
            cx: principal_point.0.unwrap_or((width as f64 - 1.0) / 2.0),
            cy: principal_point.1.unwrap_or((height as f64 - 1.0) / 2.0),
            baseline,
            doffs: doffs.unwrap_or(0.0),
            unit,
            source: CalibrationSource::Given,
        })
    }

    /// The depth of disparity `d` (pixels), in the baseline's unit; `None` where
    /// `d + doffs <= 0` or `d` is not finite.
    pub fn depth(&self, d: f32) -> Option<f64> {
        let shifted = f64::from(d) + self.doffs;
        (d.is_finite() && shifted > 0.0).then(|| self.focal * self.baseline / shifted)
    }

    /// The 3-D point of pixel column `u`, row `v` at depth `z`.
    pub fn point(&self, u: usize, v: usize, z: f64) -> [f64; 3] {
        [
            (u as f64 - self.cx) * z / self.focal,
            (v as f64 - self.cy) * z / self.focal,
            z,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIDDLEBURY: &str = "cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
";

    const KITTI_RAW: &str = "calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";

    fn parse(text: &str) -> Result<Calibration, CalibrationError> {
        parse_calibration(Path::new("calib.txt"), text)
    }

    #[test]
    fn a_middlebury_file_gives_its_focal_principal_point_doffs_and_baseline_in_mm() {
        let c = parse(MIDDLEBURY).unwrap();
        assert_eq!(
            (c.focal, c.cx, c.cy, c.doffs, c.baseline),
            (3997.684, 1176.728, 1011.728, 131.111, 193.001)
        );
        assert_eq!(c.unit, LengthUnit::Millimetre);
        // Z = f B / (d + doffs): d = 100 px.
        let z = c.depth(100.0).unwrap();
        assert!((z - 3997.684 * 193.001 / 231.111).abs() < 1e-9);
    }

    #[test]
    fn both_kitti_forms_give_the_baseline_from_the_projection_matrices() {
        let raw = parse(KITTI_RAW).unwrap();
        let object_form = KITTI_RAW
            .replace("P_rect_02:", "P2:")
            .replace("P_rect_03:", "P3:");
        let object = parse(&object_form).unwrap();
        for (c, source) in [
            (raw, CalibrationSource::KittiRaw),
            (object, CalibrationSource::KittiObject),
        ] {
            assert_eq!(c.source, source);
            assert_eq!(
                (c.focal, c.cx, c.cy, c.doffs),
                (721.5377, 609.5593, 172.854, 0.0)
            );
            // (44.85728 + 339.5242) / 721.5377 m.
            assert!((c.baseline - 384.38148 / 721.5377).abs() < 1e-12);
            assert_eq!(c.unit, LengthUnit::Metre);
        }
    }

    #[test]
    fn points_follow_the_pinhole_model_by_hand() {
        let c = Calibration::given(500.0, 0.5, LengthUnit::Metre, (None, None), None, (101, 51))
            .unwrap();
        assert_eq!((c.cx, c.cy), (50.0, 25.0));
        // d = 25 px: Z = 500 * 0.5 / 25 = 10 m; u = 60: X = 10 * 10 / 500 = 0.2.
        let z = c.depth(25.0).unwrap();
        assert_eq!(z, 10.0);
        assert_eq!(c.point(60, 20, z), [0.2, -0.1, 10.0]);
        assert_eq!(c.depth(0.0), None);
        assert_eq!(c.depth(f32::NAN), None);
    }

    #[test]
    fn bad_files_name_the_file_the_line_and_the_key() {
        let unparsable = MIDDLEBURY.replace("baseline=193.001", "baseline=19x3");
        let e = parse(&unparsable).unwrap_err().to_string();
        assert!(
            e.contains("calib.txt, line 4: baseline") && e.contains("\"19x3\""),
            "{e}"
        );
        let missing = MIDDLEBURY.replace("doffs=131.111\n", "");
        let e = parse(&missing).unwrap_err().to_string();
        assert!(e.contains("calib.txt: no doffs"), "{e}");
        let negative = MIDDLEBURY.replace("baseline=193.001", "baseline=-1");
        let e = parse(&negative).unwrap_err().to_string();
        assert!(
            e.contains("line 4: baseline") && e.contains("positive"),
            "{e}"
        );
        let swapped = KITTI_RAW
            .replace("4.485728e+01", "X")
            .replace("-3.395242e+02", "4.485728e+01")
            .replace("X", "-3.395242e+02");
        let e = parse(&swapped).unwrap_err().to_string();
        assert!(
            e.contains("line 4: P_rect_03") && e.contains("positive"),
            "{e}"
        );
        let short = KITTI_RAW.replace(" 2.729905e-03", "");
        let e = parse(&short).unwrap_err().to_string();
        assert!(e.contains("11 numbers where 12"), "{e}");
        let e = parse("focal 700\n").unwrap_err().to_string();
        assert!(e.contains("not a known calibration form"), "{e}");
        let e = Calibration::given(0.0, 1.0, LengthUnit::Metre, (None, None), None, (4, 4))
            .unwrap_err()
            .to_string();
        assert!(e.contains("focal length is 0"), "{e}");
    }
}
