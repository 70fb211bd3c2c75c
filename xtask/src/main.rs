//! Developer tasks: `cargo xtask ci` runs exactly what CI runs.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

mod calib;
mod ci;
mod eval;
mod refit;

#[derive(Debug, Parser)]
#[command(name = "xtask", about = "Developer tasks for the nef workspace")]
struct Cli {
    #[command(subcommand)]
    task: Task,
}

#[derive(Debug, Subcommand)]
enum Task {
    /// Format check, clippy with -D warnings, then every test (what CI runs), and the
    /// slowest tests.
    Ci {
        /// Skip the format and lint steps.
        #[arg(long)]
        tests_only: bool,
        /// How many of the slowest tests to list.
        #[arg(long, default_value_t = 10)]
        slowest: usize,
    },
    /// Print the calibration line: copy bandwidth, random gathers and multiply-add
    /// throughput of this machine (about 3 s).
    Calibrate {
        /// Print JSON instead.
        #[arg(long)]
        json: bool,
    },
    /// Reconstruct the benchmark scenes with the release `nef` and print the results table
    /// (also written to docs/benchmarks.md and OUT/results.json).
    Eval {
        /// Which scenes: the synthetic suite, the ABC-NEF scenes under NEF_DATA, or both.
        #[arg(long, value_enum, default_value_t = SuiteArg::All)]
        suite: SuiteArg,
        /// Only scenes whose name contains this.
        #[arg(long)]
        filter: Option<String>,
        /// Training steps per scene (default: the pipeline's).
        #[arg(long)]
        steps: Option<u64>,
        /// Output folder for the reconstructions and results.json.
        #[arg(long, default_value = "out/eval")]
        out: PathBuf,
        /// Do not rewrite docs/benchmarks.md.
        #[arg(long)]
        no_docs: bool,
    },
    /// Fuzz every parser (release build of nef-fuzz): seeded mutations of the real files
    /// under NEF_DATA (and of our own writers' files); failing inputs are saved as
    /// regressions under crates/fuzz/regressions/.
    Fuzz {
        /// Mutated inputs per target.
        #[arg(long, default_value_t = 1_000_000)]
        inputs: usize,
        /// Only this target.
        #[arg(long)]
        target: Option<String>,
        /// Seed of the mutations.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Refit the points of an eval run (`cargo xtask eval --out DIR`) with several fitter
    /// seeds and score each fit: per scene the mean over the seeds and F@0.005's range, to
    /// tell a fitter change from the seed's luck (written to DIR/refit.json).
    Refit {
        /// The eval run's output folder.
        #[arg(long, default_value = "out/eval")]
        from: PathBuf,
        /// Fitter seeds, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
        seeds: Vec<u64>,
        /// Only scenes whose name contains this.
        #[arg(long)]
        filter: Option<String>,
        /// Where to write the JSON results (default: FROM/refit.json).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run the criterion benchmarks of every crate (or of one with -p), with the
    /// calibration line measured before and after.
    Bench {
        /// Only this package.
        #[arg(short, long)]
        package: Option<String>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SuiteArg {
    Synthetic,
    Abc,
    All,
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn run(mut cmd: Command) -> Result<()> {
    eprintln!("xtask: running {cmd:?}");
    let status = cmd.status().with_context(|| format!("starting {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

fn main() -> Result<()> {
    match Cli::parse().task {
        Task::Ci {
            tests_only,
            slowest,
        } => {
            if std::env::var_os("NEF_DATA").is_none() {
                eprintln!(
                    "xtask: NEF_DATA is not set; tests on the real ABC-NEF data will be skipped"
                );
            }
            if !tests_only {
                let mut fmt = cargo();
                fmt.args(["fmt", "--all", "--", "--check"]);
                run(fmt)?;
                let mut clippy = cargo();
                clippy.args([
                    "clippy",
                    "--workspace",
                    "--all-targets",
                    "--",
                    "-D",
                    "warnings",
                ]);
                run(clippy)?;
            }
            ci::run_tests(slowest)?;
            let mut doc = cargo();
            doc.args(["test", "--workspace", "--doc"]);
            run(doc)
        }
        Task::Eval {
            suite,
            filter,
            steps,
            out,
            no_docs,
        } => eval::run(suite, filter.as_deref(), steps, &out, !no_docs),
        Task::Refit {
            from,
            seeds,
            filter,
            out,
        } => refit::run(&from, &seeds, filter.as_deref(), out.as_deref()),
        Task::Fuzz {
            inputs,
            target,
            seed,
        } => {
            let mut f = cargo();
            f.args(["run", "--release", "-p", "nef-fuzz", "--"]);
            f.args(["--inputs", &inputs.to_string(), "--seed", &seed.to_string()]);
            if let Some(t) = target {
                f.args(["--target", &t]);
            }
            run(f)
        }
        Task::Calibrate { json } => {
            let c = calib::Calibration::measure();
            if json {
                println!("{}", serde_json::to_string_pretty(&c)?);
            } else {
                println!("{}", c.line());
            }
            Ok(())
        }
        Task::Bench { package } => {
            let before = calib::Calibration::measure();
            eprintln!("xtask: before the benchmarks, {}", before.line());
            let mut b = cargo();
            b.arg("bench");
            match package {
                Some(p) => b.args(["-p", &p]),
                None => b.arg("--workspace"),
            };
            run(b)?;
            let after = calib::Calibration::measure();
            eprintln!("xtask: before the benchmarks, {}", before.line());
            eprintln!("xtask: after the benchmarks,  {}", after.line());
            Ok(())
        }
    }
}
