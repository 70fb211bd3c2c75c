//! A multiresolution hash grid (Instant-NGP style) feeding a tiny MLP: the fast CPU field.
//!
//! `L` levels of resolution `N_l = floor(N_min * b^l)`, `b = (N_max / N_min)^(1/(L-1))`, over
//! the scene box; each level stores `F` features per grid vertex in a table of at most `2^T`
//! entries. A coarse level whose `(N_l + 1)^3` vertices fit is indexed densely; finer levels
//! use the spatial hash `(x * 1) ^ (y * 2654435761) ^ (z * 805459861) mod 2^T`. A position's
//! features are the trilinear blend of its cell's 8 corners, concatenated over levels
//! (`L * F` values), and go through `hidden_layers` ReLU layers; the edge density is
//! `sigmoid(linear(h))` and the gray value `sigmoid(linear(relu(linear([h, d_enc]))))` with a
//! small frequency encoding of the view direction.
//!
//! The table's gradient is sparse: [`Field::touched`] lists the parameters a batch can touch
//! (every table entry it read, plus the dense MLP), and [`TouchedSet`] merges such lists into
//! unique indices for [`crate::Adam::step_sparse`], so a step costs in proportion to the
//! samples, not to the table.

use faer::Accum;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::encoding::FrequencyEncoding;
use crate::layers::{Block, Linear, relu, relu_backward, sigmoid_backward, sigmoid_slice};
use crate::{Field, FieldError};

/// The spatial-hash primes of Instant-NGP (the first is 1: coherent along x).
const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];
/// Samples per chunk of the parallel density-only query.
const DENSITY_CHUNK: usize = 2048;
/// Largest table exponent (2^26 entries per level is already 0.5 GB per feature).
const MAX_LOG2_TABLE: u32 = 26;

/// Configuration of a [`HashGridField`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HashGridConfig {
    /// Lower corner of the scene box (world frame).
    pub min: [f32; 3],
    /// Upper corner of the scene box (world frame).
    pub max: [f32; 3],
    /// Levels `L`.
    pub levels: usize,
    /// Features per level `F`.
    pub features: usize,
    /// Table size exponent `T` (at most `2^T` entries per level).
    pub log2_table: u32,
    /// Coarsest resolution `N_min` (cells per axis over the box).
    pub base_resolution: u32,
    /// Finest resolution `N_max`.
    pub max_resolution: u32,
    /// Width of the hidden layers.
    pub hidden: usize,
    /// Hidden ReLU layers after the encoding (at least 1).
    pub hidden_layers: usize,
    /// Frequencies of the direction encoding of the gray head (`3 + 6 k` inputs).
    pub dir_freqs: usize,
    /// Width of the gray head's hidden layer.
    pub gray_hidden: usize,
    /// Table entries are initialised uniform in `±init_scale`.
    pub init_scale: f32,
}

impl Default for HashGridConfig {
    fn default() -> Self {
        Self {
            min: [-0.1; 3],
            max: [1.1; 3],
            levels: 16,
            features: 2,
            log2_table: 19,
            base_resolution: 16,
            max_resolution: 512,
            hidden: 64,
            hidden_layers: 1,
            dir_freqs: 2,
            gray_hidden: 32,
            init_scale: 1e-4,
        }
    }
}

