//! Scene-loading tests on tiny synthetic scenes written in both layouts.

use std::path::Path;

use image::{GrayImage, Luma, Rgba, RgbaImage};
use nef_geometry::{
    Camera, Convention, GeometryError, Intrinsics, Matrix3, Matrix4, Point3, fibonacci_cameras,
};
use serde_json::{Value, json};

use crate::{
    DataError, EdgeDetector, EdgeMaps, EdgeOrigin, EdgeSource, Layout, LoadOptions, Split,
    load_scene,
};

const N: usize = 3;
const SIZE: u32 = 16;

fn target() -> Point3<f64> {
    Point3::new(0.5, 0.5, 0.5)
}

fn cameras() -> Vec<Camera> {
    let k = Intrinsics::new(20.0, 20.0, 8.0, 8.0, SIZE, SIZE).unwrap();
    fibonacci_cameras(N, 4.0, target(), k).unwrap()
}

/// A diagonal line shifted by `n`, so each view's map differs.
fn edge_image(n: usize, w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |i, j| {
        Luma([if i as usize == (j as usize + n) % w as usize {
            255
        } else {
            0
        }])
    })
}

fn rgb_image(w: u32, h: u32) -> RgbaImage {
    RgbaImage::from_fn(w, h, |i, j| {
        Rgba([(i * 10) as u8, (j * 10) as u8, 128, 255])
    })
}

