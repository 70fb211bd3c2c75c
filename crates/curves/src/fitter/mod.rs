//! The curve fitter: 3D edge points in, parametric curves out.
//!
//! The method follows the original NEF fitter (paper section 3.2) in two
//! stages, with extras around it (each measured, see
//! `docs/curve-fitting.md`):
//!
//! 1. **thinning** (optional, off by default): move every point onto the
//!    local centreline of the tube the edge points form;
//! 2. **stage 1, fit and drop**: find one line at a time, delete the points
//!    it explains, keep it if it explained enough of them; either the
//!    original initialisation (a point at the centroid of the remaining
//!    points, then 400 Adam steps on a chamfer loss) or a data-driven one
//!    (the best PCA line grown from a few random seeds, no Adam steps);
//! 3. **stage 2, joint refinement**: every line becomes a cubic Bezier and
//!    all of them are optimised together with Adam against all points
//!    (chamfer loss on noisy samples plus an attraction between nearby curve
//!    ends); by default against the points averaged on a grid of 1.5
//!    spacings (weighted), which is faster and as good;
//! 4. **clean-up** (on by default): split curves at sharp corners and cut
//!    off hooks, drop curves with too little support and near-duplicates,
//!    cut back ends that share a tube with a better supported curve, snap
//!    ends that meet (or that stop short of what lies ahead) into shared
//!    [`Junction`](crate::Junction)s, merge smooth chains into fewer cubics
//!    and turn cubics into lines where the points do not tell them apart,
//!    with a last joint refinement in which every junction stays one point.
//!
//! All lengths of the configuration are multiples of the **point spacing**
//! (by default the median nearest-neighbour distance of the input), so the
//! fitter behaves the same at any scale and on points that are not on a
//! grid: internally the points are centred and divided by the spacing. The
//! original's constants were given in voxels of its 256 grid, whose points
//! are one voxel apart: they carry over unchanged.
//!
//! Gradients are written by hand: a curve sample's chamfer term pulls it
//! along the unit vector from its nearest point, a point's term pushes its
//! nearest sample the other way, and both reach the control points through
//! the Bernstein basis. Nearest neighbours come from uniform grids searched
//! shell by shell, one over the points and one over the moving samples
//! rebuilt at every step by a radix sort, with k-d trees for the rare
//! queries far from both; both cores work through rayon.
//!
//! Every random choice is drawn from generators seeded by
//! [`FitConfig::seed`] and split into independent streams per stage and
//! step, and every reduction runs in a fixed order, so the result does not
//! depend on the number of threads.

mod arcs;
mod chains;
mod cleanup;
mod creases;
mod geom;
mod index;
mod lines;
mod optim;
mod stage1;
mod stage2;
mod thin;

use std::time::{Duration, Instant};

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::{Curve, CurveEnd, CurveError, CurveSet, End, Junction, KindCounts};
use index::P3;

/// Something that turns 3D edge points (world frame) into curves. The
/// default implementation is [`NefFitter`]; other fitters slot in wherever a
/// `&dyn CurveFitter` is taken (`nef_pipeline::reconstruct_with`).
pub trait CurveFitter {
    /// Fits curves to `points`, reporting progress to `progress` (on the
    /// calling thread; a fitter may report nothing). A fitter that does not
    /// measure some of [`FitStats`] leaves them at their defaults.
    ///
    /// # Errors
    /// Whatever the fitter refuses: see [`fit`] for the default one.
    fn fit(
        &self,
        points: &[Point3<f64>],
        progress: &mut dyn FnMut(FitProgress),
    ) -> Result<FitOutput, CurveError>;
}

/// The default fitter: [`fit`] with a configuration.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NefFitter {
    /// The settings.
    pub config: FitConfig,
}

impl NefFitter {
    /// A fitter with the given settings.
    pub fn new(config: FitConfig) -> Self {
        Self { config }
    }
}

impl CurveFitter for NefFitter {
    fn fit(
        &self,
        points: &[Point3<f64>],
        progress: &mut dyn FnMut(FitProgress),
    ) -> Result<FitOutput, CurveError> {
        fit_with_progress(points, &self.config, progress)
    }
}

