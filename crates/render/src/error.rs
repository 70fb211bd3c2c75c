//! The error type of `nef-render`.

use std::path::PathBuf;

/// Errors of rendering and training.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Loading or checking the scene failed.
    #[error(transparent)]
    Data(#[from] nef_data::DataError),
    /// Building, checkpointing or querying the field failed.
    #[error(transparent)]
    Field(#[from] nef_field::FieldError),
    /// Writing an output file failed.
    #[error(transparent)]
    Io(#[from] nef_io::IoError),
    /// A training or rendering setting is out of range.
    #[error("invalid setting: {detail}")]
    InvalidConfig {
        /// What is wrong.
        detail: String,
    },
    /// The scene cannot be trained on (no views, no edge pixels, ...).
    #[error("{}: {detail}", .path.display())]
    BadScene {
        /// The scene folder.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// Training diverged (a non-finite loss).
    #[error("training diverged at step {step}: loss is {loss}")]
    Diverged {
        /// The step.
        step: u64,
        /// The loss value.
        loss: f32,
    },
    /// A training state file cannot be used.
    #[error("{}: bad training state: {detail}", .path.display())]
    BadState {
        /// The state file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A training state belongs to another run (other settings, scene or field).
    #[error(
        "{}: the saved training state is of another run (its settings, scene or field \
         differ); start afresh without --resume",
        .path.display()
    )]
    StateMismatch {
        /// The state file.
        path: PathBuf,
    },
    /// Writing a report failed.
    #[error("{}: {detail}", .path.display())]
    Write {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}
