//! Edge maps from geometry: a radiance field trained on a capture's photographs, its depth
//! and normals rendered at every view, and their discontinuities taken as the edges. Texture
//! is not an edge there; a crease is, even between faces of the same colour.

use std::time::Instant;

use nef_data::{EdgeMap, Scene};
use nef_field::RadianceGrid;
use nef_geometry::Camera;
use nef_render::radiance::{
    RadianceRay, RadianceTrainConfig, RayOutput, TrainImage, render_rays, render_settings,
    train_radiance,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::PipelineError;

/// How geometric edge maps are made and used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeometryEdges {
    /// Radiance grid vertices along the scene box's longest side.
    pub resolution: usize,
    /// Training steps.
    pub steps: usize,
    /// 2x2 patches per step.
    pub patches: usize,
    /// Vertices a side of each view's learnt background.
    pub background_side: u32,
    /// A crease: neighbouring normals (two pixels apart) differ by more than this, degrees.
    pub crease_degrees: f32,
    /// An occlusion edge: neighbouring surface depths differ by more than this fraction.
    pub depth_jump: f32,
    /// Pixels count as surface where the field's opacity is above this.
    pub min_opacity: f32,
    /// Views without an object mask get the field's opacity as theirs, so that the
    /// view-consistency test and the silhouette filter can run on photographs.
    pub masks: bool,
    /// Keep the photograph edges too (the larger value of the two maps); `false`: the
    /// geometric maps alone.
    pub merge: bool,
    /// Seed of the training.
    pub seed: u64,
    /// Weight of the binary entropy of each ray's opacity in training (against haze; see
    /// `RadianceTrainConfig::opacity_entropy`).
    #[serde(default)]
    pub opacity_entropy: f32,
    /// ... from this fraction of the steps on.
    #[serde(default)]
    pub opacity_entropy_from: f32,
}

impl Default for GeometryEdges {
    fn default() -> Self {
        Self {
            resolution: 129,
            steps: 2000,
            patches: 1024,
            background_side: 4,
            crease_degrees: 25.0,
            depth_jump: 0.03,
            min_opacity: 0.5,
            masks: true,
            merge: true,
            seed: 0,
            opacity_entropy: 0.01,
            opacity_entropy_from: 0.5,
        }
    }
}

/// What [`apply_geometry_edges`] did (in `report.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeometryEdgesReport {
    /// The settings.
    pub settings: GeometryEdges,
    /// Seconds training the radiance field.
    pub train_seconds: f64,
    /// Seconds rendering depth and normals and finding their edges.
    pub render_seconds: f64,
    /// PSNR of the last training steps' rays (dB).
    pub train_psnr: f32,
    /// Fraction of the views' pixels on the field's surface.
    pub surface_fraction: f64,
    /// Fraction of the views' pixels that are geometric edges.
    pub edge_fraction: f64,
    /// Views that got the field's opacity as their object mask.
    #[serde(default)]
    pub masked_views: usize,
}

/// The radiance recipe of a scene box: a cube grid of `resolution` vertices along its
/// longest side, coarse to fine, a learnt background behind every view.
pub fn geometry_recipe(scene: &Scene, g: &GeometryEdges) -> RadianceTrainConfig {
    let (lo, hi) = (scene.bounds.min, scene.bounds.max);
    let ext = scene.bounds.extent();
    let longest = ext.x.max(ext.y).max(ext.z).max(1e-9);
    let r = g.resolution.max(9);
    let resolution =
        [0, 1, 2].map(|a| (((r - 1) as f64 * ext[a] / longest).ceil() as usize).max(8) + 1);
    RadianceTrainConfig {
        steps: g.steps.max(1),
        patches: g.patches.max(1),
        view_background: Some(g.background_side.max(2)),
        opacity_entropy: g.opacity_entropy,
        opacity_entropy_from: g.opacity_entropy_from,
        ..crate::radiance::grid_recipe(
            resolution,
            [lo.x as f32, lo.y as f32, lo.z as f32],
            [hi.x as f32, hi.y as f32, hi.z as f32],
            g.seed,
        )
    }
}

