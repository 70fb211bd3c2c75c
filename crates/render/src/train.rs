//! The training loop: batches of rays from all views, per-thread tapes and gradient buffers,
//! Adam (sparse for grid fields), coarse-to-fine upsampling, occupancy pruning, checkpoints
//! and a loss curve.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nef_data::Scene;
use nef_field::{
    Adam, AdamConfig, Field, FieldCheckpoint, FieldError, VoxelField, mark, mask_words,
    merge_masked,
};
use rand::SeedableRng;
use rand_pcg::Pcg32;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::RenderError;
use crate::model::{
    self, BETA_INIT, EDGE_THRESHOLD, SPARSITY_WEIGHT, composite, composite_backward, consistency,
    density_grad, sparsity, wmse, wmse_weights,
};
use crate::rays::{RayPool, TrainRay};
use crate::sampler::{
    BackProjection, OccupancyGrid, OccupancySampler, RaySegment, Sampler, StratifiedSampler,
};

/// What the trainer needs of a field beyond [`Field`]: coarse-to-fine resampling (a no-op
/// by default). Sparse gradients come from [`Field::touched`].
pub trait Trainable: Field {
    /// Resamples the field at `resolution` (grid fields); returns whether the parameters
    /// changed shape (the optimiser state is then reset).
    fn set_resolution(&mut self, resolution: usize) -> Result<bool, FieldError> {
        let _ = resolution;
        Ok(false)
    }
}

impl Trainable for VoxelField {
    fn set_resolution(&mut self, resolution: usize) -> Result<bool, FieldError> {
        if resolution == self.resolution() {
            return Ok(false);
        }
        *self = self.upsampled(resolution)?;
        Ok(true)
    }
}

impl Trainable for nef_field::NefMlp {}
impl Trainable for nef_field::HashGridField {}

