//! Radiance-scene tests on tiny scenes written in both layouts, and on fern when `NEF_DATA`
//! is set.

use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Matrix4, Vector3};
use nef_geometry::{Point3, Pose};

use super::*;

const W: u32 = 16;
const H: u32 = 12;

fn colour(n: usize) -> RgbImage {
    RgbImage::from_fn(W, H, |i, j| {
        Rgb([(i * 15) as u8, (j * 20) as u8, (n * 5 % 256) as u8])
    })
}

fn mat(m: &Matrix4<f64>) -> NpyArray {
    NpyArray::new(vec![4, 4], (0..16).map(|k| m[(k / 4, k % 4)]).collect()).unwrap()
}

/// The OpenCV K of the tiny NeuS cameras (pixel centres at integers).
fn k_cv() -> Matrix3<f64> {
    Matrix3::new(20.0, 0.0, 7.5, 0.0, 21.0, 5.5, 0.0, 0.0, 1.0)
}

/// Normalised-frame pose of view `id`: on a sphere of radius 3 looking at the origin.
fn neus_pose(id: usize) -> Pose {
    let a = id as f64 * 0.4;
    let eye = Point3::new(3.0 * a.cos(), 0.5, 3.0 * a.sin());
    Pose::look_at(&eye, &Point3::origin(), &Vector3::y()).unwrap()
}

/// `scale_mat`: the normalised frame to the capture's world (scale 2.5, shifted).
fn scale_mat() -> Matrix4<f64> {
    let mut s = Matrix4::from_diagonal(&nalgebra::Vector4::new(2.5, 2.5, 2.5, 1.0));
    s.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(10.0, -4.0, 7.0));
    s
}

/// `world_mat = K [R^T | -R^T C]` of the camera in the capture's world.
fn world_mat(id: usize, k: &Matrix3<f64>) -> Matrix4<f64> {
    let p = neus_pose(id);
    let s = scale_mat();
    let c = s.fixed_view::<3, 3>(0, 0) * p.center().coords + s.fixed_view::<3, 1>(0, 3);
    let rt = p.rotation().transpose();
    let mut w2c = Matrix4::identity();
    w2c.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
    w2c.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-rt * c));
    let mut k4 = Matrix4::identity();
    k4.fixed_view_mut::<3, 3>(0, 0).copy_from(k);
    k4 * w2c
}

/// A NeuS scene with cameras `ids`, images for those not in `no_image`, and masks.
fn write_neus(dir: &Path, ids: &[usize], no_image: &[usize]) {
    std::fs::create_dir_all(dir.join("image")).unwrap();
    std::fs::create_dir_all(dir.join("mask")).unwrap();
    let mats: Vec<(String, NpyArray)> = ids
        .iter()
        .flat_map(|&id| {
            [
                (format!("world_mat_{id}"), mat(&world_mat(id, &k_cv()))),
                (format!("scale_mat_{id}"), mat(&scale_mat())),
            ]
        })
        .collect();
    let refs: Vec<(&str, &NpyArray)> = mats.iter().map(|(n, a)| (n.as_str(), a)).collect();
    write_npz(dir.join("cameras_sphere.npz"), &refs).unwrap();
    for &id in ids.iter().filter(|id| !no_image.contains(id)) {
        colour(id)
            .save(dir.join(format!("image/{id:06}.png")))
            .unwrap();
        // Object = the 6 left columns, less a 254 pixel that does not count.
        let mut m = RgbImage::from_fn(W, H, |i, _| Rgb([if i < 6 { 255 } else { 0 }; 3]));
        m.put_pixel(0, 0, Rgb([254; 3]));
        m.save(dir.join(format!("mask/{id:03}.png"))).unwrap();
    }
}

fn assert_pose_near(a: &Pose, b: &Pose) {
    let d = (a.to_matrix(Convention::OpenCv) - b.to_matrix(Convention::OpenCv))
        .abs()
        .max();
    assert!(d < 1e-9, "poses differ by {d}");
}

use nef_geometry::Convention;

