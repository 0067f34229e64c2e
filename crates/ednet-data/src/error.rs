//! The error type of every fallible `ednet-data` operation.

use std::path::{Path, PathBuf};

/// Everything that can go wrong while reading, writing or indexing stereo data.
///
/// Every variant that concerns a file names it, so that a message printed to a user
/// says which file is at fault and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The operating system refused an operation on a path.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder that was being read or written.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file exists but its content is not a valid file of the expected format.
    #[error("{path}: {reason}")]
    Format {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it, in words.
        reason: String,
    },
    /// Files that belong together (left, right, ground truth) have different sizes.
    #[error("size mismatch: {first} is {first_size:?} (w x h) but {second} is {second_size:?}")]
    SizeMismatch {
        /// The file that sets the expected size.
        first: PathBuf,
        /// Its size as (width, height).
        first_size: (usize, usize),
        /// The file that disagrees.
        second: PathBuf,
        /// Its size as (width, height).
        second_size: (usize, usize),
    },
    /// A dataset root, split or file list that yields no sample at all.
    #[error("{path}: {reason}")]
    Empty {
        /// The root folder or list file.
        path: PathBuf,
        /// What was looked for.
        reason: String,
    },
    /// A request that cannot be satisfied with the given data (a crop larger than the image,
    /// a batch of zero, ...).
    #[error("{0}")]
    Invalid(String),
}

impl DataError {
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// A format error on `path`.
    pub fn format(path: impl AsRef<Path>, reason: impl Into<String>) -> Self {
        DataError::Format {
            path: path.as_ref().to_path_buf(),
            reason: reason.into(),
        }
    }
}

/// Shorthand for results of this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
