//! Custom datasets described by a file list.
//!
//! One sample per line, whitespace-separated `left right [disparity]`, paths relative to
//! the dataset root. Two columns mean no ground truth. Blank lines and lines starting with
//! `#` are ignored. The disparity format follows the extension (`.pfm`, or `.png` for
//! KITTI 16-bit).

use std::path::Path;

use crate::disparity::DisparityFormat;
use crate::error::{DataError, Result};
use crate::fs::read_file;
use crate::sample::{GroundTruthDensity, StereoSample};

/// Indexes the samples a file list names, relative to `root`.
pub fn index_file_list(root: &Path, list: &Path) -> Result<Vec<StereoSample>> {
    let bytes = read_file(list)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| DataError::format(list, "file list is not UTF-8 text"))?;
    let mut samples = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cols: Vec<&str> = line.split_whitespace().collect();
        let bad =
            |reason: String| DataError::format(list, format!("line {}: {reason}", number + 1));
        let (left, right, disparity) = match cols.as_slice() {
            [l, r] => (*l, *r, None),
            [l, r, d] => (*l, *r, Some(root.join(d))),
            _ => {
                return Err(bad(format!(
                    "expected `left right [disparity]`, found {} columns",
                    cols.len()
                )));
            }
        };
        let density = match &disparity {
            Some(d) => match DisparityFormat::from_path(d).map_err(|_| {
                bad(format!(
                    "disparity {} is neither .pfm nor .png",
                    d.display()
                ))
            })? {
                DisparityFormat::Pfm => GroundTruthDensity::Dense,
                DisparityFormat::KittiPng => GroundTruthDensity::Sparse,
            },
            None => GroundTruthDensity::Dense,
        };
        let name = Path::new(left)
            .with_extension("")
            .to_string_lossy()
            .replace('\\', "/");
        samples.push(StereoSample {
            name,
            left: root.join(left),
            right: root.join(right),
            disparity,
            right_disparity: None,
            density,
            evaluation: Default::default(),
        });
    }
    if samples.is_empty() {
        return Err(DataError::Empty {
            path: list.to_path_buf(),
            reason: "the file list names no sample".into(),
        });
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_two_and_three_columns_comments_and_blank_lines() {
        let dir = tempfile::tempdir().unwrap();
        let list = dir.path().join("list.txt");
        std::fs::write(
            &list,
            "# my set\n\nimgs/a_l.png imgs/a_r.png gt/a.pfm\n  imgs/b_l.jpg\timgs/b_r.jpg   gt/b.png  \nimgs/c_l.png imgs/c_r.png\n",
        )
        .unwrap();
        let s = index_file_list(dir.path(), &list).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[0].left, dir.path().join("imgs/a_l.png"));
        assert_eq!(
            s[0].disparity.as_deref(),
            Some(dir.path().join("gt/a.pfm").as_path())
        );
        assert_eq!(s[0].density, GroundTruthDensity::Dense);
        assert_eq!(s[1].density, GroundTruthDensity::Sparse);
        assert_eq!(s[1].right, dir.path().join("imgs/b_r.jpg"));
        assert_eq!(s[2].disparity, None);
        assert_eq!(s[0].name, "imgs/a_l");
    }

    #[test]
    fn errors_name_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let list = dir.path().join("bad.txt");
        std::fs::write(&list, "a.png b.png c.pfm\nonly_one.png\n").unwrap();
        let msg = index_file_list(dir.path(), &list).unwrap_err().to_string();
        assert!(
            msg.contains("bad.txt") && msg.contains("line 2") && msg.contains("1 columns"),
            "{msg}"
        );
        std::fs::write(&list, "a.png b.png c.exr\n").unwrap();
        let msg = index_file_list(dir.path(), &list).unwrap_err().to_string();
        assert!(msg.contains("line 1") && msg.contains("c.exr"), "{msg}");
        std::fs::write(&list, "# nothing\n\n").unwrap();
        let msg = index_file_list(dir.path(), &list).unwrap_err().to_string();
        assert!(msg.contains("names no sample"), "{msg}");
        let msg = index_file_list(dir.path(), &dir.path().join("absent.txt"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("absent.txt"), "{msg}");
    }
}