/// All settings of the fitter. Lengths are in multiples of the point
/// spacing; see the module documentation.
///
/// [`FitConfig::default`] is the best setting measured (see
/// `docs/curve-fitting.md`); [`FitConfig::original`] reproduces the original
/// NEF fitter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// Seed of every random choice: the same seed gives the same curves.
    pub seed: u64,
    /// The point spacing in world units; `None` estimates it as the median
    /// distance from a point to its nearest distinct neighbour.
    pub spacing: Option<f64>,
    /// Thinning before fitting; `None` fits the points as they are.
    pub thinning: Option<ThinningConfig>,
    /// Stage 1: fit and drop lines.
    pub stage1: Stage1Config,
    /// Stage 2: joint refinement of cubics.
    pub stage2: Stage2Config,
    /// Clean-up after stage 2; `None` returns stage 2's cubics as they are.
    pub cleanup: Option<CleanupConfig>,
}

/// Thinning: project each point onto the principal line of its neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThinningConfig {
    /// Neighbourhood radius (spacings); about the tube's radius or more.
    pub radius: f64,
    /// Rounds of projection.
    pub iterations: usize,
}

/// How stage 1 starts each line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum LineInit {
    /// The original: both ends at the centroid of the remaining points,
    /// then [`Stage1Config::steps`] Adam steps against all remaining points.
    Centroid,
    /// Data-driven: the best of `candidates` lines grown from random seeds
    /// (the PCA line of a seed's neighbourhood, then the PCA line of the run
    /// of points along it), polished by [`Stage1Config::steps`] Adam steps
    /// against the points near it.
    Ransac {
        /// Seeds tried per line.
        candidates: usize,
        /// Neighbourhood radius of a seed (spacings).
        seed_radius: f64,
        /// Points this close to the line are on it (spacings).
        inlier_distance: f64,
        /// Largest gap along the line inside one run (spacings).
        max_gap: f64,
        /// A seed needs more neighbours than this within `seed_radius`
        /// (keeps isolated outliers from seeding lines).
        min_seed_neighbours: usize,
        /// Stop after this many rounds in a row without a supported line.
        max_failures: usize,
        /// A line is refused unless this fraction of its points lies within
        /// half of `inlier_distance` of it: points filling the whole search
        /// cylinder evenly (a quarter of them there) are scatter, not the
        /// tube around an edge. 0 disables the check.
        min_core: f64,
    },
}

/// How many samples each curve gets in stage 2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleCount {
    /// The same number on every curve (the original: 100).
    Fixed(usize),
    /// In proportion to the curve's initial length, clamped.
    PerLength {
        /// Samples per spacing of length.
        per_spacing: f64,
        /// Fewest samples per curve.
        min: usize,
        /// Most samples per curve.
        max: usize,
    },
}

/// Stage 1 settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stage1Config {
    /// How each line starts.
    pub init: LineInit,
    /// Most rounds (lines tried).
    pub max_rounds: usize,
    /// Adam steps per line.
    pub steps: usize,
    /// Adam learning rate (spacings).
    pub lr: f64,
    /// Weight of the curve-to-points chamfer term.
    pub gamma: f64,
    /// Uniform-t samples of a line.
    pub samples: usize,
    /// Noisy copies of each sample.
    pub copies: usize,
    /// Standard deviation of the sample noise per coordinate (spacings).
    pub noise_sigma: f64,
    /// Points within this distance of a fitted line are deleted (spacings).
    pub delete_radius: f64,
    /// A line is kept only if it deleted more points than this.
    pub min_support: usize,
    /// Stop when fewer points than this remain.
    pub stop_below: usize,
}

