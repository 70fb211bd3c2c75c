//! Our 2D edge detector for photographs (no alpha channel): multi-scale colour gradients,
//! non-maximum suppression along the gradient and hysteresis, with thresholds in units of
//! each image's own noise level.
//!
//! At every scale `sigma` the colour channels are smoothed with a Gaussian and
//! differentiated; the channel with the largest gradient speaks for the pixel. The
//! magnitude is scale-normalised (`sqrt(2 pi) sigma |grad|`, the height of an ideal step at
//! every scale) and divided by that scale's noise level, the median magnitude over the
//! image (flat background and faces make up most of a photograph; a floor of a fraction of
//! a grey level stands in for noise-free renders). Each pixel keeps its best scale: fine
//! scales place sharp edges exactly, coarse ones find soft edges that noise hides at the fine
//! scale. Thin, connected edges then come from Canny's two steps.

use std::collections::VecDeque;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::detect::finish_response;
use crate::images::{EdgeMap, RgbImage};

/// Settings of [`detect_photo_edges`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhotoEdgeDetector {
    /// The finest smoothing scale, pixels.
    pub sigma: f32,
    /// How many scales, each twice the last.
    pub octaves: u32,
    /// Hysteresis: a pixel this many noise levels above the noise starts an edge.
    pub high: f32,
    /// Hysteresis: an edge goes on through pixels this many noise levels up.
    pub low: f32,
    /// The least noise level, in colour units (noise-free images).
    pub noise_floor: f32,
    /// Edges (8-connected runs of edge pixels) shorter than this many pixels are dropped:
    /// noise makes short specks, true edges run on.
    pub min_length: u32,
    /// Gain after the final 3x3 blur (2 makes a one-pixel line through pixel centres peak
    /// at 1; a line between two centres peaks at 3/8 of the gain).
    pub gain: f32,
}

impl Default for PhotoEdgeDetector {
    /// Measured on three photo captures of ABC objects (00000006 as shipped, 00000006 and
    /// 00000325 with stronger noise): 5 and 2.5 noise levels with 20-pixel edges gave the
    /// best mean and the best worst strict F@0.005 of the five settings tried (4 / 2 / 0,
    /// 4 / 2 / 20, 5 / 2 / 10, 5 / 2.5 / 0; docs/benchmarks.md). Pure Gaussian noise passes
    /// 5 levels at about 3e-8 of the pixels.
    fn default() -> Self {
        Self {
            sigma: 1.0,
            octaves: 2,
            high: 5.0,
            low: 2.5,
            noise_floor: 0.002,
            min_length: 20,
            gain: 2.5,
        }
    }
}

/// Soft edge map in `[0, 1]` of a photograph (composited on black where it has alpha, its
/// noise measured where it is opaque): the edge pixels of
/// [`PhotoEdgeDetector`], one pixel wide, blurred by `[1 2 1]` and scaled by the gain.
///
/// ```
/// use nef_data::{PhotoEdgeDetector, RgbImage, detect_photo_edges};
/// // A step of 0.1 at column 16 of a 32x32 photograph with a little texture.
/// let data = (0..1024u32)
///     .map(|k| {
///         let n = ((k * 7919) % 13) as f32 * 0.0005;
///         let v = if k % 32 < 16 { 0.4 } else { 0.5 } + n;
///         [v, v, v, 1.0]
///     })
///     .collect();
/// let img = RgbImage { width: 32, height: 32, data };
/// let e = detect_photo_edges(&img, &PhotoEdgeDetector::default());
/// assert!(e.get(15, 10).max(e.get(16, 10)) > 0.9);
/// assert_eq!(e.get(5, 10), 0.0);
/// ```
pub fn detect_photo_edges(img: &RgbImage, det: &PhotoEdgeDetector) -> EdgeMap {
    let (w, h) = (img.width as usize, img.height as usize);
    let mut raw = vec![0.0f32; w * h];
    if let Some((edges, snr, dir)) = edge_field(img, det) {
        // Each edge pixel is splatted at its sub-pixel position along the gradient (the
        // peak of a parabola through the SNR either side), so that a step between two
        // pixel centres, which NMS gives to one of them, is drawn between them.
        let at = |x: f32, y: f32| sample(&snr, w, h, x, y);
        for (k, _) in edges.iter().enumerate().filter(|(_, e)| **e) {
            let (i, j) = ((k % w) as f32, (k / w) as f32);
            let (dx, dy) = dir[k];
            let (s0, a, b) = (snr[k], at(i + dx, j + dy), at(i - dx, j - dy));
            let curv = a + b - 2.0 * s0;
            let t = if curv < 0.0 {
                ((b - a) / (2.0 * curv)).clamp(-0.5, 0.5)
            } else {
                0.0
            };
            let (x, y) = (i + t * dx, j + t * dy);
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            for (xi, yi, wt) in [
                (x0, y0, (1.0 - fx) * (1.0 - fy)),
                (x0 + 1.0, y0, fx * (1.0 - fy)),
                (x0, y0 + 1.0, (1.0 - fx) * fy),
                (x0 + 1.0, y0 + 1.0, fx * fy),
            ] {
                if xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < h {
                    let r = &mut raw[yi as usize * w + xi as usize];
                    *r = (*r + wt).min(1.0);
                }
            }
        }
    }
    EdgeMap {
        width: img.width,
        height: img.height,
        data: finish_response(&raw, w, h, det.gain),
    }
}

