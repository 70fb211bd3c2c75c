//! Seed inputs and scratch folders. With the shared data folder the seeds are excerpts of its
//! real files (cut to a few kilobytes, so that a million inputs take minutes): the first
//! points of NEF's point cloud, the first curves of 00000006's features file, the first
//! frames of its cameras, crops of its renders and edge maps. Files our own writers make
//! are always added, so the corpus is never empty.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::{GrayImage, ImageFormat, Luma, Rgba, RgbaImage};
use nef_cloud::{Frame, PlyEncoding, PointCloud};
use nef_curves::{Curve, CurveEnd, CurveSet, End, Junction};
use nef_field::{CheckpointMeta, FieldSpec, HashGridConfig, NefMlpConfig, VoxelConfig};
use nef_geometry::Point3;
use serde_json::{Value, json};

use crate::Target;

/// Side of the scratch scenes' images.
const SIDE: u32 = 16;
/// Frames of the scratch scenes.
const FRAMES: usize = 3;
/// Side of the NeuS target's photographs.
const NPZ_SIDE: u32 = 48;

fn read(data: &Path, rel: &str) -> Result<Vec<u8>> {
    let p = data.join(rel);
    std::fs::read(&p).with_context(|| format!("reading the seed file {}", p.display()))
}

fn png(img: image::DynamicImage) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png)
        .context("encoding a seed PNG")?;
    Ok(out)
}

/// The first `n` lines of a text (with their line ends).
fn head_lines(text: &str, n: usize) -> String {
    text.split_inclusive('\n').take(n).collect()
}

/// The curves section of an ABC features file cut after `n` curves.
fn features_excerpt(text: &str, n: usize) -> String {
    let mut out = String::new();
    let mut items = 0;
    for line in text.split_inclusive('\n') {
        if line.starts_with("surfaces:") {
            break;
        }
        if line.starts_with("- ") {
            items += 1;
            if items > n {
                break;
            }
        }
        out.push_str(line);
    }
    out
}

