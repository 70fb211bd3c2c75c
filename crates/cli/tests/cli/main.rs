//! The `nef` binary, end to end: one test binary (one link) for every subcommand's tests.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers may panic

mod common;
mod eval;
mod extract;
mod runs;
mod train;
