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
}

pub fn run(args: &SynthArgs) -> Result<()> {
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
