//! The RGB volume renderer of radiance fields: colour, expected depth and normals along a
//! ray, with hand-written backward passes for all three, and the EdgeNeRF trainer
//! ([`train_radiance`]).
//!
//! A ray is `origin + t * dir` for `t` in `[t_near, t_far]` in the field's training frame
//! (NDC for forward-facing captures, the unit-sphere frame for objects). Samples are evenly
//! spaced (jittered in training), composited front to back, and the march stops once the
//! transmittance falls below a threshold or the ray leaves the occupied cells.

// Loops over the 3 axes and the 4 rays of a patch index several arrays at once; NaN
// guards read best as negated comparisons.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

mod train;

pub use train::{
    EdgeRegConfig, RadianceLossRecord, RadianceTrainConfig, RadianceTrainReport, TrainImage,
    edge_free_mask, render_settings, train_radiance,
};

use nef_field::{RadianceField, RadianceGrad, RadianceSample, RadianceTape, TouchMask};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

impl RadianceRay {
    /// The segment `[t_near, t_far]` (clamped to the camera's side) of the ray `origin + t
    /// dir`, in single precision.
    pub fn segment(origin: [f64; 3], dir: [f64; 3], t_near: f64, t_far: f64) -> Self {
        Self {
            origin: origin.map(|v| v as f32),
            dir: dir.map(|v| v as f32),
            t_near: t_near.max(0.0) as f32,
            t_far: t_far.max(0.0) as f32,
        }
    }
}

/// A ray in the training frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RadianceRay {
    /// Origin.
    pub origin: [f32; 3],
    /// Direction (not necessarily unit; NDC rays are not).
    pub dir: [f32; 3],
    /// Start of the rendered interval.
    pub t_near: f32,
    /// End of the rendered interval (the depth given to the background).
    pub t_far: f32,
}

/// How rays are marched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarchSettings {
    /// Distance between samples along the ray, in training-frame units.
    pub step: f32,
    /// The march stops when the transmittance falls below this.
    pub min_transmittance: f32,
    /// Colour behind the field.
    pub background: [f32; 3],
    /// Samples evaluated at once (the march checks the transmittance between chunks).
    pub chunk: usize,
    /// Samples with a ray parameter below this add their density to
    /// [`RayOutput::near_density`] (FreeNeRF's occlusion prior); 0: none.
    #[serde(default)]
    pub near_t: f32,
}

impl Default for MarchSettings {
    fn default() -> Self {
        Self {
            step: 0.01,
            min_transmittance: 1e-3,
            background: [0.0; 3],
            chunk: 16,
            near_t: 0.0,
        }
    }
}

/// What a ray renders.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RayOutput {
    /// Colour.
    pub rgb: [f32; 3],
    /// Expected ray parameter of the termination, `t_far` for the transmitted rest.
    pub depth: f32,
    /// Expected normal (not normalised; zero when normals were not asked for).
    pub normal: [f32; 3],
    /// `1 - transmittance`.
    pub opacity: f32,
    /// Sum of the densities of the samples before [`MarchSettings::near_t`].
    pub near_density: f32,
    /// Samples evaluated.
    pub samples: u32,
    /// Ray parameter where the opacity reaches one half (within its sample's interval, the
    /// density taken as constant), `t_far` where it never does: the surface, sharper than
    /// the expected `depth` behind haze. Not differentiated.
    pub surface_depth: f32,
}

/// The gradient of a loss with respect to a [`RayOutput`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RayOutputGrad {
    /// With respect to the colour.
    pub rgb: [f32; 3],
    /// With respect to the depth.
    pub depth: f32,
    /// With respect to the normal.
    pub normal: [f32; 3],
    /// With respect to [`RayOutput::near_density`].
    pub near_density: f32,
    /// With respect to [`RayOutput::opacity`].
    pub opacity: f32,
}

/// A coarse occupancy grid over the field's box: samples in empty cells are skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct Occupancy {
    /// Cells per axis.
    pub cells: [usize; 3],
    /// Box minimum.
    pub min: [f32; 3],
    /// Box maximum.
    pub max: [f32; 3],
    /// One flag per cell, x fastest.
    pub occupied: Vec<bool>,
}

impl Occupancy {
    #[inline]
    fn contains(&self, p: [f32; 3]) -> bool {
        let mut idx = 0;
        let mut stride = 1;
        for a in 0..3 {
            let g = (p[a] - self.min[a]) / (self.max[a] - self.min[a]) * self.cells[a] as f32;
            if !(g >= 0.0) {
                return false;
            }
            let i = (g as usize).min(self.cells[a] - 1);
            if g > self.cells[a] as f32 {
                return false;
            }
            idx += i * stride;
            stride *= self.cells[a];
        }
        self.occupied[idx]
    }