impl HashGridConfig {
    /// Checks every value is usable.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |detail: String| Err(FieldError::InvalidConfig { detail });
        for a in 0..3 {
            if !(self.min[a].is_finite() && self.max[a].is_finite() && self.min[a] < self.max[a]) {
                return bad(format!(
                    "hashgrid box axis {a}: min {} must be below max {} (both finite)",
                    self.min[a], self.max[a]
                ));
            }
        }
        if self.levels == 0 || self.levels > 64 || self.features == 0 || self.features > 16 {
            return bad(format!(
                "hashgrid needs 1..=64 levels and 1..=16 features (got {} and {})",
                self.levels, self.features
            ));
        }
        if !(1..=MAX_LOG2_TABLE).contains(&self.log2_table) {
            return bad(format!(
                "hashgrid log2_table {} is outside 1..={MAX_LOG2_TABLE}",
                self.log2_table
            ));
        }
        if self.base_resolution < 1
            || self.max_resolution < self.base_resolution
            || self.max_resolution > 1 << 20
        {
            return bad(format!(
                "hashgrid resolutions must satisfy 1 <= base ({}) <= max ({}) <= 2^20",
                self.base_resolution, self.max_resolution
            ));
        }
        if self.hidden == 0 || self.hidden_layers == 0 || self.gray_hidden == 0 {
            return bad(format!(
                "hashgrid MLP sizes must be positive (hidden {}, hidden_layers {}, gray_hidden {})",
                self.hidden, self.hidden_layers, self.gray_hidden
            ));
        }
        if self.dir_freqs > 16 {
            return bad(format!("hashgrid dir_freqs {} > 16", self.dir_freqs));
        }
        if !(self.init_scale.is_finite() && self.init_scale >= 0.0) {
            return bad(format!(
                "hashgrid init_scale {} must be >= 0",
                self.init_scale
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Level {
    res: u32,
    /// First table entry of the level.
    offset: usize,
    dense: bool,
    /// `size - 1` of a hashed level (a power of two).
    mask: u32,
}

/// A hash-grid encoding plus a tiny MLP (see the module docs).
///
/// Parameter layout: the tables of all levels, level after level, `F` features per entry
/// (entry-major); then the MLP's [`Linear`] layers (hidden layers, edge head, gray hidden
/// layer on `[h, d_enc]`, gray head), each weight row-major then bias.
#[derive(Debug, Clone)]
pub struct HashGridField {
    config: HashGridConfig,
    levels: Vec<Level>,
    table_len: usize,
    dir_enc: FrequencyEncoding,
    hidden: Vec<Linear>,
    edge_head: Linear,
    gray_hidden: Linear,
    gray_head: Linear,
    params: Vec<f32>,
}

/// Activations of one [`HashGridField`] batch (buffers reused across batches).
#[derive(Debug, Default)]
pub struct HashGridTape {
    n: usize,
    positions: Vec<[f32; 3]>,
    enc: Vec<f32>,
    d_enc: Vec<f32>,
    hidden: Vec<Vec<f32>>,
    edge: Vec<f32>,
    gray_h: Vec<f32>,
    gray: Vec<f32>,
}

fn sized(v: &mut Vec<f32>, len: usize) -> &mut [f32] {
    v.resize(len, 0.0);
    &mut v[..len]
}

impl HashGridField {
    /// A freshly initialised field (seeded).
    pub fn new(config: HashGridConfig, seed: u64) -> Result<Self, FieldError> {
        let (mut f, n) = Self::layout(config)?;
        f.params = vec![0.0; n];
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let s = f.config.init_scale;
        for p in &mut f.params[..f.table_len] {
            *p = if s > 0.0 {
                rng.random_range(-s..=s)
            } else {
                0.0
            };
        }
        for l in f.mlp_layers() {
            l.init(&mut f.params, &mut rng);
        }
        Ok(f)
    }

    /// The number of parameters of a field with `config`, without allocating them.
    pub fn param_count(config: &HashGridConfig) -> Result<usize, FieldError> {
        Self::layout(config.clone()).map(|(_, n)| n)
    }

    /// The field's layout for `config` (no parameters yet) and its parameter count.
    fn layout(config: HashGridConfig) -> Result<(Self, usize), FieldError> {
        config.validate()?;
        let table_max = 1usize << config.log2_table;
        let growth = if config.levels > 1 {
            ((config.max_resolution as f64).ln() - (config.base_resolution as f64).ln())
                / (config.levels - 1) as f64
        } else {
            0.0
        };
        let mut levels = Vec::with_capacity(config.levels);
        let mut entries = 0usize;
        for l in 0..config.levels {
            let res =
                ((config.base_resolution as f64) * (growth * l as f64).exp() + 1e-6).floor() as u32;
            let res = res.clamp(config.base_resolution, config.max_resolution);
            let verts = (res as usize + 1).pow(3);
            let dense = verts <= table_max;
            levels.push(Level {
                res,
                offset: entries,
                dense,
                mask: (table_max - 1) as u32,
            });
            entries += if dense { verts } else { table_max };
        }
        let table_len = entries * config.features;
        let dir_enc = FrequencyEncoding::new(config.dir_freqs);
        let mut off = table_len;
        let mut next = |i, o| {
            let l = Linear::new(i, o, off);
            off = l.end();
            l
        };
        let enc_dim = config.levels * config.features;
        let hidden: Vec<Linear> = (0..config.hidden_layers)
            .map(|i| next(if i == 0 { enc_dim } else { config.hidden }, config.hidden))
            .collect();
        let edge_head = next(config.hidden, 1);
        let gray_hidden = next(config.hidden + dir_enc.dim(), config.gray_hidden);
        let gray_head = next(config.gray_hidden, 1);
        Ok((
            Self {
                config,
                levels,
                table_len,
                dir_enc,
                hidden,
                edge_head,
                gray_hidden,
                gray_head,
                params: Vec::new(),
            },
            off,
        ))
    }

    fn mlp_layers(&self) -> Vec<Linear> {
        let mut v = self.hidden.clone();
        v.extend([self.edge_head, self.gray_hidden, self.gray_head]);
        v
    }

    /// The configuration.
    pub fn config(&self) -> &HashGridConfig {
        &self.config
    }

    /// Parameters in the hash tables (the rest belong to the MLP).
    pub fn table_len(&self) -> usize {
        self.table_len
    }

    /// Width of the encoding, `L * F`.
    pub fn encoding_dim(&self) -> usize {
        self.config.levels * self.config.features
    }

    /// Resolution of each level.
    pub fn resolutions(&self) -> Vec<u32> {
        self.levels.iter().map(|l| l.res).collect()
    }

    /// Position in box units \[0, 1\]^3 (clamped).
    #[inline]
    fn normalise(&self, p: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|a| {
            let (lo, hi) = (self.config.min[a], self.config.max[a]);
            ((p[a] - lo) / (hi - lo)).clamp(0.0, 1.0)
        })
    }

    /// Table entries (absolute, in entries) and trilinear weights of the 8 corners of `u`'s
    /// cell on level `lv`.
    #[inline]
    fn corners(lv: &Level, u: [f32; 3]) -> ([usize; 8], [f32; 8]) {
        let mut c = [0u32; 3];
        let mut wt = [[0f32; 2]; 3];
        for a in 0..3 {
            let x = u[a] * lv.res as f32;
            // u = 1 lands in the last cell at t = 1.
            c[a] = (x.floor() as u32).min(lv.res - 1);
            let t = x - c[a] as f32;
            wt[a] = [1.0 - t, t];
        }
        // Per-axis terms of the two corner coordinates, combined per corner below.
        let mut term = [[0u32; 2]; 3];
        if lv.dense {
            let n1 = lv.res + 1;
            let stride = [1, n1, n1 * n1];
            for a in 0..3 {
                term[a] = [c[a] * stride[a], (c[a] + 1) * stride[a]];
            }
        } else {
            for a in 0..3 {
                term[a] = [
                    c[a].wrapping_mul(PRIMES[a]),
                    (c[a] + 1).wrapping_mul(PRIMES[a]),
                ];
            }
        }
        let mut idx = [0usize; 8];
        let mut w = [0f32; 8];
        for k in 0..8 {
            let (bx, by, bz) = (k & 1, (k >> 1) & 1, k >> 2);
            let local = if lv.dense {
                term[0][bx] + term[1][by] + term[2][bz]
            } else {
                (term[0][bx] ^ term[1][by] ^ term[2][bz]) & lv.mask
            };
            idx[k] = lv.offset + local as usize;
            w[k] = wt[0][bx] * wt[1][by] * wt[2][bz];
        }
        (idx, w)
    }

    /// The hash-grid encoding of a batch into the column-major `(L F) x n` matrix `out`.
    pub fn encode(&self, positions: &[[f32; 3]], out: &mut [f32]) {
        let (nf, d) = (self.config.features, self.encoding_dim());
        debug_assert_eq!(out.len(), d * positions.len());
        let table = &self.params[..self.table_len];
        for (p, o) in positions.iter().zip(out.chunks_exact_mut(d)) {
            let u = self.normalise(*p);
            for (lv, ol) in self.levels.iter().zip(o.chunks_exact_mut(nf)) {
                let (idx, w) = Self::corners(lv, u);
                ol.fill(0.0);
                for k in 0..8 {
                    let e = &table[idx[k] * nf..idx[k] * nf + nf];
                    for (of, ef) in ol.iter_mut().zip(e) {
                        *of += w[k] * ef;
                    }
                }
            }
        }
    }

    /// Backward of [`HashGridField::encode`]: adds `dL/dtable` into `grad` (the full flat
    /// gradient) given `d_out`, the column-major `(L F) x n` gradient of the encoding.
    pub fn encode_backward(&self, positions: &[[f32; 3]], d_out: &[f32], grad: &mut [f32]) {
        let (nf, d) = (self.config.features, self.encoding_dim());
        let table = &mut grad[..self.table_len];
        for (p, g) in positions.iter().zip(d_out.chunks_exact(d)) {
            let u = self.normalise(*p);
            for (lv, gl) in self.levels.iter().zip(g.chunks_exact(nf)) {
                let (idx, w) = Self::corners(lv, u);
                for k in 0..8 {
                    let e = &mut table[idx[k] * nf..idx[k] * nf + nf];
                    for (ef, gf) in e.iter_mut().zip(gl) {
                        *ef += w[k] * gf;
                    }
                }
            }
        }
    }

    /// [`Field::touched`] straight into a [`TouchedSet`], without the intermediate list
    /// (several times cheaper for large batches: no 16 indices per sample and level to write
    /// and read back).
    pub fn touched_into(&self, tape: &HashGridTape, set: &mut TouchedSet) {
        let nf = self.config.features;
        let mut last = [[usize::MAX; 8]; 64];
        for p in &tape.positions {
            let u = self.normalise(*p);
            for (lv, prev) in self.levels.iter().zip(last.iter_mut()) {
                let (idx, _) = Self::corners(lv, u);
                if idx == *prev {
                    continue;
                }
                *prev = idx;
                for e in idx {
                    set.insert_range(e * nf..(e + 1) * nf);
                }
            }
        }
        set.insert_range(self.table_len..self.params.len());
    }

    /// The hidden layers of one batch, from the encoding in `enc` to `hidden[last]`.
    fn mlp_trunk(&self, enc: &[f32], n: usize, hidden: &mut [Vec<f32>]) {
        let (h, d) = (self.config.hidden, self.encoding_dim());
        for i in 0..self.hidden.len() {
            let (done, rest) = hidden.split_at_mut(i);
            let input: Block<'_> = match done.last() {
                Some(v) => (&v[..], h),
                None => (enc, d),
            };
            let y = sized(&mut rest[0], h * n);
            self.hidden[i].forward(&self.params, &[input], n, y);
            relu(y);
        }
    }

    fn density_chunk(
        &self,
        positions: &[[f32; 3]],
        edge: &mut [f32],
        enc: &mut Vec<f32>,
        hidden: &mut Vec<Vec<f32>>,
    ) {
        let n = positions.len();
        self.encode(positions, sized(enc, self.encoding_dim() * n));
        hidden.resize_with(self.hidden.len(), Vec::new);
        self.mlp_trunk(enc, n, hidden);
        let h = hidden.last().map_or(&[][..], |v| &v[..]);
        self.edge_head
            .forward(&self.params, &[(h, self.config.hidden)], n, edge);
        sigmoid_slice(edge);
    }
}

impl crate::SpecField for HashGridField {
    fn spec(&self) -> crate::FieldSpec {
        crate::FieldSpec::Hashgrid(self.config.clone())
    }
}

impl Field for HashGridField {
    type Tape = HashGridTape;

    fn params(&self) -> &[f32] {
        &self.params
    }

    fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    fn forward(
        &self,
        positions: &[[f32; 3]],
        directions: &[[f32; 3]],
        edge: &mut [f32],
        gray: &mut [f32],
        tape: &mut HashGridTape,
    ) {
        let n = positions.len();
        let (h, gh, dd) = (
            self.config.hidden,
            self.config.gray_hidden,
            self.dir_enc.dim(),
        );
        let p = &self.params;
        tape.n = n;
        tape.positions.clear();
        tape.positions.extend_from_slice(positions);
        self.encode(positions, sized(&mut tape.enc, self.encoding_dim() * n));
        self.dir_enc
            .encode(directions, sized(&mut tape.d_enc, dd * n));
        tape.hidden.resize_with(self.hidden.len(), Vec::new);
        self.mlp_trunk(&tape.enc, n, &mut tape.hidden);
        let hl = tape.hidden.last().map_or(&[][..], |v| &v[..]);
        let e = sized(&mut tape.edge, n);
        self.edge_head.forward(p, &[(hl, h)], n, e);
        sigmoid_slice(e);
        edge.copy_from_slice(e);
        let g1 = sized(&mut tape.gray_h, gh * n);
        self.gray_hidden
            .forward(p, &[(hl, h), (&tape.d_enc, dd)], n, g1);
        relu(g1);
        let g = sized(&mut tape.gray, n);
        self.gray_head.forward(p, &[(&tape.gray_h, gh)], n, g);
        sigmoid_slice(g);
        gray.copy_from_slice(g);
    }

    fn backward(&self, tape: &HashGridTape, d_edge: &[f32], d_gray: &[f32], grad: &mut [f32]) {
        let n = tape.n;
        let (h, gh, dd, d) = (
            self.config.hidden,
            self.config.gray_hidden,
            self.dir_enc.dim(),
            self.encoding_dim(),
        );
        let p = &self.params;
        // Per-call scratch: small next to the batch's own work.
        let mut dz = vec![0.0f32; n];
        let mut dg1 = vec![0.0f32; gh * n];
        let mut da = vec![0.0f32; h * n];
        let mut db = vec![0.0f32; h * n];
        let mut denc = vec![0.0f32; d * n];
        sigmoid_backward(&tape.gray, d_gray, &mut dz);
        self.gray_head.backward(
            p,
            &[(&tape.gray_h, gh)],
            n,
            &dz,
            grad,
            &mut [Some(&mut dg1)],
            Accum::Replace,
        );
        relu_backward(&tape.gray_h, &mut dg1);
        let hl = &tape.hidden[tape.hidden.len() - 1][..];
        self.gray_hidden.backward(
            p,
            &[(hl, h), (&tape.d_enc, dd)],
            n,
            &dg1,
            grad,
            &mut [Some(&mut da), None],
            Accum::Replace,
        );
        sigmoid_backward(&tape.edge, d_edge, &mut dz);
        self.edge_head.backward(
            p,
            &[(hl, h)],
            n,
            &dz,
            grad,
            &mut [Some(&mut da)],
            Accum::Add,
        );
        for i in (0..self.hidden.len()).rev() {
            relu_backward(&tape.hidden[i], &mut da);
            if i == 0 {
                self.hidden[0].backward(
                    p,
                    &[(&tape.enc, d)],
                    n,
                    &da,
                    grad,
                    &mut [Some(&mut denc)],
                    Accum::Replace,
                );
            } else {
                self.hidden[i].backward(
                    p,
                    &[(&tape.hidden[i - 1], h)],
                    n,
                    &da,
                    grad,
                    &mut [Some(&mut db)],
                    Accum::Replace,
                );
                std::mem::swap(&mut da, &mut db);
            }
        }
        self.encode_backward(&tape.positions, &denc, grad);
    }

    fn edge_density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        positions
            .par_chunks(DENSITY_CHUNK)
            .zip(edge.par_chunks_mut(DENSITY_CHUNK))
            .for_each_init(
                || (Vec::new(), Vec::new()),
                |(enc, hidden), (pos, e)| self.density_chunk(pos, e, enc, hidden),
            );
    }

    /// Every table parameter of the 8 corners on every level of every sample, then all MLP
    /// parameters. Duplicates are allowed; a sample in the same cell as the previous one (the
    /// common case along a ray on coarse levels) adds nothing.
    fn touched(&self, tape: &HashGridTape, out: &mut Vec<u32>) {
        let nf = self.config.features;
        // All 8 corners compared: on hashed levels two cells may share one corner's entry.
        let mut last = [[usize::MAX; 8]; 64];
        for p in &tape.positions {
            let u = self.normalise(*p);
            for (lv, prev) in self.levels.iter().zip(last.iter_mut()) {
                let (idx, _) = Self::corners(lv, u);
                if idx == *prev {
                    continue;
                }
                *prev = idx;
                for e in idx {
                    out.extend((0..nf).map(|f| (e * nf + f) as u32));
                }
            }
        }
        out.extend(self.table_len as u32..self.params.len() as u32);
    }
}

/// A set of parameter indices that merges [`Field::touched`] lists (duplicates allowed) into
/// unique, ascending indices for [`crate::Adam::step_sparse`].
///
/// Insertion sets a bit per index; [`TouchedSet::indices`] lists the set bits in ascending
/// order (so the optimiser walks its state forwards, which the hardware prefetcher likes). Both
/// it and [`TouchedSet::clear`] scan the bitmap, `n / 64` words: a 10 M-parameter hash grid
/// costs 164 k word reads, far below a dense Adam step over the same parameters.
///
/// ```
/// use nef_field::TouchedSet;
/// let mut s = TouchedSet::new(10);
/// s.extend(&[3, 7, 3, 1]);
/// s.extend(&[7, 9]);
/// assert_eq!(s.indices(), &[1, 3, 7, 9]);
/// let mut grad = vec![1.0f32; 10];
/// s.zero(&mut grad); // reset the touched gradients for the next step
/// assert_eq!(grad[3], 0.0);
/// assert_eq!(grad[0], 1.0);
/// s.clear();
/// assert!(s.indices().is_empty());
/// ```
#[derive(Debug, Clone, Default)]
pub struct TouchedSet {
    bits: Vec<u64>,
    list: Vec<u32>,
    /// `list` is out of date with `bits`.
    stale: bool,
}

impl TouchedSet {
    /// An empty set over `n` parameters.
    pub fn new(n: usize) -> Self {
        Self {
            bits: vec![0; n.div_ceil(64)],
            list: Vec::new(),
            stale: false,
        }
    }