/// The voxel field the [`TrainConfig::voxel`] recipe starts from: a 64^3 grid over the
/// scene box, nearly empty (edge logit -3: density 0.047, below the pruning threshold, so
/// cells no ray reinforces are pruned) with gray 0.5.
pub fn default_voxel_field(scene: &Scene) -> Result<VoxelField, RenderError> {
    let b = &scene.bounds;
    Ok(VoxelField::new(nef_field::VoxelConfig {
        resolution: 64,
        min: [b.min.x as f32, b.min.y as f32, b.min.z as f32],
        max: [b.max.x as f32, b.max.y as f32, b.max.z as f32],
        init_edge_logit: -3.0,
        init_gray_logit: 0.0,
    })?)
}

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
}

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
            },
            upsample: vec![(0.15, 128), (0.4, 256)],
            log_every: 10,
            checkpoint_every: 0,
            checkpoint_path: None,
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

    fn validate(&self) -> Result<(), RenderError> {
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
        Ok(())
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
    pub field: String,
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
    pub fn write_json(&self, path: &Path) -> Result<(), RenderError> {
        let text = serde_json::to_vec_pretty(self).map_err(|e| RenderError::Write {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        nef_cloud::write_atomic(path, |w| w.write_all(&text))?;
        Ok(())
    }

    /// The last logged total loss.
    pub fn final_loss(&self) -> Option<f32> {
        self.curve.last().map(|r| r.loss)
    }
}

/// The trained renderer state that is not part of the field.
pub fn checkpoint_meta(step: u64, beta: f32, scene: &Scene) -> serde_json::Value {
    let b = &scene.bounds;
    serde_json::json!({
        "step": step,
        "beta": beta,
        "bounds": [[b.min.x, b.min.y, b.min.z], [b.max.x, b.max.y, b.max.z]],
        "scene": scene.root.display().to_string(),
    })
}

/// Samplers built from a [`SamplerConfig`].
enum AnySampler {
    Stratified(StratifiedSampler),
    Occupancy(OccupancySampler),
}

impl AnySampler {
    fn as_dyn(&self) -> &dyn Sampler {
        match self {
            AnySampler::Stratified(s) => s,
            AnySampler::Occupancy(s) => s,
        }
    }
}

/// Builds the sampler of a config (the back-projection runs here) for a scene.
pub fn build_sampler(
    scene: &Scene,
    config: &SamplerConfig,
) -> (Box<dyn Sampler>, Option<OccupancyGrid>) {
    match build(scene, config) {
        AnySampler::Stratified(s) => (Box::new(s), None),
        AnySampler::Occupancy(s) => {
            let g = s.grid.clone();
            (Box::new(s), Some(g))
        }
    }
}

fn build(scene: &Scene, config: &SamplerConfig) -> AnySampler {
    match *config {
        SamplerConfig::Stratified { n } => AnySampler::Stratified(StratifiedSampler { n }),
        SamplerConfig::Occupancy {
            resolution,
            dilate_px,
            min_view_fraction,
            step,
            max_samples,
            ..
        } => {
            let grid = OccupancyGrid::from_backprojection(
                scene,
                &BackProjection {
                    resolution,
                    edge_threshold: EDGE_THRESHOLD,
                    dilate_px,
                    min_view_fraction,
                },
            );
            AnySampler::Occupancy(OccupancySampler {
                grid,
                step,
                max_samples,
            })
        }
    }
}

/// Per-chunk buffers, reused across steps (no allocation in the steady state).
struct Chunk<T> {
    offsets: Vec<usize>,
    ts: Vec<f32>,
    deltas: Vec<f32>,
    positions: Vec<[f32; 3]>,
    dirs: Vec<[f32; 3]>,
    edge: Vec<f32>,
    gray: Vec<f32>,
    sigma: Vec<f32>,
    dsig_de: Vec<f32>,
    dsig_db: Vec<f32>,
    weights: Vec<f32>,
    d_sigma: Vec<f32>,
    d_edge: Vec<f32>,
    d_gray: Vec<f32>,
    tape: T,
    grad: Vec<f32>,
    touched: Vec<u32>,
    /// Bit set of `touched` (see [`Adam::step_masked`]).
    mask: Vec<u64>,
    sparse: bool,
    neg_samples: usize,
    d_beta: f64,
    losses: [f64; 3],
}

impl<T: Default> Chunk<T> {
    fn new(n_params: usize) -> Self {
        Self {
            offsets: Vec::new(),
            ts: Vec::new(),
            deltas: Vec::new(),
            positions: Vec::new(),
            dirs: Vec::new(),
            edge: Vec::new(),
            gray: Vec::new(),
            sigma: Vec::new(),
            dsig_de: Vec::new(),
            dsig_db: Vec::new(),
            weights: Vec::new(),
            d_sigma: Vec::new(),
            d_edge: Vec::new(),
            d_gray: Vec::new(),
            tape: T::default(),
            grad: vec![0.0; n_params],
            touched: Vec::new(),
            mask: vec![0; mask_words(n_params)],
            sparse: false,
            neg_samples: 0,
            d_beta: 0.0,
            losses: [0.0; 3],
        }
    }
}

/// Per-ray random stream: depends only on (seed, step, ray), not on the chunking.
fn ray_rng(seed: u64, step: u64, ray: usize) -> Pcg32 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9) ^ step;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb) ^ ray as u64;
    Pcg32::new(h, 0x0a02_bdbf_7bb3_c0a7)
}

fn sample_chunk<T>(
    c: &mut Chunk<T>,
    rays: &[TrainRay],
    first: usize,
    sampler: &dyn Sampler,
    seed: u64,
    step: u64,
) {
    c.offsets.clear();
    c.ts.clear();
    c.deltas.clear();
    c.positions.clear();
    c.dirs.clear();
    c.neg_samples = 0;
    for (r, ray) in rays.iter().enumerate() {
        c.offsets.push(c.ts.len());
        let mut rng = ray_rng(seed, step, first + r);
        let start = c.ts.len();
        sampler.sample(&ray.segment, Some(&mut rng), &mut c.ts, &mut c.deltas);
        for k in start..c.ts.len() {
            c.positions.push(ray.segment.at(c.ts[k]));
            c.dirs.push(ray.segment.dir);
        }
        if ray.target <= EDGE_THRESHOLD {
            c.neg_samples += c.ts.len() - start;
        }
    }
    c.offsets.push(c.ts.len());
}