    /// Fraction of occupied cells.
    pub fn fraction(&self) -> f64 {
        self.occupied.iter().filter(|&&o| o).count() as f64 / self.occupied.len().max(1) as f64
    }
}

/// Per-ray buffers of the march, reused between rays.
#[derive(Debug, Default)]
pub struct RayScratch<T> {
    positions: Vec<[f32; 3]>,
    dirs: Vec<[f32; 3]>,
    out: Vec<RadianceSample>,
    /// Per evaluated sample: ray parameter, alpha, transmittance before it.
    t: Vec<f32>,
    alpha: Vec<f32>,
    trans: Vec<f32>,
    d_out: Vec<RadianceGrad>,
    tape: T,
    /// The output of the last forward march.
    last: RayOutput,
    step: f32,
    near_t: f32,
}

/// Marches `ray` through `field`; `jitter` in \[0, 1) shifts the samples within their
/// interval (0.5 for renders). Keeps in `scratch` what [`march_backward`] needs.
pub fn march_forward<F: RadianceField>(
    field: &F,
    ray: &RadianceRay,
    settings: &MarchSettings,
    occupancy: Option<&Occupancy>,
    jitter: f32,
    normals: bool,
    scratch: &mut RayScratch<F::Tape>,
) -> RayOutput {
    let s = scratch;
    s.tape.clear();
    s.out.clear();
    s.t.clear();
    s.alpha.clear();
    s.trans.clear();
    let dir_len = (ray.dir[0].powi(2) + ray.dir[1].powi(2) + ray.dir[2].powi(2)).sqrt();
    let mut out = RayOutput::default();
    s.step = settings.step;
    s.near_t = settings.near_t;
    if !(dir_len > 0.0) || !(ray.t_far > ray.t_near) {
        out.rgb = settings.background;
        out.depth = ray.t_far;
        out.surface_depth = ray.t_far;
        s.last = out;
        return out;
    }
    let dt = settings.step / dir_len;
    let n = ((ray.t_far - ray.t_near) / dt).ceil().max(1.0) as usize;
    let mut trans = 1.0f32;
    let mut surface = None;
    let mut i = 0;
    while i < n && trans >= settings.min_transmittance {
        s.positions.clear();
        let mut ts = [0.0f32; 64];
        let chunk = settings.chunk.clamp(1, 64);
        let mut k = 0;
        while i < n && k < chunk {
            let t = ray.t_near + (i as f32 + jitter) * dt;
            i += 1;
            let p = std::array::from_fn(|a| ray.origin[a] + t * ray.dir[a]);
            if occupancy.is_some_and(|o| !o.contains(p)) {
                continue;
            }
            s.positions.push(p);
            ts[k] = t;
            k += 1;
        }
        if k == 0 {
            continue;
        }
        s.dirs.resize(k, ray.dir);
        let first = s.out.len();
        s.out.resize(first + k, RadianceSample::default());
        field.forward(
            &s.positions,
            &s.dirs[..k],
            normals,
            &mut s.out[first..],
            &mut s.tape,
        );
        for (j, &t) in ts[..k].iter().enumerate() {
            let smp = s.out[first + j];
            let alpha = 1.0 - (-smp.sigma * settings.step).exp();
            let w = trans * alpha;
            for a in 0..3 {
                out.rgb[a] += w * smp.rgb[a];
                out.normal[a] += w * smp.normal[a];
            }
            out.depth += w * t;
            if t < settings.near_t {
                out.near_density += smp.sigma;
            }
            s.t.push(t);
            s.alpha.push(alpha);
            s.trans.push(trans);
            if surface.is_none() && trans * (1.0 - alpha) <= 0.5 {
                // trans exp(-sigma dir_len s) = 1/2 at s from the interval's start.
                let s_half = (2.0 * trans).ln() / (smp.sigma * dir_len).max(1e-12);
                surface = Some(t - (jitter * dt) + s_half.clamp(0.0, dt));
            }
            trans *= 1.0 - alpha;
        }
    }
    for a in 0..3 {
        out.rgb[a] += trans * settings.background[a];
    }
    out.depth += trans * ray.t_far;
    out.surface_depth = surface.unwrap_or(ray.t_far);
    out.opacity = 1.0 - trans;
    out.samples = s.out.len() as u32;
    s.last = out;
    out
}

impl<T> RayScratch<T> {
    /// Adds `shift` to the last march's colour: a background of the ray's own behind the
    /// field, `T (b - background)`, so that [`march_backward`] differentiates the colour
    /// with that background.
    pub fn shift_color(&mut self, shift: [f32; 3]) {
        for a in 0..3 {
            self.last.rgb[a] += shift[a];
        }
    }
}

