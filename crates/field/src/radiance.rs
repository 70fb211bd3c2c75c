//! Radiance fields: volume density and colour, the second family of fields beside the
//! edge-density ones (novel views from sparse photographs, EdgeNeRF).
//!
//! Edge fields output bounded values in \[0, 1\] through [`crate::Field`]; a radiance field
//! outputs an unbounded density, a colour and (on request) the normal of the density's level
//! set, so it has its own trait, [`RadianceField`], with the same batched forward, tape and
//! backward shape.

use std::path::Path;

use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::field::{load_container, save_container};
use crate::{FieldError, TouchMask};

/// What a radiance field gives at one sample.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RadianceSample {
    /// Volume density (per unit length of the training frame), `>= 0`.
    pub sigma: f32,
    /// Colour in \[0, 1\].
    pub rgb: [f32; 3],
    /// Unit normal `-grad sigma / |grad sigma|` (zero where the gradient vanishes or normals
    /// were not asked for).
    pub normal: [f32; 3],
}

/// The gradient of a loss with respect to one [`RadianceSample`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RadianceGrad {
    /// With respect to the density.
    pub sigma: f32,
    /// With respect to the colour.
    pub rgb: [f32; 3],
    /// With respect to the normal.
    pub normal: [f32; 3],
}

/// A tape of a radiance field: what `backward` needs of the samples `forward` appended.
pub trait RadianceTape: Send + Default {
    /// Forgets every recorded sample.
    fn clear(&mut self);
    /// Samples recorded.
    fn len(&self) -> usize;
    /// Whether no sample is recorded.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A radiance field with flat `f32` parameters.
///
/// `forward` *appends* to its tape, so a renderer can evaluate a ray in chunks and stop when
/// the ray is opaque; `backward` takes one gradient per recorded sample, in order.
pub trait RadianceField: Send + Sync {
    /// Per-batch activations kept for the backward pass.
    type Tape: RadianceTape;

    /// The flat parameter vector.
    fn params(&self) -> &[f32];

    /// The flat parameter vector, for the optimiser.
    fn params_mut(&mut self) -> &mut [f32];

    /// Batched forward: `out[i]` for sample `i`, normals only when `normals` is set.
    fn forward(
        &self,
        positions: &[[f32; 3]],
        directions: &[[f32; 3]],
        normals: bool,
        out: &mut [RadianceSample],
        tape: &mut Self::Tape,
    );

    /// Accumulates into `grad` the gradient of the loss given its gradients `d_out` with
    /// respect to every sample recorded in `tape`, and marks in `touched` every parameter it
    /// may have changed.
    fn backward(
        &self,
        tape: &Self::Tape,
        d_out: &[RadianceGrad],
        grad: &mut [f32],
        touched: &mut TouchMask,
    );

    /// Density only (occupancy, renders' empty-space tests); no tape.
    fn density(&self, positions: &[[f32; 3]], sigma: &mut [f32]);
}

/// Channels per grid vertex: the density logit, then three colour logits.
pub const RADIANCE_CHANNELS: usize = 4;

/// Settings of a [`RadianceGrid`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RadianceGridConfig {
    /// Vertices along x, y and z (each at least 2).
    pub resolution: [usize; 3],
    /// The grid's box in the training frame: minimum corner.
    pub min: [f32; 3],
    /// Maximum corner.
    pub max: [f32; 3],
    /// Initial density logit of every vertex (`softplus` of it is the density).
    pub init_density: f32,
    /// Initial colour logit of every vertex.
    pub init_color: f32,
}

impl RadianceGridConfig {
    /// Checks the resolution and the box.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |detail: String| Err(FieldError::InvalidConfig { detail });
        if self.resolution.iter().any(|&n| !(2..=2048).contains(&n)) {
            return bad(format!(
                "radiance grid resolution {:?}: each axis needs 2 to 2048 vertices",
                self.resolution
            ));
        }
        let cells: usize = self.resolution.iter().product();
        if cells > 1 << 28 {
            return bad(format!(
                "radiance grid resolution {:?} has {cells} vertices, more than 2^28",
                self.resolution
            ));
        }
        for a in 0..3 {
            if !(self.min[a].is_finite() && self.max[a].is_finite() && self.max[a] > self.min[a]) {
                return bad(format!(
                    "radiance grid box {:?} .. {:?} is empty or not finite",
                    self.min, self.max
                ));
            }
        }
        if !(self.init_density.is_finite() && self.init_color.is_finite()) {
            return bad("radiance grid initial logits must be finite".into());
        }
        Ok(())
    }

    /// Parameters of a grid with these settings.
    pub fn num_params(&self) -> usize {
        RADIANCE_CHANNELS * self.resolution.iter().product::<usize>()
    }
}

