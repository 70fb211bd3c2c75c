//! `nef extract`: edge points from a trained field checkpoint, as PLY.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use nef_cloud::{Frame, PlyEncoding};
use nef_geometry::{Aabb, Point3};
use nef_points::{ExtractConfig, Method, RefineConfig};

/// Bounds used when neither `--bounds` nor the checkpoint's `meta.bounds` gives them: the
/// unit cube of the ABC-NEF object frame with a 0.1 margin.
const DEFAULT_BOUNDS: (f64, f64) = (-0.1, 1.1);

#[derive(Debug, Args)]
pub struct ExtractArgs {
    /// Field checkpoint (written by `nef train`).
    #[arg(long, value_name = "CKPT")]
    pub field: PathBuf,
    /// Output point cloud (PLY, world frame, with a `density` property).
    #[arg(short, long, value_name = "FILE.ply")]
    pub output: PathBuf,
    /// Detector: threshold (density > T), sobel, canny or log (ridge of the density tube).
    #[arg(long, default_value = "threshold", value_parser = parse_method)]
    pub method: Method,
    /// Grid cells along the longest side of the bounds.
    #[arg(long, default_value_t = nef_points::DEFAULT_RESOLUTION)]
    pub resolution: usize,
    /// threshold: keep density > T (default 0.7). sobel/log: ridge strength above T times
    /// the grid's maximum (default 0.1); canny: the high threshold, same units.
    #[arg(long, value_name = "T")]
    pub threshold: Option<f32>,
    /// sobel/canny/log: minimum density at a ridge voxel (of the smoothed field for canny
    /// and log; lower it to about 0.3 for tubes only a voxel wide).
    #[arg(long, default_value_t = nef_points::DEFAULT_MIN_DENSITY)]
    pub min_density: f32,
    /// canny/log: Gaussian smoothing sigma, in voxels.
    #[arg(long, default_value_t = nef_points::DEFAULT_SIGMA)]
    pub sigma: f32,
    /// World box `x0,y0,z0,x1,y1,z1`; default: the checkpoint's `meta.bounds`, else
    /// [-0.1, 1.1]^3.
    #[arg(long, value_name = "x0,y0,z0,x1,y1,z1", value_parser = parse_bounds)]
    pub bounds: Option<Aabb>,
    /// Output voxel centres instead of refining points onto the density ridge.
    #[arg(long)]
    pub no_refine: bool,
    /// Drop points closer than this many voxels to a denser one (0 keeps all).
    #[arg(long, default_value_t = 0.5)]
    pub thin: f64,
    /// Working-memory budget in MiB; larger grids are refused before anything is allocated.
    #[arg(long, value_name = "MIB", default_value_t = nef_points::DEFAULT_MEMORY_BUDGET >> 20)]
    pub memory_budget: u64,
    /// Write binary little-endian PLY instead of ASCII.
    #[arg(long)]
    pub binary: bool,
    /// Print one JSON object (counts, timings) instead of text.
    #[arg(long)]
    pub json: bool,
}

fn parse_method(s: &str) -> Result<Method, String> {
    s.parse::<Method>().map_err(|e| e.to_string())
}

pub(crate) fn parse_bounds(s: &str) -> Result<Aabb, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?} is not six comma-separated numbers: {e}"))?;
    if v.len() != 6 {
        return Err(format!(
            "{s:?} has {} numbers; give six: x0,y0,z0,x1,y1,z1",
            v.len()
        ));
    }
    let b = Aabb::new(Point3::new(v[0], v[1], v[2]), Point3::new(v[3], v[4], v[5]))
        .map_err(|e| e.to_string())?;
    if (0..3).any(|a| b.max[a] <= b.min[a]) {
        return Err(format!("{s:?}: every side of the box needs x1 > x0"));
    }
    Ok(b)
}

/// What `nef extract --json` prints.
#[derive(serde::Serialize)]
struct ExtractReport<'a> {
    field: &'a std::path::Path,
    output: &'a std::path::Path,
    kind: nef_field::FieldKind,
    bounds: Aabb,
    config: &'a ExtractConfig,
    stats: &'a nef_points::ExtractStats,
    seconds_total: f64,
}

pub fn run(args: &ExtractArgs, quiet: bool) -> Result<()> {
    let t0 = Instant::now();
    let mut cfg = ExtractConfig {
        resolution: args.resolution,
        min_density: args.min_density,
        sigma: args.sigma,
        refine: (!args.no_refine).then(RefineConfig::default),
        thin: args.thin,
        memory_budget: args.memory_budget.saturating_mul(1 << 20),
        ..ExtractConfig::with_method(args.method)
    };
    if let Some(t) = args.threshold {
        match args.method {
            Method::Threshold => cfg.density_threshold = t,
            _ => cfg.relative = t,
        }
    }
    // Everything the user typed is checked before the (possibly large) checkpoint is read.
    cfg.validate()?;
    if let Some(dir) = args.output.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        bail!("output folder {} does not exist", dir.display());
    }
    let (field, meta) = nef_field::AnyField::load(&args.field)
        .with_context(|| format!("loading the field checkpoint {}", args.field.display()))?;
    let kind = field.spec().kind();
    let bounds = match args.bounds.or(meta.bounds) {
        Some(b) => b,
        None => Aabb::cube(DEFAULT_BOUNDS.0, DEFAULT_BOUNDS.1)?,
    };
    tracing::info!(%kind, "loaded {}", args.field.display());

    let bar = if quiet || args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(0).with_style(
            indicatif::ProgressStyle::with_template(
                "{msg} [{bar:40}] {pos}/{len} slabs, {elapsed} (eta {eta})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        )
    };
    bar.set_message(format!("extract ({})", args.method));
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let out = nef_points::extract(&field, &bounds, &cfg, Some(&progress));
    bar.finish_and_clear();
    let out = out.with_context(|| format!("extracting points from {}", args.field.display()))?;
    let encoding = if args.binary {
        PlyEncoding::BinaryLittleEndian
    } else {
        PlyEncoding::Ascii
    };
    nef_cloud::write_ply(&args.output, &out.cloud, Frame::World, encoding)?;
    let total = t0.elapsed().as_secs_f64();
    let s = &out.stats;
    if args.json {
        let v = ExtractReport {
            field: &args.field,
            output: &args.output,
            kind,
            bounds,
            config: &cfg,
            stats: s,
            seconds_total: total,
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: {} points ({}, {}x{}x{} grid, cell {:.5})",
            args.output.display(),
            s.points,
            s.method,
            s.grid[0],
            s.grid[1],
            s.grid[2],
            s.cell
        );
        println!(
            "  candidates {}, detected {}, dropped by refinement {}, thinned {}; max density {:.4}",
            s.candidates, s.detected, s.dropped_by_refinement, s.removed_by_thinning, s.max_density
        );
        println!(
            "  time: grid {:.2} s, refine {:.2} s, total {:.2} s",
            s.seconds_grid, s.seconds_refine, total
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_parse_and_reject() {
        let b = parse_bounds("0,0,0, 1,2,3").unwrap();
        assert_eq!(b.max, Point3::new(1.0, 2.0, 3.0));
        assert!(
            parse_bounds("0,0,0,1,1")
                .unwrap_err()
                .contains("has 5 numbers")
        );
        assert!(parse_bounds("0,0,0,1,x,1").unwrap_err().contains("not six"));
        assert!(parse_bounds("1,0,0,0,1,1").is_err());
        assert!(parse_bounds("0,0,0,1,1,0").unwrap_err().contains("x1 > x0"));
    }
}
