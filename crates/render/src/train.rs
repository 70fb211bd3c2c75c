//! The training loop: batches of rays from all views, per-thread tapes and gradient buffers,
//! Adam (sparse for grid fields), coarse-to-fine upsampling, occupancy pruning, checkpoints
//! and a loss curve. [`train`] runs the stages of one step in order; each stage is a method
//! of the trainer's state.

use std::time::Instant;

use nef_data::Scene;
use nef_field::{
    Adam, AdamConfig, AnyField, FieldCheckpoint, FieldError, FieldSpec, HashGridField, NefMlp,
    SpecField, TouchMask, VoxelField, merge_masked,
};
use rand::SeedableRng;
use rand_pcg::Pcg32;
use rayon::prelude::*;

use crate::RenderError;
use crate::config::{
    LossRecord, Progress, SamplerConfig, TrainConfig, TrainReport, checkpoint_meta,
};
use crate::model::{
    BETA_INIT, EDGE_THRESHOLD, SPARSITY_WEIGHT, composite, composite_backward, consistency,
    density_grad, sparsity, wmse, wmse_weights,
};
use crate::rays::{RayPool, TrainRay};
use crate::sampler::{BackProjection, OccupancyGrid, OccupancySampler, Sampler, StratifiedSampler};
use crate::state::{STATE_VERSION, StateHeader, TrainState, fingerprint, save_state};

/// What the trainer needs of a field beyond [`nef_field::Field`]: its spec (for checkpoints)
/// and coarse-to-fine resampling (a no-op by default). Sparse gradients come from
/// [`nef_field::Field::touched`].
pub trait Trainable: SpecField {
    /// Resamples the field at `resolution` (grid fields); returns whether the parameters
    /// changed shape (the optimiser state is then reset).
    fn set_resolution(&mut self, resolution: usize) -> Result<bool, FieldError> {
        let _ = resolution;
        Ok(false)
    }

    /// Takes the shape of `spec` (a resumed run's field, saved at a finer resolution), its
    /// parameters to be filled in; refuses a spec it cannot take.
    fn reshape(&mut self, spec: &FieldSpec) -> Result<(), FieldError> {
        if *spec == self.spec() {
            Ok(())
        } else {
            Err(FieldError::InvalidConfig {
                detail: format!("cannot take the shape of a saved {} field", spec.kind()),
            })
        }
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

    fn reshape(&mut self, spec: &FieldSpec) -> Result<(), FieldError> {
        match spec {
            FieldSpec::Voxel(c) => {
                *self = VoxelField::new(*c)?;
                Ok(())
            }
            other => Err(FieldError::InvalidConfig {
                detail: format!(
                    "a voxel field cannot take the shape of a {} field",
                    other.kind()
                ),
            }),
        }
    }
}

impl Trainable for NefMlp {}
impl Trainable for HashGridField {}

impl Trainable for AnyField {
    fn set_resolution(&mut self, resolution: usize) -> Result<bool, FieldError> {
        match self {
            AnyField::Voxel(f) => f.set_resolution(resolution),
            AnyField::Hashgrid(f) => f.set_resolution(resolution),
            AnyField::Mlp(f) => f.set_resolution(resolution),
        }
    }