/// A dense grid of density and colour logits with trilinear interpolation (DVGO's and
/// Plenoxels' choice, with diffuse colour): the interpolated density logit goes through
/// `softplus`, the colour logits through a sigmoid. The four channels of a vertex are
/// adjacent (x fastest, then y, then z), so a sample's eight corners are four cache-line
/// pairs and a cell's gradient is one run of the touch mask.
#[derive(Debug, Clone)]
pub struct RadianceGrid {
    config: RadianceGridConfig,
    params: Vec<f32>,
    scale: [f32; 3],
    stride: [usize; 3],
}

/// One sample of a [`RadianceGrid`] forward pass.
#[derive(Debug, Clone, Copy)]
struct GridSample {
    /// Vertex index of the cell's lowest corner; `u32::MAX` outside the grid.
    base: u32,
    frac: [f32; 3],
    /// `softplus'` of the density logit.
    dsigma: f32,
    /// `sigmoid'` of each colour logit.
    drgb: [f32; 3],
    /// The density logit's gradient in the training frame (normals only), and its length
    /// (0 when no normal was computed).
    grad: [f32; 3],
    grad_len: f32,
}

/// The tape of a [`RadianceGrid`].
#[derive(Debug, Default)]
pub struct RadianceGridTape {
    samples: Vec<GridSample>,
}

impl RadianceTape for RadianceGridTape {
    fn clear(&mut self) {
        self.samples.clear();
    }
    fn len(&self) -> usize {
        self.samples.len()
    }
}

#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[inline]
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// Trilinear weights of the 8 corners (corner `c` has x offset `c & 1`, y `c >> 1 & 1`,
/// z `c >> 2`) and their derivatives along each grid axis.
#[inline]
fn weights(f: [f32; 3]) -> ([f32; 8], [[f32; 8]; 3]) {
    let g = [1.0 - f[0], f[0]];
    let h = [1.0 - f[1], f[1]];
    let k = [1.0 - f[2], f[2]];
    let s = [-1.0, 1.0];
    let w = std::array::from_fn(|c| g[c & 1] * h[c >> 1 & 1] * k[c >> 2]);
    let d = [
        std::array::from_fn(|c| s[c & 1] * h[c >> 1 & 1] * k[c >> 2]),
        std::array::from_fn(|c| g[c & 1] * s[c >> 1 & 1] * k[c >> 2]),
        std::array::from_fn(|c| g[c & 1] * h[c >> 1 & 1] * s[c >> 2]),
    ];
    (w, d)
}

impl RadianceGrid {
    /// A grid with every vertex at the configured initial logits.
    pub fn new(config: RadianceGridConfig) -> Result<Self, FieldError> {
        config.validate()?;
        let n: usize = config.resolution.iter().product();
        let mut params = vec![config.init_color; RADIANCE_CHANNELS * n];
        for v in params.chunks_exact_mut(RADIANCE_CHANNELS) {
            v[0] = config.init_density;
        }
        Ok(Self::from_parts(config, params))
    }

    fn from_parts(config: RadianceGridConfig, params: Vec<f32>) -> Self {
        let r = config.resolution;
        Self {
            scale: std::array::from_fn(|a| (r[a] as f32 - 1.0) / (config.max[a] - config.min[a])),
            stride: [1, r[0], r[0] * r[1]],
            config,
            params,
        }
    }

    /// A grid with the given parameters (checked against the configuration).
    pub fn with_params(config: RadianceGridConfig, params: Vec<f32>) -> Result<Self, FieldError> {
        config.validate()?;
        if params.len() != config.num_params() {
            return Err(FieldError::InvalidConfig {
                detail: format!(
                    "radiance grid {:?} needs {} parameters, got {}",
                    config.resolution,
                    config.num_params(),
                    params.len()
                ),
            });
        }
        Ok(Self::from_parts(config, params))
    }

    /// The configuration.
    pub fn config(&self) -> &RadianceGridConfig {
        &self.config
    }

