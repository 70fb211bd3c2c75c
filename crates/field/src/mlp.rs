//! The paper-faithful NEF network: frequency encodings, an 8 x 256 ReLU trunk with a skip, an
//! edge-density head, and a view-dependent gray path.

use faer::Accum;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::encoding::FrequencyEncoding;
use crate::layers::{Block, Linear, relu, relu_backward, sigmoid_backward, sigmoid_slice};
use crate::{Field, FieldError};

/// Samples per tile: forward and backward run all layers on one tile at a time so that a
/// layer's input, output and weights (3 x 512 KB at width 256) stay in L2.
const TILE: usize = 512;
/// Samples per chunk of the parallel density-only query.
const DENSITY_CHUNK: usize = TILE;
/// Upper bound on encoding frequencies: `2^30` already aliases completely in `f32`.
const MAX_FREQS: usize = 30;

/// Architecture of [`NefMlp`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NefMlpConfig {
    /// Frequencies of the position encoding (10: 63 inputs).
    pub pos_freqs: usize,
    /// Frequencies of the direction encoding (4: 27 inputs).
    pub dir_freqs: usize,
    /// Width of the trunk and feature layers (256).
    pub width: usize,
    /// Trunk layers (8).
    pub depth: usize,
    /// Trunk layers whose input is `[h, x_enc]` rather than `h` (`[4]`: the 5th layer).
    pub skips: Vec<usize>,
    /// Feature layers after the trunk, before the direction is concatenated (4).
    pub feature_depth: usize,
    /// Width of the layer that takes `[features, d_enc]` (128).
    pub color_width: usize,
}

impl NefMlpConfig {
    /// The settings of NEF-REFERENCE.md section 2.
    pub fn paper() -> Self {
        Self {
            pos_freqs: 10,
            dir_freqs: 4,
            width: 256,
            depth: 8,
            skips: vec![4],
            feature_depth: 4,
            color_width: 128,
        }
    }

    /// Checks every value is usable.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |detail: String| Err(FieldError::InvalidConfig { detail });
        if self.width == 0 || self.depth == 0 || self.color_width == 0 {
            return bad(format!(
                "mlp widths and depth must be positive (width {}, depth {}, color_width {})",
                self.width, self.depth, self.color_width
            ));
        }
        if self.pos_freqs > MAX_FREQS || self.dir_freqs > MAX_FREQS {
            return bad(format!(
                "mlp encodings allow at most {MAX_FREQS} frequencies (pos {}, dir {})",
                self.pos_freqs, self.dir_freqs
            ));
        }
        if let Some(s) = self.skips.iter().find(|&&s| s == 0 || s >= self.depth) {
            return bad(format!(
                "mlp skip layer {s} must lie in 1..{} (layer 0 already takes the input)",
                self.depth
            ));
        }
        Ok(())
    }
}

/// The NEF network (one of the coarse/fine pair), with hand-written backward on faer matmuls.
///
/// Parameter layout (one flat `Vec<f32>`), layer after layer, each [`Linear`] as its weight
/// (`out x in`, row-major) then its bias: trunk layers `0..depth`, the edge head
/// (`width -> 1`), feature layers, the color layer (`[features, d_enc] -> color_width`), the
/// gray head (`color_width -> 1`). A skip layer's input is `[h, x_enc]` in that order.
#[derive(Debug, Clone)]
pub struct NefMlp {
    config: NefMlpConfig,
    pos_enc: FrequencyEncoding,
    dir_enc: FrequencyEncoding,
    trunk: Vec<Linear>,
    edge_head: Linear,
    feat: Vec<Linear>,
    color: Linear,
    gray_head: Linear,
    params: Vec<f32>,
}

/// Activations of one [`NefMlp`] batch (buffers are reused across batches).
#[derive(Debug, Default)]
pub struct NefMlpTape {
    n: usize,
    x_enc: Vec<f32>,
    d_enc: Vec<f32>,
    trunk: Vec<Vec<f32>>,
    edge: Vec<f32>,
    feat: Vec<Vec<f32>>,
    color: Vec<f32>,
    gray: Vec<f32>,
}