/// Accumulates into `grad` the gradient of a loss with respect to the field's parameters,
/// given its gradient `d` with respect to the output of the last [`march_forward`] with
/// this `scratch`.
///
/// With `O = sum_i w_i v_i + T v_bg`, `w_i = T_i alpha_i`, `alpha_i = 1 - exp(-sigma_i delta)`:
/// `dO/dsigma_k = delta (T_{k+1} v_k - sum_{i > k} w_i v_i - T v_bg)`.
pub fn march_backward<F: RadianceField>(
    field: &F,
    d: &RayOutputGrad,
    scratch: &mut RayScratch<F::Tape>,
    grad: &mut [f32],
    touched: &mut TouchMask,
) {
    let s = scratch;
    let n = s.out.len();
    if n == 0 {
        return;
    }
    let dot3 = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    // g . O, then peel off each sample's share to get g . (what lies behind sample k).
    let o = s.last;
    // The opacity is the composite of the value 1 (and 0 behind the field).
    let mut rest =
        dot3(d.rgb, o.rgb) + d.depth * o.depth + dot3(d.normal, o.normal) + d.opacity * o.opacity;
    s.d_out.clear();
    s.d_out.reserve(n);
    for k in 0..n {
        let smp = s.out[k];
        let w = s.trans[k] * s.alpha[k];
        let q = dot3(d.rgb, smp.rgb) + d.depth * s.t[k] + dot3(d.normal, smp.normal) + d.opacity;
        rest -= w * q;
        let t_after = s.trans[k] * (1.0 - s.alpha[k]);
        let near = if s.t[k] < s.near_t {
            d.near_density
        } else {
            0.0
        };
        s.d_out.push(RadianceGrad {
            sigma: s.step * (t_after * q - rest) + near,
            rgb: d.rgb.map(|g| w * g),
            normal: d.normal.map(|g| w * g),
        });
    }
    field.backward(&s.tape, &s.d_out, grad, touched);
}

