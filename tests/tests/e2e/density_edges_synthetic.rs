//! 3D density-gradient edges end to end: a radiance field trained on nef-synth's NeuS/IDR
//! scene (cylinder on a block, 9 views), its density's surface points and creases, and the
//! curves fitted to the creases, scored against the object's own sharp curves in the
//! capture's world frame.

use nef_eval::{GroundTruth, Protocols, evaluate_curves, evaluate_points};
use nef_field::RadianceCheckpoint;
use nef_pipeline::density_edges::{DensityEdgeConfig, density_edges};
use nef_pipeline::radiance::{RadianceMeta, RadianceRunConfig, radiance_recipe, radiance_train};
use nef_points::{Method, SurfaceConfig};
use nef_synth::{RadianceSceneSpec, build, builtin_objects, write_radiance_scene};

#[test]
fn creases_of_a_trained_radiance_field_are_the_objects_edges() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("neus");
    let spec = RadianceSceneSpec {
        // Reduced by 4 as DTU's images, to 100x75.
        width: 400,
        height: 300,
        ..RadianceSceneSpec::neus()
    };
    write_radiance_scene(&spec, &scene).unwrap();
    let loaded = nef_data::radiance::load_radiance_scene(
        &scene,
        &nef_data::radiance::RadianceOptions {
            n_train: 9,
            downsample: None,
        },
    )
    .unwrap();
    let mut recipe = radiance_recipe(&loaded, true, 0);
    recipe.steps = 1000;
    recipe.patches = 512;
    let report = radiance_train(
        &RadianceRunConfig {
            scene: scene.clone(),
            n_train: 9,
            out: dir.path().join("run"),
            edge_reg: true,
            steps: None,
            recipe: Some(recipe),
            seed: 0,
        },
        &mut |_| {},
    )
    .unwrap();
    let ckpt = RadianceCheckpoint::<RadianceMeta>::load(&report.field).unwrap();
    let object = builtin_objects()
        .into_iter()
        .find(|o| o.name == spec.object)
        .unwrap();
    let gt = GroundTruth::from_curves(&build(&object).unwrap().curves);
    let gt_points = nef_eval::sample_curves_strict(&build(&object).unwrap().curves);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    for method in [Method::Canny, Method::Log, Method::Sobel] {
        let out = density_edges(
            &ckpt,
            &DensityEdgeConfig {
                surface: SurfaceConfig {
                    resolution: 128,
                    ..SurfaceConfig::with_method(method)
                },
                ..Default::default()
            },
        )
        .unwrap();
        assert!(out.report.world, "the NeuS scale_mat maps the points out");
        // Points lie in the object's frame (the unit cube), not NeuS's unit sphere.
        let inside = out
            .surface
            .points
            .iter()
            .filter(|p| (0..3).all(|a| (-0.1..=1.1).contains(&p[a])))
            .count();
        assert!(
            inside * 2 > out.surface.len(),
            "{method}: {inside} of {} in the cube",
            out.surface.len()
        );
        // The creases are the surface points nearest the object's sharp curves.
        let (d_surface, _) = nef_eval::bidirectional_distances(&out.surface.points, &gt_points);
        let (d_creases, _) = nef_eval::bidirectional_distances(&out.creases.points, &gt_points);
        let (m_surface, m_creases) = (median(d_surface), median(d_creases));
        eprintln!(
            "{method}: median distance to the GT curves: surface {m_surface:.4}, creases {m_creases:.4}"
        );
        // Measured: Canny 0.065 against 0.124, LoG 0.054 / 0.079, Sobel (a thick shell)
        // 0.062 / 0.074.
        let ratio = if method == Method::Sobel { 0.95 } else { 0.8 };
        assert!(
            m_creases < ratio * m_surface,
            "{method}: creases {m_creases} vs surface {m_surface}"
        );
        let points = evaluate_points(&out.creases.points, &gt, Protocols::Both);
        let pn = points.nef.unwrap();
        let ps = points.strict.unwrap();
        let curves = out.curves.as_ref().expect("curves");
        let e = evaluate_curves(curves, &gt, Protocols::Both);
        let (cn, cs) = (e.nef.unwrap(), e.strict.unwrap());
        eprintln!(
            "{method}: {} surface, {} creases (CD {:.4}, P {:.3} R {:.3}, acc {:.2} comp {:.2}); \
             {} curves: CD {:.4} F {:.3} (P {:.3} R {:.3}), acc {:.2} comp {:.2}, F@0.02 {:.1}",
            out.surface.len(),
            out.creases.len(),
            pn.chamfer,
            pn.precision,
            pn.recall,
            ps.accuracy,
            ps.completeness,
            curves.curves.len(),
            cn.chamfer,
            cn.fscore,
            cn.precision,
            cn.recall,
            cs.accuracy,
            cs.completeness,
            cs.thresholds
                .iter()
                .find(|t| (t.threshold - 0.02).abs() < 1e-9)
                .map_or(f64::NAN, |t| t.fscore),
        );
        // Measured (9 views of 100x75, a 41^3 grid, 1000 steps): Canny's 23 curves F 0.23,
        // recall 0.29 at 0.02; the field's edges are rounded by its coarse grid and its
        // faces are bumpy, which the crease measure takes for creases.
        if method == Method::Canny {
            assert!(cn.recall > 0.15 && cn.fscore > 0.15, "Canny curves {cn:?}");
        }
    }
}
