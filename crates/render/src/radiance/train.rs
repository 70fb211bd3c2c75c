//! EdgeNeRF's training of a radiance grid from a few views: the photometric loss on random
//! 2x2 patches, and on each patch the depth and normal hinges over the pixels that are not on
//! an image edge, so depth and normals are smoothed inside regions and may jump at edges.

// Loops over the 3 axes and the 4 rays of a patch index several arrays at once; NaN
// guards read best as negated comparisons.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use std::time::Instant;

use nef_field::{
    Adam, AdamConfig, RadianceField, RadianceGrid, RadianceGridConfig, TouchMask, merge_masked,
};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{
    MarchSettings, Occupancy, RadianceRay, RayOutput, RayOutputGrad, RayScratch, march_backward,
    march_forward,
};
use crate::{Progress, RenderError};

/// A training view: one ray and one colour per pixel, and EdgeNeRF's edge gate.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainImage {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The pixels' rays, row-major.
    pub rays: Vec<RadianceRay>,
    /// The pixels' colours, row-major.
    pub rgb: Vec<[f32; 3]>,
    /// EdgeNeRF's `e`: 1 where the pixel is not on an image edge (smoothing applies), 0 on
    /// edges, row-major.
    pub smooth: Vec<f32>,
    /// Whether the colours are observed: `false` for a virtual view between the cameras,
    /// whose patches only carry the depth and normal smoothing (RegNeRF's unseen-view
    /// regularisation); its `rgb` is ignored.
    pub observed: bool,
}

/// EdgeNeRF's regularisation: on a 2x2 patch with mean depth `z_m` and mean normal `n_m`,
/// `depth_weight * sum_i max(e_i |z_i - z_m| - depth_tau, 0)` and
/// `normal_weight * sum_i max(e_i |n_i - n_m|^2 - normal_tau, 0)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EdgeRegConfig {
    /// Weight of the depth hinge.
    pub depth_weight: f32,
    /// Margin of the depth hinge (ray-parameter units).
    pub depth_tau: f32,
    /// Weight of the normal hinge (0 skips the normals altogether).
    pub normal_weight: f32,
    /// Margin of the normal hinge.
    pub normal_tau: f32,
}

impl Default for EdgeRegConfig {
    fn default() -> Self {
        Self {
            depth_weight: 0.1,
            depth_tau: 0.001,
            normal_weight: 0.001,
            normal_tau: 0.01,
        }
    }
}

/// Settings of [`train_radiance`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadianceTrainConfig {
    /// The grid at the end of training (and its box, initial logits).
    pub grid: RadianceGridConfig,
    /// Coarse-to-fine: training starts at the final resolution / 2^(levels - 1) and doubles
    /// it at each of these fractions of the steps (one fraction per doubling).
    pub upsample_at: Vec<f32>,
    /// Optimisation steps.
    pub steps: usize,
    /// 2x2 patches per step (4 rays each).
    pub patches: usize,
    /// Adam's learning rate at the start ...
    pub lr: f32,
    /// ... decayed exponentially to this at the end.
    pub lr_final: f32,
    /// Weights of the squared-difference smoothness of neighbouring vertices (density logit,
    /// colour logits) on the vertices a step touched.
    pub smoothness: [f32; 2],
    /// Samples per voxel along a ray.
    pub samples_per_voxel: f32,
    /// The march's transmittance threshold.
    pub min_transmittance: f32,
    /// Colour behind the field.
    pub background: [f32; 3],
    /// EdgeNeRF's depth and normal terms (`None`: the photometric loss alone).
    pub edge_reg: Option<EdgeRegConfig>,
    /// FreeNeRF's occlusion prior: `(t, weight)` adds `weight * sum sigma` over the samples
    /// of each ray before parameter `t` (near the camera, where few-view fields grow
    /// floaters); `None`: off.
    #[serde(default)]
    pub occlusion: Option<(f32, f32)>,
    /// Fraction of the patches drawn from the virtual (unobserved) views, when there are any.
    #[serde(default)]
    pub unseen_fraction: f32,
    /// Skip empty space from this fraction of the steps on (`None`: never).
    pub occupancy_from: Option<f32>,
    /// Density below which a coarse cell counts as empty; 0 means the density whose sample
    /// has an opacity of 1e-4.
    pub occupancy_min_sigma: f32,
    /// Seed of the patch draws and the sample jitter.
    pub seed: u64,
    /// A background of its own behind each observed view: a bilinear grid of this many
    /// vertices a side, learnt with the field (photographs of an object over a background
    /// outside the field's box, which no 3D field can explain from every view); `None`: the
    /// constant `background`.
    #[serde(default)]
    pub view_background: Option<u32>,
    /// Weight of the binary entropy of each ray's opacity (Neural Volumes' opacity prior):
    /// it pushes every ray to be either empty or opaque, against the haze a field grows
    /// behind photographs whose backgrounds differ from view to view; 0: off.
    #[serde(default)]
    pub opacity_entropy: f32,
    /// The entropy applies from this fraction of the steps on, once the field has taken the
    /// object's shape (from the start it empties every ray).
    #[serde(default)]
    pub opacity_entropy_from: f32,
}

