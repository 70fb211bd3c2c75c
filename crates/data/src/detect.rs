//! Our own 2D edge detector for renders: colour steps of the image composited on black, with
//! soft, PiDiNet-like output.
//!
//! On CAD renders (faces on a transparent background) the faces meeting at a sharp edge differ
//! in shade, often by only a few grey levels. A step detector with low thresholds finds those
//! edges one or two pixels wide and in place, where learnt detectors such as PiDiNet draw bands
//! five to eight pixels wide that merge edges lying close together. A plain gradient detector
//! with such thresholds also fires on the smooth shading of curved faces (a fillet turns the
//! shade by half its range within a few pixels), so the default measures the *excess* of a
//! step over the slopes beside it, which is zero on any smooth ramp.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::images::{EdgeMap, RgbImage};

/// How a colour channel's step across a pixel is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepMeasure {
    /// Along x and along y (each smoothed `[1 2 1]` across): the difference `S` of the values
    /// one pixel before and after, less the larger of the same differences two pixels further
    /// out on either side that have the sign of `S`. A ramp gives 0; a step, a thin line or a
    /// thin strip gives its height; two steps the same way within three pixels (a staircase)
    /// weaken each other.
    #[default]
    Excess,
    /// The Sobel gradient magnitude / 4 (the height of a step, and the slope of a ramp too).
    Sobel,
}

/// Settings of [`detect_edges`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EdgeDetector {
    /// How steps are measured.
    pub measure: StepMeasure,
    /// Colour step height (in `[0, 1]` units) where the response starts.
    pub color_lo: f32,
    /// Colour step height where the response saturates at 1.
    pub color_hi: f32,
    /// Gain after the final 3x3 blur, so that a two-pixel ridge peaks near 1.
    pub gain: f32,
}

impl Default for EdgeDetector {
    /// For noise-free 8-bit renders: a step of 0.012 (three grey levels) is a full edge, one
    /// grey level of quantisation gives almost nothing. On the ABC-NEF renders of 00000006
    /// this scores NEF F 0.9985; 0.005 to 0.02 loses two faint creases (docs/benchmarks.md).
    fn default() -> Self {
        Self {
            measure: StepMeasure::Excess,
            color_lo: 0.003,
            color_hi: 0.012,
            gain: 1.4,
        }
    }
}

impl EdgeDetector {
    /// The Sobel detector with coarse thresholds, for maps that imitate a learnt detector's
    /// (nef-synth's shipped maps).
    pub fn coarse() -> Self {
        Self {
            measure: StepMeasure::Sobel,
            color_lo: 0.03,
            color_hi: 0.12,
            gain: 1.4,
        }
    }
}

/// Soft edge map in `[0, 1]` of an RGBA image: per pixel the largest of the smoothstepped
/// colour steps of the RGB channels composited on black and the alpha step (silhouettes, kept
/// linear), then a 3x3 binomial blur and the gain.
///
/// ```
/// use nef_data::{EdgeDetector, RgbImage, detect_edges};
/// // Two flat faces, four grey levels apart, meeting at column 8 of a 16x16 render.
/// let data = (0..256u32)
///     .map(|k| if k % 16 < 8 { [0.60, 0.60, 0.60, 1.0] } else { [0.616, 0.616, 0.616, 1.0] })
///     .collect();
/// let img = RgbImage { width: 16, height: 16, data };
/// let edges = detect_edges(&img, &EdgeDetector::default());
/// assert!(edges.get(7, 5) > 0.9 && edges.get(8, 5) > 0.9);
/// assert_eq!(edges.get(3, 5), 0.0);
/// ```
pub fn detect_edges(img: &RgbImage, det: &EdgeDetector) -> EdgeMap {
    let (w, h) = (img.width as usize, img.height as usize);
    let raw = gradient_response(w, h, &img.data, det);
    EdgeMap {
        width: img.width,
        height: img.height,
        data: finish_response(&raw, w, h, det.gain),
    }
}

/// [`detect_edges`] with one more cue: `cue` (row-major, one value in `[0, 1]` per pixel,
/// for example a depth-discontinuity response of a renderer that knows depth) joins the
/// colour and alpha steps, by maximum, before the final blur.
///
/// # Errors
/// [`DataError::InvalidArgument`] when `cue` does not have one value per pixel.
pub fn detect_edges_with_cue(
    img: &RgbImage,
    det: &EdgeDetector,
    cue: &[f32],
) -> Result<EdgeMap, DataError> {
    let (w, h) = (img.width as usize, img.height as usize);
    if cue.len() != w * h {
        return Err(DataError::InvalidArgument {
            detail: format!("the edge cue has {} values for a {w}x{h} image", cue.len()),
        });
    }
    let mut raw = gradient_response(w, h, &img.data, det);
    for (r, &c) in raw.iter_mut().zip(cue) {
        *r = r.max(c.clamp(0.0, 1.0));
    }
    Ok(EdgeMap {
        width: img.width,
        height: img.height,
        data: finish_response(&raw, w, h, det.gain),
    })
}

