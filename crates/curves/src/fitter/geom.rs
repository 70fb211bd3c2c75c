//! Small geometric helpers of the fitter (normalised frame).

use nalgebra::{Matrix3, Vector3};

use super::index::{P3, dist2, dot, sub};
use super::optim::eval_ctrl;

/// Running mean and covariance of a point set.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Moments {
    n: f64,
    sum: [f64; 3],
    sq: [[f64; 3]; 3],
}

impl Moments {
    pub(crate) fn add(&mut self, p: &P3) {
        self.n += 1.0;
        for a in 0..3 {
            self.sum[a] += p[a];
            for b in 0..3 {
                self.sq[a][b] += p[a] * p[b];
            }
        }
    }

    pub(crate) fn count(&self) -> usize {
        self.n as usize
    }

    pub(crate) fn mean(&self) -> P3 {
        let n = self.n.max(1.0);
        [self.sum[0] / n, self.sum[1] / n, self.sum[2] / n]
    }

    /// Mean, principal direction (unit) and the covariance eigenvalues in
    /// decreasing order; `None` for fewer than two points.
    pub(crate) fn pca(&self) -> Option<(P3, P3, [f64; 3])> {
        self.axes().map(|(m, axes, ev)| (m, axes[0], ev))
    }

    /// Mean, the covariance's unit eigenvectors and its eigenvalues, both in
    /// decreasing order of the eigenvalues; `None` for fewer than two points.
    pub(crate) fn axes(&self) -> Option<(P3, [P3; 3], [f64; 3])> {
        if self.n < 2.0 {
            return None;
        }
        let m = self.mean();
        let cov = Matrix3::from_fn(|a, b| self.sq[a][b] / self.n - m[a] * m[b]);
        let eig = cov.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
        let mut axes = [[0.0; 3]; 3];
        for (axis, &k) in axes.iter_mut().zip(&order) {
            let v = eig.eigenvectors.column(k);
            let norm = v.norm();
            if !(norm > 0.0 && norm.is_finite()) {
                return None;
            }
            *axis = [v[0] / norm, v[1] / norm, v[2] / norm];
        }
        let ev = order.map(|i| eig.eigenvalues[i].max(0.0));
        Some((m, axes, ev))
    }
}