/// Renders rays in parallel (forward only, samples at their interval centres).
pub fn render_rays<F: RadianceField>(
    field: &F,
    rays: &[RadianceRay],
    settings: &MarchSettings,
    occupancy: Option<&Occupancy>,
    normals: bool,
) -> Vec<RayOutput> {
    let mut out = vec![RayOutput::default(); rays.len()];
    out.par_chunks_mut(256)
        .zip(rays.par_chunks(256))
        .for_each_init(RayScratch::<F::Tape>::default, |scratch, (o, r)| {
            for (o, r) in o.iter_mut().zip(r) {
                *o = march_forward(field, r, settings, occupancy, 0.5, normals, scratch);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nef_field::{RadianceGrid, RadianceGridConfig};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn grid() -> RadianceGrid {
        let config = RadianceGridConfig {
            resolution: [6, 5, 7],
            min: [-1.0; 3],
            max: [1.0; 3],
            init_density: 0.0,
            init_color: 0.0,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let params = (0..config.num_params())
            .map(|i| {
                if i % 4 == 0 {
                    rng.random_range(-1.0..3.0)
                } else {
                    rng.random_range(-2.0..2.0)
                }
            })
            .collect();
        RadianceGrid::with_params(config, params).unwrap()
    }

    fn loss(
        field: &RadianceGrid,
        rays: &[RadianceRay],
        d: &[RayOutputGrad],
        s: &MarchSettings,
    ) -> f64 {
        let mut scratch = RayScratch::default();
        rays.iter()
            .zip(d)
            .map(|(r, d)| {
                let o = march_forward(field, r, s, None, 0.3, true, &mut scratch);
                let mut v = f64::from(d.depth * o.depth)
                    + f64::from(d.near_density * o.near_density)
                    + f64::from(d.opacity * o.opacity);
                for a in 0..3 {
                    v += f64::from(d.rgb[a] * o.rgb[a]) + f64::from(d.normal[a] * o.normal[a]);
                }
                v
            })
            .sum()
    }

    #[test]
    fn march_backward_matches_finite_differences() {
        let mut field = grid();
        let settings = MarchSettings {
            step: 0.05,
            min_transmittance: 0.0,
            background: [0.2, 0.5, 0.9],
            chunk: 5,
            near_t: 0.4,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(12);
        let rays: Vec<RadianceRay> = (0..6)
            .map(|_| RadianceRay {
                origin: [
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.8..0.8),
                    -1.0,
                ],
                dir: [
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    1.0,
                ],
                t_near: 0.0,
                t_far: 1.9,
            })
            .collect();
        let d: Vec<RayOutputGrad> = (0..rays.len())
            .map(|_| RayOutputGrad {
                rgb: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                depth: rng.random_range(-1.0..1.0),
                normal: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                near_density: rng.random_range(-1.0..1.0),
                opacity: rng.random_range(-1.0..1.0),
            })
            .collect();
        let n = field.params().len();
        let mut grad = vec![0.0f32; n];
        let mut touched = TouchMask::new(n);
        let mut scratch = RayScratch::default();
        for (r, d) in rays.iter().zip(&d) {
            march_forward(&field, r, &settings, None, 0.3, true, &mut scratch);
            march_backward(&field, d, &mut scratch, &mut grad, &mut touched);
        }
        let mut checked = 0;
        let mut err2 = 0.0;
        let mut norm2 = 0.0;
        for i in (0..n).filter(|&i| grad[i] != 0.0) {
            let p0 = field.params()[i];
            let h = 2e-3;
            field.params_mut()[i] = p0 + h;
            let a = loss(&field, &rays, &d, &settings);
            field.params_mut()[i] = p0 - h;
            let b = loss(&field, &rays, &d, &settings);
            field.params_mut()[i] = p0;
            let fd = (a - b) / (2.0 * f64::from(h));
            err2 += (fd - f64::from(grad[i])).powi(2);
            norm2 += fd * fd;
            checked += 1;
        }
        assert!(checked > 200, "{checked}");
        let rel = (err2 / norm2).sqrt();
        assert!(rel < 1e-2, "relative L2 error {rel}");
    }

    #[test]
    fn the_surface_depth_is_where_the_opacity_reaches_one_half() {
        let config = RadianceGridConfig {
            resolution: [4, 4, 4],
            min: [-1.0; 3],
            max: [1.0; 3],
            init_density: 1.0,
            init_color: 0.0,
        };
        let field = RadianceGrid::new(config).unwrap();
        let mut out = [RadianceSample::default()];
        let mut tape = Default::default();
        field.forward(&[[0.0; 3]], &[[0.0, 0.0, 1.0]], false, &mut out, &mut tape);
        let sigma = out[0].sigma;
        let ray = RadianceRay {
            origin: [0.1, -0.2, -1.0],
            dir: [0.0, 0.0, 2.0],
            t_near: 0.0,
            t_far: 1.0,
        };
        let settings = MarchSettings {
            step: 0.05,
            min_transmittance: 1e-4,
            background: [0.0; 3],
            chunk: 16,
            near_t: 0.0,
        };
        let mut scratch = RayScratch::default();
        for jitter in [0.1, 0.5, 0.9] {
            let o = march_forward(&field, &ray, &settings, None, jitter, false, &mut scratch);
            // exp(-sigma |d| t) = 1/2.
            let want = std::f32::consts::LN_2 / (sigma * 2.0);
            assert!(want < 1.0 && o.opacity > 0.5, "{o:?}");
            assert!(
                (o.surface_depth - want).abs() < 1e-4,
                "{} vs {want}",
                o.surface_depth
            );
        }
        // Never reaching one half: the far end.
        let short = RadianceRay {
            t_far: 0.1 * std::f32::consts::LN_2 / (sigma * 2.0),
            ..ray
        };
        let o = march_forward(&field, &short, &settings, None, 0.5, false, &mut scratch);
        assert_eq!(o.surface_depth, short.t_far);
    }

    #[test]
    fn empty_field_shows_the_background_and_skips_unoccupied_cells() {
        let config = RadianceGridConfig {
            resolution: [4, 4, 4],
            min: [-1.0; 3],
            max: [1.0; 3],
            init_density: -30.0,
            init_color: 0.0,
        };
        let field = RadianceGrid::new(config).unwrap();
        let settings = MarchSettings {
            background: [1.0, 0.0, 0.5],
            ..Default::default()
        };
        let ray = RadianceRay {
            origin: [0.0, 0.0, -1.0],
            dir: [0.0, 0.0, 1.0],
            t_near: 0.0,
            t_far: 2.0,
        };
        let out = render_rays(&field, &[ray], &settings, None, false)[0];
        assert!((out.rgb[0] - 1.0).abs() < 1e-6 && out.rgb[1].abs() < 1e-6);
        assert!((out.depth - 2.0).abs() < 1e-5 && out.opacity < 1e-6);
        let occ = Occupancy {
            cells: [2, 2, 2],
            min: [-1.0; 3],
            max: [1.0; 3],
            occupied: vec![false; 8],
        };
        let out = render_rays(&field, &[ray], &settings, Some(&occ), false)[0];
        assert_eq!(out.samples, 0);
    }
}