struct Norms {
    batch: usize,
    samples: usize,
    neg_samples: usize,
    w_edge: f32,
    w_bg: f32,
    beta: f32,
}

fn forward_backward<F: Trainable>(c: &mut Chunk<F::Tape>, field: &F, rays: &[TrainRay], n: &Norms) {
    let m = c.ts.len();
    for v in [
        &mut c.edge,
        &mut c.gray,
        &mut c.sigma,
        &mut c.dsig_de,
        &mut c.dsig_db,
        &mut c.weights,
        &mut c.d_sigma,
        &mut c.d_edge,
        &mut c.d_gray,
    ] {
        v.clear();
        v.resize(m, 0.0);
    }
    c.losses = [0.0; 3];
    c.d_beta = 0.0;
    field.forward(&c.positions, &c.dirs, &mut c.edge, &mut c.gray, &mut c.tape);
    for i in 0..m {
        let (s, de, db) = density_grad(c.edge[i], n.beta);
        c.sigma[i] = s;
        c.dsig_de[i] = de;
        c.dsig_db[i] = db;
    }
    for (r, ray) in rays.iter().enumerate() {
        let (a, b) = (c.offsets[r], c.offsets[r + 1]);
        let (value, _) = composite(
            &c.sigma[a..b],
            &c.gray[a..b],
            &c.deltas[a..b],
            &c.ts[a..b],
            &mut c.weights[a..b],
        );
        let is_edge = ray.target > EDGE_THRESHOLD;
        let w = if is_edge { n.w_edge } else { n.w_bg };
        let (l, d_value) = wmse(value, ray.target, w, n.batch);
        c.losses[0] += f64::from(l);
        composite_backward(
            &c.sigma[a..b],
            &c.gray[a..b],
            &c.deltas[a..b],
            &c.weights[a..b],
            d_value,
            &mut c.d_sigma[a..b],
            &mut c.d_gray[a..b],
        );
        for i in a..b {
            let ds = c.d_sigma[i];
            c.d_beta += f64::from(ds * c.dsig_db[i]);
            let mut de = ds * c.dsig_de[i];
            let (lc, dce, dcg) = consistency(c.edge[i], c.gray[i], n.samples);
            c.losses[1] += f64::from(lc);
            de += dce;
            c.d_gray[i] += dcg;
            if !is_edge {
                let (ls, dse) = sparsity(c.edge[i], n.neg_samples);
                c.losses[2] += f64::from(ls);
                de += SPARSITY_WEIGHT * dse;
            }
            c.d_edge[i] = de;
        }
    }
    field.backward(&c.tape, &c.d_edge, &c.d_gray, &mut c.grad);
    c.touched.clear();
    field.touched(&c.tape, &mut c.touched);
    c.sparse = !c.touched.is_empty();
    mark(&mut c.mask, &c.touched);
}

