//! Radiance fields from a few photographs (EdgeNeRF): load a scene in the LLFF or NeuS/IDR
//! layout with its sparse-view split, gate the smoothing by our edge detector on the train
//! photographs, train a radiance grid, save it with everything a render needs, and render
//! any split's views as colour, depth and normal images.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nef_data::radiance::{
    RadianceLayout, RadianceOptions, RadianceScene, RadianceView, load_radiance_scene,
};
use nef_data::{EdgeDetector, RgbImage, StepMeasure, detect_edges};
use nef_field::{RadianceCheckpoint, RadianceGrid, RadianceGridConfig};
use nef_geometry::{Camera, ForwardFacingFrame};
use nef_render::Progress;
use nef_render::radiance::{
    EdgeRegConfig, MarchSettings, RadianceRay, RadianceTrainConfig, RadianceTrainReport,
    TrainImage, edge_free_mask, render_rays, render_settings, train_radiance,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::PipelineError;

/// The version of [`RadianceMeta`] and [`RadianceReport`] this build writes.
pub const RADIANCE_REPORT_VERSION: u32 = 1;

/// The frame a radiance field was trained in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RadianceFrame {
    /// NeRF's NDC frame of a forward-facing capture (LLFF).
    ForwardFacing(ForwardFacingFrame),
    /// The NeuS/IDR normalised frame (object in the unit sphere); rays are cut to the sphere
    /// of this radius.
    Object {
        /// Radius of the rendered sphere.
        radius: f64,
    },
}

/// What a radiance checkpoint records beside the grid: enough to render any view of the
/// scene again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadianceMeta {
    /// Format version.
    pub version: u32,
    /// The scene folder.
    pub scene: PathBuf,
    /// Its layout.
    pub layout: RadianceLayout,
    /// Train views of the split.
    pub n_train: usize,
    /// The training frame.
    pub frame: RadianceFrame,
    /// How to march rays.
    pub march: MarchSettings,
    /// Steps trained.
    pub steps: usize,
    /// Whether EdgeNeRF's depth and normal terms were on.
    pub edge_reg: bool,
    /// NeuS/IDR: the training frame to the capture's world (`scale_mat_0`, row-major);
    /// `None` for LLFF and for checkpoints written before it was recorded.
    #[serde(default)]
    pub scale_mat: Option<[[f64; 4]; 4]>,
}

/// Options of [`radiance_train`].
#[derive(Debug, Clone, PartialEq)]
pub struct RadianceRunConfig {
    /// The scene folder (LLFF or NeuS/IDR layout).
    pub scene: PathBuf,
    /// Train views (3, 6 or 9).
    pub n_train: usize,
    /// Output folder.
    pub out: PathBuf,
    /// EdgeNeRF's regularisation (`false`: the ablation, photometric loss alone).
    pub edge_reg: bool,
    /// Override the recipe's steps.
    pub steps: Option<usize>,
    /// Train with these settings instead of the scene's recipe ([`radiance_recipe`]).
    pub recipe: Option<RadianceTrainConfig>,
    /// Seed.
    pub seed: u64,
}

/// `report.json` of a radiance training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadianceReport {
    /// Format version.
    pub version: u32,
    /// The scene folder.
    pub scene: PathBuf,
    /// Its layout.
    pub layout: RadianceLayout,
    /// The train views (file names).
    pub train: Vec<String>,
    /// The test views (file names).
    pub test: Vec<String>,
    /// Views that could not be used: (name, reason).
    pub skipped: Vec<(String, String)>,
    /// Fraction of train pixels on an edge (where smoothing is off).
    pub edge_fraction: f64,
    /// Seconds loading the scene.
    pub load_seconds: f64,
    /// Seconds training.
    pub train_seconds: f64,
    /// Training's summary.
    pub rays_per_second: f64,
    /// Mean samples per ray in training.
    pub samples_per_ray: f64,
    /// PSNR of the last steps' train rays.
    pub train_psnr: f32,
    /// The field's file.
    pub field: PathBuf,
}