    /// Inserts indices; out-of-range ones are ignored.
    pub fn extend(&mut self, indices: &[u32]) {
        for &i in indices {
            if let Some(word) = self.bits.get_mut((i / 64) as usize) {
                *word |= 1 << (i % 64);
            }
        }
        self.stale = true;
    }

    /// Inserts the indices `range` (clipped to the set's size).
    #[inline]
    pub fn insert_range(&mut self, range: std::ops::Range<usize>) {
        let end = range.end.min(self.bits.len() * 64);
        for i in range.start..end {
            self.bits[i / 64] |= 1 << (i % 64);
        }
        self.stale = true;
    }

    /// The unique indices, ascending.
    pub fn indices(&mut self) -> &[u32] {
        if self.stale {
            self.list.clear();
            for (w, &word) in self.bits.iter().enumerate() {
                let mut b = word;
                while b != 0 {
                    self.list.push(w as u32 * 64 + b.trailing_zeros());
                    b &= b - 1;
                }
            }
            self.stale = false;
        }
        &self.list
    }

    /// Sets `grad[i] = 0` for every index in the set.
    pub fn zero(&mut self, grad: &mut [f32]) {
        for &i in self.indices() {
            if let Some(g) = grad.get_mut(i as usize) {
                *g = 0.0;
            }
        }
    }

