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
    /// Field checkpoint: an edge field (`nef train`) or a radiance field (`nef radiance
    /// train`), told apart by its header.
    #[arg(long, value_name = "CKPT")]
    pub field: PathBuf,
    /// Output point cloud (PLY, world frame). Edge fields: edge points with a `density`
    /// property. Radiance fields: surface points with colour, normal, `strength` and
    /// `crease`; the crease points go beside it as `NAME.creases.ply`.
    #[arg(short, long, value_name = "FILE.ply")]
    pub output: PathBuf,
    /// Detector. Edge fields: threshold (density > T, the default), sobel, canny or log (ridge
    /// of the density tube). Radiance fields: sobel, canny (the default) or log on the
    /// density's gradient (the surface boundary).
    #[arg(long, value_parser = parse_method)]
    pub method: Option<Method>,
    /// Grid cells along the longest side of the bounds (default 256 for edge fields, 192
    /// for radiance fields).
    #[arg(long)]
    pub resolution: Option<usize>,
    /// threshold: keep density > T (default 0.7). sobel/log: ridge strength above T times
    /// the grid's maximum (default 0.1); canny: the high threshold, same units. Radiance
    /// fields: the gradient threshold as a fraction of the scene's gradient scale (default
    /// 0.3).
    #[arg(long, value_name = "T")]
    pub threshold: Option<f32>,
    /// Radiance fields: also fit curves to the crease points and write them here (JSON, and
    /// OBJ beside it), in the capture's frame.
    #[arg(long, value_name = "FILE.json")]
    pub curves: Option<PathBuf>,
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

impl ExtractArgs {
    /// Refuses an output path whose folder does not exist (before any checkpoint is read).
    fn check_output_dir(&self) -> Result<()> {
        if let Some(dir) = self.output.parent().filter(|d| !d.as_os_str().is_empty())
            && !dir.is_dir()
        {
            bail!("output folder {} does not exist", dir.display());
        }
        Ok(())
    }

    /// The PLY encoding asked for.
    fn encoding(&self) -> PlyEncoding {
        if self.binary {
            PlyEncoding::BinaryLittleEndian
        } else {
            PlyEncoding::Ascii
        }
    }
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
    let family = nef_field::checkpoint_family(&args.field)
        .with_context(|| format!("reading the field checkpoint {}", args.field.display()))?;
    if family == nef_field::CheckpointFamily::Radiance {
        return run_radiance(args, quiet);
    }
    if args.curves.is_some() {
        bail!(
            "--curves needs a radiance field; for an edge field run `nef fit-curves` on the points"
        );
    }
    let method = args.method.unwrap_or_default();
    let t0 = Instant::now();
    let mut cfg = ExtractConfig {
        resolution: args.resolution.unwrap_or(nef_points::DEFAULT_RESOLUTION),
        min_density: args.min_density,
        sigma: args.sigma,
        refine: (!args.no_refine).then(RefineConfig::default),
        thin: args.thin,
        memory_budget: args.memory_budget.saturating_mul(1 << 20),
        ..ExtractConfig::with_method(method)
    };
    if let Some(t) = args.threshold {
        match method {
            Method::Threshold => cfg.density_threshold = t,
            _ => cfg.relative = t,
        }
    }
    // Everything the user typed is checked before the (possibly large) checkpoint is read.
    cfg.validate()?;
    args.check_output_dir()?;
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
    bar.set_message(format!("extract ({method})"));
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let out = nef_points::extract(&field, &bounds, &cfg, Some(&progress));
    bar.finish_and_clear();
    let out = out.with_context(|| format!("extracting points from {}", args.field.display()))?;
    let encoding = args.encoding();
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

/// `nef extract` on a radiance field: surface points, creases and (with `--curves`) curves.
fn run_radiance(args: &ExtractArgs, quiet: bool) -> Result<()> {
    use nef_pipeline::density_edges::{DensityEdgeConfig, density_edges};
    let t0 = Instant::now();
    let method = args.method.unwrap_or(Method::Canny);
    let mut surface = nef_points::SurfaceConfig {
        sigma: args.sigma,
        memory_budget: args.memory_budget.saturating_mul(1 << 20),
        ..nef_points::SurfaceConfig::with_method(method)
    };
    if let Some(r) = args.resolution {
        surface.resolution = r;
    }
    if let Some(t) = args.threshold {
        surface.relative = t;
    }
    surface.validate()?;
    let creases_path = args.output.with_extension("creases.ply");
    args.check_output_dir()?;
    let ckpt =
        nef_field::RadianceCheckpoint::<nef_pipeline::radiance::RadianceMeta>::load(&args.field)
            .with_context(|| format!("loading the radiance checkpoint {}", args.field.display()))?;
    let spinner = if quiet || args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new_spinner()
    };
    spinner.set_message(format!("density-gradient edges ({method})"));
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let cfg = DensityEdgeConfig {
        surface,
        bounds: args.bounds,
        fit: args
            .curves
            .as_ref()
            .map(|_| nef_curves::FitConfig::default()),
    };
    let out = density_edges(&ckpt, &cfg);
    spinner.finish_and_clear();
    let out = out.with_context(|| format!("surface edges of {}", args.field.display()))?;
    let encoding = args.encoding();
    nef_cloud::write_ply(&args.output, &out.surface, Frame::World, encoding)?;
    nef_cloud::write_ply(&creases_path, &out.creases, Frame::World, encoding)?;
    if let (Some(path), Some(curves)) = (&args.curves, &out.curves) {
        curves.write_json(path)?;
        curves.write_obj(path.with_extension("obj"), 64)?;
    }
    let r = &out.report;
    if args.json {
        #[derive(serde::Serialize)]
        struct Report<'a> {
            field: &'a std::path::Path,
            output: &'a std::path::Path,
            creases: &'a std::path::Path,
            curves: Option<&'a std::path::Path>,
            kind: &'static str,
            config: &'a nef_points::SurfaceConfig,
            #[serde(flatten)]
            report: &'a nef_pipeline::density_edges::DensityEdgeReport,
            seconds_total: f64,
        }
        let v = Report {
            field: &args.field,
            output: &args.output,
            creases: &creases_path,
            curves: args.curves.as_deref().filter(|_| out.curves.is_some()),
            kind: "radiance_grid",
            config: &cfg.surface,
            report: r,
            seconds_total: t0.elapsed().as_secs_f64(),
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let s = &r.stats;
        println!(
            "{}: {} surface points ({}, {}x{}x{} grid, cell {:.5}), {} creases -> {}",
            args.output.display(),
            out.surface.len(),
            s.method,
            s.grid[0],
            s.grid[1],
            s.grid[2],
            s.cell,
            out.creases.len(),
            creases_path.display()
        );
        if !r.world {
            println!("  the checkpoint has no scale_mat: points are in its normalised frame");
        }
        if let Some(path) = &args.curves {
            match (&out.curves, &r.fit_error) {
                (Some(c), _) => println!("  {} curves -> {}", c.curves.len(), path.display()),
                (None, Some(e)) => println!("  no curves: {e}"),
                (None, None) => {}
            }
        }
        println!(
            "  time: voxelise {:.2} s, surface {:.2} s, creases {:.2} s, fit {:.2} s, total {:.2} s",
            r.seconds_voxelise,
            s.seconds_surface,
            s.seconds_creases,
            r.seconds_fit,
            t0.elapsed().as_secs_f64()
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
