//! The one place that knows every field kind: [`FieldKind`], [`FieldSpec`] (a kind with its
//! settings, serde), [`AnyField`] (a field of any kind) and restoring one from a checkpoint.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{
    CheckpointMeta, Field, FieldCheckpoint, FieldError, HashGridConfig, HashGridField,
    HashGridTape, NefMlp, NefMlpConfig, NefMlpTape, VoxelConfig, VoxelField, VoxelTape,
};

/// The field kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FieldKind {
    /// Dense voxel grid, trained coarse-to-fine (fast; the default).
    Voxel,
    /// Multiresolution hash grid with a small MLP.
    Hashgrid,
    /// The paper's MLP (slow on a CPU: for comparison).
    Mlp,
}

impl FieldKind {
    /// Every kind, in the order `--help` lists them.
    pub const ALL: [FieldKind; 3] = [FieldKind::Voxel, FieldKind::Hashgrid, FieldKind::Mlp];

    /// The name stored in checkpoints and taken on the command line.
    pub fn name(self) -> &'static str {
        match self {
            FieldKind::Voxel => "voxel",
            FieldKind::Hashgrid => "hashgrid",
            FieldKind::Mlp => "mlp",
        }
    }

    /// A one-line description, for help texts.
    pub fn about(self) -> &'static str {
        match self {
            FieldKind::Voxel => {
                "dense voxel grid, coarse-to-fine 64^3 -> 256^3 (fast; the default)"
            }
            FieldKind::Hashgrid => "multiresolution hash grid with a small MLP",
            FieldKind::Mlp => "the paper's MLP (slow on a CPU: for comparison)",
        }
    }
}

impl fmt::Display for FieldKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FieldKind {
    type Err = FieldError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FieldKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| FieldError::InvalidConfig {
                detail: format!(
                    "unknown field kind {s:?} (expected one of: {})",
                    FieldKind::ALL.map(FieldKind::name).join(", ")
                ),
            })
    }
}

/// A field kind with its settings: everything needed to build a fresh field of that kind, and
/// what a checkpoint stores beside the parameters (`{"kind": ..., "config": {...}}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "config", rename_all = "lowercase")]
pub enum FieldSpec {
    /// A [`VoxelField`].
    Voxel(VoxelConfig),
    /// A [`HashGridField`].
    Hashgrid(HashGridConfig),
    /// A [`NefMlp`].
    Mlp(NefMlpConfig),
}

impl FieldSpec {
    /// The kind.
    pub fn kind(&self) -> FieldKind {
        match self {
            FieldSpec::Voxel(_) => FieldKind::Voxel,
            FieldSpec::Hashgrid(_) => FieldKind::Hashgrid,
            FieldSpec::Mlp(_) => FieldKind::Mlp,
        }
    }

    /// The default settings of `kind` for a scene box `[min, max]` (world frame): the voxel
    /// grid (bricked) starts at 64^3 nearly empty (edge logit -3, density 0.047, below the pruning
    /// threshold, so cells no ray reinforces are pruned) with gray 0.5; the hash grid spans
    /// the box; the MLP is the paper's.
    pub fn default_for(kind: FieldKind, min: [f32; 3], max: [f32; 3]) -> Self {
        match kind {
            FieldKind::Voxel => FieldSpec::Voxel(VoxelConfig {
                resolution: 64,
                min,
                max,
                init_edge_logit: -3.0,
                init_gray_logit: 0.0,
                layout: crate::VoxelLayout::Bricked,
            }),
            FieldKind::Hashgrid => FieldSpec::Hashgrid(HashGridConfig {
                min,
                max,
                ..HashGridConfig::default()
            }),
            FieldKind::Mlp => FieldSpec::Mlp(NefMlpConfig::paper()),
        }
    }

    /// The number of parameters a field of this spec has (without allocating them).
    pub fn num_params(&self) -> Result<usize, FieldError> {
        match self {
            FieldSpec::Voxel(c) => {
                c.validate()?;
                Ok(2 * c.resolution.pow(3))
            }
            FieldSpec::Hashgrid(c) => HashGridField::param_count(c),
            FieldSpec::Mlp(c) => NefMlp::param_count(c),
        }
    }

    /// A fresh field; `seed` draws the initial weights of the fields that have random ones.
    pub fn build(&self, seed: u64) -> Result<AnyField, FieldError> {
        Ok(match self {
            FieldSpec::Voxel(c) => AnyField::Voxel(VoxelField::new(*c)?),
            FieldSpec::Hashgrid(c) => AnyField::Hashgrid(HashGridField::new(c.clone(), seed)?),
            FieldSpec::Mlp(c) => AnyField::Mlp(NefMlp::new(c.clone(), seed)?),
        })
    }
}

