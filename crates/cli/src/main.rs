//! `nef`: reconstruct and evaluate 3D parametric edges from multi-view edge maps.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod common;
mod edges;
mod eval;
mod extract;
mod fit;
mod radiance;
mod radiance_eval;
mod reconstruct;
mod synth;
mod train;

/// Reconstruct the 3D edges of an object as parametric curves (lines, arcs, circles, cubic Beziers) from
/// calibrated multi-view edge maps, and score them against ground truth.
#[derive(Debug, Parser)]
#[command(name = "nef", version, about, long_about = None)]
struct Cli {
    /// More log output (repeat for more); logs go to stderr. RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true, help_heading = "Global options")]
    verbose: u8,
    /// Only errors on stderr.
    #[arg(short, long, global = true, help_heading = "Global options")]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Score predicted curves or points against a scene's ground truth (NEF and strict protocols).
    Eval(eval::EvalArgs),
    /// Extract 3D edge points (PLY) from a trained field checkpoint.
    Extract(extract::ExtractArgs),
    /// Fit parametric curves (lines, arcs, circles, cubic Beziers) to 3D edge points (PLY).
    FitCurves(fit::FitArgs),
    /// Run the whole pipeline on a scene: train, extract points, fit curves, score, write outputs.
    Reconstruct(reconstruct::ReconstructArgs),
    /// Generate a synthetic object, reconstruct it and print its scores.
    Demo(reconstruct::DemoArgs),
    /// Generate the synthetic benchmark scenes of a suite (cached).
    Synth(synth::SynthArgs),
    /// Train an edge-density field on a scene's edge maps (writes field.nef, train.json, renders).
    Train(train::TrainArgs),
    /// Radiance fields from a few photographs (EdgeNeRF): train, render, eval.
    Radiance(radiance::RadianceArgs),
    /// Write the 2D edge maps a reconstruction of the scene would train on (PNG per view).
    Edges(edges::EdgesArgs),
}

fn init_logging(verbose: u8, quiet: bool) {
    use tracing_subscriber::EnvFilter;
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, 2) => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose, cli.quiet);
    let result = match cli.command {
        Command::Eval(args) => eval::run(&args),
        Command::Extract(args) => extract::run(&args, cli.quiet),
        Command::FitCurves(args) => fit::run(&args, cli.quiet),
        Command::Train(args) => train::run(&args, cli.quiet),
        Command::Reconstruct(args) => reconstruct::run(&args, cli.quiet),
        Command::Demo(args) => reconstruct::run_demo(&args, cli.quiet),
        Command::Synth(args) => synth::run(&args),
        Command::Radiance(args) => radiance::run(&args, cli.quiet),
        Command::Edges(args) => edges::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_message(&e));
            ExitCode::FAILURE
        }
    }
}

/// The default ground-truth folder of a scene.
fn default_gt_dir(scene: &std::path::Path) -> PathBuf {
    scene.join("gt")
}

/// The error and its causes, `: `-separated, each said once: a cause whose text the message
/// so far already holds (many errors print their source inside their own message) is left
/// out.
fn error_message(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if msg.contains(&text) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&text);
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_view_consistency_test_is_on_unless_turned_off() {
        let cfg = |extra: &[&str]| {
            let mut args = vec!["nef", "reconstruct", "--scene", "s", "-o", "o"];
            args.extend(extra);
            let Command::Reconstruct(a) = Cli::try_parse_from(args).unwrap().command else {
                panic!("not reconstruct");
            };
            reconstruct::config(&a).unwrap()
        };
        assert_eq!(
            cfg(&[]).view_consistency,
            Some(nef_render::ViewConsistency::default())
        );
        assert_eq!(cfg(&["--no-view-consistency"]).view_consistency, None);
        // Edges from geometry are off unless asked for.
        assert_eq!(cfg(&[]).geometry_edges, None);
        let g = cfg(&[
            "--geometry-edges",
            "only",
            "--no-geometry-masks",
            "--geometry-steps",
            "10",
            "--seed",
            "3",
        ])
        .geometry_edges
        .unwrap();
        assert!(
            !g.merge && !g.masks && g.steps == 10 && g.seed == 3,
            "{g:?}"
        );
        let g = cfg(&["--geometry-edges", "merge"]).geometry_edges.unwrap();
        assert!(g.merge && g.masks, "{g:?}");
    }

    #[test]
    fn each_cause_is_said_once() {
        // Like nef-data's decode error: its message holds its source's.
        #[derive(Debug)]
        struct Decode {
            path: String,
            source: std::io::Error,
        }
        impl std::fmt::Display for Decode {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "{}: cannot decode image: {}", self.path, self.source)
            }
        }
        impl std::error::Error for Decode {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.source)
            }
        }
        let inner = std::io::Error::other("unexpected end of file");
        let e = anyhow::Error::new(Decode {
            path: "5_colors.png".into(),
            source: inner,
        })
        .context("loading the scene");
        assert_eq!(
            error_message(&e),
            "loading the scene: 5_colors.png: cannot decode image: unexpected end of file"
        );
    }
}