#[test]
fn neus_scene_loads_poses_intrinsics_masks_and_split() {
    let dir = tempfile::tempdir().unwrap();
    let ids = [1, 2, 22, 25, 28, 30];
    write_neus(dir.path(), &ids, &[]);
    assert_eq!(
        detect_radiance_layout(dir.path()),
        Some(RadianceLayout::NeusIdr)
    );
    let s = load_radiance_scene(
        dir.path(),
        &RadianceOptions {
            downsample: Some(1),
            ..RadianceOptions::default()
        },
    )
    .unwrap();
    assert_eq!(s.layout, RadianceLayout::NeusIdr);
    assert_eq!((s.width, s.height), (W, H));
    assert!(s.skipped.is_empty(), "{:?}", s.skipped);
    assert_eq!(
        s.views.iter().map(|v| v.index).collect::<Vec<_>>(),
        ids.to_vec()
    );
    assert_eq!(
        s.train_views().map(|v| v.index).collect::<Vec<_>>(),
        [25, 22, 28]
    );
    assert_eq!(
        s.test_views().map(|v| v.index).collect::<Vec<_>>(),
        [1, 2, 30]
    );
    for v in &s.views {
        assert_pose_near(&v.pose, &neus_pose(v.index));
        assert_eq!(v.name, format!("{:06}.png", v.index));
        let k = v.intrinsics;
        assert!((k.fx - 20.0).abs() < 1e-9 && (k.fy - 21.0).abs() < 1e-9);
        assert!((k.cx - 8.0).abs() < 1e-9 && (k.cy - 6.0).abs() < 1e-9);
        assert_eq!(v.rgb[1], [15.0 / 255.0, 0.0, (v.index * 5) as f32 / 255.0]);
        let m = v.mask.as_ref().unwrap();
        assert_eq!((m[0], m[1], m[W as usize - 1]), (0.0, 1.0, 0.0));
    }
    let sm = s.scale_mat.unwrap();
    assert_eq!((sm[0][0], sm[1][3]), (2.5, -4.0));
    // Cameras at distance ~3.04 from the centre of the unit sphere.
    let d = (9.0f64 + 0.25).sqrt();
    assert!((s.near - (d - 1.0)).abs() < 1e-9 && (s.far - (d + 1.0)).abs() < 1e-9);
}

#[test]
fn neus_reduction_scales_intrinsics_and_blurs_mask_edges() {
    let dir = tempfile::tempdir().unwrap();
    write_neus(dir.path(), &[22, 25, 28], &[]);
    let opts = RadianceOptions {
        n_train: 3,
        downsample: Some(4),
    };
    let s = load_radiance_scene(dir.path(), &opts).unwrap();
    assert_eq!((s.width, s.height), (W / 4, H / 4));
    let v = &s.views[0];
    assert!((v.intrinsics.fx - 5.0).abs() < 1e-12 && (v.intrinsics.cx - 2.0).abs() < 1e-12);
    // Output column X averages source columns 4X + 1 and 4X + 2 (rows likewise): 1-2 are
    // object, 5-6 straddle the edge at 6, 9-10 are background.
    let m = v.mask.as_ref().unwrap();
    assert_eq!(&m[..4], &[1.0, 0.5, 0.0, 0.0]);
    // With a factor 3, output column X samples source column 3X + 1 exactly.
    let s3 = load_radiance_scene(
        dir.path(),
        &RadianceOptions {
            n_train: 3,
            downsample: Some(3),
        },
    )
    .unwrap();
    assert_eq!((s3.width, s3.height), (5, 4));
    let m3 = s3.views[0].mask.as_ref().unwrap();
    assert_eq!(&m3[..3], &[1.0, 1.0, 0.0]);
    assert!((s3.views[0].intrinsics.fy - 7.0).abs() < 1e-12);
}

#[test]
fn neus_bad_views_are_skipped_and_too_few_train_views_fail() {
    let dir = tempfile::tempdir().unwrap();
    write_neus(dir.path(), &[1, 2, 22, 25, 28], &[2]);
    // A corrupt image.
    std::fs::write(dir.path().join("image/000001.png"), b"not a png").unwrap();
    // An image without a camera, and one whose name is not an id.
    colour(0).save(dir.path().join("image/000040.png")).unwrap();
    colour(0).save(dir.path().join("image/extra.png")).unwrap();
    let s = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap();
    assert_eq!(
        s.views.iter().map(|v| v.index).collect::<Vec<_>>(),
        [22, 25, 28]
    );
    let reasons: Vec<String> = s.skipped.iter().map(|(n, r)| format!("{n}: {r}")).collect();
    assert_eq!(reasons.len(), 4, "{reasons:?}");
    let has = |name: &str, needle: &str| {
        assert!(
            reasons
                .iter()
                .any(|r| r.starts_with(name) && r.contains(needle)),
            "{name} / {needle} not in {reasons:?}"
        );
    };
    has("000002.png", "no image for camera 2");
    has("000001.png", "cannot decode");
    has("000040.png", "no camera for view 40");
    has("extra.png", "not a view id");
    assert!(s.test.is_empty());

    // Singular and skewed cameras are skipped too; losing two train views is an error.
    let mut cams = read_npz(dir.path().join("cameras_sphere.npz")).unwrap();
    cams.insert("world_mat_22".into(), mat(&Matrix4::zeros()));
    let mut skewed = k_cv();
    skewed[(0, 1)] = 0.5;
    cams.insert("world_mat_28".into(), mat(&world_mat(28, &skewed)));
    let refs: Vec<(&str, &NpyArray)> = cams.iter().map(|(n, a)| (n.as_str(), a)).collect();
    write_npz(dir.path().join("cameras_sphere.npz"), &refs).unwrap();
    let e = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, DataError::TooFewViews { usable: 1, .. }),
        "{e:?}"
    );
    assert!(msg.contains(&dir.path().display().to_string()), "{msg}");
    assert!(msg.contains("singular") && msg.contains("skew"), "{msg}");
}