/// A field that can describe itself as a [`FieldSpec`], so that checkpoints can store it.
pub trait SpecField: Field {
    /// The kind and settings this field was built with (at its current resolution).
    fn spec(&self) -> FieldSpec;
}

/// A field of any kind, for code that picks the kind at run time (the CLI, the pipeline,
/// checkpoints). It is a [`Field`] itself: each batch is handed to the field it holds.
#[derive(Debug, Clone)]
pub enum AnyField {
    /// A voxel grid.
    Voxel(VoxelField),
    /// A hash grid.
    Hashgrid(HashGridField),
    /// The paper's MLP.
    Mlp(NefMlp),
}

impl AnyField {
    /// The kind and settings of the field.
    pub fn spec(&self) -> FieldSpec {
        match self {
            AnyField::Voxel(f) => f.spec(),
            AnyField::Hashgrid(f) => f.spec(),
            AnyField::Mlp(f) => f.spec(),
        }
    }

    /// The field's state, for [`FieldCheckpoint::save`].
    pub fn checkpoint(&self, meta: CheckpointMeta) -> FieldCheckpoint {
        match self {
            AnyField::Voxel(f) => FieldCheckpoint::of(f, meta),
            AnyField::Hashgrid(f) => FieldCheckpoint::of(f, meta),
            AnyField::Mlp(f) => FieldCheckpoint::of(f, meta),
        }
    }

    /// Rebuilds the field a checkpoint holds; `path` is only for messages.
    pub fn from_checkpoint(ckpt: &FieldCheckpoint, path: &Path) -> Result<Self, FieldError> {
        let bad = |e: FieldError| FieldError::BadCheckpoint {
            path: path.to_path_buf(),
            detail: e.to_string(),
        };
        // The count first: a small file must not make us build a huge field.
        let n = ckpt.spec.num_params().map_err(bad)?;
        if n != ckpt.params.len() {
            return Err(FieldError::BadCheckpoint {
                path: path.to_path_buf(),
                detail: format!(
                    "a {} field with this config has {n} parameters, the checkpoint holds {}",
                    ckpt.spec.kind(),
                    ckpt.params.len()
                ),
            });
        }
        let mut field = ckpt.spec.build(0).map_err(bad)?;
        field.params_mut().copy_from_slice(&ckpt.params);
        Ok(field)
    }

    /// Loads a checkpoint file and rebuilds its field.
    pub fn load(path: impl AsRef<Path>) -> Result<(Self, CheckpointMeta), FieldError> {
        let path = path.as_ref();
        let ckpt = FieldCheckpoint::load(path)?;
        let field = Self::from_checkpoint(&ckpt, path)?;
        Ok((field, ckpt.meta))
    }
}

impl SpecField for AnyField {
    fn spec(&self) -> FieldSpec {
        AnyField::spec(self)
    }
}

/// The tape of an [`AnyField`]: the tape of the field it holds (set on the first batch).
#[derive(Debug, Default)]
pub enum AnyTape {
    /// No batch recorded yet.
    #[default]
    Empty,
    /// A voxel grid's.
    Voxel(VoxelTape),
    /// A hash grid's.
    Hashgrid(HashGridTape),
    /// The MLP's.
    Mlp(NefMlpTape),
}

impl Field for AnyField {
    type Tape = AnyTape;

    fn params(&self) -> &[f32] {
        match self {
            AnyField::Voxel(f) => f.params(),
            AnyField::Hashgrid(f) => f.params(),
            AnyField::Mlp(f) => f.params(),
        }
    }

    fn params_mut(&mut self) -> &mut [f32] {
        match self {
            AnyField::Voxel(f) => f.params_mut(),
            AnyField::Hashgrid(f) => f.params_mut(),
            AnyField::Mlp(f) => f.params_mut(),
        }
    }

    fn forward(
        &self,
        positions: &[[f32; 3]],
        directions: &[[f32; 3]],
        edge: &mut [f32],
        gray: &mut [f32],
        tape: &mut AnyTape,
    ) {
        // A tape of another kind (or none yet) is replaced by this field's own.
        match self {
            AnyField::Voxel(f) => {
                if !matches!(tape, AnyTape::Voxel(_)) {
                    *tape = AnyTape::Voxel(VoxelTape::default());
                }
                if let AnyTape::Voxel(t) = tape {
                    f.forward(positions, directions, edge, gray, t);
                }
            }
            AnyField::Hashgrid(f) => {
                if !matches!(tape, AnyTape::Hashgrid(_)) {
                    *tape = AnyTape::Hashgrid(HashGridTape::default());
                }
                if let AnyTape::Hashgrid(t) = tape {
                    f.forward(positions, directions, edge, gray, t);
                }
            }
            AnyField::Mlp(f) => {
                if !matches!(tape, AnyTape::Mlp(_)) {
                    *tape = AnyTape::Mlp(NefMlpTape::default());
                }
                if let AnyTape::Mlp(t) = tape {
                    f.forward(positions, directions, edge, gray, t);
                }
            }
        }
    }

