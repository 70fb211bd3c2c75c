//! `nef-fuzz`: runs the fuzz campaigns and reports, per target, the inputs run and what
//! failed (panics, inputs over the time limit, allocations over the memory limit).

// The allocator below is the only unsafe code: a global allocator is `unsafe impl` by
// definition. It forwards to the system allocator and records the largest request.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Result, bail};
use clap::Parser;
use nef_fuzz::{Limits, Target, campaign, save_input};

/// The system allocator, recording the largest single allocation.
struct Recording;

static LARGEST: AtomicUsize = AtomicUsize::new(0);
/// Requests above this are refused (the process aborts): a guard for the machine.
const REFUSE: usize = 16 << 30;

// SAFETY: every call forwards to `System` with the caller's layout and pointer unchanged.
unsafe impl GlobalAlloc for Recording {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        if layout.size() > REFUSE {
            return std::ptr::null_mut();
        }
        // SAFETY: as above.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        if new_size > REFUSE {
            return std::ptr::null_mut();
        }
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Recording = Recording;

#[derive(Debug, Parser)]
#[command(
    name = "nef-fuzz",
    about = "Fuzz every parser of nef with seeded mutations"
)]
struct Args {
    /// Only this target (ply, obj, curve-json, nef-record, transforms, meta-data,
    /// features-yml, stats-json, checkpoint, train-state, png, colmap-text, colmap-binary,
    /// projmatrix, capture-transforms).
    #[arg(long)]
    target: Option<String>,
    /// Mutated inputs per target.
    #[arg(long, default_value_t = 10_000)]
    inputs: usize,
    /// Seed of the mutations.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The shared data folder (seeds are excerpts of its files); default: NEF_DATA.
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Where failing inputs are saved.
    #[arg(long, value_name = "DIR", default_value = "crates/fuzz/regressions")]
    save: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let data = args
        .data
        .or_else(|| std::env::var_os("NEF_DATA").map(PathBuf::from));
    let targets: Vec<Target> = match &args.target {
        Some(name) => match Target::from_name(name) {
            Some(t) => vec![t],
            None => bail!("unknown target {name:?}"),
        },
        None => Target::ALL.to_vec(),
    };
    let largest = || LARGEST.swap(0, Ordering::Relaxed);
    println!(
        "| target | inputs | accepted | panics | over 1 s | allocations over 1 GiB | slowest input (ms) | largest allocation (MiB) | seconds |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut failures = 0;
    for t in targets {
        let r = campaign(
            t,
            args.inputs,
            args.seed,
            data.as_deref(),
            Limits::default(),
            &largest,
        )?;
        for (kind, inputs) in [
            ("panic", r.panics.iter().collect::<Vec<_>>()),
            ("slow", r.slow.iter().map(|(i, _)| i).collect()),
            ("alloc", r.big_allocations.iter().map(|(i, _)| i).collect()),
        ] {
            for input in inputs {
                let p = save_input(&args.save, t, kind, input)?;
                eprintln!("{}: {kind}: saved {}", t.name(), p.display());
                failures += 1;
            }
        }
        println!(
            "| {} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} |",
            t.name(),
            r.inputs,
            r.accepted,
            r.panics.len(),
            r.slow.len(),
            r.big_allocations.len(),
            1e3 * r.slowest,
            r.largest_allocation as f64 / f64::from(1u32 << 20),
            r.seconds
        );
    }
    if failures > 0 {
        bail!(
            "{failures} failing input(s) saved under {}",
            args.save.display()
        );
    }
    Ok(())
}
