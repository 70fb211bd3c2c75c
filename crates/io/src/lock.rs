//! One writer per output folder.

use std::fs::{File, OpenOptions, TryLockError};
use std::path::{Path, PathBuf};

use crate::IoError;

/// An exclusive lock on an output folder, held while a run writes it: the lock file
/// `.NAME.lock` beside the folder, locked by the operating system (so a killed run's lock
/// goes with its process). The file itself stays, empty, for the next run to lock.
#[derive(Debug)]
pub struct OutputLock {
    _file: File,
    path: PathBuf,
}

impl OutputLock {
    /// Locks `out`, or fails at once when another process holds it. Missing parent
    /// folders of `out` are created (`-o runs/today/nut` on a fresh machine).
    ///
    /// # Errors
    /// An [`IoError`] naming `out` when another run holds the lock, or when the lock file
    /// cannot be created (a parent folder cannot be created, or is read-only).
    pub fn acquire(out: impl AsRef<Path>) -> Result<Self, IoError> {
        let out = out.as_ref();
        let path = beside(out, "lock");
        if let Some(parent) = path.parent()
            && !parent.is_dir()
        {
            std::fs::create_dir_all(parent).map_err(|e| {
                explained(
                    out,
                    &e,
                    format!("cannot create the folder {}", parent.display()),
                )
            })?;
        }
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| {
                explained(
                    out,
                    &e,
                    format!("cannot create the lock file {}", path.display()),
                )
            })?;
        match file.try_lock() {
            Ok(()) => Ok(Self { _file: file, path }),
            Err(TryLockError::WouldBlock) => Err(IoError::new(
                out,
                std::io::Error::new(
                    std::io::ErrorKind::WouldBlock,
                    format!(
                        "another nef run is writing this output folder (it holds {}); wait \
                         for it or choose another -o",
                        path.display()
                    ),
                ),
            )),
            Err(TryLockError::Error(e)) => Err(IoError::new(&path, e)),
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// An [`IoError`] naming `out`, of `e`'s kind, that says `what` failed and why.
fn explained(out: &Path, e: &std::io::Error, what: String) -> IoError {
    IoError::new(out, std::io::Error::new(e.kind(), format!("{what}: {e}")))
}

/// `.NAME.what` beside `out`.
pub(crate) fn beside(out: &Path, what: &str) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    parent.join(format!(".{name}.{what}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_fails_at_once_and_a_dropped_one_frees() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let a = OutputLock::acquire(&out).unwrap();
        let e = OutputLock::acquire(&out).unwrap_err();
        assert_eq!(e.path, out);
        assert!(e.to_string().contains("another nef run"), "{e}");
        assert!(a.path().ends_with(".out.lock"));
        drop(a);
        OutputLock::acquire(&out).unwrap();
        // Missing parents are made (a fresh clone has no `out/` for `nef demo`)...
        let deep = d.path().join("no/such/out");
        let l = OutputLock::acquire(&deep).unwrap();
        assert!(l.path().is_file() && d.path().join("no/such").is_dir());
        // ...unless one of them is a file.
        std::fs::write(d.path().join("file"), "x").unwrap();
        let e = OutputLock::acquire(d.path().join("file/out")).unwrap_err();
        assert!(e.to_string().contains("cannot create the folder"), "{e}");
    }
}
