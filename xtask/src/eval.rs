//! `cargo xtask eval`: the benchmark table (in the spirit of the NEF paper's Table 1).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use nef_pipeline::ReconstructReport;
use nef_synth::SuiteScene;
use serde::Serialize;

use crate::calib::Calibration;
use crate::{SuiteArg, cargo, run as run_cmd};

/// One scene to reconstruct.
struct Job {
    name: String,
    suite: &'static str,
    line_only: bool,
    dir: PathBuf,
}

/// One row of the table.
struct Row {
    job: Job,
    report: ReconstructReport,
}

/// `results.json`: the machine's calibration before and after, and every scene's report.
#[derive(Serialize)]
struct Results<'a> {
    calibration_before: Calibration,
    calibration_after: Calibration,
    scenes: Vec<ResultEntry<'a>>,
}

/// One entry of `results.json`.
#[derive(Serialize)]
struct ResultEntry<'a> {
    name: &'a str,
    suite: &'a str,
    line_only: bool,
    report: &'a ReconstructReport,
}

const DOCS: &str = "docs/benchmarks.md";
const START: &str = "<!-- xtask-eval:start -->";
const END: &str = "<!-- xtask-eval:end -->";

/// Where `cargo build --release` puts binary `name`: under `CARGO_TARGET_DIR` when that is
/// set (cargo builds there, so `target/` may hold a stale binary), else `target/`.
fn release_binary(name: &str) -> PathBuf {
    target_dir(std::env::var_os("CARGO_TARGET_DIR"))
        .join("release")
        .join(format!("{name}{}", std::env::consts::EXE_SUFFIX))
}

fn target_dir(var: Option<std::ffi::OsString>) -> PathBuf {
    var.filter(|v| !v.is_empty())
        .map_or_else(|| PathBuf::from("target"), PathBuf::from)
}

