//! Gradient-check conformance suite for any [`Field`].
//!
//! [`check_field`] draws random positions (in a box), random unit directions and random output
//! gradients `d_edge`, `d_gray`, defines the scalar loss
//! `L = sum_i d_edge[i] * edge[i] + d_gray[i] * gray[i]` (accumulated in `f64`), and compares
//! [`Field::backward`] with central finite differences of `L` on a random subset of the
//! parameters (half drawn uniformly, half among those with a non-zero analytic gradient, so
//! sparse fields such as hash grids are exercised where it matters).
//!
//! Fields compute in `f32`, so each parameter is tried with two steps (a large one, robust to
//! rounding, and a small one, robust to ReLU kinks) and passes if either agrees within
//! `atol + rtol * |g|`, where `atol` is relative to the largest checked gradient. Where the
//! two finite differences disagree with each other the point is not differentiable at that
//! scale (a kink) and is skipped, up to a bounded fraction. On top of that the whole checked
//! vector must agree in relative L2 norm. It also checks that outputs
//! are finite and in \[0, 1\], that `backward` accumulates (two calls give twice the
//! gradient), and that [`Field::touched`], when a field reports anything, covers every
//! parameter with a non-zero gradient.
//!
//! Every field's tests run it:
//!
//! ```
//! use nef_field::gradcheck::{check_field, GradCheckConfig};
//! use nef_field::{NefMlp, NefMlpConfig};
//!
//! let cfg = NefMlpConfig { width: 8, depth: 2, skips: vec![1], feature_depth: 1,
//!     color_width: 4, ..NefMlpConfig::paper() };
//! let mut field = NefMlp::new(cfg, 1)?;
//! let report = check_field(&mut field, &GradCheckConfig::default())?;
//! assert!(report.checked > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::Field;

/// Settings of [`check_field`].
#[derive(Debug, Clone, PartialEq)]
pub struct GradCheckConfig {
    /// Samples in the batch.
    pub samples: usize,
    /// Parameters to check (at most the field's count).
    pub params: usize,
    /// Positions are drawn uniformly in this box (min, max).
    pub bounds: ([f32; 3], [f32; 3]),
    /// Large finite-difference step, relative to `max(1, |p|)`.
    pub step_large: f32,
    /// Small finite-difference step, relative to `max(1, |p|)`.
    pub step_small: f32,
    /// Relative tolerance per parameter.
    pub rtol: f64,
    /// Absolute tolerance per parameter, as a fraction of the largest checked |gradient|.
    pub atol_rel: f64,
    /// Largest allowed relative L2 error of the checked gradient vector.
    pub max_rel_l2: f64,
    /// Fraction of parameters allowed to fail.
    pub max_bad_fraction: f64,
    /// Fraction of parameters allowed to be unreliable (see [`GradCheckReport::unreliable`]).
    pub max_unreliable_fraction: f64,
    /// Seed of the random batch and parameter choice.
    pub seed: u64,
}

impl Default for GradCheckConfig {
    fn default() -> Self {
        Self {
            samples: 16,
            params: 300,
            bounds: ([0.0; 3], [1.0; 3]),
            step_large: 1e-2,
            step_small: 1e-3,
            rtol: 5e-2,
            atol_rel: 1e-2,
            max_rel_l2: 5e-2,
            max_bad_fraction: 0.01,
            max_unreliable_fraction: 0.1,
            seed: 0x9e37_79b9,
        }
    }
}

/// What [`check_field`] measured.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GradCheckReport {
    /// Parameters compared.
    pub checked: usize,
    /// Parameters outside tolerance with both steps (the two steps agreeing with each other).
    pub bad: usize,
    /// Parameters skipped because the two steps disagree with each other (a ReLU kink within
    /// the step, or rounding); bounded by [`GradCheckConfig::max_unreliable_fraction`].
    pub unreliable: usize,
    /// Relative L2 error `|g - fd| / |fd|` of the checked gradients, the bad ones excepted.
    pub rel_l2: f64,
    /// Worst parameter: (index, analytic, finite difference).
    pub worst: Option<(usize, f64, f64)>,
}

/// A failed check: what failed, and the measurements.
#[derive(Debug, Clone, thiserror::Error)]
#[error("gradient check failed: {message} ({report:?})")]
pub struct GradCheckError {
    /// What failed.
    pub message: String,
    /// The measurements so far.
    pub report: GradCheckReport,
}

fn loss<F: Field>(
    field: &F,
    pos: &[[f32; 3]],
    dir: &[[f32; 3]],
    de: &[f32],
    dg: &[f32],
    tape: &mut F::Tape,
) -> f64 {
    let n = pos.len();
    let (mut e, mut g) = (vec![0.0; n], vec![0.0; n]);
    field.forward(pos, dir, &mut e, &mut g, tape);
    (0..n)
        .map(|i| de[i] as f64 * e[i] as f64 + dg[i] as f64 * g[i] as f64)
        .sum()
}