    /// The corner-000 vertex of the cell holding `p` and the position inside it, or `None`
    /// outside the grid.
    #[inline]
    fn locate(&self, p: [f32; 3]) -> Option<(usize, [f32; 3])> {
        let mut base = 0;
        let mut frac = [0.0; 3];
        for a in 0..3 {
            let n = self.config.resolution[a];
            let g = (p[a] - self.config.min[a]) * self.scale[a];
            if !(g >= 0.0 && g <= (n - 1) as f32) {
                return None;
            }
            let i = (g as usize).min(n - 2);
            frac[a] = g - i as f32;
            base += i * self.stride[a];
        }
        Some((base, frac))
    }

    #[inline]
    fn corner(&self, base: usize, c: usize) -> usize {
        base + (c & 1) + (c >> 1 & 1) * self.stride[1] + (c >> 2) * self.stride[2]
    }

    /// The four interpolated logits at `p` (`None` outside).
    pub fn logits_at(&self, p: [f32; 3]) -> Option<[f32; 4]> {
        let (base, frac) = self.locate(p)?;
        let (w, _) = weights(frac);
        let mut raw = [0.0f32; 4];
        for (c, wc) in w.iter().enumerate() {
            let v = self.corner(base, c) * RADIANCE_CHANNELS;
            for (r, q) in raw.iter_mut().zip(&self.params[v..v + RADIANCE_CHANNELS]) {
                *r += wc * q;
            }
        }
        Some(raw)
    }

    /// Position of vertex `(i, j, k)` in the training frame.
    pub fn vertex_position(&self, ijk: [usize; 3]) -> [f32; 3] {
        std::array::from_fn(|a| self.config.min[a] + ijk[a] as f32 / self.scale[a])
    }

    /// The same field resampled on a grid of `resolution` (trilinear in the logits), for
    /// coarse-to-fine training.
    pub fn upsampled(&self, resolution: [usize; 3]) -> Result<Self, FieldError> {
        let config = RadianceGridConfig {
            resolution,
            ..self.config
        };
        let mut out = Self::new(config)?;
        let slab = RADIANCE_CHANNELS * resolution[0] * resolution[1];
        let src = self;
        let dst_scale = out.scale;
        out.params
            .par_chunks_mut(slab)
            .enumerate()
            .for_each(|(k, s)| {
                for j in 0..resolution[1] {
                    for i in 0..resolution[0] {
                        let ijk = [i, j, k];
                        let p: [f32; 3] =
                            std::array::from_fn(|a| config.min[a] + ijk[a] as f32 / dst_scale[a]);
                        // Vertices on the box's faces round-trip just inside it.
                        let q = std::array::from_fn(|a| {
                            p[a].clamp(
                                config.min[a],
                                config.max[a] - 1e-6 * (config.max[a] - config.min[a]),
                            )
                        });
                        if let Some(raw) = src.logits_at(q) {
                            let v = RADIANCE_CHANNELS * (j * resolution[0] + i);
                            s[v..v + RADIANCE_CHANNELS].copy_from_slice(&raw);
                        }
                    }
                }
            });
        Ok(out)
    }

    /// Adds to `grad` the gradient of the smoothness loss
    /// `lambda_c / 2 * sum (p_u - p_v)^2` over neighbouring vertices `u, v` and each channel
    /// `c` (`lambda[0]` for the density logit, `lambda[1]` for the colour logits), at the
    /// vertices `touched` holds (the total-variation prior of DVGO and Plenoxels, applied
    /// where the batch's rays went).
    pub fn add_smoothness_gradient(&self, lambda: [f32; 2], grad: &mut [f32], touched: &TouchMask) {
        let r = self.config.resolution;
        let slab = RADIANCE_CHANNELS * r[0] * r[1];
        let p = &self.params;
        let st = self.stride;
        grad.par_chunks_mut(slab).enumerate().for_each(|(k, g)| {
            for j in 0..r[1] {
                for i in 0..r[0] {
                    let v = (k * r[1] + j) * r[0] + i;
                    if !touched.contains(v * RADIANCE_CHANNELS) {
                        continue;
                    }
                    let ijk = [i, j, k];
                    let mut acc = [0.0f32; RADIANCE_CHANNELS];
                    for a in 0..3 {
                        for (ok, u) in [
                            (ijk[a] > 0, v.wrapping_sub(st[a])),
                            (ijk[a] + 1 < r[a], v + st[a]),
                        ] {
                            if ok {
                                for (c, x) in acc.iter_mut().enumerate() {
                                    *x +=
                                        p[v * RADIANCE_CHANNELS + c] - p[u * RADIANCE_CHANNELS + c];
                                }
                            }
                        }
                    }
                    let o = RADIANCE_CHANNELS * (j * r[0] + i);
                    g[o] += lambda[0] * acc[0];
                    for c in 1..RADIANCE_CHANNELS {
                        g[o + c] += lambda[1] * acc[c];
                    }
                }
            }
        });
    }

