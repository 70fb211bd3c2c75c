//! The suite in datasets/synthetic lists exactly the built-in objects, with correct
//! line-only marks. `NEF_WRITE_SUITE=1 cargo test -p nef-synth --test write_suite`
//! rewrites the files from `builtin_objects()`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic

use std::path::PathBuf;

use nef_synth::{RenderOptions, Suite, build, builtin_objects};

fn suite_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets/synthetic")
}

#[test]
fn suite_matches_builtins() {
    let dir = suite_dir();
    if std::env::var_os("NEF_WRITE_SUITE").is_some() {
        std::fs::create_dir_all(dir.join("objects")).unwrap();
        let mut entries = Vec::new();
        for spec in builtin_objects() {
            let file = format!("objects/{}.json", spec.name);
            std::fs::write(dir.join(&file), spec.to_json_string() + "\n").unwrap();
            let line_only = build(&spec).unwrap().is_line_only();
            entries.push(serde_json::json!({"file": file, "line_only": line_only}));
        }
        let suite = serde_json::json!({
            "format": nef_synth::SUITE_FORMAT,
            "name": "synthetic-v1",
            "render": RenderOptions::default(),
            "objects": entries,
        });
        std::fs::write(
            dir.join("suite.json"),
            serde_json::to_string_pretty(&suite).unwrap() + "\n",
        )
        .unwrap();
    }
    let suite = Suite::read(dir.join("suite.json")).unwrap();
    suite.check().unwrap();
    let specs: Vec<_> = suite.objects.iter().map(|e| e.spec.clone()).collect();
    assert_eq!(specs, builtin_objects());
    assert!(suite.objects.len() >= 20);
    assert!(suite.line_only().count() >= 10);
    assert_eq!(suite.render, RenderOptions::default());
}