/// The seed inputs of `target`.
pub fn seeds(target: Target, data: Option<&Path>) -> Result<Vec<Vec<u8>>> {
    let abc = data.map(|d| d.join("abc-nef/00000006"));
    let mut out: Vec<Vec<u8>> = Vec::new();
    match target {
        Target::Ply => {
            if let Some(d) = &abc {
                let text = String::from_utf8(read(d, "nef-reference/points_voxel256.ply")?)?;
                let end = text
                    .find("end_header\n")
                    .context("the seed PLY has no header end")?;
                let (header, body) = text.split_at(end + "end_header\n".len());
                let count = 200;
                let header: String = header
                    .lines()
                    .map(|l| {
                        if l.starts_with("element vertex") {
                            format!("element vertex {count}\n")
                        } else {
                            format!("{l}\n")
                        }
                    })
                    .collect();
                out.push(format!("{header}{}", head_lines(body, count)).into_bytes());
                let cloud = nef_cloud::read_ply_from(&out[0][..], Frame::World, "seed")?;
                let mut bin = Vec::new();
                nef_cloud::write_ply_to(
                    &mut bin,
                    &cloud,
                    Frame::World,
                    PlyEncoding::BinaryLittleEndian,
                    "seed",
                )?;
                out.push(bin);
            }
            let cloud =
                PointCloud::new(vec![Point3::new(0.1, 0.2, 0.3), Point3::new(0.9, 0.8, 0.7)])
                    .with_property("density", vec![0.5, 0.25])?;
            for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryBigEndian] {
                let mut b = Vec::new();
                nef_cloud::write_ply_to(&mut b, &cloud, Frame::World, enc, "seed")?;
                out.push(b);
            }
        }
        Target::Obj => {
            if let Some(d) = &abc {
                let text = String::from_utf8(read(
                    d,
                    "gt/00000006_d4fe04f0f5f84b52bd4f10e4_trimesh_001.obj",
                )?)?;
                let v: String = text
                    .split_inclusive('\n')
                    .filter(|l| l.starts_with("v "))
                    .take(200)
                    .collect();
                let f: String = text
                    .split_inclusive('\n')
                    .filter(|l| l.starts_with("f "))
                    .take(20)
                    .collect();
                out.push(format!("{v}{f}").into_bytes());
            }
            out.push(b"# a triangle\nv 0 0 0\nv 1 0 0\nv 0 1 0.5\nf 1 2 3\n".to_vec());
        }
        Target::CurveJson => {
            if let Some(d) = &abc {
                let set = CurveSet::read_nef_record(
                    d.join("nef-reference/curves_stage2_cubic.json"),
                    Frame::NefVoxel256,
                )?;
                out.push(set.to_json_string().into_bytes());
            }
            out.push(small_curves().to_json_string().into_bytes());
        }
        Target::NefRecord => {
            if let Some(d) = &abc {
                out.push(read(d, "nef-reference/curves_stage1_line.json")?);
                out.push(read(d, "nef-reference/curves_stage2_cubic.json")?);
            }
            out.push(
                br#"{"curves_ctl_pts": [[[1, 2, 3], [4, 5, 6]], [[0, 0, 0], [1, 1, 1], [2, 0, 0], [3, 3, 3]]]}"#
                    .to_vec(),
            );
        }
        Target::Transforms => {
            let t = transforms(data)?;
            out.push(serde_json::to_vec_pretty(&t)?);
            let mut no_k = t.clone();
            if let Some(frames) = no_k["frames"].as_array_mut() {
                for f in frames {
                    if let Some(o) = f.as_object_mut() {
                        o.remove("camera_intrinsics");
                    }
                }
            }
            out.push(serde_json::to_vec(&no_k)?);
        }
        Target::MetaData => {
            out.push(serde_json::to_vec_pretty(&meta_data(data)?)?);
        }
        Target::FeaturesYml => {
            if let Some(d) = &abc {
                let text = String::from_utf8(read(
                    d,
                    "gt/00000006_d4fe04f0f5f84b52bd4f10e4_features_001.yml",
                )?)?;
                out.push(features_excerpt(&text, 8).into_bytes());
            }
            out.push(SYNTHETIC_FEATURES.as_bytes().to_vec());
        }
        Target::StatsJson => {
            if let Some(d) = &abc {
                out.push(read(d, "gt/stats.json")?);
            }
            out.push(SYNTHETIC_STATS.as_bytes().to_vec());
        }
        Target::Checkpoint => {
            let tmp = tempfile::tempdir()?;
            let specs = [
                FieldSpec::Voxel(VoxelConfig {
                    resolution: 4,
                    ..VoxelConfig::default()
                }),
                FieldSpec::Hashgrid(HashGridConfig {
                    levels: 2,
                    log2_table: 6,
                    base_resolution: 2,
                    max_resolution: 4,
                    hidden: 4,
                    hidden_layers: 1,
                    gray_hidden: 4,
                    ..HashGridConfig::default()
                }),
                FieldSpec::Mlp(NefMlpConfig {
                    pos_freqs: 1,
                    dir_freqs: 1,
                    width: 4,
                    depth: 2,
                    skips: vec![1],
                    feature_depth: 1,
                    color_width: 4,
                }),
            ];
            for (k, spec) in specs.iter().enumerate() {
                let p = tmp.path().join(format!("{k}.nef"));
                let meta = CheckpointMeta {
                    step: 3,
                    beta: Some(0.1),
                    bounds: Some(nef_geometry::Aabb::cube(-0.1, 1.1)?),
                    scene: Some("scene".into()),
                };
                spec.build(k as u64)?.checkpoint(meta).save(&p)?;
                out.push(std::fs::read(&p)?);
            }
        }
        Target::TrainState => {
            out.push(train_state_seed()?);
        }
        Target::Png => {
            if let Some(d) = &abc {
                for rel in ["train_img/0_colors.png", "train/0_colors.png"] {
                    let img = image::load_from_memory(&read(d, rel)?)?;
                    let (w, h) = (img.width(), img.height());
                    let crop = img.crop_imm(w / 2 - 24, h / 2 - 24, 48, 48);
                    out.push(png(crop)?);
                }
            }
            let rgba = RgbaImage::from_fn(SIDE, SIDE, |i, j| {
                Rgba([
                    (i * 15) as u8,
                    (j * 15) as u8,
                    90,
                    if i < 8 { 0 } else { 255 },
                ])
            });
            out.push(png(rgba.into())?);
            let g16 = image::ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(SIDE, SIDE, |i, j| {
                Luma([(i * 4000 + j) as u16])
            });
            out.push(png(g16.into())?);
        }
        Target::ColmapText
        | Target::ColmapBinary
        | Target::ProjMatrix
        | Target::CaptureTransforms
        | Target::CamerasNpz => {}
    }
    match target {
        Target::ColmapText => {
            if let Some(d) = data {
                let text =
                    String::from_utf8(read(d, "real/abc-00000006-colmap/sparse/0/images.txt")?)?;
                out.push(head_lines(&text, 4 + 2 * FRAMES).into_bytes());
            }
            let dir = tempfile::tempdir()?;
            ring_model()?.write_text(dir.path())?;
            out.push(std::fs::read(dir.path().join("images.txt"))?);
        }
        Target::ColmapBinary => {
            let dir = tempfile::tempdir()?;
            let mut m = ring_model()?;
            m.write_binary(dir.path())?;
            out.push(std::fs::read(dir.path().join("cameras.bin"))?);
            m.cameras[0].model = nef_data::colmap::CameraModel::OpenCv;
            let f = m.cameras[0].params[0];
            m.cameras[0].params = vec![f, f, 8.0, 8.0, -0.05, 0.01, 1e-3, 0.0];
            m.write_binary(dir.path())?;
            out.push(std::fs::read(dir.path().join("cameras.bin"))?);
        }
        Target::ProjMatrix => {
            if let Some(d) = data {
                out.push(read(
                    d,
                    "real/pavilion_chair/chair-sequence/cameras/001.projmatrix",
                )?);
            }
            out.push(ring_projmatrix(1)?.into_bytes());
        }
        Target::CaptureTransforms => {
            out.push(ring_transforms(false)?.into_bytes());
            out.push(ring_transforms(true)?.into_bytes());
        }
        Target::CamerasNpz => {
            out.push(ring_npz(false)?);
            out.push(ring_npz(true)?);
        }
        _ => {}
    }
    if out.is_empty() {
        bail!("no seed input for {}", target.name());
    }
    Ok(out)
}

