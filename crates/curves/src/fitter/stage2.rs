//! Stage 2: joint refinement of all curves as cubics against all points.

use super::geom::approx_length;
use super::index::P3;
use super::optim::{
    Adam, Bundle, ChamferSpec, Layout, Targets, Work, chamfer_gradient, endpoint_term, mix,
};
use super::{SampleCount, Stage2Config};

/// Samples per curve for a curve of (normalised) length `len`.
pub(crate) fn sample_count(count: &SampleCount, len: f64) -> usize {
    match *count {
        SampleCount::Fixed(n) => n.max(2),
        SampleCount::PerLength {
            per_spacing,
            min,
            max,
        } => {
            let n = (len * per_spacing).ceil();
            let n = if n.is_finite() && n > 0.0 {
                n as usize + 1
            } else {
                2
            };
            n.clamp(min.max(2), max.max(min.max(2)))
        }
    }
}

/// Cosine decay from `lr` at step 0 to `final_lr` at the last step.
pub(crate) fn learning_rate(cfg: &Stage2Config, step: usize) -> f64 {
    if cfg.steps <= 1 {
        return cfg.lr;
    }
    let f = step as f64 / (cfg.steps - 1) as f64;
    cfg.final_lr + (cfg.lr - cfg.final_lr) * 0.5 * (1.0 + (std::f64::consts::PI * f).cos())
}

/// Refines `curves` (cubics, normalised frame) jointly against `targets`
/// with Adam; `stream` separates the noise of different calls.
///
/// `ties` lists groups of control-point indices (`4 * curve + 0` or `+ 3`)
/// that must stay one point (curve ends sharing a junction): each member
/// gets the group's summed gradient, so tied points that start equal get
/// identical Adam updates and stay equal.
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine(
    curves: &[[P3; 4]],
    targets: &Targets,
    cfg: &Stage2Config,
    ties: &[Vec<usize>],
    seed: u64,
    stream: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> Vec<[P3; 4]> {
    if curves.is_empty() || cfg.steps == 0 {
        return curves.to_vec();
    }
    let mut bundle = Bundle::new();
    let mut counts = Vec::with_capacity(curves.len());
    for c in curves {
        bundle.push(c);
        counts.push(sample_count(&cfg.samples, approx_length(c, 64)));
    }
    let layout = Layout::new(&counts, cfg.copies);
    let spec = ChamferSpec {
        gamma: cfg.gamma,
        sigma: cfg.noise_sigma,
        truncate: cfg.truncate,
    };
    let mut adam = Adam::new(bundle.ctrl.len());
    let mut grad = vec![[0.0; 3]; bundle.ctrl.len()];
    let mut work = Work::default();
    for step in 0..cfg.steps {
        let noise = mix(seed, stream, step as u64);
        chamfer_gradient(
            &bundle, &layout, targets, &spec, noise, &mut work, &mut grad,
        );
        endpoint_term(
            &bundle,
            cfg.endpoint_radius,
            cfg.endpoint_weight,
            cfg.endpoint_same_curve,
            &mut work,
            &mut grad,
        );
        for group in ties {
            let mut sum = [0.0; 3];
            for &i in group {
                for k in 0..3 {
                    sum[k] += grad[i][k];
                }
            }
            for &i in group {
                grad[i] = sum;
            }
        }
        adam.step(&mut bundle.ctrl, &grad, learning_rate(cfg, step));
        progress(step + 1, cfg.steps);
    }
    (0..bundle.len())
        .map(|i| {
            let c = bundle.curve(i);
            [c[0], c[1], c[2], c[3]]
        })
        .collect()
}
