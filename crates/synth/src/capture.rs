//! A generated scene rewritten as a photo capture: opaque photographs over a random
//! background, a COLMAP model in a world frame of its own, ground truth in that frame.

use std::path::Path;

use image::{ImageBuffer, Rgb};
use nef_data::colmap::{CameraModel, ColmapCamera, ColmapImage, ColmapModel, Distortion};
use nef_geometry::Similarity;
use rayon::prelude::*;

use crate::generate::{image_err, make_temp_dir, mkdir, swap_into_place};
use crate::radiance::SplitMix64;
use crate::{GeneratedScene, SynthError, SynthObject};

/// The camera files of a capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CaptureLayout {
    /// A COLMAP model in `sparse/0/` as text.
    ColmapText,
    /// A COLMAP model in `sparse/0/` as binary.
    ColmapBinary,
    /// `cameras/NNN.projmatrix` (no distortion).
    ProjMatrix,
    /// instant-ngp / nerfstudio `transforms.json` (shared intrinsics, OPENCV distortion).
    Transforms,
    /// NeuS / IDR: `cameras.npz` (`world_mat_i`, `scale_mat_i`), `image/NNNNNN.png` and the
    /// object masks `mask/NNN.png` (no distortion).
    Neus,
}

/// How to write a capture.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureOptions {
    /// The camera files.
    pub layout: CaptureLayout,
    /// Lens distortion the photographs are taken through (an OPENCV camera), or none (a
    /// PINHOLE camera). COLMAP and `transforms.json` only.
    pub distortion: Option<Distortion>,
    /// The scene's world frame to the capture's: the model's poses and `gt/curves.json`
    /// are in the capture's frame.
    pub to_capture: Similarity,
    /// Standard deviation of the per-pixel noise, in colour units.
    pub noise: f32,
    /// Seeds the backgrounds and the noise.
    pub seed: u64,
}

impl Default for CaptureOptions {
    /// Text model, no distortion, the world scaled by 2.5 and moved, noise 0.01.
    fn default() -> Self {
        Self {
            layout: CaptureLayout::ColmapText,
            distortion: None,
            to_capture: Similarity {
                scale: 2.5,
                offset: nalgebra::Vector3::new(3.0, -1.0, 0.5),
            },
            noise: 0.01,
            seed: 0,
        }
    }
}

/// Writes the training views of `scene` as a photo capture into `out` (atomically):
/// `images/NNN.png` (each render over a smooth random background of two colours, plus
/// Gaussian noise, through the lens when there is distortion), the cameras (`sparse/0/`
/// with one camera and `points3D` empty, or `cameras/NNN.projmatrix`) and `gt/curves.json`
/// (the exact curves in the capture's frame).
pub fn write_capture(
    scene: &GeneratedScene,
    out: &Path,
    opts: &CaptureOptions,
) -> Result<(), SynthError> {
    let tmp = make_temp_dir(out)?;
    let r = write_into(scene, &tmp, opts).and_then(|()| swap_into_place(&tmp, out));
    if r.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    r
}

