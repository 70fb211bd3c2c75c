//! Runs into one output folder: a second run fails at once while the first holds it.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::stderr;

#[test]
fn a_second_run_into_the_same_output_fails_at_once() {
    let d = tempfile::tempdir().unwrap();
    let spec = nef_synth::builtin_objects()
        .into_iter()
        .find(|o| o.name == "box")
        .unwrap();
    let scene = nef_synth::generate(
        &spec,
        &nef_synth::RenderOptions::small(64, 8),
        &d.path().join("box"),
    )
    .unwrap()
    .dir;
    let out = d.path().join("out");
    let args = |o: &std::path::Path| {
        vec![
            "reconstruct".to_string(),
            "--scene".into(),
            scene.display().to_string(),
            "-o".into(),
            o.display().to_string(),
            "--resolution".into(),
            "64".into(),
            "--steps".into(),
            "100000".into(),
        ]
    };
    let mut first = Command::new(env!("CARGO_BIN_EXE_nef"))
        .args(args(&out))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the first run holds the folder (its staging folder exists).
    let staged = d.path().join(".out.partial");
    let t = Instant::now();
    while !staged.exists() && t.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(staged.exists(), "the first run never started");
    let t = Instant::now();
    let second = Command::new(env!("CARGO_BIN_EXE_nef"))
        .args(args(&out))
        .output()
        .unwrap();
    let waited = t.elapsed();
    first.kill().unwrap();
    first.wait().unwrap();
    assert!(!second.status.success());
    let e = stderr(&second);
    assert!(e.contains("another nef run") && e.contains("out"), "{e}");
    assert!(waited < Duration::from_secs(10), "took {waited:?}");
    // Killed: no output folder, and the next run may use it.
    assert!(!out.exists());
}