fn sized(v: &mut Vec<f32>, len: usize) -> &mut [f32] {
    v.resize(len, 0.0);
    &mut v[..len]
}

impl NefMlp {
    /// A freshly initialised network (PyTorch's default `Linear` init, seeded).
    pub fn new(config: NefMlpConfig, seed: u64) -> Result<Self, FieldError> {
        let (mut f, n) = Self::layout(config)?;
        f.params = vec![0.0; n];
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        for l in f.layers() {
            l.init(&mut f.params, &mut rng);
        }
        Ok(f)
    }

    /// The paper-faithful network ([`NefMlpConfig::paper`]).
    pub fn paper(seed: u64) -> Self {
        // The paper config is valid by construction.
        match Self::new(NefMlpConfig::paper(), seed) {
            Ok(f) => f,
            Err(e) => unreachable!("the paper config is valid: {e}"),
        }
    }

    /// The number of parameters of a field with `config`, without allocating them.
    pub fn param_count(config: &NefMlpConfig) -> Result<usize, FieldError> {
        Self::layout(config.clone()).map(|(_, n)| n)
    }

    /// The field's layout for `config` (no parameters yet) and its parameter count.
    fn layout(config: NefMlpConfig) -> Result<(Self, usize), FieldError> {
        config.validate()?;
        let pos_enc = FrequencyEncoding::new(config.pos_freqs);
        let dir_enc = FrequencyEncoding::new(config.dir_freqs);
        let (w, xd) = (config.width, pos_enc.dim());
        let mut off = 0;
        let mut next = |i, o| {
            let l = Linear::new(i, o, off);
            off = l.end();
            l
        };
        let trunk: Vec<Linear> = (0..config.depth)
            .map(|i| {
                let in_dim = if i == 0 {
                    xd
                } else if config.skips.contains(&i) {
                    w + xd
                } else {
                    w
                };
                next(in_dim, w)
            })
            .collect();
        let edge_head = next(w, 1);
        let feat: Vec<Linear> = (0..config.feature_depth).map(|_| next(w, w)).collect();
        let color = next(w + dir_enc.dim(), config.color_width);
        let gray_head = next(config.color_width, 1);
        Ok((
            Self {
                config,
                pos_enc,
                dir_enc,
                trunk,
                edge_head,
                feat,
                color,
                gray_head,
                params: Vec::new(),
            },
            off,
        ))
    }

    fn layers(&self) -> Vec<Linear> {
        let mut v = self.trunk.clone();
        v.push(self.edge_head);
        v.extend(&self.feat);
        v.push(self.color);
        v.push(self.gray_head);
        v
    }

    /// The architecture.
    pub fn config(&self) -> &NefMlpConfig {
        &self.config
    }

    /// Blocks of trunk layer `i` given the previous activation and the position encoding.
    fn trunk_blocks<'a>(&self, i: usize, prev: &'a [f32], x_enc: &'a [f32]) -> Vec<Block<'a>> {
        let xd = self.pos_enc.dim();
        if i == 0 {
            vec![(x_enc, xd)]
        } else if self.config.skips.contains(&i) {
            vec![(prev, self.config.width), (x_enc, xd)]
        } else {
            vec![(prev, self.config.width)]
        }
    }

    /// Density-only forward of one chunk with two ping-pong buffers.
    fn density_chunk(&self, positions: &[[f32; 3]], edge: &mut [f32], bufs: &mut [Vec<f32>; 3]) {
        let n = positions.len();
        let [x_enc, a, b] = bufs;
        self.pos_enc
            .encode(positions, sized(x_enc, self.pos_enc.dim() * n));
        let wn = self.config.width * n;
        sized(a, wn);
        sized(b, wn);
        for (i, l) in self.trunk.iter().enumerate() {
            let blocks = self.trunk_blocks(i, &a[..wn], &x_enc[..]);
            l.forward(&self.params, &blocks, n, &mut b[..wn]);
            relu(&mut b[..wn]);
            std::mem::swap(a, b);
        }
        self.edge_head
            .forward(&self.params, &[(&a[..wn], self.config.width)], n, edge);
        sigmoid_slice(edge);
    }
}

