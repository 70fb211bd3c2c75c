//! 2D edge maps: a gradient detector on the renders (the realistic default) and ideal maps
//! that rasterise the visible ground-truth curves (for tests).

use nef_curves::{Curve, CurveSet};
use nef_data::{EdgeDetector, RgbImage, detect_edges_with_cue};
use nef_geometry::Camera;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Renderer, SynthView};

/// Relative second difference of inverse depth where the response starts / saturates
/// (planes have exactly zero: 1/z is affine in pixel coordinates on a plane).
const DEPTH_LO: f32 = 0.002;
const DEPTH_HI: f32 = 0.01;
/// Spacing of curve samples when rasterising ideal maps, in pixels.
const SAMPLE_SPACING_PX: f64 = 0.25;

/// Which edge maps a scene gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeMode {
    /// [`detector_edge_map`] on the renders: silhouettes, creases and occlusion edges, soft
    /// values a few pixels wide, like PiDiNet's maps.
    #[default]
    Detector,
    /// [`ideal_edges`]: only the visible ground-truth sharp curves, antialiased.
    Ideal,
}

/// Soft edge map in [0, 1] of a render: the maximum of (a) the Sobel colour gradient of
/// the RGB composited on black, (b) the alpha gradient (silhouettes) and (c) the relative
/// second difference of inverse depth (occlusion edges and creases between faces that
/// happen to shade alike), then a 3x3 binomial blur. Ridges are 2-4 pixels wide.
pub fn detector_edge_map(view: &SynthView) -> Vec<f32> {
    let (w, h) = (view.width as usize, view.height as usize);
    let px = &view.pixels;
    let img = RgbImage {
        width: view.width,
        height: view.height,
        data: view.rgba(),
    };
    // The shipped maps imitate PiDiNet's: coarse colour thresholds.
    let det = EdgeDetector::coarse();
    let mut cue = vec![0.0f32; w * h];
    let inv_depth = |i: isize, j: isize| {
        let i = i.clamp(0, w as isize - 1) as usize;
        let j = j.clamp(0, h as isize - 1) as usize;
        let d = px[j * w + i].depth;
        if d.is_finite() && d > 0.0 {
            1.0 / d
        } else {
            0.0
        }
    };
    cue.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(j, row)| {
            let j = j as isize;
            for (i, out) in row.iter_mut().enumerate() {
                let i = i as isize;
                let w0 = inv_depth(i, j);
                if w0 > 0.0 {
                    let dx = (inv_depth(i - 1, j) - 2.0 * w0 + inv_depth(i + 1, j)).abs();
                    let dy = (inv_depth(i, j - 1) - 2.0 * w0 + inv_depth(i, j + 1)).abs();
                    *out = smoothstep(DEPTH_LO, DEPTH_HI, dx.max(dy) / w0);
                }
            }
        });
    match detect_edges_with_cue(&img, &det, &cue) {
        Ok(map) => map.data,
        // The cue is built at the image's size, so this cannot happen; no map beats a panic.
        Err(_) => vec![0.0; w * h],
    }
}

/// 0 below `lo`, 1 above `hi`, a cubic Hermite ramp between.
fn smoothstep(lo: f32, hi: f32, v: f32) -> f32 {
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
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
            Curve::Cubic { .. } | Curve::Arc { .. } | Curve::Circle { .. } => {
                curve.sample_uniform_t(256)
            }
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
