//! Checks on the real ABC-NEF object 00000006. Skipped (with a notice) unless `NEF_DATA`
//! points at the shared data folder, e.g. `NEF_DATA=/work/shared/data cargo test -p nef-data`.

use std::path::PathBuf;

use nef_data::{Layout, LoadOptions, Split, load_scene};
use nef_geometry::Point3;

fn scene_dir() -> Option<PathBuf> {
    let Some(root) = std::env::var_os("NEF_DATA") else {
        eprintln!("NEF_DATA is not set: skipping the real-data check");
        return None;
    };
    Some(PathBuf::from(root).join("abc-nef/00000006"))
}

fn target() -> Point3<f64> {
    Point3::new(0.5, 0.5, 0.5)
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn frame0_native_resolution() {
    let Some(dir) = scene_dir() else { return };
    let s = load_scene(&dir, &LoadOptions::default()).unwrap();
    assert_eq!(s.layout, Layout::NerfBlender);
    let cam = &s.views[0].camera;
    assert_eq!(s.views[0].name, "0_colors");
    assert_eq!((cam.intrinsics.width, cam.intrinsics.height), (800, 800));
    // camera_intrinsics' 399.5 (OpenCV) is 400 in the corner-origin convention.
    assert_eq!((cam.intrinsics.cx, cam.intrinsics.cy), (400.0, 400.0));
    assert!((cam.intrinsics.fx - 1111.11).abs() < 0.01);
    // ABC-NEF cameras sit 4 from the world origin and look at the unit cube's centre.
    assert!((cam.pose.center().coords.norm() - 4.0).abs() < 1e-5);
    let uv = cam.project(&target()).unwrap();
    assert!(
        (uv.x - 400.0).abs() < 1.0 && (uv.y - 400.0).abs() < 1.0,
        "{uv}"
    );
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn train_at_400_and_val() {
    let Some(dir) = scene_dir() else { return };
    let opts = LoadOptions {
        resolution: Some(400),
        ..LoadOptions::default()
    };
    let s = load_scene(&dir, &opts).unwrap();
    assert_eq!(s.views.len(), 50);
    for v in &s.views {
        let k = v.camera.intrinsics;
        assert_eq!((v.edge.width, v.edge.height), (400, 400), "{}", v.name);
        assert_eq!((k.width, k.height), (400, 400));
        assert!(
            (k.fx - 555.56).abs() < 0.01 && (k.fy - 555.56).abs() < 0.01,
            "{}",
            k.fx
        );
        assert_eq!((k.cx, k.cy), (200.0, 200.0));
        let c = v.camera.pose.center();
        assert!(
            (c.coords.norm() - 4.0).abs() < 1e-5,
            "{}: centre {c}",
            v.name
        );
        let uv = v.camera.project(&target()).unwrap();
        assert!(
            (uv.x - 200.0).abs() < 1.0 && (uv.y - 200.0).abs() < 1.0,
            "{}: {uv}",
            v.name
        );
        assert!(
            !v.edge.is_empty_of_edges(0.5),
            "{} has no strong edges",
            v.name
        );
    }
    let val = LoadOptions {
        split: Split::Val,
        ..opts
    };
    let v = load_scene(&dir, &val).unwrap();
    assert_eq!(v.views.len(), 4);
    assert!(v.views[0].edge_path.ends_with("val/0_colors.png"));
}

#[test]
#[cfg_attr(not(nef_data), ignore = "needs NEF_DATA (the shared real data)")]
fn rgb_renders_load() {
    let Some(dir) = scene_dir() else { return };
    let opts = LoadOptions {
        resolution: Some(100),
        load_rgb: true,
        split: Split::Val,
        ..LoadOptions::default()
    };
    let s = load_scene(&dir, &opts).unwrap();
    for v in &s.views {
        let rgb = v.rgb.as_ref().unwrap();
        assert_eq!((rgb.width, rgb.height), (100, 100));
        // The background of the renders is transparent.
        assert_eq!(rgb.get(0, 0)[3], 0.0);
    }
}
