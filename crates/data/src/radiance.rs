//! Scenes for novel-view synthesis (sparse-view radiance fields, RegNeRF protocol): colour
//! views with cameras in two layouts, their train/test splits, and the `.npy` / `.npz`
//! files those layouts keep their cameras in.
//!
//! * **LLFF** (`poses_bounds.npy` + `images_8/`): forward-facing captures such as fern.
//! * **NeuS/IDR** (`cameras.npz` or `cameras_sphere.npz` + `image/` + optional `mask/`):
//!   DTU as NeuS ships it, the object inside the unit sphere.
//!
//! The splits, the image list and the image values are those of `shared/tools/nvs_eval.py`,
//! so the views a model trains on and is scored against are the protocol's.

mod llff;
pub(crate) mod neus;
mod npy;
mod pixels;
mod split;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use nef_geometry::{Intrinsics, Pose};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::DataError;

pub use llff::{LLFF_IMAGE_DIRS, llff_image_files};
pub(crate) use llff::{poses_bounds, row_intrinsics, row_pose};
pub use neus::{
    DecomposedCamera, NEUS_CAMERA_FILES, decompose_projection, dtu_image_files, dtu_mask_path,
};
pub use npy::{
    NpyArray, NpzFile, npy_bytes, npz_bytes, parse_npy, read_npy_f64, read_npz, write_npy_f64,
    write_npz,
};
pub use pixels::{ExactRgb, load_mask_exact, load_rgb_exact, resize_linear_exact};
pub use split::{
    DTU_EXCLUDE, DTU_TEST, DTU_TRAIN, LLFF_HOLD, dtu_split, llff_split, numpy_linspace,
};

/// Fewest usable train views a radiance scene loads with.
pub const MIN_TRAIN_VIEWS: usize = 2;
/// Size of a DTU image, which NeuS/IDR scenes are reduced by 4 from by default (RegNeRF).
pub const DTU_FULL_SIZE: (u32, u32) = (1600, 1200);
/// RegNeRF's reduction of DTU images.
pub const DTU_DOWNSAMPLE: u32 = 4;

/// The on-disk layout of a radiance scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RadianceLayout {
    /// `poses_bounds.npy` and `images_8/` (LLFF, forward-facing).
    Llff,
    /// `cameras.npz` / `cameras_sphere.npz`, `image/` and `mask/` (NeuS / IDR, e.g. DTU).
    NeusIdr,
}

/// One colour view with its camera.
#[derive(Debug, Clone, PartialEq)]
pub struct RadianceView {
    /// The image's file name, e.g. `image000.png` or `000025.png`.
    pub name: String,
    /// Dataset index: LLFF the position in the sorted image list, NeuS/IDR the view id in
    /// the file name.
    pub index: usize,
    /// At the loaded (possibly reduced) resolution, continuous corner-origin coordinates.
    pub intrinsics: Intrinsics,
    /// Camera-to-world in the capture's frame (LLFF: COLMAP's world; NeuS/IDR: the
    /// normalised frame, the object in the unit sphere).
    pub pose: Pose,
    /// `width * height` RGB values, row-major: the stored values over their maximum, no
    /// gamma change.
    pub rgb: Vec<[f32; 3]>,
    /// NeuS/IDR object mask (1 = object: the stored value at its maximum), reduced as the
    /// image is, so fractional on the boundary; `None` for LLFF or without a mask file.
    pub mask: Option<Vec<f32>>,
}

/// A loaded radiance scene with its RegNeRF split.
#[derive(Debug, Clone, PartialEq)]
pub struct RadianceScene {
    /// Which layout it was read from.
    pub layout: RadianceLayout,
    /// The scene folder.
    pub root: PathBuf,
    /// Width of every view.
    pub width: u32,
    /// Height of every view.
    pub height: u32,
    /// Every usable view, sorted by `index`.
    pub views: Vec<RadianceView>,
    /// Positions in `views` of the train views, in the protocol's order.
    pub train: Vec<usize>,
    /// Positions in `views` of the test views.
    pub test: Vec<usize>,
    /// Near bound: LLFF the least near bound of `poses_bounds.npy`; NeuS/IDR the distance
    /// from the nearest camera to the unit sphere.
    pub near: f64,
    /// Far bound: LLFF the greatest far bound; NeuS/IDR the farthest camera's distance to
    /// the far side of the unit sphere.
    pub far: f64,
    /// NeuS/IDR: the normalised frame to the capture's world (`scale_mat_0`); `None` for LLFF.
    pub scale_mat: Option<[[f64; 4]; 4]>,
    /// Views that could not be used: (image name, reason).
    pub skipped: Vec<(String, String)>,
}

