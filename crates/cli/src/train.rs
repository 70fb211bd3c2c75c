//! `nef train`: fit an edge-density field to a scene's edge maps.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use nef_data::{EdgeMaps, LoadOptions, Scene, Split, load_scene};
use nef_field::{HashGridConfig, HashGridField, NefMlp, NefMlpConfig};
use nef_render::{
    Progress, SamplerConfig, TrainConfig, TrainReport, Trainable, build_sampler,
    default_voxel_field, render_view, train, write_gray_png,
};

/// Field kinds `nef train` can fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FieldKind {
    /// Dense voxel grid, coarse-to-fine 64^3 -> 256^3 (fast; the default).
    Voxel,
    /// Multi-resolution hash grid with a small MLP.
    Hashgrid,
    /// The paper's MLP (slow on a CPU: for comparison).
    Mlp,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("budget").args(["steps", "seconds"])))]
pub struct TrainArgs {
    /// Scene folder (ABC-NEF / NeRF layout or EMAP layout).
    #[arg(long, value_name = "DIR")]
    pub scene: PathBuf,
    /// Output folder: field.nef, train.json and PNG renders of a validation view.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Which field to fit.
    #[arg(long, value_enum, default_value_t = FieldKind::Voxel)]
    pub field: FieldKind,
    /// Number of training steps (default: the field's recipe).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Time budget in seconds, instead of a step count.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Width the edge maps are resized to.
    #[arg(long, default_value_t = 400)]
    pub resolution: u32,
    /// Where the edge maps come from.
    #[arg(long, value_enum, default_value_t = crate::EdgesArg::Auto)]
    pub edges: crate::EdgesArg,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the training report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &TrainArgs, quiet: bool) -> Result<()> {
    if args.resolution == 0 {
        bail!("--resolution must be at least 1 pixel");
    }
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--seconds must be a positive number, got {s}");
    }
    if args.steps == Some(0) {
        bail!("--steps must be at least 1");
    }
    let opts = LoadOptions {
        resolution: Some(args.resolution),
        edges: args.edges.maps(),
        ..LoadOptions::default()
    };
    let scene = load_scene(&args.scene, &opts)
        .with_context(|| format!("loading the scene {}", args.scene.display()))?;
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating the output folder {}", args.output.display()))?;
    let b = &scene.bounds;
    let (min, max) = (
        [b.min.x as f32, b.min.y as f32, b.min.z as f32],
        [b.max.x as f32, b.max.y as f32, b.max.z as f32],
    );
    let mut config = match args.field {
        FieldKind::Voxel => TrainConfig::voxel(),
        FieldKind::Hashgrid => TrainConfig {
            lr: 1e-2,
            lr_schedule: nef_render::LrSchedule::Exponential { final_ratio: 0.1 },
            upsample: Vec::new(),
            batch_rays: 2048,
            ..TrainConfig::voxel()
        },
        FieldKind::Mlp => TrainConfig::reference_mlp(),
    };
    if args.steps.is_some() || args.seconds.is_some() {
        config.steps = args.steps;
        config.seconds = args.seconds;
    }
    config.seed = args.seed;
    config.checkpoint_path = Some(args.output.join("field.nef"));
    match args.field {
        FieldKind::Voxel => {
            let mut f = default_voxel_field(&scene)?;
            finish(&scene, &mut f, &config, args, quiet)
        }
        FieldKind::Hashgrid => {
            let mut f = HashGridField::new(
                HashGridConfig {
                    min,
                    max,
                    ..HashGridConfig::default()
                },
                args.seed,
            )?;
            finish(&scene, &mut f, &config, args, quiet)
        }
        FieldKind::Mlp => {
            let mut f = NefMlp::new(NefMlpConfig::paper(), args.seed)?;
            finish(&scene, &mut f, &config, args, quiet)
        }
    }
}

fn finish<F: Trainable>(
    scene: &Scene,
    field: &mut F,
    config: &TrainConfig,
    args: &TrainArgs,
    quiet: bool,
) -> Result<()> {
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(1000)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} training [{elapsed_precise}] {bar:30} {percent:>3}% {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let report = train(scene, field, config, |p: &Progress| {
        bar.set_position((p.fraction * 1000.0) as u64);
        if p.step % 5 == 1 {
            bar.set_message(format!(
                "step {} loss {:.5} {:.0} rays/s",
                p.step, p.loss, p.rays_per_second
            ));
        }
    })
    .context("training failed")?;
    bar.finish_and_clear();
    let json_path = args.output.join("train.json");
    report.write_json(&json_path)?;
    render_validation(
        scene,
        field,
        config,
        &report,
        &args.output,
        args.edges.maps(),
    )?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "trained {} ({} parameters): {} steps in {:.1} s, {:.0} rays/s, final loss {:.5}",
            report.field,
            report.num_params,
            report.steps,
            report.seconds,
            report.rays_per_second,
            report.final_loss().unwrap_or(f32::NAN)
        );
        println!(
            "wrote {}, {} and val_*.png",
            args.output.join("field.nef").display(),
            json_path.display()
        );
    }
    Ok(())
}

/// Renders the first validation view (or the first training view when the scene has no
/// validation split): predicted edge map, depth map and the target.
fn render_validation<F: Trainable>(
    scene: &Scene,
    field: &F,
    config: &TrainConfig,
    report: &TrainReport,
    out: &Path,
    edges: EdgeMaps,
) -> Result<()> {
    let val = load_scene(
        &scene.root,
        &LoadOptions {
            resolution: scene.views.first().map(|v| v.edge.width),
            split: Split::Val,
            // The target shown is made the way the training maps were.
            edges,
            ..LoadOptions::default()
        },
    )
    .ok();
    let view = match val.as_ref().and_then(|s| s.views.first()) {
        Some(v) => v,
        None => scene
            .views
            .first()
            .context("the scene has no views to render")?,
    };
    let sampler_cfg = match config.sampler {
        SamplerConfig::Occupancy { .. } => config.sampler.clone(),
        SamplerConfig::Stratified { .. } => SamplerConfig::Stratified { n: 256 },
    };
    let (sampler, _) = build_sampler(scene, &sampler_cfg);
    let r = render_view(
        field,
        report.beta,
        &view.camera,
        &scene.bounds,
        scene.near as f32,
        scene.far as f32,
        sampler.as_ref(),
    );
    r.write_pngs(out, "val_", scene.near as f32, scene.far as f32)?;
    write_gray_png(
        &out.join("val_target.png"),
        view.edge.width,
        view.edge.height,
        &view.edge.data,
    )?;
    Ok(())
}