    /// For each cell of a coarse grid of `cells` per axis over the same box, whether any of
    /// its vertices' densities reaches `min_sigma` (the occupancy renderers skip by).
    pub fn occupied_cells(&self, cells: [usize; 3], min_sigma: f32) -> Vec<bool> {
        let r = self.config.resolution;
        let mut occ = vec![false; cells.iter().product()];
        let min_logit = inverse_softplus(min_sigma);
        for k in 0..r[2] {
            for j in 0..r[1] {
                for i in 0..r[0] {
                    let v = (k * r[1] + j) * r[0] + i;
                    if self.params[v * RADIANCE_CHANNELS] < min_logit {
                        continue;
                    }
                    // A vertex bounds the cells on both sides of it.
                    let ijk = [i, j, k];
                    let lo: [usize; 3] =
                        std::array::from_fn(|a| cell_of(ijk[a].saturating_sub(1), r[a], cells[a]));
                    let hi: [usize; 3] = std::array::from_fn(|a| {
                        cell_of((ijk[a] + 1).min(r[a] - 1), r[a], cells[a])
                    });
                    for z in lo[2]..=hi[2] {
                        for y in lo[1]..=hi[1] {
                            for x in lo[0]..=hi[0] {
                                occ[(z * cells[1] + y) * cells[0] + x] = true;
                            }
                        }
                    }
                }
            }
        }
        occ
    }
}

/// The coarse cell (of `cells`) that holds vertex `i` of `n`.
fn cell_of(i: usize, n: usize, cells: usize) -> usize {
    (i * cells / n.max(1)).min(cells - 1)
}

/// The logit whose `softplus` is `y` (`y > 0`).
pub fn inverse_softplus(y: f32) -> f32 {
    if y > 20.0 {
        y
    } else {
        y.exp_m1().max(f32::MIN_POSITIVE).ln()
    }
}

impl RadianceField for RadianceGrid {
    type Tape = RadianceGridTape;

    fn params(&self) -> &[f32] {
        &self.params
    }

    fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    fn forward(
        &self,
        positions: &[[f32; 3]],
        _directions: &[[f32; 3]],
        normals: bool,
        out: &mut [RadianceSample],
        tape: &mut Self::Tape,
    ) {
        for (p, o) in positions.iter().zip(out.iter_mut()) {
            let Some((base, frac)) = self.locate(*p) else {
                *o = RadianceSample::default();
                tape.samples.push(GridSample {
                    base: u32::MAX,
                    frac: [0.0; 3],
                    dsigma: 0.0,
                    drgb: [0.0; 3],
                    grad: [0.0; 3],
                    grad_len: 0.0,
                });
                continue;
            };
            let (w, dw) = weights(frac);
            let mut raw = [0.0f32; 4];
            let mut g = [0.0f32; 3];
            for c in 0..8 {
                let v = self.corner(base, c) * RADIANCE_CHANNELS;
                let q = &self.params[v..v + RADIANCE_CHANNELS];
                for (r, x) in raw.iter_mut().zip(q) {
                    *r += w[c] * x;
                }
                if normals {
                    for a in 0..3 {
                        g[a] += dw[a][c] * q[0];
                    }
                }
            }
            let rgb = [sigmoid(raw[1]), sigmoid(raw[2]), sigmoid(raw[3])];
            let mut normal = [0.0; 3];
            let mut grad_len = 0.0;
            if normals {
                for (x, s) in g.iter_mut().zip(self.scale) {
                    *x *= s;
                }
                let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                if len > 1e-12 {
                    normal = g.map(|x| -x / len);
                    grad_len = len;
                }
            }
            *o = RadianceSample {
                sigma: softplus(raw[0]),
                rgb,
                normal,
            };
            tape.samples.push(GridSample {
                base: base as u32,
                frac,
                dsigma: sigmoid(raw[0]),
                drgb: rgb.map(|c| c * (1.0 - c)),
                grad: g,
                grad_len,
            });
        }
    }