/// [`FRAMES`] cameras on a ring 4 units from (0.5, 0.5, 0.5), looking at it.
fn ring_poses() -> Result<Vec<nef_geometry::Pose>> {
    (0..FRAMES)
        .map(|k| {
            let a = k as f64 * 2.0;
            let eye = Point3::new(0.5 + 4.0 * a.cos(), 0.5 + 4.0 * a.sin(), 1.5);
            Ok(nef_geometry::Pose::look_at(
                &eye,
                &Point3::new(0.5, 0.5, 0.5),
                &nef_geometry::Vector3::z(),
            )?)
        })
        .collect()
}

/// Focal length of the scratch cameras at [`SIDE`] pixels.
fn ring_focal() -> f64 {
    0.5 * f64::from(SIDE) / (0.5 * 0.6911f64).tan()
}

/// A COLMAP model of the ring cameras: one PINHOLE camera, images `000.png`...
fn ring_model() -> Result<nef_data::colmap::ColmapModel> {
    use nef_data::colmap::{CameraModel, ColmapCamera, ColmapImage, ColmapModel};
    let f = ring_focal();
    let half = 0.5 * f64::from(SIDE);
    Ok(ColmapModel {
        cameras: vec![ColmapCamera {
            id: 1,
            model: CameraModel::Pinhole,
            width: SIDE,
            height: SIDE,
            params: vec![f, f, half, half],
        }],
        images: ring_poses()?
            .iter()
            .enumerate()
            .map(|(k, p)| ColmapImage::from_pose(k as u32 + 1, 1, format!("{k:03}.png"), p))
            .collect(),
        points: Vec::new(),
    })
}

