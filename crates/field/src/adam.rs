//! Adam on a flat parameter vector.

use rayon::prelude::*;

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator epsilon.
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam state for `n` parameters.
#[derive(Debug, Clone)]
pub struct Adam {
    /// Hyper-parameters; `lr` may be changed between steps (schedules).
    pub config: AdamConfig,
    m: Vec<f32>,
    v: Vec<f32>,
    t: u32,
}

impl Adam {
    /// Fresh state for `n` parameters.
    pub fn new(n: usize, config: AdamConfig) -> Self {
        Self {
            config,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.t
    }

    /// The first and second moments, for saving the optimiser's state.
    pub fn moments(&self) -> (&[f32], &[f32]) {
        (&self.m, &self.v)
    }

    /// The state [`Adam::moments`] and [`Adam::steps`] saved; `None` when the moments'
    /// lengths differ.
    pub fn from_moments(config: AdamConfig, m: Vec<f32>, v: Vec<f32>, t: u32) -> Option<Self> {
        (m.len() == v.len()).then_some(Self { config, m, v, t })
    }

    /// Counts a step and returns its bias-corrected step size.
    fn next_step(&mut self) -> f32 {
        self.t += 1;
        let AdamConfig {
            lr, beta1, beta2, ..
        } = self.config;
        let bc1 = 1.0 - beta1.powi(self.t as i32);
        let bc2 = 1.0 - beta2.powi(self.t as i32);
        lr * bc2.sqrt() / bc1
    }

    /// One step over every parameter. `params` and `grad` must have the state's length.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        let step = self.next_step();
        let AdamConfig {
            beta1, beta2, eps, ..
        } = self.config;
        params
            .par_chunks_mut(4096)
            .zip(grad.par_chunks(4096))
            .zip(self.m.par_chunks_mut(4096).zip(self.v.par_chunks_mut(4096)))
            .for_each(|((p, g), (m, v))| {
                for i in 0..p.len() {
                    m[i] = beta1 * m[i] + (1.0 - beta1) * g[i];
                    v[i] = beta2 * v[i] + (1.0 - beta2) * g[i] * g[i];
                    p[i] -= step * m[i] / (v[i].sqrt() + eps);
                }
            });
    }
}

impl Adam {
    /// One "lazy" step that updates only `params[i]` (and its moments) for `i` in `indices`
    /// (each at most once): for grid fields whose batch touches few parameters. The step
    /// count and bias correction are global, as in [`Adam::step`].
    pub fn step_sparse(&mut self, params: &mut [f32], grad: &[f32], indices: &[u32]) {
        let step = self.next_step();
        let AdamConfig {
            beta1, beta2, eps, ..
        } = self.config;
        for &i in indices {
            let i = i as usize;
            let g = grad[i];
            let m = beta1 * self.m[i] + (1.0 - beta1) * g;
            let v = beta2 * self.v[i] + (1.0 - beta2) * g * g;
            self.m[i] = m;
            self.v[i] = v;
            params[i] -= step * m / (v.sqrt() + eps);
        }
    }
}

/// Parameters per mask word (one bit each) of a [`TouchMask`].
pub const MASK_BITS: usize = 64;

/// Words of a mask over `n` parameters.
pub fn mask_words(n: usize) -> usize {
    n.div_ceil(MASK_BITS)
}

/// Mask words per parallel work unit of the masked walks.
const WORDS: usize = 256;
/// Parameters per parallel work unit of the masked walks.
const SPAN: usize = WORDS * MASK_BITS;

/// The set of parameters a batch touched, as one bit per parameter plus one flag per span
/// of [`WORDS`] words: the masked walks skip untouched spans without reading their words,
/// so a step over a large grid costs what the batch touched, not the grid's size.
#[derive(Debug, Clone, Default)]
pub struct TouchMask {
    words: Vec<u64>,
    spans: Vec<bool>,
}

impl TouchMask {
    /// An empty mask over `n` parameters.
    pub fn new(n: usize) -> Self {
        let words = mask_words(n);
        Self {
            words: vec![0; words],
            spans: vec![false; words.div_ceil(WORDS)],
        }
    }

    /// Sets the bit of each index (duplicates and any order are fine).
    ///
    /// # Panics
    /// If an index lies past the mask (a programming error, not user input).
    pub fn mark(&mut self, indices: &[u32]) {
        for &i in indices {
            let i = i as usize;
            self.words[i / MASK_BITS] |= 1 << (i % MASK_BITS);
            self.spans[i / SPAN] = true;
        }
    }

