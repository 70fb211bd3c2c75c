//! Derivatives and ridge tests on a 3x3x3 neighbourhood of grid values.
//!
//! Values are indexed `n[(dz + 1) * 9 + (dy + 1) * 3 + (dx + 1)]` and derivatives are in
//! voxel units (cells are cubes, so eigenvector directions are the same in world units).

use nalgebra::{Matrix3, Vector3};

/// The 27 values around a voxel.
pub(crate) type Neighbourhood = [f32; 27];

#[inline]
fn at(n: &Neighbourhood, dx: i32, dy: i32, dz: i32) -> f64 {
    f64::from(n[((dz + 1) * 9 + (dy + 1) * 3 + (dx + 1)) as usize])
}

/// Sobel smoothing weights [1, 2, 1] at offset -1, 0, 1.
#[inline]
fn w(d: i32) -> f64 {
    if d == 0 { 2.0 } else { 1.0 }
}

/// Gradient and Hessian by 3D Sobel kernels: the derivative (first or second central
/// difference) along an axis, smoothed by [1, 2, 1] / 4 along the others. Mixed second
/// derivatives are products of two central differences smoothed along the third axis.
/// One pass over the 27 values (this runs at every voxel above the density floor).
pub(crate) fn sobel_derivatives(n: &Neighbourhood) -> (Vector3<f64>, Matrix3<f64>) {
    let (mut gx, mut gy, mut gz) = (0.0, 0.0, 0.0);
    let (mut hxx, mut hyy, mut hzz, mut hxy, mut hxz, mut hyz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let second = |d: i32| if d == 0 { -2.0 } else { 1.0 };
    for dz in -1..=1 {
        let (wz, sz, cz) = (w(dz), f64::from(dz), second(dz));
        for dy in -1..=1 {
            let (wy, sy, cy) = (w(dy), f64::from(dy), second(dy));
            for dx in -1..=1 {
                let (wx, sx, cx) = (w(dx), f64::from(dx), second(dx));
                let v = at(n, dx, dy, dz);
                gx += sx * wy * wz * v;
                gy += sy * wx * wz * v;
                gz += sz * wx * wy * v;
                hxx += cx * wy * wz * v;
                hyy += cy * wx * wz * v;
                hzz += cz * wx * wy * v;
                hxy += sx * sy * wz * v;
                hxz += sx * sz * wy * v;
                hyz += sy * sz * wx * v;
            }
        }
    }
    let g = Vector3::new(gx, gy, gz) / 32.0;
    let h = Matrix3::new(hxx, hxy, hxz, hxy, hyy, hyz, hxz, hyz, hzz) / 16.0;
    (g, h)
}

/// The eigen-decomposition of a symmetric 3x3 matrix, eigenvalues ascending.
pub(crate) fn sorted_eigen(h: &Matrix3<f64>) -> ([f64; 3], [Vector3<f64>; 3]) {
    let e = h.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let vals = idx.map(|i| e.eigenvalues[i]);
    let vecs = idx.map(|i| e.eigenvectors.column(i).into_owned());
    (vals, vecs)
}

/// Trilinear interpolation of the neighbourhood at offset `v` (each component in [-1, 1]).
#[inline]
pub(crate) fn trilinear(n: &Neighbourhood, v: &Vector3<f64>) -> f64 {
    let s = v.map(|c| if c < 0.0 { -1 } else { 1 });
    let f = v.map(|c| c.abs().min(1.0));
    let mut acc = 0.0;
    for cz in 0..2 {
        let wz = if cz == 1 { f[2] } else { 1.0 - f[2] };
        for cy in 0..2 {
            let wy = if cy == 1 { f[1] } else { 1.0 - f[1] };
            for cx in 0..2 {
                let wx = if cx == 1 { f[0] } else { 1.0 - f[0] };
                acc += wx * wy * wz * at(n, cx * s[0], cy * s[1], cz * s[2]);
            }
        }
    }
    acc
}

/// Largest estimated distance (voxels) from a kept voxel's centre to the ridge.
pub(crate) const MAX_RIDGE_OFFSET: f64 = 1.0;

/// What the ridge test found at a voxel.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RidgeTest {
    /// `-lambda2`: the weaker of the two across-tube curvatures (positive on a line ridge).
    pub curvature: f64,
    /// `-trace(H)`: minus the Laplacian (positive at a density maximum).
    pub neg_laplacian: f64,
}