/// The ring cameras as `transforms.json`: shared intrinsics, or (with `per_frame`) each
/// frame's own with an OPENCV lens.
fn ring_transforms(per_frame: bool) -> Result<String> {
    use nef_data::{CaptureTransforms, CaptureTransformsFrame, TransformsIntrinsics};
    let (f, c) = (ring_focal(), 0.5 * f64::from(SIDE));
    let k = TransformsIntrinsics {
        fl_x: Some(f),
        fl_y: Some(f),
        cx: Some(c),
        cy: Some(c),
        w: Some(f64::from(SIDE)),
        h: Some(f64::from(SIDE)),
        k1: per_frame.then_some(-0.05),
        p1: per_frame.then_some(1e-3),
        ..TransformsIntrinsics::default()
    };
    let frames = ring_poses()?
        .iter()
        .enumerate()
        .map(|(i, p)| CaptureTransformsFrame {
            intrinsics: if per_frame {
                k.clone()
            } else {
                TransformsIntrinsics::default()
            },
            ..CaptureTransformsFrame::from_pose(format!("images/{i:03}.png"), p)
        })
        .collect();
    let t = CaptureTransforms {
        camera_model: per_frame.then(|| "OPENCV".into()),
        intrinsics: if per_frame {
            TransformsIntrinsics::default()
        } else {
            k
        },
        frames,
    };
    Ok(serde_json::to_string_pretty(&t)?)
}

/// The ring cameras as a NeuS `cameras.npz`: `world_mat_i` (`K [R | t]`, OpenCV pixel
/// coordinates) and `scale_mat_i` (the unit sphere about the ring's centre), or (with
/// `arrays`) the `intrinsics` and `extrinsics` arrays with one `scale_mat`.
fn ring_npz(arrays: bool) -> Result<Vec<u8>> {
    use nef_data::radiance::{NpyArray, npz_bytes};
    use nef_geometry::{Matrix3, Matrix4};
    let scale_px = f64::from(NPZ_SIDE) / f64::from(SIDE);
    let (f, c) = (ring_focal() * scale_px, 0.5 * f64::from(NPZ_SIDE));
    let k = nef_geometry::Intrinsics::new(f, f, c, c, NPZ_SIDE, NPZ_SIDE)?.to_opencv_matrix();
    let extrinsic = |p: &nef_geometry::Pose| -> Matrix4<f64> {
        let r: Matrix3<f64> = p.rotation().transpose();
        let mut e = Matrix4::identity();
        e.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        e.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&(-(r * p.center().coords)));
        e
    };
    let mut scale = Matrix4::identity();
    scale.fixed_view_mut::<3, 1>(0, 3).fill(0.5);
    let rows = |m: &[f64], shape: Vec<usize>| NpyArray::new(shape, m.to_vec());
    let row_major4 = |m: &Matrix4<f64>| m.transpose().as_slice().to_vec();
    let poses = ring_poses()?;
    let mut named = Vec::new();
    if arrays {
        let ks: Vec<f64> = poses
            .iter()
            .flat_map(|_| k.transpose().as_slice().to_vec())
            .collect();
        let es: Vec<f64> = poses
            .iter()
            .flat_map(|p| row_major4(&extrinsic(p)))
            .collect();
        named.push(("intrinsics".to_string(), rows(&ks, vec![FRAMES, 3, 3])?));
        named.push(("extrinsics".to_string(), rows(&es, vec![FRAMES, 4, 4])?));
        named.push((
            "scale_mat".to_string(),
            rows(&row_major4(&scale), vec![4, 4])?,
        ));
    } else {
        let mut k4 = Matrix4::identity();
        k4.fixed_view_mut::<3, 3>(0, 0).copy_from(&k);
        for (i, p) in poses.iter().enumerate() {
            let w = k4 * extrinsic(p);
            named.push((format!("world_mat_{i}"), rows(&row_major4(&w), vec![4, 4])?));
            named.push((
                format!("scale_mat_{i}"),
                rows(&row_major4(&scale), vec![4, 4])?,
            ));
        }
    }
    let refs: Vec<(&str, &NpyArray)> = named.iter().map(|(n, a)| (n.as_str(), a)).collect();
    Ok(npz_bytes(&refs)?)
}

