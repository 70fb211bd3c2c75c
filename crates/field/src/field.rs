//! The `Field` trait and the checkpoint format shared by every field.

use std::io::Read;
use std::path::{Path, PathBuf};

use nef_geometry::Aabb;
use serde::{Deserialize, Serialize};

use crate::{FieldError, FieldSpec, SpecField, TouchMask};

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

    /// Appends to `out` the indices of the parameters whose gradient the batch recorded in
    /// `tape` can make non-zero (duplicates allowed), for a sparse optimiser step
    /// ([`crate::Adam::step_sparse`]). The default appends nothing, meaning "dense: step every
    /// parameter"; sparse fields (hash grids) override it.
    fn touched(&self, tape: &Self::Tape, out: &mut Vec<u32>) {
        let _ = (tape, out);
    }

    /// Sets in `mask` the parameters that [`Field::touched`] lists, with `scratch` holding
    /// the list on the way. Fields that can set the bits straight from the tape (the voxel
    /// grid) override it and skip the list.
    fn mark_touched(&self, tape: &Self::Tape, scratch: &mut Vec<u32>, mask: &mut TouchMask) {
        scratch.clear();
        self.touched(tape, scratch);
        mask.mark(scratch);
    }

    /// [`Field::backward`], then [`Field::mark_touched`]: fields that find a sample's
    /// parameters once for both (the voxel grid) override it.
    fn backward_marking(
        &self,
        tape: &Self::Tape,
        d_edge: &[f32],
        d_gray: &[f32],
        grad: &mut [f32],
        scratch: &mut Vec<u32>,
        mask: &mut TouchMask,
    ) {
        self.backward(tape, d_edge, d_gray, grad);
        self.mark_touched(tape, scratch, mask);
    }
}

/// The version of the checkpoint header this build writes. Version 1 (no `version` key)
/// had the same layout with untyped metadata; it is still read.
pub const CHECKPOINT_VERSION: u32 = 2;

/// What a checkpoint records beside the field: the training state that is not part of the
/// field, and where it was trained. Every key is optional on reading.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Training steps taken.
    #[serde(default)]
    pub step: u64,
    /// The renderer's density scale `beta` (edge fields).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f32>,
    /// The scene box the field was trained in (world frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<Aabb>,
    /// The scene folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<PathBuf>,
}

/// A saved field: its kind and settings, metadata and parameters.
///
/// File layout: the bytes `NEFFIELD`, a little-endian `u64` header length, the JSON header
/// (`{"version", "kind", "config", "num_params", "meta"}`), then the parameters as
/// little-endian `f32`.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldCheckpoint {
    /// The field kind and its configuration.
    pub spec: FieldSpec,
    /// Training state and provenance.
    pub meta: CheckpointMeta,
    /// The parameters.
    pub params: Vec<f32>,
}

const MAGIC: &[u8; 8] = b"NEFFIELD";

#[derive(Serialize, Deserialize)]
struct Header {
    #[serde(default = "legacy_version")]
    version: u32,
    #[serde(flatten)]
    spec: FieldSpec,
    #[serde(default)]
    meta: CheckpointMeta,
    num_params: usize,
}

fn legacy_version() -> u32 {
    1
}

impl FieldCheckpoint {
    /// Captures a field's state.
    pub fn of<F: SpecField + ?Sized>(field: &F, meta: CheckpointMeta) -> Self {
        Self {
            spec: field.spec(),
            meta,
            params: field.params().to_vec(),
        }
    }

    /// Writes the checkpoint atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), FieldError> {
        write_checkpoint(path.as_ref(), &self.spec, &self.meta, &self.params)
    }

    /// Writes `field`'s checkpoint atomically, straight from its parameters: the same
    /// file as `FieldCheckpoint::of(field, meta).save(path)` without a copy of them
    /// (134 MB for the default voxel field).
    pub fn save_field<F: SpecField + ?Sized>(
        field: &F,
        meta: &CheckpointMeta,
        path: impl AsRef<Path>,
    ) -> Result<(), FieldError> {
        write_checkpoint(path.as_ref(), &field.spec(), meta, field.params())
    }

    /// Reads a checkpoint, checking its structure and that every parameter is finite.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, FieldError> {
        let (header, params) = load_container(path.as_ref(), |h: &Header| {
            (h.version, CHECKPOINT_VERSION, h.num_params)
        })?;
        Ok(Self {
            spec: header.spec,
            meta: header.meta,
            params,
        })
    }
}

