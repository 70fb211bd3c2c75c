//! The metric kernel: both protocols on an object-sized prediction (about 1,000 NEF-protocol
//! and 14,000 strict-protocol GT points, as for ABC object 00000006).

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point3;
use nef_curves::{Curve, CurveSet};
use nef_eval::{GroundTruth, Protocols, evaluate_curves};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A random set of `n` cubic curves inside the unit cube.
fn random_curves(n: usize, seed: u64) -> CurveSet {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut pt = || {
        Point3::new(
            rng.random::<f64>(),
            rng.random::<f64>(),
            rng.random::<f64>(),
        )
    };
    let curves = (0..n)
        .map(|_| {
            let a = pt();
            let d = pt() - Point3::new(0.5, 0.5, 0.5);
            let b = a + d * 0.6;
            Curve::Cubic {
                points: [a, a + d * 0.2, a + d * 0.4 + (pt() - a) * 0.05, b],
            }
        })
        .collect();
    CurveSet::new(curves)
}

fn bench(c: &mut Criterion) {
    let gt_curves = random_curves(32, 1);
    let gt = GroundTruth::from_curves(&gt_curves);
    let pred = random_curves(40, 2);
    c.bench_function("evaluate_curves_both_protocols", |b| {
        b.iter(|| evaluate_curves(&pred, &gt, Protocols::Both))
    });
    let pts: Vec<Point3<f64>> = pred
        .curves
        .iter()
        .flat_map(|c| c.sample_arc_length(0.002))
        .collect();
    c.bench_function("evaluate_points_10k_both_protocols", |b| {
        b.iter(|| nef_eval::evaluate_points(&pts[..pts.len().min(10_000)], &gt, Protocols::Both))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