    /// Sets the bit of parameter `i`.
    ///
    /// # Panics
    /// If `i` lies past the mask (a programming error, not user input).
    #[inline]
    pub fn set(&mut self, i: usize) {
        self.words[i / MASK_BITS] |= 1 << (i % MASK_BITS);
        self.spans[i / SPAN] = true;
    }

    /// Sets the bits of parameters `start .. start + len` (one grid cell's channels).
    ///
    /// # Panics
    /// If the run ends past the mask (a programming error, not user input).
    #[inline]
    pub fn mark_run(&mut self, start: usize, len: usize) {
        for i in start..start + len {
            self.words[i / MASK_BITS] |= 1 << (i % MASK_BITS);
        }
        self.spans[start / SPAN] = true;
        self.spans[(start + len.max(1) - 1) / SPAN] = true;
    }

    /// Whether parameter `i` is in the set.
    pub fn contains(&self, i: usize) -> bool {
        self.words
            .get(i / MASK_BITS)
            .is_some_and(|w| w >> (i % MASK_BITS) & 1 == 1)
    }

    /// Whether no bit is set.
    pub fn is_empty(&self) -> bool {
        !self.spans.iter().any(|&s| s)
    }

    /// Number of parameters the mask covers (rounded up to whole words).
    fn capacity(&self) -> usize {
        self.words.len() * MASK_BITS
    }
}

impl Adam {
    /// The lazy step of [`Adam::step_sparse`] over the parameters in `mask`, which also
    /// zeroes those entries of `grad` and clears `mask`. It walks the touched spans in
    /// parameter order and in parallel, so it stays fast when the set is large and scattered
    /// over a big grid (a random-order index list misses the cache on every entry).
    ///
    /// # Panics
    /// If `mask` covers fewer parameters than `params`, or `grad` is shorter than `params`
    /// (programming errors, not user input).
    pub fn step_masked(&mut self, params: &mut [f32], grad: &mut [f32], mask: &mut TouchMask) {
        assert!(mask.capacity() >= params.len() && grad.len() >= params.len());
        let step = self.next_step();
        let AdamConfig {
            beta1, beta2, eps, ..
        } = self.config;
        let n = params.len();
        params
            .par_chunks_mut(SPAN)
            .zip(grad[..n].par_chunks_mut(SPAN))
            .zip(self.m.par_chunks_mut(SPAN).zip(self.v.par_chunks_mut(SPAN)))
            .zip(
                mask.words
                    .par_chunks_mut(WORDS)
                    .zip(mask.spans.par_iter_mut()),
            )
            .filter(|(_, (_, span))| **span)
            .for_each(|(((p, g), (m, v)), (words, span))| {
                *span = false;
                for_each_set_bit(words, p.len(), |i| {
                    let gi = std::mem::take(&mut g[i]);
                    let mi = beta1 * m[i] + (1.0 - beta1) * gi;
                    let vi = beta2 * v[i] + (1.0 - beta2) * gi * gi;
                    m[i] = mi;
                    v[i] = vi;
                    p[i] -= step * mi / (vi.sqrt() + eps);
                });
                words.fill(0);
            });
    }
}

/// Calls `f(i)` for every set bit `i < len` of `words`, in increasing order.
#[inline]
fn for_each_set_bit(words: &[u64], len: usize, mut f: impl FnMut(usize)) {
    for (w, &bits) in words.iter().enumerate() {
        let mut bits = bits;
        while bits != 0 {
            let i = w * MASK_BITS + bits.trailing_zeros() as usize;
            bits &= bits - 1;
            if i >= len {
                return;
            }
            f(i);
        }
    }
}