/// Ring camera `k` as `.projmatrix` text.
fn ring_projmatrix(k: usize) -> Result<String> {
    let poses = ring_poses()?;
    let pose = poses.get(k).context("no such ring camera")?;
    let (f, c) = (ring_focal(), 0.5 * f64::from(SIDE));
    let intrinsics = nef_geometry::Intrinsics::new(f, f, c, c, SIDE, SIDE)?;
    Ok(nef_data::projmatrix_text(&nef_geometry::Camera::new(
        intrinsics, *pose,
    )))
}

/// Lines, a cubic, a polyline and junctions: every part of our curve JSON.
fn small_curves() -> CurveSet {
    let p = Point3::new;
    let mut set = CurveSet::new(vec![
        Curve::line(p(0.1, 0.2, 0.3), p(0.9, 0.2, 0.3)),
        Curve::cubic([
            p(0.9, 0.2, 0.3),
            p(1.0, 0.4, 0.3),
            p(1.0, 0.6, 0.3),
            p(0.9, 0.8, 0.3),
        ]),
        Curve::Polyline {
            points: vec![p(0.1, 0.8, 0.3), p(0.1, 0.5, 0.35), p(0.1, 0.2, 0.3)],
        },
        Curve::arc(p(0.9, 0.8, 0.3), p(0.7, 0.9, 0.3), p(0.5, 0.8, 0.3)),
        Curve::circle(p(0.5, 0.5, 0.6), p(0.6, 0.6, 0.6), p(0.7, 0.5, 0.6)),
    ]);
    set.junctions.push(Junction {
        position: p(0.9, 0.2, 0.3),
        ends: vec![
            CurveEnd {
                curve: 0,
                end: End::End,
            },
            CurveEnd {
                curve: 1,
                end: End::Start,
            },
        ],
    });
    set
}

/// A features file with every curve type the evaluator knows.
const SYNTHETIC_FEATURES: &str = "curves:
- {type: Line, sharp: true, location: [0, 0, 0], direction: [1, 0, 0], vert_indices: [0, 1], vert_parameters: [0.0, 1.0]}
- {type: Circle, sharp: true, location: [0, 0, 0], radius: 1.0, x_axis: [1, 0, 0], y_axis: [0, 1, 0], vert_indices: [1, 2, 3], vert_parameters: [0.0, 1570.0, 3.14]}
- {type: Ellipse, sharp: true, focus1: [-1, 0, 0], focus2: [1, 0, 0], maj_radius: 2.0, min_radius: 1.0, x_axis: [1, 0, 0], y_axis: [0, 1, 0], vert_indices: [4, 5], vert_parameters: [0.0, 1.0]}
- {type: BSpline, sharp: true, degree: 2, rational: true, weights: [1, 2, 1], poles: [[0, 0, 0], [1, 1, 0], [2, 0, 0]], knots: [0, 0, 0, 1, 1, 1], vert_indices: [6, 7, 8], vert_parameters: [0.0, 500.0, 1.0]}
- {type: BSpline, sharp: false, degree: 1, poles: [[0, 0, 0], [1, 1, 1]], knots: [0, 0, 1, 1], vert_indices: [9, 10], vert_parameters: [0, 1]}
";

const SYNTHETIC_STATS: &str =
    r#"{"00000006": {"bbox": [-2.5, -2.5, 0, 2.5, 2.5, 1.6, 5, 5, 1.6]}}"#;

/// A NeRF-layout camera file of [`FRAMES`] frames: 00000006's first frames when the data is
/// there, else cameras on a ring.
fn transforms(data: Option<&Path>) -> Result<Value> {
    if let Some(d) = data {
        let mut t: Value =
            serde_json::from_slice(&read(d, "abc-nef/00000006/transforms_train.json")?)?;
        if let Some(frames) = t["frames"].as_array_mut() {
            frames.truncate(FRAMES);
        }
        return Ok(t);
    }
    let frames: Vec<Value> = ring_poses()?
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let pose = p.to_matrix(nef_geometry::Convention::OpenGl);
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|i| (0..4).map(|j| pose[(i, j)]).collect())
                .collect();
            json!({"file_path": format!("./train/{k}_colors"), "transform_matrix": rows})
        })
        .collect();
    Ok(json!({"camera_angle_x": 0.6911, "frames": frames}))
}