    /// A tape recorded by another kind of field carries nothing for this one: no gradient.
    fn backward(&self, tape: &AnyTape, d_edge: &[f32], d_gray: &[f32], grad: &mut [f32]) {
        match (self, tape) {
            (AnyField::Voxel(f), AnyTape::Voxel(t)) => f.backward(t, d_edge, d_gray, grad),
            (AnyField::Hashgrid(f), AnyTape::Hashgrid(t)) => f.backward(t, d_edge, d_gray, grad),
            (AnyField::Mlp(f), AnyTape::Mlp(t)) => f.backward(t, d_edge, d_gray, grad),
            _ => {}
        }
    }

    fn edge_density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        match self {
            AnyField::Voxel(f) => f.edge_density(positions, edge),
            AnyField::Hashgrid(f) => f.edge_density(positions, edge),
            AnyField::Mlp(f) => f.edge_density(positions, edge),
        }
    }

    fn touched(&self, tape: &AnyTape, out: &mut Vec<u32>) {
        match (self, tape) {
            (AnyField::Voxel(f), AnyTape::Voxel(t)) => f.touched(t, out),
            (AnyField::Hashgrid(f), AnyTape::Hashgrid(t)) => f.touched(t, out),
            (AnyField::Mlp(f), AnyTape::Mlp(t)) => f.touched(t, out),
            _ => {}
        }
    }

    fn mark_touched(&self, tape: &AnyTape, scratch: &mut Vec<u32>, mask: &mut crate::TouchMask) {
        match (self, tape) {
            (AnyField::Voxel(f), AnyTape::Voxel(t)) => f.mark_touched(t, scratch, mask),
            (AnyField::Hashgrid(f), AnyTape::Hashgrid(t)) => f.mark_touched(t, scratch, mask),
            (AnyField::Mlp(f), AnyTape::Mlp(t)) => f.mark_touched(t, scratch, mask),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::EdgeDensity;

    #[test]
    fn kinds_round_trip_through_names_and_specs() {
        for k in FieldKind::ALL {
            assert_eq!(k.name().parse::<FieldKind>().unwrap(), k);
            let spec = FieldSpec::default_for(k, [0.0; 3], [1.0; 3]);
            assert_eq!(spec.kind(), k);
            let json = serde_json::to_value(&spec).unwrap();
            assert_eq!(json["kind"], k.name());
            assert_eq!(serde_json::from_value::<FieldSpec>(json).unwrap(), spec);
        }
        let e = "voxels".parse::<FieldKind>().unwrap_err().to_string();
        assert!(e.contains("voxel, hashgrid, mlp"), "{e}");
    }

    #[test]
    fn every_kind_restores_from_its_checkpoint() {
        let d = tempfile::tempdir().unwrap();
        for k in FieldKind::ALL {
            let mut spec = FieldSpec::default_for(k, [0.0; 3], [1.0; 3]);
            if let FieldSpec::Voxel(c) = &mut spec {
                c.resolution = 8;
            }
            if let FieldSpec::Hashgrid(c) = &mut spec {
                c.log2_table = 10;
                c.levels = 4;
            }
            let mut field = spec.build(3).unwrap();
            let path = d.path().join(format!("{k}.nef"));
            let meta = CheckpointMeta {
                step: 5,
                ..CheckpointMeta::default()
            };
            field.checkpoint(meta.clone()).save(&path).unwrap();
            // Through the enum, each kind passes the gradient check of its own field (the
            // paper MLP's own test covers it at a size that checks quickly).
            if k != FieldKind::Mlp {
                let cfg = crate::gradcheck::GradCheckConfig {
                    bounds: ([0.05; 3], [0.95; 3]),
                    ..Default::default()
                };
                crate::gradcheck::check_field(&mut field, &cfg).unwrap();
            }
            let (back, m) = AnyField::load(&path).unwrap();
            assert_eq!(m, meta);
            assert_eq!(back.spec(), field.spec());
            let p = [[0.3f32, 0.6, 0.2]];
            let (mut a, mut b) = ([0.0], [0.0]);
            field.density(&p, &mut a);
            back.density(&p, &mut b);
            assert_eq!(a, b, "{k}");
        }
    }
}
