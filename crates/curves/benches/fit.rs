//! The whole fit (both stages and clean-up) with the default settings.
//!
//! With `NEF_DATA` set it fits the original NEF's point cloud of ABC object
//! 00000006 (`abc-nef/00000006/nef-reference/points_voxel256.ply`, 10,044
//! points, read in the original's voxel frame); otherwise a synthetic cloud
//! of similar size and shape: voxel tubes around the edges of a hexagonal
//! prism with a round hole.
//!
//! `cargo bench -p nef-curves --bench fit` (the brief's limit is 5 s per fit
//! on the 2-core development machine); `cargo test --benches` runs it once.

use std::collections::HashSet;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Point3, Vector3};
use nef_cloud::Frame;
use nef_curves::{Curve, FitConfig, fit};

/// The real cloud, when `NEF_DATA` points at the data.
fn real_cloud() -> Option<(String, Vec<Point3<f64>>)> {
    let root = std::env::var_os("NEF_DATA")?;
    let path = PathBuf::from(root).join("abc-nef/00000006/nef-reference/points_voxel256.ply");
    match nef_cloud::read_ply(&path, Frame::NefVoxel256) {
        Ok(c) => Some(("abc_00000006_nef_points".into(), c.points)),
        Err(e) => {
            eprintln!(
                "NEF_DATA is set but the cloud cannot be read ({e}); using the synthetic cloud"
            );
            None
        }
    }
}

/// Every voxel (size `v`) whose centre is within `r` of one of `curves`.
fn voxel_tubes(curves: &[Curve], v: f64, r: f64) -> Vec<Point3<f64>> {
    let mut cells = HashSet::new();
    let reach = (r / v).ceil() as i64;
    for c in curves {
        for p in c.sample_arc_length(v / 4.0) {
            let k = [
                (p.x / v).round() as i64,
                (p.y / v).round() as i64,
                (p.z / v).round() as i64,
            ];
            for dx in -reach..=reach {
                for dy in -reach..=reach {
                    for dz in -reach..=reach {
                        let q = Vector3::new(
                            (k[0] + dx) as f64,
                            (k[1] + dy) as f64,
                            (k[2] + dz) as f64,
                        ) * v;
                        if (Point3::from(q) - p).norm() <= r {
                            cells.insert([k[0] + dx, k[1] + dy, k[2] + dz]);
                        }
                    }
                }
            }
        }
    }
    let mut pts: Vec<Point3<f64>> = cells
        .into_iter()
        .map(|k| Point3::new(k[0] as f64 * v, k[1] as f64 * v, k[2] as f64 * v))
        .collect();
    // HashSet order is random: sort for a reproducible input.
    pts.sort_by(|a, b| {
        a.x.total_cmp(&b.x)
            .then(a.y.total_cmp(&b.y))
            .then(a.z.total_cmp(&b.z))
    });
    pts
}

/// Edges of a hexagonal prism (circumradius 0.5, height 0.3) with a round
/// hole (radius 0.23) through it, like a nut: 18 lines and 2 circles.
fn synthetic_cloud() -> (String, Vec<Point3<f64>>) {
    let mut curves = Vec::new();
    let corner = |k: usize, z: f64| {
        let a = std::f64::consts::TAU * k as f64 / 6.0;
        Point3::new(0.5 + 0.5 * a.cos(), 0.5 + 0.5 * a.sin(), z)
    };
    for k in 0..6 {
        for z in [0.35, 0.65] {
            curves.push(Curve::line(corner(k, z), corner(k + 1, z)));
        }
        curves.push(Curve::line(corner(k, 0.35), corner(k, 0.65)));
    }
    for z in [0.35, 0.65] {
        for k in 0..48 {
            let a0 = std::f64::consts::TAU * k as f64 / 48.0;
            let a1 = std::f64::consts::TAU * (k + 1) as f64 / 48.0;
            let p = |a: f64| Point3::new(0.5 + 0.23 * a.cos(), 0.5 + 0.23 * a.sin(), z);
            curves.push(Curve::line(p(a0), p(a1)));
        }
    }
    (
        "synthetic_nut_tubes".into(),
        voxel_tubes(&curves, 0.0094, 0.0094 * 1.2),
    )
}

fn bench(c: &mut Criterion) {
    let (name, points) = real_cloud().unwrap_or_else(synthetic_cloud);
    let config = FitConfig::default();
    // One fit up front: its curve count and stage times go to the log.
    match fit(&points, &config) {
        Ok(out) => eprintln!(
            "{name}: {} points -> {} curves ({}), {} junctions; {:.2} s (stage 1 {:.2} s, stage 2 {:.2} s, clean-up {:.2} s)",
            points.len(),
            out.curves.len(),
            out.stats.counts(),
            out.stats.junctions,
            out.stats.seconds.total,
            out.stats.seconds.stage1,
            out.stats.seconds.stage2,
            out.stats.seconds.cleanup
        ),
        Err(e) => eprintln!("{name}: the fit failed: {e}"),
    }
    let mut group = c.benchmark_group("fit");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    group.bench_function(format!("default_{name}"), |b| {
        b.iter(|| fit(black_box(&points), &config).map(|o| o.curves.len()))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
