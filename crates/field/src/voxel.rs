//! A dense voxel grid of edge-density and gray logits with trilinear interpolation: the fast
//! CPU field.
//!
//! The grid has `n^3` vertices spanning the box `[min, max]`; a position's logits are the
//! trilinear blend of its cell's 8 corners and the outputs are their sigmoids. Positions
//! outside the box read edge = gray = 0 and get no gradient. Training goes coarse-to-fine
//! with [`VoxelField::upsampled`]; [`VoxelField::touched_indices`] lists the parameters a
//! batch touched so the optimiser can update only those ([`crate::Adam::step_sparse`]).

use serde::{Deserialize, Serialize};

use crate::{Field, FieldError, TouchMask};

/// How a [`VoxelField`]'s parameters are ordered in memory (and in its files).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoxelLayout {
    /// All `n^3` edge logits (x fastest), then all gray logits: the order of the files
    /// written before layouts existed.
    #[default]
    Planar,
    /// Bricks of 8^3 vertices (bricks and vertices in them x fastest), each vertex's edge
    /// and gray logits side by side. The corners a ray's samples read share cache lines and
    /// pages, so a training step touches a compact share of the grid, and the optimiser's
    /// moments of bricks no ray reaches are never paged in. Needs a resolution that is a
    /// multiple of 8.
    Bricked,
}

/// Vertices per brick axis of [`VoxelLayout::Bricked`].
const BRICK: usize = 8;

/// The configuration of a [`VoxelField`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VoxelConfig {
    /// Vertices per axis (at least 2).
    pub resolution: usize,
    /// Lower corner of the grid box (world frame).
    pub min: [f32; 3],
    /// Upper corner of the grid box (world frame).
    pub max: [f32; 3],
    /// Initial edge logit of every vertex (sigmoid(-4) = 0.018: nearly empty space).
    pub init_edge_logit: f32,
    /// Initial gray logit of every vertex.
    pub init_gray_logit: f32,
    /// The memory order of the parameters (files without it are planar).
    #[serde(default)]
    pub layout: VoxelLayout,
}

impl Default for VoxelConfig {
    fn default() -> Self {
        Self {
            resolution: 64,
            min: [-0.1; 3],
            max: [1.1; 3],
            init_edge_logit: -4.0,
            init_gray_logit: -4.0,
            layout: VoxelLayout::Planar,
        }
    }
}

impl VoxelConfig {
    pub(crate) fn validate(&self) -> Result<(), FieldError> {
        let bad = |detail: String| Err(FieldError::InvalidConfig { detail });
        if self.resolution < 2 || self.resolution > 1024 {
            return bad(format!(
                "voxel resolution {} is outside 2..=1024",
                self.resolution
            ));
        }
        for a in 0..3 {
            if !(self.min[a].is_finite() && self.max[a].is_finite() && self.min[a] < self.max[a]) {
                return bad(format!(
                    "voxel box axis {a}: min {} must be below max {} (both finite)",
                    self.min[a], self.max[a]
                ));
            }
        }
        if !(self.init_edge_logit.is_finite() && self.init_gray_logit.is_finite()) {
            return bad("voxel initial logits must be finite".into());
        }
        if self.layout == VoxelLayout::Bricked && !self.resolution.is_multiple_of(BRICK) {
            return bad(format!(
                "a bricked voxel grid needs a resolution that is a multiple of {BRICK}, not {}",
                self.resolution
            ));
        }
        Ok(())
    }
}

/// One sample's interpolation record: the base vertex (`i | j << 10 | k << 20`, `u32::MAX`
/// outside the grid), the fractional offsets in the cell, and the outputs (for the sigmoid
/// derivatives).
#[derive(Debug, Clone, Copy, Default)]
struct Sample {
    base: u32,
    frac: [f32; 3],
    edge: f32,
    gray: f32,
}

/// Per-batch record of a [`VoxelField`] forward pass.
#[derive(Debug, Default)]
pub struct VoxelTape {
    samples: Vec<Sample>,
}

