//! End-to-end tests of the workspace, in one test binary (one link). The tests on the real
//! data (the shared ABC-NEF objects) run when `NEF_DATA` is set at build time (CI sets it to
//! `../shared/data`); otherwise they are listed as ignored in the runner's summary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

mod capture_synthetic;
mod cloud_real;
mod curves_real;
mod data_real;
mod density_edges_synthetic;
mod fit_reference;
mod ground_truth;
mod points_real;
mod radiance_synthetic;
mod reconstruct_reference;
mod reconstruct_synthetic;
mod reference_scores;
mod synth_real;
mod train_reference;