fn rows4(m: &Matrix4<f64>) -> Value {
    json!(
        (0..4)
            .map(|i| (0..4).map(|j| m[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

fn rows3(m: &Matrix3<f64>) -> Value {
    json!(
        (0..3)
            .map(|i| (0..3).map(|j| m[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

fn write_json(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

/// The NeRF layout's JSON for `cams`, its images under `folder/` and `folder_img/`.
fn nerf_json(cams: &[Camera], folder: &str, with_k: bool) -> Value {
    let k = cams[0].intrinsics;
    let frames: Vec<Value> = cams
        .iter()
        .enumerate()
        .map(|(n, c)| {
            let mut f = json!({
                "file_path": format!("./{folder}/{n}_colors"),
                "rotation": 0.0,
                "transform_matrix": rows4(&c.pose.to_matrix(Convention::OpenGl)),
            });
            if with_k {
                f["camera_intrinsics"] = rows3(&c.intrinsics.to_opencv_matrix());
            }
            f
        })
        .collect();
    json!({
        "camera_angle_x": 2.0 * (0.5 * f64::from(k.width) / k.fx).atan(),
        "frames": frames,
    })
}

fn write_nerf_images(root: &Path, folder: &str, n: usize) {
    std::fs::create_dir_all(root.join(folder)).unwrap();
    std::fs::create_dir_all(root.join(format!("{folder}_img"))).unwrap();
    for k in 0..n {
        edge_image(k, SIZE, SIZE)
            .save(root.join(format!("{folder}/{k}_colors.png")))
            .unwrap();
        rgb_image(SIZE, SIZE)
            .save(root.join(format!("{folder}_img/{k}_colors.png")))
            .unwrap();
    }
}

fn nerf_scene(with_k: bool) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let cams = cameras();
    write_nerf_images(dir.path(), "train", N);
    write_json(
        &dir.path().join("transforms_train.json"),
        &nerf_json(&cams, "train", with_k),
    );
    write_nerf_images(dir.path(), "val", 1);
    write_json(
        &dir.path().join("transforms_val.json"),
        &nerf_json(&cams[..1], "val", with_k),
    );
    dir
}

fn emap_json(cams: &[Camera]) -> Value {
    let frames: Vec<Value> = cams
        .iter()
        .enumerate()
        .map(|(n, c)| {
            json!({
                // A folder prefix, as EMAP files have: only the file name is used.
                "rgb_path": format!("color/{n:06}.png"),
                "camtoworld": rows4(&c.pose.to_matrix(Convention::OpenCv)),
                "intrinsics": rows3(&c.intrinsics.to_opencv_matrix()),
            })
        })
        .collect();
    json!({
        "camera_model": "OPENCV",
        "height": SIZE,
        "width": SIZE,
        "worldtogt": rows4(&Matrix4::new_scaling(2.0)),
        "scene_box": {"aabb": [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]], "near": 0.5, "far": 4.5, "radius": 1.0},
        "frames": frames,
    })
}

fn emap_scene() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    for sub in ["color", "edge_PidiNet", "edge_DexiNed"] {
        std::fs::create_dir(root.join(sub)).unwrap();
    }
    for k in 0..N {
        let name = format!("{k:06}.png");
        edge_image(k, SIZE, SIZE)
            .save(root.join("edge_PidiNet").join(&name))
            .unwrap();
        edge_image(k + 5, SIZE, SIZE)
            .save(root.join("edge_DexiNed").join(&name))
            .unwrap();
        rgb_image(SIZE, SIZE)
            .save(root.join("color").join(&name))
            .unwrap();
    }
    write_json(&root.join("meta_data.json"), &emap_json(&cameras()));
    dir
}

fn read_value(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Every view must load: the per-view errors below are what a skipped view's reason says.
fn strict_opts() -> LoadOptions {
    LoadOptions {
        strict: true,
        ..LoadOptions::default()
    }
}

fn load(dir: &Path) -> Result<crate::Scene, DataError> {
    load_scene(dir, &strict_opts())
}

fn assert_names(e: &DataError, what: &str) {
    assert!(
        e.to_string().contains(what),
        "message {e:?} should name {what}"
    );
}

#[test]
fn both_layouts_give_the_same_cameras() {
    let (nd, ed) = (nerf_scene(true), emap_scene());
    let (n, e) = (load(nd.path()).unwrap(), load(ed.path()).unwrap());
    assert_eq!((n.layout, e.layout), (Layout::NerfBlender, Layout::Emap));
    assert_eq!((n.views.len(), e.views.len()), (N, N));
    for ((a, b), c) in n.views.iter().zip(&e.views).zip(cameras()) {
        assert_eq!(a.camera.intrinsics, c.intrinsics);
        assert_eq!(b.camera.intrinsics, c.intrinsics);
        for j in 0..SIZE {
            for i in 0..SIZE {
                let (ra, rb, rc) = (a.camera.ray(i, j), b.camera.ray(i, j), c.ray(i, j));
                assert!((ra.origin - rc.origin).norm() < 1e-12);
                assert!((rb.origin - rc.origin).norm() < 1e-12);
                assert!((ra.dir - rc.dir).norm() < 1e-12 && (rb.dir - rc.dir).norm() < 1e-12);
            }
        }
        let uv = a.camera.project(&target()).unwrap();
        assert!((uv.x - 8.0).abs() < 1e-9 && (uv.y - 8.0).abs() < 1e-9);
        assert_eq!(a.edge, b.edge);
        assert!(a.rgb.is_none());
    }
    // Views keep the JSON order; names are the file stems.
    let names: Vec<&str> = n.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["0_colors", "1_colors", "2_colors"]);
    assert_eq!(e.views[2].name, "000002");
    assert_eq!(n.views[1].edge_path, nd.path().join("train/1_colors.png"));
    // The diagonal of view 1 is shifted by one pixel.
    assert_eq!(
        (n.views[1].edge.get(1, 0), n.views[1].edge.get(0, 0)),
        (1.0, 0.0)
    );
    // Layout-specific scene data.
    assert_eq!(n.bounds, nef_geometry::Aabb::cube(-0.1, 1.1).unwrap());
    assert_eq!((n.near, n.far, n.world_to_gt), (2.0, 6.0, None));
    assert_eq!(e.bounds, nef_geometry::Aabb::cube(-1.0, 1.0).unwrap());
    assert_eq!((e.near, e.far), (0.5, 4.5));
    assert_eq!(e.world_to_gt, Some(Matrix4::new_scaling(2.0)));
    assert_eq!(n.gt_dir(), nd.path().join("gt"));
    assert_eq!(n.cameras().len(), N);
}

#[test]
fn fov_only_matches_explicit_k() {
    let (a, b) = (nerf_scene(true), nerf_scene(false));
    let (a, b) = (load(a.path()).unwrap(), load(b.path()).unwrap());
    for (x, y) in a.views.iter().zip(&b.views) {
        let (kx, ky) = (x.camera.intrinsics, y.camera.intrinsics);
        assert!((kx.fx - ky.fx).abs() < 1e-9 && (kx.fy - ky.fy).abs() < 1e-9);
        assert_eq!((kx.cx, kx.cy), (ky.cx, ky.cy));
    }
}

#[test]
fn resizing_halves_intrinsics_and_images() {
    let opts = LoadOptions {
        resolution: Some(8),
        load_rgb: true,
        ..strict_opts()
    };
    for dir in [nerf_scene(true), emap_scene()] {
        let s = load_scene(dir.path(), &opts).unwrap();
        for (v, c) in s.views.iter().zip(cameras()) {
            let k = v.camera.intrinsics;
            assert_eq!((k.fx, k.fy, k.cx, k.cy), (10.0, 10.0, 4.0, 4.0));
            assert_eq!((k.width, k.height), (8, 8));
            assert_eq!((v.edge.width, v.edge.height, v.edge.data.len()), (8, 8, 64));
            let rgb = v.rgb.as_ref().unwrap();
            assert_eq!((rgb.width, rgb.height, rgb.data.len()), (8, 8, 64));
            // The same physical ray: centre of half-res pixel (2, 5) = full-res point (5, 11).
            assert!((v.camera.ray(2, 5).dir - c.ray_at(5.0, 11.0).dir).norm() < 1e-12);
        }
    }
    // Non-square: 16x12 images to width 8 give height 6.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("train")).unwrap();
    edge_image(0, 16, 12)
        .save(dir.path().join("train/0.png"))
        .unwrap();
    let c = cameras()[0];
    let k = Matrix3::new(20.0, 0.0, 7.5, 0.0, 20.0, 5.5, 0.0, 0.0, 1.0);
    let v = json!({"frames": [{"file_path": "train/0", "camera_intrinsics": rows3(&k),
        "transform_matrix": rows4(&c.pose.to_matrix(Convention::OpenGl))}]});
    write_json(&dir.path().join("transforms_train.json"), &v);
    let s = load_scene(
        dir.path(),
        &LoadOptions {
            resolution: Some(8),
            ..strict_opts()
        },
    )
    .unwrap();
    let k = s.views[0].camera.intrinsics;
    assert_eq!(
        (k.width, k.height, k.cx, k.cy, k.fx, k.fy),
        (8, 6, 4.0, 3.0, 10.0, 10.0)
    );
    assert_eq!((s.views[0].edge.width, s.views[0].edge.height), (8, 6));
    let e = load_scene(
        dir.path(),
        &LoadOptions {
            resolution: Some(0),
            ..strict_opts()
        },
    )
    .unwrap_err();
    assert!(matches!(e, DataError::InvalidArgument { .. }), "{e:?}");
}

#[test]
fn rgb_images_and_edge_sources() {
    let opts = LoadOptions {
        load_rgb: true,
        ..strict_opts()
    };
    let d = nerf_scene(true);
    let s = load_scene(d.path(), &opts).unwrap();
    let rgb = s.views[0].rgb.as_ref().unwrap();
    assert_eq!(
        rgb.get(3, 2),
        [30.0 / 255.0, 20.0 / 255.0, 128.0 / 255.0, 1.0]
    );
    let d = emap_scene();
    let p = load_scene(d.path(), &opts).unwrap();
    assert!(p.views[0].rgb.is_some());
    let x = load_scene(
        d.path(),
        &LoadOptions {
            edge_source: EdgeSource::DexiNed,
            ..strict_opts()
        },
    )
    .unwrap();
    // DexiNed maps are the PidiNet ones shifted by 5.
    assert_eq!(x.views[0].edge.get(5, 0), 1.0);
    assert_eq!(p.views[0].edge.get(5, 0), 0.0);
    assert_eq!(
        x.views[0].edge_path,
        d.path().join("edge_DexiNed/000000.png")
    );
}

#[test]
fn val_split() {
    let d = nerf_scene(true);
    let val = LoadOptions {
        split: Split::Val,
        ..strict_opts()
    };
    let s = load_scene(d.path(), &val).unwrap();
    assert_eq!(s.views.len(), 1);
    assert_eq!(s.views[0].edge_path, d.path().join("val/0_colors.png"));
    let d = emap_scene();
    let e = load_scene(d.path(), &val).unwrap_err();
    assert!(matches!(e, DataError::NoValSplit { .. }), "{e:?}");
    assert_names(&e, "meta_data.json");
}

#[test]
fn json_overrides_bounds_and_range() {
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    let mut v = read_value(&p);
    v["aabb"] = json!([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]);
    v["near"] = json!(1.0);
    v["far"] = json!(7.0);
    write_json(&p, &v);
    let s = load(d.path()).unwrap();
    assert_eq!(s.bounds.max, Point3::new(1.0, 2.0, 3.0));
    assert_eq!((s.near, s.far), (1.0, 7.0));
    v["near"] = json!(8.0);
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Invalid { .. }), "{e:?}");
    assert_names(&e, "transforms_train.json");
    v["near"] = json!(1.0);
    v["aabb"] = json!([[2.0, 0.0, 0.0], [1.0, 2.0, 3.0]]);
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(
        matches!(e, DataError::Invalid { .. }) && e.to_string().contains("aabb"),
        "{e}"
    );
}

// ---- bad inputs -------------------------------------------------------------------------

#[test]
fn missing_scene_folder() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("no_such_scene");
    let e = load(&p).unwrap_err();
    assert!(matches!(e, DataError::MissingFolder { .. }), "{e:?}");
    assert_names(&e, "no_such_scene");
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::UnknownLayout { .. }), "{e:?}");
    assert_names(&e, &d.path().display().to_string());
}

#[test]
fn missing_image_file() {
    let d = nerf_scene(true);
    std::fs::remove_file(d.path().join("train/1_colors.png")).unwrap();
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    assert_names(&e, "1_colors.png");
    let d = emap_scene();
    std::fs::remove_file(d.path().join("color/000002.png")).unwrap();
    let opts = LoadOptions {
        load_rgb: true,
        ..strict_opts()
    };
    let e = load_scene(d.path(), &opts).unwrap_err();
    assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    assert_names(&e, "000002.png");
}

#[test]
fn missing_image_folder() {
    let d = nerf_scene(true);
    std::fs::remove_dir_all(d.path().join("train_img")).unwrap();
    let opts = LoadOptions {
        load_rgb: true,
        ..strict_opts()
    };
    let e = load_scene(d.path(), &opts).unwrap_err();
    assert!(matches!(e, DataError::MissingFolder { .. }), "{e:?}");
    assert_names(&e, "train_img");
    let d = emap_scene();
    std::fs::remove_dir_all(d.path().join("edge_DexiNed")).unwrap();
    let opts = LoadOptions {
        edge_source: EdgeSource::DexiNed,
        ..strict_opts()
    };
    let e = load_scene(d.path(), &opts).unwrap_err();
    assert!(matches!(e, DataError::MissingFolder { .. }), "{e:?}");
    assert_names(&e, "edge_DexiNed");
}

#[test]
fn malformed_json() {
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, &text[..text.len() / 2]).unwrap();
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Json { .. }), "{e:?}");
    assert_names(&e, "transforms_train.json");
    assert_names(&e, "line");
    let d = emap_scene();
    std::fs::write(d.path().join("meta_data.json"), "{\"frames\": [}").unwrap();
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Json { .. }), "{e:?}");
    assert_names(&e, "meta_data.json");
}