/// Stage 2 settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stage2Config {
    /// Adam steps.
    pub steps: usize,
    /// Learning rate at the first step (spacings).
    pub lr: f64,
    /// Learning rate at the last step (cosine decay; equal to `lr` for a
    /// constant rate, as in the original).
    pub final_lr: f64,
    /// Weight of the curve-to-points chamfer term.
    pub gamma: f64,
    /// Samples per curve.
    pub samples: SampleCount,
    /// Noisy copies of each sample.
    pub copies: usize,
    /// Standard deviation of the sample noise per coordinate (spacings).
    pub noise_sigma: f64,
    /// Weight of the endpoint attraction (per spacing of distance).
    pub endpoint_weight: f64,
    /// Only ends closer than this attract each other (spacings).
    pub endpoint_radius: f64,
    /// Whether a curve's own two ends attract each other.
    pub endpoint_same_curve: bool,
    /// Points farther than this from every curve sample are left out of the
    /// points-to-curve term (spacings); `None` keeps all (the original).
    pub truncate: Option<f64>,
    /// Average the points on a grid of this cell size (spacings) into
    /// weighted targets before stage 2: far fewer targets, almost the same
    /// loss; `None` uses every point (the original).
    pub target_cell: Option<f64>,
}

/// Clean-up settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CleanupConfig {
    /// A curve needs at least this many points whose nearest curve it is
    /// (within `support_radius`).
    pub min_support: usize,
    /// Radius of the support count (spacings).
    pub support_radius: f64,
    /// Shortest curve kept (spacings).
    pub min_length: f64,
    /// A curve is a duplicate when `duplicate_fraction` of its samples lie
    /// within this distance of a better supported curve (spacings).
    pub duplicate_distance: f64,
    /// See `duplicate_distance`.
    pub duplicate_fraction: f64,
    /// Cut back a curve's end where it runs along a better supported curve
    /// (within `trim_distance`) for longer than this (spacings), and drop a
    /// curve that does so all along; `None` never trims.
    pub trim_overlap: Option<f64>,
    /// See `trim_overlap` (spacings): about a tube's width, so that two
    /// curves sharing one tube are caught.
    pub trim_distance: f64,
    /// Split a cubic where its direction turns by more than this many
    /// degrees within `corner_window`; `None` never splits.
    pub corner_angle: Option<f64>,
    /// Arc length over which a corner's turn is measured (spacings).
    pub corner_window: f64,
    /// Curve ends this close together meet in a junction (spacings).
    pub junction_radius: f64,
    /// A free end also joins the nearest junction or curve end lying ahead
    /// of it (within 60 degrees of its direction) up to this far (spacings).
    pub join_reach: f64,
    /// Beyond `join_reach`, a free end joins what lies ahead of it up to this
    /// far (spacings) where the points run all the way there.
    #[serde(default = "default_supported_reach")]
    pub supported_reach: f64,
    /// Targets farther than `support_radius` from every curve after the
    /// merges that form a straight run of at least this many points become
    /// a line (a short edge stage 1 found no line for); `None` adds none.
    #[serde(default = "default_missed_run_points")]
    pub missed_run_points: Option<usize>,
    /// Merge two curves meeting smoothly in a two-curve junction into one
    /// cubic if that raises the mean distance of the points they explain by
    /// at most this much (spacings); `None` never merges.
    pub merge_tolerance: Option<f64>,
    /// Largest turn (degrees) at a junction that still counts as smooth.
    pub smooth_angle: f64,
    /// Replace a cubic by its chord when that raises the mean distance of
    /// the points it explains by at most this much (spacings), or when the
    /// cubic (or the arc that would replace it) strays less than one spacing
    /// from the chord; `None` keeps every curve a cubic.
    pub line_tolerance: Option<f64>,
    /// Replace a cubic that is not a line by the circular arc through its
    /// ends that fits best, when that raises the mean distance of the points
    /// it explains by at most this much (spacings), and merge arcs of one
    /// circle that meet in a two-curve junction (into a circle when they
    /// close); `None` fits no arcs.
    #[serde(default = "default_arc_tolerance")]
    pub arc_tolerance: Option<f64>,
    /// Adam steps of a final refinement that keeps junctions shared (same
    /// settings as stage 2 otherwise); 0 for none.
    pub refine_steps: usize,
    /// Learning rate of the final refinement (spacings; cosine decay to a
    /// hundredth of it).
    pub refine_lr: f64,
    /// Sample noise of the final refinement (standard deviation per
    /// coordinate, spacings); a little more than stage 2's centres the
    /// curves better in thick tubes.
    pub refine_noise: f64,
    /// Add the hidden creases of solids: where only two lines meet at a
    /// corner, the line along which the two faces beside it meet, up to
    /// where it meets another such line or the wireframe. A concave crease
    /// between faces of the same shade shows in no view, so it has no
    /// points (the inner creases of ABC 00000325's plates).
    #[serde(default = "default_hidden_creases")]
    pub hidden_creases: bool,
}

