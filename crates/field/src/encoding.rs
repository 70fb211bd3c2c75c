//! NeRF's frequency (positional) encoding of 3-vectors.

/// `gamma(p) = [p, sin(2^0 p), cos(2^0 p), ..., sin(2^(L-1) p), cos(2^(L-1) p)]`, each `sin` and
/// `cos` applied to the three components (the layout of NeRF and NEF: per frequency, the three
/// sines then the three cosines). Output width `3 + 6 L` (63 for `L = 10`, 27 for `L = 4`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrequencyEncoding {
    /// Number of frequencies `L`.
    pub n_freqs: usize,
}

impl FrequencyEncoding {
    /// An encoding with `n_freqs` frequencies `2^0 .. 2^(n_freqs - 1)`.
    pub fn new(n_freqs: usize) -> Self {
        Self { n_freqs }
    }

    /// Output width `3 + 6 n_freqs`.
    pub fn dim(&self) -> usize {
        3 + 6 * self.n_freqs
    }

    /// Encodes one point into `out` (length [`FrequencyEncoding::dim`]).
    #[inline]
    pub fn encode_one(&self, p: [f32; 3], out: &mut [f32]) {
        out[..3].copy_from_slice(&p);
        let mut f = 1.0f32;
        for k in 0..self.n_freqs {
            let o = 3 + 6 * k;
            for c in 0..3 {
                let (s, co) = (f * p[c]).sin_cos();
                out[o + c] = s;
                out[o + 3 + c] = co;
            }
            f *= 2.0;
        }
    }

    /// Encodes a batch into the column-major `dim x n` matrix `out`.
    pub fn encode(&self, points: &[[f32; 3]], out: &mut [f32]) {
        let d = self.dim();
        debug_assert_eq!(out.len(), d * points.len());
        for (p, o) in points.iter().zip(out.chunks_exact_mut(d)) {
            self.encode_one(*p, o);
        }
    }

    /// Backward with respect to the input (the encoding has no parameters): `dL/dp` of one
    /// point from `dL/dgamma` (`d_out`).
    pub fn backward_one(&self, p: [f32; 3], d_out: &[f32]) -> [f32; 3] {
        let mut g = [d_out[0], d_out[1], d_out[2]];
        let mut f = 1.0f32;
        for k in 0..self.n_freqs {
            let o = 3 + 6 * k;
            for c in 0..3 {
                let (s, co) = (f * p[c]).sin_cos();
                g[c] += f * (co * d_out[o + c] - s * d_out[o + 3 + c]);
            }
            f *= 2.0;
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widths_are_the_papers() {
        assert_eq!(FrequencyEncoding::new(10).dim(), 63);
        assert_eq!(FrequencyEncoding::new(4).dim(), 27);
    }

    #[test]
    fn backward_matches_fd_in_f64() {
        let e = FrequencyEncoding::new(4);
        let p = [0.31f32, -0.72, 0.55];
        let w: Vec<f32> = (0..e.dim())
            .map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0)
            .collect();
        let g = e.backward_one(p, &w);
        // Reference loss sum w .* gamma(p) in f64.
        let loss = |q: [f64; 3]| {
            let mut acc = 0.0;
            for c in 0..3 {
                acc += w[c] as f64 * q[c];
            }
            let mut f = 1.0;
            for k in 0..e.n_freqs {
                for c in 0..3 {
                    acc += w[3 + 6 * k + c] as f64 * (f * q[c]).sin();
                    acc += w[3 + 6 * k + 3 + c] as f64 * (f * q[c]).cos();
                }
                f *= 2.0;
            }
            acc
        };
        let h = 1e-6;
        for c in 0..3 {
            let mut a = p.map(|v| v as f64);
            let mut b = a;
            a[c] += h;
            b[c] -= h;
            let fd = (loss(a) - loss(b)) / (2.0 * h);
            assert!(
                (fd - g[c] as f64).abs() < 1e-4 * (1.0 + fd.abs()),
                "{c}: {fd} vs {}",
                g[c]
            );
        }
        // And the forward agrees with the f64 reference.
        let mut out = vec![0.0; e.dim()];
        e.encode_one(p, &mut out);
        let s: f64 = out.iter().zip(&w).map(|(a, b)| *a as f64 * *b as f64).sum();
        assert!((s - loss(p.map(|v| v as f64))).abs() < 1e-5);
    }
}