/// Trains `field` on `scene`'s views. `progress` is called after every step.
///
/// With a fixed `config.chunks` the result depends only on the seed and settings (not on the
/// number of threads), unless a time budget ends training.
pub fn train<F: Trainable>(
    scene: &Scene,
    field: &mut F,
    config: &TrainConfig,
    mut progress: impl FnMut(&Progress),
) -> Result<TrainReport, RenderError> {
    config.validate()?;
    let start = Instant::now();
    let mut sampler = build(scene, &config.sampler);
    let occupancy = match &sampler {
        AnySampler::Occupancy(s) => Some(&s.grid),
        AnySampler::Stratified(_) => None,
    };
    if let Some(g) = occupancy
        && g.count() == 0
    {
        return Err(RenderError::BadScene {
            path: scene.root.clone(),
            detail: "no voxel projects onto edge pixels in enough views (back-projection \
                     left the occupancy grid empty): are the cameras right?"
                .into(),
        });
    }
    let pool = RayPool::new(scene, occupancy)?;
    let setup_seconds = start.elapsed().as_secs_f64();

    let n_chunks = if config.chunks == 0 {
        rayon::current_num_threads()
    } else {
        config.chunks
    }
    .clamp(1, config.batch_rays);
    let mut chunks: Vec<Chunk<F::Tape>> = (0..n_chunks)
        .map(|_| Chunk::new(field.num_params()))
        .collect();
    let adam_cfg = AdamConfig {
        lr: config.lr,
        ..AdamConfig::default()
    };
    let mut adam = Adam::new(field.num_params(), adam_cfg);
    let mut beta = [BETA_INIT];
    let mut beta_adam = Adam::new(
        1,
        AdamConfig {
            lr: config.beta_lr,
            ..AdamConfig::default()
        },
    );
    let mut rays: Vec<TrainRay> = Vec::with_capacity(config.batch_rays);
    let mut targets: Vec<f32> = Vec::with_capacity(config.batch_rays);
    let mut curve = Vec::new();
    let mut next_upsample = 0;
    let mut step = 0u64;
    let mut total_rays = 0u64;
    let train_start = Instant::now();
    let progress_of = |step: u64, secs: f64| {
        let a = config.steps.map_or(0.0, |s| step as f64 / s as f64);
        let b = config.seconds.map_or(0.0, |s| secs / s);
        a.max(b)
    };
    loop {
        let secs = train_start.elapsed().as_secs_f64();
        let frac = progress_of(step, secs);
        if frac >= 1.0 {
            break;
        }
        while next_upsample < config.upsample.len() && frac >= config.upsample[next_upsample].0 {
            if field.set_resolution(config.upsample[next_upsample].1)? {
                adam = Adam::new(field.num_params(), adam_cfg);
                for c in &mut chunks {
                    c.grad = vec![0.0; field.num_params()];
                    c.mask = vec![0; mask_words(field.num_params())];
                }
            }
            next_upsample += 1;
        }
        if let (
            AnySampler::Occupancy(s),
            SamplerConfig::Occupancy {
                prune_every,
                prune_threshold,
                ..
            },
        ) = (&mut sampler, &config.sampler)
            && *prune_every > 0
            && step > 0
            && step.is_multiple_of(*prune_every)
        {
            s.grid.prune(&*field, *prune_threshold);
        }
        adam.config.lr = config.lr_schedule.at(config.lr, frac);
        let mut rng = Pcg32::seed_from_u64(config.seed ^ step.wrapping_mul(0x2545_f491_4f6c_dd1d));
        pool.draw(config.batch_rays, config.edge_fraction, &mut rng, &mut rays);
        targets.clear();
        targets.extend(rays.iter().map(|r| r.target));
        let (w_edge, w_bg) = wmse_weights(&targets);

        let per = rays.len().div_ceil(n_chunks);
        let smp = sampler.as_dyn();
        let seed = config.seed;
        chunks.par_iter_mut().enumerate().for_each(|(k, c)| {
            let lo = (k * per).min(rays.len());
            let hi = ((k + 1) * per).min(rays.len());
            sample_chunk(c, &rays[lo..hi], lo, smp, seed, step);
        });
        let samples: usize = chunks.iter().map(|c| c.ts.len()).sum();
        let norms = Norms {
            batch: rays.len(),
            samples,
            neg_samples: chunks.iter().map(|c| c.neg_samples).sum(),
            w_edge,
            w_bg,
            beta: beta[0],
        };
        {
            let f = &*field;
            chunks.par_iter_mut().enumerate().for_each(|(k, c)| {
                let lo = (k * per).min(rays.len());
                let hi = ((k + 1) * per).min(rays.len());
                forward_backward(c, f, &rays[lo..hi], &norms);
            });
        }
        let mut losses = [0.0f64; 3];
        let mut d_beta = 0.0f64;
        for c in &chunks {
            for (l, cl) in losses.iter_mut().zip(c.losses) {
                *l += cl;
            }
            d_beta += c.d_beta;
        }
        let total = (losses[0] + losses[1] + f64::from(SPARSITY_WEIGHT) * losses[2]) as f32;
        if !total.is_finite() {
            return Err(RenderError::Diverged { step, loss: total });
        }
        // Merge the chunks' gradients into chunk 0's buffer and step.
        let (first, rest) = chunks.split_at_mut(1);
        let g0 = &mut first[0];
        let sparse = g0.sparse || rest.iter().any(|c| c.sparse);
        if samples == 0 {
            // Nothing was sampled: no gradient, no step.
        } else if sparse {
            // Touched sets as bit masks, walked in parameter order and in parallel: the
            // grids are far larger than the cache, so scattered index lists would miss it
            // on every entry.
            for c in rest.iter_mut() {
                merge_masked(&mut g0.grad, &mut g0.mask, &mut c.grad, &mut c.mask);
            }
            adam.step_masked(field.params_mut(), &mut g0.grad, &g0.mask);
            g0.mask.fill(0);
        } else {
            for c in rest.iter_mut() {
                g0.grad
                    .par_chunks_mut(1 << 14)
                    .zip(c.grad.par_chunks_mut(1 << 14))
                    .for_each(|(a, b)| {
                        for (x, y) in a.iter_mut().zip(b.iter_mut()) {
                            *x += std::mem::take(y);
                        }
                    });
            }
            adam.step(field.params_mut(), &g0.grad);
            g0.grad.par_chunks_mut(1 << 14).for_each(|g| g.fill(0.0));
        }
        if config.beta_lr > 0.0 {
            beta_adam.step(&mut beta, &[d_beta as f32]);
        }
        step += 1;
        total_rays += rays.len() as u64;
        let secs = train_start.elapsed().as_secs_f64();
        if step == 1 || step.is_multiple_of(config.log_every.max(1)) {
            curve.push(LossRecord {
                step,
                seconds: secs,
                loss: total,
                wmse: losses[0] as f32,
                consistency: losses[1] as f32,
                sparsity: losses[2] as f32,
                lr: adam.config.lr,
                beta: beta[0],
                samples_per_ray: samples as f32 / rays.len().max(1) as f32,
            });
        }
        progress(&Progress {
            step,
            fraction: progress_of(step, secs),
            seconds: secs,
            loss: total,
            rays_per_second: total_rays as f64 / secs.max(1e-9),
        });
        if config.checkpoint_every > 0
            && step.is_multiple_of(config.checkpoint_every)
            && let Some(path) = &config.checkpoint_path
        {
            FieldCheckpoint::of(&*field, checkpoint_meta(step, beta[0], scene)).save(path)?;
        }
    }
    let train_secs = train_start.elapsed().as_secs_f64();
    if let Some(path) = &config.checkpoint_path {
        FieldCheckpoint::of(&*field, checkpoint_meta(step, beta[0], scene)).save(path)?;
    }
    let occupied_cells = match &sampler {
        AnySampler::Occupancy(s) => Some(s.grid.count()),
        AnySampler::Stratified(_) => None,
    };
    Ok(TrainReport {
        field: field.kind().to_string(),
        num_params: field.num_params(),
        steps: step,
        seconds: start.elapsed().as_secs_f64(),
        setup_seconds,
        rays: total_rays,
        rays_per_second: total_rays as f64 / train_secs.max(1e-9),
        beta: beta[0],
        occupied_cells,
        curve,
        config: config.clone(),
    })
}

