//! Generated scenes: layout, cameras, ideal and detector edge maps, errors, the cache.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use nef_data::{LoadOptions, Split, load_scene};
use nef_synth::{
    EdgeMode, ObjectSpec, RenderOptions, Renderer, SynthError, builtin_objects, detector_edge_map,
    generate, generate_cached,
};

fn builtin(name: &str) -> ObjectSpec {
    builtin_objects()
        .into_iter()
        .find(|s| s.name == name)
        .unwrap()
}

/// Entries of `dir` whose names start with '.', i.e. leftover temporary folders.
fn hidden_entries(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with('.'))
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn small_scene_loads_and_ideal_edges_cover_visible_curves() {
    for name in ["hex-nut", "l-bracket", "cylinder-on-block"] {
        check_small_scene(name);
    }
}

fn check_small_scene(name: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("scene");
    let opts = RenderOptions::small(64, 8);
    let scene = generate(&builtin(name), &opts, &out).unwrap();
    assert!(hidden_entries(tmp.path()).is_empty());
    for f in [
        "transforms_train.json",
        "transforms_val.json",
        "train/7_colors.png",
        "train_img/7_colors.png",
        "train_depth/0_colors.png",
        "val/1_colors.png",
        "val_img/1_colors.png",
        "gt/curves.json",
        "gt/mesh.obj",
        "synth.json",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let loaded = load_scene(
        &out,
        &LoadOptions {
            load_rgb: true,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(loaded.views.len(), 8);
    let val = load_scene(
        &out,
        &LoadOptions {
            split: Split::Val,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(val.views.len(), 2);
    let centre = Point3::new(0.5, 0.5, 0.5);
    for (view, cam) in loaded.views.iter().zip(&scene.train_cameras) {
        assert_eq!((view.edge.width, view.edge.height), (64, 64));
        let uv = view.camera.project(&centre).unwrap();
        assert!(
            (uv.x - 32.0).abs() < 1e-9 && (uv.y - 32.0).abs() < 1e-9,
            "{uv}"
        );
        assert!((view.camera.pose.center().coords.norm() - 4.0).abs() < 1e-9);
        // The loader's camera is ours (through the JSON and the OpenCV K).
        for p in [Point3::new(0.1, 0.9, 0.3), Point3::new(0.7, 0.2, 0.6)] {
            let (a, b) = (view.camera.project(&p).unwrap(), cam.project(&p).unwrap());
            assert!((a - b).norm() < 1e-9);
        }
        let rgb = view.rgb.as_ref().unwrap();
        assert_eq!(rgb.get(0, 0)[3], 0.0, "background is transparent");
    }
    // Ground truth loads through the evaluator's loader (gt/curves.json).
    let gt = nef_eval::load_ground_truth(out.join("gt"), None).unwrap();
    assert!(!gt.nef.is_empty() && !gt.strict.is_empty());

    // Visible ground-truth points land on bright pixels of the ideal edge maps.
    let renderer = Renderer::new(&scene.object.mesh);
    let pts = scene.object.curves.sample_arc_length(0.01);
    let (mut visible, mut hits) = (0, 0);
    for (view, cam) in loaded.views.iter().zip(&scene.train_cameras) {
        for p in &pts {
            if !renderer.visible(cam, p) {
                continue;
            }
            let uv = cam.project(p).unwrap();
            visible += 1;
            let (i, j) = (uv.x.floor() as u32, uv.y.floor() as u32);
            if i < 64 && j < 64 && view.edge.get(i, j) > 0.5 {
                hits += 1;
            }
        }
    }
    assert!(visible > 500, "{name}: {visible}");
    assert_eq!(
        hits, visible,
        "{name}: every visible GT sample sits on an edge pixel"
    );
    // And the maps are not all edge: most pixels are dark.
    let bright = loaded.views[0]
        .edge
        .data
        .iter()
        .filter(|v| **v > 0.5)
        .count();
    assert!(bright < 64 * 64 / 4, "{bright}");
}

#[test]
fn detector_finds_the_silhouette_and_creases() {
    let obj = nef_synth::build(&builtin("chamfered-block")).unwrap();
    let opts = RenderOptions {
        width: 128,
        height: 128,
        ..RenderOptions::default()
    };
    let cams = opts.train_cameras().unwrap();
    let renderer = Renderer::new(&obj.mesh);
    for cam in cams.iter().step_by(7) {
        let view = renderer.render(cam);
        let edges = detector_edge_map(&view);
        let w = 128usize;
        let (mut boundary, mut found) = (0, 0);
        for j in 1..127 {
            for i in 1..127 {
                let a = view.pixels[j * w + i].alpha;
                let differs = [(1, 0), (0, 1)]
                    .iter()
                    .any(|(di, dj)| view.pixels[(j + dj) * w + i + di].alpha != a);
                if differs {
                    boundary += 1;
                    if edges[j * w + i] > 0.5 {
                        found += 1;
                    }
                }
            }
        }
        assert!(boundary > 50);
        assert_eq!(found, boundary, "silhouette pixels with a strong response");
        // Visible GT creases (inside the silhouette too) get a response.
        let pts = obj.curves.sample_arc_length(0.01);
        let (mut vis, mut ok) = (0, 0);
        for p in &pts {
            if renderer.visible(cam, p) {
                let uv = cam.project(p).unwrap();
                let (i, j) = (uv.x as usize, uv.y as usize);
                vis += 1;
                let best = (j.saturating_sub(1)..(j + 2).min(128))
                    .flat_map(|jj| (i.saturating_sub(1)..(i + 2).min(128)).map(move |ii| (ii, jj)))
                    .map(|(ii, jj)| edges[jj * w + ii])
                    .fold(0.0f32, f32::max);
                if best > 0.3 {
                    ok += 1;
                }
            }
        }
        assert!(
            ok as f64 >= 0.95 * vis as f64,
            "{ok} of {vis} visible GT samples on detected edges"
        );
    }
}

#[test]
fn detector_scene_writes_soft_maps() {
    let tmp = tempfile::tempdir().unwrap();
    let opts = RenderOptions {
        edge_mode: EdgeMode::Detector,
        ..RenderOptions::small(48, 2)
    };
    let s = generate(&builtin("tube"), &opts, &tmp.path().join("tube")).unwrap();
    let loaded = load_scene(&s.dir, &LoadOptions::default()).unwrap();
    let e = &loaded.views[0].edge;
    assert!(e.data.iter().any(|v| *v > 0.9));
    assert!(e.data.iter().any(|v| *v > 0.05 && *v < 0.9), "soft values");
}

#[test]
fn failures_leave_no_half_written_folder() {
    let tmp = tempfile::tempdir().unwrap();
    // Degenerate spec: nothing is created.
    let bad = ObjectSpec::from_json_str(
        r#"{"name": "flat", "shape": {"kind": "box", "size": [1, 1, 0]}}"#,
        "flat.json".as_ref(),
    )
    .unwrap();
    let out = tmp.path().join("flat");
    let e = generate(&bad, &RenderOptions::small(16, 2), &out).unwrap_err();
    assert!(matches!(e, SynthError::BadSpec { .. }), "{e}");
    assert!(!out.exists());
    // Bad options.
    let e = generate(
        &builtin("box"),
        &RenderOptions {
            train_views: 0,
            ..RenderOptions::small(16, 2)
        },
        &out,
    )
    .unwrap_err();
    assert!(e.to_string().contains("train_views"), "{e}");
    // An output folder below a regular file cannot be created: the error names the path.
    let file = tmp.path().join("plain-file");
    std::fs::write(&file, "x").unwrap();
    let out = file.join("scene");
    let e = generate(&builtin("box"), &RenderOptions::small(16, 2), &out).unwrap_err();
    assert!(
        matches!(e, SynthError::Io { .. }) && e.to_string().contains("plain-file"),
        "{e}"
    );
    assert!(hidden_entries(tmp.path()).is_empty());
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
    // The target exists as a file: refused, file untouched.
    let e = generate(&builtin("box"), &RenderOptions::small(16, 2), &file).unwrap_err();
    assert!(e.to_string().contains("not a folder"), "{e}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "x");
    assert!(hidden_entries(tmp.path()).is_empty());
}

#[test]
fn regenerating_replaces_and_cache_reuses() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = builtin("cube");
    let opts = RenderOptions::small(16, 2);
    let out = tmp.path().join("cube");
    generate(&spec, &opts, &out).unwrap();
    std::fs::write(out.join("stale"), "old").unwrap();
    generate(&spec, &opts, &out).unwrap();
    assert!(!out.join("stale").exists());
    assert!(hidden_entries(tmp.path()).is_empty());

    let cache = tmp.path().join("cache");
    let a = generate_cached(&spec, &opts, &cache).unwrap();
    assert!(a.dir.starts_with(&cache) && a.dir.to_string_lossy().contains(&a.hash));
    std::fs::write(a.dir.join("marker"), "kept").unwrap();
    let b = generate_cached(&spec, &opts, &cache).unwrap();
    assert_eq!(a.dir, b.dir);
    assert!(b.dir.join("marker").exists(), "reused, not regenerated");
    let c = generate_cached(&spec, &RenderOptions::small(20, 2), &cache).unwrap();
    assert_ne!(c.dir, a.dir, "other options, other folder");
}

/// Pixels of a render whose step detector response is strong away from the silhouette and
/// from the projected sharp curves (a 4 px margin): facet edges of a curved face.
fn inner_edge_pixels(
    view: &nef_synth::SynthView,
    cam: &nef_geometry::Camera,
    curves: &nef_curves::CurveSet,
) -> usize {
    let (w, h) = (view.width as usize, view.height as usize);
    let img = nef_data::RgbImage {
        width: view.width,
        height: view.height,
        data: view.rgba(),
    };
    let e = nef_data::detect_edges(&img, &nef_data::EdgeDetector::default());
    let opaque_around = |i: usize, j: usize| {
        (j.saturating_sub(4)..(j + 5).min(h)).all(|jj| {
            (i.saturating_sub(4)..(i + 5).min(w)).all(|ii| view.pixels[jj * w + ii].alpha == 1.0)
        })
    };
    let mut near_curve = vec![false; w * h];
    for p in curves.sample_arc_length(0.002) {
        let Some(uv) = cam.project(&p) else { continue };
        let (ci, cj) = (uv.x as isize, uv.y as isize);
        for jj in cj - 4..=cj + 4 {
            for ii in ci - 4..=ci + 4 {
                if (0..w as isize).contains(&ii) && (0..h as isize).contains(&jj) {
                    near_curve[jj as usize * w + ii as usize] = true;
                }
            }
        }
    }
    (0..h)
        .flat_map(|j| (0..w).map(move |i| (i, j)))
        .filter(|&(i, j)| e.data[j * w + i] > 0.3 && opaque_around(i, j) && !near_curve[j * w + i])
        .count()
}

#[test]
fn curved_faces_shade_smoothly_and_creases_stay_sharp() {
    let opts = RenderOptions {
        width: 400,
        height: 400,
        ..RenderOptions::default()
    };
    let cams = opts.train_cameras().unwrap();
    // The side of a cylinder seen from the side: one smooth face, no inner edges, where flat
    // shading shows the facets to a step detector.
    let cyl = nef_synth::build(&builtin("cylinder")).unwrap();
    let (smooth, flat) = (
        Renderer::new(&cyl.mesh),
        Renderer::with_smoothing(&cyl.mesh, 0.0),
    );
    let (mut s, mut f) = (0, 0);
    for cam in cams.iter().step_by(10) {
        let (a, b) = (smooth.render(cam), flat.render(cam));
        s += inner_edge_pixels(&a, cam, &cyl.curves);
        f += inner_edge_pixels(&b, cam, &cyl.curves);
        assert_eq!(
            a.pixels.iter().map(|p| p.alpha).collect::<Vec<_>>(),
            b.pixels.iter().map(|p| p.alpha).collect::<Vec<_>>(),
            "shading changes no coverage"
        );
    }
    eprintln!("cylinder inner edge pixels: smooth {s}, flat {f}");
    assert!(f > 10 * s.max(10), "smooth {s}, flat {f}");
    // Creases of 45 degrees (the chamfers) and more are not smoothed: same render.
    let block = nef_synth::build(&builtin("chamfered-block")).unwrap();
    let (smooth, flat) = (
        Renderer::new(&block.mesh),
        Renderer::with_smoothing(&block.mesh, 0.0),
    );
    for cam in cams.iter().step_by(10) {
        let (a, b) = (smooth.render(cam), flat.render(cam));
        let diff = a
            .pixels
            .iter()
            .zip(&b.pixels)
            .map(|(p, q)| {
                (0..3)
                    .map(|c| (p.color[c] - q.color[c]).abs())
                    .fold(0.0f32, f32::max)
            })
            .fold(0.0f32, f32::max);
        assert!(diff < 1e-5, "{diff}");
    }
}
