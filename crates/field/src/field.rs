//! The `Field` trait and the checkpoint format shared by every field.

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::FieldError;

/// An edge-density field with flat `f32` parameters.
///
/// Positions are in the world frame; directions are unit vectors (fields that ignore the view
/// direction may ignore them). Every output lies in \[0, 1\].
///
/// `forward` records in a [`Field::Tape`] what `backward` needs, so one tape per thread
/// lets the renderer run batches in parallel with `&self`.
pub trait Field: Send + Sync {
    /// Per-batch activations kept for the backward pass.
    type Tape: Send + Default;

    /// A short name of the field kind (`"mlp"`, `"hashgrid"`, `"voxel"`), stored in checkpoints.
    fn kind(&self) -> &'static str;

    /// The flat parameter vector.
    fn params(&self) -> &[f32];

    /// The flat parameter vector, for the optimiser.
    fn params_mut(&mut self) -> &mut [f32];

    /// Number of parameters.
    fn num_params(&self) -> usize {
        self.params().len()
    }

    /// Batched forward: `edge[i]` and `gray[i]` for sample `i`. All slices have the same length.
    fn forward(
        &self,
        positions: &[[f32; 3]],
        directions: &[[f32; 3]],
        edge: &mut [f32],
        gray: &mut [f32],
        tape: &mut Self::Tape,
    );

    /// Accumulates (adds) into `grad` (length [`Field::num_params`]) the gradient of the loss
    /// with respect to the parameters, given its gradients with respect to the outputs of the
    /// batch last run through `forward` with this `tape`.
    fn backward(&self, tape: &Self::Tape, d_edge: &[f32], d_gray: &[f32], grad: &mut [f32]);

    /// Edge density only (point extraction, occupancy updates); no tape.
    fn edge_density(&self, positions: &[[f32; 3]], edge: &mut [f32]);

    /// The configuration needed to rebuild the field, stored in checkpoints.
    fn config_json(&self) -> serde_json::Value;

    /// Appends to `out` the indices of the parameters whose gradient the batch recorded in
    /// `tape` can make non-zero (duplicates allowed), for a sparse optimiser step
    /// ([`crate::Adam::step_sparse`]). The default appends nothing, meaning "dense: step every
    /// parameter"; sparse fields (hash grids) override it.
    fn touched(&self, tape: &Self::Tape, out: &mut Vec<u32>) {
        let _ = (tape, out);
    }
}

/// A saved field: kind, configuration and parameters.
///
/// File layout: the bytes `NEFFIELD`, a little-endian `u64` header length, the JSON header
/// (`{"kind", "config", "num_params", "meta"}`), then the parameters as little-endian `f32`.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldCheckpoint {
    /// The field kind.
    pub kind: String,
    /// The field's configuration.
    pub config: serde_json::Value,
    /// Free-form metadata (training step, scene bounds, ...).
    pub meta: serde_json::Value,
    /// The parameters.
    pub params: Vec<f32>,
}

const MAGIC: &[u8; 8] = b"NEFFIELD";

#[derive(Serialize, Deserialize)]
struct Header {
    kind: String,
    config: serde_json::Value,
    #[serde(default)]
    meta: serde_json::Value,
    num_params: usize,
}

impl FieldCheckpoint {
    /// Captures a field's state.
    pub fn of<F: Field + ?Sized>(field: &F, meta: serde_json::Value) -> Self {
        Self {
            kind: field.kind().to_string(),
            config: field.config_json(),
            meta,
            params: field.params().to_vec(),
        }
    }

    /// Writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<(), FieldError> {
        let header = serde_json::to_vec(&Header {
            kind: self.kind.clone(),
            config: self.config.clone(),
            meta: self.meta.clone(),
            num_params: self.params.len(),
        })
        .map_err(|e| FieldError::BadCheckpoint {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        nef_cloud::write_atomic(path, |w| {
            w.write_all(MAGIC)?;
            w.write_all(&(header.len() as u64).to_le_bytes())?;
            w.write_all(&header)?;
            let mut buf = Vec::with_capacity(self.params.len() * 4);
            for p in &self.params {
                buf.extend_from_slice(&p.to_le_bytes());
            }
            w.write_all(&buf)
        })?;
        Ok(())
    }

    /// Reads a checkpoint, checking its structure and that every parameter is finite.
    pub fn load(path: &Path) -> Result<Self, FieldError> {
        let io = |source| FieldError::Io {
            path: path.to_path_buf(),
            source,
        };
        let bad = |detail: String| FieldError::BadCheckpoint {
            path: path.to_path_buf(),
            detail,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let mut magic = [0u8; 8];
        f.read_exact(&mut magic)
            .map_err(|_| bad("file too short to be a field checkpoint".into()))?;
        if &magic != MAGIC {
            return Err(bad("not a nef field checkpoint (wrong magic bytes)".into()));
        }
        let mut len = [0u8; 8];
        f.read_exact(&mut len)
            .map_err(|_| bad("truncated header length".into()))?;
        let len = u64::from_le_bytes(len);
        if len > 1 << 26 {
            return Err(bad(format!("header length {len} is implausible")));
        }
        let mut header = vec![0u8; len as usize];
        f.read_exact(&mut header)
            .map_err(|_| bad("truncated header".into()))?;
        let header: Header =
            serde_json::from_slice(&header).map_err(|e| bad(format!("header: {e}")))?;
        let mut body = Vec::new();
        f.read_to_end(&mut body).map_err(io)?;
        if body.len() != header.num_params * 4 {
            return Err(bad(format!(
                "expected {} parameters ({} bytes), found {} bytes",
                header.num_params,
                header.num_params * 4,
                body.len()
            )));
        }
        let params: Vec<f32> = body
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(i) = params.iter().position(|p| !p.is_finite()) {
            return Err(bad(format!("parameter {i} is not finite")));
        }
        Ok(Self {
            kind: header.kind,
            config: header.config,
            meta: header.meta,
            params,
        })
    }
}

/// The object-safe part of a field: edge density at positions. Every [`Field`] is one; point
/// extraction and `nef extract` only need this.
pub trait EdgeDensity: Send + Sync {
    /// Edge density in \[0, 1\] at each position.
    fn density(&self, positions: &[[f32; 3]], edge: &mut [f32]);
}

impl<F: Field> EdgeDensity for F {
    fn density(&self, positions: &[[f32; 3]], edge: &mut [f32]) {
        self.edge_density(positions, edge);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_round_trip_and_corruption() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.nef");
        let c = FieldCheckpoint {
            kind: "test".into(),
            config: serde_json::json!({"n": 3}),
            meta: serde_json::json!({"step": 7}),
            params: vec![1.0, -2.5, 3.25],
        };
        c.save(&p).unwrap();
        assert_eq!(FieldCheckpoint::load(&p).unwrap(), c);
        // Truncated body.
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 2]).unwrap();
        let e = FieldCheckpoint::load(&p).unwrap_err().to_string();
        assert!(e.contains("f.nef") && e.contains("expected 3"), "{e}");
        // Wrong magic.
        std::fs::write(&p, b"NOTAFIELD-------").unwrap();
        assert!(
            FieldCheckpoint::load(&p)
                .unwrap_err()
                .to_string()
                .contains("magic")
        );
    }
}