fn write_into(scene: &GeneratedScene, dir: &Path, opts: &CaptureOptions) -> Result<(), SynthError> {
    let neus = opts.layout == CaptureLayout::Neus;
    let images = dir.join(if neus { "image" } else { "images" });
    mkdir(&images)?;
    if neus {
        mkdir(&dir.join("mask"))?;
    }
    mkdir(&dir.join("gt"))?;
    if matches!(opts.layout, CaptureLayout::ProjMatrix | CaptureLayout::Neus)
        && opts.distortion.is_some()
    {
        return Err(SynthError::BadOptions {
            detail: "projection matrices (and NeuS's world_mat) carry no lens distortion".into(),
        });
    }
    let Some(first) = scene.train_cameras.first() else {
        return Err(SynthError::BadOptions {
            detail: "the scene has no training views".into(),
        });
    };
    let k = first.intrinsics;
    let d = opts.distortion.unwrap_or_default();
    scene.train_cameras.par_iter().enumerate().try_for_each(
        |(i, _)| -> Result<(), SynthError> {
            let src = scene.dir.join("train_img").join(format!("{i}_colors.png"));
            let img = nef_data::load_rgb(&src).map_err(|e| image_err(&src, e))?;
            let mut rng = SplitMix64(opts.seed.wrapping_mul(1_000_003).wrapping_add(i as u64));
            let (c0, c1): ([f64; 3], [f64; 3]) = (
                std::array::from_fn(|_| rng.uniform(0.15, 0.85)),
                std::array::from_fn(|_| rng.uniform(0.15, 0.85)),
            );
            let angle = rng.uniform(0.0, std::f64::consts::TAU);
            let (w, h) = (img.width, img.height);
            let mut bytes = vec![0u8; (w * h * 3) as usize];
            let mut mask = vec![0u8; if neus { (w * h) as usize } else { 0 }];
            for (p, px) in bytes.chunks_exact_mut(3).enumerate() {
                let (u, v) = ((p as u32 % w) as f64 + 0.5, (p as u32 / w) as f64 + 0.5);
                // Where the pinhole render saw what this (distorted) pixel sees.
                let (x, y) = ((u - k.cx) / k.fx, (v - k.cy) / k.fy);
                let (ux, uy) = d.undistort(x, y).unwrap_or((x, y));
                let (su, sv) = (ux * k.fx + k.cx, uy * k.fy + k.cy);
                let s = img.sample_bilinear(su, sv);
                if let Some(m) = mask.get_mut(p) {
                    *m = (s[3].clamp(0.0, 1.0) * 255.0).round() as u8;
                }
                let t = 0.5
                    + 0.5
                        * ((su / f64::from(w) - 0.5) * angle.cos()
                            + (sv / f64::from(h) - 0.5) * angle.sin());
                for (c, o) in px.iter_mut().enumerate() {
                    let bg = c0[c] + (c1[c] - c0[c]) * t.clamp(0.0, 1.0);
                    let a = f64::from(s[3]);
                    let n = f64::from(opts.noise) * gauss(&mut rng);
                    let val = a * f64::from(s[c]) + (1.0 - a) * bg + n;
                    *o = (val.clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
            let p = images.join(if neus {
                format!("{i:06}.png")
            } else {
                format!("{i:03}.png")
            });
            ImageBuffer::<Rgb<u8>, _>::from_raw(w, h, bytes)
                .ok_or_else(|| image_err(&p, "buffer size mismatch"))?
                .save(&p)
                .map_err(|e| image_err(&p, e))?;
            if neus {
                let p = dir.join("mask").join(format!("{i:03}.png"));
                image::GrayImage::from_raw(w, h, mask)
                    .ok_or_else(|| image_err(&p, "buffer size mismatch"))?
                    .save(&p)
                    .map_err(|e| image_err(&p, e))?;
            }
            Ok(())
        },
    )?;
    if opts.layout == CaptureLayout::ProjMatrix {
        let cams = dir.join("cameras");
        mkdir(&cams)?;
        for (i, cam) in scene.train_cameras.iter().enumerate() {
            let pose = opts.to_capture.apply_pose(&cam.pose)?;
            let text = nef_data::projmatrix_text(&nef_geometry::Camera::new(cam.intrinsics, pose));
            let p = cams.join(format!("{i:03}.projmatrix"));
            nef_io::write_atomic(&p, |w| w.write_all(text.as_bytes()))?;
        }
    } else if opts.layout == CaptureLayout::Transforms {
        write_transforms(scene, dir, opts)?;
    } else if neus {
        write_neus(scene, dir, opts)?;
    } else {
        write_model(scene, dir, opts)?;
    }
    let s = opts.to_capture;
    scene
        .object
        .curves
        .map_points(|p| s.apply(p))
        .write_json(dir.join("gt").join("curves.json"))?;
    Ok(())
}

/// The `transforms.json` of the capture.
fn write_transforms(
    scene: &GeneratedScene,
    dir: &Path,
    opts: &CaptureOptions,
) -> Result<(), SynthError> {
    use nef_data::{CaptureTransforms, CaptureTransformsFrame, TransformsIntrinsics};
    let k = scene.train_cameras[0].intrinsics;
    let d = opts.distortion.unwrap_or_default();
    let mut frames = Vec::new();
    for (i, cam) in scene.train_cameras.iter().enumerate() {
        let pose = opts.to_capture.apply_pose(&cam.pose)?;
        frames.push(CaptureTransformsFrame::from_pose(
            format!("images/{i:03}.png"),
            &pose,
        ));
    }
    let t = CaptureTransforms {
        camera_model: Some("OPENCV".into()),
        intrinsics: TransformsIntrinsics {
            fl_x: Some(k.fx),
            fl_y: Some(k.fy),
            cx: Some(k.cx),
            cy: Some(k.cy),
            w: Some(f64::from(k.width)),
            h: Some(f64::from(k.height)),
            camera_angle_x: None,
            k1: Some(d.k1),
            k2: Some(d.k2),
            p1: Some(d.p1),
            p2: Some(d.p2),
        },
        frames,
    };
    let p = dir.join("transforms.json");
    let text = serde_json::to_string_pretty(&t).map_err(|e| SynthError::Parse {
        path: p.clone(),
        detail: e.to_string(),
    })?;
    nef_io::write_atomic(&p, |w| w.write_all(text.as_bytes()))?;
    Ok(())
}

/// The capture-frame sphere that NeuS's `scale_mat` maps the unit sphere onto: about the box
/// of the object's mesh (not its curves, which can leave a part out, as a cone's apex), with
/// a radius of 1.1 times half the box's diagonal.
fn unit_sphere(
    object: &SynthObject,
    to_capture: &Similarity,
) -> Result<(nalgebra::Point3<f64>, f64), SynthError> {
    let (lo, hi) = object.mesh.bounds().ok_or_else(|| SynthError::BadOptions {
        detail: "the object has no mesh to centre the unit sphere on".into(),
    })?;
    let centre = to_capture.apply(&nalgebra::center(&lo, &hi));
    Ok((centre, 0.55 * (hi - lo).norm() * to_capture.scale))
}

/// The `cameras.npz` of a NeuS capture: `world_mat_i` in the capture's frame, and
/// `scale_mat_i` the unit sphere onto a sphere about the object (its mesh's box, half its
/// diagonal and 10 % more), as NeuS's preprocessing normalises.
fn write_neus(scene: &GeneratedScene, dir: &Path, opts: &CaptureOptions) -> Result<(), SynthError> {
    use crate::radiance::{rows4, scale_mat, world_mat, write_bytes};
    let s = opts.to_capture;
    let (centre, radius) = unit_sphere(&scene.object, &s)?;
    let scale = rows4(&scale_mat(&centre, radius));
    let arrays = scale.and_then(|scale| {
        let mut out = Vec::new();
        for (i, cam) in scene.train_cameras.iter().enumerate() {
            let pose = s
                .apply_pose(&cam.pose)
                .map_err(|e| nef_data::DataError::Invalid {
                    path: dir.join("cameras.npz"),
                    detail: e.to_string(),
                })?;
            let w = world_mat(&nef_geometry::Camera::new(cam.intrinsics, pose));
            out.push((format!("world_mat_{i}"), rows4(&w)?));
            out.push((format!("scale_mat_{i}"), scale.clone()));
        }
        Ok(out)
    });
    let bytes = arrays.and_then(|arrays| {
        let named: Vec<(&str, &nef_data::radiance::NpyArray)> =
            arrays.iter().map(|(n, a)| (n.as_str(), a)).collect();
        nef_data::radiance::npz_bytes(&named)
    });
    write_bytes(&dir.join("cameras.npz"), bytes)
}

/// The COLMAP model of the capture.
fn write_model(
    scene: &GeneratedScene,
    dir: &Path,
    opts: &CaptureOptions,
) -> Result<(), SynthError> {
    let model_dir = dir.join("sparse").join("0");
    mkdir(&model_dir)?;
    let k = scene.train_cameras[0].intrinsics;
    let (model, params) = match opts.distortion {
        None => (CameraModel::Pinhole, vec![k.fx, k.fy, k.cx, k.cy]),
        Some(d) => (
            CameraModel::OpenCv,
            vec![k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2],
        ),
    };
    let mut colmap = ColmapModel {
        cameras: vec![ColmapCamera {
            id: 1,
            model,
            width: k.width,
            height: k.height,
            params,
        }],
        images: Vec::new(),
        points: Vec::new(),
    };
    for (i, cam) in scene.train_cameras.iter().enumerate() {
        let pose = opts.to_capture.apply_pose(&cam.pose)?;
        colmap.images.push(ColmapImage::from_pose(
            i as u32 + 1,
            1,
            format!("{i:03}.png"),
            &pose,
        ));
    }
    let written = if opts.layout == CaptureLayout::ColmapBinary {
        colmap.write_binary(&model_dir)
    } else {
        colmap.write_text(&model_dir)
    };
    written.map_err(|e| SynthError::Parse {
        path: model_dir.clone(),
        detail: e.to_string(),
    })
}

/// A standard normal draw (sum of 12 uniforms less 6).
fn gauss(rng: &mut SplitMix64) -> f64 {
    (0..12).map(|_| rng.uniform(0.0, 1.0)).sum::<f64>() - 6.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{RenderOptions, builtin_objects, generate};
    use nef_data::{EdgeOrigin, Layout, LoadOptions, RoiSource, load_scene};

    fn box_scene(dir: &Path) -> GeneratedScene {
        let spec = builtin_objects()
            .into_iter()
            .find(|o| o.name == "box")
            .unwrap();
        generate(&spec, &RenderOptions::small(64, 10), &dir.join("box")).unwrap()
    }

    /// The unit sphere of a NeuS capture holds the whole object: the cone's apex, which its
    /// only curve (the base circle) leaves out, too.
    #[test]
    fn the_neus_unit_sphere_holds_the_whole_mesh() {
        let spec = builtin_objects()
            .into_iter()
            .find(|o| o.name == "cone")
            .unwrap();
        let object = crate::build(&spec).unwrap();
        let to_capture = CaptureOptions::default().to_capture;
        let (centre, radius) = unit_sphere(&object, &to_capture).unwrap();
        for p in &object.mesh.vertices {
            let q = to_capture.apply(p);
            assert!(
                (q - centre).norm() < radius,
                "{q} outside {centre} r {radius}"
            );
        }
        // The curves' box would have cut off the apex.
        let highest = object
            .mesh
            .vertices
            .iter()
            .map(|p| to_capture.apply(p))
            .max_by(|a, b| a.z.total_cmp(&b.z))
            .unwrap();
        let curves_top = object
            .curves
            .curves
            .iter()
            .flat_map(|c| c.sample_uniform_t(32))
            .map(|p| to_capture.apply(&p).z)
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            highest.z > curves_top + 0.1 * radius,
            "{highest} {curves_top}"
        );
        let empty = SynthObject {
            mesh: crate::Mesh::default(),
            ..object
        };
        assert!(unit_sphere(&empty, &to_capture).is_err());
    }

    #[test]
    fn a_capture_loads_with_the_renderers_rays_in_every_layout_and_with_a_lens() {
        let d = tempfile::tempdir().unwrap();
        let scene = box_scene(d.path());
        let lens = Distortion {
            k1: -0.08,
            k2: 0.01,
            p1: 5e-4,
            p2: -5e-4,
        };
        let mut colours = Vec::new();
        for (layout, distortion) in [
            (CaptureLayout::ColmapText, None),
            (CaptureLayout::ColmapBinary, Some(lens)),
            (CaptureLayout::ProjMatrix, None),
            (CaptureLayout::Transforms, Some(lens)),
            (CaptureLayout::Neus, None),
        ] {
            let binary = format!("{layout:?}");
            let opts = CaptureOptions {
                layout,
                distortion,
                noise: 0.0,
                ..CaptureOptions::default()
            };
            let out = d.path().join(format!("capture-{binary}"));
            write_capture(&scene, &out, &opts).unwrap();
            let loaded = load_scene(
                &out,
                &LoadOptions {
                    load_rgb: true,
                    load_alpha: true,
                    edges: nef_data::EdgeMaps::Auto(nef_data::EdgeDetector::default()),
                    ..LoadOptions::default()
                },
            )
            .unwrap();
            let want_layout = match layout {
                CaptureLayout::ProjMatrix => Layout::ProjMatrix,
                CaptureLayout::Transforms => Layout::Transforms,
                CaptureLayout::Neus => Layout::Neus,
                _ => Layout::Colmap,
            };
            assert_eq!(loaded.layout, want_layout);
            assert_eq!(loaded.edge_origin, EdgeOrigin::DetectedPhoto);
            let why = if layout == CaptureLayout::Neus {
                "object masks"
            } else {
                "opaque photographs"
            };
            assert!(
                loaded.edge_reason.contains(why),
                "{binary}: {}",
                loaded.edge_reason
            );
            // Each view's colour image reads again, at full size, as the loader read it
            // (undistorted, masked): the previews draw on it.
            for v in &loaded.views {
                let full = v.colour.as_ref().unwrap().load().unwrap();
                let rgb = v.rgb.as_ref().unwrap();
                let again = if (full.width, full.height) == (rgb.width, rgb.height) {
                    full
                } else {
                    full.resized(rgb.width, rgb.height)
                };
                assert_eq!(&again, rgb, "{binary}");
            }
            // NeuS's masks are the views' alpha; the other photographs are opaque.
            let neus = layout == CaptureLayout::Neus;
            for v in &loaded.views {
                let a = v
                    .alpha
                    .as_ref()
                    .map(|a| a.data.iter().sum::<f32>() / a.data.len() as f32);
                assert_eq!(a.is_some(), neus, "{binary}");
                assert!(
                    a.is_none_or(|a| a > 0.01 && a < 0.9),
                    "{binary}: coverage {a:?}"
                );
            }
            assert_eq!(loaded.views.len(), 10);
            let capture = loaded.capture.unwrap();
            // NeuS declares the object's sphere; the edge hull lies inside it.
            let source = if neus {
                RoiSource::EdgeHullInBound
            } else {
                RoiSource::EdgeHull
            };
            assert_eq!(capture.roi_source, source, "{binary}");
            // Every pixel's ray is the renderer's, carried into the training frame.
            for (view, cam) in loaded.views.iter().zip(&scene.train_cameras) {
                let pose = capture
                    .to_train
                    .apply_pose(&opts.to_capture.apply_pose(&cam.pose).unwrap())
                    .unwrap();
                let want = nef_geometry::Camera::new(cam.intrinsics, pose);
                for (i, j) in [(0, 0), (63, 0), (17, 40), (63, 63)] {
                    let (a, b) = (view.camera.ray(i, j), want.ray(i, j));
                    assert!((a.origin - b.origin).norm() < 1e-9, "{binary} ({i}, {j})");
                    assert!((a.dir - b.dir).norm() < 1e-9, "{binary} ({i}, {j})");
                }
            }
            // The region of interest holds the object's curves (in the capture's frame).
            let grow = 0.05 * (capture.roi.max - capture.roi.min).max();
            for c in &scene.object.curves.curves {
                for p in c.sample_uniform_t(16) {
                    let q = opts.to_capture.apply(&p);
                    assert!(
                        (0..3).all(|a| q[a] > capture.roi.min[a] - grow
                            && q[a] < capture.roi.max[a] + grow),
                        "{q:?} outside {:?}",
                        capture.roi
                    );
                }
            }
            colours.push(loaded.views[3].rgb.clone().unwrap());
        }
        // Undistorted, the photograph through the lens is the pinhole one again (inside
        // a margin, where the lens saw beyond the pinhole frame).
        assert_eq!(
            colours[0], colours[2],
            "the same photographs in both layouts"
        );
        let (a, b) = (&colours[0], &colours[1]);
        let mut diff = 0.0;
        let mut n = 0.0;
        for j in 8..56u32 {
            for i in 8..56u32 {
                let (p, q) = (a.get(i, j), b.get(i, j));
                diff += (0..3).map(|c| f64::from((p[c] - q[c]).abs())).sum::<f64>() / 3.0;
                n += 1.0;
            }
        }
        assert!(diff / n < 0.02, "mean difference {}", diff / n);
    }
}
