//! Rebuilding a field from a checkpoint, whatever its kind.

use std::path::Path;

use crate::{EdgeDensity, FieldCheckpoint, FieldError};

/// Loads a checkpoint and rebuilds its field as an [`EdgeDensity`] query.
///
/// Each field kind registers itself in the `match` below (kind name -> constructor from the
/// checkpoint's config and parameters).
pub fn load_density_field(
    path: &Path,
) -> Result<(FieldCheckpoint, Box<dyn EdgeDensity>), FieldError> {
    let ckpt = FieldCheckpoint::load(path)?;
    let field: Box<dyn EdgeDensity> = match ckpt.kind.as_str() {
        "voxel" => Box::new(crate::voxel::VoxelField::from_checkpoint(&ckpt, path)?),
        "mlp" => Box::new(crate::mlp::NefMlp::from_checkpoint(&ckpt, path)?),
        "hashgrid" => Box::new(crate::hashgrid::HashGridField::from_checkpoint(
            &ckpt, path,
        )?),
        // Field kinds are added here, e.g.:
        // "mlp" => Box::new(crate::mlp::NefMlp::from_checkpoint(&ckpt, path)?),
        other => {
            return Err(FieldError::BadCheckpoint {
                path: path.to_path_buf(),
                detail: format!("unknown field kind {other:?}"),
            });
        }
    };
    Ok((ckpt, field))
}