/// The recipe for a scene: grid, schedule and losses. Forward-facing scenes train in NDC on a
/// grid of about 4.7 pixels a voxel (161x121 vertices across at 504x378) and 97 deep, with
/// FreeNeRF's occlusion prior on the first tenth of each ray; objects on a 161^3 cube in the
/// unit-sphere frame (161^3 at 400x300). Measured on fern (docs/radiance.md): 600 steps score
/// 17.9 dB on the held-out views, 2500 steps 19.3, 3000 steps 19.5 and 4000 steps 19.7.
pub fn radiance_recipe(scene: &RadianceScene, edge_reg: bool, seed: u64) -> RadianceTrainConfig {
    let (resolution, min, max, occlusion) = match scene.layout {
        RadianceLayout::Llff => {
            let aspect = scene.width as f32 / scene.height as f32;
            // About 4.7 pixels a voxel in the image's NDC extent (2 of the box's 3 units).
            let ry = ((scene.height as f32 / 3.15).round() as usize).clamp(16, 160);
            let rx = ((ry as f32 * aspect).round() as usize).max(2);
            (
                [rx + 1, ry + 1, 97],
                [-1.5, -1.5, -1.0],
                [1.5, 1.5, 1.0],
                Some((0.1, 0.01)),
            )
        }
        RadianceLayout::NeusIdr => {
            // 161^3 at DTU's 400x300, coarser for smaller images.
            let r = ((scene.width.max(scene.height) as f32 / 2.5).round() as usize).clamp(32, 160);
            ([r + 1; 3], [-1.0; 3], [1.0; 3], None)
        }
    };
    RadianceTrainConfig {
        edge_reg: edge_reg.then_some(EdgeRegConfig {
            depth_weight: 1.0,
            ..EdgeRegConfig::default()
        }),
        occlusion,
        ..grid_recipe(resolution, min, max, seed)
    }
}

/// The schedule and losses every radiance recipe shares, on a grid of `resolution` vertices
/// over `[min, max]`: 4000 steps of 1024 patches, coarse to fine, no edge gate, no occlusion
/// prior, the constant background.
pub(crate) fn grid_recipe(
    resolution: [usize; 3],
    min: [f32; 3],
    max: [f32; 3],
    seed: u64,
) -> RadianceTrainConfig {
    RadianceTrainConfig {
        grid: RadianceGridConfig {
            resolution,
            min,
            max,
            init_density: -4.0,
            init_color: 0.0,
        },
        upsample_at: vec![0.1, 0.3],
        steps: 4000,
        patches: 1024,
        lr: 0.08,
        lr_final: 0.008,
        smoothness: [2e-4, 2e-5],
        samples_per_voxel: 1.0,
        min_transmittance: 1e-3,
        background: [0.0; 3],
        edge_reg: None,
        occlusion: None,
        unseen_fraction: 0.0,
        occupancy_from: Some(0.12),
        occupancy_min_sigma: 0.0,
        seed,
        view_background: None,
        opacity_entropy: 0.0,
        opacity_entropy_from: 0.0,
    }
}

/// The training frame of a scene.
pub fn radiance_frame(scene: &RadianceScene) -> Result<RadianceFrame, PipelineError> {
    match scene.layout {
        RadianceLayout::Llff => {
            let poses: Vec<_> = scene.views.iter().map(|v| v.pose).collect();
            let k = scene.views[0].intrinsics;
            let frame = ForwardFacingFrame::from_cameras(&poses, scene.near, &k).map_err(|e| {
                PipelineError::BadScene {
                    path: scene.root.clone(),
                    detail: format!("cannot build the forward-facing frame: {e}"),
                }
            })?;
            Ok(RadianceFrame::ForwardFacing(frame))
        }
        RadianceLayout::NeusIdr => Ok(RadianceFrame::Object { radius: 1.0 }),
    }
}

/// Virtual views (unobserved) of RegNeRF's regularisation.
pub const VIRTUAL_VIEWS: usize = 16;

/// `count` virtual cameras among the train cameras, at half the images' resolution: for a
/// forward-facing capture, centres on random segments between two train cameras (a little
/// beyond their ends) with the first one's orientation; for an object, random centres at
/// the train cameras' mean distance looking at the sphere's centre.
pub fn virtual_views(scene: &RadianceScene, count: usize, seed: u64) -> Vec<Camera> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x5eed_u64);
    let train: Vec<&RadianceView> = scene.train_views().collect();
    if train.is_empty() {
        return Vec::new();
    }
    let k = train[0].intrinsics;
    let k = k
        .scaled((k.width / 2).max(2), (k.height / 2).max(2))
        .unwrap_or(k);
    let dist = train
        .iter()
        .map(|v| v.pose.center().coords.norm())
        .sum::<f64>()
        / train.len() as f64;
    (0..count)
        .filter_map(|_| {
            let a = train[rng.random_range(0..train.len())];
            let b = train[rng.random_range(0..train.len())];
            let pose = match scene.layout {
                RadianceLayout::Llff => {
                    let lambda: f64 = rng.random_range(-0.2..1.2);
                    let c =
                        a.pose.center().coords * (1.0 - lambda) + b.pose.center().coords * lambda;
                    nef_geometry::Pose::from_rotation_translation(
                        &a.pose.rotation(),
                        &c,
                        nef_geometry::Convention::OpenCv,
                    )
                    .ok()?
                }
                RadianceLayout::NeusIdr => {
                    let lambda: f64 = rng.random_range(0.0..1.0);
                    let c =
                        a.pose.center().coords * (1.0 - lambda) + b.pose.center().coords * lambda;
                    let c = c.try_normalize(1e-9)? * dist;
                    let up = -a.pose.rotation().column(1).into_owned();
                    nef_geometry::Pose::look_at(
                        &nef_geometry::Point3::from(c),
                        &nef_geometry::Point3::origin(),
                        &up,
                    )
                    .ok()?
                }
            };
            Some(Camera::new(k, pose))
        })
        .collect()
}