impl Default for FitConfig {
    /// The best setting measured on the original NEF's point cloud of ABC
    /// object 00000006 (see `docs/curve-fitting.md`).
    fn default() -> Self {
        Self {
            seed: 0,
            spacing: None,
            thinning: None,
            stage1: Stage1Config {
                init: LineInit::Ransac {
                    candidates: 24,
                    seed_radius: 4.0,
                    inlier_distance: 3.0,
                    max_gap: 3.0,
                    min_seed_neighbours: 5,
                    max_failures: 3,
                    min_core: 0.4,
                },
                steps: 0,
                ..Stage1Config::original()
            },
            stage2: Stage2Config {
                steps: 450,
                final_lr: 0.1,
                samples: SampleCount::Fixed(30),
                endpoint_radius: 1.0,
                target_cell: Some(1.5),
                ..Stage2Config::original()
            },
            cleanup: Some(CleanupConfig::default()),
        }
    }
}

/// The supported reach of [`CleanupConfig::default`] (spacings).
fn default_supported_reach() -> f64 {
    32.0
}

/// The missed-run size of [`CleanupConfig::default`] (points).
fn default_missed_run_points() -> Option<usize> {
    Some(12)
}

/// Whether [`CleanupConfig::default`] adds hidden creases.
fn default_hidden_creases() -> bool {
    true
}

/// The arc tolerance of [`CleanupConfig::default`] (spacings).
fn default_arc_tolerance() -> Option<f64> {
    Some(0.05)
}

impl Default for CleanupConfig {
    fn default() -> Self {
        Self {
            min_support: 20,
            support_radius: 3.0,
            min_length: 3.0,
            duplicate_distance: 2.0,
            duplicate_fraction: 0.8,
            trim_overlap: Some(14.0),
            trim_distance: 3.5,
            corner_angle: Some(30.0),
            corner_window: 12.0,
            junction_radius: 4.0,
            join_reach: 8.0,
            supported_reach: default_supported_reach(),
            missed_run_points: default_missed_run_points(),
            merge_tolerance: Some(0.1),
            smooth_angle: 35.0,
            line_tolerance: Some(0.05),
            arc_tolerance: default_arc_tolerance(),
            refine_steps: 150,
            refine_lr: 0.2,
            refine_noise: 1.0,
            hidden_creases: default_hidden_creases(),
        }
    }
}

impl Stage1Config {
    /// The original's stage 1: 100 rounds of 400 Adam steps at lr 0.5 with
    /// gamma 5, 100 samples x 5 noisy copies (variance 0.5), deletion radius
    /// 4, more than 20 deleted points to keep a line, stop below 20 points.
    pub fn original() -> Self {
        Self {
            init: LineInit::Centroid,
            max_rounds: 100,
            steps: 400,
            lr: 0.5,
            gamma: 5.0,
            samples: 100,
            copies: 5,
            noise_sigma: 0.5f64.sqrt(),
            delete_radius: 4.0,
            min_support: 20,
            stop_below: 20,
        }
    }
}

impl Stage2Config {
    /// The original's stage 2: 1000 Adam steps at lr 0.5 with gamma 1, 100
    /// samples x 5 noisy copies per curve, endpoint term 0.01 within 4.
    pub fn original() -> Self {
        Self {
            steps: 1000,
            lr: 0.5,
            final_lr: 0.5,
            gamma: 1.0,
            samples: SampleCount::Fixed(100),
            copies: 5,
            noise_sigma: 0.5f64.sqrt(),
            endpoint_weight: 0.01,
            endpoint_radius: 4.0,
            endpoint_same_curve: true,
            truncate: None,
            target_cell: None,
        }
    }
}