/// Backward scratch of one tile.
struct Scratch {
    dz: Vec<f32>,
    dc: Vec<f32>,
    da: Vec<f32>,
    db: Vec<f32>,
}

impl NefMlp {
    /// Backward of samples `c0..c1` of the tape (the tiles are independent; the parameter
    /// gradients add up).
    #[allow(clippy::too_many_arguments)]
    fn backward_tile(
        &self,
        tape: &NefMlpTape,
        c0: usize,
        c1: usize,
        d_edge: &[f32],
        d_gray: &[f32],
        grad: &mut [f32],
        s: &mut Scratch,
    ) {
        let m = c1 - c0;
        let (w, cw) = (self.config.width, self.config.color_width);
        let (xd, dd) = (self.pos_enc.dim(), self.dir_enc.dim());
        let p = &self.params;
        let tile = |v: &'_ [f32], d: usize| -> std::ops::Range<usize> {
            debug_assert!(v.len() >= c1 * d);
            c0 * d..c1 * d
        };
        let dz = &mut s.dz[..m];
        let dc = &mut s.dc[..cw * m];
        let mut da = &mut s.da[..w * m];
        let mut db = &mut s.db[..w * m];
        // Gray path.
        let color = &tape.color[tile(&tape.color, cw)];
        sigmoid_backward(&tape.gray[c0..c1], d_gray, dz);
        self.gray_head.backward(
            p,
            &[(color, cw)],
            m,
            dz,
            grad,
            &mut [Some(&mut *dc)],
            Accum::Replace,
        );
        relu_backward(color, dc);
        let last = &tape.trunk[tape.trunk.len() - 1];
        let h = &last[tile(last, w)];
        let f = tape.feat.last().map_or(h, |v| &v[tile(v, w)]);
        let de = &tape.d_enc[tile(&tape.d_enc, dd)];
        self.color.backward(
            p,
            &[(f, w), (de, dd)],
            m,
            dc,
            grad,
            &mut [Some(&mut *da), None],
            Accum::Replace,
        );
        for j in (0..self.feat.len()).rev() {
            relu_backward(&tape.feat[j][tile(&tape.feat[j], w)], da);
            let prev = if j == 0 {
                h
            } else {
                &tape.feat[j - 1][tile(&tape.feat[j - 1], w)]
            };
            self.feat[j].backward(
                p,
                &[(prev, w)],
                m,
                da,
                grad,
                &mut [Some(&mut *db)],
                Accum::Replace,
            );
            std::mem::swap(&mut da, &mut db);
        }
        // Edge head, adding into dL/dh of the last trunk layer.
        sigmoid_backward(&tape.edge[c0..c1], d_edge, dz);
        self.edge_head
            .backward(p, &[(h, w)], m, dz, grad, &mut [Some(&mut *da)], Accum::Add);
        // Trunk.
        let xe = &tape.x_enc[tile(&tape.x_enc, xd)];
        for i in (0..self.trunk.len()).rev() {
            relu_backward(&tape.trunk[i][tile(&tape.trunk[i], w)], da);
            let prev = if i == 0 {
                &[][..]
            } else {
                &tape.trunk[i - 1][tile(&tape.trunk[i - 1], w)]
            };
            let blocks = self.trunk_blocks(i, prev, xe);
            // The encoding has no parameters: no dL/dx for layer 0 or the skip's x_enc.
            let mut dx: Vec<Option<&mut [f32]>> = if i == 0 {
                vec![None]
            } else if blocks.len() == 2 {
                vec![Some(&mut *db), None]
            } else {
                vec![Some(&mut *db)]
            };
            self.trunk[i].backward(p, &blocks, m, da, grad, &mut dx, Accum::Replace);
            drop(dx);
            std::mem::swap(&mut da, &mut db);
        }
    }
}

