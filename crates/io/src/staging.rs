//! Output folders that appear whole or not at all.

use std::path::{Path, PathBuf};

use crate::IoError;
use crate::lock::{OutputLock, beside};

/// A hidden folder beside an output folder that receives every output file, while the
/// output folder is locked ([`OutputLock`]) against other runs. [`commit`] puts the files in
/// place with renames, so the output folder is at every moment either the old one or the
/// complete new one; dropping it uncommitted keeps the staging folder only if asked to
/// ([`StagedDir::keep_on_failure`]), so that a resumed run can continue from it.
///
/// The staging folder is `.NAME.partial` beside the output folder `NAME`. Files whose names
/// start with a dot are the run's own (resumable state) and are removed before the commit.
///
/// [`commit`]: StagedDir::commit
#[derive(Debug)]
pub struct StagedDir {
    dir: PathBuf,
    out: PathBuf,
    committed: bool,
    keep: bool,
    resumed: bool,
    ours: fn(&str) -> bool,
    _lock: OutputLock,
}

impl StagedDir {
    /// Locks `out` and creates its staging folder, empty. With `resume`, the staging folder a
    /// killed run left is kept as it is instead ([`StagedDir::resumed`] says whether there
    /// was one).
    ///
    /// # Errors
    /// An [`IoError`] naming `out` when another run holds it, when it exists and is not a
    /// folder, or when its parent folder cannot hold the staging folder.
    pub fn new(out: impl AsRef<Path>, resume: bool) -> Result<Self, IoError> {
        let out = out.as_ref();
        if out.exists() && !out.is_dir() {
            return Err(IoError::new(
                out,
                std::io::Error::other("exists and is not a folder"),
            ));
        }
        let lock = OutputLock::acquire(out)?;
        let dir = beside(out, "partial");
        let resumed = resume && dir.is_dir();
        if !resumed && dir.exists() {
            // A killed run's leftovers: this run starts afresh (the lock says nobody else
            // is using them).
            std::fs::remove_dir_all(&dir).map_err(|e| IoError::new(&dir, e))?;
        }
        // The user named `out`, so the message does too (with the reason).
        std::fs::create_dir_all(&dir).map_err(|e| {
            IoError::new(
                out,
                std::io::Error::new(
                    e.kind(),
                    format!("cannot create the output folder beside it: {e}"),
                ),
            )
        })?;
        Ok(Self {
            dir,
            out: out.to_path_buf(),
            committed: false,
            keep: false,
            resumed,
            ours: |_| false,
            _lock: lock,
        })
    }

    /// Says which file names are this kind of run's outputs: on commit, such files of the
    /// old output folder that this run did not write (a previous run's `field.nef`, say)
    /// are removed rather than kept beside the new ones.
    pub fn set_outputs(&mut self, ours: fn(&str) -> bool) {
        self.ours = ours;
    }

    /// Whether a killed run's staging folder was found and kept.
    pub fn resumed(&self) -> bool {
        self.resumed
    }

    /// Keep the staging folder when this run fails, for `--resume`.
    pub fn keep_on_failure(&mut self, keep: bool) {
        self.keep = keep;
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
        let mut v: Vec<String> = entries(&self.dir)
            .into_iter()
            .filter(|n| !n.starts_with('.'))
            .collect();
        v.sort();
        v
    }

