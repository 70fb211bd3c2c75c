//! 3D density-gradient edges of a radiance field (Jäger et al. 2023): the field's density
//! voxelised, its surface points found by 3D Sobel, Canny or LoG ([`nef_points::surface`]),
//! coloured from the field, the crease points among them, and curves fitted to the creases.
//! Everything is returned in the capture's world frame.

use nef_cloud::PointCloud;
use nef_curves::{CurveFitter, CurveSet, FitConfig, NefFitter};
use nef_field::{RadianceCheckpoint, RadianceField, RadianceGrid, RadianceSample};
use nef_geometry::{Aabb, Point3, Vector3};
use nef_points::{
    Grid, SurfaceConfig, SurfaceEdges, SurfacePoint, SurfaceStats, Volume, surface_edges,
};
use serde::{Deserialize, Serialize};

use crate::PipelineError;
use crate::radiance::{RadianceFrame, RadianceMeta};

/// NDC depths beyond this are the far background (the frame maps `z = 1` to infinity).
const MAX_NDC_Z: f64 = 0.99;

/// Options of [`density_edges`].
#[derive(Debug, Clone, PartialEq)]
pub struct DensityEdgeConfig {
    /// The detector and its thresholds.
    pub surface: SurfaceConfig,
    /// The box to voxelise, in the training frame; `None`: the grid's whole box.
    pub bounds: Option<Aabb>,
    /// Fit curves to the crease points with these settings (`None`: no curves).
    pub fit: Option<FitConfig>,
}

impl Default for DensityEdgeConfig {
    fn default() -> Self {
        Self {
            surface: SurfaceConfig::default(),
            bounds: None,
            fit: Some(FitConfig::default()),
        }
    }
}

/// What [`density_edges`] found, in the capture's world frame.
#[derive(Debug, Clone)]
pub struct DensityEdges {
    /// Surface points with `red`, `green`, `blue` (0 to 255, from the field), the outward
    /// normal `nx`, `ny`, `nz`, `strength` and `crease`.
    pub surface: PointCloud,
    /// The crease points, with the same properties.
    pub creases: PointCloud,
    /// Curves fitted to the creases (`None` when not asked for or when the fit failed; the
    /// reason is in [`DensityEdgeReport::fit_error`]).
    pub curves: Option<CurveSet>,
    /// Counts, timings and the frame.
    pub report: DensityEdgeReport,
}

/// The summary of a [`density_edges`] run (`nef extract --json` on a radiance field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DensityEdgeReport {
    /// The detector's counts and timings.
    pub stats: SurfaceStats,
    /// The voxelised box, in the training frame.
    pub bounds: Aabb,
    /// The training frame the points were mapped out of (`None`: the region of interest of
    /// a photo capture, `nef reconstruct --geometry-edges`).
    pub frame: Option<RadianceFrame>,
    /// Whether the points are in the capture's world frame (`false`: a NeuS checkpoint
    /// without its `scale_mat`, so they are in the normalised frame).
    pub world: bool,
    /// Points dropped because they map to the far background or to no finite position.
    pub dropped_far: usize,
    /// Curves fitted (0 without a fit).
    pub curves: usize,
    /// Why the fit failed, if it did (the points are kept).
    pub fit_error: Option<String>,
    /// Seconds voxelising the density.
    pub seconds_voxelise: f64,
    /// Seconds fitting curves.
    pub seconds_fit: f64,
}

/// A map from the training frame to the world (`None`: no finite image).
type WorldMap = Box<dyn Fn(&Point3<f64>) -> Option<Point3<f64>> + Sync>;

/// The map from the training frame to the capture's world, and whether it is the world.
fn world_map(meta: &RadianceMeta) -> (WorldMap, bool) {
    match meta.frame {
        RadianceFrame::ForwardFacing(f) => (
            Box::new(move |p: &Point3<f64>| {
                (p.z < MAX_NDC_Z)
                    .then(|| f.ndc_to_world([p.x, p.y, p.z]))
                    .filter(|q| q.coords.iter().all(|c| c.is_finite()))
            }),
            true,
        ),
        RadianceFrame::Object { .. } => match meta.scale_mat {
            Some(m) => (
                Box::new(move |p: &Point3<f64>| {
                    let v = [p.x, p.y, p.z, 1.0];
                    let r: [f64; 4] =
                        std::array::from_fn(|i| (0..4).map(|j| m[i][j] * v[j]).sum::<f64>());
                    (r[3].abs() > 1e-12).then(|| Point3::new(r[0] / r[3], r[1] / r[3], r[2] / r[3]))
                }),
                true,
            ),
            None => (Box::new(|p: &Point3<f64>| Some(*p)), false),
        },
    }
}

/// The outward normal `n` at `p` carried through `map` (inverse transpose of its Jacobian,
/// by central differences).
fn map_normal(
    map: &(dyn Fn(&Point3<f64>) -> Option<Point3<f64>> + Sync),
    p: &Point3<f64>,
    n: &Vector3<f64>,
    h: f64,
) -> Option<Vector3<f64>> {
    let mut j = nef_geometry::Matrix3::<f64>::zeros();
    for a in 0..3 {
        let mut e = Vector3::zeros();
        e[a] = h;
        let d = (map(&(p + e))? - map(&(p - e))?) / (2.0 * h);
        j.set_column(a, &d);
    }
    let inv_t = j.try_inverse()?.transpose();
    (inv_t * n).try_normalize(1e-12)
}