    /// Empties the set.
    pub fn clear(&mut self) {
        self.bits.fill(0);
        self.list.clear();
        self.stale = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Adam;
    use crate::gradcheck::{GradCheckConfig, check_field};

    fn small() -> HashGridConfig {
        HashGridConfig {
            levels: 4,
            features: 2,
            log2_table: 8,
            base_resolution: 2,
            max_resolution: 16,
            hidden: 16,
            hidden_layers: 2,
            dir_freqs: 1,
            gray_hidden: 8,
            init_scale: 0.5,
            ..Default::default()
        }
    }

    #[test]
    fn levels_are_dense_then_hashed() {
        let f = HashGridField::new(small(), 0).unwrap();
        assert_eq!(f.resolutions(), vec![2, 4, 8, 16]);
        let dense: Vec<bool> = f.levels.iter().map(|l| l.dense).collect();
        // 3^3 = 27, 5^3 = 125 fit in 256 entries; 9^3 = 729 does not.
        assert_eq!(dense, vec![true, true, false, false]);
        assert_eq!(f.table_len(), (27 + 125 + 256 + 256) * 2);
        let d = HashGridField::new(HashGridConfig::default(), 0).unwrap();
        assert_eq!(d.resolutions()[0], 16);
        assert_eq!(*d.resolutions().last().unwrap(), 512);
    }

    #[test]
    fn interpolation_reproduces_vertices_and_is_linear_between() {
        let mut cfg = small();
        cfg.levels = 1;
        cfg.min = [0.0; 3];
        cfg.max = [1.0; 3];
        let f = HashGridField::new(cfg, 3).unwrap();
        let lv = f.levels[0];
        let t = &f.params[..f.table_len];
        let vert = |x: usize, y: usize, z: usize, c: usize| t[(x + 3 * (y + 3 * z)) * 2 + c];
        let mut out = [0.0f32; 2];
        f.encode(&[[0.5, 0.0, 1.0]], &mut out);
        assert!((out[0] - vert(1, 0, 2, 0)).abs() < 1e-6);
        f.encode(&[[0.25, 0.0, 0.0]], &mut out);
        let mid = 0.5 * (vert(0, 0, 0, 1) + vert(1, 0, 0, 1));
        assert!((out[1] - mid).abs() < 1e-6);
        assert!(lv.dense);
    }

    #[test]
    fn interpolation_backward_matches_fd() {
        let f = HashGridField::new(small(), 4).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let n = 7;
        let pos: Vec<[f32; 3]> = (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-0.2..1.2)))
            .collect();
        let d = f.encoding_dim();
        let r: Vec<f32> = (0..d * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut grad = vec![0.0; f.num_params()];
        f.encode_backward(&pos, &r, &mut grad);
        let loss = |g: &HashGridField| {
            let mut out = vec![0.0; d * n];
            g.encode(&pos, &mut out);
            out.iter()
                .zip(&r)
                .map(|(a, b)| *a as f64 * *b as f64)
                .sum::<f64>()
        };
        let mut g = f.clone();
        let h = 1e-2;
        let mut nonzero = 0;
        for (i, &gi) in grad.iter().enumerate().take(f.table_len()) {
            let p0 = g.params[i];
            g.params[i] = p0 + h;
            let lp = loss(&g);
            g.params[i] = p0 - h;
            let lm = loss(&g);
            g.params[i] = p0;
            let fd = (lp - lm) / (2.0 * h as f64);
            assert!((fd - gi as f64).abs() < 1e-4, "{i}: {fd} vs {gi}");
            nonzero += (gi != 0.0) as usize;
        }
        assert!(nonzero > 50);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut f = HashGridField::new(small(), 7).unwrap();
        let cfg = GradCheckConfig {
            bounds: ([-0.1; 3], [1.1; 3]),
            ..Default::default()
        };
        let r = check_field(&mut f, &cfg).unwrap();
        assert!(r.checked > 100, "{r:?}");
        // The default (large) config too, on fewer parameters.
        let mut f = HashGridField::new(HashGridConfig::default(), 8).unwrap();
        let cfg = GradCheckConfig { params: 200, ..cfg };
        check_field(&mut f, &cfg).unwrap();
    }