#[test]
fn missing_keys() {
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    let mut v = read_value(&p);
    v.as_object_mut().unwrap().remove("frames");
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Json { .. }), "{e:?}");
    assert_names(&e, "transforms_train.json");
    assert_names(&e, "missing field `frames`");
    // No intrinsics of any kind.
    let mut v = nerf_json(&cameras(), "train", false);
    v.as_object_mut().unwrap().remove("camera_angle_x");
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Invalid { .. }), "{e:?}");
    assert_names(&e, "frame 0 has no camera_intrinsics");
    let d = emap_scene();
    let p = d.path().join("meta_data.json");
    let mut v = read_value(&p);
    v["frames"][1].as_object_mut().unwrap().remove("camtoworld");
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert_names(&e, "missing field `camtoworld`");
}

/// Writes `v` with `frames[frame].<key>[0][0]` set to a bare `NaN`, as Python's json does.
fn write_with_nan(p: &Path, mut v: Value, frame: usize, key: &str) {
    v["frames"][frame][key][0][0] = json!("NAN_HERE");
    let text = serde_json::to_string_pretty(&v)
        .unwrap()
        .replace("\"NAN_HERE\"", "NaN");
    std::fs::write(p, text).unwrap();
}

#[test]
fn nan_pose() {
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    write_with_nan(
        &p,
        nerf_json(&cameras(), "train", true),
        1,
        "transform_matrix",
    );
    let e = load(d.path()).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::BadPose {
                frame: 1,
                source: GeometryError::NonFinite { .. },
                ..
            }
        ),
        "{e:?}"
    );
    assert_names(&e, "transforms_train.json: frame 1");
    let d = emap_scene();
    let p = d.path().join("meta_data.json");
    write_with_nan(&p, emap_json(&cameras()), 2, "camtoworld");
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::BadPose { frame: 2, .. }), "{e:?}");
    assert_names(&e, "meta_data.json: frame 2");
    // NaN in the intrinsics is reported as such.
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    write_with_nan(
        &p,
        nerf_json(&cameras(), "train", true),
        0,
        "camera_intrinsics",
    );
    let e = load(d.path()).unwrap_err();
    assert!(
        matches!(e, DataError::BadIntrinsics { frame: 0, .. }),
        "{e:?}"
    );
}

