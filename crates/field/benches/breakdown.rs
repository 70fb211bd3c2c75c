//! Single-threaded cost of the paper MLP on 2048-sample chunks, forward and backward, in wall
//! time and in this thread's CPU time (from `/proc/thread-self/stat`, 10 ms ticks), so that a
//! machine shared with other jobs still gives a usable per-core figure. Effective GFLOP/s count
//! 2 flops per multiply-add of the dense layers. Also prints the parameter counts.
//!
//! `cargo bench -p nef-field --bench breakdown` (about 10 s; one short round under
//! `cargo test --all-targets`).

use std::hint::black_box;
use std::time::Instant;

use nef_field::{Field, HashGridConfig, HashGridField, NefMlp, NefMlpTape};

const N: usize = 2048;
/// Chunks per measured round under `cargo bench`.
const ROUNDS: usize = 24;

/// User + system CPU seconds of the calling thread, where Linux provides them.
fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() {
    // `cargo test --all-targets` runs benches without `--bench`: one chunk then.
    let rounds = if std::env::args().any(|a| a == "--bench") {
        ROUNDS
    } else {
        1
    };
    let f = NefMlp::paper(0);
    match HashGridField::new(HashGridConfig::default(), 0) {
        Ok(h) => println!(
            "parameters: paper mlp {}, default hash grid {} ({} in tables, {} in the MLP)",
            f.num_params(),
            h.num_params(),
            h.table_len(),
            h.num_params() - h.table_len()
        ),
        Err(e) => eprintln!("hash grid config: {e}"),
    }
    let pos: Vec<[f32; 3]> = (0..N)
        .map(|i| {
            let t = i as f32 / N as f32;
            [t, (3.0 * t).fract(), (7.0 * t).fract()]
        })
        .collect();
    let dir = vec![[0.0, 0.6, 0.8]; N];
    let (mut e, mut g) = (vec![0.0; N], vec![0.0; N]);
    let (de, dg) = (vec![0.3; N], vec![-0.2; N]);
    let mut tape = NefMlpTape::default();
    let mut grad = vec![0.0; f.num_params()];
    let flops_fwd = 2.0 * f.num_params() as f64 * N as f64;
    let (mut tf, mut tb) = (0.0, 0.0);
    let cpu0 = thread_cpu_seconds();
    let wall = Instant::now();
    for _ in 0..rounds {
        let t = Instant::now();
        f.forward(&pos, &dir, &mut e, &mut g, &mut tape);
        tf += t.elapsed().as_secs_f64();
        let t = Instant::now();
        f.backward(&tape, &de, &dg, black_box(&mut grad));
        tb += t.elapsed().as_secs_f64();
    }
    let wall = wall.elapsed().as_secs_f64();
    let samples = (rounds * N) as f64;
    println!(
        "paper mlp, 1 thread, {rounds} x {N} samples: forward {:.1} ms/chunk ({:.0} GFLOP/s), \
         backward {:.1} ms/chunk ({:.0} GFLOP/s), forward+backward {:.0} samples/s wall",
        tf / rounds as f64 * 1e3,
        flops_fwd * rounds as f64 / tf / 1e9,
        tb / rounds as f64 * 1e3,
        2.0 * flops_fwd * rounds as f64 / tb / 1e9,
        samples / wall,
    );
    if let (Some(a), Some(b)) = (cpu0, thread_cpu_seconds())
        && b > a
    {
        let per_cpu = samples / (b - a);
        println!(
            "  CPU time {:.2} s of {:.2} s wall: {:.0} samples per CPU-second; two cores: \
             {:.0} samples/s = {:.0} rays/s at 192 samples per ray",
            b - a,
            wall,
            per_cpu,
            2.0 * per_cpu,
            2.0 * per_cpu / 192.0
        );
    }
}
