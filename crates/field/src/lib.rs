//! # nef-field
//!
//! Edge-density fields: functions from a 3D position (and a view direction) to an edge
//! density `e` in \[0, 1\] and a gray value in \[0, 1\], trained by volume rendering edge maps.
//!
//! The [`Field`] trait is the seam between the field and the renderer: batched forward with a
//! tape, backward that accumulates parameter gradients, and a density-only query for point
//! extraction. [`Adam`] updates any field's flat parameter vector.
//!
//! Fields: [`NefMlp`] (the paper-faithful network, [`NefMlp::paper`]), [`HashGridField`] (a
//! multiresolution hash grid with a tiny MLP: the fast CPU field, with sparse gradients that
//! [`Field::touched`] and [`TouchedSet`] feed to [`Adam::step_sparse`]), and the voxel grid.
//! [`gradcheck`] is the finite-difference conformance suite every field's tests run.
//!
//! ```
//! use nef_field::{Adam, AdamConfig, Field, HashGridConfig, HashGridField, HashGridTape, TouchedSet};
//!
//! let cfg = HashGridConfig { levels: 4, log2_table: 12, max_resolution: 64, ..Default::default() };
//! let mut field = HashGridField::new(cfg, 0)?;
//! let (pos, dir) = ([[0.5f32, 0.4, 0.3]], [[0.0f32, 0.0, 1.0]]);
//! let (mut edge, mut gray, mut tape) = ([0.0f32], [0.0f32], HashGridTape::default());
//! field.forward(&pos, &dir, &mut edge, &mut gray, &mut tape);
//! assert!((0.0..=1.0).contains(&edge[0]));
//!
//! // Push the edge density up: dL/dedge = -1. Step only the touched parameters.
//! let mut grad = vec![0.0; field.num_params()];
//! field.backward(&tape, &[-1.0], &[0.0], &mut grad);
//! let mut touched = Vec::new();
//! field.touched(&tape, &mut touched);
//! let mut set = TouchedSet::new(field.num_params());
//! set.extend(&touched);
//! let mut adam = Adam::new(field.num_params(), AdamConfig::default());
//! adam.step_sparse(field.params_mut(), &grad, set.indices());
//! set.zero(&mut grad);
//! let mut after = [0.0f32];
//! field.edge_density(&pos, &mut after);
//! assert!(after[0] > edge[0]);
//! # Ok::<(), nef_field::FieldError>(())
//! ```

mod adam;
mod encoding;
mod error;
mod field;
pub mod gradcheck;
mod hashgrid;
pub mod layers;
mod mlp;
mod registry;
mod voxel;

pub use adam::{Adam, AdamConfig, MASK_BITS, mark, mask_words, merge_masked};
pub use encoding::FrequencyEncoding;
pub use error::FieldError;
pub use field::{EdgeDensity, Field, FieldCheckpoint};
pub use hashgrid::{HashGridConfig, HashGridField, HashGridTape, TouchedSet};
pub use layers::Linear;
pub use mlp::{NefMlp, NefMlpConfig, NefMlpTape};
pub use registry::load_density_field;
pub use voxel::{VoxelConfig, VoxelField, VoxelTape};
