//! `nef radiance`: radiance fields from a few photographs (EdgeNeRF): train, render, eval.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use nef_pipeline::radiance::{RadianceRunConfig, RenderSplit, radiance_render, radiance_train};
use nef_render::Progress;

#[derive(Debug, Args)]
pub struct RadianceArgs {
    #[command(subcommand)]
    pub command: RadianceCommand,
}

#[derive(Debug, Subcommand)]
pub enum RadianceCommand {
    /// Train a radiance field on a scene's sparse train split (LLFF or NeuS/IDR layout).
    Train(TrainArgs),
    /// Render a split's views of a trained field: colour, depth and normal PNGs.
    Render(RenderArgs),
    /// Score renders of the test views: PSNR, SSIM (RegNeRF's and scikit-image's), masked for DTU.
    Eval(EvalArgs),
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Scene folder: LLFF (poses_bounds.npy, images_8/) or NeuS/IDR (cameras.npz, image/, mask/).
    #[arg(long, value_name = "DIR")]
    pub scene: PathBuf,
    /// Train views of RegNeRF's split.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=9))]
    pub views: u8,
    /// Output folder: field.nef, train.json, report.json.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Turn EdgeNeRF's edge-gated depth and normal smoothing off (the ablation).
    #[arg(long)]
    pub no_edge_reg: bool,
    /// Optimisation steps (default: the recipe's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seed of the patch draws and jitter.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train with the settings in this JSON file (grid, schedule, losses) instead of the
    /// scene's recipe; `--print-recipe` writes the recipe to start from.
    #[arg(long, value_name = "FILE")]
    pub recipe: Option<PathBuf>,
    /// Print the scene's recipe as JSON and exit.
    #[arg(long)]
    pub print_recipe: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SplitArg {
    Test,
    Train,
    All,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A radiance field written by `nef radiance train`.
    #[arg(long, value_name = "FILE")]
    pub field: PathBuf,
    /// Which views.
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    pub split: SplitArg,
    /// Output folder: <view>.png, depth/<view>.png, normal/<view>.png.
    #[arg(short, long, value_name = "DIR")]
    pub output: PathBuf,
    /// Print what was rendered as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Scene folder (its test views are the ground truth).
    #[arg(long, value_name = "DIR")]
    pub scene: PathBuf,
    /// Folder of renders, named as the test images or by an index.
    #[arg(long, value_name = "DIR")]
    pub renders: PathBuf,
    /// Train views of the split (sets which views are held out only for DTU).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=9))]
    pub views: u8,
    /// Print the full report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &RadianceArgs, quiet: bool) -> Result<()> {
    match &args.command {
        RadianceCommand::Train(a) => train(a, quiet),
        RadianceCommand::Render(a) => render(a),
        RadianceCommand::Eval(a) => crate::radiance_eval::run(a),
    }
}

fn train(args: &TrainArgs, quiet: bool) -> Result<()> {
    if args.print_recipe {
        let scene = nef_data::radiance::load_radiance_scene(
            &args.scene,
            &nef_data::radiance::RadianceOptions {
                n_train: usize::from(args.views),
                downsample: None,
            },
        )
        .with_context(|| format!("loading {}", args.scene.display()))?;
        let recipe = nef_pipeline::radiance::radiance_recipe(&scene, !args.no_edge_reg, args.seed);
        println!("{}", serde_json::to_string_pretty(&recipe)?);
        return Ok(());
    }
    let recipe = match &args.recipe {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading the recipe {}", p.display()))?;
            Some(
                serde_json::from_str(&text)
                    .with_context(|| format!("{}: not a radiance training recipe", p.display()))?,
            )
        }
        None => None,
    };
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating the output folder {}", args.output.display()))?;
    let _lock = nef_io::OutputLock::acquire(&args.output)?;
    let bar = crate::common::training_bar(quiet);
    let cfg = RadianceRunConfig {
        scene: args.scene.clone(),
        n_train: usize::from(args.views),
        out: args.output.clone(),
        edge_reg: !args.no_edge_reg,
        steps: args.steps,
        recipe,
        seed: args.seed,
    };
    let report = radiance_train(&cfg, &mut |p: &Progress| {
        bar.set_position((p.fraction * 1000.0) as u64);
        bar.set_message(format!(
            "step {} train PSNR {:.2} {:.0} rays/s",
            p.step,
            -10.0 * p.loss.max(1e-12).log10(),
            p.rays_per_second
        ));
    })
    .with_context(|| format!("training a radiance field on {}", args.scene.display()))?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "trained on {} ({} train views): {:.1} s load, {:.1} s training, {:.0} rays/s, \
             {:.1} samples/ray, train PSNR {:.2}; edge pixels {:.1} %",
            args.scene.display(),
            report.train.len(),
            report.load_seconds,
            report.train_seconds,
            report.rays_per_second,
            report.samples_per_ray,
            report.train_psnr,
            100.0 * report.edge_fraction
        );
        println!(
            "wrote {}; render the test views with: nef radiance render --field {} -o DIR",
            report.field.display(),
            report.field.display()
        );
    }
    Ok(())
}

fn render(args: &RenderArgs) -> Result<()> {
    let split = match args.split {
        SplitArg::Test => RenderSplit::Test,
        SplitArg::Train => RenderSplit::Train,
        SplitArg::All => RenderSplit::All,
    };
    let done = radiance_render(&args.field, split, &args.output)
        .with_context(|| format!("rendering {}", args.field.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&done)?);
    } else {
        let secs: f64 = done.iter().map(|d| d.seconds).sum();
        println!(
            "rendered {} views in {:.1} s into {}",
            done.len(),
            secs,
            args.output.display()
        );
    }
    Ok(())
}
