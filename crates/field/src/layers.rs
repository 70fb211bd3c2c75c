//! Building blocks of the MLPs: a dense layer on a flat parameter vector, ReLU and sigmoid, each
//! with its hand-written backward pass.
//!
//! Batches are column-major matrices `dim x n`: the `dim` values of one sample are contiguous,
//! so one sample's activations are one column. Dense layers use faer's matmul with
//! [`Par::Seq`]: the caller parallelises over batches.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::Rng;

/// A dense layer `y = W x + b` whose parameters live in a flat vector at `offset`:
/// `W` (`out_dim x in_dim`, row-major, i.e. PyTorch's `weight[out][in]`), then `b` (`out_dim`).
///
/// The input may be given as several column blocks (a concatenation such as `[h, x_enc]`)
/// whose dimensions add up to `in_dim`; the concatenation is never materialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Linear {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// Index of `W[0][0]` in the flat parameter vector.
    pub offset: usize,
}

/// One input block: a column-major `dim x n` matrix.
pub type Block<'a> = (&'a [f32], usize);

impl Linear {
    /// A layer at `offset`.
    pub fn new(in_dim: usize, out_dim: usize, offset: usize) -> Self {
        Self {
            in_dim,
            out_dim,
            offset,
        }
    }

    /// `in_dim * out_dim + out_dim`.
    pub fn num_params(&self) -> usize {
        self.in_dim * self.out_dim + self.out_dim
    }

    /// One past the layer's last parameter.
    pub fn end(&self) -> usize {
        self.offset + self.num_params()
    }

    fn bias_offset(&self) -> usize {
        self.offset + self.in_dim * self.out_dim
    }