/// The 4 vertices (flat index within a view) and bilinear weights of a per-view background
/// of `side x side` colour vertices over a `width x height` image, at pixel centre
/// `(x + 0.5, y + 0.5)`; vertex `(i, j)` lies at `(i / (side - 1) * width, j / (side - 1) *
/// height)`.
fn background_weights(side: u32, width: u32, height: u32, x: u32, y: u32) -> [(usize, f32); 4] {
    let s = side.max(2) as usize;
    let at = |p: u32, n: u32| {
        let f = ((p as f32 + 0.5) / n.max(1) as f32 * (s - 1) as f32).clamp(0.0, (s - 1) as f32);
        let i = (f.floor() as usize).min(s - 2);
        (i, f - i as f32)
    };
    let (i, fx) = at(x, width);
    let (j, fy) = at(y, height);
    [
        (j * s + i, (1.0 - fx) * (1.0 - fy)),
        (j * s + i + 1, fx * (1.0 - fy)),
        ((j + 1) * s + i, (1.0 - fx) * fy),
        ((j + 1) * s + i + 1, fx * fy),
    ]
}

/// One point of the loss curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadianceLossRecord {
    /// Step (1-based).
    pub step: usize,
    /// Seconds since the start.
    pub seconds: f64,
    /// Mean squared colour error of the step's rays.
    pub mse: f32,
    /// PSNR of that error (dB).
    pub psnr: f32,
    /// The depth hinge (weighted).
    pub depth_reg: f32,
    /// The normal hinge (weighted).
    pub normal_reg: f32,
    /// The opacity entropy (weighted, per ray; 0 while it is off).
    #[serde(default)]
    pub entropy: f32,
    /// Samples evaluated per ray.
    pub samples_per_ray: f32,
    /// Grid resolution.
    pub resolution: [usize; 3],
}

/// What [`train_radiance`] reports (written as `train.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadianceTrainReport {
    /// Format version.
    pub version: u32,
    /// Steps taken.
    pub steps: usize,
    /// Training time.
    pub seconds: f64,
    /// Rays per second.
    pub rays_per_second: f64,
    /// Mean samples per ray.
    pub samples_per_ray: f64,
    /// Occupied fraction of the occupancy grid at the end (1 without one).
    pub occupied_fraction: f64,
    /// The loss curve, every 50 steps and the last.
    pub losses: Vec<RadianceLossRecord>,
    /// The settings.
    pub config: RadianceTrainConfig,
}

/// The edge gate `e` of EdgeNeRF from an edge map: 1 where the pixel and its neighbours
/// within `dilate` pixels are below `threshold`, 0 elsewhere.
pub fn edge_free_mask(
    edges: &[f32],
    width: u32,
    height: u32,
    threshold: f32,
    dilate: u32,
) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let r = dilate as usize;
    let mut out = vec![1.0; w * h];
    for y in 0..h {
        for x in 0..w {
            if edges[y * w + x] >= threshold {
                for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        out[yy * w + xx] = 0.0;
                    }
                }
            }
        }
    }
    out
}

/// Per-worker buffers.
struct Worker {
    grad: Vec<f32>,
    touched: TouchMask,
    scratch: [RayScratch<<RadianceGrid as RadianceField>::Tape>; 4],
    rng: Pcg64Mcg,
    mse: f64,
    observed_rays: u64,
    depth_reg: f64,
    normal_reg: f64,
    entropy: f64,
    samples: u64,
    /// The per-view backgrounds' gradient (empty without them).
    bg_grad: Vec<f32>,
}

impl Worker {
    fn new(n: usize, n_bg: usize, seed: u64) -> Self {
        Self {
            bg_grad: vec![0.0; n_bg],
            grad: vec![0.0; n],
            touched: TouchMask::new(n),
            scratch: Default::default(),
            rng: Pcg64Mcg::seed_from_u64(seed),
            mse: 0.0,
            observed_rays: 0,
            entropy: 0.0,
            depth_reg: 0.0,
            normal_reg: 0.0,
            samples: 0,
        }
    }
}

