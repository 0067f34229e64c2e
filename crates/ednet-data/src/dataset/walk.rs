//! Sorted folder listings with errors that name the folder.

use std::path::{Path, PathBuf};

use crate::error::{DataError, Result};

/// The entries of `dir`, sorted by name. A missing folder gives an empty list.
pub(crate) fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let reader = match std::fs::read_dir(dir) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(DataError::io(dir, e)),
    };
    let mut entries = reader
        .map(|entry| entry.map(|e| e.path()).map_err(|e| DataError::io(dir, e)))
        .collect::<Result<Vec<_>>>()?;
    entries.sort();
    Ok(entries)
}

/// Sub-folders of `dir`, sorted.
pub(crate) fn sorted_subdirs(dir: &Path) -> Result<Vec<PathBuf>> {
    Ok(sorted_entries(dir)?
        .into_iter()
        .filter(|p| p.is_dir())
        .collect())
}

/// Files of `dir` with extension `ext` (case-insensitive), sorted.
pub(crate) fn sorted_files_with_ext(dir: &Path, ext: &str) -> Result<Vec<PathBuf>> {
    Ok(sorted_entries(dir)?
        .into_iter()
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case(ext))
        })
        .collect())
}

/// Every folder named `name` below `dir` (recursively, not following into a match), sorted.
pub(crate) fn find_dirs_named(dir: &Path, name: &str, out: &mut Vec<PathBuf>) -> Result<()> {
    for sub in sorted_subdirs(dir)? {
        if sub.file_name().is_some_and(|n| n == name) {
            out.push(sub);
        } else {
            find_dirs_named(&sub, name, out)?;
        }
    }
    Ok(())
}

/// `path` relative to `root`, with `/` separators.
pub(crate) fn relative_slash(root: &Path, path: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path);
    rel.components()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}

/// Creates an empty file at `root/rel`, with its folders (for tests of the indexers).
#[cfg(test)]
pub(crate) fn touch(root: &Path, rel: &str) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, b"").unwrap();
}
