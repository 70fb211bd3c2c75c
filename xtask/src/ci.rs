//! `cargo xtask ci`'s test step: builds every test target once, runs each binary the way
//! `cargo test` does (same working folder, same threads), and prints the slowest tests.
//!
//! Per-test times come from libtest's JSON events, which stable toolchains only emit when the
//! test binary (not the compiler) runs with `RUSTC_BOOTSTRAP=1`; the build is untouched, so
//! nothing is rebuilt. A binary that cannot report (a criterion bench, `harness = false`) is
//! timed as a whole.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::cargo;

#[derive(Deserialize)]
struct Message {
    reason: String,
    #[serde(default)]
    executable: Option<PathBuf>,
    #[serde(default)]
    manifest_path: Option<PathBuf>,
    #[serde(default)]
    target: Option<Target>,
    #[serde(default)]
    profile: Option<Profile>,
}

#[derive(Deserialize)]
struct Target {
    name: String,
    kind: Vec<String>,
}

#[derive(Deserialize)]
struct Profile {
    test: bool,
}

/// One libtest JSON event (only the fields used).
#[derive(Deserialize)]
struct Event {
    #[serde(rename = "type")]
    kind: String,
    event: String,
    #[serde(default)]
    name: String,
    #[serde(default)]
    exec_time: Option<f64>,
    #[serde(default)]
    stdout: Option<String>,
}

struct Binary {
    label: String,
    exe: PathBuf,
    dir: PathBuf,
    libtest: bool,
}

/// Builds and runs every test target of the workspace; fails if any test failed.
pub fn run_tests(slowest: usize) -> Result<()> {
    let t_build = Instant::now();
    let mut build = cargo();
    build
        .args(["test", "--workspace", "--all-targets", "--no-run"])
        .arg("--message-format=json-render-diagnostics")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    eprintln!("xtask: running {build:?}");
    let mut child = build.spawn().context("starting cargo test --no-run")?;
    let mut bins = Vec::new();
    let stdout = child.stdout.take().context("cargo's stdout")?;
    for line in BufReader::new(stdout).lines() {
        let line = line.context("reading cargo's output")?;
        let Ok(m) = serde_json::from_str::<Message>(&line) else {
            continue;
        };
        if m.reason != "compiler-artifact" || !m.profile.is_some_and(|p| p.test) {
            continue;
        }
        let (Some(exe), Some(manifest), Some(target)) = (m.executable, m.manifest_path, m.target)
        else {
            continue;
        };
        let package = manifest
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        bins.push(Binary {
            label: format!("{package}/{} ({})", target.name, target.kind.join(",")),
            libtest: !target.kind.iter().any(|k| k == "bench"),
            exe,
            dir: manifest.parent().map(PathBuf::from).unwrap_or_default(),
        });
    }
    let status = child.wait().context("waiting for cargo")?;
    if !status.success() {
        bail!("building the tests failed ({status})");
    }
    eprintln!(
        "xtask: built {} test binaries in {:.0} s",
        bins.len(),
        t_build.elapsed().as_secs_f64()
    );

    let t_run = Instant::now();
    let mut times: Vec<(f64, String)> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    let (mut passed, mut ignored) = (0usize, 0usize);
    for b in &bins {
        let t = Instant::now();
        let mut cmd = Command::new(&b.exe);
        cmd.current_dir(&b.dir).stderr(Stdio::inherit());
        if !b.libtest {
            let out = cmd
                .stdout(Stdio::piped())
                .output()
                .with_context(|| format!("running {}", b.exe.display()))?;
            let secs = t.elapsed().as_secs_f64();
            eprintln!("xtask: {} ran in {secs:.1} s", b.label);
            times.push((secs, b.label.clone()));
            if out.status.success() {
                passed += 1;
            } else {
                print!("{}", String::from_utf8_lossy(&out.stdout));
                failed.push(b.label.clone());
            }
            continue;
        }
        cmd.env("RUSTC_BOOTSTRAP", "1")
            .args([
                "-Z",
                "unstable-options",
                "--format",
                "json",
                "--report-time",
            ])
            .stdout(Stdio::piped());
        let mut child = cmd
            .spawn()
            .with_context(|| format!("running {}", b.exe.display()))?;
        let out = child.stdout.take().context("test stdout")?;
        let (mut n_ok, mut n_events) = (0usize, 0usize);
        for line in BufReader::new(out).lines() {
            let line = line.context("reading a test's output")?;
            let Ok(e) = serde_json::from_str::<Event>(&line) else {
                // Output a test printed outside the harness's capture.
                println!("{line}");
                continue;
            };
            if e.kind != "test" {
                continue;
            }
            n_events += 1;
            match e.event.as_str() {
                "ok" => {
                    n_ok += 1;
                    if let Some(s) = e.exec_time {
                        times.push((s, format!("{} {}", b.label, e.name)));
                    }
                }
                "ignored" => ignored += 1,
                // "timeout" only says a test has run for over 60 s; it goes on.
                "failed" => {
                    println!("---- {} {} ----", b.label, e.name);
                    println!("{}", e.stdout.unwrap_or_default());
                    failed.push(format!("{} {}", b.label, e.name));
                }
                _ => {}
            }
        }
        let status = child.wait().context("waiting for a test binary")?;
        passed += n_ok;
        if !status.success() && failed.iter().all(|f| !f.starts_with(&b.label)) {
            // It failed without reporting a failed test (a crash, or a harness that refused
            // the JSON options).
            failed.push(format!("{} (exit {status}, {n_events} events)", b.label));
        }
        eprintln!(
            "xtask: {}: {n_ok} passed in {:.1} s",
            b.label,
            t.elapsed().as_secs_f64()
        );
    }
    times.sort_by(|a, b| b.0.total_cmp(&a.0));
    eprintln!(
        "xtask: {passed} passed, {} failed, {ignored} ignored in {:.0} s; the slowest:",
        failed.len(),
        t_run.elapsed().as_secs_f64()
    );
    for (s, name) in times.iter().take(slowest) {
        eprintln!("  {s:7.1} s  {name}");
    }
    if !failed.is_empty() {
        for f in &failed {
            eprintln!("xtask: FAILED {f}");
        }
        bail!("{} test(s) failed", failed.len());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_cargo_artifacts_and_libtest_events() {
        let m: Message = serde_json::from_str(
            r#"{"reason":"compiler-artifact","package_id":"x","manifest_path":"/w/crates/a/Cargo.toml",
            "target":{"kind":["lib"],"crate_types":["lib"],"name":"a","src_path":"/w/a.rs"},
            "profile":{"opt_level":"2","test":true},"executable":"/w/target/debug/deps/a-1","fresh":true}"#,
        )
        .unwrap();
        assert!(m.profile.unwrap().test);
        assert_eq!(m.target.unwrap().kind, ["lib"]);
        let e: Event = serde_json::from_str(
            r#"{ "type": "test", "name": "t::x", "event": "ok", "exec_time": 0.25 }"#,
        )
        .unwrap();
        assert_eq!((e.kind.as_str(), e.event.as_str()), ("test", "ok"));
        assert_eq!(e.exec_time, Some(0.25));
    }
}
