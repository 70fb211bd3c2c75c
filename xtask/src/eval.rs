//! `cargo xtask eval`: the benchmark table (in the spirit of the NEF paper's Table 1).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::Value;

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
    report: Value,
}

const DOCS: &str = "docs/benchmarks.md";
const START: &str = "<!-- xtask-eval:start -->";
const END: &str = "<!-- xtask-eval:end -->";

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
    let nef = PathBuf::from("target/release/nef");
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
        let report: Value = serde_json::from_slice(&o.stdout)
            .with_context(|| format!("parsing the report of {}", job.name))?;
        rows.push(Row { job, report });
    }
    let table = table(&rows);
    print!("{table}");
    let results: Vec<Value> = rows
        .iter()
        .map(|r| {
            serde_json::json!({
                "name": r.job.name,
                "suite": r.job.suite,
                "line_only": r.job.line_only,
                "report": r.report,
            })
        })
        .collect();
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
    let list: Vec<Value> = serde_json::from_slice(&o.stdout).context("parsing nef synth")?;
    Ok(list
        .into_iter()
        .map(|v| Job {
            name: v["name"].as_str().unwrap_or("?").to_string(),
            suite: "synthetic",
            line_only: v["line_only"].as_bool().unwrap_or(false),
            dir: PathBuf::from(v["dir"].as_str().unwrap_or_default()),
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

fn num(v: &Value, path: &[&str]) -> Option<f64> {
    let mut cur = v;
    for p in path {
        cur = cur.get(*p)?;
    }
    cur.as_f64()
}

/// Columns: name, then these (JSON path, header, decimals).
const COLUMNS: [(&[&str], &str, usize); 16] = [
    (&["metrics", "strict", "accuracy"], "Acc", 2),
    (&["metrics", "strict", "completeness"], "Comp", 2),
    (&["metrics", "strict", "fscore_0.005"], "F@.005", 1),
    (&["metrics", "strict", "fscore_0.01"], "F@.01", 1),
    (&["metrics", "strict", "fscore_0.02"], "F@.02", 1),
    (&["metrics", "nef", "chamfer"], "CD", 4),
    (&["metrics", "nef", "precision"], "P", 3),
    (&["metrics", "nef", "recall"], "R", 3),
    (&["metrics", "nef", "fscore"], "F", 3),
    (&["metrics", "nef", "iou"], "IoU", 3),
    (&["counts", "curves"], "curves", 0),
    (&["seconds", "train"], "t_train", 1),
    (&["seconds", "extract"], "t_ext", 1),
    (&["seconds", "fit"], "t_fit", 1),
    (&["seconds", "total"], "t_all", 1),
    (&["counts", "points"], "points", 0),
];

fn table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Strict protocol: accuracy / completeness x1000, F in percent; NEF protocol: CD, P, R, F, IoU at 0.02; times in seconds.\n"
    );
    let _ = write!(s, "| object | suite |");
    for (_, h, _) in COLUMNS {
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
        for (p, _, d) in COLUMNS {
            match num(&r.report, p) {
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
        for (p, _, d) in COLUMNS {
            let vals: Vec<f64> = sel.iter().filter_map(|r| num(&r.report, p)).collect();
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