impl RadianceScene {
    /// The train views.
    pub fn train_views(&self) -> impl Iterator<Item = &RadianceView> {
        self.train.iter().map(|&i| &self.views[i])
    }

    /// The test views.
    pub fn test_views(&self) -> impl Iterator<Item = &RadianceView> {
        self.test.iter().map(|&i| &self.views[i])
    }
}

/// How to load a radiance scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RadianceOptions {
    /// Train views: 3, 6 or 9 in the protocol (any of 2 to 9 is accepted).
    pub n_train: usize,
    /// NeuS/IDR reduction factor; `None` means RegNeRF's 4 (DTU's 1600x1200 images become
    /// 400x300, the size its evaluation scores), or 1 when the sides do not divide by 4.
    /// LLFF scenes ignore it (their `images_8/` are already reduced).
    pub downsample: Option<u32>,
}

impl Default for RadianceOptions {
    fn default() -> Self {
        Self {
            n_train: 3,
            downsample: None,
        }
    }
}

/// The layout of a folder: `poses_bounds.npy` means LLFF; a NeuS camera file next to an
/// `image/` folder means NeuS/IDR; `None` otherwise.
pub fn detect_radiance_layout(dir: &Path) -> Option<RadianceLayout> {
    if dir.join("poses_bounds.npy").is_file() {
        Some(RadianceLayout::Llff)
    } else if neus::camera_file(dir).is_some() && dir.join("image").is_dir() {
        Some(RadianceLayout::NeusIdr)
    } else {
        None
    }
}

/// Loads a radiance scene, detecting its layout ([`detect_radiance_layout`]), with its
/// RegNeRF split. A view whose image or camera is unusable is skipped (listed in
/// [`RadianceScene::skipped`], with a warning); fewer than [`MIN_TRAIN_VIEWS`] usable
/// train views is an error naming the folder.
pub fn load_radiance_scene(dir: &Path, opts: &RadianceOptions) -> Result<RadianceScene, DataError> {
    if !dir.is_dir() {
        return Err(DataError::MissingFolder {
            path: dir.to_path_buf(),
        });
    }
    if !(MIN_TRAIN_VIEWS..=DTU_TRAIN.len()).contains(&opts.n_train) {
        return Err(DataError::InvalidArgument {
            detail: format!(
                "n_train must lie in {MIN_TRAIN_VIEWS}..={} (the protocol uses 3, 6 or 9), got {}",
                DTU_TRAIN.len(),
                opts.n_train
            ),
        });
    }
    if opts.downsample == Some(0) {
        return Err(DataError::InvalidArgument {
            detail: "downsample must be at least 1".into(),
        });
    }
    let layout = detect_radiance_layout(dir).ok_or_else(|| DataError::UnknownRadianceLayout {
        dir: dir.to_path_buf(),
    })?;
    let loaded = match layout {
        RadianceLayout::Llff => llff::load(dir, opts)?,
        RadianceLayout::NeusIdr => neus::load(dir, opts)?,
    };
    finish(dir, layout, opts, loaded)
}

/// What a layout reader hands back: the views it could build, the skips, the bounds.
struct Loaded {
    views: Vec<RadianceView>,
    skipped: Vec<(String, String)>,
    width: u32,
    height: u32,
    near: f64,
    far: f64,
    scale_mat: Option<[[f64; 4]; 4]>,
    /// Dataset indices of the split.
    train: Vec<usize>,
    test: Vec<usize>,
}