/// Voxelises the density of `ckpt`'s grid and finds its surface points, creases and
/// curves (see the module doc).
///
/// # Errors
/// [`PipelineError::Points`] when the settings are invalid, the grid is over the memory
/// budget or the field has no surface; [`PipelineError::Field`] for a broken checkpoint.
pub fn density_edges(
    ckpt: &RadianceCheckpoint<RadianceMeta>,
    cfg: &DensityEdgeConfig,
) -> Result<DensityEdges, PipelineError> {
    let field = ckpt.grid()?;
    let (map, world) = world_map(&ckpt.meta);
    density_edges_of(&field, &*map, world, Some(ckpt.meta.frame), cfg)
}

/// [`density_edges`] of a grid in memory, whose points `map` takes from the training frame
/// to the output frame (`None`: no finite image, the point is dropped); `world` and `frame`
/// go to the report.
///
/// # Errors
/// As [`density_edges`].
pub fn density_edges_of(
    field: &RadianceGrid,
    map: &(dyn Fn(&Point3<f64>) -> Option<Point3<f64>> + Sync),
    world: bool,
    frame: Option<RadianceFrame>,
    cfg: &DensityEdgeConfig,
) -> Result<DensityEdges, PipelineError> {
    cfg.surface.validate()?;
    let gc = field.config();
    let bounds = match cfg.bounds {
        Some(b) => b,
        None => Aabb::new(
            Point3::new(gc.min[0].into(), gc.min[1].into(), gc.min[2].into()),
            Point3::new(gc.max[0].into(), gc.max[1].into(), gc.max[2].into()),
        )
        .map_err(nef_points::PointsError::from)?,
    };
    let grid = Grid::new(&bounds, cfg.surface.resolution)?;
    cfg.surface.check_memory(&grid)?;
    let t0 = std::time::Instant::now();
    let volume = Volume::from_density(grid, &|pos, out| field.density(pos, out));
    let seconds_voxelise = t0.elapsed().as_secs_f64();
    let edges = surface_edges(&volume, &cfg.surface)?;
    drop(volume);

    let colours = surface_colours(field, &edges, grid.cell);
    let (world_edges, kept) = edges.filter_map(|p| {
        Some(SurfacePoint {
            position: map(&p.position)?,
            normal: map_normal(map, &p.position, &p.normal, grid.cell * 0.25)?,
            ..*p
        })
    });
    let dropped_far = edges.points.len() - kept.len();
    // The field's colour as `red`, `green`, `blue` of the points `idx` of `world_edges`.
    let with_colour = |mut cloud: PointCloud, idx: &[usize]| -> Result<PointCloud, PipelineError> {
        for (c, name) in ["red", "green", "blue"].into_iter().enumerate() {
            let v = idx
                .iter()
                .map(|&i| f64::from(colours[kept[i]][c]))
                .collect();
            cloud.set_property(name, v)?;
        }
        Ok(cloud)
    };
    let all: Vec<usize> = (0..world_edges.points.len()).collect();
    let surface = with_colour(world_edges.surface_cloud()?, &all)?;
    let creases = with_colour(world_edges.crease_cloud()?, &world_edges.creases)?;

    let t1 = std::time::Instant::now();
    let (curves, fit_error) = match &cfg.fit {
        None => (None, None),
        Some(fc) => {
            // Fitted in the training frame (cubic cells), then mapped out.
            let pts: Vec<Point3<f64>> = world_edges
                .creases
                .iter()
                .map(|&i| edges.points[kept[i]].position)
                .collect();
            match NefFitter::new(fc.clone()).fit(&pts, &mut |_| {}) {
                Ok(out) => (Some(out.curves.map_points(|p| map(p).unwrap_or(*p))), None),
                Err(e) => {
                    tracing::warn!("no curves from the {} crease points: {e}", pts.len());
                    (None, Some(e.to_string()))
                }
            }
        }
    };
    let report = DensityEdgeReport {
        stats: edges.stats.clone(),
        bounds,
        frame,
        world,
        dropped_far,
        curves: curves.as_ref().map_or(0, |c| c.curves.len()),
        fit_error,
        seconds_voxelise,
        seconds_fit: t1.elapsed().as_secs_f64(),
    };
    Ok(DensityEdges {
        surface,
        creases,
        curves,
        report,
    })
}

