//! One training process per run folder: `train` holds `<dir>/lock` (the holder's process id) for
//! as long as it runs, so that a second process into the same folder gets a clear error instead
//! of both exiting 0 with one run's results lost. A lock left by a process that no longer exists
//! (killed) is taken over.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result, io};

/// Held while a run trains; removes the lock file when dropped.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

/// Whether process `pid` may still be running. Linux: a live process has `/proc/<pid>`; where there
/// is no `/proc`, every process counts as alive, so that nothing of a running process is taken.
pub(crate) fn alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.exists() || proc.join(pid.to_string()).exists()
}

/// The process that holds run folder `dir`'s lock and is still running: `None` when the folder
/// has no lock, or its holder is gone (a stale lock) or unreadable.
pub fn lock_holder(dir: &Path) -> Option<u32> {
    let holder = std::fs::read_to_string(dir.join("lock")).ok()?;
    holder.trim().parse::<u32>().ok().filter(|&pid| alive(pid))
}

impl RunLock {
    /// Takes the lock of run folder `dir` (creating the folder).
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let path = dir.join("lock");
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut file) => {
                    write!(file, "{}", std::process::id()).map_err(io(&path))?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => match lock_holder(dir) {
                    Some(pid) => {
                        return Err(Error::Checkpoint {
                            path: path.clone(),
                            message: format!(
                                "this run folder is in use by process {pid}; wait for it, or train into another --dir"
                            ),
                        });
                    }
                    // Its holder is gone (or it is unreadable): a stale lock.
                    None => std::fs::remove_file(&path).map_err(io(&path))?,
                },
                Err(e) => return Err(io(&path)(e)),
            }
        }
        Err(Error::Checkpoint { path, message: "could not take the run folder's lock".into() })
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_lock_refuses_a_second_holder_and_a_stale_one_is_taken_over() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("run");
        assert_eq!(lock_holder(&dir), None, "no lock yet");
        let held = RunLock::acquire(&dir).expect("first");
        assert_eq!(lock_holder(&dir), Some(std::process::id()));
        let error = RunLock::acquire(&dir).expect_err("held");
        let message = error.to_string();
        assert!(message.contains("run/lock") && message.contains(&std::process::id().to_string()), "{message}");
        drop(held);
        assert!(!dir.join("lock").exists(), "released on drop");
        // A lock whose process is gone (pid beyond the kernel's maximum).
        std::fs::write(dir.join("lock"), "4294967295").expect("stale lock");
        assert_eq!(lock_holder(&dir), None, "a stale lock has no holder");
        let _taken = RunLock::acquire(&dir).expect("stale lock taken over");
        assert_eq!(std::fs::read_to_string(dir.join("lock")).expect("reads"), std::process::id().to_string());
    }
}
