//! Output folders that appear whole or not at all.

use std::path::{Path, PathBuf};

use crate::IoError;

/// A hidden folder beside an output folder that receives every output file; [`commit`]
/// moves them into the output folder, and dropping it uncommitted removes it, so a failed run
/// leaves no half-written output behind.
///
/// [`commit`]: StagedDir::commit
#[derive(Debug)]
pub struct StagedDir {
    dir: PathBuf,
    out: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Creates `.NAME.partial-PID` beside the output folder `out` (which need not exist yet).
    ///
    /// # Errors
    /// An [`IoError`] naming `out` when it exists and is not a folder, or when its parent
    /// folder cannot hold the staging folder (missing, read-only).
    pub fn new(out: impl AsRef<Path>) -> Result<Self, IoError> {
        let out = out.as_ref();
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if out.exists() && !out.is_dir() {
            return Err(IoError::new(
                out,
                std::io::Error::other("exists and is not a folder"),
            ));
        }
        let dir = parent.join(format!(".{name}.partial-{}", std::process::id()));
        // The user named `out`, so the message does too (with the reason).
        std::fs::create_dir_all(&dir).map_err(|e| {
            IoError::new(
                out,
                std::io::Error::new(
                    e.kind(),
                    format!(
                        "cannot create the output folder in {}: {e}",
                        parent.display()
                    ),
                ),
            )
        })?;
        Ok(Self {
            dir,
            out: out.to_path_buf(),
            committed: false,
        })
    }

    /// Where an output file is staged.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// The staging folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The output folder.
    pub fn output(&self) -> &Path {
        &self.out
    }

    /// The names of the staged files (hidden ones left out), sorted.
    pub fn names(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.dir)
            .map(|it| {
                it.filter_map(Result::ok)
                    .filter_map(|e| e.file_name().to_str().map(str::to_string))
                    .filter(|n| !n.starts_with('.'))
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }

    /// Moves every staged file into the output folder (created if needed), replacing files of
    /// the same name, and removes the staging folder.
    ///
    /// # Errors
    /// An [`IoError`] naming the output folder or file that could not be written.
    pub fn commit(mut self) -> Result<(), IoError> {
        std::fs::create_dir_all(&self.out).map_err(|e| IoError::new(&self.out, e))?;
        for name in self.names() {
            let to = self.out.join(&name);
            std::fs::rename(self.dir.join(&name), &to).map_err(|e| IoError::new(&to, e))?;
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        self.committed = true;
        Ok(())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commit_moves_files_and_drop_cleans_up() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let s = StagedDir::new(&out).unwrap();
        std::fs::write(s.path("a.txt"), "a").unwrap();
        std::fs::write(s.path(".hidden"), "h").unwrap();
        assert_eq!(s.names(), vec!["a.txt"]);
        let staged = s.dir().to_path_buf();
        s.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "a");
        assert!(!staged.exists());
        let s = StagedDir::new(&out).unwrap();
        std::fs::write(s.path("b.txt"), "b").unwrap();
        let staged = s.dir().to_path_buf();
        drop(s);
        assert!(!staged.exists() && !out.join("b.txt").exists());
    }

    #[test]
    fn errors_name_the_output_folder() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let e = StagedDir::new(&file).unwrap_err();
        assert_eq!(e.path, file);
        let nested = file.join("out");
        let e = StagedDir::new(&nested).unwrap_err();
        assert_eq!(e.path, nested);
        assert!(!e.to_string().contains("partial"), "{e}");
    }
}