/// The one-pixel-wide edge pixels of [`detect_photo_edges`], row-major.
pub fn photo_edge_pixels(img: &RgbImage, det: &PhotoEdgeDetector) -> Vec<bool> {
    let n = img.width as usize * img.height as usize;
    edge_field(img, det).map_or_else(|| vec![false; n], |(e, _, _)| e)
}

/// Fewest opaque pixels the noise of a masked photograph is measured on; with fewer, the
/// whole image is used.
const MIN_NOISE_PIXELS: usize = 64;

/// The edge pixels, and per pixel the best scale's SNR and unit gradient; `None` for
/// images under 3x3.
#[allow(clippy::type_complexity)]
fn edge_field(
    img: &RgbImage,
    det: &PhotoEdgeDetector,
) -> Option<(Vec<bool>, Vec<f32>, Vec<(f32, f32)>)> {
    let (w, h) = (img.width as usize, img.height as usize);
    if w < 3 || h < 3 || img.data.len() != w * h {
        return None;
    }
    // Over black where there is transparency (a render's empty pixels hold any colour);
    // photographs are opaque.
    let planes: Vec<Vec<f32>> = (0..3)
        .map(|c| img.data.iter().map(|p| p[c] * p[3]).collect())
        .collect();
    // The noise is measured where the object is: on a masked photograph the black around
    // it would put the median gradient at zero and let the noise through as edges.
    let inside: Vec<usize> = (0..w * h).filter(|&k| img.data[k][3] >= 0.5).collect();
    let masked = inside.len() < w * h && inside.len() >= MIN_NOISE_PIXELS;
    // Per pixel: the best scale's SNR and its gradient direction.
    let mut snr = vec![0.0f32; w * h];
    let mut dir = vec![(0.0f32, 0.0f32); w * h];
    let mut sigma = det.sigma.max(0.3);
    for _ in 0..det.octaves.max(1) {
        let (mag, grad) = scale_gradient(&planes, w, h, sigma);
        let level = if masked {
            median(&inside.iter().map(|&k| mag[k]).collect::<Vec<_>>())
        } else {
            median(&mag)
        };
        let noise = level.max(det.noise_floor).max(1e-6);
        for (k, (&m, &g)) in mag.iter().zip(&grad).enumerate() {
            let s = m / noise;
            if s > snr[k] {
                snr[k] = s;
                dir[k] = g;
            }
        }
        sigma *= 2.0;
    }
    let thin = non_maximum_suppression(&snr, &dir, w, h);
    let mut edges = hysteresis(&thin, w, h, det.low, det.high);
    drop_short(&mut edges, w, h, det.min_length as usize);
    Some((edges, snr, dir))
}

/// Bilinear sample of a row-major plane at pixel-index coordinates, clamped to the image.
fn sample(p: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let top = p[y0 * w + x0] * (1.0 - fx) + p[y0 * w + x1] * fx;
    let bot = p[y1 * w + x0] * (1.0 - fx) + p[y1 * w + x1] * fx;
    top * (1.0 - fy) + bot * fy
}