#[test]
fn non_rigid_pose() {
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    let mut v = nerf_json(&cameras(), "train", true);
    // Scale the rotation part of frame 2 by 1.1.
    for i in 0..3 {
        for j in 0..3 {
            let x = v["frames"][2]["transform_matrix"][i][j].as_f64().unwrap();
            v["frames"][2]["transform_matrix"][i][j] = json!(x * 1.1);
        }
    }
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::BadPose {
                frame: 2,
                source: GeometryError::NonRigid { .. },
                ..
            }
        ),
        "{e:?}"
    );
    assert_names(&e, "transforms_train.json: frame 2");
    // Shear in EMAP.
    let d = emap_scene();
    let p = d.path().join("meta_data.json");
    let mut v = emap_json(&cameras());
    v["frames"][0]["camtoworld"][0][1] = json!(0.3);
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::BadPose { frame: 0, .. }), "{e:?}");
    // A wrongly shaped matrix.
    let mut v = emap_json(&cameras());
    v["frames"][1]["camtoworld"] = json!([[1.0, 0.0], [0.0, 1.0]]);
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Invalid { .. }), "{e:?}");
    assert_names(&e, "frame 1: camtoworld must be a 4x4 matrix");
}

#[test]
fn size_mismatch() {
    let d = nerf_scene(true);
    edge_image(0, 24, SIZE)
        .save(d.path().join("train/0_colors.png"))
        .unwrap();
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::SizeMismatch { .. }), "{e:?}");
    assert_names(&e, "0_colors.png");
    assert_names(&e, "image is 24x16");
    // The colour image must match its edge map.
    let d = nerf_scene(true);
    rgb_image(8, 8)
        .save(d.path().join("train_img/2_colors.png"))
        .unwrap();
    let opts = LoadOptions {
        load_rgb: true,
        ..strict_opts()
    };
    let e = load_scene(d.path(), &opts).unwrap_err();
    assert!(matches!(e, DataError::SizeMismatch { .. }), "{e:?}");
    assert_names(&e, "train_img");
    // EMAP states the size outright.
    let d = emap_scene();
    let p = d.path().join("meta_data.json");
    let mut v = emap_json(&cameras());
    v["width"] = json!(32);
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::SizeMismatch { .. }), "{e:?}");
    assert_names(&e, "000000.png");
}

