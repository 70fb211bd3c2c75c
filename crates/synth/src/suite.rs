//! Benchmark suite files: a list of object spec files with subset flags.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{GeneratedScene, ObjectSpec, RenderOptions, SynthError, build, generate_cached};

/// Format name of suite files.
pub const SUITE_FORMAT: &str = "nef-synth-suite";

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteFile {
    #[serde(default)]
    format: Option<String>,
    name: String,
    #[serde(default)]
    render: RenderOptions,
    objects: Vec<EntryFile>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryFile {
    file: String,
    #[serde(default)]
    line_only: bool,
}

/// One object of a suite.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteEntry {
    /// The spec file it was read from.
    pub file: PathBuf,
    /// The object.
    pub spec: ObjectSpec,
    /// Marked as belonging to the line-only subset (only straight sharp edges).
    pub line_only: bool,
}

/// A generated scene of a suite, as `nef synth --json` lists it and `cargo xtask eval`
/// reads it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteScene {
    /// The object's name.
    pub name: String,
    /// The scene folder (ABC-NEF layout).
    pub dir: PathBuf,
    /// Whether the object has only straight sharp edges.
    pub line_only: bool,
}

/// A benchmark suite: named objects and the render options to generate them with.
#[derive(Debug, Clone, PartialEq)]
pub struct Suite {
    /// Suite name.
    pub name: String,
    /// Render options (ABC-NEF defaults unless the file overrides some).
    pub render: RenderOptions,
    /// The objects, in file order.
    pub objects: Vec<SuiteEntry>,
}

impl Suite {
    /// Reads a suite file: `{"format": "nef-synth-suite", "name": ..., "render": {...},
    /// "objects": [{"file": "objects/box.json", "line_only": true}, ...]}`, spec paths
    /// relative to the suite file. Object names must be unique.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, SynthError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| SynthError::io(path, e))?;
        let parse = |detail: String| SynthError::Parse {
            path: path.to_path_buf(),
            detail,
        };
        let f: SuiteFile = serde_json::from_str(&text).map_err(|e| parse(e.to_string()))?;
        if let Some(fmt) = &f.format
            && fmt != SUITE_FORMAT
        {
            return Err(parse(format!(
                "format must be \"{SUITE_FORMAT}\", got \"{fmt}\""
            )));
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let mut names = HashSet::new();
        let mut objects = Vec::with_capacity(f.objects.len());
        for (k, e) in f.objects.iter().enumerate() {
            let file = base.join(&e.file);
            let spec = ObjectSpec::read_json(&file)?;
            if !names.insert(spec.name.clone()) {
                return Err(parse(format!(
                    "object {k} ({}) repeats the name `{}`",
                    e.file, spec.name
                )));
            }
            objects.push(SuiteEntry {
                file,
                spec,
                line_only: e.line_only,
            });
        }
        Ok(Self {
            name: f.name,
            render: f.render,
            objects,
        })
    }

    /// Builds every object and checks that its `line_only` mark matches its curves.
    pub fn check(&self) -> Result<(), SynthError> {
        for e in &self.objects {
            let obj = build(&e.spec)?;
            if obj.is_line_only() != e.line_only {
                return Err(SynthError::Parse {
                    path: e.file.clone(),
                    detail: format!(
                        "object `{}` is marked line_only = {} but its curves say {}",
                        e.spec.name,
                        e.line_only,
                        obj.is_line_only()
                    ),
                });
            }
        }
        Ok(())
    }

    /// The line-only subset.
    pub fn line_only(&self) -> impl Iterator<Item = &SuiteEntry> {
        self.objects.iter().filter(|e| e.line_only)
    }

    /// Generates (or reuses) every scene under `cache_root` with `opts`.
    pub fn generate_all(
        &self,
        opts: &RenderOptions,
        cache_root: &Path,
    ) -> Result<Vec<GeneratedScene>, SynthError> {
        self.objects
            .iter()
            .map(|e| generate_cached(&e.spec, opts, cache_root))
            .collect()
    }
}