/// A dense voxel grid of edge and gray logits (parameters: `n^3` edge logits, then `n^3`
/// gray logits, x fastest).
#[derive(Debug, Clone)]
pub struct VoxelField {
    config: VoxelConfig,
    params: Vec<f32>,
    /// World-to-grid scale per axis, `(n - 1) / (max - min)`.
    scale: [f32; 3],
    /// The edge logit of vertex `(i, j, k)` is at `axis[0][i] + axis[1][j] + axis[2][k]`
    /// (both layouts split that way) and its gray logit `gray` further on.
    axis: [Vec<u32>; 3],
    gray: usize,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl VoxelField {
    /// A grid with every vertex at the configured initial logits.
    pub fn new(config: VoxelConfig) -> Result<Self, FieldError> {
        config.validate()?;
        let n3 = config.resolution.pow(3);
        let mut f = Self::from_parts(config, vec![config.init_edge_logit; 2 * n3]);
        match config.layout {
            VoxelLayout::Planar => f.params[n3..].fill(config.init_gray_logit),
            VoxelLayout::Bricked => {
                for pair in f.params.chunks_exact_mut(2) {
                    pair[1] = config.init_gray_logit;
                }
            }
        }
        Ok(f)
    }

    fn from_parts(config: VoxelConfig, params: Vec<f32>) -> Self {
        let n = config.resolution;
        let scale = std::array::from_fn(|a| (n as f32 - 1.0) / (config.max[a] - config.min[a]));
        let (axis, gray) = match config.layout {
            VoxelLayout::Planar => {
                let s = [1, n, n * n];
                (
                    s.map(|s| (0..n).map(|i| (i * s) as u32).collect()),
                    n * n * n,
                )
            }
            VoxelLayout::Bricked => {
                // Brick strides (a brick is 2 * 8^3 values), then vertex strides inside it.
                let nb = n / BRICK;
                let brick = 2 * BRICK.pow(3);
                let outer = [brick, brick * nb, brick * nb * nb];
                let inner = [2, 2 * BRICK, 2 * BRICK * BRICK];
                let axis = std::array::from_fn(|a| {
                    (0..n)
                        .map(|i| ((i / BRICK) * outer[a] + (i % BRICK) * inner[a]) as u32)
                        .collect()
                });
                (axis, 1)
            }
        };
        Self {
            config,
            params,
            scale,
            axis,
            gray,
        }
    }

    /// The index of vertex `(i, j, k)`'s edge logit in [`Field::params`] (its gray logit is
    /// at [`VoxelField::gray_offset`] further on).
    ///
    /// # Panics
    /// If a coordinate is not below the resolution.
    pub fn edge_index(&self, i: usize, j: usize, k: usize) -> usize {
        (self.axis[0][i] + self.axis[1][j] + self.axis[2][k]) as usize
    }

    /// How far a vertex's gray logit is from its edge logit in [`Field::params`].
    pub fn gray_offset(&self) -> usize {
        self.gray
    }

    /// The parameter indices of the 8 corners (edge logits) of the cell at packed `base`.
    #[inline]
    fn corners(&self, base: u32) -> [usize; 8] {
        let (i, j, k) = (
            (base & 1023) as usize,
            (base >> 10 & 1023) as usize,
            (base >> 20) as usize,
        );
        let [ax, ay, az] = &self.axis;
        let (x, y, z) = ([ax[i], ax[i + 1]], [ay[j], ay[j + 1]], [az[k], az[k + 1]]);
        std::array::from_fn(|c| (x[c & 1] + y[(c >> 1) & 1] + z[c >> 2]) as usize)
    }

    /// The configuration.
    pub fn config(&self) -> &VoxelConfig {
        &self.config
    }

    /// Vertices per axis.
    pub fn resolution(&self) -> usize {
        self.config.resolution
    }

    /// World position of vertex `(i, j, k)`.
    pub fn vertex_position(&self, i: usize, j: usize, k: usize) -> [f32; 3] {
        let ijk = [i, j, k];
        std::array::from_fn(|a| self.config.min[a] + ijk[a] as f32 / self.scale[a])
    }

    /// Sets every vertex's edge logit to `f(i, j, k)`, e.g. for an initialisation from
    /// back-projection.
    pub fn set_edge_logits(&mut self, mut f: impl FnMut(usize, usize, usize) -> f32) {
        let n = self.config.resolution;
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let idx = self.edge_index(i, j, k);
                    self.params[idx] = f(i, j, k);
                }
            }
        }
    }

    /// The same field resampled on an `resolution^3` grid (trilinear in the logits), for
    /// coarse-to-fine training.
    pub fn upsampled(&self, resolution: usize) -> Result<Self, FieldError> {
        let config = VoxelConfig {
            resolution,
            ..self.config
        };
        config.validate()?;
        let mut out = Self::new(config)?;
        let r = resolution;
        use rayon::prelude::*;
        match config.layout {
            VoxelLayout::Planar => {
                let (edge, gray) = out.params.split_at_mut(r * r * r);
                edge.par_chunks_mut(r * r)
                    .zip(gray.par_chunks_mut(r * r))
                    .enumerate()
                    .for_each(|(k, (e_slab, g_slab))| {
                        for j in 0..r {
                            for i in 0..r {
                                let p = out_vertex(&config, i, j, k);
                                let (le, lg) = self.logits_at(p);
                                e_slab[j * r + i] = le;
                                g_slab[j * r + i] = lg;
                            }
                        }
                    });
            }
            VoxelLayout::Bricked => {
                let nb = r / BRICK;
                out.params
                    .par_chunks_mut(2 * BRICK.pow(3))
                    .enumerate()
                    .for_each(|(b, brick)| {
                        let (bi, bj, bk) = (b % nb, b / nb % nb, b / (nb * nb));
                        for (v, pair) in brick.chunks_exact_mut(2).enumerate() {
                            let (i, j, k) = (v % BRICK, v / BRICK % BRICK, v / (BRICK * BRICK));
                            let p =
                                out_vertex(&config, bi * BRICK + i, bj * BRICK + j, bk * BRICK + k);
                            let (le, lg) = self.logits_at(p);
                            pair[0] = le;
                            pair[1] = lg;
                        }
                    });
            }
        }
        Ok(out)
    }

    /// Interpolated (edge, gray) logits at a position, clamped into the box.
    fn logits_at(&self, p: [f32; 3]) -> (f32, f32) {
        let mut s = self.locate_clamped(p);
        if s.base == u32::MAX {
            s.base = 0;
        }
        let corners = self.corners(s.base);
        let w = corner_weights(s.frac);
        let (mut le, mut lg) = (0.0, 0.0);
        for c in 0..8 {
            le += w[c] * self.params[corners[c]];
            lg += w[c] * self.params[corners[c] + self.gray];
        }
        (le, lg)
    }

    fn locate_clamped(&self, p: [f32; 3]) -> Sample {
        let n = self.config.resolution;
        let mut q = [0.0f32; 3];
        for a in 0..3 {
            q[a] = ((p[a] - self.config.min[a]) * self.scale[a]).clamp(0.0, (n - 1) as f32);
        }
        self.cell_of(q)
    }

    /// Base vertex and fractions of a grid-space point already known to be inside.
    fn cell_of(&self, q: [f32; 3]) -> Sample {
        let n = self.config.resolution;
        let mut base = [0usize; 3];
        let mut frac = [0.0f32; 3];
        for a in 0..3 {
            // The upper face belongs to the last cell, so the +1 corner stays inside.
            // q >= 0 here, where truncation is the floor (no libm call).
            let i = (q[a] as usize).min(n - 2);
            base[a] = i;
            frac[a] = q[a] - i as f32;
        }
        Sample {
            base: (base[0] | base[1] << 10 | base[2] << 20) as u32,
            frac,
            edge: 0.0,
            gray: 0.0,
        }
    }

    /// Locates a world position: `base == u32::MAX` when it lies outside the box.
    #[inline]
    fn locate(&self, p: &[f32; 3]) -> Sample {
        let n1 = (self.config.resolution - 1) as f32;
        let mut q = [0.0f32; 3];
        for a in 0..3 {
            q[a] = (p[a] - self.config.min[a]) * self.scale[a];
            // Written to also reject NaN.
            if !(q[a] >= 0.0 && q[a] <= n1) {
                return Sample {
                    base: u32::MAX,
                    ..Sample::default()
                };
            }
        }
        self.cell_of(q)
    }

    #[inline]
    fn eval(&self, s: &mut Sample, want_gray: bool) {
        if s.base == u32::MAX {
            return;
        }
        let corners = self.corners(s.base);
        let w = corner_weights(s.frac);
        let mut le = 0.0;
        let mut lg = 0.0;
        for c in 0..8 {
            le += w[c] * self.params[corners[c]];
            if want_gray {
                lg += w[c] * self.params[corners[c] + self.gray];
            }
        }
        s.edge = sigmoid(le);
        s.gray = if want_gray { sigmoid(lg) } else { 0.0 };
    }

    /// The backward pass over `tape`, calling `touch` with every parameter it adds to (so
    /// that the touch marks need no second pass).
    #[inline]
    fn backward_with(
        &self,
        tape: &VoxelTape,
        d_edge: &[f32],
        d_gray: &[f32],
        grad: &mut [f32],
        mut touch: impl FnMut(usize),
    ) {
        for ((s, de), dg) in tape.samples.iter().zip(d_edge).zip(d_gray) {
            if s.base == u32::MAX {
                continue;
            }
            let dle = de * s.edge * (1.0 - s.edge);
            let dlg = dg * s.gray * (1.0 - s.gray);
            let w = corner_weights(s.frac);
            let corners = self.corners(s.base);
            for c in 0..8 {
                grad[corners[c]] += w[c] * dle;
                grad[corners[c] + self.gray] += w[c] * dlg;
                touch(corners[c]);
                touch(corners[c] + self.gray);
            }
        }
    }

    /// Appends the parameter indices (edge and gray) that the batch recorded in `tape`
    /// touches, duplicates included: the only entries `backward` can make non-zero.
    pub fn touched_indices(&self, tape: &VoxelTape, out: &mut Vec<u32>) {
        for s in &tape.samples {
            if s.base == u32::MAX {
                continue;
            }
            for idx in self.corners(s.base) {
                out.push(idx as u32);
                out.push((idx + self.gray) as u32);
            }
        }
    }
}