/// Checks `field`'s backward against finite differences (see the module docs). The field's
/// parameters are perturbed and restored bit for bit.
pub fn check_field<F: Field>(
    field: &mut F,
    cfg: &GradCheckConfig,
) -> Result<GradCheckReport, GradCheckError> {
    let mut report = GradCheckReport::default();
    let fail = |message: String, report: &GradCheckReport| GradCheckError {
        message,
        report: report.clone(),
    };
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
    let n = cfg.samples.max(1);
    let (lo, hi) = cfg.bounds;
    let pos: Vec<[f32; 3]> = (0..n)
        .map(|_| std::array::from_fn(|c| rng.random_range(lo[c]..=hi[c])))
        .collect();
    let dir: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            loop {
                let v: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if len > 0.1 && len <= 1.0 {
                    break v.map(|x| x / len);
                }
            }
        })
        .collect();
    let de: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let dg: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();

    // Analytic gradient; outputs must be finite and in [0, 1].
    let mut tape = F::Tape::default();
    let (mut e, mut g) = (vec![0.0; n], vec![0.0; n]);
    field.forward(&pos, &dir, &mut e, &mut g, &mut tape);
    if let Some(i) = (0..n).find(|&i| !(0.0..=1.0).contains(&e[i]) || !(0.0..=1.0).contains(&g[i]))
    {
        return Err(fail(
            format!("sample {i}: outputs ({}, {}) not in [0, 1]", e[i], g[i]),
            &report,
        ));
    }
    let np = field.num_params();
    let mut grad = vec![0.0f32; np];
    field.backward(&tape, &de, &dg, &mut grad);
    let mut grad2 = grad.clone();
    field.backward(&tape, &de, &dg, &mut grad2);
    if let Some(i) =
        (0..np).find(|&i| (grad2[i] - 2.0 * grad[i]).abs() > 1e-5 * (1.0 + grad[i].abs()))
    {
        return Err(fail(
            format!(
                "backward must accumulate: parameter {i} went {} -> {} on a second call",
                grad[i], grad2[i]
            ),
            &report,
        ));
    }
    if let Some(i) = grad.iter().position(|v| !v.is_finite()) {
        return Err(fail(
            format!("gradient of parameter {i} is not finite"),
            &report,
        ));
    }
    let mut touched = Vec::new();
    field.touched(&tape, &mut touched);
    if !touched.is_empty() {
        let mut mark = vec![false; np];
        for &t in &touched {
            if let Some(m) = mark.get_mut(t as usize) {
                *m = true;
            } else {
                return Err(fail(
                    format!("touched index {t} >= {np} parameters"),
                    &report,
                ));
            }
        }
        if let Some(i) = (0..np).find(|&i| grad[i] != 0.0 && !mark[i]) {
            return Err(fail(
                format!(
                    "parameter {i} has gradient {} but is not reported touched",
                    grad[i]
                ),
                &report,
            ));
        }
    }

    // Parameters to check: half uniform, half among the non-zero gradients.
    let k = cfg.params.min(np);
    let nonzero: Vec<usize> = (0..np).filter(|&i| grad[i] != 0.0).collect();
    let mut idx: Vec<usize> = (0..k / 2).map(|_| rng.random_range(0..np)).collect();
    if nonzero.is_empty() {
        idx.extend((0..k - k / 2).map(|_| rng.random_range(0..np)));
    } else {
        idx.extend((0..k - k / 2).map(|_| nonzero[rng.random_range(0..nonzero.len())]));
    }
    idx.sort_unstable();
    idx.dedup();

    let mut fd_of = |field: &mut F, i: usize, rel: f32| -> f64 {
        let p0 = field.params()[i];
        let h = rel * p0.abs().max(1.0);
        field.params_mut()[i] = p0 + h;
        let lp = loss(field, &pos, &dir, &de, &dg, &mut tape);
        field.params_mut()[i] = p0 - h;
        let lm = loss(field, &pos, &dir, &de, &dg, &mut tape);
        field.params_mut()[i] = p0;
        // The step actually taken, after f32 rounding.
        let hp = (p0 + h) as f64 - p0 as f64;
        let hm = p0 as f64 - (p0 - h) as f64;
        (lp - lm) / (hp + hm)
    };
    let scale = idx
        .iter()
        .map(|&i| grad[i].abs() as f64)
        .fold(0.0f64, f64::max);
    let atol = cfg.atol_rel * scale;
    let (mut num, mut den) = (0.0f64, 0.0f64);
    let mut worst_err = -1.0f64;
    for &i in &idx {
        let a = grad[i] as f64;
        let ok = |fd: f64| (a - fd).abs() <= atol + cfg.rtol * a.abs().max(fd.abs());
        let fd_l = fd_of(field, i, cfg.step_large);
        let fd = if ok(fd_l) {
            Some(fd_l)
        } else {
            let fd_s = fd_of(field, i, cfg.step_small);
            if ok(fd_s) {
                Some(fd_s)
            } else if (fd_l - fd_s).abs() > atol + cfg.rtol * fd_l.abs().max(fd_s.abs()) {
                // The two steps disagree with each other: a kink (or rounding) makes the
                // finite difference itself unreliable here, so it proves nothing.
                report.unreliable += 1;
                continue;
            } else {
                // Both steps agree on another value: a wrong gradient, or a kink within the
                // small step (the central difference then averages both slopes). Bounded by
                // `max_bad_fraction` and kept out of the L2 error.
                report.bad += 1;
                None
            }
        };
        report.checked += 1;
        let Some(fd) = fd else {
            let err = (a - fd_l).abs() / (atol + a.abs().max(fd_l.abs())).max(f64::MIN_POSITIVE);
            if err > worst_err {
                worst_err = err;
                report.worst = Some((i, a, fd_l));
            }
            continue;
        };
        num += (a - fd).powi(2);
        den += fd.powi(2);
        let err = (a - fd).abs() / (atol + a.abs().max(fd.abs())).max(f64::MIN_POSITIVE);
        if err > worst_err {
            worst_err = err;
            report.worst = Some((i, a, fd));
        }
    }
    report.rel_l2 = if den > 0.0 {
        (num / den).sqrt()
    } else {
        num.sqrt()
    };
    if report.bad as f64 > cfg.max_bad_fraction * report.checked as f64 {
        return Err(fail(
            format!(
                "{} of {} parameters outside tolerance",
                report.bad, report.checked
            ),
            &report,
        ));
    }
    if report.unreliable as f64 > cfg.max_unreliable_fraction * idx.len() as f64 {
        return Err(fail(
            format!(
                "finite differences unreliable on {} of {} parameters",
                report.unreliable,
                idx.len()
            ),
            &report,
        ));
    }
    if report.rel_l2 > cfg.max_rel_l2 {
        return Err(fail(
            format!(
                "relative L2 error {:.3e} > {:.1e}",
                report.rel_l2, cfg.max_rel_l2
            ),
            &report,
        ));
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::sigmoid;

    /// A two-parameter field with a deliberately wrong backward, to see the check fail.
    #[derive(Debug)]
    struct Toy {
        p: Vec<f32>,
        wrong: bool,
    }

    #[derive(Debug, Default)]
    struct ToyTape(Vec<[f32; 3]>, Vec<f32>, Vec<f32>);

    impl Field for Toy {
        type Tape = ToyTape;
        fn params(&self) -> &[f32] {
            &self.p
        }
        fn params_mut(&mut self) -> &mut [f32] {
            &mut self.p
        }
        fn forward(
            &self,
            pos: &[[f32; 3]],
            _dir: &[[f32; 3]],
            edge: &mut [f32],
            gray: &mut [f32],
            tape: &mut ToyTape,
        ) {
            tape.0 = pos.to_vec();
            for (i, x) in pos.iter().enumerate() {
                edge[i] = sigmoid(self.p[0] * x[0]);
                gray[i] = sigmoid(self.p[1] * x[1] + self.p[0]);
            }
            tape.1 = edge.to_vec();
            tape.2 = gray.to_vec();
        }
        fn backward(&self, tape: &ToyTape, de: &[f32], dg: &[f32], grad: &mut [f32]) {
            for (i, x) in tape.0.iter().enumerate() {
                let (e, g) = (tape.1[i], tape.2[i]);
                let ze = de[i] * e * (1.0 - e);
                let zg = dg[i] * g * (1.0 - g);
                grad[0] += ze * x[0] + if self.wrong { 0.0 } else { zg };
                grad[1] += zg * x[1];
            }
        }
        fn edge_density(&self, pos: &[[f32; 3]], edge: &mut [f32]) {
            for (i, x) in pos.iter().enumerate() {
                edge[i] = sigmoid(self.p[0] * x[0]);
            }
        }
    }

    #[test]
    fn accepts_a_correct_backward_and_rejects_a_wrong_one() {
        let mut good = Toy {
            p: vec![0.7, -1.2],
            wrong: false,
        };
        let r = check_field(&mut good, &GradCheckConfig::default()).unwrap();
        assert!(r.checked >= 1);
        assert_eq!(good.p, vec![0.7, -1.2], "parameters restored");
        let mut bad = Toy {
            p: vec![0.7, -1.2],
            wrong: true,
        };
        assert!(check_field(&mut bad, &GradCheckConfig::default()).is_err());
    }
}