/// Scale-normalised gradient magnitude (the strongest channel) and its unit direction.
fn scale_gradient(
    planes: &[Vec<f32>],
    w: usize,
    h: usize,
    sigma: f32,
) -> (Vec<f32>, Vec<(f32, f32)>) {
    let kernel = gaussian_kernel(sigma);
    let smooth: Vec<Vec<f32>> = planes.iter().map(|p| blur(p, w, h, &kernel)).collect();
    let norm = (2.0 * std::f32::consts::PI).sqrt() * sigma;
    let mut mag = vec![0.0f32; w * h];
    let mut grad = vec![(0.0f32, 0.0f32); w * h];
    mag.par_chunks_mut(w)
        .zip(grad.par_chunks_mut(w))
        .enumerate()
        .for_each(|(j, (mrow, grow))| {
            let (jm, jp) = (j.saturating_sub(1), (j + 1).min(h - 1));
            for i in 0..w {
                let (im, ip) = (i.saturating_sub(1), (i + 1).min(w - 1));
                let mut best = (0.0f32, 0.0f32, 0.0f32);
                for s in &smooth {
                    let gx = 0.5 * (s[j * w + ip] - s[j * w + im]);
                    let gy = 0.5 * (s[jp * w + i] - s[jm * w + i]);
                    let m2 = gx * gx + gy * gy;
                    if m2 > best.0 {
                        best = (m2, gx, gy);
                    }
                }
                let m = best.0.sqrt();
                mrow[i] = norm * m;
                grow[i] = if m > 0.0 {
                    (best.1 / m, best.2 / m)
                } else {
                    (0.0, 0.0)
                };
            }
        });
    (mag, grad)
}

fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|x| (-(x * x) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    for v in &mut k {
        *v /= s;
    }
    k
}

/// Separable blur with clamped borders.
fn blur(p: &[f32], w: usize, h: usize, k: &[f32]) -> Vec<f32> {
    let r = (k.len() / 2) as isize;
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let src = &p[j * w..(j + 1) * w];
        for (i, o) in row.iter_mut().enumerate() {
            let mut acc = 0.0;
            for (t, &kv) in k.iter().enumerate() {
                let x = (i as isize + t as isize - r).clamp(0, w as isize - 1) as usize;
                acc += kv * src[x];
            }
            *o = acc;
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        for (t, &kv) in k.iter().enumerate() {
            let y = (j as isize + t as isize - r).clamp(0, h as isize - 1) as usize;
            let src = &tmp[y * w..(y + 1) * w];
            for (o, &s) in row.iter_mut().zip(src) {
                *o += kv * s;
            }
        }
    });
    out
}

fn median(v: &[f32]) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    let mid = s.len() / 2;
    let (_, m, _) = s.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

/// The SNR where a pixel is the largest along its gradient (bilinear neighbours one pixel
/// either way), else 0.
fn non_maximum_suppression(snr: &[f32], dir: &[(f32, f32)], w: usize, h: usize) -> Vec<f32> {
    let sample = |x: f32, y: f32| sample(snr, w, h, x, y);
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        for (i, o) in row.iter_mut().enumerate() {
            let k = j * w + i;
            let s = snr[k];
            let (dx, dy) = dir[k];
            if s <= 0.0 || (dx == 0.0 && dy == 0.0) {
                continue;
            }
            let (x, y) = (i as f32, j as f32);
            let a = sample(x + dx, y + dy);
            let b = sample(x - dx, y - dy);
            // Ties go to one side only, so a plateau two pixels wide leaves one.
            if s > a && s >= b {
                *o = s;
            }
        }
    });
    out
}

/// Pixels at least `low` that are 8-connected through such pixels to one at least `high`.
fn hysteresis(thin: &[f32], w: usize, h: usize, low: f32, high: f32) -> Vec<bool> {
    let mut out = vec![false; w * h];
    let mut queue: VecDeque<usize> = thin
        .iter()
        .enumerate()
        .filter(|&(_, &s)| s >= high)
        .map(|(k, _)| k)
        .collect();
    for &k in &queue {
        out[k] = true;
    }
    while let Some(k) = queue.pop_front() {
        let (i, j) = ((k % w) as isize, (k / w) as isize);
        for dj in -1..=1 {
            for di in -1..=1 {
                let (x, y) = (i + di, j + dj);
                if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                    continue;
                }
                let n = y as usize * w + x as usize;
                if !out[n] && thin[n] >= low {
                    out[n] = true;
                    queue.push_back(n);
                }
            }
        }
    }
    out
}

