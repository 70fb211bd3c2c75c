//! 2D edge maps: a gradient detector on the renders (the realistic default) and ideal maps
//! that rasterise the visible ground-truth curves (for tests).

use nef_curves::{Curve, CurveSet};
use nef_geometry::Camera;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Renderer, ViewRender};

/// Colour gradient (Sobel magnitude per channel / 4, i.e. the step height) where the soft
/// edge response starts and where it saturates.
const COLOR_LO: f32 = 0.03;
const COLOR_HI: f32 = 0.12;
/// Relative second difference of inverse depth where the response starts / saturates
/// (planes have exactly zero: 1/z is affine in pixel coordinates on a plane).
const DEPTH_LO: f32 = 0.002;
const DEPTH_HI: f32 = 0.01;
/// Gain after the final blur, so a two-pixel ridge peaks near 1.
const GAIN: f32 = 1.4;
/// Spacing of curve samples when rasterising ideal maps, in pixels.
const SAMPLE_SPACING_PX: f64 = 0.25;

/// Which edge maps a scene gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeMode {
    /// [`detect_edges`] on the renders: silhouettes, creases and occlusion edges, soft
    /// values a few pixels wide, like PiDiNet's maps.
    #[default]
    Detector,
    /// [`ideal_edges`]: only the visible ground-truth sharp curves, antialiased.
    Ideal,
}

fn smoothstep(lo: f32, hi: f32, v: f32) -> f32 {
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Soft edge map in [0, 1] of a render: the maximum of (a) the Sobel colour gradient of
/// the RGB composited on black, (b) the alpha gradient (silhouettes) and (c) the relative
/// second difference of inverse depth (occlusion edges and creases between faces that
/// happen to shade alike), then a 3x3 binomial blur. Ridges are 2-4 pixels wide.
pub fn detect_edges(view: &ViewRender) -> Vec<f32> {
    let (w, h) = (view.width as usize, view.height as usize);
    let px = &view.pixels;
    let at = |i: isize, j: isize| {
        let i = i.clamp(0, w as isize - 1) as usize;
        let j = j.clamp(0, h as isize - 1) as usize;
        &px[j * w + i]
    };
    let inv_depth = |i: isize, j: isize| {
        let d = at(i, j).depth;
        if d.is_finite() && d > 0.0 {
            1.0 / d
        } else {
            0.0
        }
    };
    let mut raw = vec![0.0f32; w * h];
    raw.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let j = j as isize;
        for i in 0..w as isize {
            let mut g_color = 0.0f32;
            for ch in 0..4 {
                let v = |di: isize, dj: isize| {
                    let p = at(i + di, j + dj);
                    if ch == 3 {
                        p.alpha
                    } else {
                        p.color[ch] * p.alpha
                    }
                };
                let gx = v(1, -1) + 2.0 * v(1, 0) + v(1, 1) - v(-1, -1) - 2.0 * v(-1, 0) - v(-1, 1);
                let gy = v(-1, 1) + 2.0 * v(0, 1) + v(1, 1) - v(-1, -1) - 2.0 * v(0, -1) - v(1, -1);
                let g = 0.25 * gx.hypot(gy);
                g_color = if ch == 3 {
                    g_color.max(g.min(1.0))
                } else {
                    g_color.max(smoothstep(COLOR_LO, COLOR_HI, g))
                };
            }
            let w0 = inv_depth(i, j);
            let g_depth = if w0 > 0.0 {
                let dx = (inv_depth(i - 1, j) - 2.0 * w0 + inv_depth(i + 1, j)).abs();
                let dy = (inv_depth(i, j - 1) - 2.0 * w0 + inv_depth(i, j + 1)).abs();
                smoothstep(DEPTH_LO, DEPTH_HI, dx.max(dy) / w0)
            } else {
                0.0
            };
            row[i as usize] = g_color.max(g_depth);
        }
    });
    blur3(&raw, w, h)
        .into_iter()
        .map(|v| (GAIN * v).min(1.0))
        .collect()
}

/// Separable [1 2 1] / 4 blur with clamped borders.
fn blur3(src: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut tmp = vec![0.0f32; w * h];
    for j in 0..h {
        for i in 0..w {
            let l = src[j * w + i.saturating_sub(1)];
            let r = src[j * w + (i + 1).min(w - 1)];
            tmp[j * w + i] = 0.25 * (l + r) + 0.5 * src[j * w + i];
        }
    }
    let mut out = vec![0.0f32; w * h];
    for j in 0..h {
        for i in 0..w {
            let u = tmp[j.saturating_sub(1) * w + i];
            let d = tmp[(j + 1).min(h - 1) * w + i];
            out[j * w + i] = 0.25 * (u + d) + 0.5 * tmp[j * w + i];
        }
    }
    out
}

/// Ideal edge map: every curve sampled every quarter pixel in the image, each sample kept
/// when [`Renderer::visible`] and drawn as an antialiased disc of diameter `line_width`
/// pixels (values `clamp(width / 2 + 0.5 - distance, 0, 1)`, max-blended).
pub fn ideal_edges(
    renderer: &Renderer,
    camera: &Camera,
    curves: &CurveSet,
    line_width: f64,
) -> Vec<f32> {
    let (w, h) = (camera.width() as usize, camera.height() as usize);
    let mut out = vec![0.0f32; w * h];
    let half = 0.5 * line_width;
    let reach = half + 0.5;
    for curve in &curves.curves {
        let pts = match curve {
            Curve::Line { start, end } => vec![*start, *end],
            Curve::Polyline { points } => points.clone(),
            Curve::Cubic { .. } => curve.sample_uniform_t(256),
        };
        for seg in pts.windows(2) {
            let (a, b) = (seg[0], seg[1]);
            let (Some(pa), Some(pb)) = (camera.project(&a), camera.project(&b)) else {
                continue;
            };
            let n = ((pb - pa).norm() / SAMPLE_SPACING_PX).ceil().max(1.0) as usize;
            for s in 0..=n {
                let t = s as f64 / n as f64;
                let p = a + (b - a) * t;
                let Some(uv) = camera.project(&p) else {
                    continue;
                };
                if uv.x < -reach
                    || uv.y < -reach
                    || uv.x > w as f64 + reach
                    || uv.y > h as f64 + reach
                {
                    continue;
                }
                if !renderer.visible(camera, &p) {
                    continue;
                }
                let (i0, i1) = (
                    (uv.x - reach).floor().max(0.0) as usize,
                    ((uv.x + reach).ceil() as usize).min(w),
                );
                let (j0, j1) = (
                    (uv.y - reach).floor().max(0.0) as usize,
                    ((uv.y + reach).ceil() as usize).min(h),
                );
                for j in j0..j1 {
                    for i in i0..i1 {
                        let d = (i as f64 + 0.5 - uv.x).hypot(j as f64 + 0.5 - uv.y);
                        let v = (half + 0.5 - d).clamp(0.0, 1.0) as f32;
                        let o = &mut out[j * w + i];
                        *o = o.max(v);
                    }
                }
            }
        }
    }
    out
}