/// One ray per pixel of `view` in the training frame, row-major.
pub fn view_rays(frame: &RadianceFrame, view: &RadianceView) -> Vec<RadianceRay> {
    camera_rays(frame, &Camera::new(view.intrinsics, view.pose))
}

/// One ray per pixel of `cam` in the training frame, row-major.
pub fn camera_rays(frame: &RadianceFrame, cam: &Camera) -> Vec<RadianceRay> {
    let k = cam.intrinsics;
    let cam = *cam;
    let (w, h) = (k.width as usize, k.height as usize);
    (0..w * h)
        .into_par_iter()
        .map(|p| {
            let (u, v) = ((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
            match frame {
                RadianceFrame::ForwardFacing(f) => match f.ndc_ray(&cam, u, v) {
                    Some((origin, dir)) => RadianceRay {
                        origin,
                        dir,
                        t_near: 0.0,
                        t_far: 1.0,
                    },
                    None => RadianceRay::default(),
                },
                RadianceFrame::Object { radius } => {
                    let r = cam.ray_at(u, v);
                    let (o, d) = (r.origin.coords, r.dir);
                    // |o + t d|^2 = radius^2.
                    let b = o.dot(&d);
                    let c = o.dot(&o) - radius * radius;
                    let disc = b * b - c;
                    let (t0, t1) = if disc > 0.0 {
                        (-b - disc.sqrt(), -b + disc.sqrt())
                    } else {
                        (0.0, 0.0)
                    };
                    RadianceRay::segment(o.into(), d.into(), t0, t1)
                }
            }
        })
        .collect()
}

/// The detector EdgeNeRF's gate uses on photographs: Sobel steps with a response linear in
/// the step height up to 1, thresholded per image by [`EDGE_QUANTILE`].
pub fn photo_edge_detector() -> EdgeDetector {
    EdgeDetector {
        measure: StepMeasure::Sobel,
        color_lo: 0.0,
        color_hi: 1.0,
        gain: 1.0,
    }
}

/// The strongest `1 - EDGE_QUANTILE` of a photograph's pixels (before the 1-pixel dilation)
/// are its edges: a threshold relative to the image's own gradients, so textured and plain
/// scenes get edge maps of the same density.
pub const EDGE_QUANTILE: f32 = 0.9;

/// EdgeNeRF's gate of a view: 0 on (dilated) image edges, 1 elsewhere.
pub fn view_gate(view: &RadianceView) -> Vec<f32> {
    let k = view.intrinsics;
    let img = RgbImage {
        width: k.width,
        height: k.height,
        data: view.rgb.iter().map(|c| [c[0], c[1], c[2], 1.0]).collect(),
    };
    let edges = detect_edges(&img, &photo_edge_detector());
    let mut sorted = edges.data.clone();
    sorted.sort_by(f32::total_cmp);
    let q = sorted[((sorted.len() - 1) as f32 * EDGE_QUANTILE) as usize];
    // A flat image has no edges at all, not its noise's top tenth.
    edge_free_mask(&edges.data, k.width, k.height, q.max(1e-3), 1)
}

/// Trains a radiance field on a scene's train split and writes `field.nef`, `train.json`
/// and `report.json` into the output folder.
pub fn radiance_train(
    cfg: &RadianceRunConfig,
    progress: &mut dyn FnMut(&Progress),
) -> Result<RadianceReport, PipelineError> {
    let t0 = Instant::now();
    let scene = load_radiance_scene(
        &cfg.scene,
        &RadianceOptions {
            n_train: cfg.n_train,
            downsample: None,
        },
    )?;
    let frame = radiance_frame(&scene)?;
    let mut images: Vec<TrainImage> = scene
        .train_views()
        .map(|v| TrainImage {
            width: v.intrinsics.width,
            height: v.intrinsics.height,
            rays: view_rays(&frame, v),
            rgb: v.rgb.clone(),
            smooth: view_gate(v),
            observed: true,
        })
        .collect();
    let mut tc = cfg
        .recipe
        .clone()
        .unwrap_or_else(|| radiance_recipe(&scene, cfg.edge_reg, cfg.seed));
    if !cfg.edge_reg {
        tc.edge_reg = None;
    }
    if let Some(s) = cfg.steps {
        tc.steps = s;
    }
    if tc.unseen_fraction > 0.0 && tc.edge_reg.is_some() {
        images.extend(
            virtual_views(&scene, VIRTUAL_VIEWS, cfg.seed)
                .iter()
                .map(|cam| {
                    let n = (cam.intrinsics.width * cam.intrinsics.height) as usize;
                    TrainImage {
                        width: cam.intrinsics.width,
                        height: cam.intrinsics.height,
                        rays: camera_rays(&frame, cam),
                        rgb: vec![[0.0; 3]; n],
                        smooth: vec![1.0; n],
                        observed: false,
                    }
                }),
        );
    }
    let pixels: usize = images
        .iter()
        .filter(|i| i.observed)
        .map(|i| i.smooth.len())
        .sum();
    let edge_fraction = images
        .iter()
        .flat_map(|i| &i.smooth)
        .filter(|&&e| e == 0.0)
        .count() as f64
        / pixels.max(1) as f64;
    let load_seconds = t0.elapsed().as_secs_f64();
    let (grid, train) = train_radiance(&images, &tc, progress)?;
    std::fs::create_dir_all(&cfg.out).map_err(|source| nef_io::IoError {
        path: cfg.out.clone(),
        source,
    })?;
    let field_path = cfg.out.join("field.nef");
    RadianceCheckpoint {
        config: *grid.config(),
        meta: RadianceMeta {
            version: RADIANCE_REPORT_VERSION,
            scene: cfg.scene.clone(),
            layout: scene.layout,
            n_train: cfg.n_train,
            frame,
            march: render_settings(&tc),
            steps: tc.steps,
            edge_reg: tc.edge_reg.is_some(),
            scale_mat: scene.scale_mat,
        },
        params: nef_field::RadianceField::params(&grid).to_vec(),
    }
    .save(&field_path)?;
    write_json(&cfg.out.join("train.json"), &train)?;
    let report = RadianceReport {
        version: RADIANCE_REPORT_VERSION,
        scene: cfg.scene.clone(),
        layout: scene.layout,
        train: scene.train_views().map(|v| v.name.clone()).collect(),
        test: scene.test_views().map(|v| v.name.clone()).collect(),
        skipped: scene.skipped.clone(),
        edge_fraction,
        load_seconds,
        train_seconds: train.seconds,
        rays_per_second: train.rays_per_second,
        samples_per_ray: train.samples_per_ray,
        train_psnr: last_psnr(&train),
        field: field_path,
    };
    write_json(&cfg.out.join("report.json"), &report)?;
    Ok(report)
}

fn last_psnr(r: &RadianceTrainReport) -> f32 {
    r.losses.last().map_or(0.0, |l| l.psnr)
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), PipelineError> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| PipelineError::BadScene {
        path: path.to_path_buf(),
        detail: format!("cannot serialise: {e}"),
    })?;
    nef_io::write_atomic(path, |w| w.write_all(&bytes))?;
    Ok(())
}