impl FitConfig {
    /// The original NEF fitter (paper section 3.2 and its official
    /// settings): centroid-initialised fit-and-drop lines, then 1000 steps
    /// of joint cubic refinement; no thinning, no clean-up.
    pub fn original() -> Self {
        Self {
            seed: 0,
            spacing: None,
            thinning: None,
            stage1: Stage1Config::original(),
            stage2: Stage2Config::original(),
            cleanup: None,
        }
    }

    /// The fewest points this configuration accepts: enough to keep one
    /// line.
    pub fn min_points(&self) -> usize {
        self.stage1.min_support + 1
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`CurveError::InvalidConfig`] naming the first bad setting.
    pub fn validate(&self) -> Result<(), CurveError> {
        let pos = |name: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(CurveError::config(format!(
                    "{name} must be a positive number, got {v}"
                )))
            }
        };
        let nonneg = |name: &str, v: f64| {
            if v >= 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(CurveError::config(format!(
                    "{name} must be a non-negative number, got {v}"
                )))
            }
        };
        if let Some(s) = self.spacing {
            pos("spacing", s)?;
        }
        if let Some(t) = &self.thinning {
            pos("thinning.radius", t.radius)?;
        }
        let s1 = &self.stage1;
        pos("stage1.lr", s1.lr)?;
        nonneg("stage1.gamma", s1.gamma)?;
        nonneg("stage1.noise_sigma", s1.noise_sigma)?;
        pos("stage1.delete_radius", s1.delete_radius)?;
        if s1.samples < 2 {
            return Err(CurveError::config("stage1.samples must be at least 2"));
        }
        match s1.init {
            LineInit::Centroid => {}
            LineInit::Ransac {
                seed_radius,
                inlier_distance,
                max_gap,
                ..
            } => {
                pos("stage1.init.seed_radius", seed_radius)?;
                pos("stage1.init.inlier_distance", inlier_distance)?;
                pos("stage1.init.max_gap", max_gap)?;
            }
        }
        let s2 = &self.stage2;
        pos("stage2.lr", s2.lr)?;
        pos("stage2.final_lr", s2.final_lr)?;
        nonneg("stage2.gamma", s2.gamma)?;
        nonneg("stage2.noise_sigma", s2.noise_sigma)?;
        nonneg("stage2.endpoint_weight", s2.endpoint_weight)?;
        nonneg("stage2.endpoint_radius", s2.endpoint_radius)?;
        if let Some(t) = s2.truncate {
            pos("stage2.truncate", t)?;
        }
        if let Some(t) = s2.target_cell {
            pos("stage2.target_cell", t)?;
        }
        if let SampleCount::PerLength { per_spacing, .. } = s2.samples {
            pos("stage2.samples.per_spacing", per_spacing)?;
        }
        if let Some(c) = &self.cleanup {
            pos("cleanup.support_radius", c.support_radius)?;
            nonneg("cleanup.min_length", c.min_length)?;
            nonneg("cleanup.duplicate_distance", c.duplicate_distance)?;
            nonneg("cleanup.duplicate_fraction", c.duplicate_fraction)?;
            nonneg("cleanup.trim_distance", c.trim_distance)?;
            pos("cleanup.corner_window", c.corner_window)?;
            nonneg("cleanup.junction_radius", c.junction_radius)?;
            nonneg("cleanup.join_reach", c.join_reach)?;
            nonneg("cleanup.supported_reach", c.supported_reach)?;
            nonneg("cleanup.smooth_angle", c.smooth_angle)?;
            pos("cleanup.refine_lr", c.refine_lr)?;
            nonneg("cleanup.refine_noise", c.refine_noise)?;
            if let Some(a) = c.corner_angle {
                pos("cleanup.corner_angle", a)?;
            }
            if let Some(m) = c.merge_tolerance {
                pos("cleanup.merge_tolerance", m)?;
            }
            if let Some(l) = c.line_tolerance {
                pos("cleanup.line_tolerance", l)?;
            }
            if let Some(a) = c.arc_tolerance {
                pos("cleanup.arc_tolerance", a)?;
            }
            if let Some(t) = c.trim_overlap {
                pos("cleanup.trim_overlap", t)?;
            }
        }
        Ok(())
    }
}