/// Renders one ray: `(edge value, depth)` with the given sampler (deterministic samples).
pub(crate) fn render_segment<F: Field>(
    field: &F,
    beta: f32,
    seg: &RaySegment,
    sampler: &dyn Sampler,
    buf: &mut RenderBuf<F::Tape>,
) -> (f32, f32) {
    buf.ts.clear();
    buf.deltas.clear();
    sampler.sample(seg, None, &mut buf.ts, &mut buf.deltas);
    let m = buf.ts.len();
    buf.pos.clear();
    buf.pos.extend(buf.ts.iter().map(|&t| seg.at(t)));
    buf.dirs.clear();
    buf.dirs.resize(m, seg.dir);
    buf.edge.resize(m, 0.0);
    buf.gray.resize(m, 0.0);
    buf.sigma.resize(m, 0.0);
    buf.w.resize(m, 0.0);
    field.forward(
        &buf.pos,
        &buf.dirs,
        &mut buf.edge,
        &mut buf.gray,
        &mut buf.tape,
    );
    for i in 0..m {
        buf.sigma[i] = model::density(buf.edge[i], beta);
    }
    composite(&buf.sigma, &buf.gray, &buf.deltas, &buf.ts, &mut buf.w)
}

/// Scratch buffers of [`render_segment`].
#[derive(Default)]
pub(crate) struct RenderBuf<T> {
    ts: Vec<f32>,
    deltas: Vec<f32>,
    pos: Vec<[f32; 3]>,
    dirs: Vec<[f32; 3]>,
    edge: Vec<f32>,
    gray: Vec<f32>,
    sigma: Vec<f32>,
    w: Vec<f32>,
    tape: T,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::wire_cube_scene;
    use nef_field::VoxelConfig;

