//! Shared helpers of the end-to-end tests (included with `mod common;`).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

/// The ABC-NEF object folder under `NEF_DATA`, or `None` (with a printed notice) when the
/// variable is unset, so that tests on the real data are skipped outside CI.
pub fn abc_object(id: &str) -> Option<PathBuf> {
    match std::env::var_os("NEF_DATA") {
        Some(root) => {
            let dir = PathBuf::from(root).join("abc-nef").join(id);
            assert!(
                dir.is_dir(),
                "NEF_DATA is set but {} does not exist",
                dir.display()
            );
            Some(dir)
        }
        None => {
            eprintln!("NEF_DATA is not set: skipping this test on the real ABC-NEF data");
            None
        }
    }
}

/// A case under `NEF_DATA/real`, or `None` (with a printed notice) when the variable is
/// unset.
pub fn real_case(name: &str) -> Option<PathBuf> {
    let root = std::env::var_os("NEF_DATA")?;
    let dir = PathBuf::from(root).join("real").join(name);
    assert!(
        dir.is_dir(),
        "NEF_DATA is set but {} does not exist",
        dir.display()
    );
    Some(dir)
}

/// Asserts `|a - b| <= tol` with a readable message.
pub fn close(what: &str, a: f64, b: f64, tol: f64) {
    assert!(
        (a - b).abs() <= tol,
        "{what}: got {a}, expected {b} within {tol}"
    );
}