/// Where a patch lies: view and top-left pixel.
#[derive(Debug, Clone, Copy)]
struct Patch {
    view: u32,
    x: u32,
    y: u32,
}

fn validate(images: &[TrainImage], cfg: &RadianceTrainConfig) -> Result<(), RenderError> {
    let bad = |detail: String| Err(RenderError::InvalidConfig { detail });
    cfg.grid.validate()?;
    if !images.iter().any(|i| i.observed) {
        return bad("radiance training needs at least one observed view".into());
    }
    for (i, im) in images.iter().enumerate() {
        let n = im.width as usize * im.height as usize;
        if im.width < 2
            || im.height < 2
            || im.rays.len() != n
            || im.rgb.len() != n
            || im.smooth.len() != n
        {
            return bad(format!(
                "training view {i}: {}x{} pixels with {} rays, {} colours, {} gate values",
                im.width,
                im.height,
                im.rays.len(),
                im.rgb.len(),
                im.smooth.len()
            ));
        }
    }
    if cfg.steps == 0 || cfg.patches == 0 {
        return bad("radiance training needs at least one step of at least one patch".into());
    }
    if !(cfg.lr > 0.0 && cfg.lr_final > 0.0 && cfg.samples_per_voxel > 0.0) {
        return bad("learning rates and samples per voxel must be positive".into());
    }
    let levels = cfg.upsample_at.len() as u32;
    if cfg.grid.resolution.iter().any(|&r| (r >> levels) < 2) {
        return bad(format!(
            "resolution {:?} cannot be halved {levels} times",
            cfg.grid.resolution
        ));
    }
    Ok(())
}

/// The march step for a grid: `1 / samples_per_voxel` of its smallest voxel edge.
fn march_for(grid: &RadianceGridConfig, cfg: &RadianceTrainConfig) -> MarchSettings {
    let voxel = (0..3)
        .map(|a| (grid.max[a] - grid.min[a]) / (grid.resolution[a] - 1) as f32)
        .fold(f32::INFINITY, f32::min);
    MarchSettings {
        step: voxel / cfg.samples_per_voxel,
        min_transmittance: cfg.min_transmittance,
        background: cfg.background,
        chunk: 16,
        near_t: cfg.occlusion.map_or(0.0, |o| o.0),
    }
}

/// The march settings a field trained with `cfg` is rendered with.
pub fn render_settings(cfg: &RadianceTrainConfig) -> MarchSettings {
    march_for(&cfg.grid, cfg)
}

fn occupancy_of(grid: &RadianceGrid, min_sigma: f32, march: &MarchSettings) -> Occupancy {
    let min_sigma = if min_sigma > 0.0 {
        min_sigma
    } else {
        1e-4 / march.step
    };
    let c = grid.config();
    let cells = c.resolution.map(|r| (r / 4).max(1));
    Occupancy {
        cells,
        min: c.min,
        max: c.max,
        occupied: grid.occupied_cells(cells, min_sigma),
    }
}

/// Each view's background starts as the mean colour of its outermost pixels, everywhere: the
/// field, not the background, must explain the object from the start.
fn initial_backgrounds(images: &[TrainImage], side: u32) -> Vec<f32> {
    let n = (side * side) as usize;
    let mut out = Vec::with_capacity(images.len() * n * 3);
    for im in images {
        let (w, h) = (im.width as usize, im.height as usize);
        let mut sum = [0.0f64; 3];
        let mut count = 0usize;
        for y in 0..h {
            for x in 0..w {
                if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                    let c = im.rgb[y * w + x];
                    for a in 0..3 {
                        sum[a] += f64::from(c[a]);
                    }
                    count += 1;
                }
            }
        }
        let mean = sum.map(|v| (v / count.max(1) as f64) as f32);
        for _ in 0..n {
            out.extend_from_slice(&mean);
        }
    }
    out
}

