//! Training settings (the recipes of each field kind), progress reports and the training
//! report written as `train.json`.

use std::path::{Path, PathBuf};

use nef_data::Scene;
use nef_field::{CheckpointMeta, FieldKind};
use serde::{Deserialize, Serialize};

use crate::RenderError;

/// Learning-rate schedule, as a function of training progress in \[0, 1\].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum LrSchedule {
    /// The base rate throughout.
    Constant,
    /// Halved at each listed progress fraction (the reference: epochs 2 and 4 of 6).
    Halving {
        /// Progress fractions.
        at: Vec<f64>,
    },
    /// Exponential decay from the base rate to `base * final_ratio`.
    Exponential {
        /// Ratio of the last rate to the first.
        final_ratio: f64,
    },
}

impl LrSchedule {
    /// The rate at `progress` for base rate `lr`.
    pub fn at(&self, lr: f32, progress: f64) -> f32 {
        let p = progress.clamp(0.0, 1.0);
        match self {
            LrSchedule::Constant => lr,
            LrSchedule::Halving { at } => {
                let n = at.iter().filter(|&&a| p >= a).count();
                lr * 0.5f32.powi(n as i32)
            }
            LrSchedule::Exponential { final_ratio } => {
                (f64::from(lr) * final_ratio.max(1e-12).powf(p)) as f32
            }
        }
    }
}

/// How samples are placed along rays.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum SamplerConfig {
    /// `n` stratified samples over the ray's part inside the scene box.
    Stratified {
        /// Samples per ray.
        n: usize,
    },
    /// Fixed-step marching that keeps only samples in occupied cells of a grid initialised by
    /// back-projection and pruned from the field's density as training goes.
    Occupancy {
        /// Occupancy cells per axis.
        resolution: usize,
        /// Dilation of the edge maps for the back-projection, in pixels.
        dilate_px: u32,
        /// Share of the views (that see a cell) whose dilated edge map must cover it.
        min_view_fraction: f32,
        /// Marching step, in world units.
        step: f32,
        /// At most this many samples per ray.
        max_samples: usize,
        /// Prune the grid every this many steps (0: never).
        prune_every: u64,
        /// Cells whose edge density stays below this are pruned.
        prune_threshold: f32,
        /// While a voxel field is coarser than it ends (coarse-to-fine), march with the step
        /// times the ratio of its final to its current resolution: the same volume-rendering
        /// integral, resolved at the field's own cell size, for a fraction of the samples.
        /// Off in [`TrainConfig::voxel`]: over the suite it trains 35 to 45 % faster and
        /// scores better on average, but the rounded block's curve recall falls 0.81 -> 0.44
        /// on every fitter seed, and the stepped shaft and cylinder on block get worse too
        /// (docs/benchmarks.md, nineteenth session).
        #[serde(default)]
        coarse_steps: bool,
    },
}

/// Training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Stop after this many steps.
    pub steps: Option<u64>,
    /// Stop after this many seconds (schedules then follow elapsed time).
    pub seconds: Option<f64>,
    /// Rays per step.
    pub batch_rays: usize,
    /// Share of a batch drawn from edge pixels (the rest from non-edge pixels).
    pub edge_fraction: f32,
    /// Base learning rate of the field.
    pub lr: f32,
    /// Its schedule.
    pub lr_schedule: LrSchedule,
    /// Learning rate of `beta` (the density scale).
    pub beta_lr: f32,
    /// Seed of every random choice.
    pub seed: u64,
    /// Work chunks per step (each with its own tape and gradient buffer); 0 = one per
    /// rayon thread. A fixed value makes training reproducible on any machine: same seed and
    /// settings give the same losses.
    pub chunks: usize,
    /// The sampler.
    pub sampler: SamplerConfig,
    /// Coarse-to-fine: `(progress fraction, resolution)` pairs, in order.
    pub upsample: Vec<(f64, usize)>,
    /// Record the loss every this many steps.
    pub log_every: u64,
    /// Write a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Where checkpoints go (none when `None`).
    pub checkpoint_path: Option<PathBuf>,
    /// Where the resumable training state goes (`None`: never written).
    #[serde(default)]
    pub state_path: Option<PathBuf>,
    /// Least seconds between two writes of the training state (it is also written at the
    /// end). When one write takes longer than a twentieth of this, the next waits twenty
    /// times that write, so saving never costs more than 5 % of training.
    #[serde(default = "default_state_every")]
    pub state_every_seconds: f64,
    /// Start from the state at `state_path` when there is one.
    #[serde(default)]
    pub resume: bool,
}

