//! Extraction of a 128^3 grid of an analytic field (the 12 edges of a box as Gaussian tubes).
//! Run: `cargo bench -p nef-points --bench extract`.

use criterion::{Criterion, criterion_group, criterion_main};
use nef_geometry::{Aabb, Point3};
use nef_points::analytic::{TubeField, box_edges};
use nef_points::{ExtractConfig, Method, extract};

fn bench(c: &mut Criterion) {
    let field = TubeField::new(
        box_edges(Point3::new(0.2, 0.25, 0.3), Point3::new(0.8, 0.75, 0.7)),
        0.01,
    );
    let bounds = Aabb::cube(-0.1, 1.1).unwrap_or_else(|e| panic!("{e}"));
    let mut g = c.benchmark_group("extract_128");
    g.sample_size(10);
    // The field's own cost for the same 128^3 queries, to separate the sweep's overhead.
    let pos: Vec<[f32; 3]> = (0..128 * 128 * 128)
        .map(|v| {
            let f = |i: usize| (-0.1 + (i as f64 + 0.5) * 1.2 / 128.0) as f32;
            [f(v % 128), f((v / 128) % 128), f(v / (128 * 128))]
        })
        .collect();
    let mut out = vec![0f32; pos.len()];
    g.bench_function("field_queries_only", |b| {
        b.iter(|| {
            use rayon::prelude::*;
            out.par_chunks_mut(4096)
                .zip(pos.par_chunks(4096))
                .for_each(|(o, p)| nef_field::EdgeDensity::density(&field, p, o));
            out[0]
        })
    });
    for m in Method::ALL {
        let cfg = ExtractConfig {
            resolution: 128,
            ..ExtractConfig::with_method(m)
        };
        g.bench_function(m.name(), |b| {
            b.iter(|| extract(&field, &bounds, &cfg, None).map(|e| e.cloud.len()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