#[test]
fn corrupt_png() {
    let d = nerf_scene(true);
    std::fs::write(
        d.path().join("train/2_colors.png"),
        b"\x89PNG\r\n\x1a\ngarbage",
    )
    .unwrap();
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Decode { .. }), "{e:?}");
    assert_names(&e, "2_colors.png");
    let d = emap_scene();
    std::fs::write(d.path().join("edge_PidiNet/000001.png"), b"").unwrap();
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Decode { .. }), "{e:?}");
    assert_names(&e, "000001.png");
}

#[test]
fn all_black_edge_maps() {
    let d = nerf_scene(true);
    // One blank map alone is fine.
    GrayImage::new(SIZE, SIZE)
        .save(d.path().join("train/0_colors.png"))
        .unwrap();
    assert!(load(d.path()).is_ok());
    for k in 1..N {
        // Faint noise below the threshold still counts as empty.
        GrayImage::from_pixel(SIZE, SIZE, Luma([2]))
            .save(d.path().join(format!("train/{k}_colors.png")))
            .unwrap();
    }
    let e = load(d.path()).unwrap_err();
    assert!(
        matches!(e, DataError::EmptyEdgeMaps { count: 3, .. }),
        "{e:?}"
    );
    assert_names(&e, &d.path().join("train").display().to_string());
}