/// The per-pixel response of [`detect_edges`] before the blur: `rgba` is row-major,
/// `w * h` long, not premultiplied.
fn gradient_response(w: usize, h: usize, rgba: &[[f32; 4]], det: &EdgeDetector) -> Vec<f32> {
    let mut raw = vec![0.0f32; w * h];
    if w == 0 || h == 0 || rgba.len() != w * h {
        return raw;
    }
    for ch in 0..4 {
        let plane: Vec<f32> = rgba
            .iter()
            .map(|p| if ch == 3 { p[3] } else { p[ch] * p[3] })
            .collect();
        let response = |g: f32| {
            if ch == 3 {
                g.clamp(0.0, 1.0)
            } else {
                smoothstep(det.color_lo, det.color_hi, g)
            }
        };
        match det.measure {
            StepMeasure::Sobel => sobel_steps(&plane, w, h, &mut raw, response),
            StepMeasure::Excess => excess_steps(&plane, w, h, &mut raw, response),
        }
    }
    raw
}

/// Clamped lookup in a row-major plane.
#[inline]
fn at(plane: &[f32], w: usize, h: usize, i: isize, j: isize) -> f32 {
    let i = i.clamp(0, w as isize - 1) as usize;
    let j = j.clamp(0, h as isize - 1) as usize;
    plane[j * w + i]
}

/// `raw = max(raw, response(sobel magnitude / 4))`.
fn sobel_steps(
    plane: &[f32],
    w: usize,
    h: usize,
    raw: &mut [f32],
    response: impl Fn(f32) -> f32 + Sync,
) {
    raw.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let inner_row = j >= 1 && j + 1 < h;
        let j = j as isize;
        for (i, out) in row.iter_mut().enumerate() {
            // Away from the border the clamped lookup is a plain index (same values).
            let v = |di: isize, dj: isize| {
                if inner_row && i >= 1 && i + 1 < w {
                    plane[((j + dj) as usize) * w + (i as isize + di) as usize]
                } else {
                    at(plane, w, h, i as isize + di, j + dj)
                }
            };
            let gx = v(1, -1) + 2.0 * v(1, 0) + v(1, 1) - v(-1, -1) - 2.0 * v(-1, 0) - v(-1, 1);
            let gy = v(-1, 1) + 2.0 * v(0, 1) + v(1, 1) - v(-1, -1) - 2.0 * v(0, -1) - v(1, -1);
            *out = out.max(response(0.25 * gx.hypot(gy)));
        }
    });
}

/// The step excess of `f(-3), f(-1), f(1), f(3)` (see [`StepMeasure::Excess`]): only
/// slopes of the step's own sign count against it, since a ramp (or a staircase) goes on in
/// that direction while a thin line or strip turns back.
#[inline]
fn step_excess(m3: f32, m1: f32, p1: f32, p3: f32) -> f32 {
    let s = p1 - m1;
    let l = (m1 - m3) * s.signum();
    let r = (p3 - p1) * s.signum();
    s.abs() - l.max(r).max(0.0)
}

/// `raw = max(raw, response(step excess))` along x and along y ([`StepMeasure::Excess`]).
fn excess_steps(
    plane: &[f32],
    w: usize,
    h: usize,
    raw: &mut [f32],
    response: impl Fn(f32) -> f32 + Sync,
) {
    // Smoothed across each direction first, as Sobel does: `across_y` serves the x steps.
    let across_y = blur121(plane, w, h, true);
    let across_x = blur121(plane, w, h, false);
    raw.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let inner_row = j >= 3 && j + 3 < h;
        let ji = j as isize;
        let xs = &across_y[j * w..(j + 1) * w];
        for (i, out) in row.iter_mut().enumerate() {
            let ii = i as isize;
            let ex = if i >= 3 && i + 3 < w {
                step_excess(xs[i - 3], xs[i - 1], xs[i + 1], xs[i + 3])
            } else {
                let x = |d: isize| at(&across_y, w, h, ii + d, ji);
                step_excess(x(-3), x(-1), x(1), x(3))
            };
            let ey = if inner_row {
                let y = |d: usize| across_x[d * w + i];
                step_excess(y(j - 3), y(j - 1), y(j + 1), y(j + 3))
            } else {
                let y = |d: isize| at(&across_x, w, h, ii, ji + d);
                step_excess(y(-3), y(-1), y(1), y(3))
            };
            *out = out.max(response(ex)).max(response(ey));
        }
    });
}