    fn reshape(&mut self, spec: &FieldSpec) -> Result<(), FieldError> {
        if spec.kind() != self.spec().kind() {
            return Err(FieldError::InvalidConfig {
                detail: format!(
                    "a {} field cannot take the shape of a {} field",
                    self.spec().kind(),
                    spec.kind()
                ),
            });
        }
        *self = spec.build(0)?;
        Ok(())
    }
}

/// The number of parameters `field` will have at the end of training with `cfg` (a voxel
/// grid grows with the coarse-to-fine schedule; the other fields keep their size).
pub fn final_num_params<F: Trainable>(field: &F, cfg: &TrainConfig) -> usize {
    match field.spec() {
        FieldSpec::Voxel(c) => {
            let r = final_resolution(c.resolution, cfg);
            2 * r * r * r
        }
        _ => field.num_params(),
    }
}

/// The finest resolution a voxel grid of `resolution` reaches under `cfg`'s schedule.
fn final_resolution(resolution: usize, cfg: &TrainConfig) -> usize {
    cfg.upsample
        .iter()
        .map(|&(_, r)| r)
        .fold(resolution, usize::max)
}

/// The scene box as the field configurations take it.
pub fn scene_box(scene: &Scene) -> ([f32; 3], [f32; 3]) {
    let b = &scene.bounds;
    (
        [b.min.x as f32, b.min.y as f32, b.min.z as f32],
        [b.max.x as f32, b.max.y as f32, b.max.z as f32],
    )
}

/// A fresh field of `kind` with its default settings over `scene`'s box.
pub fn field_for_scene(
    kind: nef_field::FieldKind,
    scene: &Scene,
    seed: u64,
) -> Result<AnyField, RenderError> {
    let (min, max) = scene_box(scene);
    Ok(nef_field::FieldSpec::default_for(kind, min, max).build(seed)?)
}

/// Samplers built from a [`SamplerConfig`].
enum AnySampler {
    Stratified(StratifiedSampler),
    Occupancy(OccupancySampler),
}

impl AnySampler {
    fn new(scene: &Scene, config: &SamplerConfig) -> Self {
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

    fn as_dyn(&self) -> &dyn Sampler {
        match self {
            AnySampler::Stratified(s) => s,
            AnySampler::Occupancy(s) => s,
        }
    }

    fn grid(&self) -> Option<&OccupancyGrid> {
        match self {
            AnySampler::Occupancy(s) => Some(&s.grid),
            AnySampler::Stratified(_) => None,
        }
    }

    fn into_boxed(self) -> (Box<dyn Sampler>, Option<OccupancyGrid>) {
        match self {
            AnySampler::Stratified(s) => (Box::new(s), None),
            AnySampler::Occupancy(s) => {
                let g = s.grid.clone();
                (Box::new(s), Some(g))
            }
        }
    }
}

/// Builds the sampler of a config (the back-projection runs here) for a scene.
pub fn build_sampler(
    scene: &Scene,
    config: &SamplerConfig,
) -> (Box<dyn Sampler>, Option<OccupancyGrid>) {
    AnySampler::new(scene, config).into_boxed()
}

/// The sampler a trained field renders with: the training sampler's settings over the
/// occupancy grid training ended with (no second back-projection), or stratified sampling
/// with `stratified` samples per ray for a field trained without a grid.
pub fn render_sampler(
    config: &SamplerConfig,
    occupancy: Option<OccupancyGrid>,
    stratified: usize,
) -> Box<dyn Sampler> {
    match (config, occupancy) {
        (
            SamplerConfig::Occupancy {
                step, max_samples, ..
            },
            Some(grid),
        ) => Box::new(OccupancySampler {
            grid,
            step: *step,
            max_samples: *max_samples,
        }),
        _ => Box::new(StratifiedSampler { n: stratified }),
    }
}

/// What [`train`] returns: the report, and the occupancy grid training ended with (for
/// rendering the field without a second back-projection).
#[derive(Debug, Clone)]
pub struct Trained {
    /// The training report (`train.json`).
    pub report: TrainReport,
    /// The final occupancy grid (occupancy sampler only).
    pub occupancy: Option<OccupancyGrid>,
}

/// Per-chunk buffers, reused across steps (no allocation in the steady state).
#[derive(Default)]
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
    mask: TouchMask,
    neg_samples: usize,
    d_beta: f64,
    losses: [f64; 3],
}

impl<T: Default> Chunk<T> {
    fn new(n_params: usize) -> Self {
        Self {
            grad: vec![0.0; n_params],
            mask: TouchMask::new(n_params),
            ..Self::default()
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

fn forward_backward<F: nef_field::Field>(
    c: &mut Chunk<F::Tape>,
    field: &F,
    rays: &[TrainRay],
    n: &Norms,
) {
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
    field.backward_marking(
        &c.tape,
        &c.d_edge,
        &c.d_gray,
        &mut c.grad,
        &mut c.touched,
        &mut c.mask,
    );
}

/// The training state is written at most once per this many times the last write took
/// (saving costs at most a twentieth of training).
const STATE_COST_FACTOR: f64 = 20.0;

/// Trains `field` on `scene`'s views. `progress` is called after every step.
///
/// With a fixed `config.chunks` the result depends only on the seed and settings (not on the
/// number of threads), unless a time budget ends training.
pub fn train<F: Trainable>(
    scene: &Scene,
    field: &mut F,
    config: &TrainConfig,
    mut progress: impl FnMut(&Progress),
) -> Result<Trained, RenderError> {
    config.validate()?;
    let start = Instant::now();
    let mut t = Trainer::new(scene, field, config)?;
    if let Some(path) = &config.state_path
        && config.resume
        && path.is_file()
    {
        let state = TrainState::load(path)?;
        t.restore(field, state, path)?;
        tracing::info!(step = t.step, "resuming training from {}", path.display());
    }
    let setup_seconds = start.elapsed().as_secs_f64();
    let clock = Instant::now();
    let before = t.seconds_before;
    let (mut last_state, mut state_cost) = (0.0, 0.0);
    loop {
        let frac = t.progress_at(before + clock.elapsed().as_secs_f64());
        if frac >= 1.0 {
            break;
        }
        t.upsample_if_due(field, frac)?;
        t.sync_step(field);
        t.prune_if_due(field);
        let stats = t.step(field, frac)?;
        let secs = before + clock.elapsed().as_secs_f64();
        t.log(&stats, secs);
        progress(&Progress {
            step: t.step,
            fraction: t.progress_at(secs),
            seconds: secs,
            loss: stats.total,
            rays_per_second: t.total_rays as f64 / secs.max(1e-9),
        });
        t.checkpoint_if_due(field, scene)?;
        // A large grid's state takes a while to write: the interval grows so that saving
        // stays a small share of training.
        if secs - last_state
            >= config
                .state_every_seconds
                .max(STATE_COST_FACTOR * state_cost)
        {
            let t0 = Instant::now();
            t.save_state(field, secs)?;
            state_cost = t0.elapsed().as_secs_f64();
            last_state = secs;
        }
    }
    let train_secs = before + clock.elapsed().as_secs_f64();
    t.save_state(field, train_secs)?;
    if let Some(path) = &config.checkpoint_path {
        FieldCheckpoint::save_field(&*field, &checkpoint_meta(t.step, t.beta[0], scene), path)?;
    }
    let occupancy = t.sampler.grid().cloned();
    let report = TrainReport {
        field: field.spec().kind(),
        num_params: field.num_params(),
        steps: t.step,
        seconds: start.elapsed().as_secs_f64(),
        setup_seconds,
        rays: t.total_rays,
        rays_per_second: t.total_rays as f64 / train_secs.max(1e-9),
        samples: t.total_samples,
        samples_per_second: t.total_samples as f64 / train_secs.max(1e-9),
        beta: t.beta[0],
        occupied_cells: occupancy.as_ref().map(OccupancyGrid::count),
        curve: t.curve,
        config: config.clone(),
    };
    Ok(Trained { report, occupancy })
}

/// The fingerprint of a run: the settings, the scene's views and the field it starts from.
fn run_fingerprint(
    scene: &Scene,
    config: &TrainConfig,
    spec: &FieldSpec,
) -> Result<String, RenderError> {
    let first = scene.views.first().map(|v| (v.edge.width, v.edge.height));
    let names: Vec<&str> = scene.views.iter().map(|v| v.name.as_str()).collect();
    let what =
        serde_json::to_vec(&(config.identity(), &scene.root, names, first, spec)).map_err(|e| {
            RenderError::InvalidConfig {
                detail: format!("cannot describe the run: {e}"),
            }
        })?;
    Ok(fingerprint(&what))
}

/// One step's losses.
struct StepStats {
    total: f32,
    parts: [f64; 3],
    samples: usize,
    rays: usize,
}

/// Everything training keeps between steps, apart from the field.
struct Trainer<'a, T> {
    config: &'a TrainConfig,
    sampler: AnySampler,
    pool: RayPool,
    chunks: Vec<Chunk<T>>,
    adam_cfg: AdamConfig,
    adam: Adam,
    beta: [f32; 1],
    beta_adam: Adam,
    rays: Vec<TrainRay>,
    targets: Vec<f32>,
    curve: Vec<LossRecord>,
    next_upsample: usize,
    step: u64,
    total_rays: u64,
    total_samples: u64,
    /// Training seconds of the run this one resumed.
    seconds_before: f64,
    /// What a resumed run must share with this one.
    fingerprint: String,
}

impl<'a, T: Default + Send> Trainer<'a, T> {
    /// Set-up: the sampler (back-projection), the ray pool, per-chunk buffers, optimisers.
    fn new<F: Trainable<Tape = T>>(
        scene: &Scene,
        field: &F,
        config: &'a TrainConfig,
    ) -> Result<Self, RenderError> {
        let sampler = AnySampler::new(scene, &config.sampler);
        if let Some(g) = sampler.grid()
            && g.count() == 0
        {
            return Err(RenderError::BadScene {
                path: scene.root.clone(),
                detail: "no voxel projects onto edge pixels in enough views (back-projection \
                         left the occupancy grid empty): are the cameras right?"
                    .into(),
            });
        }
        let pool = RayPool::new(scene, sampler.grid())?;
        let fingerprint = run_fingerprint(scene, config, &field.spec())?;
        let n_chunks = if config.chunks == 0 {
            rayon::current_num_threads()
        } else {
            config.chunks
        }
        .clamp(1, config.batch_rays);
        let adam_cfg = AdamConfig {
            lr: config.lr,
            ..AdamConfig::default()
        };
        Ok(Self {
            config,
            sampler,
            pool,
            chunks: (0..n_chunks)
                .map(|_| Chunk::new(field.num_params()))
                .collect(),
            adam_cfg,
            adam: Adam::new(field.num_params(), adam_cfg),
            beta: [BETA_INIT],
            beta_adam: Adam::new(
                1,
                AdamConfig {
                    lr: config.beta_lr,
                    ..AdamConfig::default()
                },
            ),
            rays: Vec::with_capacity(config.batch_rays),
            targets: Vec::with_capacity(config.batch_rays),
            curve: Vec::new(),
            next_upsample: 0,
            step: 0,
            total_rays: 0,
            total_samples: 0,
            seconds_before: 0.0,
            fingerprint,
        })
    }

    /// Continues from a saved state: the field's shape and parameters, both optimisers,
    /// the occupancy grid, the counters and the loss curve.
    fn restore<F: Trainable<Tape = T>>(
        &mut self,
        field: &mut F,
        s: TrainState,
        path: &std::path::Path,
    ) -> Result<(), RenderError> {
        let bad = |detail: String| RenderError::BadState {
            path: path.to_path_buf(),
            detail,
        };
        let h = s.header;
        if h.fingerprint != self.fingerprint {
            return Err(RenderError::StateMismatch {
                path: path.to_path_buf(),
            });
        }
        field.reshape(&h.spec).map_err(|e| bad(e.to_string()))?;
        if field.num_params() != s.params.len() {
            return Err(bad(format!(
                "{} parameters for a field of {}",
                s.params.len(),
                field.num_params()
            )));
        }
        field.params_mut().copy_from_slice(&s.params);
        self.adam = Adam::from_moments(self.adam_cfg, s.adam_m, s.adam_v, h.adam_steps)
            .ok_or_else(|| bad("the Adam moments differ in length".into()))?;
        let (m, v, bt) = h.beta_adam;
        self.beta = [h.beta];
        self.beta_adam = Adam::from_moments(self.beta_adam.config, vec![m], vec![v], bt)
            .ok_or_else(|| bad("beta's Adam state".into()))?;
        let n = field.num_params();
        self.chunks = (0..h.chunks.max(1)).map(|_| Chunk::new(n)).collect();
        match (&mut self.sampler, s.occupancy) {
            (AnySampler::Occupancy(o), Some(bits)) => {
                if !o.grid.set_bits(&bits) {
                    return Err(bad("the occupancy grid has another size".into()));
                }
            }
            (AnySampler::Stratified(_), None) => {}
            _ => return Err(bad("the sampler differs".into())),
        }
        self.curve = h.curve;
        self.next_upsample = h.next_upsample;
        self.step = h.step;
        self.total_rays = h.total_rays;
        self.total_samples = h.total_samples;
        self.seconds_before = h.seconds;
        Ok(())
    }

    /// Writes the resumable state to `config.state_path`, when there is one.
    fn save_state<F: Trainable<Tape = T>>(&self, field: &F, secs: f64) -> Result<(), RenderError> {
        let Some(path) = &self.config.state_path else {
            return Ok(());
        };
        let (m, v) = self.adam.moments();
        let (bm, bv) = self.beta_adam.moments();
        let header = StateHeader {
            version: STATE_VERSION,
            fingerprint: self.fingerprint.clone(),
            step: self.step,
            total_rays: self.total_rays,
            total_samples: self.total_samples,
            next_upsample: self.next_upsample,
            chunks: self.chunks.len(),
            beta: self.beta[0],
            beta_adam: (bm[0], bv[0], self.beta_adam.steps()),
            adam_steps: self.adam.steps(),
            seconds: secs,
            spec: field.spec(),
            curve: self.curve.clone(),
            arrays: Vec::new(),
        };
        let bits = self.sampler.grid().map(OccupancyGrid::bits);
        save_state(path, &header, field.params(), m, v, bits)
    }

    /// Training progress in \[0, 1\] after `self.step` steps and `secs` seconds.
    fn progress_at(&self, secs: f64) -> f64 {
        let a = self
            .config
            .steps
            .map_or(0.0, |s| self.step as f64 / s as f64);
        let b = self.config.seconds.map_or(0.0, |s| secs / s);
        a.max(b)
    }

    /// Coarse-to-fine: resamples the field at every upsampling point reached; a new shape
    /// resets the optimiser and the gradient buffers.
    fn upsample_if_due<F: Trainable<Tape = T>>(
        &mut self,
        field: &mut F,
        frac: f64,
    ) -> Result<(), RenderError> {
        let ups = &self.config.upsample;
        while self.next_upsample < ups.len() && frac >= ups[self.next_upsample].0 {
            if field.set_resolution(ups[self.next_upsample].1)? {
                self.adam = Adam::new(field.num_params(), self.adam_cfg);
                for c in &mut self.chunks {
                    c.grad = vec![0.0; field.num_params()];
                    c.mask = TouchMask::new(field.num_params());
                }
            }
            self.next_upsample += 1;
        }
        Ok(())
    }

    /// The march step for the field's current resolution: the configured step, times the
    /// ratio of the final to the current resolution while a voxel field is coarser than it
    /// ends and `coarse_steps` is on.
    fn sync_step<F: Trainable<Tape = T>>(&mut self, field: &F) {
        if let (
            AnySampler::Occupancy(s),
            SamplerConfig::Occupancy {
                step, coarse_steps, ..
            },
        ) = (&mut self.sampler, &self.config.sampler)
        {
            s.step = match field.spec() {
                FieldSpec::Voxel(c) if *coarse_steps => {
                    let last = final_resolution(c.resolution, self.config);
                    step * (last as f32 / c.resolution.max(1) as f32).max(1.0)
                }
                _ => *step,
            };
        }
    }

    /// Clears the occupancy cells the field has left empty, every `prune_every` steps.
    fn prune_if_due<F: Trainable<Tape = T>>(&mut self, field: &F) {
        if let (
            AnySampler::Occupancy(s),
            SamplerConfig::Occupancy {
                prune_every,
                prune_threshold,
                ..
            },
        ) = (&mut self.sampler, &self.config.sampler)
            && *prune_every > 0
            && self.step > 0
            && self.step.is_multiple_of(*prune_every)
        {
            s.grid.prune(field, *prune_threshold);
        }
    }

    /// One optimiser step: draw a batch, sample it, forward and backward per chunk, merge the
    /// chunks' gradients and step Adam (and `beta`).
    fn step<F: Trainable<Tape = T>>(
        &mut self,
        field: &mut F,
        frac: f64,
    ) -> Result<StepStats, RenderError> {
        let config = self.config;
        let step = self.step;
        self.adam.config.lr = config.lr_schedule.at(config.lr, frac);
        let mut rng = Pcg32::seed_from_u64(config.seed ^ step.wrapping_mul(0x2545_f491_4f6c_dd1d));
        self.pool.draw(
            config.batch_rays,
            config.edge_fraction,
            &mut rng,
            &mut self.rays,
        );
        self.targets.clear();
        self.targets.extend(self.rays.iter().map(|r| r.target));
        let (w_edge, w_bg) = wmse_weights(&self.targets);

        let rays = &self.rays;
        let per = rays.len().div_ceil(self.chunks.len());
        let smp = self.sampler.as_dyn();
        let seed = config.seed;
        let span = |k: usize| ((k * per).min(rays.len()), ((k + 1) * per).min(rays.len()));
        self.chunks.par_iter_mut().enumerate().for_each(|(k, c)| {
            let (lo, hi) = span(k);
            sample_chunk(c, &rays[lo..hi], lo, smp, seed, step);
        });
        let samples: usize = self.chunks.iter().map(|c| c.ts.len()).sum();
        let norms = Norms {
            batch: rays.len(),
            samples,
            neg_samples: self.chunks.iter().map(|c| c.neg_samples).sum(),
            w_edge,
            w_bg,
            beta: self.beta[0],
        };
        {
            let f = &*field;
            self.chunks.par_iter_mut().enumerate().for_each(|(k, c)| {
                let (lo, hi) = span(k);
                forward_backward(c, f, &rays[lo..hi], &norms);
            });
        }
        let mut parts = [0.0f64; 3];
        let mut d_beta = 0.0f64;
        for c in &self.chunks {
            for (l, cl) in parts.iter_mut().zip(c.losses) {
                *l += cl;
            }
            d_beta += c.d_beta;
        }
        let total = (parts[0] + parts[1] + f64::from(SPARSITY_WEIGHT) * parts[2]) as f32;
        if !total.is_finite() {
            return Err(RenderError::Diverged { step, loss: total });
        }
        let n_rays = rays.len();
        if samples > 0 {
            self.merge_and_step(field);
        }
        if config.beta_lr > 0.0 {
            self.beta_adam.step(&mut self.beta, &[d_beta as f32]);
        }
        self.step += 1;
        self.total_rays += n_rays as u64;
        self.total_samples += samples as u64;
        Ok(StepStats {
            total,
            parts,
            samples,
            rays: n_rays,
        })
    }

    /// Merges the chunks' gradients into chunk 0's buffer and steps Adam on the field.
    fn merge_and_step<F: Trainable<Tape = T>>(&mut self, field: &mut F) {
        let (first, rest) = self.chunks.split_at_mut(1);
        let g0 = &mut first[0];
        let sparse = !g0.mask.is_empty() || rest.iter().any(|c| !c.mask.is_empty());
        if sparse {
            // Touched sets as bit masks, walked in parameter order and in parallel: the
            // grids are far larger than the cache, so scattered index lists would miss it
            // on every entry.
            for c in rest.iter_mut() {
                merge_masked(&mut g0.grad, &mut g0.mask, &mut c.grad, &mut c.mask);
            }
            self.adam
                .step_masked(field.params_mut(), &mut g0.grad, &mut g0.mask);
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
            self.adam.step(field.params_mut(), &g0.grad);
            g0.grad.par_chunks_mut(1 << 14).for_each(|g| g.fill(0.0));
        }
    }

    /// Records the loss curve every `log_every` steps (and at the first).
    fn log(&mut self, s: &StepStats, secs: f64) {
        if self.step == 1 || self.step.is_multiple_of(self.config.log_every.max(1)) {
            self.curve.push(LossRecord {
                step: self.step,
                seconds: secs,
                loss: s.total,
                wmse: s.parts[0] as f32,
                consistency: s.parts[1] as f32,
                sparsity: s.parts[2] as f32,
                lr: self.adam.config.lr,
                beta: self.beta[0],
                samples_per_ray: s.samples as f32 / s.rays.max(1) as f32,
            });
        }
    }

    /// Writes the field's checkpoint every `checkpoint_every` steps.
    fn checkpoint_if_due<F: Trainable<Tape = T>>(
        &self,
        field: &F,
        scene: &Scene,
    ) -> Result<(), RenderError> {
        if self.config.checkpoint_every > 0
            && self.step.is_multiple_of(self.config.checkpoint_every)
            && let Some(path) = &self.config.checkpoint_path
        {
            FieldCheckpoint::save_field(
                field,
                &checkpoint_meta(self.step, self.beta[0], scene),
                path,
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::LrSchedule;
    use crate::synthetic::wire_cube_scene;
    use nef_field::Field;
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
                coarse_steps: false,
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
        let ra = train(&scene, &mut a, &cfg, |_| calls += 1).unwrap().report;
        assert_eq!(calls, 60);
        assert_eq!(ra.steps, 60);
        let first = ra.curve[0].loss;
        let last = ra.final_loss().unwrap();
        assert!(last < 0.7 * first, "loss {first} -> {last}");
        let mut b = small_field();
        let rb = train(&scene, &mut b, &cfg, |_| {}).unwrap().report;
        let la: Vec<f32> = ra.curve.iter().map(|r| r.loss).collect();
        let lb: Vec<f32> = rb.curve.iter().map(|r| r.loss).collect();
        assert_eq!(la, lb, "same seed and chunks must give the same losses");
        assert_eq!(a.params(), b.params());
        // The report serialises.
        let d = tempfile::tempdir().unwrap();
        ra.write_json(d.path().join("train.json")).unwrap();
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.path().join("train.json")).unwrap()).unwrap();
        assert_eq!(v["steps"], 60);
    }

    /// With `coarse_steps`, the 32^3 half of a 32 -> 64 run marches with twice the step (half
    /// the samples per ray) and the 64^3 half with the configured one; training still learns.
    #[test]
    fn coarse_steps_halve_the_samples_while_the_grid_is_coarse() {
        let scene = wire_cube_scene(16, 48).unwrap();
        let plain = small_config();
        let mut coarse = small_config();
        if let SamplerConfig::Occupancy { coarse_steps, .. } = &mut coarse.sampler {
            *coarse_steps = true;
        }
        let run = |cfg: &TrainConfig| {
            let mut f = small_field();
            train(&scene, &mut f, cfg, |_| {}).unwrap().report
        };
        let (p, c) = (run(&plain), run(&coarse));
        let spr = |r: &TrainReport, step: u64| {
            r.curve
                .iter()
                .find(|e| e.step == step)
                .map(|e| e.samples_per_ray)
                .unwrap()
        };
        // The same field and occupancy at step 1: the ratio is the steps' ratio.
        let ratio = spr(&c, 1) / spr(&p, 1);
        assert!((ratio - 0.5).abs() < 0.05, "samples per ray ratio {ratio}");
        // After the upsampling at step 30 both march with 0.01 (the grids differ by then, so
        // only about the same count).
        let late = spr(&c, 60) / spr(&p, 60);
        assert!(late > 0.7 && late < 1.4, "late ratio {late}");
        let (first, last) = (c.curve[0].loss, c.final_loss().unwrap());
        assert!(last < 0.7 * first, "loss {first} -> {last}");
    }

    /// The paper's network (792,962 parameters, hand-written backward) on a short run: its
    /// loss falls and its density concentrates on the cube's edges.
    #[test]
    fn the_paper_mlp_learns_the_wire_cube() {
        let scene = wire_cube_scene(16, 48).unwrap();
        let cfg = TrainConfig {
            // The paper's learning rate; about a minute and a half on two cores.
            steps: Some(300),
            batch_rays: 256,
            lr: 5e-4,
            lr_schedule: LrSchedule::Constant,
            upsample: Vec::new(),
            // Samples 0.02 apart (small_config's 0.01 took 150 s instead of 100 s; 128 rays
            // per step instead of 256 stay on the plateau).
            sampler: SamplerConfig::Occupancy {
                resolution: 32,
                dilate_px: 1,
                min_view_fraction: 0.5,
                step: 0.02,
                max_samples: 128,
                prune_every: 20,
                prune_threshold: 0.05,
                coarse_steps: false,
            },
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
        let ratio0 = density(&f, &on) / density(&f, &off);
        let r = train(&scene, &mut f, &cfg, |_| {}).unwrap().report;
        // It sits on a plateau for about 190 steps, then finds the edges.
        let first = r.curve[0].loss;
        let tail = &r.curve[r.curve.len() - 20..];
        let last = tail.iter().map(|c| c.loss).sum::<f32>() / 20.0;
        assert!(
            last < 0.7 * first,
            "loss {first} -> {last} (mean of the last 20 steps)"
        );
        // How far past the plateau 300 steps get depends on rounding (with samples 0.01 apart
        // the ratio was above 10 with an accumulated sample distance and 4.9 with t0 + k
        // step; 0.02 apart it is 29.9, the loss falling to 0.52 of its start), so the bar is
        // 3, and 3 times the untrained network's own ratio.
        let (d_on, d_off) = (density(&f, &on), density(&f, &off));
        assert!(
            d_on > 3.0 * d_off && d_on / d_off > 3.0 * ratio0,
            "density on the edges {d_on}, off them {d_off} (untrained ratio {ratio0})"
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
        let (q, meta) = AnyField::load(&path).unwrap();
        assert!(matches!(q, AnyField::Voxel(_)));
        assert_eq!(meta.step, 4);
        assert_eq!(meta.bounds, Some(scene.bounds));
        let (mut e1, mut e2) = ([0.0], [0.0]);
        nef_field::EdgeDensity::density(&q, &[[0.25, 0.25, 0.5]], &mut e1);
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
        let r = train(&scene, &mut f, &cfg, |_| {}).unwrap().report;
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