pub fn run(
    suite: SuiteArg,
    filter: Option<&str>,
    steps: Option<u64>,
    out: &Path,
    write_docs: bool,
) -> Result<()> {
    let mut build = cargo();
    build.args(["build", "--release", "-p", "nef-cli"]);
    run_cmd(build)?;
    let nef = release_binary("nef");
    let mut jobs = Vec::new();
    if matches!(suite, SuiteArg::Synthetic | SuiteArg::All) {
        jobs.extend(synthetic_jobs(&nef, filter)?);
    }
    if matches!(suite, SuiteArg::Abc | SuiteArg::All) {
        jobs.extend(abc_jobs(filter)?);
    }
    if jobs.is_empty() {
        bail!("no scene to evaluate (suite {suite:?}, filter {filter:?})");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let before = Calibration::measure();
    eprintln!("xtask eval: {}", before.line());
    let mut rows = Vec::new();
    for (k, job) in jobs.into_iter().enumerate() {
        eprintln!(
            "xtask eval: [{}] {} ({})",
            k + 1,
            job.name,
            job.dir.display()
        );
        let dest = out.join(format!("{}-{}", job.suite, job.name));
        let mut cmd = Command::new(&nef);
        cmd.arg("--quiet")
            .arg("reconstruct")
            .arg("--scene")
            .arg(&job.dir)
            .arg("-o")
            .arg(&dest)
            .arg("--json");
        if let Some(s) = steps {
            cmd.args(["--steps", &s.to_string()]);
        }
        let o = cmd
            .output()
            .with_context(|| format!("running {}", nef.display()))?;
        if !o.status.success() {
            eprintln!(
                "xtask eval: {} failed: {}",
                job.name,
                String::from_utf8_lossy(&o.stderr).trim()
            );
            continue;
        }
        let report: ReconstructReport = serde_json::from_slice(&o.stdout)
            .with_context(|| format!("parsing the report of {}", job.name))?;
        rows.push(Row { job, report });
    }
    let after = Calibration::measure();
    eprintln!("xtask eval: {}", after.line());
    let table = table(&rows, &before, &after);
    print!("{table}");
    let scenes: Vec<ResultEntry<'_>> = rows
        .iter()
        .map(|r| ResultEntry {
            name: &r.job.name,
            suite: r.job.suite,
            line_only: r.job.line_only,
            report: &r.report,
        })
        .collect();
    let results = Results {
        calibration_before: before,
        calibration_after: after,
        scenes,
    };
    let path = out.join("results.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&results)?)
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("xtask eval: wrote {}", path.display());
    if write_docs {
        update_docs(&table)?;
        eprintln!("xtask eval: updated {DOCS}");
    }
    Ok(())
}

fn synthetic_jobs(nef: &Path, filter: Option<&str>) -> Result<Vec<Job>> {
    let mut cmd = Command::new(nef);
    cmd.args(["synth", "--json"]);
    if let Some(f) = filter {
        cmd.args(["--filter", f]);
    }
    let o = cmd.output().context("running nef synth")?;
    if !o.status.success() {
        bail!("nef synth failed: {}", String::from_utf8_lossy(&o.stderr));
    }
    let list: Vec<SuiteScene> = serde_json::from_slice(&o.stdout).context("parsing nef synth")?;
    Ok(list
        .into_iter()
        .map(|v| Job {
            name: v.name,
            suite: "synthetic",
            line_only: v.line_only,
            dir: v.dir,
        })
        .collect())
}

fn abc_jobs(filter: Option<&str>) -> Result<Vec<Job>> {
    let Some(root) = std::env::var_os("NEF_DATA") else {
        eprintln!("xtask eval: NEF_DATA is not set: no ABC-NEF scenes");
        return Ok(Vec::new());
    };
    let abc = PathBuf::from(root).join("abc-nef");
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&abc)
        .with_context(|| format!("listing {}", abc.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.join("transforms_train.json").is_file())
        .collect();
    dirs.sort();
    Ok(dirs
        .into_iter()
        .filter_map(|dir| {
            let name = dir.file_name()?.to_string_lossy().into_owned();
            if filter.is_some_and(|f| !name.contains(f)) {
                return None;
            }
            Some(Job {
                name,
                suite: "abc",
                line_only: false,
                dir,
            })
        })
        .collect())
}

type Metric = fn(&ReconstructReport, &Calibration) -> Option<f64>;

fn strict(r: &ReconstructReport) -> Option<&nef_eval::StrictMetrics> {
    r.metrics.as_ref()?.strict.as_ref()
}

fn nef(r: &ReconstructReport) -> Option<&nef_eval::NefMetrics> {
    r.metrics.as_ref()?.nef.as_ref()
}

fn points_strict(r: &ReconstructReport) -> Option<&nef_eval::StrictMetrics> {
    r.points_metrics.as_ref()?.strict.as_ref()
}

fn topo(r: &ReconstructReport) -> Option<&nef_eval::TopologyMetrics> {
    r.metrics.as_ref()?.topology.as_ref()
}

/// Columns: name, then these (header, decimals, value).
const COLUMNS: [(&str, usize, Metric); 23] = [
    ("Acc", 2, |r, _| strict(r).map(|m| m.accuracy)),
    ("Comp", 2, |r, _| strict(r).map(|m| m.completeness)),
    // What the fitter lost: the curves' completeness less their points'.
    ("dComp", 2, |r, _| {
        Some(strict(r)?.completeness - points_strict(r)?.completeness)
    }),
    ("F@.005", 1, |r, _| strict(r)?.fscore(0.005)),
    ("F@.01", 1, |r, _| strict(r)?.fscore(0.01)),
    ("F@.02", 1, |r, _| strict(r)?.fscore(0.02)),
    ("CD", 4, |r, _| nef(r).map(|m| m.chamfer)),
    ("P", 3, |r, _| nef(r).map(|m| m.precision)),
    ("R", 3, |r, _| nef(r).map(|m| m.recall)),
    ("F", 3, |r, _| nef(r).map(|m| m.fscore)),
    ("IoU", 3, |r, _| nef(r).map(|m| m.iou)),
    ("cP", 2, |r, _| topo(r).map(|m| m.curve_precision)),
    ("cR", 2, |r, _| topo(r).map(|m| m.curve_recall)),
    ("jP", 2, |r, _| topo(r).map(|m| m.junction_precision)),
    ("jR", 2, |r, _| topo(r).map(|m| m.junction_recall)),
    ("curves", 0, |r, _| Some(r.counts.curves as f64)),
    ("t_load", 1, |r, _| Some(r.seconds.load)),
    ("t_train", 1, |r, _| Some(r.seconds.train)),
    ("t_ext", 1, |r, _| Some(r.seconds.extract)),
    ("t_fit", 1, |r, _| Some(r.seconds.fit)),
    ("t_all", 1, |r, _| Some(r.seconds.total)),
    ("Msmp/s", 2, |r, _| {
        let s = r.training.samples_per_second;
        (s > 0.0).then_some(s / 1e6)
    }),
    // A training sample's time in units of one random 4-byte gather's time on this machine.
    ("g/smp", 1, |r, c| {
        let s = r.training.samples_per_second;
        (s > 0.0).then_some(c.gather_m_s * 1e6 / s)
    }),
];

fn table(rows: &[Row], before: &Calibration, after: &Calibration) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Strict protocol: accuracy / completeness x1000, F in percent; dComp: the curves' \
         completeness less that of the points they were fitted to; NEF protocol: CD, P, R, F, IoU at 0.02; \
         wireframe graph: cP / cR curve precision / recall, jP / jR junction precision / recall (matches \
         within 0.01); times in seconds; Msmp/s: training field samples (forward and backward) per second, millions; \
         g/smp: one training sample's time in random 4-byte gathers of this machine (lower is better; \
         a figure that carries across machines when training is bound by memory).\n"
    );
    let _ = writeln!(s, "Before the runs, {}.\n", before.line());
    let _ = writeln!(s, "After the runs, {}.\n", after.line());
    let _ = write!(s, "| object | suite |");
    for (h, _, _) in COLUMNS {
        let _ = write!(s, " {h} |");
    }
    let _ = writeln!(s);
    let _ = write!(s, "|---|---|");
    for _ in COLUMNS {
        let _ = write!(s, "---:|");
    }
    let _ = writeln!(s);
    for r in rows {
        let tag = if r.job.line_only {
            format!("{} (lines)", r.job.suite)
        } else {
            r.job.suite.to_string()
        };
        let _ = write!(s, "| {} | {} |", r.job.name, tag);
        for (_, d, value) in COLUMNS {
            match value(&r.report, before) {
                Some(x) => {
                    let _ = write!(s, " {x:.d$} |");
                }
                None => {
                    let _ = write!(s, " - |");
                }
            }
        }
        let _ = writeln!(s);
    }
    type Keep = Box<dyn Fn(&Row) -> bool>;
    let groups: [(&str, Keep); 3] = [
        (
            "mean, synthetic",
            Box::new(|r: &Row| r.job.suite == "synthetic"),
        ),
        (
            "mean, synthetic line-only",
            Box::new(|r: &Row| r.job.suite == "synthetic" && r.job.line_only),
        ),
        ("mean, ABC-NEF", Box::new(|r: &Row| r.job.suite == "abc")),
    ];
    for (label, keep) in groups {
        let sel: Vec<&Row> = rows.iter().filter(|r| keep(r)).collect();
        if sel.is_empty() {
            continue;
        }
        let _ = write!(s, "| **{label}** ({}) | |", sel.len());
        for (_, d, value) in COLUMNS {
            let vals: Vec<f64> = sel
                .iter()
                .filter_map(|r| value(&r.report, before))
                .collect();
            if vals.is_empty() {
                let _ = write!(s, " - |");
            } else {
                let m = vals.iter().sum::<f64>() / vals.len() as f64;
                let _ = write!(s, " {m:.d$} |");
            }
        }
        let _ = writeln!(s);
    }
    s
}

fn update_docs(table: &str) -> Result<()> {
    let old = std::fs::read_to_string(DOCS).unwrap_or_else(|_| "# Benchmarks\n".into());
    let block = format!("{START}\n## End-to-end results (`cargo xtask eval`)\n\n{table}\n{END}");
    let new = match (old.find(START), old.find(END)) {
        (Some(a), Some(b)) if b > a => format!("{}{}{}", &old[..a], block, &old[b + END.len()..]),
        _ => format!("{}\n{}\n", old.trim_end(), block),
    };
    std::fs::write(DOCS, new).with_context(|| format!("writing {DOCS}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_binary_is_looked_for_where_cargo_builds_it() {
        assert_eq!(target_dir(None), PathBuf::from("target"));
        assert_eq!(target_dir(Some("".into())), PathBuf::from("target"));
        assert_eq!(
            target_dir(Some("/tmp/elsewhere".into())),
            PathBuf::from("/tmp/elsewhere")
        );
    }
}