/// The last step of [`detect_edges`]: a separable `[1 2 1] / 4` blur with clamped borders,
/// then `gain`, clamped to `[0, 1]`.
pub(crate) fn finish_response(raw: &[f32], w: usize, h: usize, gain: f32) -> Vec<f32> {
    if w == 0 || h == 0 || raw.len() != w * h {
        return raw.to_vec();
    }
    let mut out = blur121(&blur121(raw, w, h, false), w, h, true);
    for v in &mut out {
        *v = (gain * *v).clamp(0.0, 1.0);
    }
    out
}

/// One `[1 2 1] / 4` pass with clamped borders, along y (`vertical`) or along x.
fn blur121(plane: &[f32], w: usize, h: usize, vertical: bool) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        // Clamped borders: the row above the first is the first, and so on.
        let up = &plane[j.saturating_sub(1) * w..][..w];
        let mid = &plane[j * w..][..w];
        let down = &plane[(j + 1).min(h - 1) * w..][..w];
        for (i, o) in row.iter_mut().enumerate() {
            let (a, b) = if vertical {
                (up[i], down[i])
            } else {
                (mid[i.saturating_sub(1)], mid[(i + 1).min(w - 1)])
            };
            *o = 0.25 * (a + b) + 0.5 * mid[i];
        }
    });
    out
}

