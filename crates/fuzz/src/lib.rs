#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod seeds;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use nef_cloud::Frame;
use nef_curves::CurveSet;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

pub use seeds::seeds;

/// Every input format nef parses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Target {
    /// PLY point clouds (`nef_cloud::read_ply`).
    Ply,
    /// The ABC mesh's OBJ vertices (`nef_data::gt::read_obj_vertices`).
    Obj,
    /// Our curve JSON (`CurveSet::read_json`).
    CurveJson,
    /// The original NEF's `curves_ctl_pts` record.
    NefRecord,
    /// `transforms_train.json` of the NeRF layout, through `load_scene`.
    Transforms,
    /// `meta_data.json` of the EMAP layout, through `load_scene`.
    MetaData,
    /// The ABC features `.yml`, through `load_ground_truth` (the curves evaluated from it).
    FeaturesYml,
    /// `stats.json`, through `load_ground_truth`.
    StatsJson,
    /// Field checkpoints (`AnyField::load`).
    Checkpoint,
    /// Resumable training states (`TrainState::load`).
    TrainState,
    /// PNG images, through our edge-map and colour loaders (`image` underneath).
    Png,
    /// A COLMAP text model's `images.txt`, through `load_scene` (photographs, edge hull).
    ColmapText,
    /// A COLMAP binary model's `cameras.bin`, through `load_scene`.
    ColmapBinary,
    /// A `.projmatrix` file, through `load_scene`.
    ProjMatrix,
    /// An instant-ngp / nerfstudio `transforms.json`, through `load_scene`.
    CaptureTransforms,
    /// A NeuS / IDR `cameras.npz` (a zip of `.npy` arrays), through `load_scene`, with
    /// `image/` and `mask/`.
    CamerasNpz,
}

impl Target {
    /// Every target.
    pub const ALL: [Target; 16] = [
        Target::Ply,
        Target::Obj,
        Target::CurveJson,
        Target::NefRecord,
        Target::Transforms,
        Target::MetaData,
        Target::FeaturesYml,
        Target::StatsJson,
        Target::Checkpoint,
        Target::TrainState,
        Target::Png,
        Target::ColmapText,
        Target::ColmapBinary,
        Target::ProjMatrix,
        Target::CaptureTransforms,
        Target::CamerasNpz,
    ];

    /// The target's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Target::Ply => "ply",
            Target::Obj => "obj",
            Target::CurveJson => "curve-json",
            Target::NefRecord => "nef-record",
            Target::Transforms => "transforms",
            Target::MetaData => "meta-data",
            Target::FeaturesYml => "features-yml",
            Target::StatsJson => "stats-json",
            Target::Checkpoint => "checkpoint",
            Target::TrainState => "train-state",
            Target::Png => "png",
            Target::ColmapText => "colmap-text",
            Target::ColmapBinary => "colmap-binary",
            Target::ProjMatrix => "projmatrix",
            Target::CaptureTransforms => "capture-transforms",
            Target::CamerasNpz => "cameras-npz",
        }
    }

    /// The target called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Runs inputs through one target's parser. File-based parsers read the input from a scratch
/// folder that holds the other files they need (tiny images, a ground-truth folder).
#[derive(Debug)]
pub struct Harness {
    target: Target,
    dir: tempfile::TempDir,
    /// Where the input is written for file-based targets.
    input_path: PathBuf,
}

impl Harness {
    /// A harness for `target`; `data` is the shared data folder (seed files for the scratch
    /// folder come from it when given).
    pub fn new(target: Target, data: Option<&Path>) -> Result<Self> {
        // In memory where the system has a tmpfs: file-based targets write every input.
        let shm = Path::new("/dev/shm");
        let dir = if shm.is_dir() {
            tempfile::tempdir_in(shm)
        } else {
            tempfile::tempdir()
        }
        .context("creating the scratch folder")?;
        let input_path = seeds::prepare_scratch(target, dir.path(), data)?;
        Ok(Self {
            target,
            dir,
            input_path,
        })
    }

