//! The stereo pairs a command line names: one pair (two files), two folders, or two quoted
//! globs, the views of a pair matched by file name; each pair with the prefix its outputs are
//! written under.

use std::collections::HashMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// Why the pairs cannot be listed.
#[derive(Debug, thiserror::Error)]
pub enum PairsError {
    /// A folder could not be read.
    #[error("{path}: {source}")]
    ReadFolder {
        /// The folder.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A pattern is not a valid glob.
    #[error("bad glob {pattern:?}: {message}")]
    BadGlob {
        /// The pattern.
        pattern: String,
        /// What is wrong with it.
        message: String,
    },
    /// A folder or glob has no images.
    #[error("{spec}: no PNG or JPEG images")]
    NoImages {
        /// The folder or glob.
        spec: String,
    },
    /// A left view has no right view of the same file name.
    #[error("{}: no right view of the same name in {right}", left.display())]
    NoRightView {
        /// The left view.
        left: PathBuf,
        /// The right folder or glob.
        right: String,
    },
}

/// One pair to run: its views and where its outputs go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StereoPairPaths {
    /// The left view.
    pub left: PathBuf,
    /// The right view.
    pub right: PathBuf,
    /// Output prefix (`PREFIX.pfm`, `PREFIX.png`, ...).
    pub prefix: PathBuf,
}

/// Whether `spec` is a glob pattern rather than a path.
pub fn is_glob(spec: &str) -> bool {
    spec.contains(['*', '?', '['])
}

/// Image files named by `spec`, sorted: a folder's PNG / JPEG files (by extension, any case),
/// a glob's matching files, or `spec` itself when it is neither.
pub fn image_files(spec: &str) -> Result<Vec<PathBuf>, PairsError> {
    let path = Path::new(spec);
    let mut files: Vec<PathBuf> = if path.is_dir() {
        std::fs::read_dir(path)
            .map_err(|source| PairsError::ReadFolder {
                path: path.to_path_buf(),
                source,
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image_name(p))
            .collect()
    } else if is_glob(spec) {
        glob::glob(spec)
            .map_err(|e| PairsError::BadGlob {
                pattern: spec.to_string(),
                message: e.to_string(),
            })?
            .filter_map(|p| p.ok())
            .filter(|p| p.is_file())
            .collect()
    } else {
        return Ok(vec![path.to_path_buf()]);
    };
    files.sort();
    if files.is_empty() {
        return Err(PairsError::NoImages {
            spec: spec.to_string(),
        });
    }
    Ok(files)
}

fn is_image_name(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
}

/// Every pair `left` and `right` name, in the left views' order: two files give one pair
/// written under `out`; two folders or globs give a pair per left view, matched to the right
/// view of the same file name and written under `out/<left file stem>`.
pub fn stereo_pairs(
    left: &str,
    right: &str,
    out: &Path,
) -> Result<Vec<StereoPairPaths>, PairsError> {
    if !Path::new(left).is_dir() && !is_glob(left) {
        return Ok(vec![StereoPairPaths {
            left: left.into(),
            right: right.into(),
            prefix: out.to_path_buf(),
        }]);
    }
    let rights: HashMap<OsString, PathBuf> = image_files(right)?
        .into_iter()
        .filter_map(|p| Some((p.file_name()?.to_os_string(), p)))
        .collect();
    image_files(left)?
        .into_iter()
        .map(|l| {
            let no_right = || PairsError::NoRightView {
                left: l.clone(),
                right: right.to_string(),
            };
            let name = l.file_name().ok_or_else(no_right)?;
            let r = rights.get(name).ok_or_else(no_right)?;
            let stem = l.file_stem().ok_or_else(no_right)?;
            Ok(StereoPairPaths {
                left: l.clone(),
                right: r.clone(),
                prefix: out.join(stem),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(dir: &Path, names: &[&str]) {
        std::fs::create_dir_all(dir).unwrap();
        for name in names {
            std::fs::write(dir.join(name), b"").unwrap();
        }
    }

    #[test]
    fn folders_pair_by_file_name_in_sorted_order() {
        let tmp = tempfile::tempdir().unwrap();
        let (l, r) = (tmp.path().join("left"), tmp.path().join("right"));
        touch(&l, &["b.png", "a.JPG", "notes.txt"]);
        touch(&r, &["a.JPG", "b.png", "c.png"]);
        let out = tmp.path().join("out");
        let pairs = stereo_pairs(l.to_str().unwrap(), r.to_str().unwrap(), &out).unwrap();
        let expected: Vec<StereoPairPaths> = [("a.JPG", "a"), ("b.png", "b")]
            .iter()
            .map(|(file, stem)| StereoPairPaths {
                left: l.join(file),
                right: r.join(file),
                prefix: out.join(stem),
            })
            .collect();
        assert_eq!(pairs, expected);
    }

    #[test]
    fn globs_pair_like_folders() {
        let tmp = tempfile::tempdir().unwrap();
        let (l, r) = (tmp.path().join("l"), tmp.path().join("r"));
        touch(&l, &["x_1.png", "x_2.png", "y_1.png"]);
        touch(&r, &["x_1.png", "x_2.png"]);
        let glob_of = |dir: &Path| format!("{}/x_*.png", dir.display());
        let pairs = stereo_pairs(&glob_of(&l), &glob_of(&r), tmp.path()).unwrap();
        assert_eq!(pairs.len(), 2);
        assert_eq!(pairs[1].right, r.join("x_2.png"));
        assert_eq!(pairs[1].prefix, tmp.path().join("x_2"));
    }

    #[test]
    fn two_files_are_one_pair_under_the_prefix() {
        let pairs = stereo_pairs("l.png", "r.png", Path::new("out/p")).unwrap();
        assert_eq!(
            pairs,
            [StereoPairPaths {
                left: "l.png".into(),
                right: "r.png".into(),
                prefix: "out/p".into(),
            }]
        );
    }

    #[test]
    fn a_missing_right_view_or_an_empty_folder_is_an_error_naming_it() {
        let tmp = tempfile::tempdir().unwrap();
        let (l, r) = (tmp.path().join("l"), tmp.path().join("r"));
        touch(&l, &["a.png", "b.png"]);
        touch(&r, &["a.png"]);
        let err = stereo_pairs(l.to_str().unwrap(), r.to_str().unwrap(), tmp.path())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("b.png") && err.contains("no right view"),
            "{err}"
        );
        let empty = tmp.path().join("empty");
        touch(&empty, &["readme.txt"]);
        let err = image_files(empty.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("empty") && err.contains("no PNG or JPEG"),
            "{err}"
        );
        let err = image_files("[").unwrap_err().to_string();
        assert!(err.starts_with("bad glob \"[\""), "{err}");
    }
}