/// Trains a radiance grid on `images` (with a learnt background behind each view when
/// `cfg.view_background` asks for one), calling `progress` every few steps.
pub fn train_radiance(
    images: &[TrainImage],
    cfg: &RadianceTrainConfig,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(RadianceGrid, RadianceTrainReport), RenderError> {
    validate(images, cfg)?;
    let bg_side = cfg.view_background.map(|s| s.max(2));
    let mut bg = bg_side.map_or_else(Vec::new, |side| initial_backgrounds(images, side));
    let mut adam_bg = Adam::new(
        bg.len(),
        AdamConfig {
            lr: 0.01,
            beta1: 0.9,
            beta2: 0.99,
            eps: 1e-8,
        },
    );
    let start = Instant::now();
    let levels = cfg.upsample_at.len();
    let res_at = |level: usize| {
        cfg.grid
            .resolution
            .map(|r| ((r - 1) >> (levels - level)) + 1)
    };
    let mut level = 0;
    let mut grid = RadianceGrid::new(RadianceGridConfig {
        resolution: res_at(0),
        ..cfg.grid
    })?;
    let adam_cfg = AdamConfig {
        lr: cfg.lr,
        beta1: 0.9,
        beta2: 0.99,
        eps: 1e-8,
    };
    let mut adam = Adam::new(grid.params().len(), adam_cfg);
    let threads = rayon::current_num_threads().max(1);
    let mut workers: Vec<Worker> = (0..threads)
        .map(|w| {
            Worker::new(
                grid.params().len(),
                bg.len(),
                cfg.seed ^ (0x9e37_79b9_7f4a_7c15u64.wrapping_mul(w as u64 + 1)),
            )
        })
        .collect();
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
    let (seen, unseen): (Vec<usize>, Vec<usize>) =
        (0..images.len()).partition(|&i| images[i].observed);
    let mut losses = Vec::new();
    let mut total_samples = 0u64;
    let mut occupancy: Option<Occupancy> = None;
    let occ_from = cfg.occupancy_from.map(|f| (f * cfg.steps as f32) as usize);
    let normals = cfg.edge_reg.is_some_and(|e| e.normal_weight > 0.0);
    let mut patches = vec![
        Patch {
            view: 0,
            x: 0,
            y: 0
        };
        cfg.patches
    ];
    for step in 0..cfg.steps {
        // Coarse to fine.
        while level < levels && step >= (cfg.upsample_at[level] * cfg.steps as f32) as usize {
            level += 1;
            grid = grid.upsampled(res_at(level))?;
            adam = Adam::new(grid.params().len(), adam_cfg);
            for w in &mut workers {
                w.grad = vec![0.0; grid.params().len()];
                w.touched = TouchMask::new(grid.params().len());
            }
            if occupancy.is_some() {
                occupancy = Some(occupancy_of(
                    &grid,
                    cfg.occupancy_min_sigma,
                    &march_for(grid.config(), cfg),
                ));
            }
        }
        if occ_from.is_some_and(|s| step >= s) && (occupancy.is_none() || step % 500 == 0) {
            occupancy = Some(occupancy_of(
                &grid,
                cfg.occupancy_min_sigma,
                &march_for(grid.config(), cfg),
            ));
        }
        let frac = step as f32 / cfg.steps as f32;
        adam.config.lr = cfg.lr * (cfg.lr_final / cfg.lr).powf(frac);
        for p in &mut patches {
            let pool = if !unseen.is_empty() && rng.random::<f32>() < cfg.unseen_fraction {
                &unseen
            } else {
                &seen
            };
            let view = pool[rng.random_range(0..pool.len())];
            let im = &images[view];
            *p = Patch {
                view: view as u32,
                x: rng.random_range(0..im.width - 1),
                y: rng.random_range(0..im.height - 1),
            };
        }
        let march = march_for(grid.config(), cfg);
        let per = patches.len().div_ceil(threads);
        // Losses summed over rays, not averaged: Adam does not mind the scale, but a mean
        // over thousands of rays puts a vertex's gradient near Adam's epsilon.
        let scale = 1.0 / 3.0;
        let reg_scale = 1.0;
        let field = &grid;
        let occ = occupancy.as_ref();
        let backgrounds = bg_side.map(|side| (side, bg.as_slice()));
        workers
            .par_iter_mut()
            .zip(patches.par_chunks(per))
            .for_each(|(w, chunk)| {
                for p in chunk {
                    train_patch(
                        field,
                        images,
                        p,
                        &march,
                        occ,
                        normals,
                        cfg.edge_reg,
                        cfg.occlusion,
                        scale,
                        reg_scale,
                        backgrounds,
                        if frac >= cfg.opacity_entropy_from {
                            cfg.opacity_entropy
                        } else {
                            0.0
                        },
                        w,
                    );
                }
            });
        // Merge, smooth, step.
        let (first, rest) = workers.split_first_mut().expect("at least one worker");
        for w in rest.iter_mut() {
            merge_masked(
                &mut first.grad,
                &mut first.touched,
                &mut w.grad,
                &mut w.touched,
            );
        }
        if cfg.smoothness != [0.0, 0.0] {
            grid.add_smoothness_gradient(cfg.smoothness, &mut first.grad, &first.touched);
        }
        adam.step_masked(grid.params_mut(), &mut first.grad, &mut first.touched);
        if !bg.is_empty() {
            for w in rest.iter_mut() {
                for (a, b) in first.bg_grad.iter_mut().zip(&mut w.bg_grad) {
                    *a += std::mem::take(b);
                }
            }
            adam_bg.step(&mut bg, &first.bg_grad);
            first.bg_grad.fill(0.0);
            for c in &mut bg {
                *c = c.clamp(0.0, 1.0);
            }
        }
        let (mut mse, mut dreg, mut nreg, mut samples, mut observed) = (0.0, 0.0, 0.0, 0u64, 0u64);
        let mut entropy = 0.0;
        for w in &mut workers {
            mse += std::mem::take(&mut w.mse);
            observed += std::mem::take(&mut w.observed_rays);
            dreg += std::mem::take(&mut w.depth_reg);
            nreg += std::mem::take(&mut w.normal_reg);
            entropy += std::mem::take(&mut w.entropy);
            samples += std::mem::take(&mut w.samples);
        }
        total_samples += samples;
        let rays = 4.0 * patches.len() as f64;
        let mse = (mse / (3.0 * observed.max(1) as f64)) as f32;
        if !mse.is_finite() {
            return Err(RenderError::Diverged {
                step: step as u64 + 1,
                loss: mse,
            });
        }
        let seconds = start.elapsed().as_secs_f64();
        if (step + 1) % 50 == 0 || step + 1 == cfg.steps {
            losses.push(RadianceLossRecord {
                step: step + 1,
                seconds,
                mse,
                psnr: -10.0 * mse.max(1e-12).log10(),
                depth_reg: (dreg / patches.len() as f64) as f32,
                normal_reg: (nreg / patches.len() as f64) as f32,
                entropy: (entropy / rays) as f32,
                samples_per_ray: (samples as f64 / rays) as f32,
                resolution: grid.config().resolution,
            });
        }
        if (step + 1) % 10 == 0 || step + 1 == cfg.steps {
            progress(&Progress {
                step: step as u64 + 1,
                fraction: (step + 1) as f64 / cfg.steps as f64,
                seconds,
                loss: mse,
                rays_per_second: 4.0 * cfg.patches as f64 * (step + 1) as f64 / seconds.max(1e-9),
            });
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let rays = 4.0 * (cfg.patches * cfg.steps) as f64;
    let report = RadianceTrainReport {
        version: 1,
        steps: cfg.steps,
        seconds,
        rays_per_second: rays / seconds.max(1e-9),
        samples_per_ray: total_samples as f64 / rays,
        occupied_fraction: occupancy.as_ref().map_or(1.0, Occupancy::fraction),
        losses,
        config: cfg.clone(),
    };
    Ok((grid, report))
}

/// One patch: march its 4 rays, the losses' gradients, backward into the worker's buffers.
#[allow(clippy::too_many_arguments)]
fn train_patch(
    field: &RadianceGrid,
    images: &[TrainImage],
    p: &Patch,
    march: &MarchSettings,
    occupancy: Option<&Occupancy>,
    normals: bool,
    reg: Option<EdgeRegConfig>,
    occlusion: Option<(f32, f32)>,
    scale: f32,
    reg_scale: f32,
    backgrounds: Option<(u32, &[f32])>,
    opacity_weight: f32,
    w: &mut Worker,
) {
    let im = &images[p.view as usize];
    let width = im.width as usize;
    let px: [usize; 4] =
        std::array::from_fn(|i| (p.y as usize + i / 2) * width + p.x as usize + i % 2);
    let mut out = [RayOutput::default(); 4];
    for i in 0..4 {
        let jitter = w.rng.random::<f32>();
        out[i] = march_forward(
            field,
            &im.rays[px[i]],
            march,
            occupancy,
            jitter,
            normals,
            &mut w.scratch[i],
        );
        w.samples += u64::from(out[i].samples);
    }
    // The view's own background behind the field: O += T (b - background), and T b's share
    // of the colour is what march_backward peels off for the densities.
    let mut bg_at = [[(0usize, 0.0f32); 4]; 4];
    if let Some((side, colors)) = backgrounds {
        let base = p.view as usize * (side * side) as usize;
        for i in 0..4 {
            let (x, y) = (p.x + (i % 2) as u32, p.y + (i / 2) as u32);
            bg_at[i] = background_weights(side, im.width, im.height, x, y);
            let trans = 1.0 - out[i].opacity;
            let mut b = [0.0f32; 3];
            for &(k, wk) in &bg_at[i] {
                for a in 0..3 {
                    b[a] += wk * colors[(base + k) * 3 + a];
                }
            }
            let shift: [f32; 3] = std::array::from_fn(|a| trans * (b[a] - march.background[a]));
            w.scratch[i].shift_color(shift);
            for a in 0..3 {
                out[i].rgb[a] += shift[a];
            }
            for e in &mut bg_at[i] {
                e.0 += base;
                e.1 *= trans;
            }
        }
    }
    let gt: [[f32; 3]; 4] = std::array::from_fn(|i| im.rgb[px[i]]);
    let e: [f32; 4] = std::array::from_fn(|i| im.smooth[px[i]]);
    let scale = if im.observed { scale } else { 0.0 };
    let (losses, mut d) = patch_loss(&out, &gt, &e, reg, normals, scale, reg_scale);
    if opacity_weight > 0.0 {
        for i in 0..4 {
            let (l, g) = opacity_entropy(out[i].opacity, opacity_weight);
            w.entropy += f64::from(l);
            d[i].opacity += reg_scale * g;
        }
    }
    if let Some((_, weight)) = occlusion {
        for g in &mut d {
            g.near_density = weight;
        }
    }
    if im.observed {
        w.mse += losses[0];
        w.observed_rays += 4;
    }
    w.depth_reg += losses[1];
    w.normal_reg += losses[2];
    if backgrounds.is_some() {
        for i in 0..4 {
            for &(k, wt) in &bg_at[i] {
                for a in 0..3 {
                    w.bg_grad[k * 3 + a] += wt * d[i].rgb[a];
                }
            }
        }
    }
    for i in 0..4 {
        march_backward(field, &d[i], &mut w.scratch[i], &mut w.grad, &mut w.touched);
    }
}

/// Opacities are clamped this far inside (0, 1) for the entropy, whose slope is infinite at
/// both ends.
const OPACITY_CLAMP: f32 = 1e-4;

/// `weight` times the binary entropy of `opacity`, and its derivative (0 where the opacity is
/// clamped).
fn opacity_entropy(opacity: f32, weight: f32) -> (f32, f32) {
    let o = opacity.clamp(OPACITY_CLAMP, 1.0 - OPACITY_CLAMP);
    let h = -(o * o.ln() + (1.0 - o) * (1.0 - o).ln());
    let d = if opacity == o {
        ((1.0 - o) / o).ln()
    } else {
        0.0
    };
    (weight * h, weight * d)
}

/// The losses of one 2x2 patch (squared colour error summed, the weighted depth and normal
/// hinges) and their gradients with respect to the 4 rays' outputs; the colour error is
/// scaled by `scale` and the hinges by `reg_scale` in the gradients.
fn patch_loss(
    out: &[RayOutput; 4],
    gt: &[[f32; 3]; 4],
    e: &[f32; 4],
    reg: Option<EdgeRegConfig>,
    normals: bool,
    scale: f32,
    reg_scale: f32,
) -> ([f64; 3], [RayOutputGrad; 4]) {
    let mut losses = [0.0f64; 3];
    let mut d = [RayOutputGrad::default(); 4];
    for i in 0..4 {
        for a in 0..3 {
            let err = out[i].rgb[a] - gt[i][a];
            losses[0] += f64::from(err * err);
            d[i].rgb[a] = 2.0 * err * scale;
        }
    }
    let Some(r) = reg else {
        return (losses, d);
    };
    let z_m = out.iter().map(|o| o.depth).sum::<f32>() / 4.0;
    // d/dz_j of sum_i max(e_i |z_i - z_m| - tau, 0) = sum_i active s_i (delta_ij - 1/4).
    let mut s = [0.0f32; 4];
    for i in 0..4 {
        let dev = out[i].depth - z_m;
        let h = e[i] * dev.abs() - r.depth_tau;
        if h > 0.0 {
            losses[1] += f64::from(r.depth_weight * h);
            s[i] = e[i] * dev.signum();
        }
    }
    let s_m = s.iter().sum::<f32>() / 4.0;
    for i in 0..4 {
        d[i].depth += r.depth_weight * reg_scale * (s[i] - s_m);
    }
    if normals {
        let n_m: [f32; 3] =
            std::array::from_fn(|a| out.iter().map(|o| o.normal[a]).sum::<f32>() / 4.0);
        let mut g = [[0.0f32; 3]; 4];
        for i in 0..4 {
            let dev: [f32; 3] = std::array::from_fn(|a| out[i].normal[a] - n_m[a]);
            let sq = dev[0] * dev[0] + dev[1] * dev[1] + dev[2] * dev[2];
            let h = e[i] * sq - r.normal_tau;
            if h > 0.0 {
                losses[2] += f64::from(r.normal_weight * h);
                g[i] = dev.map(|x| 2.0 * e[i] * x);
            }
        }
        let g_m: [f32; 3] = std::array::from_fn(|a| g.iter().map(|x| x[a]).sum::<f32>() / 4.0);
        for i in 0..4 {
            for a in 0..3 {
                d[i].normal[a] += r.normal_weight * reg_scale * (g[i][a] - g_m[a]);
            }
        }
    }
    (losses, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn patch_loss_gradients_match_finite_differences() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let reg = EdgeRegConfig {
            depth_weight: 0.7,
            depth_tau: 0.01,
            normal_weight: 0.3,
            normal_tau: 0.02,
        };
        for _ in 0..20 {
            let mut out: [RayOutput; 4] = std::array::from_fn(|_| RayOutput {
                rgb: std::array::from_fn(|_| rng.random_range(0.0..1.0)),
                depth: rng.random_range(0.0..1.0),
                normal: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                ..Default::default()
            });
            let gt: [[f32; 3]; 4] =
                std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)));
            let e = [1.0, 0.0, 1.0, 1.0];
            let total = |o: &[RayOutput; 4]| {
                let (l, _) = patch_loss(o, &gt, &e, Some(reg), true, 1.0, 1.0);
                l[0] + l[1] + l[2]
            };
            let (_, d) = patch_loss(&out, &gt, &e, Some(reg), true, 1.0, 1.0);
            let h = 1e-3f32;
            for i in 0..4 {
                let mut check = |get: &mut dyn FnMut(&mut [RayOutput; 4]) -> &mut f32,
                                 analytic: f32| {
                    let v0 = *get(&mut out);
                    let c = total(&out);
                    *get(&mut out) = v0 + h;
                    let a = total(&out);
                    *get(&mut out) = v0 - h;
                    let b = total(&out);
                    *get(&mut out) = v0;
                    let hh = f64::from(h);
                    let (right, left) = ((a - c) / hh, (c - b) / hh);
                    // A hinge's kink within h of the point: one-sided slopes differ; skip it.
                    if (right - left).abs() > 1e-2 * (1.0 + right.abs()) {
                        return;
                    }
                    let fd = (a - b) / (2.0 * hh);
                    assert!(
                        (fd - f64::from(analytic)).abs() < 5e-3 * (1.0 + fd.abs()),
                        "{fd} vs {analytic}"
                    );
                };
                check(&mut |o| &mut o[i].depth, d[i].depth);
                for a in 0..3 {
                    check(&mut |o| &mut o[i].rgb[a], d[i].rgb[a]);
                    check(&mut |o| &mut o[i].normal[a], d[i].normal[a]);
                }
            }
        }
    }

    fn flat_view(color: [f32; 3]) -> TrainImage {
        let (w, h) = (16u32, 12u32);
        let rays = (0..w * h)
            .map(|p| RadianceRay {
                origin: [
                    -0.9 + 1.8 * (p % w) as f32 / w as f32,
                    -0.9 + 1.8 * (p / w) as f32 / h as f32,
                    -1.0,
                ],
                dir: [0.1, 0.0, 2.0],
                t_near: 0.0,
                t_far: 1.0,
            })
            .collect();
        TrainImage {
            width: w,
            height: h,
            rays,
            rgb: vec![color; (w * h) as usize],
            smooth: vec![1.0; (w * h) as usize],
            observed: true,
        }
    }

    pub(crate) fn small_config() -> RadianceTrainConfig {
        RadianceTrainConfig {
            grid: RadianceGridConfig {
                resolution: [17, 17, 17],
                min: [-1.0; 3],
                max: [1.0; 3],
                init_density: -4.0,
                init_color: 0.0,
            },
            upsample_at: vec![0.3],
            steps: 200,
            patches: 64,
            lr: 0.1,
            lr_final: 0.01,
            smoothness: [1e-3, 1e-4],
            samples_per_voxel: 1.0,
            min_transmittance: 1e-3,
            background: [0.0; 3],
            edge_reg: Some(EdgeRegConfig::default()),
            occlusion: Some((0.05, 0.01)),
            unseen_fraction: 0.0,
            occupancy_from: Some(0.5),
            occupancy_min_sigma: 0.05,
            seed: 1,
            view_background: None,
            opacity_entropy: 0.0,
            opacity_entropy_from: 0.0,
        }
    }

    #[test]
    fn view_background_and_entropy_gradients_match_finite_differences() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let config = RadianceGridConfig {
            resolution: [5, 4, 6],
            min: [-1.0; 3],
            max: [1.0; 3],
            init_density: 0.0,
            init_color: 0.0,
        };
        let params: Vec<f32> = (0..config.num_params())
            .map(|i| {
                if i % 4 == 0 {
                    rng.random_range(-1.0..2.0)
                } else {
                    rng.random_range(-2.0..2.0)
                }
            })
            .collect();
        let (w, h) = (5u32, 4u32);
        let mut im = flat_view([0.0; 3]);
        im.width = w;
        im.height = h;
        im.rays = (0..w * h)
            .map(|p| RadianceRay {
                origin: [
                    -0.8 + 0.4 * (p % w) as f32,
                    -0.7 + 0.4 * (p / w) as f32,
                    -1.0,
                ],
                dir: [0.05, -0.02, 1.0],
                t_near: 0.0,
                t_far: 2.0,
            })
            .collect();
        im.rgb = (0..w * h)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
            .collect();
        im.smooth = vec![1.0; (w * h) as usize];
        let images = [im];
        let side = 3u32;
        let bg0: Vec<f32> = (0..side * side * 3)
            .map(|_| rng.random_range(0.0..1.0))
            .collect();
        let march = MarchSettings {
            step: 0.3,
            min_transmittance: 1e-4,
            background: [0.2, 0.1, 0.4],
            chunk: 16,
            near_t: 0.0,
        };
        let patch = Patch {
            view: 0,
            x: 2,
            y: 1,
        };
        // The patch's colour loss and opacity entropy, and the gradients, at given field and
        // background values.
        let run = |params: &[f32], bg: &[f32]| {
            let field = RadianceGrid::with_params(config, params.to_vec()).unwrap();
            let mut wk = Worker::new(params.len(), bg.len(), 9);
            train_patch(
                &field,
                &images,
                &patch,
                &march,
                None,
                false,
                None,
                None,
                1.0,
                1.0,
                Some((side, bg)),
                0.3,
                &mut wk,
            );
            (wk.mse + wk.entropy, wk.grad, wk.bg_grad)
        };
        let (_, grad, bg_grad) = run(&params, &bg0);
        assert!(bg_grad.iter().any(|&g| g.abs() > 1e-3), "{bg_grad:?}");
        let h = 1e-3f32;
        let fd = |loss_at: &dyn Fn(f32) -> f64, v0: f32| {
            (loss_at(v0 + h) - loss_at(v0 - h)) / (2.0 * f64::from(h))
        };
        for k in 0..bg0.len() {
            let at = |v: f32| {
                let mut bg = bg0.clone();
                bg[k] = v;
                run(&params, &bg).0
            };
            let d = fd(&at, bg0[k]);
            assert!(
                (d - f64::from(bg_grad[k])).abs() < 2e-3 * (1.0 + d.abs()),
                "background {k}: {d} vs {}",
                bg_grad[k]
            );
        }
        let mut checked = 0;
        for j in (0..params.len()).filter(|&j| grad[j].abs() > 1e-2) {
            let at = |v: f32| {
                let mut p = params.clone();
                p[j] = v;
                run(&p, &bg0).0
            };
            let d = fd(&at, params[j]);
            assert!(
                (d - f64::from(grad[j])).abs() < 1e-2 * (1.0 + d.abs()),
                "field {j}: {d} vs {}",
                grad[j]
            );
            checked += 1;
        }
        assert!(checked > 10, "{checked} field parameters checked");
    }

    #[test]
    fn the_opacity_entropy_pushes_rays_to_empty_or_opaque() {
        for o in [0.01f32, 0.2, 0.45, 0.5, 0.7, 0.98] {
            let (l, d) = opacity_entropy(o, 0.5);
            let h = 1e-3;
            let fd = (opacity_entropy(o + h, 0.5).0 - opacity_entropy(o - h, 0.5).0) / (2.0 * h);
            assert!((fd - d).abs() < 2e-3, "{o}: {fd} vs {d}");
            assert!((0.0..=0.5 * std::f32::consts::LN_2 + 1e-6).contains(&l));
            // Descent lowers opacities under one half and raises those above.
            assert!(if o < 0.5 {
                d > 0.0
            } else if o > 0.5 {
                d < 0.0
            } else {
                d.abs() < 1e-6
            });
        }
        for o in [0.0, 1.0, -0.1, 1.2] {
            let (l, d) = opacity_entropy(o, 1.0);
            assert!(l.is_finite() && l < 2e-3 && d == 0.0, "{o}: {l} {d}");
        }
    }

    #[test]
    fn a_flat_view_is_learnt() {
        let view = flat_view([0.8, 0.3, 0.1]);
        let (_, report) = train_radiance(&[view], &small_config(), &mut |_| {}).unwrap();
        let last = report.losses.last().unwrap();
        assert!(last.psnr > 30.0, "{:?}", report.losses);
        assert!(
            last.samples_per_ray > 1.0 && last.depth_reg.is_finite(),
            "{last:?}"
        );
    }
}
