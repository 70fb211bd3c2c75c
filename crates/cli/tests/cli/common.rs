//! Running the `nef` binary and checking its failures.

use std::process::{Command, Output};

/// Runs `nef` with `args`.
pub fn nef(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nef"))
        .args(args)
        .output()
        .expect("the nef binary runs")
}

/// Its stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `nef args` must fail, without a panic, with an error that mentions every needle.
pub fn expect_error(args: &[&str], needles: &[&str]) {
    let o = nef(args);
    assert!(!o.status.success(), "expected failure for {args:?}");
    let e = stderr(&o);
    assert!(!e.contains("panicked"), "panic for {args:?}: {e}");
    for n in needles {
        assert!(
            e.contains(n),
            "error for {args:?} should mention {n:?}: {e}"
        );
    }
}
