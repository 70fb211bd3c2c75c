//! Trains the voxel field on an ABC-NEF object, extracts threshold-0.7 points and scores them.
//! `cargo run --release -p nef-render --example train_abc -- DIR [steps] [json overrides]`
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::PathBuf;

use nef_data::{LoadOptions, load_scene};
use nef_eval::{Protocols, evaluate_points, load_ground_truth};
use nef_field::{VoxelConfig, VoxelField};
use nef_render::{TrainConfig, extract_points, train};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(&args[1]);
    let mut cfg = TrainConfig::voxel();
    if let Some(s) = args.get(2) {
        cfg.steps = Some(s.parse().unwrap());
    }
    if let Some(o) = args.get(3) {
        let mut v = serde_json::to_value(&cfg).unwrap();
        let o: serde_json::Value = serde_json::from_str(o).unwrap();
        merge(&mut v, &o);
        cfg = serde_json::from_value(v).unwrap();
    }
    let t = std::time::Instant::now();
    let scene = load_scene(
        &dir,
        &LoadOptions {
            resolution: Some(400),
            ..Default::default()
        },
    )
    .unwrap();
    eprintln!("load {:.1}s", t.elapsed().as_secs_f64());
    let b = scene.bounds;
    let res0 = std::env::var("RES0")
        .ok()
        .map_or(64, |s| s.parse().unwrap());
    let mut field = VoxelField::new(VoxelConfig {
        resolution: res0,
        min: [b.min.x as f32, b.min.y as f32, b.min.z as f32],
        max: [b.max.x as f32, b.max.y as f32, b.max.z as f32],
        init_edge_logit: std::env::var("INIT")
            .ok()
            .map_or(0.0, |s| s.parse().unwrap()),
        init_gray_logit: 0.0,
    })
    .unwrap();
    if std::env::var("DIAG").is_ok() {
        let gt = load_ground_truth(&dir.join("gt"), None).unwrap();
        for frac in [0.2f32, 0.3, 0.4, 0.5, 0.6] {
            for dil in [0u32, 1, 2] {
                let g = nef_render::OccupancyGrid::from_backprojection(
                    &scene,
                    &nef_render::BackProjection {
                        resolution: 128,
                        edge_threshold: 0.3,
                        dilate_px: dil,
                        min_view_fraction: frac,
                    },
                );
                let inside = gt
                    .strict
                    .iter()
                    .filter(|p| g.occupied(&[p.x as f32, p.y as f32, p.z as f32]))
                    .count();
                eprintln!(
                    "frac {frac} dil {dil}: occupied {} GT inside {:.3}",
                    g.count(),
                    inside as f64 / gt.strict.len() as f64
                );
            }
        }
        return;
    }
    if let Ok(kind) = std::env::var("FIELD") {
        // Rays per second (and quality) of the other field kinds, for docs/field-training.md.
        let b = scene.bounds;
        let (min, max) = (
            [b.min.x as f32, b.min.y as f32, b.min.z as f32],
            [b.max.x as f32, b.max.y as f32, b.max.z as f32],
        );
        cfg.upsample.clear();
        let t = std::time::Instant::now();
        let (rep, pts) = if kind == "mlp" {
            cfg = TrainConfig {
                steps: cfg.steps,
                ..TrainConfig::reference_mlp()
            };
            let mut f = nef_field::NefMlp::paper(0);
            let rep = train(&scene, &mut f, &cfg, |_| {}).unwrap();
            let pts = extract_points(&f, &scene.bounds, 64, 0.7);
            (rep, pts)
        } else {
            cfg.lr = 1e-2;
            cfg.batch_rays = 2048;
            let mut f = nef_field::HashGridField::new(
                nef_field::HashGridConfig {
                    min,
                    max,
                    ..Default::default()
                },
                0,
            )
            .unwrap();
            let rep = train(&scene, &mut f, &cfg, |p| {
                if p.step % 50 == 0 {
                    eprintln!(
                        "  step {} {:.1}s loss {:.5} {:.0} rays/s",
                        p.step, p.seconds, p.loss, p.rays_per_second
                    )
                }
            })
            .unwrap();
            let cfgx = nef_points::ExtractConfig {
                refine: None,
                thin: 0.0,
                ..Default::default()
            };
            let pts = nef_points::extract(&f, &scene.bounds, &cfgx, None)
                .map(|o| o.cloud.points)
                .unwrap_or_default();
            (rep, pts)
        };
        eprintln!(
            "{kind}: {} steps {:.1}s {:.0} rays/s loss {:?} (total {:.1}s)",
            rep.steps,
            rep.seconds,
            rep.rays_per_second,
            rep.final_loss(),
            t.elapsed().as_secs_f64()
        );
        let gt = load_ground_truth(&dir.join("gt"), None).unwrap();
        if !pts.is_empty() {
            report(&kind, &pts, &gt);
        }
        return;
    }
    let rep = train(&scene, &mut field, &cfg, |p| {
        if p.step % 50 == 0 {
            eprintln!(
                "  step {} {:.1}s loss {:.5} {:.0} rays/s",
                p.step, p.seconds, p.loss, p.rays_per_second
            );
        }
    })
    .unwrap();
    for r in rep.curve.iter().step_by((rep.curve.len() / 15).max(1)) {
        eprintln!(
            "step {:5} {:6.1}s loss {:.5} wmse {:.5} cons {:.5} sp {:.4} beta {:.4} spr {:.1}",
            r.step, r.seconds, r.loss, r.wmse, r.consistency, r.sparsity, r.beta, r.samples_per_ray
        );
    }
    eprintln!(
        "trained {} steps in {:.1}s (setup {:.1}s), {:.0} rays/s, occupied {:?}",
        rep.steps, rep.seconds, rep.setup_seconds, rep.rays_per_second, rep.occupied_cells
    );
    let gt = load_ground_truth(&dir.join("gt"), None).unwrap();
    let n: usize = std::env::var("EXTRACT")
        .ok()
        .map_or(256, |s| s.parse().unwrap());
    let thr: f32 = std::env::var("THR")
        .ok()
        .map_or(0.7, |s| s.parse().unwrap());
    let plain = extract_points(&field, &scene.bounds, n, thr);
    report("plain", &plain, &gt);
    for (name, refine) in [
        ("points-plain", None),
        ("points-refined", Some(nef_points::RefineConfig::default())),
    ] {
        let cfg = nef_points::ExtractConfig {
            resolution: n,
            density_threshold: thr,
            refine,
            thin: if name == "points-plain" { 0.0 } else { 0.5 },
            ..Default::default()
        };
        let out = nef_points::extract(&field, &scene.bounds, &cfg, None).unwrap();
        report(name, &out.cloud.points, &gt);
    }
    let ck = nef_field::FieldCheckpoint::of(&field, serde_json::Value::Null);
    ck.save(std::path::Path::new("/tmp/field_last.nef"))
        .unwrap();
}

fn report(name: &str, pts: &[nef_geometry::Point3<f64>], gt: &nef_eval::GroundTruth) {
    let e = evaluate_points(pts, gt, Protocols::Both);
    let nm = e.nef.unwrap();
    let s = e.strict.unwrap();
    println!(
        "{name}: points {} | NEF CD {:.5} P {:.4} R {:.4} F {:.4} IoU {:.4} | strict acc {:.2} comp {:.2} F {:?}",
        pts.len(),
        nm.chamfer,
        nm.precision,
        nm.recall,
        nm.fscore,
        nm.iou,
        s.accuracy,
        s.completeness,
        s.thresholds
            .iter()
            .map(|t| (t.fscore * 10.0).round() / 10.0)
            .collect::<Vec<_>>()
    );
}

fn merge(a: &mut serde_json::Value, b: &serde_json::Value) {
    match (a, b) {
        (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
            for (k, v) in b {
                merge(a.entry(k.clone()).or_insert(serde_json::Value::Null), v);
            }
        }
        (a, b) => *a = b.clone(),
    }
}
