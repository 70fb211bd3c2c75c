//! The error type of `nef-data`.

use std::path::PathBuf;

use nef_geometry::GeometryError;

/// Everything that can go wrong while loading a scene or an image. Every variant about a
/// file names that file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A folder (the scene folder, or one its files live in) does not exist.
    #[error("folder {} does not exist", .path.display())]
    MissingFolder {
        /// The missing folder.
        path: PathBuf,
    },
    /// A file the scene refers to does not exist.
    #[error("{}: {detail}", .path.display())]
    MissingFile {
        /// The missing file (or the pattern that matched nothing).
        path: PathBuf,
        /// What was looked for, e.g. `"file not found"`.
        detail: String,
    },
    /// The folder holds neither layout's camera file.
    #[error(
        "{}: not a scene folder: it has neither transforms_train.json (NeRF/Blender layout), \
         meta_data.json (EMAP layout), a COLMAP model with images/ (sparse/0/cameras.txt \
         or .bin) nor cameras/*.projmatrix with images/",
        .dir.display()
    )]
    UnknownLayout {
        /// The folder that was searched.
        dir: PathBuf,
    },
    /// Reading a file failed for a reason other than its absence.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file is malformed or lacks a required key (serde's message gives the line).
    #[error("{}: malformed JSON: {source}", .path.display())]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// serde's error, with line and column.
        #[source]
        source: serde_json::Error,
    },
    /// A text file (YAML, OBJ, ...) is malformed.
    #[error("{}{}: {detail}", .path.display(), line_suffix(*.line))]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line of the problem, when known.
        line: Option<usize>,
        /// What is wrong.
        detail: String,
    },
    /// A ground-truth id is not in the file that indexes ground truth.
    #[error("{}: no entry for id {id:?} (available: {available})", .path.display())]
    GtIdNotFound {
        /// The index file (e.g. `stats.json`).
        path: PathBuf,
        /// The id asked for.
        id: String,
        /// The ids the file has, comma-separated.
        available: String,
    },
    /// A JSON value is well-formed but unusable (wrong matrix shape, near >= far, ...).
    #[error("{}: {detail}", .path.display())]
    Invalid {
        /// The file holding the value.
        path: PathBuf,
        /// What is wrong, including the key and frame where relevant.
        detail: String,
    },
    /// A frame's pose is non-finite or not rigid.
    #[error("{}: frame {frame}: {source}", .path.display())]
    BadPose {
        /// The camera file.
        path: PathBuf,
        /// Index of the frame in the file's `frames` list (0-based).
        frame: usize,
        /// What the geometry check found.
        #[source]
        source: GeometryError,
    },
    /// A frame's intrinsics are non-finite or out of range.
    #[error("{}: frame {frame}: {source}", .path.display())]
    BadIntrinsics {
        /// The camera file.
        path: PathBuf,
        /// Index of the frame in the file's `frames` list (0-based).
        frame: usize,
        /// What the geometry check found.
        #[source]
        source: GeometryError,
    },
    /// An image's size disagrees with the camera (or with its companion image).
    #[error("{}: {detail}", .path.display())]
    SizeMismatch {
        /// The image file.
        path: PathBuf,
        /// The sizes that disagree.
        detail: String,
    },
    /// An image file could not be decoded.
    #[error("{}: cannot decode image: {source}", .path.display())]
    Decode {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// An image file could not be written.
    #[error("{}: cannot write image: {source}", .path.display())]
    Encode {
        /// The image file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The camera file lists no frames.
    #[error("{}: the file lists no frames", .path.display())]
    NoFrames {
        /// The camera file.
        path: PathBuf,
    },
    /// Every edge map is blank, which usually means the wrong folder or a failed detector run.
    #[error(
        "{}: all {count} edge maps are empty (every pixel below {threshold}); \
         wrong folder, or did the edge detector fail?",
        .dir.display()
    )]
    EmptyEdgeMaps {
        /// The folder of the edge maps.
        dir: PathBuf,
        /// How many edge maps were loaded.
        count: usize,
        /// The threshold that every pixel fell below.
        threshold: f32,
    },
    /// Too few views are usable (the others were skipped).
    #[error(
        "{}: {usable} usable view(s), {needed} needed{}",
        .path.display(),
        if .skipped.is_empty() { String::new() } else { format!("; skipped: {}", .skipped) }
    )]
    TooFewViews {
        /// The scene folder.
        path: PathBuf,
        /// Views that loaded.
        usable: usize,
        /// Views needed.
        needed: usize,
        /// The skipped views with their reasons.
        skipped: String,
    },
    /// The scene would not fit in the memory this machine has available.
    #[error(
        "{}: loading {views} views of {width}x{height} needs about {needed_mib} MiB, but only \
         {available_mib} MiB are available; lower --resolution or use fewer views",
        .path.display()
    )]
    NotEnoughMemory {
        /// The scene folder.
        path: PathBuf,
        /// Views to load.
        views: usize,
        /// Width of the images on disk.
        width: u32,
        /// Height of the images on disk.
        height: u32,
        /// Estimated peak, MiB.
        needed_mib: u64,
        /// Available memory, MiB.
        available_mib: u64,
    },
    /// `Split::Val` was asked of a layout that has none.
    #[error("{}: this layout has no validation split (all frames are training views)", .path.display())]
    NoValSplit {
        /// The camera file.
        path: PathBuf,
    },
    /// An argument given in code is out of range (zero resolution, wrong buffer length).
    #[error("invalid argument: {detail}")]
    InvalidArgument {
        /// What was wrong.
        detail: String,
    },
    /// A `.npy` array (a file, or a member of an `.npz` archive) is malformed or of a kind
    /// the reader does not take (non-float dtype, Fortran order, truncated data).
    #[error("{}{}: {detail}", .path.display(), member_suffix(.member.as_deref()))]
    Npy {
        /// The `.npy` or `.npz` file.
        path: PathBuf,
        /// The archive member, for an `.npz`.
        member: Option<String>,
        /// What is wrong.
        detail: String,
    },
    /// An `.npz` file is not a zip archive this reader can read, or lacks a member.
    #[error("{}: not a usable .npz archive: {detail}", .path.display())]
    Npz {
        /// The `.npz` file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The folder holds neither radiance layout's camera file.
    #[error(
        "{}: not a radiance scene folder: it has neither poses_bounds.npy (LLFF layout) nor \
         cameras.npz / cameras_sphere.npz next to an image/ folder (NeuS/IDR layout)",
        .dir.display()
    )]
    UnknownRadianceLayout {
        /// The folder that was searched.
        dir: PathBuf,
    },
    /// A geometry error not tied to a particular file.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}

fn line_suffix(line: Option<usize>) -> String {
    line.map(|l| format!(":{l}")).unwrap_or_default()
}

fn member_suffix(member: Option<&str>) -> String {
    member.map(|m| format!(" (member {m})")).unwrap_or_default()
}