/// Progress reports of [`fit_with_progress`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FitProgress {
    /// Thinning started.
    Thinning,
    /// A stage-1 round finished.
    Stage1 {
        /// Rounds so far.
        round: usize,
        /// Lines kept so far.
        lines: usize,
        /// Points not yet explained.
        remaining: usize,
    },
    /// A stage-2 step finished.
    Stage2 {
        /// Steps so far.
        step: usize,
        /// Steps in all.
        steps: usize,
    },
    /// Clean-up started (it includes the final refinement, if any).
    Cleanup,
}

/// Wall-clock time of each stage, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimes {
    /// Checks, spacing estimate and thinning.
    pub prepare: f64,
    /// Stage 1.
    pub stage1: f64,
    /// Stage 2.
    pub stage2: f64,
    /// Clean-up.
    pub cleanup: f64,
    /// Everything.
    pub total: f64,
}

/// What a fit produced besides the curves.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FitStats {
    /// Input points.
    pub points: usize,
    /// The point spacing used, in world units.
    pub spacing: f64,
    /// Stage-1 rounds run.
    pub stage1_rounds: usize,
    /// Lines stage 1 kept.
    pub stage1_lines: usize,
    /// Lines in the final set.
    pub lines: usize,
    /// Circular arcs in the final set.
    #[serde(default)]
    pub arcs: usize,
    /// Full circles in the final set.
    #[serde(default)]
    pub circles: usize,
    /// Cubics in the final set.
    pub cubics: usize,
    /// Junctions in the final set.
    pub junctions: usize,
    /// Lines added as hidden creases (no points lie on them).
    #[serde(default)]
    pub hidden_creases: usize,
    /// Closed chains (loops of curves joined end to end, such as a circle).
    pub closed_chains: usize,
    /// Input points within stage 1's deletion radius of a final curve.
    pub points_explained: usize,
    /// `points_explained / points`.
    pub explained_fraction: f64,
    /// Mean distance from an input point to the nearest curve, in spacings.
    pub point_to_curve: f64,
    /// Mean distance from a curve point to the nearest input point, in
    /// spacings.
    pub curve_to_point: f64,
    /// Time per stage.
    pub seconds: StageTimes,
}

impl FitStats {
    /// The curve counts by kind.
    pub fn counts(&self) -> KindCounts {
        KindCounts {
            lines: self.lines,
            arcs: self.arcs,
            circles: self.circles,
            cubics: self.cubics,
            polylines: 0,
        }
    }
}

/// The result of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitOutput {
    /// The curves (world frame) with their junctions.
    pub curves: CurveSet,
    /// Counts, timings and coverage.
    pub stats: FitStats,
}

/// Fits curves to 3D edge points (world frame) with the given settings.
///
/// # Errors
/// [`CurveError::NoPoints`], [`CurveError::TooFewPoints`] (fewer than
/// [`FitConfig::min_points`]), [`CurveError::NonFinitePoint`],
/// [`CurveError::DegenerateCloud`] (no spacing can be estimated) and
/// [`CurveError::InvalidConfig`].
pub fn fit(points: &[Point3<f64>], config: &FitConfig) -> Result<FitOutput, CurveError> {
    fit_with_progress(points, config, &mut |_| {})
}