/// Each surface point's colour (0 to 255), from the field half a voxel inside the surface.
fn surface_colours(field: &RadianceGrid, edges: &SurfaceEdges, cell: f64) -> Vec<[u8; 3]> {
    use rayon::prelude::*;
    edges
        .points
        .par_chunks(4096)
        .flat_map_iter(|chunk| {
            let pos: Vec<[f32; 3]> = chunk
                .iter()
                .map(|p| {
                    let q = p.position - p.normal * (0.5 * cell);
                    [q.x as f32, q.y as f32, q.z as f32]
                })
                .collect();
            let mut out = vec![RadianceSample::default(); pos.len()];
            let mut tape = Default::default();
            field.forward(&pos, &pos, false, &mut out, &mut tape);
            out.into_iter()
                .map(|s| s.rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::radiance::RADIANCE_REPORT_VERSION;
    use nef_field::{RadianceGridConfig, inverse_softplus};

    /// A radiance grid holding a box of density 200 (red) in the NeuS frame, with a
    /// `scale_mat` that scales by 2 and shifts by (1, 0, 0).
    fn box_checkpoint() -> RadianceCheckpoint<RadianceMeta> {
        let n = 49;
        let config = RadianceGridConfig {
            resolution: [n; 3],
            min: [-1.0; 3],
            max: [1.0; 3],
            init_density: 0.0,
            init_color: 0.0,
        };
        let mut params = vec![0f32; config.num_params()];
        let (lo, hi) = ([-0.5, -0.4, -0.3], [0.5, 0.4, 0.3]);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let p = [i, j, k].map(|c| -1.0 + 2.0 * c as f64 / (n - 1) as f64);
                    let inside = (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
                    let v = ((k * n + j) * n + i) * 4;
                    params[v] = if inside {
                        inverse_softplus(200.0)
                    } else {
                        -20.0
                    };
                    params[v + 1] = 4.0;
                    params[v + 2] = -4.0;
                    params[v + 3] = -4.0;
                }
            }
        }
        let s = [
            [2.0, 0.0, 0.0, 1.0],
            [0.0, 2.0, 0.0, 0.0],
            [0.0, 0.0, 2.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        RadianceCheckpoint {
            config,
            meta: RadianceMeta {
                version: RADIANCE_REPORT_VERSION,
                scene: "synthetic".into(),
                layout: nef_data::radiance::RadianceLayout::NeusIdr,
                n_train: 3,
                frame: RadianceFrame::Object { radius: 1.0 },
                march: nef_render::radiance::MarchSettings::default(),
                steps: 0,
                edge_reg: true,
                scale_mat: Some(s),
            },
            params,
        }
    }

    #[test]
    fn a_box_in_a_radiance_grid_gives_its_faces_its_twelve_edges_and_its_colour() {
        let ckpt = box_checkpoint();
        let cfg = DensityEdgeConfig {
            surface: SurfaceConfig {
                resolution: 96,
                ..SurfaceConfig::default()
            },
            ..Default::default()
        };
        let out = density_edges(&ckpt, &cfg).unwrap();
        assert!(out.report.world);
        // In the world frame the box is [0, 2] x [-0.8, 0.8] x [-0.6, 0.6].
        let (lo, hi) = ([0.0, -0.8, -0.6], [2.0, 0.8, 0.6]);
        let cell = 2.0 * 2.0 / 96.0;
        let on_surface = |p: &Point3<f64>| {
            let d = (0..3)
                .map(|a| (lo[a] - p[a]).max(p[a] - hi[a]))
                .fold(f64::NEG_INFINITY, f64::max);
            // The density falls across one cell of the radiance grid (two voxels here), and
            // half opacity lies inside that fall.
            d.abs() < 2.0 * cell
        };
        let n = out.surface.len();
        assert!(n > 1000, "{n}");
        let off: Vec<_> = out
            .surface
            .points
            .iter()
            .filter(|p| !on_surface(p))
            .collect();
        assert!(
            off.len() * 100 <= 3 * n,
            "{} of {n} off the surface, e.g. {:?}",
            off.len(),
            &off[..off.len().min(5)]
        );
        let red = out.surface.property("red").unwrap();
        let green = out.surface.property("green").unwrap();
        assert!(red.iter().filter(|&&r| r > 200.0).count() * 100 >= 95 * n);
        assert!(green.iter().all(|&g| g < 60.0));
        // Normals point out of the box's centre (1, 0, 0).
        let nx = out.surface.property("nx").unwrap();
        let ny = out.surface.property("ny").unwrap();
        let nz = out.surface.property("nz").unwrap();
        let out_count = (0..n)
            .filter(|&i| {
                let p = out.surface.points[i];
                (p.x - 1.0) * nx[i] + p.y * ny[i] + p.z * nz[i] > 0.0
            })
            .count();
        assert!(out_count * 100 >= 99 * n);
        // The curves are the box's 12 edges: every one is near an edge of the box.
        let curves = out.curves.expect("curves");
        assert!(
            (10..=20).contains(&curves.curves.len()),
            "{} curves",
            curves.curves.len()
        );
        for c in &curves.curves {
            for p in c.sample_uniform_t(8) {
                let gaps: Vec<f64> = (0..3)
                    .map(|a| (p[a] - lo[a]).abs().min((p[a] - hi[a]).abs()))
                    .collect();
                let mut g = gaps.clone();
                g.sort_by(f64::total_cmp);
                assert!(g[0].hypot(g[1]) < 3.0 * cell, "{p} off the edges");
            }
        }
    }
}
