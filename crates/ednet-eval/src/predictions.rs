//! Writing predicted disparity maps.

use std::path::{Path, PathBuf};

use ednet_data::disparity::{DisparityMap, write_disparity, write_kitti_disparity};
use ednet_data::image_io::write_rgb_png;

use crate::colormap::colorize_disparity;

/// The smallest value a KITTI PNG can hold as valid: predictions below it (a ReLU output of
/// exactly 0 included) are written as 1/256 so that they are not read back as holes.
pub const KITTI_MIN_VALID: f32 = 1.0 / 256.0;

/// A prediction prepared for the KITTI PNG encoding (values lifted to at least 1/256).
pub fn for_kitti_png(map: &DisparityMap) -> DisparityMap {
    DisparityMap {
        width: map.width,
        height: map.height,
        data: map
            .data
            .iter()
            .map(|&d| {
                if d.is_finite() {
                    d.max(KITTI_MIN_VALID)
                } else {
                    d
                }
            })
            .collect(),
    }
}

/// The three files of one prediction.
#[derive(Debug, Clone)]
pub struct PredictionFiles {
    /// `PREFIX.pfm`: float disparities.
    pub pfm: PathBuf,
    /// `PREFIX.png`: KITTI 16-bit.
    pub png: PathBuf,
    /// `PREFIX-color.png`: colour visualisation.
    pub color: PathBuf,
}

/// Writes `PREFIX.pfm`, `PREFIX.png` and `PREFIX-color.png` (colours scaled to `max_disp`).
pub fn write_prediction(
    prefix: &Path,
    map: &DisparityMap,
    max_disp: f32,
) -> ednet_data::Result<PredictionFiles> {
    let with_suffix = |suffix: &str| {
        let mut name = prefix.as_os_str().to_os_string();
        name.push(suffix);
        PathBuf::from(name)
    };
    let files = PredictionFiles {
        pfm: with_suffix(".pfm"),
        png: with_suffix(".png"),
        color: with_suffix("-color.png"),
    };
    write_disparity(&files.pfm, map)?;
    write_kitti_disparity(&files.png, &for_kitti_png(map))?;
    write_rgb_png(
        &files.color,
        &colorize_disparity(&map.data, map.width, map.height, max_disp),
    )?;
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ednet_data::disparity::read_disparity;

    #[test]
    fn zero_predictions_stay_valid_in_the_png_and_exact_in_the_pfm() {
        let dir = tempfile::tempdir().unwrap();
        let map = DisparityMap {
            width: 3,
            height: 1,
            data: vec![0.0, 0.001, 12.5],
        };
        let files = write_prediction(&dir.path().join("out/pair"), &map, 192.0).unwrap();
        assert_eq!(read_disparity(&files.pfm).unwrap(), map);
        assert_eq!(
            read_disparity(&files.png).unwrap().data,
            vec![KITTI_MIN_VALID, KITTI_MIN_VALID, 12.5]
        );
        assert!(files.color.ends_with("pair-color.png") && files.color.is_file());
    }
}