#[test]
fn neus_intrinsics_extrinsics_variant() {
    let dir = tempfile::tempdir().unwrap();
    let ids = [22usize, 25, 28];
    write_neus(dir.path(), &[22, 25, 28], &[]);
    std::fs::remove_file(dir.path().join("cameras_sphere.npz")).unwrap();
    // Views 0..29 in the arrays; only 22, 25 and 28 have images.
    let n = 29;
    let mut k = Vec::new();
    let mut e = Vec::new();
    for id in 0..n {
        k.extend(k_cv().transpose().iter().copied());
        let p = neus_pose(id);
        let rt = p.rotation().transpose();
        let mut w2c = Matrix4::identity();
        w2c.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
        w2c.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&(-rt * p.center().coords));
        e.extend(w2c.transpose().iter().copied());
    }
    let k = NpyArray::new(vec![n, 3, 3], k).unwrap();
    let e = NpyArray::new(vec![n, 4, 4], e).unwrap();
    write_npz(
        dir.path().join("cameras.npz"),
        &[("intrinsics", &k), ("extrinsics", &e)],
    )
    .unwrap();
    let s = load_radiance_scene(
        dir.path(),
        &RadianceOptions {
            downsample: Some(1),
            ..RadianceOptions::default()
        },
    )
    .unwrap();
    assert_eq!(s.views.len(), 3);
    // The other 26 cameras have no image.
    assert_eq!(s.skipped.len(), n - ids.len());
    for v in &s.views {
        assert_pose_near(&v.pose, &neus_pose(v.index));
        assert!((v.intrinsics.cx - 8.0).abs() < 1e-9);
    }
}

/// An LLFF scene of `n` views: `poses_bounds.npy` for 128x96 photos (f 100) and 16x12
/// `images_8/`.
fn write_llff(dir: &Path, n: usize) -> Vec<[f64; 17]> {
    std::fs::create_dir_all(dir.join("images_8")).unwrap();
    let rows: Vec<[f64; 17]> = (0..n)
        .map(|i| {
            let p = neus_pose(i);
            let r = p.rotation();
            // LLFF columns [down, right, backwards] = [y, x, -z] of OpenCV.
            let cols: [Vector3<f64>; 3] = [r.column(1).into(), r.column(0).into(), -r.column(2)];
            let c = p.center();
            let mut row = [0.0; 17];
            for a in 0..3 {
                for (b, col) in cols.iter().enumerate() {
                    row[5 * a + b] = col[a];
                }
                row[5 * a + 3] = c[a];
            }
            row[4] = 96.0;
            row[9] = 128.0;
            row[14] = 100.0;
            row[15] = 1.5 + i as f64 * 0.01;
            row[16] = 9.0 - i as f64 * 0.01;
            row
        })
        .collect();
    let pb = NpyArray::new(vec![n, 17], rows.iter().flatten().copied().collect()).unwrap();
    write_npy_f64(dir.join("poses_bounds.npy"), &pb).unwrap();
    for i in 0..n {
        colour(i)
            .save(dir.join(format!("images_8/image{i:03}.png")))
            .unwrap();
    }
    rows
}

#[test]
fn llff_scene_loads_poses_intrinsics_and_split() {
    let dir = tempfile::tempdir().unwrap();
    write_llff(dir.path(), 9);
    // Ignored by the name filter: upper-case PNG and other files.
    colour(0).save(dir.path().join("images_8/zzz.PNG")).unwrap();
    std::fs::write(dir.path().join("images_8/notes.txt"), "x").unwrap();
    assert_eq!(
        detect_radiance_layout(dir.path()),
        Some(RadianceLayout::Llff)
    );
    let s = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap();
    assert_eq!((s.width, s.height), (W, H));
    assert_eq!(s.views.len(), 9);
    assert_eq!(s.train, vec![1, 4, 7]);
    assert_eq!(s.test, vec![0, 8]);
    assert_eq!((s.near, s.far), (1.5, 9.0));
    assert!(s.scale_mat.is_none());
    for v in &s.views {
        assert_pose_near(&v.pose, &neus_pose(v.index));
        assert_eq!(v.intrinsics.fx, 100.0 * 16.0 / 128.0);
        assert_eq!((v.intrinsics.cx, v.intrinsics.cy), (8.0, 6.0));
        assert_eq!(v.name, format!("image{:03}.png", v.index));
        assert!(v.mask.is_none());
    }
    // A corrupt image is skipped; positions follow the remaining views.
    std::fs::write(dir.path().join("images_8/image004.png"), b"broken").unwrap();
    let s = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap();
    assert_eq!(s.views.len(), 8);
    assert_eq!(s.skipped.len(), 1);
    assert_eq!(s.skipped[0].0, "image004.png");
    assert_eq!(s.train_views().map(|v| v.index).collect::<Vec<_>>(), [1, 7]);
    // An image too many is an error naming the folder.
    colour(0)
        .save(dir.path().join("images_8/image009.png"))
        .unwrap();
    let e = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("images_8") && msg.contains("10 images but 9 poses"),
        "{msg}"
    );
}