/// Adds `src` into `dst` where `src_mask` is set, zeroing those entries of `src`, and moves
/// `src_mask` into `dst_mask` (union, then clear): merges one worker's sparse gradient into
/// another's, in parameter order and in parallel, over the spans `src` touched.
///
/// # Panics
/// If `dst` and `src` differ in length or a mask covers fewer parameters than they have
/// (programming errors, not user input).
pub fn merge_masked(
    dst: &mut [f32],
    dst_mask: &mut TouchMask,
    src: &mut [f32],
    src_mask: &mut TouchMask,
) {
    let n = dst.len();
    assert!(src.len() == n && dst_mask.capacity() >= n && src_mask.capacity() >= n);
    dst.par_chunks_mut(SPAN)
        .zip(src.par_chunks_mut(SPAN))
        .zip(dst_mask.words.par_chunks_mut(WORDS))
        .zip(src_mask.words.par_chunks_mut(WORDS))
        .zip(
            dst_mask
                .spans
                .par_iter_mut()
                .zip(src_mask.spans.par_iter_mut()),
        )
        .filter(|(_, (_, from))| **from)
        .for_each(|((((a, b), ma), mb), (to, from))| {
            for_each_set_bit(mb, b.len(), |i| a[i] += std::mem::take(&mut b[i]));
            for (x, y) in ma.iter_mut().zip(mb.iter_mut()) {
                *x |= std::mem::take(y);
            }
            *to = true;
            *from = false;
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic() {
        // f(x) = sum (x_i - i)^2
        let mut x = vec![0.0f32; 5];
        let mut opt = Adam::new(
            5,
            AdamConfig {
                lr: 0.1,
                ..Default::default()
            },
        );
        for _ in 0..2000 {
            let g: Vec<f32> = x
                .iter()
                .enumerate()
                .map(|(i, v)| 2.0 * (v - i as f32))
                .collect();
            opt.step(&mut x, &g);
        }
        for (i, v) in x.iter().enumerate() {
            assert!((v - i as f32).abs() < 1e-3, "{i}: {v}");
        }
    }

    #[test]
    fn masked_step_matches_the_sparse_step() {
        let n = 70_000;
        let init: Vec<f32> = (0..n).map(|i| (i % 17) as f32 * 0.1).collect();
        let idx: Vec<u32> = (0..n as u32)
            .filter(|i| i % 7 == 3 || i % 64 == 63)
            .collect();
        let grad: Vec<f32> = (0..n)
            .map(|i| {
                if idx.binary_search(&(i as u32)).is_ok() {
                    (i % 5) as f32 - 2.0
                } else {
                    0.0
                }
            })
            .collect();
        let cfg = AdamConfig {
            lr: 0.1,
            ..Default::default()
        };
        let (mut a, mut b) = (init.clone(), init);
        let (mut oa, mut ob) = (Adam::new(n, cfg), Adam::new(n, cfg));
        // Duplicates and any order are fine.
        let mut shuffled: Vec<u32> = idx.iter().rev().copied().collect();
        shuffled.extend_from_slice(&idx[..100]);
        for _ in 0..3 {
            let mut mask = TouchMask::new(n);
            mask.mark(&shuffled);
            oa.step_sparse(&mut a, &grad, &idx);
            let mut g = grad.clone();
            ob.step_masked(&mut b, &mut g, &mut mask);
            assert!(
                g.iter().all(|&x| x == 0.0),
                "the masked step zeroes its gradients"
            );
            assert!(
                mask.is_empty() && !mask.contains(idx[0] as usize),
                "and clears the mask"
            );
        }
        assert_eq!(a, b);
    }

    #[test]
    fn masked_merge_adds_and_moves_the_mask() {
        let n = 40_000;
        let mut dst: Vec<f32> = (0..n).map(|i| (i % 3) as f32).collect();
        let mut src = vec![0.0f32; n];
        let idx: Vec<u32> = (0..n as u32).filter(|i| i % 11 == 5).collect();
        for &i in &idx {
            src[i as usize] = 0.5;
        }
        let (mut dm, mut sm) = (TouchMask::new(n), TouchMask::new(n));
        dm.mark(&[1, 2]);
        sm.mark(&idx);
        let want: Vec<f32> = (0..n)
            .map(|i| (i % 3) as f32 + if i % 11 == 5 { 0.5 } else { 0.0 })
            .collect();
        merge_masked(&mut dst, &mut dm, &mut src, &mut sm);
        assert_eq!(dst, want);
        assert!(src.iter().all(|&x| x == 0.0) && sm.is_empty());
        for i in 0..n {
            assert_eq!(dm.contains(i), i == 1 || i == 2 || i % 11 == 5, "{i}");
        }
    }

    #[test]
    fn sparse_step_matches_dense_on_its_indices() {
        let mut a = vec![1.0f32, 2.0, 3.0];
        let mut b = a.clone();
        let cfg = AdamConfig {
            lr: 0.1,
            ..Default::default()
        };
        let (mut oa, mut ob) = (Adam::new(3, cfg), Adam::new(3, cfg));
        let g = [0.5, 0.0, -1.0];
        oa.step(&mut a, &g);
        ob.step_sparse(&mut b, &g, &[0, 2]);
        assert_eq!(a, b);
        assert_eq!(ob.steps(), 1);
    }

    #[test]
    fn first_step_moves_by_lr() {
        // Adam's first step is lr * sign(g) (bias-corrected).
        let mut x = vec![1.0f32, 1.0];
        let mut opt = Adam::new(
            2,
            AdamConfig {
                lr: 0.01,
                ..Default::default()
            },
        );
        opt.step(&mut x, &[3.0, -0.5]);
        assert!((x[0] - 0.99).abs() < 1e-6 && (x[1] - 1.01).abs() < 1e-6);
    }
}