    /// The scratch folder.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Parses `input`; returns whether it was accepted. Every outcome but a panic is fine
    /// (errors are what bad input gets).
    pub fn run(&self, input: &[u8]) -> bool {
        let name = "fuzz-input";
        let text = || std::str::from_utf8(input).ok();
        let write = || std::fs::write(&self.input_path, input).is_ok();
        match self.target {
            Target::Ply => nef_cloud::read_ply_from(input, Frame::World, name).is_ok(),
            Target::Obj => {
                text().is_some_and(|t| nef_data::gt::parse_obj_vertices(t, Path::new(name)).is_ok())
            }
            // An accepted set is also measured, sampled and cut into Beziers.
            Target::CurveJson => text().is_some_and(|t| {
                CurveSet::from_json_str(t, name).is_ok_and(|set| {
                    let pieces = set.to_beziers().len();
                    let samples: usize = set
                        .curves
                        .iter()
                        .map(|c| c.sample_uniform_t(16).len())
                        .sum();
                    std::hint::black_box((set.total_length(), pieces));
                    samples == 16 * set.len()
                })
            }),
            Target::NefRecord => text().is_some_and(|t| {
                CurveSet::from_nef_record_str(t, Frame::NefVoxel256, name).is_ok()
            }),
            Target::Transforms
            | Target::MetaData
            | Target::ColmapText
            | Target::ColmapBinary
            | Target::ProjMatrix
            | Target::CaptureTransforms
            | Target::CamerasNpz => {
                let opts = nef_data::LoadOptions {
                    load_alpha: true,
                    edges: nef_data::EdgeMaps::Auto(nef_data::EdgeDetector::default()),
                    ..nef_data::LoadOptions::default()
                };
                write()
                    && nef_data::load_scene(self.dir.path(), &opts)
                        .is_ok_and(|s| s.require_views(nef_data::MIN_VIEWS).is_ok())
            }
            Target::FeaturesYml | Target::StatsJson => {
                write()
                    && match nef_data::gt::load_ground_truth(self.dir.path().join("gt"), None) {
                        Ok(nef_data::gt::GroundTruthSource::Abc(g)) => {
                            !g.vertices_world().is_empty()
                        }
                        _ => false,
                    }
            }
            Target::Checkpoint => write() && nef_field::AnyField::load(&self.input_path).is_ok(),
            Target::TrainState => write() && nef_render::TrainState::load(&self.input_path).is_ok(),
            Target::Png => {
                write() && {
                    let a = nef_data::load_edge_map(&self.input_path).is_ok();
                    let b = nef_data::load_rgb(&self.input_path).is_ok();
                    a && b
                }
            }
        }
    }
}

/// Seeded mutations of seed inputs: bit flips, random and boundary bytes, numbers that
/// parsers mishandle, inserted, deleted, duplicated and spliced ranges, truncation.
#[derive(Debug)]
pub struct Mutator {
    rng: Pcg64,
}

/// Tokens that often break parsers of text formats.
const TOKENS: &[&[u8]] = &[
    b"-1",
    b"0",
    b"1e308",
    b"-1e308",
    b"1e-320",
    b"NaN",
    b"nan",
    b"inf",
    b"-inf",
    b"4294967295",
    b"4294967296",
    b"18446744073709551615",
    b"18446744073709551616",
    b"9223372036854775807",
    b"2147483648",
    b"1073741824",
    b"99999999999999999999",
    b"null",
    b"[]",
    b"{}",
    b"\"\"",
    b"[[",
    b"]]",
    b",",
    b":",
    b"\n",
    b"- ",
    b"true",
    b"\xff\xfe",
    b"1000000000",
];

/// Little-endian integers that break binary length fields.
const WORDS: &[u64] = &[
    0,
    1,
    0x7f,
    0xff,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    1 << 40,
    u64::MAX,
    u64::MAX / 2,
];

impl Mutator {
    /// A mutator whose choices follow `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Pcg64::seed_from_u64(seed),
        }
    }

    /// Writes into `out` one mutation of one of `seeds` (1 to 4 edits).
    pub fn mutate(&mut self, seeds: &[Vec<u8>], out: &mut Vec<u8>) {
        out.clear();
        if seeds.is_empty() {
            return;
        }
        let base = &seeds[self.rng.random_range(0..seeds.len())];
        out.extend_from_slice(base);
        let edits = self.rng.random_range(1..=4);
        for _ in 0..edits {
            self.edit(seeds, out);
        }
    }

    fn pos(&mut self, len: usize) -> usize {
        if len == 0 {
            0
        } else {
            // Headers matter most: bias toward the start half of the time.
            if self.rng.random_bool(0.5) {
                self.rng.random_range(0..len.min(256))
            } else {
                self.rng.random_range(0..len)
            }
        }
    }

    fn edit(&mut self, seeds: &[Vec<u8>], out: &mut Vec<u8>) {
        let len = out.len();
        match self.rng.random_range(0..10) {
            0 if len > 0 => {
                let i = self.pos(len);
                out[i] ^= 1 << self.rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = self.pos(len);
                out[i] = self.rng.random();
            }
            2 => {
                let i = self.pos(len);
                let t = TOKENS[self.rng.random_range(0..TOKENS.len())];
                // Replace a number-like run at i, or insert.
                let end = (i..len)
                    .find(|&k| !matches!(out[k], b'0'..=b'9' | b'.' | b'-' | b'e' | b'+'))
                    .unwrap_or(len);
                out.splice(i..end.max(i), t.iter().copied());
            }
            3 if len >= 8 => {
                let i = self.pos(len - 7).min(len - 8);
                let w = WORDS[self.rng.random_range(0..WORDS.len())];
                out[i..i + 8].copy_from_slice(&w.to_le_bytes());
            }
            4 if len >= 4 => {
                let i = self.pos(len - 3).min(len - 4);
                let w = WORDS[self.rng.random_range(0..WORDS.len())] as u32;
                out[i..i + 4].copy_from_slice(&w.to_le_bytes());
            }
            5 if len > 0 => {
                let a = self.pos(len);
                let b = (a + self.rng.random_range(1..=64)).min(len);
                out.drain(a..b);
            }
            6 if len > 0 => {
                let a = self.pos(len);
                let b = (a + self.rng.random_range(1..=64)).min(len);
                let chunk: Vec<u8> = out[a..b].to_vec();
                let at = self.pos(len);
                out.splice(at..at, chunk);
            }
            7 => {
                let other = &seeds[self.rng.random_range(0..seeds.len())];
                if !other.is_empty() {
                    let a = self.rng.random_range(0..other.len());
                    let b = (a + self.rng.random_range(1..=256)).min(other.len());
                    let at = self.pos(len);
                    let end = (at + (b - a)).min(len);
                    out.splice(at..end, other[a..b].iter().copied());
                }
            }
            8 if len > 1 => {
                let cut = self.rng.random_range(0..len);
                out.truncate(cut);
            }
            _ => {
                let at = self.pos(len);
                let n = self.rng.random_range(1..=16);
                let bytes: Vec<u8> = (0..n).map(|_| self.rng.random()).collect();
                out.splice(at..at, bytes);
            }
        }
    }
}