#[test]
fn llff_images_folder_must_hold_eighth_size_images() {
    let dir = tempfile::tempdir().unwrap();
    write_llff(dir.path(), 3);
    std::fs::rename(dir.path().join("images_8"), dir.path().join("images")).unwrap();
    // 16 px is 1/8 of 128: accepted.
    assert_eq!(llff_image_files(dir.path()).unwrap().len(), 3);
    let p = dir.path().join("poses_bounds.npy");
    let mut pb = read_npy_f64(&p).unwrap();
    pb.data[9] = 512.0;
    write_npy_f64(&p, &pb).unwrap();
    let e = llff_image_files(dir.path()).unwrap_err();
    assert!(e.to_string().contains("not 1/8"), "{e}");
}

#[test]
fn unknown_folders_and_bad_options_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(detect_radiance_layout(dir.path()), None);
    let e = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap_err();
    assert!(
        matches!(e, DataError::UnknownRadianceLayout { .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("poses_bounds.npy"), "{e}");
    let e = load_radiance_scene(&dir.path().join("nope"), &RadianceOptions::default());
    assert!(matches!(e, Err(DataError::MissingFolder { .. })));
    write_llff(dir.path(), 3);
    for opts in [
        RadianceOptions {
            n_train: 1,
            downsample: None,
        },
        RadianceOptions {
            n_train: 3,
            downsample: Some(0),
        },
    ] {
        assert!(matches!(
            load_radiance_scene(dir.path(), &opts),
            Err(DataError::InvalidArgument { .. })
        ));
    }
    // A poses file of the wrong shape names itself.
    write_npy_f64(
        dir.path().join("poses_bounds.npy"),
        &NpyArray::new(vec![3, 15], vec![0.0; 45]).unwrap(),
    )
    .unwrap();
    let e = load_radiance_scene(dir.path(), &RadianceOptions::default()).unwrap_err();
    assert!(e.to_string().contains("poses_bounds.npy"), "{e}");
}

/// fern (real LLFF data), when `NEF_DATA` points at the data.
#[test]
fn real_fern_split_sizes_and_cameras() {
    let Some(root) = std::env::var_os("NEF_DATA") else {
        eprintln!("NEF_DATA is not set: skipping the fern radiance test");
        return;
    };
    let dir = Path::new(&root).join("real/fern");
    let s = load_radiance_scene(&dir, &RadianceOptions::default()).unwrap();
    assert_eq!(s.layout, RadianceLayout::Llff);
    assert_eq!((s.width, s.height), (504, 378));
    assert_eq!(s.views.len(), 20);
    assert!(s.skipped.is_empty());
    assert_eq!(s.train, vec![1, 10, 19]);
    assert_eq!(s.test, vec![0, 8, 16]);
    assert_eq!(
        s.test_views().map(|v| v.name.as_str()).collect::<Vec<_>>(),
        ["image000.png", "image008.png", "image016.png"]
    );
    let pb = read_npy_f64(dir.join("poses_bounds.npy")).unwrap();
    for v in &s.views {
        let k = v.intrinsics;
        assert!((k.fx - 407.566).abs() < 1e-3, "{}", k.fx);
        assert_eq!((k.cx, k.cy), (252.0, 189.0));
        let row = &pb.data[17 * v.index..17 * v.index + 17];
        let c = v.pose.center();
        assert_eq!([c.x, c.y, c.z], [row[3], row[8], row[13]]);
        // OpenCV forward is LLFF's -col2.
        let fwd = v.pose.forward();
        assert_eq!([fwd.x, fwd.y, fwd.z], [-row[2], -row[7], -row[12]]);
        assert_eq!(v.rgb.len(), 504 * 378);
    }
    assert!(
        (s.near - 17.0).abs() < 0.5 && (s.far - 80.0).abs() < 1.0,
        "{} {}",
        s.near,
        s.far
    );
}
