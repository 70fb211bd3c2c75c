//! `nef train`: fit an edge-density field to a scene's edge maps.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use nef_data::{LoadOptions, Scene, Split, load_scene};
use nef_field::AnyField;
use nef_render::{
    Progress, TrainReport, field_for_scene, render_sampler, render_view, train, write_gray_png,
};

use crate::common::{EdgesArg, RunArgs};

/// The resumable training state, in the output folder while `nef train` runs.
const STATE_FILE: &str = ".train-state";

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Output folder: field.nef, train.json and PNG renders of a validation view.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Print the training report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &TrainArgs, quiet: bool) -> Result<()> {
    args.run.validate()?;
    let opts = args.run.scene.load_options();
    let scene = load_scene(&args.run.scene.scene, &opts)
        .with_context(|| format!("loading the scene {}", args.run.scene.scene.display()))?;
    scene.require_views(nef_data::MIN_VIEWS)?;
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating the output folder {}", args.output.display()))?;
    // One run per output folder; the lock goes with the process, even when it is killed.
    let _lock = nef_io::OutputLock::acquire(&args.output)?;
    let mut config = args.run.train_config();
    config.checkpoint_path = Some(args.output.join("field.nef"));
    let state_path = args.output.join(STATE_FILE);
    config.state_path = Some(state_path.clone());
    config.resume = args.run.resume;
    let mut field = field_for_scene(args.run.training.field, &scene, args.run.training.seed)?;

    let bar = crate::common::training_bar(quiet);
    let trained = train(&scene, &mut field, &config, |p: &Progress| {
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
    let report = &trained.report;
    let json_path = args.output.join("train.json");
    report.write_json(&json_path)?;
    // Done: nothing is left to resume.
    std::fs::remove_file(&state_path)
        .with_context(|| format!("removing {}", state_path.display()))?;
    let sampler = render_sampler(&config.sampler, trained.occupancy.clone(), 256);
    render_validation(
        &scene,
        &field,
        report,
        sampler.as_ref(),
        &args.output,
        args.run.scene.edges,
    )?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(report)?);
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
fn render_validation(
    scene: &Scene,
    field: &AnyField,
    report: &TrainReport,
    sampler: &dyn nef_render::Sampler,
    out: &Path,
    edges: EdgesArg,
) -> Result<()> {
    let val = load_scene(
        &scene.root,
        &LoadOptions {
            resolution: scene.views.first().map(|v| v.edge.width),
            split: Split::Val,
            // The target shown is made the way the training maps were.
            edges: edges.maps(),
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
    let r = render_view(
        field,
        report.beta,
        &view.camera,
        &scene.bounds,
        scene.near as f32,
        scene.far as f32,
        sampler,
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
