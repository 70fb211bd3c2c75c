//! Density queries over z-slabs and separable Gaussian smoothing.

use nef_field::EdgeDensity;
use rayon::prelude::*;

use crate::Grid;

/// Fills `out` (one z-slab, `x` fastest) with the density at the cell centres of slab `k`.
/// Batches of `batch` positions go to the field, in parallel. Non-finite densities become 0
/// and values are clamped to \[0, 1\], so a misbehaving field cannot poison the filters.
pub(crate) fn eval_slab(
    field: &dyn EdgeDensity,
    grid: &Grid,
    k: usize,
    batch: usize,
    out: &mut [f32],
) {
    let nx = grid.dims[0];
    let z = grid.origin[2] + (k as f64 + 0.5) * grid.cell;
    out.par_chunks_mut(batch).enumerate().for_each_init(
        || Vec::with_capacity(batch),
        |pos: &mut Vec<[f32; 3]>, (c, chunk)| {
            pos.clear();
            for t in 0..chunk.len() {
                let v = c * batch + t;
                let (i, j) = (v % nx, v / nx);
                pos.push([
                    (grid.origin[0] + (i as f64 + 0.5) * grid.cell) as f32,
                    (grid.origin[1] + (j as f64 + 0.5) * grid.cell) as f32,
                    z as f32,
                ]);
            }
            field.density(pos, chunk);
            for e in chunk.iter_mut() {
                *e = if e.is_finite() {
                    e.clamp(0.0, 1.0)
                } else {
                    0.0
                };
            }
        },
    );
}

/// A normalised Gaussian kernel of radius `ceil(3 sigma)` (sigma in voxels).
pub(crate) fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

/// Smooths one slab along x then y (clamped borders). `tmp` has the slab's length.
pub(crate) fn smooth_xy(
    src: &[f32],
    dst: &mut [f32],
    tmp: &mut [f32],
    nx: usize,
    ny: usize,
    kernel: &[f32],
) {
    let r = (kernel.len() / 2) as isize;
    tmp.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
        let s = &src[j * nx..(j + 1) * nx];
        for (i, o) in row.iter_mut().enumerate() {
            let mut acc = 0.0;
            for (t, w) in kernel.iter().enumerate() {
                let ii = (i as isize + t as isize - r).clamp(0, nx as isize - 1) as usize;
                acc += w * s[ii];
            }
            *o = acc;
        }
    });
    dst.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
        for (t, w) in kernel.iter().enumerate() {
            let jj = (j as isize + t as isize - r).clamp(0, ny as isize - 1) as usize;
            let s = &tmp[jj * nx..(jj + 1) * nx];
            if t == 0 {
                row.iter_mut().zip(s).for_each(|(o, v)| *o = w * v);
            } else {
                row.iter_mut().zip(s).for_each(|(o, v)| *o += w * v);
            }
        }
    });
}

/// `dst = sum_t kernel[t] * slabs[t]` (the z pass of the smoothing).
pub(crate) fn smooth_z(slabs: &[&[f32]], kernel: &[f32], dst: &mut [f32], chunk: usize) {
    dst.par_chunks_mut(chunk).enumerate().for_each(|(c, out)| {
        let off = c * chunk;
        for (t, (w, s)) in kernel.iter().zip(slabs).enumerate() {
            let s = &s[off..off + out.len()];
            if t == 0 {
                out.iter_mut().zip(s).for_each(|(o, v)| *o = w * v);
            } else {
                out.iter_mut().zip(s).for_each(|(o, v)| *o += w * v);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_is_normalised_and_symmetric() {
        let k = gaussian_kernel(1.0);
        assert_eq!(k.len(), 7);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((k[0] - k[6]).abs() < 1e-9 && k[3] > k[2]);
    }

    #[test]
    fn smoothing_keeps_constants_and_mass_of_an_interior_spike() {
        let (nx, ny) = (9, 7);
        let k = gaussian_kernel(1.0);
        let src = vec![0.5f32; nx * ny];
        let (mut dst, mut tmp) = (vec![0f32; nx * ny], vec![0f32; nx * ny]);
        smooth_xy(&src, &mut dst, &mut tmp, nx, ny, &k);
        assert!(dst.iter().all(|v| (v - 0.5).abs() < 1e-6));
        let mut spike = vec![0f32; 15 * 15];
        spike[7 * 15 + 7] = 1.0;
        let (mut d2, mut t2) = (vec![0f32; 225], vec![0f32; 225]);
        smooth_xy(&spike, &mut d2, &mut t2, 15, 15, &k);
        assert!((d2.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(d2[7 * 15 + 7] > d2[7 * 15 + 8]);
    }
}
