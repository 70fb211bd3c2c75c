//! Our own 2D edge detector for renders: the colour gradient of the image composited on black,
//! with soft, PiDiNet-like output.
//!
//! On CAD renders (flat-shaded faces on a transparent background) the faces meeting at a sharp
//! edge differ in shade, often by only a few grey levels, while each face is nearly uniform.
//! A Sobel step detector with low thresholds finds those edges one or two pixels wide and in
//! place, where learnt detectors such as PiDiNet draw bands five to eight pixels wide that
//! merge edges lying close together.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::images::{EdgeMap, RgbImage};

/// Settings of [`detect_edges`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EdgeDetector {
    /// Colour step height (Sobel magnitude / 4 per channel, in `[0, 1]` units) where the
    /// response starts.
    pub color_lo: f32,
    /// Colour step height where the response saturates at 1.
    pub color_hi: f32,
    /// Gain after the final 3x3 blur, so that a two-pixel ridge peaks near 1.
    pub gain: f32,
}

impl Default for EdgeDetector {
    /// Thresholds for noise-free renders: a step of 0.02 (five grey levels) is a full edge.
    /// On the ABC-NEF renders of 00000006, 0.003 to 0.012 and 0.005 to 0.02 give the same
    /// curves; 0.01 to 0.04 already loses faint creases (docs/benchmarks.md).
    fn default() -> Self {
        Self {
            color_lo: 0.005,
            color_hi: 0.02,
            gain: 1.4,
        }
    }
}

impl EdgeDetector {
    /// Thresholds for images with shading noise or texture, like the maps nef-synth ships.
    pub fn coarse() -> Self {
        Self {
            color_lo: 0.03,
            color_hi: 0.12,
            gain: 1.4,
        }
    }
}

/// Soft edge map in `[0, 1]` of an RGBA image: per pixel the largest of the smoothstepped
/// Sobel colour steps of the RGB channels composited on black and the alpha step
/// (silhouettes, kept linear), then a 3x3 binomial blur and the gain.
pub fn detect_edges(img: &RgbImage, det: &EdgeDetector) -> EdgeMap {
    let (w, h) = (img.width as usize, img.height as usize);
    let raw = gradient_response(w, h, &img.data, det);
    EdgeMap {
        width: img.width,
        height: img.height,
        data: finish_response(&raw, w, h, det.gain),
    }
}

/// The per-pixel response of [`detect_edges`] before the blur: `rgba` is row-major,
/// `w * h` long, not premultiplied. For detectors that add other cues (e.g. depth) before
/// [`finish_response`].
pub fn gradient_response(w: usize, h: usize, rgba: &[[f32; 4]], det: &EdgeDetector) -> Vec<f32> {
    let mut raw = vec![0.0f32; w * h];
    if w == 0 || h == 0 || rgba.len() != w * h {
        return raw;
    }
    let at = |i: isize, j: isize| {
        let i = i.clamp(0, w as isize - 1) as usize;
        let j = j.clamp(0, h as isize - 1) as usize;
        &rgba[j * w + i]
    };
    raw.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let j = j as isize;
        for (i, out) in row.iter_mut().enumerate() {
            let i = i as isize;
            let mut best = 0.0f32;
            for ch in 0..4 {
                let v = |di: isize, dj: isize| {
                    let p = at(i + di, j + dj);
                    if ch == 3 { p[3] } else { p[ch] * p[3] }
                };
                let gx = v(1, -1) + 2.0 * v(1, 0) + v(1, 1) - v(-1, -1) - 2.0 * v(-1, 0) - v(-1, 1);
                let gy = v(-1, 1) + 2.0 * v(0, 1) + v(1, 1) - v(-1, -1) - 2.0 * v(0, -1) - v(1, -1);
                let g = 0.25 * gx.hypot(gy);
                best = best.max(if ch == 3 {
                    g.min(1.0)
                } else {
                    smoothstep(det.color_lo, det.color_hi, g)
                });
            }
            *out = best;
        }
    });
    raw
}

/// The last step of [`detect_edges`]: a separable `[1 2 1] / 4` blur with clamped borders,
/// then `gain`, clamped to `[0, 1]`.
pub fn finish_response(raw: &[f32], w: usize, h: usize, gain: f32) -> Vec<f32> {
    if w == 0 || h == 0 || raw.len() != w * h {
        return raw.to_vec();
    }
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let src = &raw[j * w..(j + 1) * w];
        for (i, out) in row.iter_mut().enumerate() {
            let l = src[i.saturating_sub(1)];
            let r = src[(i + 1).min(w - 1)];
            *out = 0.25 * (l + r) + 0.5 * src[i];
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let (u, c, d) = (j.saturating_sub(1), j, (j + 1).min(h - 1));
        for (i, o) in row.iter_mut().enumerate() {
            let v = 0.25 * (tmp[u * w + i] + tmp[d * w + i]) + 0.5 * tmp[c * w + i];
            *o = (gain * v).clamp(0.0, 1.0);
        }
    });
    out
}

/// Hermite smoothstep of `v` from `lo` (0) to `hi` (1).
pub fn smoothstep(lo: f32, hi: f32, v: f32) -> f32 {
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn flat_images_and_smooth_shading_give_nothing() {
        let flat = step_image(12, 0.5, 0.5);
        assert!(
            detect_edges(&flat, &EdgeDetector::default())
                .data
                .iter()
                .all(|&v| v == 0.0)
        );
        // A ramp of 0.002 per pixel (a curved face's shading) stays below the threshold.
        let w = 32u32;
        let ramp = RgbImage {
            width: w,
            height: w,
            data: (0..w * w)
                .map(|k| {
                    let g = 0.2 + 0.002 * (k % w) as f32;
                    [g, g, g, 1.0]
                })
                .collect(),
        };
        let e = detect_edges(&ramp, &EdgeDetector::default());
        assert!(e.data.iter().all(|&v| v == 0.0));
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