/// Clears the 8-connected groups of edge pixels with fewer than `min` pixels.
fn drop_short(edges: &mut [bool], w: usize, h: usize, min: usize) {
    if min <= 1 {
        return;
    }
    let mut seen = vec![false; w * h];
    let mut group = Vec::new();
    for start in 0..w * h {
        if !edges[start] || seen[start] {
            continue;
        }
        group.clear();
        group.push(start);
        seen[start] = true;
        let mut at = 0;
        while at < group.len() {
            let k = group[at];
            at += 1;
            let (i, j) = ((k % w) as isize, (k / w) as isize);
            for dj in -1..=1 {
                for di in -1..=1 {
                    let (x, y) = (i + di, j + dj);
                    if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                        continue;
                    }
                    let n = y as usize * w + x as usize;
                    if edges[n] && !seen[n] {
                        seen[n] = true;
                        group.push(n);
                    }
                }
            }
        }
        if group.len() < min {
            for &k in &group {
                edges[k] = false;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc of radius 12 (grey 0.55 on 0.45) with seeded noise of std `noise`.
    fn disc(noise: f32, seed: u64) -> RgbImage {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let mut gauss = || {
            let mut acc = 0.0f32;
            for _ in 0..12 {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                acc += (s >> 40) as f32 / (1u64 << 24) as f32;
            }
            acc - 6.0
        };
        let data = (0..64 * 64)
            .map(|k| {
                let (x, y) = ((k % 64) as f32 + 0.5 - 32.0, (k / 64) as f32 + 0.5 - 32.0);
                let v = if x.hypot(y) < 12.0 { 0.55 } else { 0.45 } + noise * gauss();
                [v, v, v, 1.0]
            })
            .collect();
        RgbImage {
            width: 64,
            height: 64,
            data,
        }
    }

    /// Distance of pixel `k` of the 64x64 disc image from the disc's centre.
    fn radius_of(k: usize) -> f32 {
        let (x, y) = ((k % 64) as f32 + 0.5 - 32.0, (k / 64) as f32 + 0.5 - 32.0);
        x.hypot(y)
    }

    /// Edge pixels on the disc's outline (within 1.5 px) and off it.
    fn outline_counts(e: &[bool]) -> (usize, usize) {
        let on = (0..e.len())
            .filter(|&k| e[k] && (radius_of(k) - 12.0).abs() <= 1.5)
            .count();
        (on, e.iter().filter(|&&b| b).count() - on)
    }

    #[test]
    fn a_noisy_disc_gives_its_outline_and_nothing_else() {
        for seed in 0..3 {
            let img = disc(0.01, seed);
            let (on, off) = outline_counts(&photo_edge_pixels(&img, &PhotoEdgeDetector::default()));
            // The circumference is 75 pixels; one pixel wide, nothing in the noise.
            assert!((60..=110).contains(&on), "seed {seed}: {on} outline pixels");
            assert!(off <= 2, "seed {seed}: {off} pixels off the outline");
        }
    }

    #[test]
    fn a_masked_noisy_disc_gives_its_outline_and_not_its_noise() {
        // The disc of the test above, masked: outside it the photograph is transparent (so
        // black to the detector), and its noise must be measured inside.
        for seed in 0..3 {
            let mut img = disc(0.01, seed);
            for (k, p) in img.data.iter_mut().enumerate() {
                p[3] = if radius_of(k) < 12.0 { 1.0 } else { 0.0 };
            }
            let (on, off) = outline_counts(&photo_edge_pixels(&img, &PhotoEdgeDetector::default()));
            assert!((60..=110).contains(&on), "seed {seed}: {on} outline pixels");
            assert!(off <= 2, "seed {seed}: {off} pixels off the outline");
        }
    }

    #[test]
    fn short_specks_are_dropped_and_long_edges_kept() {
        let (w, h) = (40, 30);
        let mut e = vec![false; w * h];
        for i in 2..30 {
            e[10 * w + i] = true; // a 28-pixel line
        }
        for k in [20 * w + 5, 20 * w + 6, 21 * w + 7] {
            e[k] = true; // a 3-pixel speck, 8-connected
        }
        drop_short(&mut e, w, h, 5);
        assert_eq!(e.iter().filter(|&&b| b).count(), 28);
        assert!(!e[20 * w + 5] && e[10 * w + 2]);
    }

    #[test]
    fn flat_and_tiny_images_have_no_edges() {
        let flat = RgbImage {
            width: 20,
            height: 10,
            data: vec![[0.3, 0.3, 0.3, 1.0]; 200],
        };
        assert!(!photo_edge_pixels(&flat, &PhotoEdgeDetector::default()).contains(&true));
        let tiny = RgbImage {
            width: 2,
            height: 1,
            data: vec![[0.0, 0.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0]],
        };
        assert_eq!(
            detect_photo_edges(&tiny, &PhotoEdgeDetector::default())
                .data
                .len(),
            2
        );
    }
}