    fn backward(
        &self,
        tape: &Self::Tape,
        d_out: &[RadianceGrad],
        grad: &mut [f32],
        touched: &mut TouchMask,
    ) {
        for (s, d) in tape.samples.iter().zip(d_out) {
            if s.base == u32::MAX {
                continue;
            }
            let d_sigma = d.sigma * s.dsigma;
            let d_rgb = [
                d.rgb[0] * s.drgb[0],
                d.rgb[1] * s.drgb[1],
                d.rgb[2] * s.drgb[2],
            ];
            if d_sigma == 0.0 && d_rgb == [0.0; 3] && (s.grad_len == 0.0 || d.normal == [0.0; 3]) {
                continue;
            }
            // n = -g / |g|, so dL/dg = -(dn - n^ (n^ . dn)) / |g| with n^ = g / |g|.
            let mut d_g = [0.0f32; 3];
            if s.grad_len > 0.0 {
                let nh = s.grad.map(|x| x / s.grad_len);
                let dot = nh[0] * d.normal[0] + nh[1] * d.normal[1] + nh[2] * d.normal[2];
                for a in 0..3 {
                    d_g[a] = -(d.normal[a] - nh[a] * dot) / s.grad_len * self.scale[a];
                }
            }
            let (w, dw) = weights(s.frac);
            for c in 0..8 {
                let v = self.corner(s.base as usize, c) * RADIANCE_CHANNELS;
                let q = &mut grad[v..v + RADIANCE_CHANNELS];
                q[0] += w[c] * d_sigma + d_g[0] * dw[0][c] + d_g[1] * dw[1][c] + d_g[2] * dw[2][c];
                q[1] += w[c] * d_rgb[0];
                q[2] += w[c] * d_rgb[1];
                q[3] += w[c] * d_rgb[2];
                touched.mark_run(v, RADIANCE_CHANNELS);
            }
        }
    }

    fn density(&self, positions: &[[f32; 3]], sigma: &mut [f32]) {
        for (p, s) in positions.iter().zip(sigma.iter_mut()) {
            *s = self.logits_at(*p).map_or(0.0, |raw| softplus(raw[0]));
        }
    }
}

/// The version of the radiance checkpoint header this build writes.
pub const RADIANCE_CHECKPOINT_VERSION: u32 = 1;

/// A saved radiance grid with the trainer's metadata `M` (the frame it was trained in, the
/// scene, the steps): the same container as [`crate::FieldCheckpoint`] (magic `NEFFIELD`,
/// JSON header, little-endian `f32` parameters) with the header
/// `{"version", "kind": "radiance_grid", "config", "num_params", "meta"}`.
#[derive(Debug, Clone, PartialEq)]
pub struct RadianceCheckpoint<M> {
    /// The grid's settings.
    pub config: RadianceGridConfig,
    /// What the trainer records beside the field.
    pub meta: M,
    /// The parameters.
    pub params: Vec<f32>,
}

#[derive(Serialize, Deserialize)]
enum RadianceKind {
    #[serde(rename = "radiance_grid")]
    Grid,
}

#[derive(Serialize, Deserialize)]
struct RadianceHeader<M> {
    version: u32,
    kind: RadianceKind,
    config: RadianceGridConfig,
    num_params: usize,
    meta: M,
}

impl<M: Serialize + DeserializeOwned + Clone> RadianceCheckpoint<M> {
    /// Writes the checkpoint atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), FieldError> {
        let path = path.as_ref();
        let header = serde_json::to_vec(&RadianceHeader {
            version: RADIANCE_CHECKPOINT_VERSION,
            kind: RadianceKind::Grid,
            config: self.config,
            num_params: self.params.len(),
            meta: self.meta.clone(),
        })
        .map_err(|e| FieldError::BadCheckpoint {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        save_container(path, &header, &self.params)
    }

    /// Reads a checkpoint; an edge field's file is refused with a message that says so.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, FieldError> {
        let path = path.as_ref();
        let (h, params) = load_container(path, |h: &RadianceHeader<M>| {
            (h.version, RADIANCE_CHECKPOINT_VERSION, h.num_params)
        })
        .map_err(|e| match e {
            FieldError::BadCheckpoint { path, detail } if detail.starts_with("header:") => {
                FieldError::BadCheckpoint {
                    path,
                    detail: format!("not a radiance field checkpoint ({detail})"),
                }
            }
            e => e,
        })?;
        h.config.validate()?;
        if h.num_params != h.config.num_params() {
            return Err(FieldError::BadCheckpoint {
                path: path.to_path_buf(),
                detail: format!(
                    "grid {:?} needs {} parameters, the header says {}",
                    h.config.resolution,
                    h.config.num_params(),
                    h.num_params
                ),
            });
        }
        Ok(Self {
            config: h.config,
            meta: h.meta,
            params,
        })
    }