/// An EMAP camera file of the same cameras (OpenCV camera-to-world, K at [`SIDE`] pixels).
fn meta_data(data: Option<&Path>) -> Result<Value> {
    let t = transforms(data)?;
    let f = 0.5 * f64::from(SIDE) / (0.5 * 0.6911f64).tan();
    let c = 0.5 * f64::from(SIDE) - 0.5;
    let frames: Vec<Value> = t["frames"]
        .as_array()
        .map(|a| a.as_slice())
        .unwrap_or_default()
        .iter()
        .enumerate()
        .map(|(k, fr)| {
            let m: Vec<Vec<f64>> =
                serde_json::from_value(fr["transform_matrix"].clone()).unwrap_or_default();
            // OpenCV = OpenGL with the camera's y and z flipped.
            let cv: Vec<Vec<f64>> = m
                .iter()
                .map(|row| {
                    row.iter()
                        .enumerate()
                        .map(|(j, v)| if j == 1 || j == 2 { -v } else { *v })
                        .collect()
                })
                .collect();
            json!({
                "rgb_path": format!("{k:06}.png"),
                "camtoworld": cv,
                "intrinsics": [[f, 0.0, c, 0.0], [0.0, f, c, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
            })
        })
        .collect();
    Ok(json!({
        "camera_model": "OPENCV",
        "height": SIDE,
        "width": SIDE,
        "worldtogt": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "scene_box": {"aabb": [[-0.1, -0.1, -0.1], [1.1, 1.1, 1.1]], "near": 2.0, "far": 6.0},
        "frames": frames,
    }))
}

/// A training state of a few steps on a tiny scene.
fn train_state_seed() -> Result<Vec<u8>> {
    let tmp = tempfile::tempdir()?;
    let scene = nef_render::synthetic::wire_cube_scene(4, 16)?;
    let path = tmp.path().join("state");
    let mut field = FieldSpec::Voxel(VoxelConfig {
        resolution: 6,
        ..VoxelConfig::default()
    })
    .build(0)?;
    let cfg = nef_render::TrainConfig {
        steps: Some(3),
        batch_rays: 64,
        chunks: 1,
        upsample: Vec::new(),
        sampler: nef_render::SamplerConfig::Occupancy {
            resolution: 8,
            dilate_px: 1,
            min_view_fraction: 0.3,
            step: 0.05,
            max_samples: 32,
            prune_every: 2,
            prune_threshold: 0.01,
            coarse_steps: false,
        },
        state_path: Some(path.clone()),
        ..nef_render::TrainConfig::voxel()
    };
    nef_render::train(&scene, &mut field, &cfg, |_| {})?;
    Ok(std::fs::read(&path)?)
}

/// Writes what `target`'s loader needs beside the input into `dir`; returns where the input
/// goes.
pub(crate) fn prepare_scratch(target: Target, dir: &Path, data: Option<&Path>) -> Result<PathBuf> {
    let save = |img: image::DynamicImage, p: PathBuf| -> Result<()> {
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)?;
        }
        img.save(&p)
            .with_context(|| format!("writing {}", p.display()))
    };
    let edge = |k: usize| -> image::DynamicImage {
        GrayImage::from_fn(SIDE, SIDE, |i, j| {
            Luma([if (i as usize + k) % SIDE as usize == j as usize {
                255
            } else {
                0
            }])
        })
        .into()
    };
    let render = || -> image::DynamicImage {
        RgbaImage::from_fn(SIDE, SIDE, |i, _| {
            Rgba([180, 180, 180, if i < SIDE / 2 { 0 } else { 255 }])
        })
        .into()
    };
    // An opaque photograph: a bright square on a grey ground, moving with `k`.
    let photo = |k: usize| -> image::DynamicImage {
        image::RgbImage::from_fn(SIDE, SIDE, |i, j| {
            let inside = (4 + k as u32..11 + k as u32).contains(&i) && (4..11).contains(&j);
            image::Rgb(if inside {
                [220, 200, 180]
            } else {
                [90, 100, 110]
            })
        })
        .into()
    };
    Ok(match target {
        Target::Transforms => {
            for k in 0..FRAMES {
                save(edge(k), dir.join(format!("train/{k}_colors.png")))?;
                save(render(), dir.join(format!("train_img/{k}_colors.png")))?;
            }
            dir.join("transforms_train.json")
        }
        Target::MetaData => {
            for k in 0..FRAMES {
                save(edge(k), dir.join(format!("edge_PidiNet/{k:06}.png")))?;
                save(render(), dir.join(format!("color/{k:06}.png")))?;
            }
            dir.join("meta_data.json")
        }
        Target::FeaturesYml | Target::StatsJson => {
            let gt = dir.join("gt");
            std::fs::create_dir_all(&gt)?;
            let yml = gt.join("00000006_fuzz_features_001.yml");
            let stats = gt.join("stats.json");
            let (s, f) = (
                seeds(Target::StatsJson, data)?,
                seeds(Target::FeaturesYml, data)?,
            );
            if target == Target::FeaturesYml {
                std::fs::write(&stats, &s[0])?;
                yml
            } else {
                std::fs::write(&yml, &f[0])?;
                stats
            }
        }
        Target::ColmapText | Target::ColmapBinary => {
            let model = dir.join("sparse/0");
            std::fs::create_dir_all(&model)?;
            for k in 0..FRAMES {
                save(photo(k), dir.join(format!("images/{k:03}.png")))?;
            }
            let m = ring_model()?;
            if target == Target::ColmapText {
                m.write_text(&model)?;
                model.join("images.txt")
            } else {
                m.write_binary(&model)?;
                model.join("cameras.bin")
            }
        }
        Target::ProjMatrix => {
            std::fs::create_dir_all(dir.join("cameras"))?;
            for k in 0..FRAMES {
                save(photo(k), dir.join(format!("images/{k:03}.png")))?;
                std::fs::write(
                    dir.join(format!("cameras/{k:03}.projmatrix")),
                    ring_projmatrix(k)?,
                )?;
            }
            dir.join("cameras/001.projmatrix")
        }
        Target::CaptureTransforms => {
            for k in 0..FRAMES {
                save(photo(k), dir.join(format!("images/{k:03}.png")))?;
            }
            dir.join("transforms.json")
        }
        Target::CamerasNpz => {
            // Larger photographs than the others: the detector measures the noise inside
            // the mask, which a 16-pixel square would fill with its own edges.
            for k in 0..FRAMES {
                let photo = image::RgbImage::from_fn(NPZ_SIDE, NPZ_SIDE, |i, j| {
                    let inside =
                        (16 + k as u32..30 + k as u32).contains(&i) && (16..30).contains(&j);
                    image::Rgb(if inside {
                        [220, 200, 180]
                    } else {
                        [90, 100, 110]
                    })
                });
                save(photo.into(), dir.join(format!("image/{k:06}.png")))?;
                // The mask: all but a 2-pixel border.
                let mask = GrayImage::from_fn(NPZ_SIDE, NPZ_SIDE, |i, j| {
                    let inside = (2..NPZ_SIDE - 2).contains(&i) && (2..NPZ_SIDE - 2).contains(&j);
                    Luma([if inside { 255 } else { 0 }])
                });
                save(mask.into(), dir.join(format!("mask/{k:03}.png")))?;
            }
            dir.join("cameras.npz")
        }
        Target::Checkpoint => dir.join("field.nef"),
        Target::TrainState => dir.join("state"),
        Target::Png => dir.join("image.png"),
        Target::Ply | Target::Obj | Target::CurveJson | Target::NefRecord => dir.join("unused"),
    })
}
