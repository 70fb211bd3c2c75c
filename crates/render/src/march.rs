//! The ray march shared by training's renders and whole-view renders: the field's samples
//! along one ray, composited into an edge value and a depth.

use nef_field::Field;

use crate::model::{self, composite};
use crate::sampler::{RaySegment, Sampler};

/// Renders one ray: `(edge value, depth)` with the given sampler (deterministic samples).
pub(crate) fn render_segment<F: Field>(
    field: &F,
    beta: f32,
    seg: &RaySegment,
    sampler: &dyn Sampler,
    buf: &mut RenderBuf<F::Tape>,
) -> (f32, f32) {
    buf.ts.clear();
    buf.deltas.clear();
    sampler.sample(seg, None, &mut buf.ts, &mut buf.deltas);
    let m = buf.ts.len();
    buf.pos.clear();
    buf.pos.extend(buf.ts.iter().map(|&t| seg.at(t)));
    buf.dirs.clear();
    buf.dirs.resize(m, seg.dir);
    buf.edge.resize(m, 0.0);
    buf.gray.resize(m, 0.0);
    buf.sigma.resize(m, 0.0);
    buf.w.resize(m, 0.0);
    field.forward(
        &buf.pos,
        &buf.dirs,
        &mut buf.edge,
        &mut buf.gray,
        &mut buf.tape,
    );
    for i in 0..m {
        buf.sigma[i] = model::density(buf.edge[i], beta);
    }
    composite(&buf.sigma, &buf.gray, &buf.deltas, &buf.ts, &mut buf.w)
}

/// Scratch buffers of [`render_segment`].
#[derive(Default)]
pub(crate) struct RenderBuf<T> {
    ts: Vec<f32>,
    deltas: Vec<f32>,
    pos: Vec<[f32; 3]>,
    dirs: Vec<[f32; 3]>,
    edge: Vec<f32>,
    gray: Vec<f32>,
    sigma: Vec<f32>,
    w: Vec<f32>,
    tape: T,
}