/// What a campaign found.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Inputs run.
    pub inputs: usize,
    /// Inputs the parser accepted.
    pub accepted: usize,
    /// Inputs that panicked.
    pub panics: Vec<Vec<u8>>,
    /// Inputs that took longer than the time limit, with their seconds.
    pub slow: Vec<(Vec<u8>, f64)>,
    /// Inputs that made an allocation above the limit, with its size.
    pub big_allocations: Vec<(Vec<u8>, usize)>,
    /// The slowest input's seconds.
    pub slowest: f64,
    /// The largest single allocation of any input, bytes.
    pub largest_allocation: usize,
    /// Seconds the campaign took.
    pub seconds: f64,
}

/// Limits a campaign checks each input against.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Seconds one input may take.
    pub seconds: f64,
    /// Bytes one allocation may take.
    pub allocation: usize,
}

impl Default for Limits {
    /// 1 s and 1 GiB.
    fn default() -> Self {
        Self {
            seconds: 1.0,
            allocation: 1 << 30,
        }
    }
}

/// Runs `inputs` mutated inputs (and the seeds themselves first) through `target`.
/// `largest_allocation` returns the largest single allocation since its last call and resets
/// it (a global allocator of the caller's keeps it; `|| 0` checks nothing).
pub fn campaign(
    target: Target,
    inputs: usize,
    seed: u64,
    data: Option<&Path>,
    limits: Limits,
    largest_allocation: &dyn Fn() -> usize,
) -> Result<Report> {
    let harness = Harness::new(target, data)?;
    let corpus = seeds(target, data)?;
    let mut mutator = Mutator::new(seed ^ (target as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let mut report = Report::default();
    let start = Instant::now();
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut input = Vec::new();
    for k in 0..corpus.len() + inputs {
        if k < corpus.len() {
            input.clone_from(&corpus[k]);
        } else {
            mutator.mutate(&corpus, &mut input);
        }
        largest_allocation();
        let t = Instant::now();
        let ok = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| harness.run(&input)));
        report.accepted += usize::from(matches!(ok, Ok(true)));
        let secs = t.elapsed().as_secs_f64();
        let alloc = largest_allocation();
        report.inputs += 1;
        report.slowest = report.slowest.max(secs);
        report.largest_allocation = report.largest_allocation.max(alloc);
        if ok.is_err() {
            report.panics.push(input.clone());
        }
        if secs > limits.seconds {
            report.slow.push((input.clone(), secs));
        }
        if alloc > limits.allocation {
            report.big_allocations.push((input.clone(), alloc));
        }
    }
    std::panic::set_hook(quiet);
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// The inputs saved under `dir/<target>/` (regressions: inputs that once failed).
pub fn saved_inputs(dir: &Path, target: Target) -> Result<Vec<(PathBuf, Vec<u8>)>> {
    let d = dir.join(target.name());
    let Ok(entries) = std::fs::read_dir(&d) else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for e in entries {
        let p = e
            .with_context(|| format!("listing {}", d.display()))?
            .path();
        if p.is_file() {
            let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
            out.push((p, bytes));
        }
    }
    out.sort();
    Ok(out)
}

/// Saves a failing input under `dir/<target>/<kind>-<hash>.bin`; returns its path.
pub fn save_input(dir: &Path, target: Target, kind: &str, input: &[u8]) -> Result<PathBuf> {
    let d = dir.join(target.name());
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in input {
        h = (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3);
    }
    let p = d.join(format!("{kind}-{h:016x}.bin"));
    nef_io::write_atomic(&p, |w| w.write_all(input))?;
    Ok(p)
}