impl crate::SpecField for NefMlp {
    fn spec(&self) -> crate::FieldSpec {
        crate::FieldSpec::Mlp(self.config.clone())
    }
}

impl Field for NefMlp {
    type Tape = NefMlpTape;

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
        tape: &mut NefMlpTape,
    ) {
        let n = positions.len();
        let (w, cw) = (self.config.width, self.config.color_width);
        let (xd, dd) = (self.pos_enc.dim(), self.dir_enc.dim());
        tape.n = n;
        let p = &self.params;
        self.pos_enc
            .encode(positions, sized(&mut tape.x_enc, xd * n));
        self.dir_enc
            .encode(directions, sized(&mut tape.d_enc, dd * n));
        tape.trunk.resize_with(self.trunk.len(), Vec::new);
        tape.feat.resize_with(self.feat.len(), Vec::new);
        for v in tape.trunk.iter_mut().chain(tape.feat.iter_mut()) {
            sized(v, w * n);
        }
        sized(&mut tape.edge, n);
        sized(&mut tape.color, cw * n);
        sized(&mut tape.gray, n);
        // Tiles of samples through all layers keep each layer's working set in L2.
        for c0 in (0..n).step_by(TILE) {
            let c1 = (c0 + TILE).min(n);
            let m = c1 - c0;
            let xe = &tape.x_enc[c0 * xd..c1 * xd];
            for i in 0..self.trunk.len() {
                let (done, rest) = tape.trunk.split_at_mut(i);
                let prev = done.last().map_or(&[][..], |v| &v[c0 * w..c1 * w]);
                let y = &mut rest[0][c0 * w..c1 * w];
                self.trunk[i].forward(p, &self.trunk_blocks(i, prev, xe), m, y);
                relu(y);
            }
            let h = tape.trunk.last().map_or(&[][..], |v| &v[c0 * w..c1 * w]);
            let e = &mut tape.edge[c0..c1];
            self.edge_head.forward(p, &[(h, w)], m, e);
            sigmoid_slice(e);
            for j in 0..self.feat.len() {
                let (done, rest) = tape.feat.split_at_mut(j);
                let prev = done.last().map_or(h, |v| &v[c0 * w..c1 * w]);
                let y = &mut rest[0][c0 * w..c1 * w];
                self.feat[j].forward(p, &[(prev, w)], m, y);
                relu(y);
            }
            let f = tape.feat.last().map_or(h, |v| &v[c0 * w..c1 * w]);
            let c = &mut tape.color[c0 * cw..c1 * cw];
            let de = &tape.d_enc[c0 * dd..c1 * dd];
            self.color.forward(p, &[(f, w), (de, dd)], m, c);
            relu(c);
            let g = &mut tape.gray[c0..c1];
            self.gray_head.forward(p, &[(c, cw)], m, g);
            sigmoid_slice(g);
        }
        edge.copy_from_slice(&tape.edge);
        gray.copy_from_slice(&tape.gray);
    }

    fn backward(&self, tape: &NefMlpTape, d_edge: &[f32], d_gray: &[f32], grad: &mut [f32]) {
        let n = tape.n;
        let (w, cw) = (self.config.width, self.config.color_width);
        let t = TILE.min(n);
        // Per-call scratch for one tile (about 1 MB), negligible next to the matmuls.
        let mut s = Scratch {
            dz: vec![0.0; t],
            dc: vec![0.0; cw * t],
            da: vec![0.0; w * t],
            db: vec![0.0; w * t],
        };
        for c0 in (0..n).step_by(TILE) {
            let c1 = (c0 + TILE).min(n);
            self.backward_tile(tape, c0, c1, &d_edge[c0..c1], &d_gray[c0..c1], grad, &mut s);
        }
    }

    fn edge_density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        positions
            .par_chunks(DENSITY_CHUNK)
            .zip(edge.par_chunks_mut(DENSITY_CHUNK))
            .for_each_init(
                || [Vec::new(), Vec::new(), Vec::new()],
                |bufs, (pos, e)| self.density_chunk(pos, e, bufs),
            );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::{GradCheckConfig, check_field};

    fn small() -> NefMlpConfig {
        NefMlpConfig {
            pos_freqs: 3,
            dir_freqs: 2,
            width: 16,
            depth: 4,
            skips: vec![2],
            feature_depth: 2,
            color_width: 8,
        }
    }

    #[test]
    fn paper_network_has_about_0_8_m_parameters() {
        let f = NefMlp::paper(0);
        // 63*256+256 + 3*(256*256+256) + (319*256+256) + 3*(256*256+256) + 257
        // + 4*(256*256+256) + (283*128+128) + 129
        assert_eq!(f.num_params(), 792_962);
        assert_eq!(f.trunk[4].in_dim, 256 + 63);
        assert_eq!(f.color.in_dim, 256 + 27);
    }

    #[test]
    fn init_is_seeded_and_bounded() {
        let a = NefMlp::new(small(), 3).unwrap();
        let b = NefMlp::new(small(), 3).unwrap();
        let c = NefMlp::new(small(), 4).unwrap();
        assert_eq!(a.params, b.params);
        assert_ne!(a.params, c.params);
        let l = a.trunk[1];
        let bound = 1.0 / (l.in_dim as f32).sqrt();
        assert!(a.params[l.offset..l.end()].iter().all(|v| v.abs() <= bound));
    }

    #[test]
    fn gradients_match_finite_differences() {
        for seed in 0..4 {
            let mut f = NefMlp::new(small(), seed).unwrap();
            let cfg = GradCheckConfig {
                params: 1000,
                seed,
                ..Default::default()
            };
            let report = check_field(&mut f, &cfg).unwrap();
            assert!(report.checked > 500, "{report:?}");
        }
        // Without skips and without feature layers too.
        let cfg = NefMlpConfig {
            skips: vec![],
            feature_depth: 0,
            ..small()
        };
        check_field(
            &mut NefMlp::new(cfg, 1).unwrap(),
            &GradCheckConfig::default(),
        )
        .unwrap();
    }

    #[test]
    fn paper_gradients_match_finite_differences() {
        let mut f = NefMlp::paper(11);
        let cfg = GradCheckConfig {
            samples: 8,
            params: 200,
            ..Default::default()
        };
        check_field(&mut f, &cfg).unwrap();
    }

    #[test]
    fn tiled_batch_equals_separate_batches() {
        // 1300 samples span three tiles; two separate batches must give the same gradient.
        let f = NefMlp::new(small(), 2).unwrap();
        let n = 1300;
        let pos: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let t = i as f32 / n as f32;
                [t, (5.0 * t).fract(), (9.0 * t).fract()]
            })
            .collect();
        let dir = vec![[0.6, 0.0, 0.8]; n];
        let de: Vec<f32> = (0..n).map(|i| ((i % 7) as f32 - 3.0) / 3.0).collect();
        let dg: Vec<f32> = (0..n).map(|i| ((i % 5) as f32 - 2.0) / 2.0).collect();
        let run = |r: std::ops::Range<usize>, grad: &mut [f32]| {
            let m = r.len();
            let (mut e, mut g) = (vec![0.0; m], vec![0.0; m]);
            let mut tape = NefMlpTape::default();
            f.forward(&pos[r.clone()], &dir[r.clone()], &mut e, &mut g, &mut tape);
            f.backward(&tape, &de[r.clone()], &dg[r], grad);
            e
        };
        let mut whole = vec![0.0; f.num_params()];
        let e = run(0..n, &mut whole);
        let mut parts = vec![0.0; f.num_params()];
        let mut e2 = run(0..600, &mut parts);
        e2.extend(run(600..n, &mut parts));
        assert!(e.iter().zip(&e2).all(|(a, b)| (a - b).abs() < 1e-6));
        let scale = whole.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in whole.iter().zip(&parts).enumerate() {
            assert!((a - b).abs() <= 1e-4 * scale, "{i}: {a} vs {b}");
        }
    }

    /// Dense Adam on a smooth target: the network learns (a smoke test of the whole path).
    #[test]
    fn dense_training_reduces_the_loss() {
        use rand::Rng;
        let cfg = NefMlpConfig {
            width: 32,
            ..small()
        };
        let mut f = NefMlp::new(cfg, 3).unwrap();
        let mut opt = crate::Adam::new(
            f.num_params(),
            crate::AdamConfig {
                lr: 3e-3,
                ..Default::default()
            },
        );
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let target = |p: [f32; 3]| 0.5 + 0.4 * (4.0 * p[0]).sin() * (3.0 * p[1]).cos();
        let mut grad = vec![0.0; f.num_params()];
        let mut tape = NefMlpTape::default();
        let n = 256;
        let mut losses = Vec::new();
        for _ in 0..300 {
            let pos: Vec<[f32; 3]> = (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
                .collect();
            let dir = vec![[0.0, 0.0, 1.0]; n];
            let (mut e, mut g) = (vec![0.0; n], vec![0.0; n]);
            f.forward(&pos, &dir, &mut e, &mut g, &mut tape);
            let (mut de, mut dg) = (vec![0.0; n], vec![0.0; n]);
            let mut loss = 0.0;
            for i in 0..n {
                let t = target(pos[i]);
                loss += ((e[i] - t).powi(2) + (g[i] - t).powi(2)) / n as f32;
                de[i] = 2.0 * (e[i] - t) / n as f32;
                dg[i] = 2.0 * (g[i] - t) / n as f32;
            }
            losses.push(loss);
            grad.fill(0.0);
            f.backward(&tape, &de, &dg, &mut grad);
            opt.step(&mut f.params, &grad);
        }
        let first: f32 = losses[..10].iter().sum::<f32>() / 10.0;
        let last: f32 = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
        assert!(last < 0.2 * first, "loss {first} -> {last}");
    }

    #[test]
    fn density_matches_forward_and_outputs_are_in_range() {
        let f = NefMlp::new(small(), 5).unwrap();
        let n = 2500; // spans several density chunks
        let pos: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let t = i as f32 / n as f32;
                [t, 1.0 - t, (7.0 * t).sin()]
            })
            .collect();
        let dir = vec![[0.0, 0.0, 1.0]; n];
        let (mut e, mut g, mut e2) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut tape = NefMlpTape::default();
        f.forward(&pos, &dir, &mut e, &mut g, &mut tape);
        f.edge_density(&pos, &mut e2);
        for i in 0..n {
            assert!((e[i] - e2[i]).abs() < 1e-6);
            assert!((0.0..=1.0).contains(&e[i]) && (0.0..=1.0).contains(&g[i]));
        }
    }

    #[test]
    fn checkpoint_round_trip_gives_identical_outputs() {
        let f = NefMlp::new(small(), 9).unwrap();
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("mlp.nef");
        let meta = crate::CheckpointMeta {
            step: 1,
            ..Default::default()
        };
        crate::FieldCheckpoint::of(&f, meta).save(&path).unwrap();
        let ckpt = crate::FieldCheckpoint::load(&path).unwrap();
        let Ok((crate::AnyField::Mlp(g), m)) = crate::AnyField::load(&path) else {
            panic!("not an mlp");
        };
        assert_eq!(m.step, 1);
        assert_eq!(g.config(), f.config());
        let pos = [[0.1, 0.2, 0.3], [0.9, 0.5, 0.4]];
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        f.edge_density(&pos, &mut a);
        g.edge_density(&pos, &mut b);
        assert_eq!(a, b);
        // Wrong parameter count and bad config are rejected with the file name.
        let mut short = ckpt.clone();
        short.params.pop();
        let e = crate::AnyField::from_checkpoint(&short, &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mlp.nef") && e.contains("parameters"), "{e}");
        let mut badcfg = ckpt;
        if let crate::FieldSpec::Mlp(c) = &mut badcfg.spec {
            c.skips = vec![0];
        }
        let e = crate::AnyField::from_checkpoint(&badcfg, &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("skip"), "{e}");
    }
}
