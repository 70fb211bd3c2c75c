//! The differentiable pieces of NEF's rendering model: the edge-to-density mapping, alpha
//! compositing along a ray, and the three losses, each with its hand-written backward pass.

/// The density scale of `sigma(e)`.
pub const SIGMA_SCALE: f32 = 1e4;
/// The edge density at the mapping's inflection (`beta` of the paper, fixed).
pub const SIGMA_CENTER: f32 = 0.8;
/// The mapping's steepness (`g` of the paper, fixed).
pub const SIGMA_STEEPNESS: f32 = 10.0;
/// Floor added to `|beta|`, so the density never vanishes.
pub const BETA_FLOOR: f32 = 1e-4;
/// Initial value of the learnable `beta`.
pub const BETA_INIT: f32 = 0.1;
/// The delta of a ray's last sample (it absorbs what is left of the ray).
pub const LAST_DELTA: f32 = 1e10;
/// Target values above this are edge pixels (W-MSE weights, sparsity mask).
pub const EDGE_THRESHOLD: f32 = 0.3;
/// The Cauchy sparsity loss's scale: `log(1 + e^2 / CAUCHY_SCALE)`.
pub const CAUCHY_SCALE: f32 = 0.5;
/// Weight of the sparsity loss in the total.
pub const SPARSITY_WEIGHT: f32 = 0.01;

/// `sigma(e) = 1e4 a / (1 + exp(-(e - 0.8) 10))` with `a = |beta| + 1e-4`.
#[inline]
pub fn density(e: f32, beta: f32) -> f32 {
    let a = beta.abs() + BETA_FLOOR;
    SIGMA_SCALE * a * logistic((e - SIGMA_CENTER) * SIGMA_STEEPNESS)
}

/// `(sigma, d sigma / d e, d sigma / d beta)`.
#[inline]
pub fn density_grad(e: f32, beta: f32) -> (f32, f32, f32) {
    let a = beta.abs() + BETA_FLOOR;
    let s = logistic((e - SIGMA_CENTER) * SIGMA_STEEPNESS);
    let sigma = SIGMA_SCALE * a * s;
    let d_e = sigma * (1.0 - s) * SIGMA_STEEPNESS;
    let d_beta = SIGMA_SCALE * s * if beta >= 0.0 { 1.0 } else { -1.0 };
    (sigma, d_e, d_beta)
}

