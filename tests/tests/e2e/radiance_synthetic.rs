//! Radiance fields end to end on nef-synth scenes written in the LLFF and NeuS/IDR layouts:
//! train on RegNeRF's 3-view split, render the held-out views, score them with the
//! novel-view protocol.

use nef_data::radiance::RadianceLayout;
use nef_eval::nvs::{IndexMode, evaluate_renders};
use nef_pipeline::radiance::{
    RadianceRunConfig, RenderSplit, radiance_recipe, radiance_render, radiance_train,
};
use nef_synth::{RadianceSceneSpec, write_radiance_scene};

/// The scores of the train views' mean colour painted over every test view: what a field
/// must beat.
fn mean_colour_baseline(
    dir: &std::path::Path,
    scene: &std::path::Path,
) -> nef_eval::nvs::NvsReport {
    let loaded = nef_data::radiance::load_radiance_scene(scene, &Default::default()).unwrap();
    let mut mean = [0.0f64; 3];
    let mut n = 0.0;
    for v in loaded.train_views() {
        for p in &v.rgb {
            for a in 0..3 {
                mean[a] += f64::from(p[a]);
            }
            n += 1.0;
        }
    }
    let px = mean.map(|m| (m / n * 255.0).round() as u8);
    let out = dir.join("baseline");
    std::fs::create_dir_all(&out).unwrap();
    for v in loaded.test_views() {
        let (w, h) = (v.intrinsics.width, v.intrinsics.height);
        let img = image::RgbImage::from_pixel(w, h, image::Rgb(px));
        img.save(out.join(&v.name)).unwrap();
    }
    evaluate_renders(scene, &out, 3, IndexMode::Auto).unwrap()
}

/// Trains with a short schedule and scores the held-out views.
fn train_and_score(
    dir: &std::path::Path,
    scene: &std::path::Path,
    edge_reg: bool,
    steps: usize,
) -> nef_eval::nvs::NvsReport {
    let loaded = nef_data::radiance::load_radiance_scene(scene, &Default::default()).unwrap();
    let mut recipe = radiance_recipe(&loaded, edge_reg, 0);
    recipe.steps = steps;
    recipe.patches = 256;
    let out = dir.join(if edge_reg { "edge" } else { "plain" });
    let report = radiance_train(
        &RadianceRunConfig {
            scene: scene.to_path_buf(),
            n_train: 3,
            out: out.clone(),
            edge_reg,
            steps: None,
            recipe: Some(recipe),
            seed: 0,
        },
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(report.train.len(), 3);
    let renders = out.join("test");
    let done = radiance_render(&report.field, RenderSplit::Test, &renders).unwrap();
    assert_eq!(done.len(), report.test.len());
    for d in &done {
        assert!(renders.join("depth").join(&d.name).is_file());
        assert!(renders.join("normal").join(&d.name).is_file());
    }
    evaluate_renders(scene, &renders, 3, IndexMode::Auto).unwrap()
}

#[test]
fn llff_layout_trains_renders_and_scores_held_out_views() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("llff");
    let spec = RadianceSceneSpec {
        width: 96,
        height: 72,
        ..RadianceSceneSpec::llff()
    };
    write_radiance_scene(&spec, &scene).unwrap();
    let r = train_and_score(dir.path(), &scene, true, 600);
    assert_eq!(r.kind, "llff");
    assert_eq!(r.test, ["image000.png", "image008.png", "image016.png"]);
    let base = mean_colour_baseline(dir.path(), &scene);
    // The floor and wall are checkered in two close shades, so the mean colour already
    // scores 17.4 dB. Measured: 19.8 dB (600 steps of 256 patches, a 32x24x97 grid).
    assert!(
        r.mean.psnr > base.mean.psnr + 1.5,
        "held-out PSNR {} (mean colour {})",
        r.mean.psnr,
        base.mean.psnr
    );
    assert!(
        r.mean.ssim > base.mean.ssim,
        "held-out SSIM {} (mean colour {})",
        r.mean.ssim,
        base.mean.ssim
    );
}

#[test]
fn neus_layout_gets_the_masked_dtu_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("neus");
    let spec = RadianceSceneSpec {
        // Reduced by 4 as DTU's images, to 64x48.
        width: 256,
        height: 192,
        layout: RadianceLayout::NeusIdr,
        ..RadianceSceneSpec::neus()
    };
    write_radiance_scene(&spec, &scene).unwrap();
    let r = train_and_score(dir.path(), &scene, true, 600);
    assert_eq!(r.kind, "dtu");
    assert_eq!(r.per_image.len(), 25);
    let masked = r.mean.psnr_masked.expect("DTU scores the masked PSNR");
    let base = mean_colour_baseline(dir.path(), &scene);
    let base_masked = base.mean.psnr_masked.unwrap();
    // Three neighbouring views of 49 see one side of the object; the held-out views from
    // all around are what the protocol measures. Measured: 15.5 dB (600 steps of 256
    // patches, a 33^3 grid).
    assert!(
        masked.is_finite() && masked > 11.0 && masked > base_masked + 2.0,
        "masked PSNR {masked} (mean colour {base_masked})"
    );
    assert!(
        r.mean
            .ssim_masked
            .is_some_and(|s| s > base.mean.ssim_masked.unwrap())
    );
}
