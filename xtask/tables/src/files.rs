//! Writing results files whole, with no libtorch behind it (Table 1 builds without one).

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// Writes `contents` to `path` (creating its folders) through a temporary file beside it,
/// `<name>.tmp-<random>` (git-ignored), renamed into place: a reader, or a run killed midway,
/// sees the old file or the new one, never part of one.
pub fn write_file_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let name = path.file_name().with_context(|| format!("{}: not a file path", path.display()))?;
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    let prefix = format!("{}.tmp-", name.to_string_lossy());
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix);
    // As `std::fs::write` does (the umask applies), not tempfile's owner-only 0600.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut file =
        builder.tempfile_in(parent).with_context(|| format!("cannot create a file in {}", parent.display()))?;
    file.write_all(contents).with_context(|| format!("cannot write {}", file.path().display()))?;
    file.persist(path).map_err(|e| e.error).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_whole_and_leaves_no_temporary() {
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
}
