//! Atomic file output.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::IoError;

/// Writes a file atomically: `f` writes into a temporary file in the same
/// folder as `path`, which is then renamed over `path`.
///
/// Readers therefore see either the old file or the complete new one, never a
/// partial file, even if `f` fails or the process dies mid-write. On any error
/// the temporary file is removed and `path` is left untouched. The data is not
/// fsynced (an atomic rename is enough for our outputs; durability against
/// power loss is not a goal).
///
/// The writer handed to `f` is buffered; `f` need not flush it.
///
/// # Errors
/// An [`IoError`] naming `path` when the temporary file cannot be created,
/// `f` fails, or the rename fails (for example when `path` is a folder).
///
/// # Example
/// ```
/// use std::io::Write;
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("hello.txt");
/// nef_io::write_atomic(&path, |w| w.write_all(b"hello\n")).unwrap();
/// assert_eq!(std::fs::read_to_string(&path).unwrap(), "hello\n");
/// ```
pub fn write_atomic(
    path: impl AsRef<Path>,
    f: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), IoError> {
    let path = path.as_ref();
    let err = |e| IoError::new(path, e);
    let file_name = path.file_name().ok_or_else(|| {
        err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "output path has no file name",
        ))
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let (tmp_path, file) = create_temp(dir, file_name).map_err(err)?;
    let result = (|| {
        let mut w = BufWriter::new(file);
        f(&mut w)?;
        w.into_inner().map_err(io::IntoInnerError::into_error)?;
        fs::rename(&tmp_path, path)
    })();
    if let Err(e) = result {
        // Best effort: the original error matters more than a failed cleanup.
        let _ = fs::remove_file(&tmp_path);
        return Err(err(e));
    }
    Ok(())
}

/// Creates a fresh hidden temp file `.NAME.PID.N.tmp` next to the target.
/// `create_new` makes concurrent writers (threads or processes) pick
/// distinct names instead of clobbering each other's temp files.
fn create_temp(dir: &Path, file_name: &std::ffi::OsStr) -> io::Result<(PathBuf, File)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let pid = std::process::id();
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut name = std::ffi::OsString::from(".");
        name.push(file_name);
        name.push(format!(".{pid}.{n}.tmp"));
        let tmp = dir.join(name);
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn replaces_existing_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        fs::write(&p, "old").unwrap();
        write_atomic(&p, |w| w.write_all(b"new")).unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(entries(dir.path()), vec!["out.txt"]);
    }

    #[test]
    fn failure_leaves_old_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        fs::write(&p, "old").unwrap();
        let e = write_atomic(&p, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("boom"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("out.txt"), "{e}");
        assert!(e.to_string().contains("boom"), "{e}");
        assert_eq!(fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(entries(dir.path()), vec!["out.txt"]);
    }

    #[test]
    fn missing_folder_and_folder_target_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no/such/dir/out.txt");
        let e = write_atomic(&p, |w| w.write_all(b"x")).unwrap_err();
        assert_eq!(e.path, p);
        let sub = dir.path().join("sub");
        fs::create_dir(&sub).unwrap();
        assert!(write_atomic(&sub, |w| w.write_all(b"x")).is_err());
        assert_eq!(entries(dir.path()), vec!["sub"]);
    }
}