/// Hermite smoothstep of `v` from `lo` (0) to `hi` (1).
pub(crate) fn smoothstep(lo: f32, hi: f32, v: f32) -> f32 {
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The steps computed with a clamped lookup everywhere, as first written: the fast
    /// interior paths must give the same bits.
    fn excess_reference(plane: &[f32], w: usize, h: usize) -> Vec<f32> {
        let blur = |p: &[f32], vertical: bool| -> Vec<f32> {
            let mut out = vec![0.0f32; w * h];
            for j in 0..h as isize {
                for i in 0..w as isize {
                    let (a, b) = if vertical {
                        (at(p, w, h, i, j - 1), at(p, w, h, i, j + 1))
                    } else {
                        (at(p, w, h, i - 1, j), at(p, w, h, i + 1, j))
                    };
                    out[j as usize * w + i as usize] = 0.25 * (a + b) + 0.5 * at(p, w, h, i, j);
                }
            }
            out
        };
        let (ay, ax) = (blur(plane, true), blur(plane, false));
        let mut raw = vec![0.0f32; w * h];
        for j in 0..h as isize {
            for i in 0..w as isize {
                let x = |d: isize| at(&ay, w, h, i + d, j);
                let y = |d: isize| at(&ax, w, h, i, j + d);
                let o = &mut raw[j as usize * w + i as usize];
                *o = o
                    .max(step_excess(x(-3), x(-1), x(1), x(3)))
                    .max(step_excess(y(-3), y(-1), y(1), y(3)));
            }
        }
        raw
    }

    #[test]
    fn fast_paths_match_the_clamped_lookups() {
        for (w, h) in [(1, 1), (2, 5), (7, 3), (9, 8), (23, 17)] {
            let plane: Vec<f32> = (0..w * h)
                .map(|k| ((k * 7919 + 13) % 101) as f32 / 100.0)
                .collect();
            let mut raw = vec![0.0f32; w * h];
            excess_steps(&plane, w, h, &mut raw, |g| g);
            assert_eq!(raw, excess_reference(&plane, w, h), "{w} x {h}");
            let mut sobel = vec![0.0f32; w * h];
            sobel_steps(&plane, w, h, &mut sobel, |g| g);
            for j in 0..h as isize {
                for i in 0..w as isize {
                    let v = |di: isize, dj: isize| at(&plane, w, h, i + di, j + dj);
                    let gx =
                        v(1, -1) + 2.0 * v(1, 0) + v(1, 1) - v(-1, -1) - 2.0 * v(-1, 0) - v(-1, 1);
                    let gy =
                        v(-1, 1) + 2.0 * v(0, 1) + v(1, 1) - v(-1, -1) - 2.0 * v(0, -1) - v(1, -1);
                    let want = 0.0f32.max(0.25 * gx.hypot(gy));
                    assert_eq!(
                        sobel[j as usize * w + i as usize],
                        want,
                        "{w} x {h} at {i},{j}"
                    );
                }
            }
        }
    }

    /// A `w x w` opaque image: left half grey `a`, right half grey `b`.
    fn step_image(w: u32, a: f32, b: f32) -> RgbImage {
        let data = (0..w * w)
            .map(|k| {
                let g = if k % w < w / 2 { a } else { b };
                [g, g, g, 1.0]
            })
            .collect();
        RgbImage {
            width: w,
            height: w,
            data,
        }
    }

    #[test]
    fn a_faint_crease_is_a_full_edge_in_place() {
        // Five grey levels between two flat faces.
        let img = step_image(16, 0.60, 0.62);
        let e = detect_edges(&img, &EdgeDetector::default());
        let row: Vec<f32> = (0..16).map(|i| e.get(i, 8)).collect();
        // The step sits between columns 7 and 8: the ridge peaks there.
        assert!(row[7] > 0.9 && row[8] > 0.9, "{row:?}");
        assert!(row[5] < 1e-6 && row[10] < 1e-6, "{row:?}");
        // The coarse thresholds do not see it.
        let c = detect_edges(&img, &EdgeDetector::coarse());
        assert!(c.data.iter().all(|&v| v < 1e-6));
    }

    /// A `w x w` opaque image whose grey level is `f(column)`.
    fn columns(w: u32, f: impl Fn(u32) -> f32) -> RgbImage {
        RgbImage {
            width: w,
            height: w,
            data: (0..w * w)
                .map(|k| {
                    let g = f(k % w);
                    [g, g, g, 1.0]
                })
                .collect(),
        }
    }

    #[test]
    fn flat_images_and_smooth_shading_give_nothing() {
        let det = EdgeDetector::default();
        let flat = step_image(12, 0.5, 0.5);
        assert!(detect_edges(&flat, &det).data.iter().all(|&v| v == 0.0));
        // The steep shading of a fillet, 0.05 per pixel: no step excess anywhere...
        let ramp = columns(32, |i| 0.1 + 0.025 * i as f32);
        assert!(detect_edges(&ramp, &det).data.iter().all(|&v| v == 0.0));
        // ... while the Sobel measure takes the slope for an edge.
        let sobel = EdgeDetector {
            measure: StepMeasure::Sobel,
            ..det
        };
        assert!(detect_edges(&ramp, &sobel).get(16, 16) > 0.9);
        // One grey level of quantisation is almost nothing.
        let level = step_image(16, 0.5, 0.5 + 1.0 / 255.0);
        assert!(detect_edges(&level, &det).data.iter().all(|&v| v < 0.05));
    }

    #[test]
    fn thin_lines_and_strips_count_staircases_weaken() {
        let det = EdgeDetector::default();
        // A one-pixel line and a two-pixel strip, five grey levels brighter: a plain excess
        // would cancel them against their own far side.
        for width in [1, 2] {
            let img = columns(24, |i| {
                if (12..12 + width).contains(&i) {
                    0.52
                } else {
                    0.5
                }
            });
            let e = detect_edges(&img, &det);
            // Each side of the line is a step: a ridge of about 0.7 over three pixels.
            let row: Vec<f32> = (11..14).map(|i| e.get(i, 12)).collect();
            assert!(row.iter().all(|&v| v > 0.6), "width {width}: {row:?}");
            assert_eq!(e.get(4, 12), 0.0);
        }
        // Two steps up within two pixels: each is judged against the other.
        let stairs = columns(24, |i| {
            0.5 + 0.02 * (i >= 11) as u8 as f32 + 0.02 * (i >= 13) as u8 as f32
        });
        let one = columns(24, |i| 0.5 + 0.04 * (i >= 12) as u8 as f32);
        let (a, b) = (detect_edges(&stairs, &det), detect_edges(&one, &det));
        assert!(b.get(11, 12) > 0.9);
        assert!(a.get(12, 12) < b.get(11, 12));
    }

    #[test]
    fn silhouettes_come_from_alpha_and_colour_counts_only_where_opaque() {
        // A transparent background whose colour channels hold garbage, and an opaque
        // square: only the square's outline responds.
        let w = 20u32;
        let data = (0..w * w)
            .map(|k| {
                let (i, j) = (k % w, k / w);
                if (6..14).contains(&i) && (6..14).contains(&j) {
                    [0.5, 0.5, 0.5, 1.0]
                } else {
                    [(i % 2) as f32, 1.0, 0.0, 0.0]
                }
            })
            .collect();
        let img = RgbImage {
            width: w,
            height: w,
            data,
        };
        let e = detect_edges(&img, &EdgeDetector::default());
        assert!(e.get(6, 10) > 0.9 && e.get(13, 10) > 0.9);
        assert_eq!(e.get(10, 10), 0.0);
        assert_eq!(e.get(1, 1), 0.0);
        assert_eq!(e.get(2, 10), 0.0);
    }

    #[test]
    fn degenerate_sizes_do_not_panic() {
        let img = RgbImage {
            width: 1,
            height: 1,
            data: vec![[1.0, 0.0, 0.0, 1.0]],
        };
        let e = detect_edges(&img, &EdgeDetector::default());
        assert_eq!(e.data, vec![0.0]);
        assert!(
            gradient_response(3, 3, &[[0.0; 4]; 2], &EdgeDetector::default())
                .iter()
                .all(|&v| v == 0.0)
        );
    }
}
