//! Training rays: which pixels of which views a batch draws, balanced between edge and
//! non-edge pixels.

use nef_data::Scene;
use nef_geometry::Camera;
use rand::Rng;
use rand_pcg::Pcg32;
use rayon::prelude::*;

use crate::RenderError;
use crate::model::EDGE_THRESHOLD;
use crate::sampler::{OccupancyGrid, RaySegment};

/// One training ray: its segment through the scene box and its target edge value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainRay {
    /// The ray, clipped to the scene box (`t0 == t1` when it misses).
    pub segment: RaySegment,
    /// Target edge value in \[0, 1\].
    pub target: f32,
}

/// The pixels training draws from: every view's edge pixels and its non-edge pixels (those
/// whose ray can meet an occupied cell, when a grid is given: the others render black for
/// free).
#[derive(Debug, Clone)]
pub struct RayPool {
    cameras: Vec<Camera>,
    targets: Vec<Vec<f32>>,
    /// `(view, pixel)` packed as `view << 32 | pixel`.
    edge: Vec<u64>,
    background: Vec<u64>,
    bounds: nef_geometry::Aabb,
    near: f32,
    far: f32,
}

impl RayPool {
    /// Indexes the scene's pixels.
    pub fn new(scene: &Scene, occupancy: Option<&OccupancyGrid>) -> Result<Self, RenderError> {
        if scene.views.is_empty() {
            return Err(RenderError::BadScene {
                path: scene.root.clone(),
                detail: "the scene has no views".into(),
            });
        }
        // Views in parallel, concatenated in view order.
        let per_view: Vec<(Vec<u64>, Vec<u64>)> = scene
            .views
            .par_iter()
            .enumerate()
            .map(|(v, view)| {
                let (mut edge, mut background) = (Vec::new(), Vec::new());
                let foot = occupancy.map(|g| g.footprint(&view.camera));
                for (p, &t) in view.edge.data.iter().enumerate() {
                    let key = (v as u64) << 32 | p as u64;
                    if t > EDGE_THRESHOLD {
                        edge.push(key);
                    } else if foot.as_ref().is_none_or(|f| f[p]) {
                        background.push(key);
                    }
                }
                (edge, background)
            })
            .collect();
        let (mut edge, mut background) = (Vec::new(), Vec::new());
        for (e, b) in per_view {
            edge.extend(e);
            background.extend(b);
        }
        if edge.is_empty() {
            return Err(RenderError::BadScene {
                path: scene.root.clone(),
                detail: format!("no pixel of any edge map is above {EDGE_THRESHOLD}"),
            });
        }
        Ok(Self {
            cameras: scene.cameras(),
            targets: scene.views.iter().map(|v| v.edge.data.clone()).collect(),
            edge,
            background,
            bounds: scene.bounds,
            near: scene.near as f32,
            far: scene.far as f32,
        })
    }

    /// Number of edge pixels and of non-edge pixels drawn from.
    pub fn sizes(&self) -> (usize, usize) {
        (self.edge.len(), self.background.len())
    }

    /// The ray of one packed pixel.
    pub fn ray(&self, key: u64) -> TrainRay {
        let v = (key >> 32) as usize;
        let p = (key & 0xffff_ffff) as usize;
        let cam = &self.cameras[v];
        let w = cam.width() as usize;
        let segment = segment_of(
            cam,
            &self.bounds,
            self.near,
            self.far,
            (p % w) as u32,
            (p / w) as u32,
        );
        TrainRay {
            segment,
            target: self.targets[v][p],
        }
    }

    /// Draws `n` rays, a share `edge_fraction` of them from edge pixels.
    pub fn draw(&self, n: usize, edge_fraction: f32, rng: &mut Pcg32, out: &mut Vec<TrainRay>) {
        // The pixels in the random stream's order, then their rays in parallel (a camera
        // ray and a box test each): the same rays as one at a time.
        let keys: Vec<u64> = (0..n)
            .map(|_| {
                let from_edge = self.background.is_empty() || rng.random::<f32>() < edge_fraction;
                let list = if from_edge {
                    &self.edge
                } else {
                    &self.background
                };
                list[rng.random_range(0..list.len())]
            })
            .collect();
        out.clear();
        keys.par_iter()
            .with_min_len(256)
            .map(|&key| self.ray(key))
            .collect_into_vec(out);
    }
}

/// The ray through pixel `(i, j)`, clipped to `bounds` and to `[near, far]`.
pub fn segment_of(
    cam: &Camera,
    bounds: &nef_geometry::Aabb,
    near: f32,
    far: f32,
    i: u32,
    j: u32,
) -> RaySegment {
    let ray = cam.ray(i, j);
    let (t0, t1) = bounds.intersect(&ray).map_or((0.0, 0.0), |(a, b)| {
        ((a as f32).max(near), (b as f32).min(far))
    });
    RaySegment {
        origin: [
            ray.origin.x as f32,
            ray.origin.y as f32,
            ray.origin.z as f32,
        ],
        dir: [ray.dir.x as f32, ray.dir.y as f32, ray.dir.z as f32],
        t0,
        t1: t1.max(t0),
    }
}