fn out_vertex(config: &VoxelConfig, i: usize, j: usize, k: usize) -> [f32; 3] {
    let n1 = (config.resolution - 1) as f32;
    let ijk = [i, j, k];
    std::array::from_fn(|a| config.min[a] + (config.max[a] - config.min[a]) * ijk[a] as f32 / n1)
}

#[inline]
fn corner_weights(f: [f32; 3]) -> [f32; 8] {
    std::array::from_fn(|c| {
        let wx = if c & 1 == 1 { f[0] } else { 1.0 - f[0] };
        let wy = if c & 2 == 2 { f[1] } else { 1.0 - f[1] };
        let wz = if c & 4 == 4 { f[2] } else { 1.0 - f[2] };
        wx * wy * wz
    })
}

impl crate::SpecField for VoxelField {
    fn spec(&self) -> crate::FieldSpec {
        crate::FieldSpec::Voxel(self.config)
    }
}

impl Field for VoxelField {
    type Tape = VoxelTape;

    fn params(&self) -> &[f32] {
        &self.params
    }

    fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    fn forward(
        &self,
        positions: &[[f32; 3]],
        _directions: &[[f32; 3]],
        edge: &mut [f32],
        gray: &mut [f32],
        tape: &mut VoxelTape,
    ) {
        tape.samples.clear();
        tape.samples.reserve(positions.len());
        for ((p, e), g) in positions.iter().zip(edge.iter_mut()).zip(gray.iter_mut()) {
            let mut s = self.locate(p);
            self.eval(&mut s, true);
            *e = s.edge;
            *g = s.gray;
            tape.samples.push(s);
        }
    }