fn write_checkpoint(
    path: &Path,
    spec: &FieldSpec,
    meta: &CheckpointMeta,
    params: &[f32],
) -> Result<(), FieldError> {
    let header = serde_json::to_vec(&Header {
        version: CHECKPOINT_VERSION,
        spec: spec.clone(),
        meta: meta.clone(),
        num_params: params.len(),
    })
    .map_err(|e| FieldError::BadCheckpoint {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    save_container(path, &header, params)
}

/// Parameters per write of [`save_container`] (a 64 KB buffer).
const WRITE_CHUNK: usize = 16384;

/// Writes the checkpoint container atomically: [`MAGIC`], the header's length and bytes,
/// then the parameters as little-endian `f32`, through a small buffer (no copy of them).
pub(crate) fn save_container(path: &Path, header: &[u8], params: &[f32]) -> Result<(), FieldError> {
    nef_io::write_atomic(path, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&(header.len() as u64).to_le_bytes())?;
        w.write_all(header)?;
        let mut buf = Vec::with_capacity(4 * WRITE_CHUNK);
        for chunk in params.chunks(WRITE_CHUNK) {
            buf.clear();
            for p in chunk {
                buf.extend_from_slice(&p.to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })?;
    Ok(())
}

/// The family of field a checkpoint holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckpointFamily {
    /// An edge-density field ([`FieldCheckpoint`]).
    Edge,
    /// A radiance field ([`crate::RadianceCheckpoint`]).
    Radiance,
}

/// Which family the checkpoint at `path` holds, from its header alone (the parameters are
/// not read).
///
/// # Errors
/// [`FieldError::Io`] when the file cannot be read, [`FieldError::BadCheckpoint`] when it is
/// not a checkpoint container.
pub fn checkpoint_family(path: impl AsRef<Path>) -> Result<CheckpointFamily, FieldError> {
    let path = path.as_ref();
    let bad = |detail: String| FieldError::BadCheckpoint {
        path: path.to_path_buf(),
        detail,
    };
    let mut f = std::fs::File::open(path).map_err(|source| FieldError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut head = [0u8; 16];
    f.read_exact(&mut head)
        .map_err(|_| bad("file too short to be a field checkpoint".into()))?;
    if &head[..8] != MAGIC {
        return Err(bad("not a nef field checkpoint (wrong magic bytes)".into()));
    }
    let len = u64::from_le_bytes(head[8..16].try_into().unwrap_or_default());
    if len > 1 << 26 {
        return Err(bad(format!("header length {len} is implausible")));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .map_err(|_| bad("truncated header".into()))?;
    #[derive(serde::Deserialize)]
    struct Kind {
        #[serde(default)]
        kind: serde_json::Value,
    }
    let k: Kind = serde_json::from_slice(&header).map_err(|e| bad(format!("header: {e}")))?;
    Ok(if k.kind.as_str() == Some("radiance_grid") {
        CheckpointFamily::Radiance
    } else {
        CheckpointFamily::Edge
    })
}

/// Reads a checkpoint container whose JSON header is an `H`; `sizes` gives the header's
/// version, the newest version this build reads and the parameter count it announces.
/// Checks the structure and that every parameter is finite.
pub(crate) fn load_container<H: serde::de::DeserializeOwned>(
    path: &Path,
    sizes: impl Fn(&H) -> (u32, u32, usize),
) -> Result<(H, Vec<f32>), FieldError> {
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
    let size = f.metadata().map_err(io)?.len();
    if len > 1 << 26 || len > size.saturating_sub(16) {
        return Err(bad(format!(
            "header length {len} is implausible for a file of {size} bytes"
        )));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .map_err(|_| bad("truncated header".into()))?;
    let header: H = serde_json::from_slice(&header).map_err(|e| bad(format!("header: {e}")))?;
    let (version, newest, num_params) = sizes(&header);
    if version > newest {
        return Err(bad(format!(
            "header version {version} is newer than this build reads ({newest})"
        )));
    }
    let want = num_params
        .checked_mul(4)
        .ok_or_else(|| bad(format!("{num_params} parameters is implausible")))?;
    let body_len = size.saturating_sub(16 + len);
    if body_len != want as u64 {
        return Err(bad(format!(
            "expected {num_params} parameters ({want} bytes), found {body_len} bytes"
        )));
    }
    let mut body = Vec::with_capacity(want);
    f.read_to_end(&mut body).map_err(io)?;
    if body.len() != want {
        return Err(bad(format!(
            "expected {num_params} parameters ({want} bytes), found {} bytes",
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
    Ok((header, params))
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
    fn saving_a_field_in_place_writes_the_checkpoints_bytes() {
        let d = tempfile::tempdir().unwrap();
        // More parameters than one write buffer holds.
        let mut f = crate::VoxelField::new(crate::VoxelConfig {
            resolution: 40,
            ..Default::default()
        })
        .unwrap();
        for (i, p) in f.params_mut().iter_mut().enumerate() {
            *p = (i as f32 * 0.37).sin();
        }
        let meta = CheckpointMeta {
            step: 7,
            ..Default::default()
        };
        let (a, b) = (d.path().join("a.nef"), d.path().join("b.nef"));
        FieldCheckpoint::of(&f, meta.clone()).save(&a).unwrap();
        FieldCheckpoint::save_field(&f, &meta, &b).unwrap();
        let (ba, bb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert!(ba.len() > 4 * WRITE_CHUNK && ba == bb);
        assert_eq!(FieldCheckpoint::load(&b).unwrap().params, f.params());
    }

    #[test]
    fn checkpoint_round_trip_and_corruption() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.nef");
        let c = FieldCheckpoint {
            spec: FieldSpec::Voxel(crate::VoxelConfig {
                resolution: 2,
                ..Default::default()
            }),
            meta: CheckpointMeta {
                step: 7,
                beta: Some(0.1),
                bounds: Some(Aabb::cube(0.0, 1.0).unwrap()),
                scene: Some("scene".into()),
            },
            params: (0..16).map(|i| i as f32 * 0.5).collect(),
        };
        c.save(&p).unwrap();
        assert_eq!(FieldCheckpoint::load(&p).unwrap(), c);
        // Truncated body.
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 2]).unwrap();
        let e = FieldCheckpoint::load(&p).unwrap_err().to_string();
        assert!(e.contains("f.nef") && e.contains("expected 16"), "{e}");
        // A header that claims far more parameters than the file holds is refused before
        // anything that size is allocated.
        let header = br#"{"kind":"voxel","config":{"resolution":2,"min":[0,0,0],"max":[1,1,1],"init_edge_logit":0,"init_gray_logit":0},"num_params":4611686018427387904}"#;
        let mut f = b"NEFFIELD".to_vec();
        f.extend_from_slice(&(header.len() as u64).to_le_bytes());
        f.extend_from_slice(header);
        std::fs::write(&p, &f).unwrap();
        let e = FieldCheckpoint::load(&p).unwrap_err().to_string();
        assert!(e.contains("implausible") || e.contains("expected"), "{e}");
        // A version-1 header (untyped metadata, bounds as two corners) still reads.
        let header = br#"{"kind":"voxel","config":{"resolution":2,"min":[0,0,0],"max":[1,1,1],"init_edge_logit":0,"init_gray_logit":0},"num_params":16,"meta":{"step":3,"beta":0.5,"bounds":[[0,0,0],[1,1,2]],"scene":"s"}}"#;
        let mut f = b"NEFFIELD".to_vec();
        f.extend_from_slice(&(header.len() as u64).to_le_bytes());
        f.extend_from_slice(header);
        f.extend_from_slice(&[0u8; 64]);
        std::fs::write(&p, &f).unwrap();
        let old = FieldCheckpoint::load(&p).unwrap();
        assert_eq!(old.meta.step, 3);
        assert_eq!(old.meta.bounds.unwrap().max.z, 2.0);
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
