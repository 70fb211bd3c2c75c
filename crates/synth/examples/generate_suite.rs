//! Generates the synthetic benchmark suite into a cache folder.
//!
//! `cargo run --release -p nef-synth --example generate_suite -- [SUITE] [CACHE] [--size N]
//! [--views N] [--ideal] [--only NAME]...`
//! Defaults: `datasets/synthetic/suite.json`, `.cache/synthetic`, the suite's own render
//! options (ABC-NEF: 50 + 4 views at 800 x 800, detector edge maps).

use std::path::PathBuf;
use std::time::Instant;

use nef_synth::{EdgeMode, Suite, generate_cached};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut positional = Vec::new();
    let (mut size, mut views, mut ideal, mut only) = (None, None, false, Vec::new());
    while let Some(a) = args.next() {
        match a.as_str() {
            "--size" => size = Some(args.next().ok_or("--size needs a value")?.parse::<u32>()?),
            "--views" => {
                views = Some(
                    args.next()
                        .ok_or("--views needs a value")?
                        .parse::<usize>()?,
                )
            }
            "--ideal" => ideal = true,
            "--only" => only.push(args.next().ok_or("--only needs a name")?),
            _ => positional.push(a),
        }
    }
    let suite_path = PathBuf::from(
        positional
            .first()
            .map_or("datasets/synthetic/suite.json", |s| s),
    );
    let cache = PathBuf::from(positional.get(1).map_or(".cache/synthetic", |s| s));
    let suite = Suite::read(&suite_path)?;
    suite.check()?;
    let mut opts = suite.render.clone();
    if let Some(s) = size {
        (opts.width, opts.height) = (s, s);
    }
    if let Some(v) = views {
        opts.train_views = v;
    }
    if ideal {
        opts.edge_mode = EdgeMode::Ideal;
    }
    for e in &suite.objects {
        if !only.is_empty() && !only.contains(&e.spec.name) {
            continue;
        }
        let t = Instant::now();
        let s = generate_cached(&e.spec, &opts, &cache)?;
        println!(
            "{:<20} {:>3} curves  line_only={:<5} {:>7.2} s  {}",
            e.spec.name,
            s.object.curves.len(),
            e.line_only,
            t.elapsed().as_secs_f64(),
            s.dir.display()
        );
    }
    Ok(())
}