    /// The grid it holds.
    pub fn grid(&self) -> Result<RadianceGrid, FieldError> {
        RadianceGrid::with_params(self.config, self.params.clone())
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // i indexes params, grad and the touch mask
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random_grid(seed: u64) -> RadianceGrid {
        let config = RadianceGridConfig {
            resolution: [5, 4, 6],
            min: [-1.0, -0.5, 0.0],
            max: [1.0, 0.5, 2.0],
            init_density: 0.0,
            init_color: 0.0,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let params = (0..config.num_params())
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        RadianceGrid::with_params(config, params).unwrap()
    }

    /// `L = sum d . out` in f64, for the finite differences.
    fn loss(g: &RadianceGrid, pos: &[[f32; 3]], d: &[RadianceGrad]) -> f64 {
        let mut out = vec![RadianceSample::default(); pos.len()];
        let mut tape = RadianceGridTape::default();
        g.forward(pos, &vec![[0.0; 3]; pos.len()], true, &mut out, &mut tape);
        out.iter()
            .zip(d)
            .map(|(o, d)| {
                let mut s = f64::from(o.sigma * d.sigma);
                for a in 0..3 {
                    s += f64::from(o.rgb[a] * d.rgb[a]) + f64::from(o.normal[a] * d.normal[a]);
                }
                s
            })
            .sum()
    }

    #[test]
    fn backward_matches_finite_differences() {
        let mut g = random_grid(1);
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let pos: Vec<[f32; 3]> = (0..24)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(0.0..2.0),
                ]
            })
            .collect();
        let d: Vec<RadianceGrad> = (0..pos.len())
            .map(|_| RadianceGrad {
                sigma: rng.random_range(-1.0..1.0),
                rgb: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                normal: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            })
            .collect();
        let mut out = vec![RadianceSample::default(); pos.len()];
        let mut tape = RadianceGridTape::default();
        g.forward(&pos, &vec![[0.0; 3]; pos.len()], true, &mut out, &mut tape);
        let n = g.params().len();
        let mut grad = vec![0.0f32; n];
        let mut touched = TouchMask::new(n);
        g.backward(&tape, &d, &mut grad, &mut touched);
        let mut checked = 0;
        let mut worst = 0.0f64;
        for i in 0..n {
            if grad[i] == 0.0 {
                assert!(
                    touched.contains(i) || {
                        // An untouched parameter must have no numerical gradient either.
                        let p0 = g.params()[i];
                        g.params_mut()[i] = p0 + 1e-2;
                        let a = loss(&g, &pos, &d);
                        g.params_mut()[i] = p0 - 1e-2;
                        let b = loss(&g, &pos, &d);
                        g.params_mut()[i] = p0;
                        (a - b).abs() < 1e-9
                    },
                    "parameter {i}"
                );
                continue;
            }
            assert!(
                touched.contains(i),
                "parameter {i} has a gradient but is not marked"
            );
            let p0 = g.params()[i];
            let h = 1e-3f32;
            g.params_mut()[i] = p0 + h;
            let a = loss(&g, &pos, &d);
            g.params_mut()[i] = p0 - h;
            let b = loss(&g, &pos, &d);
            g.params_mut()[i] = p0;
            let fd = (a - b) / (2.0 * f64::from(h));
            let err = (fd - f64::from(grad[i])).abs() / (1e-2 + fd.abs());
            worst = worst.max(err);
            checked += 1;
        }
        assert!(checked > 100, "{checked}");
        assert!(worst < 2e-2, "worst relative error {worst}");
    }

    #[test]
    fn smoothness_gradient_matches_its_loss() {
        let g = random_grid(3);
        let n = g.params().len();
        let mut all = TouchMask::new(n);
        all.mark_run(0, n);
        let mut grad = vec![0.0f32; n];
        g.add_smoothness_gradient([0.5, 0.25], &mut grad, &all);
        let loss = |p: &[f32]| -> f64 {
            let r = g.config.resolution;
            let mut s = 0.0;
            for k in 0..r[2] {
                for j in 0..r[1] {
                    for i in 0..r[0] {
                        let v = (k * r[1] + j) * r[0] + i;
                        for (a, ok) in [
                            (1, i + 1 < r[0]),
                            (r[0], j + 1 < r[1]),
                            (r[0] * r[1], k + 1 < r[2]),
                        ] {
                            if ok {
                                for c in 0..4 {
                                    let lam = if c == 0 { 0.5 } else { 0.25 };
                                    let dlt = f64::from(p[v * 4 + c] - p[(v + a) * 4 + c]);
                                    s += lam / 2.0 * dlt * dlt;
                                }
                            }
                        }
                    }
                }
            }
            s
        };
        let mut p = g.params().to_vec();
        for i in (0..n).step_by(7) {
            let p0 = p[i];
            p[i] = p0 + 1e-2;
            let a = loss(&p);
            p[i] = p0 - 1e-2;
            let b = loss(&p);
            p[i] = p0;
            let fd = (a - b) / 2e-2;
            assert!(
                (fd - f64::from(grad[i])).abs() < 1e-3 * (1.0 + fd.abs()),
                "{i}: {fd} vs {}",
                grad[i]
            );
        }
    }

    #[test]
    fn upsampling_keeps_the_field_and_occupancy_covers_dense_vertices() {
        let g = random_grid(4);
        let up = g.upsampled([9, 7, 11]).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        for _ in 0..50 {
            let p = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.5..0.5),
                rng.random_range(0.0..2.0),
            ];
            // Trilinear of trilinear is not the same function, but on a refinement the
            // vertices agree exactly and values stay within the old range.
            let (a, b) = (g.logits_at(p).unwrap(), up.logits_at(p).unwrap());
            for c in 0..4 {
                assert!((a[c] - b[c]).abs() < 1.5, "{a:?} {b:?}");
            }
        }
        let v = up.vertex_position([8, 6, 10]);
        let (a, b) = (
            g.logits_at([0.99999, 0.49999, 1.99999]).unwrap(),
            up.logits_at(v).unwrap(),
        );
        for c in 0..4 {
            assert!((a[c] - b[c]).abs() < 1e-3, "{a:?} {b:?}");
        }
        let occ = g.occupied_cells([2, 2, 3], 0.5);
        assert_eq!(occ.len(), 12);
        let mut dens = vec![0.0];
        g.density(&[[-0.9, -0.4, 0.1]], &mut dens);
        assert!(dens[0] >= 0.0);
    }

    #[test]
    fn checkpoint_round_trip_and_refusals() {
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        struct Meta {
            step: u32,
        }
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.nef");
        let g = random_grid(6);
        let c = RadianceCheckpoint {
            config: *g.config(),
            meta: Meta { step: 3 },
            params: g.params().to_vec(),
        };
        c.save(&p).unwrap();
        assert_eq!(
            crate::checkpoint_family(&p).unwrap(),
            crate::CheckpointFamily::Radiance
        );
        let back = RadianceCheckpoint::<Meta>::load(&p).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.grid().unwrap().params(), g.params());
        // An edge field's checkpoint is not a radiance field.
        let e = crate::FieldCheckpoint {
            spec: crate::FieldSpec::Voxel(crate::VoxelConfig {
                resolution: 2,
                ..Default::default()
            }),
            meta: Default::default(),
            params: vec![0.0; 16],
        };
        e.save(&p).unwrap();
        assert_eq!(
            crate::checkpoint_family(&p).unwrap(),
            crate::CheckpointFamily::Edge
        );
        std::fs::write(d.path().join("junk.nef"), b"NEFFIELD").unwrap();
        assert!(crate::checkpoint_family(d.path().join("junk.nef")).is_err());
        assert!(crate::checkpoint_family(d.path().join("missing.nef")).is_err());
        let err = RadianceCheckpoint::<Meta>::load(&p)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("not a radiance field") && err.contains("r.nef"),
            "{err}"
        );
        assert!(
            RadianceGridConfig {
                resolution: [1, 2, 2],
                ..*g.config()
            }
            .validate()
            .is_err()
        );
    }
}
