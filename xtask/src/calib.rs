//! The calibration line: what this machine can do, measured in the same run as the timings,
//! so that times from two machines of one class can be compared (they differ up to 3x in
//! memory speed).

use std::hint::black_box;
use std::time::Instant;

use serde::Serialize;

/// Three figures of the machine (four numbers).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Calibration {
    /// Copy bandwidth over a 512 MB buffer, bytes read plus bytes written per second, in GB/s
    /// (the STREAM "copy" convention), best of three passes.
    pub copy_gb_s: f64,
    /// Independent random 4-byte reads over a 512 MB buffer, millions per second.
    pub gather_m_s: f64,
    /// f32 multiply-add throughput of one thread, GFLOP/s (a multiply and an add count two),
    /// with the instruction set the workspace builds for.
    pub fma_gflop_s_1: f64,
    /// The same with two threads.
    pub fma_gflop_s_2: f64,
}

impl Calibration {
    /// Measures all three figures (about 3 s and 1 GB of memory).
    pub fn measure() -> Self {
        let (copy_gb_s, buf) = copy_bandwidth();
        let gather_m_s = gathers(&buf);
        drop(buf);
        Self {
            copy_gb_s,
            gather_m_s,
            fma_gflop_s_1: fma(1),
            fma_gflop_s_2: fma(2),
        }
    }

    /// One line for logs and tables.
    pub fn line(&self) -> String {
        format!(
            "calibration: copy {:.1} GB/s (512 MB, read + write), random 4-byte gathers {:.0} M/s \
             (512 MB), f32 multiply-add {:.1} GFLOP/s on 1 thread, {:.1} on 2",
            self.copy_gb_s, self.gather_m_s, self.fma_gflop_s_1, self.fma_gflop_s_2
        )
    }
}

const BUF_BYTES: usize = 512 << 20;

/// Returns the bandwidth and the (filled) source buffer, reused by the gathers.
fn copy_bandwidth() -> (f64, Vec<u32>) {
    let n = BUF_BYTES / 4;
    // Distinct values so that nothing can be deduplicated; every page is touched before timing.
    let src: Vec<u32> = (0..n as u32)
        .map(|i| i.wrapping_mul(2_654_435_761))
        .collect();
    let mut dst = vec![1u32; n];
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        dst.copy_from_slice(black_box(&src));
        black_box(&mut dst);
        best = best.min(t.elapsed().as_secs_f64());
    }
    ((2 * BUF_BYTES) as f64 / best / 1e9, src)
}

/// Eight independent xorshift streams, so that the loads overlap as they do in a field's
/// forward pass (which reads eight corners per sample).
fn gathers(buf: &[u32]) -> f64 {
    let mask = (buf.len() - 1) as u64;
    assert!(buf.len().is_power_of_two());
    const STREAMS: usize = 8;
    const PER_STREAM: usize = 2 << 20;
    let mut best = f64::INFINITY;
    let mut sink = 0u32;
    for pass in 0..2u64 {
        let mut s: [u64; STREAMS] =
            std::array::from_fn(|k| 0x9E37_79B9_7F4A_7C15 ^ ((k as u64 + 1) * 7919 + pass));
        let t = Instant::now();
        for _ in 0..PER_STREAM {
            for x in &mut s {
                *x ^= *x << 13;
                *x ^= *x >> 7;
                *x ^= *x << 17;
                sink = sink.wrapping_add(buf[(*x & mask) as usize]);
            }
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    black_box(sink);
    (STREAMS * PER_STREAM) as f64 / best / 1e6
}

/// 48 independent multiply-add chains per thread (12 vectors of 4), enough to hide the
/// latency and few enough to stay in registers.
fn fma_kernel(iters: usize) -> f32 {
    let a = black_box(0.999_9f32);
    let b = black_box(1e-4f32);
    let mut acc = [[1.0f32; 4]; 12];
    for _ in 0..iters {
        for v in &mut acc {
            for x in v.iter_mut() {
                *x = *x * a + b;
            }
        }
    }
    acc.iter().flatten().sum()
}

fn fma(threads: usize) -> f64 {
    const ITERS: usize = 40_000_000;
    let mut best = f64::INFINITY;
    for _ in 0..2 {
        let t = Instant::now();
        std::thread::scope(|s| {
            let hs: Vec<_> = (0..threads)
                .map(|_| s.spawn(|| black_box(fma_kernel(black_box(ITERS)))))
                .collect();
            for h in hs {
                let _ = h.join();
            }
        });
        best = best.min(t.elapsed().as_secs_f64());
    }
    (threads * ITERS * 48 * 2) as f64 / best / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernels_compute_what_they_claim() {
        // One multiply-add chain, checked against the closed form of x <- a x + b.
        let x = fma_kernel(10);
        let (a, b) = (0.999_9f64, 1e-4f64);
        let mut y = 1.0f64;
        for _ in 0..10 {
            y = y * a + b;
        }
        assert!(
            (f64::from(x) - 48.0 * y).abs() < 1e-3,
            "{x} vs {}",
            48.0 * y
        );
        let c = Calibration {
            copy_gb_s: 10.0,
            gather_m_s: 100.0,
            fma_gflop_s_1: 20.0,
            fma_gflop_s_2: 40.0,
        };
        assert!(c.line().contains("copy 10.0 GB/s") && c.line().contains("40.0 on 2"));
    }
}
