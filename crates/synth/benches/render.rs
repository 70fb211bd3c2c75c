//! Rendering one 800x800 view (ray casting, shading) and its detector edge map.

use criterion::{Criterion, criterion_group, criterion_main};
use nef_synth::{RenderOptions, Renderer, build, builtin_objects, detector_edge_map};

fn bench(c: &mut Criterion) {
    let objects = builtin_objects();
    let Some(spec) = objects.iter().find(|s| s.name == "hex-nut") else {
        return;
    };
    let Ok(obj) = build(spec) else { return };
    let renderer = Renderer::new(&obj.mesh);
    let opts = RenderOptions::default();
    let Ok(cams) = opts.train_cameras() else {
        return;
    };
    let mut g = c.benchmark_group("synth");
    g.sample_size(10);
    g.bench_function("render_800x800_hex_nut", |b| {
        b.iter(|| renderer.render(&cams[7]))
    });
    let view = renderer.render(&cams[7]);
    g.bench_function("detect_edges_800x800", |b| {
        b.iter(|| detector_edge_map(&view))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