    /// Puts the staged files in place: the run's hidden files are removed, then the staging
    /// folder is renamed to the output folder. An existing output folder is first renamed
    /// aside (`.NAME.old`); the files in it that this run did not write and that are not
    /// outputs of its kind ([`StagedDir::set_outputs`]) are moved back (a user's own files),
    /// and the rest is removed.
    ///
    /// # Errors
    /// An [`IoError`] naming the folder or file that could not be renamed or removed.
    pub fn commit(mut self) -> Result<(), IoError> {
        for name in entries(&self.dir) {
            if name.starts_with('.') {
                let p = self.dir.join(&name);
                let removed = if p.is_dir() {
                    std::fs::remove_dir_all(&p)
                } else {
                    std::fs::remove_file(&p)
                };
                removed.map_err(|e| IoError::new(&p, e))?;
            }
        }
        let old = beside(&self.out, "old");
        let had_output = self.out.exists();
        if had_output {
            if old.exists() {
                std::fs::remove_dir_all(&old).map_err(|e| IoError::new(&old, e))?;
            }
            std::fs::rename(&self.out, &old).map_err(|e| IoError::new(&self.out, e))?;
        }
        std::fs::rename(&self.dir, &self.out).map_err(|e| IoError::new(&self.out, e))?;
        self.committed = true;
        if had_output {
            for name in entries(&old) {
                let to = self.out.join(&name);
                if !to.exists() && !(self.ours)(&name) {
                    std::fs::rename(old.join(&name), &to).map_err(|e| IoError::new(&to, e))?;
                }
            }
            std::fs::remove_dir_all(&old).map_err(|e| IoError::new(&old, e))?;
        }
        Ok(())
    }
}

/// The entry names of a folder (none when it cannot be read).
fn entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|it| {
            it.filter_map(Result::ok)
                .filter_map(|e| e.file_name().to_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed && !self.keep {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commit_replaces_the_output_and_keeps_foreign_files() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let s = StagedDir::new(&out, false).unwrap();
        std::fs::write(s.path("a.txt"), "a").unwrap();
        std::fs::write(s.path(".state"), "h").unwrap();
        assert_eq!(s.names(), vec!["a.txt"]);
        let staged = s.dir().to_path_buf();
        s.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "a");
        assert!(!out.join(".state").exists() && !staged.exists());
        // A second run replaces a.txt, keeps the user's notes.txt, drops the first run's
        // output it does not write again, and leaves nothing aside.
        std::fs::write(out.join("notes.txt"), "mine").unwrap();
        std::fs::write(out.join("field.nef"), "old").unwrap();
        let mut s = StagedDir::new(&out, false).unwrap();
        s.set_outputs(|n| n == "field.nef");
        std::fs::write(s.path("a.txt"), "new").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "new");
        assert_eq!(
            std::fs::read_to_string(out.join("notes.txt")).unwrap(),
            "mine"
        );
        assert!(!out.join("field.nef").exists());
        assert!(!d.path().join(".out.old").exists());
        // Dropped uncommitted: the staging folder goes, unless kept for a resume.
        let s = StagedDir::new(&out, false).unwrap();
        std::fs::write(s.path("b.txt"), "b").unwrap();
        let staged = s.dir().to_path_buf();
        drop(s);
        assert!(!staged.exists() && !out.join("b.txt").exists());
        let mut s = StagedDir::new(&out, false).unwrap();
        s.keep_on_failure(true);
        std::fs::write(s.path(".state"), "s").unwrap();
        drop(s);
        let s = StagedDir::new(&out, true).unwrap();
        assert!(s.resumed());
        assert_eq!(std::fs::read_to_string(s.path(".state")).unwrap(), "s");
        drop(s);
        // Without --resume a leftover staging folder is cleared.
        let s = StagedDir::new(&out, false).unwrap();
        assert!(!s.resumed() && !s.path(".state").exists());
    }

    #[test]
    fn a_locked_output_is_refused_and_errors_name_the_output_folder() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let s = StagedDir::new(&out, false).unwrap();
        let e = StagedDir::new(&out, false).unwrap_err();
        assert!(e.to_string().contains("another nef run"), "{e}");
        drop(s);
        let file = d.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let e = StagedDir::new(&file, false).unwrap_err();
        assert_eq!(e.path, file);
        let nested = file.join("out");
        let e = StagedDir::new(&nested, false).unwrap_err();
        assert_eq!(e.path, nested);
        assert!(!e.to_string().contains("partial"), "{e}");
    }
}
