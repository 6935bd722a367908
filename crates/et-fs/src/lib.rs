//! Whole-file writes: a reader, or a run killed midway, sees the old file or the new one.
//!
//! ```no_run
//! et_fs::write_file_atomic(std::path::Path::new("results/table1.json"), b"{}")?;
//! # Ok::<(), et_fs::Error>(())
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

/// A write that failed, with the path it was for.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct Error {
    /// The file or folder the failing step was about.
    pub path: PathBuf,
    /// The system's error.
    pub source: std::io::Error,
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

fn at(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error { path: path.to_path_buf(), source }
}

/// Writes `contents` to `path` (creating its folders) through a temporary file beside it,
/// `<name>.tmp-<random>`, renamed into place.
pub fn write_file_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let Some(name) = path.file_name() else {
        return Err(Error { path: path.into(), source: std::io::Error::other("not a file path") });
    };
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(at(parent))?;
    let prefix = format!("{}.tmp-", name.to_string_lossy());
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix);
    // As `std::fs::write` does (the umask applies), not tempfile's owner-only 0600.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut file = builder.tempfile_in(parent).map_err(at(parent))?;
    file.write_all(contents).map_err(at(path))?;
    file.persist(path).map_err(|e| Error { path: path.into(), source: e.error })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_whole_creating_its_folder_and_leaves_no_temporary() {
        let root = tempfile::tempdir().expect("tempdir");
        let path = root.path().join("nested/table.json");
        write_file_atomic(&path, b"first").expect("writes");
        write_file_atomic(&path, b"second").expect("replaces");
        assert_eq!(std::fs::read(&path).expect("reads"), b"second");
        let names: Vec<_> = std::fs::read_dir(root.path().join("nested"))
            .expect("lists")
            .map(|e| e.expect("entry").file_name().into_string().expect("utf-8"))
            .collect();
        assert_eq!(names, ["table.json"]);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let plain = root.path().join("plain.json");
            std::fs::write(&plain, b"plain").expect("writes");
            let mode = |p: &Path| std::fs::metadata(p).expect("metadata").permissions().mode() & 0o777;
            assert_eq!(mode(&path), mode(&plain), "the permissions std::fs::write gives");
        }
    }

    #[test]
    fn an_error_names_the_path() {
        let root = tempfile::tempdir().expect("tempdir");
        let file = root.path().join("cell.json");
        write_file_atomic(&file, b"x").expect("writes");
        let error = write_file_atomic(&file.join("under-a-file"), b"x").expect_err("a file is not a folder");
        assert!(error.to_string().contains("cell.json"), "{error}");
        let error = write_file_atomic(Path::new("/"), b"x").expect_err("no file name");
        assert!(error.to_string().contains("not a file path"), "{error}");
    }
}