#[test]
fn zero_frames_and_unsupported_model() {
    let d = nerf_scene(true);
    let p = d.path().join("transforms_train.json");
    write_json(&p, &json!({"camera_angle_x": 0.7, "frames": []}));
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::NoFrames { .. }), "{e:?}");
    assert_names(&e, "transforms_train.json");
    let d = emap_scene();
    let p = d.path().join("meta_data.json");
    let mut v = emap_json(&cameras());
    v["camera_model"] = json!("FISHEYE");
    write_json(&p, &v);
    let e = load(d.path()).unwrap_err();
    assert!(matches!(e, DataError::Invalid { .. }), "{e:?}");
    assert_names(&e, "FISHEYE");
}

#[test]
fn object_masks_from_alpha() {
    let opts = LoadOptions {
        load_alpha: true,
        ..strict_opts()
    };
    // Opaque renders give no mask (nothing to learn the outline from).
    let d = nerf_scene(true);
    let s = load_scene(d.path(), &opts).unwrap();
    assert!(s.views.iter().all(|v| v.alpha.is_none() && v.rgb.is_none()));
    // A transparent background gives one, at the loaded resolution, without the colours.
    let half = RgbaImage::from_fn(SIZE, SIZE, |i, _| {
        Rgba([200, 200, 200, if i < SIZE / 2 { 255 } else { 0 }])
    });
    half.save(d.path().join("train_img/1_colors.png")).unwrap();
    let s = load_scene(d.path(), &opts).unwrap();
    let a = s.views[1].alpha.as_ref().unwrap();
    assert_eq!((a.width, a.height), (SIZE, SIZE));
    assert_eq!(a.get(0, 3), 1.0);
    assert_eq!(a.get(SIZE - 1, 3), 0.0);
    assert!(s.views[1].rgb.is_none());
    assert!(s.views[0].alpha.is_none());
    let small = load_scene(
        d.path(),
        &LoadOptions {
            resolution: Some(SIZE / 2),
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(small.views[1].alpha.as_ref().unwrap().width, SIZE / 2);
    // With the colours loaded too, the mask comes from the same image.
    let both = load_scene(
        d.path(),
        &LoadOptions {
            load_rgb: true,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(both.views[1].alpha.as_ref(), Some(a));
    // A missing render only means no mask; a corrupt one or a wrong size is an error.
    std::fs::remove_file(d.path().join("train_img/1_colors.png")).unwrap();
    let s = load_scene(d.path(), &opts).unwrap();
    assert!(s.views[1].alpha.is_none());
    std::fs::write(d.path().join("train_img/1_colors.png"), b"not a png").unwrap();
    let e = load_scene(d.path(), &opts).unwrap_err();
    assert_names(&e, "1_colors.png");
    RgbaImage::from_fn(8, 8, |_, _| Rgba([0, 0, 0, 0]))
        .save(d.path().join("train_img/1_colors.png"))
        .unwrap();
    let e = load_scene(d.path(), &opts).unwrap_err();
    assert!(matches!(e, DataError::SizeMismatch { .. }), "{e:?}");
    assert_names(&e, "1_colors.png");
}

#[test]
fn edge_maps_detected_on_renders() {
    let auto = LoadOptions {
        edges: EdgeMaps::Auto(EdgeDetector::default()),
        ..strict_opts()
    };
    // Opaque renders (photographs): Auto reads the shipped maps.
    let d = nerf_scene(true);
    let s = load_scene(d.path(), &auto).unwrap();
    assert_eq!(s.edge_origin, EdgeOrigin::Files);
    assert!(
        s.edge_reason.contains("edge maps beside them"),
        "{}",
        s.edge_reason
    );
    assert!(s.views[0].edge_path.ends_with("train/0_colors.png"));
    // Renders of an object on a transparent background: Auto detects, and the maps no
    // longer need to exist.
    let square = RgbaImage::from_fn(SIZE, SIZE, |i, j| {
        let inside = (4..12).contains(&i) && (4..12).contains(&j);
        Rgba([150, 150, 150, if inside { 255 } else { 0 }])
    });
    for k in 0..N {
        square
            .save(d.path().join(format!("train_img/{k}_colors.png")))
            .unwrap();
        std::fs::remove_file(d.path().join(format!("train/{k}_colors.png"))).unwrap();
    }
    let s = load_scene(d.path(), &auto).unwrap();
    assert_eq!(s.edge_origin, EdgeOrigin::Detected);
    assert!(
        s.edge_reason.contains("transparent background"),
        "{}",
        s.edge_reason
    );
    let v = &s.views[1];
    assert!(v.edge_path.ends_with("train_img/1_colors.png"));
    assert!(v.edge.get(4, 8) > 0.9 && v.edge.get(11, 8) > 0.9);
    assert_eq!(v.edge.get(8, 8), 0.0);
    assert_eq!(v.edge.get(0, 0), 0.0);
    assert!(v.rgb.is_none() && v.alpha.is_none());
    // Detected at full size, then resized like any map; the mask comes from the same image.
    let small = load_scene(
        d.path(),
        &LoadOptions {
            resolution: Some(SIZE / 2),
            load_alpha: true,
            load_rgb: true,
            ..auto.clone()
        },
    )
    .unwrap();
    let v = &small.views[0];
    assert_eq!((v.edge.width, v.edge.height), (SIZE / 2, SIZE / 2));
    assert_eq!(v.alpha.as_ref().map(|a| a.width), Some(SIZE / 2));
    assert_eq!(v.rgb.as_ref().map(|c| c.width), Some(SIZE / 2));
    // Detect insists on every render; a missing or corrupt one is an error naming it.
    let detect = LoadOptions {
        edges: EdgeMaps::Detect(EdgeDetector::default()),
        ..strict_opts()
    };
    std::fs::remove_file(d.path().join("train_img/2_colors.png")).unwrap();
    // Auto falls back to the shipped maps, which are gone here.
    let e = load_scene(d.path(), &auto).unwrap_err();
    assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    assert_names(&e, "train/");
    let e = load_scene(d.path(), &detect).unwrap_err();
    assert_names(&e, "train_img/2_colors.png");
    std::fs::write(d.path().join("train_img/2_colors.png"), b"not a png").unwrap();
    let e = load_scene(d.path(), &detect).unwrap_err();
    assert!(matches!(e, DataError::Decode { .. }), "{e:?}");
    assert_names(&e, "2_colors.png");
}

#[test]
fn unusable_views_are_skipped_and_listed() {
    // 6 views: a truncated colour image, random bytes for an edge map, a NaN pose.
    let cams = {
        let k = Intrinsics::new(20.0, 20.0, 8.0, 8.0, SIZE, SIZE).unwrap();
        fibonacci_cameras(6, 4.0, target(), k).unwrap()
    };
    let d = tempfile::tempdir().unwrap();
    write_nerf_images(d.path(), "train", 6);
    let p = d.path().join("transforms_train.json");
    write_with_nan(&p, nerf_json(&cams, "train", true), 4, "transform_matrix");
    let png = std::fs::read(d.path().join("train_img/1_colors.png")).unwrap();
    std::fs::write(
        d.path().join("train_img/1_colors.png"),
        &png[..png.len() / 2],
    )
    .unwrap();
    let noise: Vec<u8> = (0..900u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(d.path().join("train/3_colors.png"), noise).unwrap();
    let opts = LoadOptions {
        load_rgb: true,
        ..LoadOptions::default()
    };
    let s = load_scene(d.path(), &opts).unwrap();
    let names: Vec<&str> = s.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["0_colors", "2_colors", "5_colors"]);
    let skipped: Vec<(usize, &str)> = s
        .skipped
        .iter()
        .map(|v| (v.frame, v.name.as_str()))
        .collect();
    assert_eq!(skipped, [(1, "1_colors"), (3, "3_colors"), (4, "4_colors")]);
    assert!(
        s.skipped[0].reason.contains("train_img/1_colors.png"),
        "{:?}",
        s.skipped[0]
    );
    assert!(
        s.skipped[1].reason.contains("train/3_colors.png"),
        "{:?}",
        s.skipped[1]
    );
    assert!(
        s.skipped[2].reason.contains("frame 4"),
        "{:?}",
        s.skipped[2]
    );
    s.require_views(crate::MIN_VIEWS).unwrap();
    let e = s.require_views(4).unwrap_err();
    assert!(matches!(e, DataError::TooFewViews { usable: 3, .. }), "{e}");
    assert!(e.to_string().contains("3_colors"), "{e}");
    // --strict: the first unusable view is the error.
    let e = load_scene(
        d.path(),
        &LoadOptions {
            strict: true,
            ..opts.clone()
        },
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("frame 4") || e.to_string().contains("colors.png"),
        "{e}"
    );
    // Renders of an object on a transparent background: `auto` detects on them, and a
    // truncated first render is that view's problem only.
    for n in [2, 3, 5] {
        RgbaImage::from_fn(SIZE, SIZE, |i, _| {
            Rgba([200, 200, 200, if i < 8 { 0 } else { 255 }])
        })
        .save(d.path().join(format!("train_img/{n}_colors.png")))
        .unwrap();
    }
    std::fs::write(d.path().join("train_img/0_colors.png"), &png[..100]).unwrap();
    let det = LoadOptions {
        edges: EdgeMaps::Auto(EdgeDetector::default()),
        ..LoadOptions::default()
    };
    let s = load_scene(d.path(), &det).unwrap();
    assert_eq!(s.edge_origin, EdgeOrigin::Detected);
    // View 3's edge-map file is damaged: detected or not, its files are suspect.
    let names: Vec<&str> = s.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["2_colors", "5_colors"]);
    // Nothing usable at all is an error that lists why.
    for n in [0, 2, 3, 5] {
        std::fs::write(d.path().join(format!("train_img/{n}_colors.png")), b"x").unwrap();
    }
    let e = load_scene(
        d.path(),
        &LoadOptions {
            edges: EdgeMaps::Detect(EdgeDetector::default()),
            ..LoadOptions::default()
        },
    )
    .unwrap_err();
    assert!(matches!(e, DataError::TooFewViews { usable: 0, .. }), "{e}");
}

#[test]
fn memory_estimate_counts_stored_maps_and_decoding() {
    let opts = LoadOptions {
        resolution: Some(400),
        load_alpha: true,
        ..LoadOptions::default()
    };
    // 100 views of 800x800 loaded at 400: 100 * 400^2 * 8 bytes stored, 2 decoders.
    let n = crate::scene::memory_needed(100, 800, 800, &opts, 2);
    assert_eq!(n, 100 * 400 * 400 * 8 + 2 * 800 * 800 * 24);
    assert!(n < 200 << 20);
    // 10,000 full-size colour views would not fit in 24 GiB.
    let big = LoadOptions {
        load_rgb: true,
        ..LoadOptions::default()
    };
    assert!(crate::scene::memory_needed(10_000, 4000, 3000, &big, 2) > 24 << 30);
}