/// Records a skipped view, with a warning.
fn skip(skipped: &mut Vec<(String, String)>, name: String, reason: String) {
    tracing::warn!("skipping view {name}: {reason}");
    skipped.push((name, reason));
}

fn finish(
    dir: &Path,
    layout: RadianceLayout,
    opts: &RadianceOptions,
    mut l: Loaded,
) -> Result<RadianceScene, DataError> {
    l.views.sort_by_key(|v| v.index);
    let position = |index: usize| l.views.iter().position(|v| v.index == index);
    let train: Vec<usize> = l.train.iter().filter_map(|&i| position(i)).collect();
    let test: Vec<usize> = l.test.iter().filter_map(|&i| position(i)).collect();
    if train.len() < MIN_TRAIN_VIEWS {
        let wanted: Vec<String> = l.train.iter().map(ToString::to_string).collect();
        return Err(DataError::TooFewViews {
            path: dir.to_path_buf(),
            usable: train.len(),
            needed: MIN_TRAIN_VIEWS,
            skipped: format!(
                "the {} train views are dataset indices {}{}",
                opts.n_train,
                wanted.join(", "),
                l.skipped
                    .iter()
                    .map(|(n, r)| format!("; {n} ({r})"))
                    .collect::<String>()
            ),
        });
    }
    if test.len() < l.test.len() {
        tracing::warn!(
            "{}: {} of the {} test views are missing",
            dir.display(),
            l.test.len() - test.len(),
            l.test.len()
        );
    }
    tracing::info!(
        root = %dir.display(),
        ?layout,
        views = l.views.len(),
        width = l.width,
        height = l.height,
        "loaded radiance scene"
    );
    Ok(RadianceScene {
        layout,
        root: dir.to_path_buf(),
        width: l.width,
        height: l.height,
        views: l.views,
        train,
        test,
        near: l.near,
        far: l.far,
        scale_mat: l.scale_mat,
        skipped: l.skipped,
    })
}

/// The size most images have (ties: the smallest); views of another size are skipped.
fn common_size(sizes: impl Iterator<Item = (u32, u32)>) -> Option<(u32, u32)> {
    let mut counts = std::collections::BTreeMap::<(u32, u32), usize>::new();
    for s in sizes {
        *counts.entry(s).or_default() += 1;
    }
    let most = counts.values().copied().max()?;
    counts.into_iter().find(|&(_, c)| c == most).map(|(s, _)| s)
}

/// Refuses, before decoding, views that would not fit in the available memory: each view
/// kept as f32 RGB and mask, plus per decoding thread one full-size image as f64 twice.
fn check_memory(dir: &Path, views: usize, probe: &Path, reduce: u32) -> Result<(), DataError> {
    let Some(available) = crate::available_memory() else {
        return Ok(());
    };
    let Ok((w, h)) = image::image_dimensions(probe) else {
        return Ok(());
    };
    let full = u64::from(w) * u64::from(h);
    let kept = full / u64::from(reduce.max(1)).pow(2);
    let needed = views as u64 * kept * 16 + rayon::current_num_threads() as u64 * full * 48;
    crate::scene::require_memory(needed, available, dir, views, (w, h))
}

/// Decodes the images (and masks) of `jobs` in parallel, reduced by `reduce`.
fn decode_all(
    jobs: &[(PathBuf, Option<PathBuf>)],
    reduce: u32,
) -> Vec<Result<(ExactRgb, Option<ExactRgb>), DataError>> {
    jobs.par_iter()
        .map(|(img, mask)| {
            let rgb = load_rgb_exact(img)?.reduced(reduce);
            let mask = match mask {
                Some(m) => {
                    let m = load_mask_exact(m)?;
                    Some(m.reduced(reduce))
                }
                None => None,
            };
            Ok((rgb, mask))
        })
        .collect()
}

fn to_f32(img: &ExactRgb) -> Vec<[f32; 3]> {
    img.data.iter().map(|p| p.map(|v| v as f32)).collect()
}

/// A file's name for messages and [`RadianceView::name`].
fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}