/// Which views to render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderSplit {
    /// The held-out views.
    Test,
    /// The train views.
    Train,
    /// Every view.
    All,
}

/// One rendered view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderedView {
    /// The view's image name (the colour render has the same name).
    pub name: String,
    /// Seconds.
    pub seconds: f64,
    /// Mean samples per ray.
    pub samples_per_ray: f64,
}

/// Renders a split's views of the field's scene: `OUT/<name>.png` (colour, named as the
/// scene's image so the evaluators match it), `OUT/depth/<name>.png` (inverse depth in NDC
/// or depth in the sphere, 8-bit, near bright) and `OUT/normal/<name>.png` (`(n + 1) / 2`,
/// training frame).
pub fn radiance_render(
    field: &Path,
    split: RenderSplit,
    out: &Path,
) -> Result<Vec<RenderedView>, PipelineError> {
    let (grid, meta) = load_radiance_field(field)?;
    let scene = load_radiance_scene(
        &meta.scene,
        &RadianceOptions {
            n_train: meta.n_train,
            downsample: None,
        },
    )?;
    let which: Vec<usize> = match split {
        RenderSplit::Test => scene.test.clone(),
        RenderSplit::Train => scene.train.clone(),
        RenderSplit::All => (0..scene.views.len()).collect(),
    };
    for d in [out.to_path_buf(), out.join("depth"), out.join("normal")] {
        std::fs::create_dir_all(&d).map_err(|source| nef_io::IoError { path: d, source })?;
    }
    let mut done = Vec::new();
    for i in which {
        let view = &scene.views[i];
        let t = Instant::now();
        let rays = view_rays(&meta.frame, view);
        let px = render_rays(&grid, &rays, &meta.march, None, true);
        let (w, h) = (view.intrinsics.width, view.intrinsics.height);
        let stem = Path::new(&view.name)
            .file_stem()
            .map_or_else(|| view.name.clone(), |s| s.to_string_lossy().into_owned());
        let name = format!("{stem}.png");
        let to8 = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
        let rgb: Vec<u8> = px.iter().flat_map(|o| o.rgb.map(to8)).collect();
        let (lo, hi) = depth_range(&px, &rays);
        let depth: Vec<f32> = px
            .iter()
            .map(|o| 1.0 - (o.depth - lo) / (hi - lo).max(1e-6))
            .collect();
        let normal: Vec<u8> = px
            .iter()
            .flat_map(|o| {
                let n = o.normal;
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-6);
                n.map(|x| to8(0.5 + 0.5 * x / len))
            })
            .collect();
        for (path, bytes) in [
            (out.join(&name), rgb),
            (out.join("normal").join(&name), normal),
        ] {
            let img =
                image::RgbImage::from_raw(w, h, bytes).ok_or_else(|| PipelineError::Preview {
                    path: path.clone(),
                    detail: format!("not {w}x{h} pixels"),
                })?;
            crate::save_png(&img, &path)?;
        }
        nef_render::write_gray_png(&out.join("depth").join(&name), w, h, &depth)?;
        done.push(RenderedView {
            name,
            seconds: t.elapsed().as_secs_f64(),
            samples_per_ray: px.iter().map(|o| f64::from(o.samples)).sum::<f64>()
                / px.len().max(1) as f64,
        });
    }
    Ok(done)
}

