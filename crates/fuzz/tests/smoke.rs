//! A fast fuzz run in the test suite: 10,000 mutated inputs per target, and every saved
//! regression input replayed. No panic, no input over 1 s, no allocation over 1 GiB.
#![allow(unsafe_code, clippy::unwrap_used)] // the recording allocator, as in the binary

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use nef_fuzz::{Harness, Limits, Target, campaign, saved_inputs};

struct Recording;
static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call forwards to `System` with the caller's layout and pointer unchanged.
unsafe impl GlobalAlloc for Recording {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Recording = Recording;

fn data() -> Option<PathBuf> {
    std::env::var_os("NEF_DATA").map(PathBuf::from)
}

fn regressions() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions")
}

/// One test per target, so they run in parallel and a failure names its target.
fn fuzz(target: Target) {
    // Other tests allocate concurrently in this binary; the limit is far above any of them.
    let largest = || LARGEST.swap(0, Ordering::Relaxed);
    let r = campaign(
        target,
        10_000,
        1,
        data().as_deref(),
        Limits::default(),
        &largest,
    )
    .unwrap();
    assert!(
        r.panics.is_empty(),
        "{}: {} inputs panicked",
        target.name(),
        r.panics.len()
    );
    // The seeds parse and some mutations do too: the parser is really exercised.
    assert!(r.accepted > 0, "{}: nothing was accepted", target.name());
    assert!(
        r.slow.is_empty(),
        "{}: {} slow inputs ({:?} s)",
        target.name(),
        r.slow.len(),
        r.slow.iter().map(|(_, s)| *s).collect::<Vec<_>>()
    );
    assert!(
        r.big_allocations.is_empty(),
        "{}: allocations of {:?} bytes",
        target.name(),
        r.big_allocations
            .iter()
            .map(|(_, n)| *n)
            .collect::<Vec<_>>()
    );
    // Every input that once failed is replayed.
    let harness = Harness::new(target, data().as_deref()).unwrap();
    for (path, input) in saved_inputs(&regressions(), target).unwrap() {
        let ok = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| harness.run(&input)));
        assert!(ok.is_ok(), "{} panics again", path.display());
    }
}

#[test]
fn ply() {
    fuzz(Target::Ply);
}
#[test]
fn obj() {
    fuzz(Target::Obj);
}
#[test]
fn curve_json() {
    fuzz(Target::CurveJson);
}
#[test]
fn nef_record() {
    fuzz(Target::NefRecord);
}
#[test]
fn transforms() {
    fuzz(Target::Transforms);
}
#[test]
fn meta_data() {
    fuzz(Target::MetaData);
}
#[test]
fn features_yml() {
    fuzz(Target::FeaturesYml);
}
#[test]
fn stats_json() {
    fuzz(Target::StatsJson);
}
#[test]
fn checkpoint() {
    fuzz(Target::Checkpoint);
}
#[test]
fn train_state() {
    fuzz(Target::TrainState);
}
#[test]
fn png() {
    fuzz(Target::Png);
}
#[test]
fn colmap_text() {
    fuzz(Target::ColmapText);
}
#[test]
fn colmap_binary() {
    fuzz(Target::ColmapBinary);
}
#[test]
fn projmatrix() {
    fuzz(Target::ProjMatrix);
}
#[test]
fn capture_transforms() {
    fuzz(Target::CaptureTransforms);
}
#[test]
fn cameras_npz() {
    fuzz(Target::CamerasNpz);
}