    fn backward(&self, tape: &VoxelTape, d_edge: &[f32], d_gray: &[f32], grad: &mut [f32]) {
        self.backward_with(tape, d_edge, d_gray, grad, |_| {});
    }

    fn edge_density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        for (p, e) in positions.iter().zip(edge.iter_mut()) {
            let mut s = self.locate(p);
            self.eval(&mut s, false);
            *e = s.edge;
        }
    }

    fn touched(&self, tape: &VoxelTape, out: &mut Vec<u32>) {
        self.touched_indices(tape, out);
    }

    fn mark_touched(&self, tape: &VoxelTape, _scratch: &mut Vec<u32>, mask: &mut TouchMask) {
        for s in &tape.samples {
            if s.base == u32::MAX {
                continue;
            }
            for idx in self.corners(s.base) {
                mask.set(idx);
                mask.set(idx + self.gray);
            }
        }
    }

    fn backward_marking(
        &self,
        tape: &VoxelTape,
        d_edge: &[f32],
        d_gray: &[f32],
        grad: &mut [f32],
        _scratch: &mut Vec<u32>,
        mask: &mut TouchMask,
    ) {
        self.backward_with(tape, d_edge, d_gray, grad, |i| mask.set(i));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_field(n: usize, seed: u64) -> VoxelField {
        random_field_in(n, seed, VoxelLayout::Planar)
    }

    fn random_field_in(n: usize, seed: u64, layout: VoxelLayout) -> VoxelField {
        let mut f = VoxelField::new(VoxelConfig {
            resolution: n,
            min: [0.0; 3],
            max: [1.0; 3],
            layout,
            ..Default::default()
        })
        .unwrap();
        let mut rng = rand_pcg::Pcg32::seed_from_u64(seed);
        for p in f.params_mut() {
            *p = rng.random_range(-2.0..2.0);
        }
        f
    }

    #[test]
    fn interpolates_vertices_and_rejects_outside() {
        let f = random_field(4, 1);
        let p = f.vertex_position(1, 2, 3);
        let (mut e, mut g) = ([0.0], [0.0]);
        f.forward(&[p], &[[0.0; 3]], &mut e, &mut g, &mut VoxelTape::default());
        let idx = 1 + 4 * (2 + 4 * 3);
        assert!((e[0] - sigmoid(f.params[idx])).abs() < 1e-5);
        assert!((g[0] - sigmoid(f.params[64 + idx])).abs() < 1e-5);
        let mut out = [9.0, 9.0];
        f.edge_density(&[[1.5, 0.5, 0.5], [f32::NAN, 0.5, 0.5]], &mut out);
        assert_eq!(out, [0.0, 0.0]);
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // i indexes params, grad and the touched check
    fn gradient_matches_finite_differences() {
        // Loss = sum_i (a_i * edge_i + b_i * gray_i) over random samples.
        let mut f = random_field(5, 2);
        let mut rng = rand_pcg::Pcg32::seed_from_u64(3);
        let pos: Vec<[f32; 3]> = (0..40)
            .map(|_| std::array::from_fn(|_| rng.random_range(-0.05..1.05)))
            .collect();
        let dirs = vec![[0.0; 3]; pos.len()];
        let a: Vec<f32> = (0..pos.len())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let b: Vec<f32> = (0..pos.len())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let loss = |f: &VoxelField| {
            let (mut e, mut g) = (vec![0.0; pos.len()], vec![0.0; pos.len()]);
            f.forward(&pos, &dirs, &mut e, &mut g, &mut VoxelTape::default());
            (0..pos.len())
                .map(|i| f64::from(a[i] * e[i] + b[i] * g[i]))
                .sum::<f64>()
        };
        let mut tape = VoxelTape::default();
        let (mut e, mut g) = (vec![0.0; pos.len()], vec![0.0; pos.len()]);
        f.forward(&pos, &dirs, &mut e, &mut g, &mut tape);
        let mut grad = vec![0.0; f.num_params()];
        f.backward(&tape, &a, &b, &mut grad);
        let mut touched = Vec::new();
        f.touched_indices(&tape, &mut touched);
        let h = 1e-2;
        let mut checked = 0;
        for i in 0..f.num_params() {
            let orig = f.params[i];
            f.params[i] = orig + h;
            let lp = loss(&f);
            f.params[i] = orig - h;
            let lm = loss(&f);
            f.params[i] = orig;
            let fd = (lp - lm) / (2.0 * f64::from(h));
            let an = f64::from(grad[i]);
            assert!(
                (fd - an).abs() <= 2e-3 + 2e-3 * an.abs(),
                "param {i}: fd {fd} vs analytic {an}"
            );
            if an != 0.0 {
                assert!(
                    touched.contains(&(i as u32)),
                    "param {i} not listed as touched"
                );
                checked += 1;
            }
        }
        assert!(checked > 20);
    }

    /// Marking straight from the tape sets the bits of the listed indices, no more, in both
    /// layouts (samples outside the grid included), and so does the fused backward.
    #[test]
    fn marking_from_the_tape_sets_the_listed_bits() {
        for layout in [VoxelLayout::Planar, VoxelLayout::Bricked] {
            let f = random_field_in(8, 4, layout);
            let mut rng = rand_pcg::Pcg32::seed_from_u64(5);
            let pos: Vec<[f32; 3]> = (0..60)
                .map(|_| std::array::from_fn(|_| rng.random_range(-0.1..1.1)))
                .collect();
            let (mut e, mut g) = (vec![0.0; pos.len()], vec![0.0; pos.len()]);
            let mut tape = VoxelTape::default();
            f.forward(&pos, &vec![[0.0; 3]; pos.len()], &mut e, &mut g, &mut tape);
            let mut listed = Vec::new();
            f.touched_indices(&tape, &mut listed);
            let mut from_list = TouchMask::new(f.num_params());
            from_list.mark(&listed);
            let mut direct = TouchMask::new(f.num_params());
            f.mark_touched(&tape, &mut Vec::new(), &mut direct);
            let set = |m: &TouchMask| (0..f.num_params()).filter(|&i| m.contains(i)).count();
            assert!(set(&direct) > 100);
            for i in 0..f.num_params() {
                assert_eq!(
                    direct.contains(i),
                    from_list.contains(i),
                    "{layout:?} param {i}"
                );
            }
            assert_eq!(direct.is_empty(), from_list.is_empty());
            // The fused backward adds the same gradient and sets the same bits.
            let de: Vec<f32> = (0..pos.len())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let dg: Vec<f32> = (0..pos.len())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut grad = vec![0.25f32; f.num_params()];
            f.backward(&tape, &de, &dg, &mut grad);
            let mut fused_grad = vec![0.25f32; f.num_params()];
            let mut fused = TouchMask::new(f.num_params());
            f.backward_marking(
                &tape,
                &de,
                &dg,
                &mut fused_grad,
                &mut Vec::new(),
                &mut fused,
            );
            assert_eq!(grad, fused_grad, "{layout:?}");
            for i in 0..f.num_params() {
                assert_eq!(
                    fused.contains(i),
                    direct.contains(i),
                    "{layout:?} param {i}"
                );
            }
        }
    }

    #[test]
    fn passes_the_gradcheck_conformance_suite() {
        use crate::gradcheck::{GradCheckConfig, check_field};
        let mut f = random_field(6, 9);
        let cfg = GradCheckConfig {
            bounds: ([-0.05; 3], [1.05; 3]),
            ..GradCheckConfig::default()
        };
        let report = check_field(&mut f, &cfg).unwrap();
        assert!(report.checked > 0);
    }

    /// The bricked layout is the planar one reordered: same values everywhere, same
    /// gradients (permuted), upsampling and checkpoints included.
    #[test]
    fn the_bricked_layout_is_a_reordering_of_the_planar_one() {
        let planar = random_field_in(16, 11, VoxelLayout::Planar);
        let mut bricked = VoxelField::new(VoxelConfig {
            layout: VoxelLayout::Bricked,
            ..planar.config
        })
        .unwrap();
        let n = 16;
        let n3 = n * n * n;
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let (p, b) = (planar.edge_index(i, j, k), bricked.edge_index(i, j, k));
                    assert_eq!(p, i + n * (j + n * k));
                    let off = bricked.gray_offset();
                    bricked.params[b] = planar.params[p];
                    bricked.params[b + off] = planar.params[p + n3];
                }
            }
        }
        // Every parameter was written once: the map is a permutation.
        let mut seen: Vec<usize> = (0..n3)
            .map(|v| bricked.edge_index(v % n, v / n % n, v / (n * n)))
            .collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), n3);
        let mut rng = rand_pcg::Pcg32::seed_from_u64(12);
        let pos: Vec<[f32; 3]> = (0..300)
            .map(|_| std::array::from_fn(|_| rng.random_range(-0.05..1.05)))
            .collect();
        let dirs = vec![[0.0; 3]; pos.len()];
        let run = |f: &VoxelField| {
            let (mut e, mut g, mut t) = (
                vec![0.0; pos.len()],
                vec![0.0; pos.len()],
                VoxelTape::default(),
            );
            f.forward(&pos, &dirs, &mut e, &mut g, &mut t);
            let de: Vec<f32> = (0..pos.len()).map(|i| (i as f32 * 0.37).sin()).collect();
            let mut grad = vec![0.0; f.num_params()];
            f.backward(&t, &de, &de, &mut grad);
            let mut touched = Vec::new();
            f.touched_indices(&t, &mut touched);
            (e, g, grad, touched.len())
        };
        let (ep, gp, grad_p, tp) = run(&planar);
        let (eb, gb, grad_b, tb) = run(&bricked);
        assert_eq!((ep, gp, tp), (eb, gb, tb));
        for v in 0..n3 {
            let b = bricked.edge_index(v % n, v / n % n, v / (n * n));
            assert_eq!(grad_p[v], grad_b[b]);
            assert_eq!(grad_p[v + n3], grad_b[b + 1]);
        }
        let (up, ub) = (
            planar.upsampled(24).unwrap(),
            bricked.upsampled(24).unwrap(),
        );
        let mut a = vec![0.0; pos.len()];
        let mut b = vec![0.0; pos.len()];
        up.edge_density(&pos, &mut a);
        ub.edge_density(&pos, &mut b);
        assert_eq!(a, b);
        let ck = crate::FieldCheckpoint::of(&bricked, crate::CheckpointMeta::default());
        let Ok(crate::AnyField::Voxel(back)) =
            crate::AnyField::from_checkpoint(&ck, std::path::Path::new("b.nef"))
        else {
            panic!("not a voxel field");
        };
        assert_eq!(back.config.layout, VoxelLayout::Bricked);
        assert_eq!(back.params, bricked.params);
        // A resolution the bricks do not divide is refused.
        let e = VoxelField::new(VoxelConfig {
            resolution: 20,
            layout: VoxelLayout::Bricked,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("multiple of 8"), "{e}");
    }

    #[test]
    fn the_bricked_layout_passes_the_gradcheck_conformance_suite() {
        use crate::gradcheck::{GradCheckConfig, check_field};
        let mut f = random_field_in(8, 13, VoxelLayout::Bricked);
        let cfg = GradCheckConfig {
            bounds: ([-0.05; 3], [1.05; 3]),
            ..GradCheckConfig::default()
        };
        let report = check_field(&mut f, &cfg).unwrap();
        assert!(report.checked > 0);
    }

    #[test]
    fn upsampling_preserves_the_field() {
        let f = random_field(5, 4);
        let g = f.upsampled(9).unwrap();
        let mut rng = rand_pcg::Pcg32::seed_from_u64(5);
        for _ in 0..50 {
            let p: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
            let (mut a, mut b) = ([0.0], [0.0]);
            f.edge_density(&[p], &mut a);
            g.edge_density(&[p], &mut b);
            // 9 = 2 * 5 - 1: the new vertices halve the old cells, so trilinear is exact.
            assert!((a[0] - b[0]).abs() < 1e-5, "{p:?}: {} vs {}", a[0], b[0]);
        }
    }

    #[test]
    fn checkpoint_round_trip_and_bad_config() {
        let f = random_field(3, 6);
        let ck = crate::FieldCheckpoint::of(&f, crate::CheckpointMeta::default());
        let path = std::path::Path::new("x.nef");
        let Ok(crate::AnyField::Voxel(g)) = crate::AnyField::from_checkpoint(&ck, path) else {
            panic!("not a voxel field");
        };
        assert_eq!(g.params, f.params);
        let mut short = ck.clone();
        short.params.pop();
        let e = crate::AnyField::from_checkpoint(&short, path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.nef") && e.contains("54"), "{e}");
        assert!(
            VoxelField::new(VoxelConfig {
                resolution: 1,
                ..Default::default()
            })
            .is_err()
        );
    }
}