pub(crate) fn add(a: &P3, b: &P3) -> P3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// The cross product `a x b`.
pub(crate) fn cross(a: &P3, b: &P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn scale(a: &P3, s: f64) -> P3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub(crate) fn lerp(a: &P3, b: &P3, t: f64) -> P3 {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// The straight cubic from `l[0]` to `l[1]` (inner points at thirds).
pub(crate) fn straight_cubic(l: &[P3; 2]) -> [P3; 4] {
    let d = sub(&l[1], &l[0]);
    [
        l[0],
        add(&l[0], &scale(&d, 1.0 / 3.0)),
        add(&l[0], &scale(&d, 2.0 / 3.0)),
        l[1],
    ]
}

pub(crate) fn norm(a: &P3) -> f64 {
    dot(a, a).sqrt()
}

pub(crate) fn unit(a: &P3) -> Option<P3> {
    let n = norm(a);
    (n > 1e-300 && n.is_finite()).then(|| scale(a, 1.0 / n))
}

/// Squared distance from `p` to the segment `a b`.
pub(crate) fn seg_dist2(p: &P3, a: &P3, b: &P3) -> f64 {
    let ab = sub(b, a);
    let l2 = dot(&ab, &ab);
    let t = if l2 > 0.0 {
        (dot(&sub(p, a), &ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist2(p, &lerp(a, b, t))
}

/// The cubic Bezier split at `t` by de Casteljau: the two halves.
pub(crate) fn split_cubic(c: &[P3; 4], t: f64) -> ([P3; 4], [P3; 4]) {
    let ab = lerp(&c[0], &c[1], t);
    let bc = lerp(&c[1], &c[2], t);
    let cd = lerp(&c[2], &c[3], t);
    let abc = lerp(&ab, &bc, t);
    let bcd = lerp(&bc, &cd, t);
    let m = lerp(&abc, &bcd, t);
    ([c[0], ab, abc, m], [m, bcd, cd, c[3]])
}

/// The derivative of a cubic at `t`.
pub(crate) fn cubic_tangent(c: &[P3; 4], t: f64) -> P3 {
    let b = crate::bernstein_derivative(t);
    let mut d = [0.0; 3];
    for (q, w) in c.iter().zip(b) {
        for k in 0..3 {
            d[k] += w * q[k];
        }
    }
    d
}

/// `n` points at uniform t on a 2- or 4-point curve.
pub(crate) fn sample(c: &[P3], n: usize) -> impl Iterator<Item = P3> + '_ {
    let d = n.saturating_sub(1).max(1) as f64;
    (0..n).map(move |k| eval_ctrl(c, k as f64 / d))
}

/// Polyline length of `n` uniform-t samples of a curve.
pub(crate) fn approx_length(c: &[P3], n: usize) -> f64 {
    let mut prev: Option<P3> = None;
    let mut len = 0.0;
    for p in sample(c, n) {
        if let Some(q) = prev {
            len += dist2(&p, &q).sqrt();
        }
        prev = Some(p);
    }
    len
}

/// Least-squares cubic through `p0` and `p3` (fixed) fitting the ordered
/// points `pts`, with chord-length parameters refined by `iterations`
/// projection steps. Returns `None` when the system is singular.
pub(crate) fn fit_cubic(pts: &[P3], p0: P3, p3: P3, iterations: usize) -> Option<[P3; 4]> {
    if pts.len() < 2 {
        return None;
    }
    // Chord-length parameters.
    let mut ts = Vec::with_capacity(pts.len());
    let mut acc = 0.0;
    ts.push(0.0);
    for w in pts.windows(2) {
        acc += dist2(&w[0], &w[1]).sqrt();
        ts.push(acc);
    }
    if !(acc > 0.0) {
        return None;
    }
    for t in &mut ts {
        *t /= acc;
    }
    fit_cubic_from(pts, ts, p0, p3, iterations)
}

/// [`fit_cubic`] from given initial parameters `ts` (one per point, in
/// `[0, 1]`).
pub(crate) fn fit_cubic_from(
    pts: &[P3],
    mut ts: Vec<f64>,
    p0: P3,
    p3: P3,
    iterations: usize,
) -> Option<[P3; 4]> {
    let mut c = solve_inner(pts, &ts, p0, p3)?;
    for _ in 0..iterations {
        // Newton step on each parameter (point-to-curve projection).
        for (t, p) in ts.iter_mut().zip(pts) {
            let b = eval_ctrl(&c, *t);
            let d1 = cubic_tangent(&c, *t);
            let d2 = cubic_second(&c, *t);
            let r = sub(&b, p);
            let num = dot(&r, &d1);
            let den = dot(&d1, &d1) + dot(&r, &d2);
            if den > 1e-12 {
                *t = (*t - num / den).clamp(0.0, 1.0);
            }
        }
        c = solve_inner(pts, &ts, p0, p3)?;
    }
    Some(c)
}

fn cubic_second(c: &[P3; 4], t: f64) -> P3 {
    let s = 1.0 - t;
    let w = [6.0 * s, -12.0 * s + 6.0 * t, 6.0 * s - 12.0 * t, 6.0 * t];
    let mut d = [0.0; 3];
    for (q, wq) in c.iter().zip(w) {
        for k in 0..3 {
            d[k] += wq * q[k];
        }
    }
    d
}

/// The inner control points minimising the squared error at parameters `ts`.
fn solve_inner(pts: &[P3], ts: &[f64], p0: P3, p3: P3) -> Option<[P3; 4]> {
    let (mut a11, mut a12, mut a22) = (0.0, 0.0, 0.0);
    let mut r1 = Vector3::zeros();
    let mut r2 = Vector3::zeros();
    for (p, &t) in pts.iter().zip(ts) {
        let b = crate::bernstein(t);
        a11 += b[1] * b[1];
        a12 += b[1] * b[2];
        a22 += b[2] * b[2];
        let rest = Vector3::from(*p) - Vector3::from(p0) * b[0] - Vector3::from(p3) * b[3];
        r1 += rest * b[1];
        r2 += rest * b[2];
    }
    let det = a11 * a22 - a12 * a12;
    if det.abs() < 1e-12 * (a11 * a22).max(1e-300) || det == 0.0 {
        return None;
    }
    let p1 = (r1 * a22 - r2 * a12) / det;
    let p2 = (r2 * a11 - r1 * a12) / det;
    Some([p0, [p1.x, p1.y, p1.z], [p2.x, p2.y, p2.z], p3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_finds_the_line_direction() {
        let mut m = Moments::default();
        for i in 0..50 {
            let f = i as f64;
            m.add(&[1.0 + 2.0 * f, 3.0 - f, 0.5 + 0.01 * ((i % 3) as f64)]);
        }
        let (mean, d, ev) = m.pca().unwrap();
        let want = unit(&[2.0, -1.0, 0.0]).unwrap();
        assert!(dot(&d, &want).abs() > 0.9999);
        assert!(ev[0] > 1000.0 * ev[1]);
        assert!((mean[0] - 50.0).abs() < 1e-9);
        assert!(Moments::default().pca().is_none());
    }

    #[test]
    fn split_and_refit_reproduce_a_cubic() {
        let c = [
            [0.0, 0.0, 0.0],
            [1.0, 2.0, 0.0],
            [3.0, 2.0, 1.0],
            [4.0, 0.0, 0.0],
        ];
        let (l, r) = split_cubic(&c, 0.3);
        for k in 0..=10 {
            let s = k as f64 / 10.0;
            let a = eval_ctrl(&l, s);
            let b = eval_ctrl(&c, 0.3 * s);
            assert!(dist2(&a, &b) < 1e-24);
            let a = eval_ctrl(&r, s);
            let b = eval_ctrl(&c, 0.3 + 0.7 * s);
            assert!(dist2(&a, &b) < 1e-24);
        }
        let pts: Vec<P3> = sample(&c, 60).collect();
        let f = fit_cubic(&pts, c[0], c[3], 100).unwrap();
        let truth: Vec<P3> = sample(&c, 4000).collect();
        for p in sample(&f, 40) {
            let best = truth.iter().map(|q| dist2(&p, q)).fold(f64::MAX, f64::min);
            assert!(best.sqrt() < 0.01, "{}", best.sqrt());
        }
        // Two pieces of one cubic, with the split point's parameter known,
        // give the cubic back exactly.
        let (l, r) = split_cubic(&c, 0.3);
        let mut pts: Vec<P3> = sample(&l, 40).collect();
        pts.extend(sample(&r, 80).skip(1));
        let ts: Vec<f64> = (0..40)
            .map(|k| 0.3 * k as f64 / 39.0)
            .chain((1..80).map(|k| 0.3 + 0.7 * k as f64 / 79.0))
            .collect();
        let f = fit_cubic_from(&pts, ts, c[0], c[3], 0).unwrap();
        for (a, b) in f.iter().zip(&c) {
            assert!(dist2(a, b) < 1e-18, "{a:?} {b:?}");
        }
        assert!(
            (seg_dist2(&[1.0, 1.0, 0.0], &[0.0, 0.0, 0.0], &[2.0, 0.0, 0.0]) - 1.0).abs() < 1e-15
        );
        assert!(
            (seg_dist2(&[3.0, 0.0, 0.0], &[0.0, 0.0, 0.0], &[2.0, 0.0, 0.0]) - 1.0).abs() < 1e-15
        );
    }
}