    fn small_config() -> TrainConfig {
        TrainConfig {
            steps: Some(60),
            batch_rays: 512,
            chunks: 2,
            sampler: SamplerConfig::Occupancy {
                resolution: 32,
                dilate_px: 1,
                min_view_fraction: 0.5,
                step: 0.01,
                max_samples: 128,
                prune_every: 20,
                prune_threshold: 0.05,
            },
            upsample: vec![(0.5, 64)],
            log_every: 1,
            ..TrainConfig::voxel()
        }
    }

    fn small_field() -> VoxelField {
        VoxelField::new(VoxelConfig {
            resolution: 32,
            init_edge_logit: -2.0,
            init_gray_logit: 0.0,
            ..VoxelConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn trains_reproducibly_and_the_loss_falls() {
        let scene = wire_cube_scene(16, 48).unwrap();
        let cfg = small_config();
        let mut a = small_field();
        let mut calls = 0;
        let ra = train(&scene, &mut a, &cfg, |_| calls += 1).unwrap();
        assert_eq!(calls, 60);
        assert_eq!(ra.steps, 60);
        let first = ra.curve[0].loss;
        let last = ra.final_loss().unwrap();
        assert!(last < 0.7 * first, "loss {first} -> {last}");
        let mut b = small_field();
        let rb = train(&scene, &mut b, &cfg, |_| {}).unwrap();
        let la: Vec<f32> = ra.curve.iter().map(|r| r.loss).collect();
        let lb: Vec<f32> = rb.curve.iter().map(|r| r.loss).collect();
        assert_eq!(la, lb, "same seed and chunks must give the same losses");
        assert_eq!(a.params(), b.params());
        // The report serialises.
        let d = tempfile::tempdir().unwrap();
        ra.write_json(&d.path().join("train.json")).unwrap();
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.path().join("train.json")).unwrap()).unwrap();
        assert_eq!(v["steps"], 60);
    }

    /// The paper's network (792,962 parameters, hand-written backward) on a short run: its
    /// loss falls and its density concentrates on the cube's edges.
    #[test]
    fn the_paper_mlp_learns_the_wire_cube() {
        let scene = wire_cube_scene(16, 48).unwrap();
        let cfg = TrainConfig {
            // The paper's learning rate; about two minutes on two cores.
            steps: Some(300),
            batch_rays: 256,
            lr: 5e-4,
            lr_schedule: LrSchedule::Constant,
            upsample: Vec::new(),
            ..small_config()
        };
        let mut f = nef_field::NefMlp::paper(0);
        let density = |f: &nef_field::NefMlp, pts: &[[f32; 3]]| {
            let mut e = vec![0.0; pts.len()];
            f.edge_density(pts, &mut e);
            e.iter().sum::<f32>() / e.len() as f32
        };
        let on: Vec<[f32; 3]> = crate::synthetic::wire_cube_points()
            .iter()
            .step_by(7)
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        // Off the edges: the face centres and the cube's centre, where no edge is.
        let off: Vec<[f32; 3]> = [
            [0.5, 0.5, 0.25],
            [0.5, 0.5, 0.75],
            [0.5, 0.25, 0.5],
            [0.5, 0.75, 0.5],
            [0.25, 0.5, 0.5],
            [0.75, 0.5, 0.5],
            [0.5, 0.5, 0.5],
        ]
        .to_vec();
        let r = train(&scene, &mut f, &cfg, |_| {}).unwrap();
        // It sits on a plateau for about 190 steps, then finds the edges.
        let first = r.curve[0].loss;
        let tail = &r.curve[r.curve.len() - 20..];
        let last = tail.iter().map(|c| c.loss).sum::<f32>() / 20.0;
        assert!(
            last < 0.7 * first,
            "loss {first} -> {last} (mean of the last 20 steps)"
        );
        let (d_on, d_off) = (density(&f, &on), density(&f, &off));
        assert!(
            d_on > 10.0 * d_off,
            "density on the edges {d_on}, off them {d_off}"
        );
    }

    #[test]
    fn writes_a_loadable_checkpoint() {
        let scene = wire_cube_scene(8, 32).unwrap();
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("field.nef");
        let cfg = TrainConfig {
            steps: Some(4),
            checkpoint_every: 2,
            checkpoint_path: Some(path.clone()),
            upsample: Vec::new(),
            ..small_config()
        };
        let mut f = small_field();
        train(&scene, &mut f, &cfg, |_| {}).unwrap();
        let (ck, q) = nef_field::load_density_field(&path).unwrap();
        assert_eq!(ck.kind, "voxel");
        assert_eq!(ck.meta["step"], 4);
        let (mut e1, mut e2) = ([0.0], [0.0]);
        q.density(&[[0.25, 0.25, 0.5]], &mut e1);
        f.edge_density(&[[0.25, 0.25, 0.5]], &mut e2);
        assert_eq!(e1, e2);
    }

    #[test]
    fn rejects_bad_settings_and_blank_scenes() {
        let scene = wire_cube_scene(4, 16).unwrap();
        let mut f = small_field();
        for cfg in [
            TrainConfig {
                steps: None,
                seconds: None,
                ..small_config()
            },
            TrainConfig {
                steps: Some(0),
                ..small_config()
            },
            TrainConfig {
                batch_rays: 0,
                ..small_config()
            },
            TrainConfig {
                seconds: Some(f64::NAN),
                ..small_config()
            },
        ] {
            let e = train(&scene, &mut f, &cfg, |_| {}).unwrap_err();
            assert!(matches!(e, RenderError::InvalidConfig { .. }), "{e}");
        }
        let mut blank = scene.clone();
        for v in &mut blank.views {
            v.edge.data.fill(0.0);
        }
        let e = train(&blank, &mut f, &small_config(), |_| {}).unwrap_err();
        assert!(e.to_string().contains("synthetic-wire-cube"), "{e}");
        let stratified = TrainConfig {
            sampler: SamplerConfig::Stratified { n: 16 },
            ..small_config()
        };
        let e = train(&blank, &mut f, &stratified, |_| {}).unwrap_err();
        assert!(e.to_string().contains("no pixel"), "{e}");
    }

    /// The whole per-batch backward (density mapping, compositing, the three losses and the
    /// field) against central differences of the total loss.
    #[test]
    fn batch_gradient_matches_finite_differences() {
        let scene = wire_cube_scene(6, 24).unwrap();
        let pool = RayPool::new(&scene, None).unwrap();
        let mut rng = Pcg32::seed_from_u64(7);
        let mut rays = Vec::new();
        pool.draw(24, 0.5, &mut rng, &mut rays);
        let sampler = StratifiedSampler { n: 24 };
        let mut field = VoxelField::new(VoxelConfig {
            resolution: 6,
            ..VoxelConfig::default()
        })
        .unwrap();
        let mut r2 = Pcg32::seed_from_u64(8);
        for p in field.params_mut() {
            *p = rand::Rng::random_range(&mut r2, -1.5..2.5);
        }
        let targets: Vec<f32> = rays.iter().map(|r| r.target).collect();
        let (w_edge, w_bg) = wmse_weights(&targets);
        let eval = |f: &VoxelField, beta: f32| {
            let mut c: Chunk<nef_field::VoxelTape> = Chunk::new(f.num_params());
            sample_chunk(&mut c, &rays, 0, &sampler, 1, 0);
            let norms = Norms {
                batch: rays.len(),
                samples: c.ts.len(),
                neg_samples: c.neg_samples,
                w_edge,
                w_bg,
                beta,
            };
            forward_backward(&mut c, f, &rays, &norms);
            let loss = c.losses[0] + c.losses[1] + f64::from(SPARSITY_WEIGHT) * c.losses[2];
            (loss, c.grad, c.d_beta)
        };
        let beta = 0.002;
        let (_, grad, d_beta) = eval(&field, beta);
        let h = 1e-2f32;
        let mut checked = 0;
        for i in (0..field.num_params()).step_by(7) {
            let orig = field.params()[i];
            field.params_mut()[i] = orig + h;
            let lp = eval(&field, beta).0;
            field.params_mut()[i] = orig - h;
            let lm = eval(&field, beta).0;
            field.params_mut()[i] = orig;
            let fd = (lp - lm) / (2.0 * f64::from(h));
            let an = f64::from(grad[i]);
            assert!(
                (fd - an).abs() <= 1e-4 + 3e-2 * an.abs().max(fd.abs()),
                "param {i}: fd {fd} vs analytic {an}"
            );
            if an.abs() > 1e-6 {
                checked += 1;
            }
        }
        assert!(checked > 10, "only {checked} non-zero gradients checked");
        let hb = 1e-4f32;
        let fd = (eval(&field, beta + hb).0 - eval(&field, beta - hb).0) / (2.0 * f64::from(hb));
        assert!(
            (fd - d_beta).abs() <= 1e-4 + 3e-2 * d_beta.abs(),
            "beta: fd {fd} vs analytic {d_beta}"
        );
    }

    #[test]
    fn a_time_budget_stops_training() {
        let scene = wire_cube_scene(8, 32).unwrap();
        let cfg = TrainConfig {
            steps: None,
            seconds: Some(0.3),
            upsample: Vec::new(),
            ..small_config()
        };
        let mut f = small_field();
        let r = train(&scene, &mut f, &cfg, |_| {}).unwrap();
        assert!(r.steps >= 1);
        assert!(r.seconds < 30.0, "{}", r.seconds);
    }

    #[test]
    fn schedules() {
        let h = LrSchedule::Halving {
            at: vec![1.0 / 3.0, 2.0 / 3.0],
        };
        assert_eq!(h.at(1.0, 0.1), 1.0);
        assert_eq!(h.at(1.0, 0.5), 0.5);
        assert_eq!(h.at(1.0, 0.9), 0.25);
        let e = LrSchedule::Exponential { final_ratio: 0.01 };
        assert!((e.at(1.0, 0.5) - 0.1).abs() < 1e-6);
    }
}