    #[test]
    fn sparse_adam_steps_only_touched_parameters() {
        let mut f = HashGridField::new(small(), 9).unwrap();
        let pos = [[0.3, 0.4, 0.5], [0.31, 0.42, 0.5]];
        let dir = [[0.0, 0.0, 1.0]; 2];
        let mut tape = HashGridTape::default();
        let (mut e, mut g) = ([0.0; 2], [0.0; 2]);
        f.forward(&pos, &dir, &mut e, &mut g, &mut tape);
        let mut grad = vec![0.0; f.num_params()];
        f.backward(&tape, &[1.0, -1.0], &[0.5, 0.5], &mut grad);
        let mut touched = Vec::new();
        f.touched(&tape, &mut touched);
        let mut set = TouchedSet::new(f.num_params());
        set.extend(&touched);
        let mut direct = TouchedSet::new(f.num_params());
        f.touched_into(&tape, &mut direct);
        assert_eq!(direct.indices(), set.indices());
        let before = f.params.clone();
        let mut opt = Adam::new(f.num_params(), Default::default());
        opt.step_sparse(&mut f.params, &grad, set.indices());
        set.zero(&mut grad);
        assert!(grad.iter().all(|&v| v == 0.0));
        let changed = (0..before.len())
            .filter(|&i| before[i] != f.params[i])
            .count();
        assert!(changed > 0 && changed <= set.indices().len());
        let untouched = f.table_len()
            - set
                .indices()
                .iter()
                .filter(|&&i| (i as usize) < f.table_len())
                .count();
        assert!(untouched > 0);
    }

