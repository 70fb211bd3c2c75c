//! The occupancy sampler's march, alone: 4,096 rays (half aimed at the edges, half at random
//! points of the box) through a 128^3 grid that keeps the cells within 1.5 cells of a wire
//! object (a cube's 12 edges and a circle) and a haze of stray cells, as pruning leaves the
//! grid of an ABC object.
#![allow(missing_docs, clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nef_field::EdgeDensity;
use nef_geometry::{Aabb, Point3};
use nef_render::{OccupancyGrid, OccupancySampler, RaySegment, Sampler};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg32;

const HALF: f32 = 0.6;
const RES: usize = 128;

/// The cube's half size and the circle's radius and height.
const CUBE: f32 = 0.35;
const CIRCLE: (f32, f32) = (0.28, 0.1);

/// Distance from `p` to the wire object.
fn distance(p: &[f32; 3]) -> f32 {
    let mut best = f32::INFINITY;
    // A cube edge along `axis`: the other two coordinates at +-CUBE, this one clamped.
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let along = (p[axis].abs() - CUBE).max(0.0);
        let du = p[u].abs() - CUBE;
        let dv = p[v].abs() - CUBE;
        best = best.min((along * along + du * du + dv * dv).sqrt());
    }
    let (r, z) = CIRCLE;
    let radial = (p[0] * p[0] + p[1] * p[1]).sqrt() - r;
    best.min((radial * radial + (p[2] - z).powi(2)).sqrt())
}

/// A point on the wire object, at random.
fn on_wire(rng: &mut Pcg32) -> [f32; 3] {
    if rng.random_bool(0.8) {
        let axis = rng.random_range(0..3);
        let mut p = [0.0; 3];
        p[axis] = rng.random_range(-CUBE..CUBE);
        p[(axis + 1) % 3] = if rng.random_bool(0.5) { CUBE } else { -CUBE };
        p[(axis + 2) % 3] = if rng.random_bool(0.5) { CUBE } else { -CUBE };
        p
    } else {
        let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
        [CIRCLE.0 * a.cos(), CIRCLE.0 * a.sin(), CIRCLE.1]
    }
}

/// 1 within 1.5 cells of the wire, else 0, plus haze: about one point in 2,000 (of the 9
/// that pruning tests per cell) is 1, as a field keeps stray cells early in training.
struct Wire;

impl EdgeDensity for Wire {
    fn density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        let r = 1.5 * 2.0 * HALF / RES as f32;
        for (p, e) in positions.iter().zip(edge.iter_mut()) {
            let h = p.iter().fold(0x9e37_79b9_u32, |h, x| {
                (h ^ x.to_bits()).wrapping_mul(0x0100_0193)
            });
            let haze = h >> 16 < 33;
            *e = if distance(p) < r || haze { 1.0 } else { 0.0 };
        }
    }
}

/// A ray from a point on a sphere about the box to `target`, clipped to the box.
fn ray_to(rng: &mut Pcg32, target: [f32; 3]) -> RaySegment {
    let z: f32 = rng.random_range(-1.0..1.0);
    let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let r = (1.0 - z * z).sqrt();
    let origin = [2.5 * r * a.cos(), 2.5 * r * a.sin(), 2.5 * z];
    let d: [f32; 3] = std::array::from_fn(|k| target[k] - origin[k]);
    let len = d.iter().map(|x| x * x).sum::<f32>().sqrt();
    let dir = d.map(|x| x / len);
    let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
    for k in 0..3 {
        let (ta, tb) = ((-HALF - origin[k]) / dir[k], (HALF - origin[k]) / dir[k]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
    }
    RaySegment {
        origin,
        dir,
        t0,
        t1,
    }
}

fn bench(c: &mut Criterion) {
    let bounds = Aabb {
        min: Point3::new(-HALF as f64, -HALF as f64, -HALF as f64),
        max: Point3::new(HALF as f64, HALF as f64, HALF as f64),
    };
    let mut grid = OccupancyGrid::full(&bounds, RES);
    grid.prune(&Wire, 0.5);
    let sampler = OccupancySampler {
        grid,
        step: 0.005,
        max_samples: 256,
    };
    let mut rng = Pcg32::seed_from_u64(3);
    let rays: Vec<RaySegment> = (0..4096)
        .map(|i| {
            let target = if i % 2 == 0 {
                on_wire(&mut rng)
            } else {
                std::array::from_fn(|_| rng.random_range(-HALF..HALF))
            };
            ray_to(&mut rng, target)
        })
        .collect();
    let (mut ts, mut deltas) = (Vec::new(), Vec::new());
    let mut g = c.benchmark_group("march");
    g.throughput(Throughput::Elements(rays.len() as u64));
    g.bench_function("wire128_4096_rays", |b| {
        b.iter(|| {
            let mut jitter = Pcg32::seed_from_u64(5);
            ts.clear();
            deltas.clear();
            for ray in &rays {
                sampler.sample(ray, Some(&mut jitter), &mut ts, &mut deltas);
            }
            ts.len()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