/// One ray per pixel of `cam`, cut to the scene box (an empty interval where it misses).
fn box_rays(scene: &Scene, cam: &Camera) -> Vec<RadianceRay> {
    let k = cam.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    (0..w * h)
        .into_par_iter()
        .map(|p| {
            let r = cam.ray_at((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
            let (t0, t1) = scene.bounds.intersect(&r).unwrap_or((0.0, 0.0));
            RadianceRay::segment(r.origin.coords.into(), r.dir.into(), t0, t1)
        })
        .collect()
}

/// Trains a radiance field on the views' colour images, renders its depth and normals at
/// every view, and replaces the views' edge maps by their discontinuities (or adds them, with
/// `merge`). Views without a colour image keep their maps. Returns also, for each view in
/// `previews`, its rendered normals (`(n + 1) / 2`, black off the surface) beside its
/// opacity, and the trained field (in the scene's frame).
pub fn apply_geometry_edges(
    scene: &mut Scene,
    g: &GeometryEdges,
    previews: &[usize],
    progress: &mut dyn FnMut(f64, String),
) -> Result<(GeometryEdgesReport, Vec<image::RgbImage>, RadianceGrid), PipelineError> {
    let t0 = Instant::now();
    let used: Vec<usize> = (0..scene.views.len())
        .filter(|&i| scene.views[i].rgb.is_some())
        .collect();
    if used.is_empty() {
        return Err(PipelineError::BadScene {
            path: scene.root.clone(),
            detail: "geometric edge maps need the views' colour images".into(),
        });
    }
    // Whole views: the pixels whose rays miss the box pin each view's background, so that
    // it cannot take over the object.
    let images: Vec<TrainImage> = used
        .iter()
        .map(|&i| {
            let v = &scene.views[i];
            let rgb = v.rgb.as_ref().expect("filtered on rgb");
            let rays = box_rays(scene, &v.camera);
            TrainImage {
                width: rgb.width,
                height: rgb.height,
                rgb: rgb.data.iter().map(|c| [c[0], c[1], c[2]]).collect(),
                smooth: vec![1.0; rays.len()],
                observed: true,
                rays,
            }
        })
        .collect();
    let tc = geometry_recipe(scene, g);
    let (grid, train) = train_radiance(&images, &tc, &mut |p| {
        progress(
            0.9 * p.fraction,
            format!(
                "radiance step {} psnr {:.1}",
                p.step,
                -10.0 * p.loss.max(1e-12).log10()
            ),
        );
    })?;
    // The rays again for the renders; the colours are not needed any more.
    let rays: Vec<Vec<RadianceRay>> = images.into_iter().map(|im| im.rays).collect();
    let train_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let march = render_settings(&tc);
    let (mut surface, mut edges, mut pixels) = (0usize, 0usize, 0usize);
    let mut images = Vec::new();
    let mut masked = 0;
    for (n, (&i, rays)) in used.iter().zip(&rays).enumerate() {
        let out = render_rays(&grid, rays, &march, None, false);
        let v = &mut scene.views[i];
        let (w, h) = (v.camera.intrinsics.width, v.camera.intrinsics.height);
        let geo = geometric_edges(&out, rays, w, h, g);
        if previews.contains(&i) {
            images.push(normal_preview(&out, rays, &geo, w, h, g));
        }
        // Photographs without masks: the field's opacity is the object's mask (for the
        // view-consistency test and the silhouette filter).
        if g.masks && v.alpha.is_none() {
            v.alpha = Some(EdgeMap {
                width: w,
                height: h,
                data: out.iter().map(|o| o.opacity.clamp(0.0, 1.0)).collect(),
            });
            masked += 1;
        }
        surface += out.iter().filter(|o| o.opacity > g.min_opacity).count();
        edges += geo.iter().filter(|&&e| e > 0.0).count();
        pixels += geo.len();
        if v.edge.width == w && v.edge.height == h {
            let data = if g.merge {
                v.edge
                    .data
                    .iter()
                    .zip(&geo)
                    .map(|(a, b)| a.max(*b))
                    .collect()
            } else {
                geo
            };
            v.edge = EdgeMap {
                width: w,
                height: h,
                data,
            };
        }
        progress(
            0.9 + 0.1 * (n + 1) as f64 / used.len() as f64,
            format!("depth and normal edges of view {}", n + 1),
        );
    }
    let report = GeometryEdgesReport {
        settings: *g,
        train_seconds,
        render_seconds: t1.elapsed().as_secs_f64(),
        train_psnr: train.losses.last().map_or(0.0, |l| l.psnr),
        surface_fraction: surface as f64 / pixels.max(1) as f64,
        edge_fraction: edges as f64 / pixels.max(1) as f64,
        masked_views: masked,
    };
    Ok((report, images, grid))
}

/// A view's rendered normals (black off the surface) and, to their right, its opacity and
/// its geometric edges.
fn normal_preview(
    out: &[RayOutput],
    rays: &[RadianceRay],
    edges: &[f32],
    w: u32,
    h: u32,
    g: &GeometryEdges,
) -> image::RgbImage {
    let surf = surface_of(out, rays, w, h, g.min_opacity, g.depth_jump);
    let mut img = image::RgbImage::new(3 * w, h);
    for (p, o) in out.iter().enumerate() {
        let (x, y) = (p as u32 % w, p as u32 / w);
        let n = match surf[p] {
            Some((_, n)) if n != [0.0; 3] => n.map(|c| ((c + 1.0) * 127.5) as u8),
            _ => [0; 3],
        };
        img.put_pixel(x, y, image::Rgb(n));
        let a = (o.opacity.clamp(0.0, 1.0) * 255.0) as u8;
        img.put_pixel(w + x, y, image::Rgb([a; 3]));
        let e = (edges[p].clamp(0.0, 1.0) * 255.0) as u8;
        img.put_pixel(2 * w + x, y, image::Rgb([e; 3]));
    }
    img
}

/// The surface points of a rendered view (where its opacity is above `min_opacity`), at
/// each ray's [`RayOutput::surface_depth`], and their normals from the neighbouring surface
/// points: central differences, or the one-sided difference to the nearer neighbour in depth
/// where the other is across a depth jump of more than `depth_jump`; zero where no
/// neighbour on the same surface is left on an axis.
pub fn surface_of(
    out: &[RayOutput],
    rays: &[RadianceRay],
    width: u32,
    height: u32,
    min_opacity: f32,
    depth_jump: f32,
) -> Vec<Option<(f32, [f32; 3])>> {
    let (w, h) = (width as usize, height as usize);
    let points: Vec<Option<[f32; 3]>> = out
        .iter()
        .zip(rays)
        .map(|(o, r)| {
            (o.opacity > min_opacity)
                .then(|| std::array::from_fn(|a| r.origin[a] + o.surface_depth * r.dir[a]))
        })
        .collect();
    let z = |p: usize| out[p].surface_depth;
    (0..w * h)
        .into_par_iter()
        .map(|p| {
            let c = points[p]?;
            let (x, y) = (p % w, p / w);
            // The tangent along one axis from the neighbours before and after.
            let tangent = |before: Option<usize>, after: Option<usize>| -> Option<[f32; 3]> {
                let near = |q: Option<usize>| {
                    let q = q?;
                    let pt = points[q]?;
                    ((z(q) - z(p)).abs() / z(p).max(1e-6) <= depth_jump).then_some(pt)
                };
                match (near(before), near(after)) {
                    (Some(b), Some(a)) => Some(std::array::from_fn(|k| a[k] - b[k])),
                    (Some(b), None) => Some(std::array::from_fn(|k| c[k] - b[k])),
                    (None, Some(a)) => Some(std::array::from_fn(|k| a[k] - c[k])),
                    (None, None) => None,
                }
            };
            let dx = tangent(
                x.checked_sub(1).map(|_| p - 1),
                (x + 1 < w).then_some(p + 1),
            );
            let dy = tangent(
                y.checked_sub(1).map(|_| p - w),
                (y + 1 < h).then_some(p + w),
            );
            let n = match (dx, dy) {
                (Some(dx), Some(dy)) => {
                    let c = [
                        dx[1] * dy[2] - dx[2] * dy[1],
                        dx[2] * dy[0] - dx[0] * dy[2],
                        dx[0] * dy[1] - dx[1] * dy[0],
                    ];
                    let len = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
                    if len > 1e-12 {
                        c.map(|v| v / len)
                    } else {
                        [0.0; 3]
                    }
                }
                _ => [0.0; 3],
            };
            Some((z(p), n))
        })
        .collect()
}

/// The depth and normal discontinuities of a rendered view: 1 on edge pixels, 0 elsewhere.
///
/// Each pixel's response is the larger of its two axes' differences between the surface
/// points on either side ([`surface_of`]): the angle between their normals over
/// `crease_degrees`, the relative jump of their depths over `depth_jump`, and 1 where one
/// side is surface and the other's opacity is below 0.1 (the outline; haze that fades out
/// over several pixels has none). A pixel is an edge where its response
/// is at least 1 and not smaller than its two neighbours' along the axis of its response
/// (thin lines).
pub fn geometric_edges(
    out: &[RayOutput],
    rays: &[RadianceRay],
    width: u32,
    height: u32,
    g: &GeometryEdges,
) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let surf = surface_of(out, rays, width, height, g.min_opacity, g.depth_jump);
    let cos_crease = g.crease_degrees.to_radians().cos();
    let pair = |a: usize, b: usize| -> f32 {
        match (surf[a], surf[b]) {
            (Some((za, na)), Some((zb, nb))) => {
                let jump = (za - zb).abs() / za.min(zb).max(1e-6) / g.depth_jump.max(1e-6);
                let dot = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2];
                // 1 at the crease angle, growing with it.
                let crease = if na == [0.0; 3] || nb == [0.0; 3] {
                    0.0
                } else {
                    (1.0 - dot) / (1.0 - cos_crease).max(1e-6)
                };
                jump.max(crease)
            }
            (None, None) => 0.0,
            // An outline only where the field ends sharply (haze fades over many pixels).
            _ if out[a].opacity.min(out[b].opacity) < 0.1 => 1.0,
            _ => 0.0,
        }
    };
    // Response and axis (0: along x, 1: along y).
    let resp: Vec<(f32, u8)> = (0..w * h)
        .into_par_iter()
        .map(|p| {
            let (x, y) = (p % w, p / w);
            let rx = if x > 0 && x + 1 < w {
                pair(p - 1, p + 1)
            } else {
                0.0
            };
            let ry = if y > 0 && y + 1 < h {
                pair(p - w, p + w)
            } else {
                0.0
            };
            if rx >= ry { (rx, 0) } else { (ry, 1) }
        })
        .collect();
    (0..w * h)
        .into_par_iter()
        .map(|p| {
            let (r, axis) = resp[p];
            if r < 1.0 {
                return 0.0;
            }
            let (x, y) = (p % w, p / w);
            let (a, b) = if axis == 0 {
                (
                    x.checked_sub(1).map(|x| y * w + x),
                    (x + 1 < w).then(|| p + 1),
                )
            } else {
                (
                    y.checked_sub(1).map(|y| y * w + x),
                    (y + 1 < h).then(|| p + w),
                )
            };
            // Ties go to the first of two equal neighbours, so a plateau stays one pixel wide.
            let keep = a.is_none_or(|a| r > resp[a].0) && b.is_none_or(|b| r >= resp[b].0);
            if keep { 1.0 } else { 0.0 }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An orthographic view along +z, 0.01 units a pixel: `depth(x, y)` where the surface is
    /// (`None`: nothing there).
    fn view(
        w: usize,
        h: usize,
        depth: impl Fn(usize, usize) -> Option<f32>,
    ) -> (Vec<RayOutput>, Vec<RadianceRay>) {
        let mut out = Vec::new();
        let mut rays = Vec::new();
        for y in 0..h {
            for x in 0..w {
                rays.push(RadianceRay {
                    origin: [0.01 * x as f32, 0.01 * y as f32, 0.0],
                    dir: [0.0, 0.0, 1.0],
                    t_near: 0.0,
                    t_far: 10.0,
                });
                out.push(match depth(x, y) {
                    Some(z) => RayOutput {
                        opacity: 0.95,
                        surface_depth: z,
                        ..RayOutput::default()
                    },
                    None => RayOutput {
                        surface_depth: 10.0,
                        ..RayOutput::default()
                    },
                });
            }
        }
        (out, rays)
    }

    fn edges_of(w: usize, h: usize, depth: impl Fn(usize, usize) -> Option<f32>) -> Vec<f32> {
        let (out, rays) = view(w, h, depth);
        geometric_edges(&out, &rays, w as u32, h as u32, &GeometryEdges::default())
    }

    #[test]
    fn a_crease_and_an_outline_are_thin_edges_and_flat_faces_are_not() {
        // A roof of two 45-degree planes meeting at x = 9.5 on the left 16 columns.
        let roof = |slope: f32| {
            move |x: usize, _| (x < 16).then(|| 2.0 + 0.01 * slope * (x as f32 - 9.5).abs())
        };
        let e = edges_of(20, 12, roof(1.0));
        for y in 1..11 {
            let row: Vec<usize> = (0..20).filter(|&x| e[y * 20 + x] > 0.0).collect();
            // The ridge (one pixel) and the outline at 15 | 16.
            assert_eq!(row.len(), 2, "row {y}: {row:?}");
            assert!(row[0] == 9 || row[0] == 10, "row {y}: {row:?}");
            assert!(row[1] == 15 || row[1] == 16, "row {y}: {row:?}");
        }
        // A gentle bend (10 degrees) is not a crease.
        let e = edges_of(20, 12, roof(5f32.to_radians().tan()));
        for y in 1..11 {
            let row: Vec<usize> = (0..20).filter(|&x| e[y * 20 + x] > 0.0).collect();
            assert!(row.iter().all(|&x| x >= 15), "row {y}: {row:?}");
        }
    }

    #[test]
    fn haze_that_fades_out_has_no_outline() {
        // A flat surface whose opacity fades from 0.95 to 0 over 12 pixels.
        let (mut out, rays) = view(24, 8, |_, _| Some(2.0));
        for (p, o) in out.iter_mut().enumerate() {
            let x = (p % 24) as f32;
            o.opacity = (0.95 - 0.08 * (x - 6.0).max(0.0)).max(0.0);
        }
        let e = geometric_edges(&out, &rays, 24, 8, &GeometryEdges::default());
        assert!(e.iter().all(|&v| v == 0.0), "{e:?}");
    }

    #[test]
    fn a_depth_step_is_an_edge() {
        let e = edges_of(12, 10, |_, y| Some(if y < 5 { 2.0 } else { 2.5 }));
        for x in 1..11 {
            let col: Vec<usize> = (0..10).filter(|&y| e[y * 12 + x] > 0.0).collect();
            assert!(col == [4] || col == [5], "column {x}: {col:?}");
        }
    }
}
