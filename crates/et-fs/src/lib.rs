//! Whole-file writes: a reader, or a run killed midway, sees the old file or the new one.
//!
//! ```no_run
//! et_fs::write_file_atomic(std::path::Path::new("results/table1.json"), b"{}")?;
//! # Ok::<(), et_fs::Error>(())
//! ```

use std::fs::File;
use std::io::{BufWriter, Write};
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
    write_file_atomic_with(path, |file| file.write_all(contents))
}

/// As [`write_file_atomic`], with the contents streamed by `write` into a buffered temporary
/// file, so that a large output is never held in memory. If `write` fails, the temporary is
/// removed and `path` keeps what it had.
pub fn write_file_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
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
    let temporary = builder.tempfile_in(parent).map_err(at(parent))?;
    let (file, temporary_path) = temporary.into_parts();
    // Dropping `temporary_path` on an early return removes the temporary.
    let mut writer = BufWriter::new(file);
    write(&mut writer).map_err(at(path))?;
    let file = writer.into_inner().map_err(|e| Error { path: path.into(), source: e.into_error() })?;
    let temporary = tempfile::NamedTempFile::from_parts(file, temporary_path);
    temporary.persist(path).map_err(|e| Error { path: path.into(), source: e.error })?;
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
    fn a_streamed_write_that_fails_keeps_the_old_file_and_leaves_no_temporary() {
        let root = tempfile::tempdir().expect("tempdir");
        let path = root.path().join("predictions.json");
        write_file_atomic_with(&path, |w| (0..1000).try_for_each(|i| write!(w, "{i},"))).expect("streams");
        assert_eq!(
            std::fs::read_to_string(&path).expect("reads").len(),
            (0..1000).map(|i: i32| i.to_string().len() + 1).sum::<usize>()
        );
        let error = write_file_atomic_with(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("the serialiser failed"))
        })
        .expect_err("the closure's error");
        assert!(
            error.to_string().contains("predictions.json") && error.to_string().contains("the serialiser failed"),
            "{error}"
        );
        assert!(std::fs::read_to_string(&path).expect("reads").starts_with("0,1,2,"), "the old file is kept");
        let names: Vec<_> =
            std::fs::read_dir(root.path()).expect("lists").map(|e| e.expect("entry").file_name()).collect();
        assert_eq!(names, ["predictions.json"], "no temporary is left");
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