    /// The weight matrix (`out_dim x in_dim`).
    pub fn weight<'a>(&self, params: &'a [f32]) -> MatRef<'a, f32> {
        let w = &params[self.offset..self.bias_offset()];
        MatRef::from_row_major_slice(w, self.out_dim, self.in_dim)
    }

    /// The bias.
    pub fn bias<'a>(&self, params: &'a [f32]) -> &'a [f32] {
        &params[self.bias_offset()..self.end()]
    }

    /// PyTorch's default `nn.Linear` initialisation: weights and biases uniform in
    /// `±1/sqrt(in_dim)`.
    pub fn init<R: Rng>(&self, params: &mut [f32], rng: &mut R) {
        let bound = 1.0 / (self.in_dim as f32).sqrt();
        for p in &mut params[self.offset..self.end()] {
            *p = rng.random_range(-bound..=bound);
        }
    }

    fn check_blocks(&self, blocks: &[Block<'_>], n: usize) {
        debug_assert_eq!(blocks.iter().map(|b| b.1).sum::<usize>(), self.in_dim);
        debug_assert!(blocks.iter().all(|b| b.0.len() == b.1 * n));
    }

    /// `y = W [blocks] + b`, `y` a column-major `out_dim x n` matrix (overwritten).
    pub fn forward(&self, params: &[f32], blocks: &[Block<'_>], n: usize, y: &mut [f32]) {
        self.check_blocks(blocks, n);
        debug_assert_eq!(y.len(), self.out_dim * n);
        let w = self.weight(params);
        let mut ym = MatMut::from_column_major_slice_mut(y, self.out_dim, n);
        let mut start = 0;
        for &(x, d) in blocks {
            let x = MatRef::from_column_major_slice(x, d, n);
            // The first block overwrites: no read of stale output.
            let accum = if start == 0 {
                Accum::Replace
            } else {
                Accum::Add
            };
            matmul(ym.as_mut(), accum, w.subcols(start, d), x, 1.0, Par::Seq);
            start += d;
        }
        let b = self.bias(params);
        for col in y.chunks_exact_mut(self.out_dim) {
            for (v, bi) in col.iter_mut().zip(b) {
                *v += bi;
            }
        }
    }

    /// Backward of [`Linear::forward`]: adds `dL/dW` and `dL/db` into `grad` (the full flat
    /// gradient) and, for each block with `Some` buffer in `dx`, writes (`Accum::Replace`) or
    /// adds (`Accum::Add`) `dL/dx = W^T dy` for that block. `dy` is the column-major
    /// `out_dim x n` output gradient.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        params: &[f32],
        blocks: &[Block<'_>],
        n: usize,
        dy: &[f32],
        grad: &mut [f32],
        dx: &mut [Option<&mut [f32]>],
        dx_accum: Accum,
    ) {
        self.check_blocks(blocks, n);
        debug_assert_eq!(dy.len(), self.out_dim * n);
        debug_assert_eq!(dx.len(), blocks.len());
        let (gw, gb) = grad[self.offset..self.end()].split_at_mut(self.in_dim * self.out_dim);
        for col in dy.chunks_exact(self.out_dim) {
            for (g, d) in gb.iter_mut().zip(col) {
                *g += d;
            }
        }
        let dy = MatRef::from_column_major_slice(dy, self.out_dim, n);
        let mut gw = MatMut::from_row_major_slice_mut(gw, self.out_dim, self.in_dim);
        let w = self.weight(params);
        let mut start = 0;
        for (&(x, d), dxb) in blocks.iter().zip(dx.iter_mut()) {
            let xm = MatRef::from_column_major_slice(x, d, n);
            matmul(
                gw.as_mut().subcols_mut(start, d),
                Accum::Add,
                dy,
                xm.transpose(),
                1.0,
                Par::Seq,
            );
            if let Some(dxb) = dxb {
                debug_assert_eq!(dxb.len(), d * n);
                let dxm = MatMut::from_column_major_slice_mut(dxb, d, n);
                matmul(
                    dxm,
                    dx_accum,
                    w.subcols(start, d).transpose(),
                    dy,
                    1.0,
                    Par::Seq,
                );
            }
            start += d;
        }
    }
}

/// In-place ReLU.
pub fn relu(y: &mut [f32]) {
    for v in y {
        *v = v.max(0.0);
    }
}

/// Backward of [`relu`] given its output `y`: zeroes `dy` where the unit was inactive.
pub fn relu_backward(y: &[f32], dy: &mut [f32]) {
    for (d, &v) in dy.iter_mut().zip(y) {
        if v <= 0.0 {
            *d = 0.0;
        }
    }
}

/// The logistic function.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// In-place sigmoid.
pub fn sigmoid_slice(y: &mut [f32]) {
    for v in y {
        *v = sigmoid(*v);
    }
}

/// Backward of [`sigmoid_slice`] given its output `s`: `dz = dy * s (1 - s)`.
pub fn sigmoid_backward(s: &[f32], dy: &[f32], dz: &mut [f32]) {
    for ((z, &d), &v) in dz.iter_mut().zip(dy).zip(s) {
        *z = d * v * (1.0 - v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn loss(l: &Linear, p: &[f32], blocks: &[Block<'_>], n: usize, r: &[f32]) -> f64 {
        let mut y = vec![0.0; l.out_dim * n];
        l.forward(p, blocks, n, &mut y);
        y.iter().zip(r).map(|(a, b)| *a as f64 * *b as f64).sum()
    }

    #[test]
    fn linear_forward_matches_naive_and_backward_matches_fd() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let (n, d1, d2, out) = (5, 4, 3, 6);
        let l = Linear::new(d1 + d2, out, 2);
        let mut p = vec![0.0; l.end() + 1];
        l.init(&mut p, &mut rng);
        let x1: Vec<f32> = (0..d1 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let x2: Vec<f32> = (0..d2 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let blocks = [(&x1[..], d1), (&x2[..], d2)];
        let mut y = vec![0.0; out * n];
        l.forward(&p, &blocks, n, &mut y);
        for s in 0..n {
            for o in 0..out {
                let mut acc = p[l.offset + out * (d1 + d2) + o];
                for i in 0..d1 {
                    acc += p[l.offset + o * (d1 + d2) + i] * x1[s * d1 + i];
                }
                for i in 0..d2 {
                    acc += p[l.offset + o * (d1 + d2) + d1 + i] * x2[s * d2 + i];
                }
                assert!((acc - y[s * out + o]).abs() < 1e-5);
            }
        }
        // Loss = sum r .* y, so dy = r.
        let r: Vec<f32> = (0..out * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut grad = vec![0.0; p.len()];
        let mut dx1 = vec![0.0; d1 * n];
        let mut dx2 = vec![0.0; d2 * n];
        l.backward(
            &p,
            &blocks,
            n,
            &r,
            &mut grad,
            &mut [Some(&mut dx1), Some(&mut dx2)],
            Accum::Replace,
        );
        assert_eq!(grad[0], 0.0);
        assert_eq!(*grad.last().unwrap(), 0.0);
        let h = 1e-2;
        for i in l.offset..l.end() {
            let mut q = p.clone();
            q[i] += h;
            let lp = loss(&l, &q, &blocks, n, &r);
            q[i] -= 2.0 * h;
            let lm = loss(&l, &q, &blocks, n, &r);
            let fd = (lp - lm) / (2.0 * h as f64);
            assert!(
                (fd - grad[i] as f64).abs() < 1e-3,
                "param {i}: {fd} vs {}",
                grad[i]
            );
        }
        for (x, dx, first) in [(&x1, &dx1, true), (&x2, &dx2, false)] {
            for i in 0..x.len() {
                let mut xp = x.clone();
                xp[i] += h;
                let mut xm = x.clone();
                xm[i] -= h;
                let bp = if first {
                    [(&xp[..], d1), (&x2[..], d2)]
                } else {
                    [(&x1[..], d1), (&xp[..], d2)]
                };
                let bm = if first {
                    [(&xm[..], d1), (&x2[..], d2)]
                } else {
                    [(&x1[..], d1), (&xm[..], d2)]
                };
                let fd = (loss(&l, &p, &bp, n, &r) - loss(&l, &p, &bm, n, &r)) / (2.0 * h as f64);
                assert!((fd - dx[i] as f64).abs() < 1e-3, "x {i}: {fd} vs {}", dx[i]);
            }
        }
    }

    #[test]
    fn relu_and_sigmoid_backward_match_fd() {
        let xs = [-1.3f32, -0.2, 0.3, 0.9, 2.5];
        let h = 1e-3f32;
        for &x in &xs {
            // ReLU (away from the kink).
            let mut y = [x];
            relu(&mut y);
            let mut d = [1.0f32];
            relu_backward(&y, &mut d);
            let fd = ((x + h).max(0.0) - (x - h).max(0.0)) / (2.0 * h);
            assert!((fd - d[0]).abs() < 1e-3, "relu at {x}");
            // Sigmoid, in f64 for the reference.
            let s = [sigmoid(x)];
            let mut dz = [0.0f32];
            sigmoid_backward(&s, &[1.0], &mut dz);
            let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
            let hf = 1e-5f64;
            let fd = (sig(x as f64 + hf) - sig(x as f64 - hf)) / (2.0 * hf);
            assert!((fd - dz[0] as f64).abs() < 1e-6, "sigmoid at {x}");
        }
    }
}
