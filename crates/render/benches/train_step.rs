//! Rays per second of one training step of the voxel field, on a small synthetic scene
//! (a wire cube seen by 12 cameras at 64x64), with the occupancy sampler.
#![allow(missing_docs, clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nef_field::{VoxelConfig, VoxelField};
use nef_render::{SamplerConfig, TrainConfig, synthetic::wire_cube_scene, train};

fn bench(c: &mut Criterion) {
    let scene = wire_cube_scene(12, 64).unwrap();
    let mut config = TrainConfig::voxel();
    config.steps = Some(10);
    config.batch_rays = 1024;
    config.upsample = Vec::new();
    if let SamplerConfig::Occupancy { resolution, .. } = &mut config.sampler {
        *resolution = 32;
    }
    let field = VoxelField::new(VoxelConfig {
        resolution: 64,
        init_edge_logit: -2.0,
        init_gray_logit: 0.0,
        ..VoxelConfig::default()
    })
    .unwrap();
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10);
    // 10 steps per iteration (plus the small occupancy set-up).
    g.throughput(Throughput::Elements(10 * config.batch_rays as u64));
    g.bench_function("voxel64_1024_rays", |b| {
        b.iter(|| {
            let mut f = field.clone();
            train(&scene, &mut f, &config, |_| {}).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