/// [`fit`], reporting progress to `progress` (called on the calling thread).
///
/// # Errors
/// As [`fit`].
pub fn fit_with_progress(
    points: &[Point3<f64>],
    config: &FitConfig,
    progress: &mut dyn FnMut(FitProgress),
) -> Result<FitOutput, CurveError> {
    let t_start = Instant::now();
    config.validate()?;
    check_points(points, config.min_points())?;
    let spacing = match config.spacing {
        Some(s) => s,
        None => estimate_spacing(points)?,
    };
    let frame = LocalFrame::new(points, spacing);
    let local: Vec<P3> = points.iter().map(|p| frame.to_local(p)).collect();
    let targets = match &config.thinning {
        Some(t) => {
            progress(FitProgress::Thinning);
            thin::thin(&local, t.radius, t.iterations)
        }
        None => local.clone(),
    };
    let t_prepare = t_start.elapsed();

    let t = Instant::now();
    let s1 = stage1::run(&targets, &config.stage1, config.seed, progress);
    let t_stage1 = t.elapsed();

    let t = Instant::now();
    let stage2_targets = match config.stage2.target_cell {
        Some(cell) => optim::Targets::averaged(&targets, cell),
        None => optim::Targets::new(targets.clone()),
    };
    let cubics: Vec<[P3; 4]> = s1.lines.iter().map(geom::straight_cubic).collect();
    let cubics = stage2::refine(
        &cubics,
        &stage2_targets,
        &config.stage2,
        &[],
        config.seed,
        3,
        &mut |step, steps| progress(FitProgress::Stage2 { step, steps }),
    );
    let t_stage2 = t.elapsed();

    let t = Instant::now();
    let mut hidden_creases = 0;
    let result = match &config.cleanup {
        Some(c) => {
            progress(FitProgress::Cleanup);
            let mut cleaned = cleanup::run(
                cubics,
                &targets,
                &stage2_targets,
                c,
                &config.stage2,
                config.seed,
                &mut |_, _| {},
            );
            if c.hidden_creases {
                hidden_creases = creases::complete(&mut cleaned, &targets);
            }
            cleaned
        }
        None => cleanup::Cleaned::plain(cubics),
    };
    let t_cleanup = t.elapsed();

    let quality = cleanup::measure(&result, &local, config.stage1.delete_radius);
    let explained = quality.explained;
    let set = frame.to_world_set(&result);
    let counts = set.count_by_kind();
    let stats = FitStats {
        points: points.len(),
        spacing,
        stage1_rounds: s1.rounds,
        stage1_lines: s1.lines.len(),
        lines: counts.lines,
        arcs: counts.arcs,
        circles: counts.circles,
        cubics: counts.cubics,
        junctions: set.junctions.len(),
        hidden_creases,
        closed_chains: result.closed_chains(),
        points_explained: explained,
        explained_fraction: explained as f64 / points.len() as f64,
        point_to_curve: quality.point_to_curve,
        curve_to_point: quality.curve_to_point,
        seconds: StageTimes {
            prepare: secs(t_prepare),
            stage1: secs(t_stage1),
            stage2: secs(t_stage2),
            cleanup: secs(t_cleanup),
            total: secs(t_start.elapsed()),
        },
    };
    Ok(FitOutput { curves: set, stats })
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

fn check_points(points: &[Point3<f64>], needed: usize) -> Result<(), CurveError> {
    if points.is_empty() {
        return Err(CurveError::NoPoints);
    }
    if let Some(index) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(CurveError::NonFinitePoint { index });
    }
    if points.len() < needed {
        return Err(CurveError::TooFewPoints {
            found: points.len(),
            needed,
        });
    }
    if points.len() > u32::MAX as usize {
        return Err(CurveError::config(format!(
            "{} points is more than the fitter's limit of {}",
            points.len(),
            u32::MAX
        )));
    }
    Ok(())
}