#[inline]
fn logistic(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Composites one ray front to back: fills `weights[i] = alpha_i prod_{k<i} (1 - alpha_k)`
/// and returns `(sum w_i gray_i, sum w_i t_i)` (rendered value on a black background,
/// expected depth).
pub fn composite(
    sigma: &[f32],
    gray: &[f32],
    deltas: &[f32],
    ts: &[f32],
    weights: &mut [f32],
) -> (f32, f32) {
    let mut trans = 1.0f32;
    let (mut value, mut depth) = (0.0f32, 0.0f32);
    for i in 0..sigma.len() {
        let alpha = 1.0 - (-sigma[i] * deltas[i]).exp();
        let w = trans * alpha;
        weights[i] = w;
        value += w * gray[i];
        depth += w * ts[i];
        trans *= 1.0 - alpha;
    }
    (value, depth)
}

/// Backward of [`composite`]'s value: given `d_value = dL/dC`, writes `dL/dsigma_i` and
/// `dL/dgray_i`. Uses `dC/dsigma_i = delta_i (T_{i+1} gray_i - sum_{j>i} w_j gray_j)`.
pub fn composite_backward(
    sigma: &[f32],
    gray: &[f32],
    deltas: &[f32],
    weights: &[f32],
    d_value: f32,
    d_sigma: &mut [f32],
    d_gray: &mut [f32],
) {
    let mut after = 0.0f32; // sum_{j > i} w_j gray_j
    let total: f32 = weights.iter().sum();
    // T_{i+1} = 1 - sum_{j <= i} w_j, walked from the back.
    let mut trans_next = (1.0 - total).max(0.0);
    for i in (0..sigma.len()).rev() {
        d_gray[i] = d_value * weights[i];
        // d alpha / d sigma = delta exp(-sigma delta) vanishes for the huge last delta
        // (and computing it would give 0 * 1e10).
        d_sigma[i] = if deltas[i] >= LAST_DELTA {
            0.0
        } else {
            d_value * deltas[i] * (trans_next * gray[i] - after)
        };
        after += weights[i] * gray[i];
        trans_next += weights[i];
    }
}

/// The per-batch W-MSE weights `(edge weight, non-edge weight)`: with `P` edge targets and
/// `N` others, `((N + 1) / (P + N), (P + 1) / (P + N))`.
pub fn wmse_weights(targets: &[f32]) -> (f32, f32) {
    let p = targets.iter().filter(|&&t| t > EDGE_THRESHOLD).count() as f32;
    let n = targets.len() as f32 - p;
    let total = (p + n).max(1.0);
    ((n + 1.0) / total, (p + 1.0) / total)
}

/// One ray's W-MSE term and its gradient: `(w (c - t)^2 / batch, 2 w (c - t) / batch)`.
#[inline]
pub fn wmse(value: f32, target: f32, weight: f32, batch: usize) -> (f32, f32) {
    let r = value - target;
    let b = batch.max(1) as f32;
    (weight * r * r / b, 2.0 * weight * r / b)
}

/// One sample's consistency term `(g - e)^2 / n` and its gradients `(d/de, d/dg)`.
#[inline]
pub fn consistency(edge: f32, gray: f32, n_samples: usize) -> (f32, f32, f32) {
    let n = n_samples.max(1) as f32;
    let r = gray - edge;
    (r * r / n, -2.0 * r / n, 2.0 * r / n)
}

/// One sample's Cauchy sparsity term `log(1 + e^2 / 0.5) / n` and its gradient `d/de`.
#[inline]
pub fn sparsity(edge: f32, n_samples: usize) -> (f32, f32) {
    let n = n_samples.max(1) as f32;
    let q = edge * edge / CAUCHY_SCALE;
    (
        (1.0 + q).ln() / n,
        2.0 * edge / CAUCHY_SCALE / (1.0 + q) / n,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd(f: impl Fn(f64) -> f64, x: f64, h: f64) -> f64 {
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    fn close(a: f64, b: f64, tol: f64, what: &str) {
        assert!(
            (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs())),
            "{what}: {a} vs {b}"
        );
    }

    #[test]
    fn density_mapping_gradients() {
        for &(e, beta) in &[(0.3f32, 0.1f32), (0.8, 0.1), (0.95, -0.3), (0.6, 2.0)] {
            let (s, de, db) = density_grad(e, beta);
            close(f64::from(s), f64::from(density(e, beta)), 1e-6, "value");
            let f_e = |x: f64| f64::from(density(x as f32, beta));
            let f_b = |x: f64| f64::from(density(e, x as f32));
            close(fd(f_e, f64::from(e), 1e-3), f64::from(de), 1e-2, "d/de");
            close(
                fd(f_b, f64::from(beta), 1e-3),
                f64::from(db),
                1e-2,
                "d/dbeta",
            );
        }
    }

    #[test]
    fn compositing_gradients() {
        let sigma = [3.0f32, 40.0, 10.0, 80.0, 5.0];
        let gray = [0.2f32, 0.9, 0.4, 0.7, 0.1];
        let deltas = [0.01f32, 0.02, 0.015, 0.01, 0.02];
        let ts = [0.0f32, 0.01, 0.03, 0.045, 0.055];
        let mut w = [0.0; 5];
        let value = |s: &[f32], g: &[f32], d: &[f32]| {
            let mut w = [0.0; 5];
            f64::from(composite(s, g, d, &ts, &mut w).0)
        };
        composite(&sigma, &gray, &deltas, &ts, &mut w);
        let (mut ds, mut dg) = ([0.0; 5], [0.0; 5]);
        composite_backward(&sigma, &gray, &deltas, &w, 1.0, &mut ds, &mut dg);
        for i in 0..5 {
            let fs = |x: f64| {
                let mut s = sigma;
                s[i] = x as f32;
                value(&s, &gray, &deltas)
            };
            let fg = |x: f64| {
                let mut g = gray;
                g[i] = x as f32;
                value(&sigma, &g, &deltas)
            };
            close(
                fd(fs, f64::from(sigma[i]), 1e-2),
                f64::from(ds[i]),
                1e-2,
                "dsigma",
            );
            close(
                fd(fg, f64::from(gray[i]), 1e-3),
                f64::from(dg[i]),
                1e-3,
                "dgray",
            );
        }
        // With a 1e10 last delta the last sample takes the rest of the ray and gets no
        // density gradient, and nothing is NaN.
        let mut d2 = deltas;
        d2[4] = LAST_DELTA;
        composite(&sigma, &gray, &d2, &ts, &mut w);
        let total: f32 = w.iter().sum();
        assert!((total - 1.0).abs() < 1e-5);
        composite_backward(&sigma, &gray, &d2, &w, 1.0, &mut ds, &mut dg);
        assert!(ds.iter().chain(&dg).all(|v| v.is_finite()));
        assert_eq!(ds[4], 0.0);
        for i in 0..4 {
            let fs = |x: f64| {
                let mut s = sigma;
                s[i] = x as f32;
                value(&s, &gray, &d2)
            };
            close(
                fd(fs, f64::from(sigma[i]), 1e-2),
                f64::from(ds[i]),
                1e-2,
                "dsigma last",
            );
        }
    }

    #[test]
    fn loss_gradients() {
        let (_, g) = wmse(0.4, 0.9, 0.7, 8);
        close(
            fd(|x| f64::from(wmse(x as f32, 0.9, 0.7, 8).0), 0.4, 1e-3),
            f64::from(g),
            1e-3,
            "wmse",
        );
        let (_, de, dg) = consistency(0.3, 0.6, 10);
        close(
            fd(|x| f64::from(consistency(x as f32, 0.6, 10).0), 0.3, 1e-3),
            f64::from(de),
            1e-3,
            "consistency de",
        );
        close(
            fd(|x| f64::from(consistency(0.3, x as f32, 10).0), 0.6, 1e-3),
            f64::from(dg),
            1e-3,
            "consistency dg",
        );
        let (_, de) = sparsity(0.45, 7);
        close(
            fd(|x| f64::from(sparsity(x as f32, 7).0), 0.45, 1e-3),
            f64::from(de),
            1e-3,
            "sparsity",
        );
    }

    #[test]
    fn wmse_weights_follow_the_reference() {
        let (we, wn) = wmse_weights(&[1.0, 0.0, 0.0, 0.0]);
        assert!((we - 4.0 / 4.0).abs() < 1e-6 && (wn - 2.0 / 4.0).abs() < 1e-6);
    }
}
