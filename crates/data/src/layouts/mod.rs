//! The on-disk scene layouts. Each reader lives in its own file and turns a folder's camera
//! file into [`Parsed`] frames; [`detect`] and [`parse`] are the one dispatch that knows
//! them all, so a new format is a new file, a [`Layout`] variant and a line in [`READERS`].

use std::path::Path;

use crate::DataError;
use crate::frames::Parsed;
use crate::options::LoadOptions;

pub(crate) mod colmap;
pub(crate) mod emap;
pub(crate) mod llff;
pub mod nerf;
pub(crate) mod neus;
pub(crate) mod projmatrix;
pub mod transforms;

/// On-disk scene layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layout {
    /// ABC-NEF / NeRF-synthetic: `transforms_{train,val}.json`, OpenGL camera-to-world.
    NerfBlender,
    /// EMAP: `meta_data.json`, OpenCV camera-to-world, `color/` and `edge_*/` folders.
    Emap,
    /// COLMAP: a sparse model (text or binary) and `images/`, in the capture's own frame.
    Colmap,
    /// `cameras/*.projmatrix` (3x4 projection matrices) and `images/`, in the capture's own
    /// frame.
    ProjMatrix,
    /// LLFF: `poses_bounds.npy` and `images_8/`, in the capture's own frame (COLMAP's).
    Llff,
    /// instant-ngp / nerfstudio: one `transforms.json` (OpenGL camera-to-world, shared or
    /// per-frame intrinsics with distortion), in the capture's own frame.
    Transforms,
    /// NeuS / IDR: `cameras.npz` (`world_mat_i`, `scale_mat_i`), `image/` and `mask/`, in
    /// the capture's own frame (`world_mat`'s).
    Neus,
}

/// A layout reader: how to recognise its folders and read their camera file.
struct Reader {
    layout: Layout,
    /// Whether `dir` is in this layout (its camera file is there).
    detect: fn(&Path) -> bool,
    parse: fn(&Path, &LoadOptions) -> Result<Parsed, DataError>,
}

/// Every reader, in the order they are tried.
const READERS: &[Reader] = &[
    Reader {
        layout: Layout::NerfBlender,
        detect: nerf::detect,
        parse: nerf::parse,
    },
    Reader {
        layout: Layout::Emap,
        detect: emap::detect,
        parse: emap::parse,
    },
    Reader {
        layout: Layout::Colmap,
        detect: colmap::detect,
        parse: colmap::parse,
    },
    Reader {
        layout: Layout::Llff,
        detect: llff::detect,
        parse: llff::parse,
    },
    Reader {
        layout: Layout::Transforms,
        detect: transforms::detect,
        parse: transforms::parse,
    },
    Reader {
        layout: Layout::Neus,
        detect: neus::detect,
        parse: neus::parse,
    },
    Reader {
        layout: Layout::ProjMatrix,
        detect: projmatrix::detect,
        parse: projmatrix::parse,
    },
];

/// The layout of a scene folder: the first reader whose camera file is there.
pub(crate) fn detect(dir: &Path) -> Result<Layout, DataError> {
    READERS
        .iter()
        .find(|r| (r.detect)(dir))
        .map(|r| r.layout)
        .ok_or_else(|| DataError::UnknownLayout {
            dir: dir.to_path_buf(),
        })
}

/// Reads the camera file of `dir` in `layout`.
pub(crate) fn parse(layout: Layout, dir: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    match READERS.iter().find(|r| r.layout == layout) {
        Some(r) => (r.parse)(dir, opts),
        None => Err(DataError::UnknownLayout {
            dir: dir.to_path_buf(),
        }),
    }
}
