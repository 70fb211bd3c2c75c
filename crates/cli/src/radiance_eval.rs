//! `nef radiance eval`: novel-view metrics of a folder of renders (RegNeRF's protocol).

use anyhow::{Context, Result};
use nef_eval::nvs::{IndexMode, evaluate_renders};

use crate::radiance::EvalArgs;

pub fn run(args: &EvalArgs) -> Result<()> {
    let report = evaluate_renders(
        &args.scene,
        &args.renders,
        usize::from(args.views),
        IndexMode::Auto,
    )
    .with_context(|| {
        format!(
            "scoring the renders in {} against {}",
            args.renders.display(),
            args.scene.display()
        )
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{} ({}, {} train views), renders matched by {}",
        report.scene, report.kind, report.n_train, report.renders_matched_by
    );
    let masked = report.mean.psnr_masked.is_some();
    if masked {
        println!(
            "{:<16} {:>8} {:>7} {:>7} {:>8} {:>7} {:>7}",
            "view", "PSNR", "SSIM", "SSIM7", "PSNR-m", "SSIM-m", "SSIM7-m"
        );
    } else {
        println!("{:<16} {:>8} {:>7} {:>7}", "view", "PSNR", "SSIM", "SSIM7");
    }
    let opt = |x: Option<f64>, p: usize| x.map_or_else(|| "-".to_string(), |v| format!("{v:.p$}"));
    // One line per view, then the means: label, PSNR, both SSIMs, the masked three.
    let row = |label: &str, v: [f64; 3], m: [Option<f64>; 3]| {
        print!("{label:<16} {:>8.3} {:>7.4} {:>7.4}", v[0], v[1], v[2]);
        if masked {
            print!(
                " {:>8} {:>7} {:>7}",
                opt(m[0], 3),
                opt(m[1], 4),
                opt(m[2], 4)
            );
        }
        println!();
    };
    for r in &report.per_image {
        row(
            &r.gt,
            [r.psnr, r.ssim, r.ssim_skimage7],
            [r.psnr_masked, r.ssim_masked, r.ssim_skimage7_masked],
        );
    }
    let m = &report.mean;
    row(
        "mean",
        [m.psnr, m.ssim, m.ssim_skimage7],
        [m.psnr_masked, m.ssim_masked, m.ssim_skimage7_masked],
    );
    Ok(())
}
