//! Throughput of the fields on 64k samples (64 per ray, along random rays), both cores: one
//! rayon worker per core over 2048-sample chunks, each with its own tape and gradient buffer,
//! as the renderer runs them.
//!
//! `cargo bench -p nef-field --bench fields`; criterion reports samples (elements) per second.
//! Rays per second = samples/s / samples per ray (192 for the paper MLP's 64 + 128, about 48
//! effective samples for the hash grid with occupancy skipping).

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nef_field::{
    Adam, AdamConfig, Field, HashGridConfig, HashGridField, HashGridTape, NefMlp, TouchedSet,
};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

const SAMPLES: usize = 65_536;
const CHUNK: usize = 2048;
const PER_RAY: usize = 64;

/// Positions, directions, d_edge, d_gray.
type Batch = (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<f32>, Vec<f32>);

/// Samples along random rays through the unit cube, 64 consecutive samples per ray (the
/// renderer's access pattern: spatially coherent runs), random output gradients.
fn batch() -> Batch {
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let (mut pos, mut dir) = (Vec::with_capacity(SAMPLES), Vec::with_capacity(SAMPLES));
    while pos.len() < SAMPLES {
        let o: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
        let v: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-3);
        let d = v.map(|x| x / l);
        for k in 0..PER_RAY.min(SAMPLES - pos.len()) {
            let t = k as f32 / PER_RAY as f32 - 0.5;
            pos.push(std::array::from_fn(|a| o[a] + t * d[a]));
            dir.push(d);
        }
    }
    let de = (0..SAMPLES).map(|_| rng.random_range(-1.0..1.0)).collect();
    let dg = (0..SAMPLES).map(|_| rng.random_range(-1.0..1.0)).collect();
    (pos, dir, de, dg)
}

/// One worker's buffers, allocated once outside the timed loop.
struct Worker<T> {
    tape: T,
    edge: Vec<f32>,
    gray: Vec<f32>,
    grad: Vec<f32>,
}

fn workers<F: Field>(f: &F) -> Vec<Worker<F::Tape>> {
    (0..rayon::current_num_threads())
        .map(|_| Worker {
            tape: F::Tape::default(),
            edge: vec![0.0; CHUNK],
            gray: vec![0.0; CHUNK],
            grad: vec![0.0; f.num_params()],
        })
        .collect()
}

/// Each worker takes a contiguous share of the chunks; `backward` is optional. The gradients
/// stay per worker (the reduction belongs to the training loop).
fn run<F: Field>(f: &F, ws: &mut [Worker<F::Tape>], data: &Batch, backward: bool) {
    let (pos, dir, de, dg) = data;
    let per = SAMPLES.div_ceil(ws.len());
    ws.par_iter_mut().enumerate().for_each(|(k, w)| {
        let (s0, s1) = ((k * per).min(SAMPLES), ((k + 1) * per).min(SAMPLES));
        for c0 in (s0..s1).step_by(CHUNK) {
            let c1 = (c0 + CHUNK).min(s1);
            let m = c1 - c0;
            f.forward(
                &pos[c0..c1],
                &dir[c0..c1],
                &mut w.edge[..m],
                &mut w.gray[..m],
                &mut w.tape,
            );
            if backward {
                f.backward(&w.tape, &de[c0..c1], &dg[c0..c1], &mut w.grad);
            }
        }
    });
}

fn bench_field<F: Field>(c: &mut Criterion, name: &str, f: &F) {
    let data = batch();
    let mut ws = workers(f);
    let mut out = vec![0.0; SAMPLES];
    let mut g = c.benchmark_group(name);
    g.throughput(Throughput::Elements(SAMPLES as u64))
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(6));
    g.bench_function("forward_64k", |b| b.iter(|| run(f, &mut ws, &data, false)));
    g.bench_function("density_64k", |b| {
        b.iter(|| f.edge_density(&data.0, black_box(&mut out)))
    });
    g.bench_function("forward_backward_64k", |b| {
        b.iter(|| run(f, &mut ws, &data, true))
    });
    g.finish();
    black_box(&ws[0].grad);
}

/// The sparse optimiser step of a 64k-sample batch (after its backward): list the touched
/// parameters, merge them into unique indices, step Adam on those, reset their gradients
/// (single-threaded); and, for comparison, a dense step over the whole table (both cores).
fn bench_sparse_step(c: &mut Criterion, mut f: HashGridField) {
    let (pos, dir, de, dg) = batch();
    let mut tape = HashGridTape::default();
    let (mut e, mut g) = (vec![0.0; SAMPLES], vec![0.0; SAMPLES]);
    f.forward(&pos, &dir, &mut e, &mut g, &mut tape);
    let mut grad = vec![0.0; f.num_params()];
    f.backward(&tape, &de, &dg, &mut grad);
    let mut opt = Adam::new(f.num_params(), AdamConfig::default());
    let mut set = TouchedSet::new(f.num_params());
    let mut list = Vec::new();
    let mut gr = c.benchmark_group("hashgrid_default");
    gr.throughput(Throughput::Elements(SAMPLES as u64))
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    gr.bench_function("touched_sparse_adam_64k", |b| {
        b.iter(|| {
            list.clear();
            f.touched(&tape, &mut list);
            set.extend(&list);
            opt.step_sparse(f.params_mut(), &grad, set.indices());
            set.zero(&mut grad);
            set.clear();
        })
    });
    gr.bench_function("touched_into_sparse_adam_64k", |b| {
        b.iter(|| {
            f.touched_into(&tape, &mut set);
            opt.step_sparse(f.params_mut(), &grad, set.indices());
            set.zero(&mut grad);
            set.clear();
        })
    });
    let dense = AdamConfig {
        lr: 1e-4,
        ..Default::default()
    };
    let mut opt = Adam::new(f.num_params(), dense);
    gr.bench_function("dense_adam_step", |b| {
        b.iter(|| opt.step(f.params_mut(), black_box(&grad)))
    });
    gr.finish();
}

fn fields(c: &mut Criterion) {
    bench_field(c, "mlp_paper", &NefMlp::paper(0));
    match HashGridField::new(HashGridConfig::default(), 0) {
        Ok(h) => {
            bench_field(c, "hashgrid_default", &h);
            bench_sparse_step(c, h);
        }
        Err(e) => eprintln!("hash grid config: {e}"),
    }
}

criterion_group!(benches, fields);
criterion_main!(benches);
