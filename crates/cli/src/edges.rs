//! `nef edges`: the 2D edge maps a reconstruction would train on, as PNGs.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use nef_data::load_scene;

use crate::common::SceneArgs;

#[derive(Debug, Args)]
pub struct EdgesArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Output folder: one grey PNG per view, named as the view.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
}

pub fn run(args: &EdgesArgs) -> Result<()> {
    args.scene.validate()?;
    let scene = load_scene(&args.scene.scene, &args.scene.load_options())
        .with_context(|| format!("loading the scene {}", args.scene.scene.display()))?;
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    for v in &scene.views {
        v.edge.to_png(args.output.join(format!("{}.png", v.name)))?;
    }
    println!(
        "{} edge maps ({:?}: {}) in {}",
        scene.views.len(),
        scene.edge_origin,
        scene.edge_reason,
        args.output.display()
    );
    if let Some(c) = &scene.capture {
        println!(
            "region of interest {:?} to {:?} ({:?}), scale {}",
            c.roi.min.coords.as_slice(),
            c.roi.max.coords.as_slice(),
            c.roi_source,
            c.to_train.scale
        );
    }
    Ok(())
}