fn default_state_every() -> f64 {
    DEFAULT_STATE_EVERY_SECONDS
}

/// Default seconds between two writes of the training state.
pub const DEFAULT_STATE_EVERY_SECONDS: f64 = 5.0;

impl TrainConfig {
    /// The fast voxel field's recipe: 64^3 -> 128^3 -> 256^3 over an occupancy grid from
    /// back-projection (a cell is kept if its centre falls on 2-pixel-dilated edge pixels in
    /// 30 % of the views), pruned every 100 steps where the density stays below 0.12;
    /// 2000 steps of 4096 rays, Adam at 0.1 decaying to 0.01.
    pub fn voxel() -> Self {
        Self {
            steps: Some(2000),
            seconds: None,
            batch_rays: 4096,
            edge_fraction: 0.5,
            lr: 0.1,
            lr_schedule: LrSchedule::Exponential { final_ratio: 0.1 },
            beta_lr: 1e-2,
            seed: 0,
            chunks: 0,
            sampler: SamplerConfig::Occupancy {
                resolution: 128,
                dilate_px: 2,
                min_view_fraction: 0.3,
                step: 0.005,
                max_samples: 256,
                prune_every: 100,
                prune_threshold: 0.12,
                coarse_steps: false,
            },
            upsample: vec![(0.15, 128), (0.4, 256)],
            log_every: 10,
            checkpoint_every: 0,
            checkpoint_path: None,
            state_path: None,
            state_every_seconds: DEFAULT_STATE_EVERY_SECONDS,
            resume: false,
        }
    }

    /// The recipe for a field kind: [`TrainConfig::voxel`], [`TrainConfig::hashgrid`] or
    /// [`TrainConfig::reference_mlp`].
    pub fn for_kind(kind: FieldKind) -> Self {
        match kind {
            FieldKind::Voxel => Self::voxel(),
            FieldKind::Hashgrid => Self::hashgrid(),
            FieldKind::Mlp => Self::reference_mlp(),
        }
    }

    /// The hash grid's recipe: the voxel recipe's sampler and steps, 2048 rays, Adam at
    /// 0.01 decaying to 0.001, no upsampling.
    pub fn hashgrid() -> Self {
        Self {
            lr: 1e-2,
            lr_schedule: LrSchedule::Exponential { final_ratio: 0.1 },
            upsample: Vec::new(),
            batch_rays: 2048,
            ..Self::voxel()
        }
    }

    /// The reference schedule for the MLP: Adam 5e-4, 1024 rays, halved at epochs 2 and 4
    /// of 6 (46,878 steps), 64 stratified samples.
    pub fn reference_mlp() -> Self {
        Self {
            steps: Some(46_878),
            batch_rays: 1024,
            lr: 5e-4,
            lr_schedule: LrSchedule::Halving {
                at: vec![1.0 / 3.0, 2.0 / 3.0],
            },
            beta_lr: 5e-4,
            sampler: SamplerConfig::Stratified { n: 64 },
            upsample: Vec::new(),
            ..Self::voxel()
        }
    }

    pub(crate) fn validate(&self) -> Result<(), RenderError> {
        let bad = |detail: &str| {
            Err(RenderError::InvalidConfig {
                detail: detail.into(),
            })
        };
        if self.steps.is_none() && self.seconds.is_none() {
            return bad("give a step count or a time budget");
        }
        if self.steps == Some(0) {
            return bad("steps must be at least 1");
        }
        if let Some(s) = self.seconds
            && !(s.is_finite() && s > 0.0)
        {
            return bad("the time budget must be a positive number of seconds");
        }
        if self.batch_rays == 0 {
            return bad("batch_rays must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.edge_fraction) {
            return bad("edge_fraction must lie in [0, 1]");
        }
        if !(self.lr.is_finite()
            && self.lr > 0.0
            && self.beta_lr.is_finite()
            && self.beta_lr >= 0.0)
        {
            return bad("learning rates must be positive and finite");
        }
        if let SamplerConfig::Occupancy {
            step, resolution, ..
        } = self.sampler
            && !(step > 0.0 && resolution > 0)
        {
            return bad("the occupancy sampler needs a positive step and resolution");
        }
        if !(self.state_every_seconds.is_finite() && self.state_every_seconds >= 0.0) {
            return bad("state_every_seconds must be a non-negative number");
        }
        Ok(())
    }

    /// The settings a resumed run must share with the one it continues (everything but
    /// where files go and whether to resume).
    pub(crate) fn identity(&self) -> Self {
        Self {
            checkpoint_path: None,
            checkpoint_every: 0,
            state_path: None,
            state_every_seconds: 0.0,
            resume: false,
            ..self.clone()
        }
    }
}

/// Reported to the progress callback after every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// Steps done.
    pub step: u64,
    /// Training progress in \[0, 1\].
    pub fraction: f64,
    /// Seconds since training started.
    pub seconds: f64,
    /// This step's total loss.
    pub loss: f32,
    /// Rays per second so far.
    pub rays_per_second: f64,
}