/// Whether the centre is a density maximum across the tube, and how strong the ridge is.
///
/// The tube direction is the Hessian's eigenvector of the largest eigenvalue (least
/// curvature); the two others span the plane across the tube. The centre must be at least
/// as dense as the interpolated values one voxel away along both across directions, which
/// is non-maximum suppression on the density itself: the gradient vanishes on the centre
/// line, so the classic "along the gradient" direction is undefined exactly where we look.
pub(crate) fn ridge_test(n: &Neighbourhood) -> Option<RidgeTest> {
    let (g, h) = sobel_derivatives(n);
    // Cheap rejection before the eigen-decomposition: |lambda1| <= ||H||_F, so a gradient
    // above `MAX_RIDGE_OFFSET * ||H||_F` fails the distance test below anyway.
    if g.norm() > MAX_RIDGE_OFFSET * h.norm() {
        return None;
    }
    let (vals, vecs) = sorted_eigen(&h);
    // Both across-tube curvatures concave, and the tube direction the least curved one.
    // Without this a voxel on a wall, beyond the profile's inflection, looks like a ridge
    // "along" the gradient: there the convex axis is the largest eigenvalue and the flat
    // tube direction passes for an across axis.
    if !(vals[1] < 0.0 && vals[2] < -vals[1]) {
        return None;
    }
    // `|g| / |lambda1|` estimates the distance to the ridge (exactly, for a Gaussian tube).
    // Far from 0 means a wall: near a wall's inflection the curvatures can mimic a ridge
    // (a bent tube's wall is concave along the bend), but the gradient there is the largest.
    if g.norm() > MAX_RIDGE_OFFSET * -vals[0] {
        return None;
    }
    let centre = at(n, 0, 0, 0);
    for v in &vecs[..2] {
        if trilinear(n, v) > centre || trilinear(n, &(-v)) > centre {
            return None;
        }
    }
    Some(RidgeTest {
        curvature: -vals[1],
        neg_laplacian: -(vals[0] + vals[1] + vals[2]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(f: impl Fn(f64, f64, f64) -> f64) -> Neighbourhood {
        let mut n = [0f32; 27];
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    n[((dz + 1) * 9 + (dy + 1) * 3 + (dx + 1)) as usize] =
                        f(f64::from(dx), f64::from(dy), f64::from(dz)) as f32;
                }
            }
        }
        n
    }

    #[test]
    fn sobel_is_exact_on_quadratics() {
        // f = 1 + 2x - y + 0.5z + 0.3x^2 - 0.2y^2 + 0.1z^2 + 0.4xy - 0.25xz + 0.15yz
        let n = sample(|x, y, z| {
            1.0 + 2.0 * x - y + 0.5 * z + 0.3 * x * x - 0.2 * y * y + 0.1 * z * z + 0.4 * x * y
                - 0.25 * x * z
                + 0.15 * y * z
        });
        let (g, h) = sobel_derivatives(&n);
        let eg = Vector3::new(2.0, -1.0, 0.5);
        let eh = Matrix3::new(0.6, 0.4, -0.25, 0.4, -0.4, 0.15, -0.25, 0.15, 0.2);
        assert!((g - eg).norm() < 1e-5, "{g}");
        assert!((h - eh).norm() < 1e-5, "{h}");
    }

    #[test]
    fn trilinear_reproduces_linear_functions() {
        let n = sample(|x, y, z| 0.5 + 0.1 * x - 0.2 * y + 0.3 * z);
        let v = Vector3::new(-0.3, 0.7, 0.2);
        let e = 0.5 + 0.1 * v.x - 0.2 * v.y + 0.3 * v.z;
        assert!((trilinear(&n, &v) - e).abs() < 1e-6);
    }

    #[test]
    fn ridge_test_accepts_the_centre_of_a_tube_and_rejects_its_wall() {
        // A Gaussian tube along z through (x0, 0).
        let tube = |x0: f64| sample(move |x, y, _| (-((x - x0).powi(2) + y * y) / 2.0).exp());
        let r = ridge_test(&tube(0.2)).expect("centre voxel is a ridge");
        assert!(r.curvature > 0.1 && r.neg_laplacian > 0.1);
        assert!(
            ridge_test(&tube(1.5)).is_none(),
            "a voxel on the wall is not a ridge"
        );
    }
}