    /// Fits the edge density to a thin sphere shell with sparse Adam steps: the pieces a
    /// training loop uses (forward, backward, touched, TouchedSet, step_sparse) work together.
    #[test]
    fn sparse_training_fits_a_shell() {
        let cfg = HashGridConfig {
            levels: 8,
            log2_table: 14,
            max_resolution: 128,
            hidden: 32,
            ..Default::default()
        };
        let mut f = HashGridField::new(cfg, 1).unwrap();
        let target = |p: [f32; 3]| {
            let r = ((p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.5).powi(2)).sqrt();
            if (r - 0.3).abs() < 0.05 { 1.0 } else { 0.0 }
        };
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let mut opt = Adam::new(
            f.num_params(),
            crate::AdamConfig {
                lr: 1e-2,
                ..Default::default()
            },
        );
        let mut grad = vec![0.0; f.num_params()];
        let (mut set, mut list) = (TouchedSet::new(f.num_params()), Vec::new());
        let mut tape = HashGridTape::default();
        let n = 512;
        let mut losses = Vec::new();
        for _ in 0..300 {
            let pos: Vec<[f32; 3]> = (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
                .collect();
            let dir = vec![[0.0, 0.0, 1.0]; n];
            let (mut e, mut g) = (vec![0.0; n], vec![0.0; n]);
            f.forward(&pos, &dir, &mut e, &mut g, &mut tape);
            let mut de = vec![0.0; n];
            let mut loss = 0.0;
            for i in 0..n {
                let r = e[i] - target(pos[i]);
                loss += r * r / n as f32;
                de[i] = 2.0 * r / n as f32;
            }
            losses.push(loss);
            f.backward(&tape, &de, &vec![0.0; n], &mut grad);
            list.clear();
            f.touched(&tape, &mut list);
            set.extend(&list);
            opt.step_sparse(&mut f.params, &grad, set.indices());
            set.zero(&mut grad);
            set.clear();
        }
        let first: f32 = losses[..10].iter().sum::<f32>() / 10.0;
        let last: f32 = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
        assert!(last < 0.3 * first, "loss {first} -> {last}");
    }

    #[test]
    fn density_matches_forward_and_checkpoint_round_trips() {
        let f = HashGridField::new(small(), 10).unwrap();
        let n = 5000;
        let pos: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let t = i as f32 / n as f32;
                [t, (3.0 * t).fract(), (11.0 * t).fract()]
            })
            .collect();
        let dir = vec![[1.0, 0.0, 0.0]; n];
        let (mut e, mut g, mut e2) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        f.forward(&pos, &dir, &mut e, &mut g, &mut HashGridTape::default());
        f.edge_density(&pos, &mut e2);
        assert!(e.iter().zip(&e2).all(|(a, b)| (a - b).abs() < 1e-6));
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("hg.nef");
        crate::FieldCheckpoint::of(&f, crate::CheckpointMeta::default())
            .save(&path)
            .unwrap();
        let ckpt = crate::FieldCheckpoint::load(&path).unwrap();
        let (r, _) = crate::AnyField::load(&path).unwrap();
        assert!(matches!(r, crate::AnyField::Hashgrid(_)));
        let mut e3 = vec![0.0; n];
        crate::EdgeDensity::density(&r, &pos, &mut e3);
        assert_eq!(e2, e3);
        let mut short = ckpt.clone();
        short.params.truncate(10);
        let e = crate::AnyField::from_checkpoint(&short, &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("hg.nef") && e.contains("parameters"), "{e}");
        let mut badcfg = ckpt;
        if let crate::FieldSpec::Hashgrid(c) = &mut badcfg.spec {
            c.max = [-1.0, 1.0, 1.0];
        }
        let e = crate::AnyField::from_checkpoint(&badcfg, &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("box"), "{e}");
    }
}
