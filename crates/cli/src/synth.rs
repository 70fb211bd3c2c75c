//! `nef synth`: generate synthetic benchmark scenes (cached).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Suite file listing the objects.
    #[arg(
        long,
        value_name = "FILE",
        default_value = "datasets/synthetic/suite.json"
    )]
    pub suite: PathBuf,
    /// Cache folder for the generated scenes.
    #[arg(long, value_name = "DIR", default_value = ".cache/synthetic")]
    pub cache: PathBuf,
    /// Only objects whose name contains this.
    #[arg(long)]
    pub filter: Option<String>,
    /// Print the generated scenes as JSON (`[{"name", "dir", "line_only"}]`).
    #[arg(long)]
    pub json: bool,
    /// Instead of the suite, write one photographs-like scene for radiance fields in this
    /// layout (`llff`: 20 forward-facing views; `neus`: 49 views around the object with masks)
    /// into `--output`.
    #[arg(long, value_enum, value_name = "LAYOUT", requires = "output")]
    pub radiance: Option<RadianceLayoutArg>,
    /// Instead of the suite, write the first suite object (or the first whose name contains
    /// `--filter`) as a photo capture in this layout into `--output`: opaque photographs over
    /// random backgrounds, cameras in a world frame of their own, ground truth in that frame
    /// (`gt/curves.json`). `nef reconstruct --scene DIR` runs on it.
    #[arg(
        long,
        value_enum,
        value_name = "LAYOUT",
        requires = "output",
        conflicts_with = "radiance"
    )]
    pub capture: Option<CaptureLayoutArg>,
    /// The radiance scene's or the capture's folder.
    #[arg(short, long, value_name = "DIR")]
    pub output: Option<PathBuf>,
    /// The radiance scene's image size (default: LLFF 504x378, NeuS 400x300).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum RadianceLayoutArg {
    Llff,
    Neus,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CaptureLayoutArg {
    /// A COLMAP text model in `sparse/0/`.
    ColmapText,
    /// A COLMAP binary model in `sparse/0/`.
    ColmapBinary,
    /// instant-ngp / nerfstudio `transforms.json`.
    Transforms,
    /// `cameras/NNN.projmatrix`.
    Projmatrix,
    /// NeuS / IDR `cameras.npz` with the object masks in `mask/`.
    Neus,
}

fn write_capture(args: &SynthArgs, layout: CaptureLayoutArg, out: &std::path::Path) -> Result<()> {
    let suite = nef_synth::Suite::read(&args.suite)
        .with_context(|| format!("reading the suite {}", args.suite.display()))?;
    suite.check()?;
    let entry = suite
        .objects
        .iter()
        .find(|e| {
            args.filter
                .as_ref()
                .is_none_or(|f| e.spec.name.contains(f.as_str()))
        })
        .with_context(|| {
            format!(
                "no object of {} matches --filter {:?}",
                args.suite.display(),
                args.filter.as_deref().unwrap_or_default()
            )
        })?;
    let g = nef_synth::generate_cached(&entry.spec, &suite.render, &args.cache)
        .with_context(|| format!("generating {}", entry.spec.name))?;
    let layout = match layout {
        CaptureLayoutArg::ColmapText => nef_synth::CaptureLayout::ColmapText,
        CaptureLayoutArg::ColmapBinary => nef_synth::CaptureLayout::ColmapBinary,
        CaptureLayoutArg::Transforms => nef_synth::CaptureLayout::Transforms,
        CaptureLayoutArg::Neus => nef_synth::CaptureLayout::Neus,
        CaptureLayoutArg::Projmatrix => nef_synth::CaptureLayout::ProjMatrix,
    };
    let opts = nef_synth::CaptureOptions {
        layout,
        ..nef_synth::CaptureOptions::default()
    };
    nef_synth::write_capture(&g, out, &opts)
        .with_context(|| format!("writing the capture {}", out.display()))?;
    println!(
        "wrote {} ({}, {} views, {:?})",
        out.display(),
        entry.spec.name,
        g.train_cameras.len(),
        opts.layout
    );
    Ok(())
}

fn write_radiance(
    layout: RadianceLayoutArg,
    out: &std::path::Path,
    size: Option<&str>,
) -> Result<()> {
    let mut spec = match layout {
        RadianceLayoutArg::Llff => nef_synth::RadianceSceneSpec::llff(),
        RadianceLayoutArg::Neus => nef_synth::RadianceSceneSpec::neus(),
    };
    if let Some(s) = size {
        let (w, h) = s
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
            .with_context(|| format!("--size {s:?}: expected WxH, e.g. 504x378"))?;
        spec.width = w;
        spec.height = h;
    }
    nef_synth::write_radiance_scene(&spec, out)
        .with_context(|| format!("writing the radiance scene {}", out.display()))?;
    println!(
        "wrote {} ({} views, {}x{})",
        out.display(),
        spec.views,
        spec.width,
        spec.height
    );
    Ok(())
}

pub fn run(args: &SynthArgs) -> Result<()> {
    if let (Some(layout), Some(out)) = (args.capture, &args.output) {
        return write_capture(args, layout, out);
    }
    if let (Some(layout), Some(out)) = (args.radiance, &args.output) {
        return write_radiance(layout, out, args.size.as_deref());
    }
    let suite = nef_synth::Suite::read(&args.suite)
        .with_context(|| format!("reading the suite {}", args.suite.display()))?;
    suite.check()?;
    let mut out = Vec::new();
    for e in &suite.objects {
        if let Some(f) = &args.filter
            && !e.spec.name.contains(f.as_str())
        {
            continue;
        }
        let g = nef_synth::generate_cached(&e.spec, &suite.render, &args.cache)
            .with_context(|| format!("generating {}", e.spec.name))?;
        if !args.json {
            println!("{}\t{}", e.spec.name, g.dir.display());
        }
        out.push(nef_synth::SuiteScene {
            name: e.spec.name.clone(),
            dir: g.dir,
            line_only: e.line_only,
        });
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}