/// The median distance from a point to its nearest distinct neighbour (the
/// voxel size for points on a grid).
///
/// # Errors
/// [`CurveError::NoPoints`], [`CurveError::NonFinitePoint`], and
/// [`CurveError::DegenerateCloud`] when fewer than two distinct points exist.
pub fn estimate_spacing(points: &[Point3<f64>]) -> Result<f64, CurveError> {
    use rayon::prelude::*;
    check_points(points, 1)?;
    let raw: Vec<P3> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree =
        kiddo::immutable::float::kdtree::ImmutableKdTree::<f64, u32, 3, 32>::new_from_slice(&raw);
    // The nearest few, so duplicates of a point do not hide its neighbour.
    let k = std::num::NonZero::new(8).unwrap_or(std::num::NonZero::<usize>::MIN);
    let mut d: Vec<f64> = raw
        .par_iter()
        .filter_map(|q| {
            tree.nearest_n::<kiddo::SquaredEuclidean>(q, k)
                .into_iter()
                .map(|n| n.distance)
                .find(|&d2| d2 > 0.0)
                .map(f64::sqrt)
        })
        .collect();
    if d.is_empty() {
        return Err(CurveError::DegenerateCloud {
            detail: "all points coincide".into(),
        });
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    let m = *m;
    if !(m > 0.0 && m.is_finite()) {
        return Err(CurveError::DegenerateCloud {
            detail: format!("the median point spacing is {m}"),
        });
    }
    Ok(m)
}

/// Thins a point cloud (world frame): see [`ThinningConfig`]. `spacing`
/// `None` estimates it.
///
/// # Errors
/// As [`estimate_spacing`], plus [`CurveError::InvalidConfig`].
pub fn thin_to_centrelines(
    points: &[Point3<f64>],
    config: &ThinningConfig,
    spacing: Option<f64>,
) -> Result<Vec<Point3<f64>>, CurveError> {
    check_points(points, 1)?;
    if !(config.radius > 0.0 && config.radius.is_finite()) {
        return Err(CurveError::config("thinning radius must be positive"));
    }
    let spacing = match spacing {
        Some(s) if s > 0.0 && s.is_finite() => s,
        Some(s) => {
            return Err(CurveError::config(format!(
                "spacing must be positive, got {s}"
            )));
        }
        None => estimate_spacing(points)?,
    };
    let frame = LocalFrame::new(points, spacing);
    let local: Vec<P3> = points.iter().map(|p| frame.to_local(p)).collect();
    Ok(thin::thin(&local, config.radius, config.iterations)
        .iter()
        .map(|q| frame.to_world(q))
        .collect())
}

/// World <-> normalised frame: centred on the centroid, one unit = one
/// spacing.
struct LocalFrame {
    origin: Point3<f64>,
    spacing: f64,
}

impl LocalFrame {
    fn new(points: &[Point3<f64>], spacing: f64) -> Self {
        let n = points.len().max(1) as f64;
        let sum = points
            .iter()
            .fold(nalgebra::Vector3::zeros(), |s, p| s + p.coords);
        Self {
            origin: Point3::from(sum / n),
            spacing,
        }
    }

    fn to_local(&self, p: &Point3<f64>) -> P3 {
        let v = (p - self.origin) / self.spacing;
        [v.x, v.y, v.z]
    }

    fn to_world(&self, q: &P3) -> Point3<f64> {
        self.origin + nalgebra::Vector3::new(q[0], q[1], q[2]) * self.spacing
    }

    fn to_world_set(&self, c: &cleanup::Cleaned) -> CurveSet {
        let curves = c
            .curves
            .iter()
            .map(|k| match k {
                cleanup::Piece::Line(l) => Curve::line(self.to_world(&l[0]), self.to_world(&l[1])),
                cleanup::Piece::Arc(a) => Curve::Arc {
                    points: a.map(|p| self.to_world(&p)),
                },
                cleanup::Piece::Circle(a) => Curve::Circle {
                    points: a.map(|p| self.to_world(&p)),
                },
                cleanup::Piece::Cubic(q) => Curve::cubic(q.map(|p| self.to_world(&p))),
            })
            .collect();
        let junctions = c
            .junctions
            .iter()
            .map(|j| Junction {
                position: self.to_world(&j.position),
                ends: j
                    .ends
                    .iter()
                    .map(|&(curve, at_end)| CurveEnd {
                        curve,
                        end: if at_end { End::End } else { End::Start },
                    })
                    .collect(),
            })
            .collect();
        CurveSet { curves, junctions }
    }
}