/// The 1st and 99th percentile of the rendered depths (a robust range for the depth PNG).
fn depth_range(px: &[nef_render::radiance::RayOutput], rays: &[RadianceRay]) -> (f32, f32) {
    let mut d: Vec<f32> = px
        .iter()
        .zip(rays)
        .filter(|(_, r)| r.t_far > r.t_near)
        .map(|(o, _)| o.depth)
        .collect();
    if d.is_empty() {
        return (0.0, 1.0);
    }
    d.sort_by(f32::total_cmp);
    (d[d.len() / 100], d[d.len() * 99 / 100])
}

/// Loads a radiance checkpoint written by [`radiance_train`].
pub fn load_radiance_field(path: &Path) -> Result<(RadianceGrid, RadianceMeta), PipelineError> {
    let c = RadianceCheckpoint::<RadianceMeta>::load(path)?;
    Ok((c.grid()?, c.meta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> Option<PathBuf> {
        match std::env::var_os("NEF_DATA") {
            Some(d) => Some(PathBuf::from(d)),
            None => {
                eprintln!("NEF_DATA is not set: skipping the test on real data");
                None
            }
        }
    }

    #[test]
    fn fern_rays_stay_in_the_ndc_box() {
        let Some(d) = data() else { return };
        let scene = load_radiance_scene(&d.join("real/fern"), &RadianceOptions::default()).unwrap();
        let frame = radiance_frame(&scene).unwrap();
        let cfg = radiance_recipe(&scene, true, 0);
        for v in &scene.views {
            let rays = view_rays(&frame, v);
            let mut outside = 0;
            for r in &rays {
                for t in [0.0f32, 0.5, 0.99] {
                    let p: [f32; 3] = std::array::from_fn(|a| r.origin[a] + t * r.dir[a]);
                    if (0..3).any(|a| p[a] < cfg.grid.min[a] || p[a] > cfg.grid.max[a]) {
                        outside += 1;
                    }
                }
            }
            let r = rays[rays.len() / 2 + v.intrinsics.width as usize / 2];
            assert!(
                outside == 0,
                "{}: {outside} points outside; centre ray {r:?}",
                v.name
            );
        }
    }
}
