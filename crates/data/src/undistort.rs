//! Resampling distorted photographs onto the pinhole camera with the same `fx fy cx cy`.

use nef_geometry::Intrinsics;
use rayon::prelude::*;

use crate::colmap::Distortion;
use crate::images::{EdgeMap, RgbImage};

/// For each pixel of the undistorted image (row-major), where to read the distorted one
/// (continuous coordinates, corner origin); `None` where the lens model has no inverse.
fn source_coords(k: &Intrinsics, d: &Distortion) -> Vec<Option<(f64, f64)>> {
    let (w, h) = (k.width as usize, k.height as usize);
    (0..w * h)
        .into_par_iter()
        .map(|p| {
            let (u, v) = ((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
            let (x, y) = ((u - k.cx) / k.fx, (v - k.cy) / k.fy);
            let (xd, yd) = d.distort(x, y);
            let (ud, vd) = (xd * k.fx + k.cx, yd * k.fy + k.cy);
            (ud.is_finite() && vd.is_finite()).then_some((ud, vd))
        })
        .collect()
}

/// Bilinear weights and clamped indices of continuous point `(u, v)` in a `w x h` image.
#[inline]
fn taps(u: f64, v: f64, w: usize, h: usize) -> [(usize, f32); 4] {
    let (x, y) = (
        (u - 0.5).clamp(0.0, (w - 1) as f64),
        (v - 0.5).clamp(0.0, (h - 1) as f64),
    );
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    [
        (y0 * w + x0, (1.0 - fx) * (1.0 - fy)),
        (y0 * w + x1, fx * (1.0 - fy)),
        (y1 * w + x0, (1.0 - fx) * fy),
        (y1 * w + x1, fx * fy),
    ]
}

/// The colour image as the pinhole camera `k` (same size) would have taken it; pixels
/// whose ray leaves the photograph repeat its border.
pub(crate) fn undistort_rgb(img: RgbImage, k: &Intrinsics, d: &Distortion) -> RgbImage {
    if d.is_identity() || img.width != k.width || img.height != k.height {
        return img;
    }
    let (w, h) = (img.width as usize, img.height as usize);
    let data = source_coords(k, d)
        .into_par_iter()
        .map(|s| match s {
            None => [0.0, 0.0, 0.0, 1.0],
            Some((u, v)) => {
                let mut out = [0.0f32; 4];
                for (i, wt) in taps(u, v, w, h) {
                    for (o, c) in out.iter_mut().zip(img.data[i]) {
                        *o += wt * c;
                    }
                }
                out
            }
        })
        .collect();
    RgbImage {
        width: img.width,
        height: img.height,
        data,
    }
}

/// [`undistort_rgb`] for a one-channel map.
pub(crate) fn undistort_map(map: EdgeMap, k: &Intrinsics, d: &Distortion) -> EdgeMap {
    if d.is_identity() || map.width != k.width || map.height != k.height {
        return map;
    }
    let (w, h) = (map.width as usize, map.height as usize);
    let data = source_coords(k, d)
        .into_par_iter()
        .map(|s| {
            s.map_or(0.0, |(u, v)| {
                taps(u, v, w, h)
                    .iter()
                    .map(|&(i, wt)| wt * map.data[i])
                    .sum()
            })
        })
        .collect();
    EdgeMap {
        width: map.width,
        height: map.height,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distortion_inverts_and_undistortion_straightens_a_line() {
        let d = Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            p2: -0.002,
        };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)] {
            let (xd, yd) = d.distort(x, y);
            let (ux, uy) = d.undistort(xd, yd).unwrap();
            assert!((ux - x).abs() < 1e-10 && (uy - y).abs() < 1e-10);
        }
        // A photograph of a vertical line at x = 0.25 (normalised) through the lens: after
        // undistortion the line is straight again.
        let k = Intrinsics::new(60.0, 60.0, 40.0, 30.0, 80, 60).unwrap();
        let mut img = RgbImage {
            width: 80,
            height: 60,
            data: vec![[0.0, 0.0, 0.0, 1.0]; 80 * 60],
        };
        for (p, px) in img.data.iter_mut().enumerate() {
            let (u, v) = ((p % 80) as f64 + 0.5, (p / 80) as f64 + 0.5);
            let (x, y) = d.undistort((u - 40.0) / 60.0, (v - 30.0) / 60.0).unwrap();
            let _ = y;
            if (x - 0.25).abs() < 0.5 / 60.0 {
                *px = [1.0, 1.0, 1.0, 1.0];
            }
        }
        let out = undistort_rgb(img.clone(), &k, &d);
        let col = (40.0 + 0.25 * 60.0 - 0.5) as usize; // 54
        for j in 5..55 {
            let row = &out.data[j * 80..(j + 1) * 80];
            let (best, _) = row
                .iter()
                .enumerate()
                .max_by(|a, b| a.1[0].total_cmp(&b.1[0]))
                .unwrap();
            assert!(
                best.abs_diff(col) <= 1,
                "row {j}: peak at {best}, want {col}"
            );
        }
        // No distortion: the same image.
        assert_eq!(undistort_rgb(img.clone(), &k, &Distortion::default()), img);
    }
}