/// One point of the loss curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LossRecord {
    /// Step number (1-based).
    pub step: u64,
    /// Seconds since the start.
    pub seconds: f64,
    /// Total loss.
    pub loss: f32,
    /// W-MSE part.
    pub wmse: f32,
    /// Consistency part.
    pub consistency: f32,
    /// Sparsity part (before its 0.01 weight).
    pub sparsity: f32,
    /// Learning rate used.
    pub lr: f32,
    /// The density scale `beta`.
    pub beta: f32,
    /// Mean samples per ray.
    pub samples_per_ray: f32,
}

/// The outcome of training, written as `train.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// The field kind.
    pub field: FieldKind,
    /// Number of parameters at the end.
    pub num_params: usize,
    /// Steps taken.
    pub steps: u64,
    /// Training seconds (excluding scene loading, including the occupancy set-up).
    pub seconds: f64,
    /// Seconds spent before the first step (back-projection, ray pool).
    pub setup_seconds: f64,
    /// Rays trained on.
    pub rays: u64,
    /// Rays per second over the steps.
    pub rays_per_second: f64,
    /// Field samples evaluated (forward and backward).
    #[serde(default)]
    pub samples: u64,
    /// Field samples per second over the steps.
    #[serde(default)]
    pub samples_per_second: f64,
    /// The final `beta`.
    pub beta: f32,
    /// Occupied cells at the end (occupancy sampler).
    pub occupied_cells: Option<usize>,
    /// The loss curve.
    pub curve: Vec<LossRecord>,
    /// The settings used.
    pub config: TrainConfig,
}

impl TrainReport {
    /// Writes the report as pretty JSON, atomically.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<(), RenderError> {
        let path = path.as_ref();
        let text = serde_json::to_vec_pretty(self).map_err(|e| RenderError::Write {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        nef_io::write_atomic(path, |w| w.write_all(&text))?;
        Ok(())
    }

    /// The last logged total loss.
    pub fn final_loss(&self) -> Option<f32> {
        self.curve.last().map(|r| r.loss)
    }

    /// The report without its loss curve and settings.
    pub fn summary(&self) -> TrainSummary {
        TrainSummary {
            field: self.field,
            num_params: self.num_params,
            steps: self.steps,
            seconds: self.seconds,
            setup_seconds: self.setup_seconds,
            rays_per_second: self.rays_per_second,
            samples_per_second: self.samples_per_second,
            beta: self.beta,
            occupied_cells: self.occupied_cells,
            final_loss: self.final_loss(),
        }
    }
}

/// A training run in brief (`report.json`'s `training`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// The field kind.
    pub field: FieldKind,
    /// Number of parameters at the end.
    pub num_params: usize,
    /// Steps taken.
    pub steps: u64,
    /// Training seconds, set-up included.
    pub seconds: f64,
    /// Seconds before the first step (back-projection, ray pool).
    pub setup_seconds: f64,
    /// Rays per second over the steps.
    pub rays_per_second: f64,
    /// Field samples per second over the steps.
    #[serde(default)]
    pub samples_per_second: f64,
    /// The final density scale `beta`.
    pub beta: f32,
    /// Occupied cells at the end (occupancy sampler).
    pub occupied_cells: Option<usize>,
    /// The last logged total loss.
    pub final_loss: Option<f32>,
}

/// The trained renderer state that is not part of the field, for the field's checkpoint.
pub fn checkpoint_meta(step: u64, beta: f32, scene: &Scene) -> CheckpointMeta {
    CheckpointMeta {
        step,
        beta: Some(beta),
        bounds: Some(scene.bounds),
        scene: Some(scene.root.clone()),
    }
}
