//! COLMAP captures: a sparse model (`sparse/0/`, `sparse/` or the folder itself, text or
//! binary) and the photographs in `images/`. Optional edge maps in `edges/` (PNG, named as
//! the images). Poses are in the capture's own world frame; the loader maps the region of
//! interest into the unit cube afterwards (see `crate::normalize`).

use std::path::{Path, PathBuf};

use nef_geometry::Point3;

use crate::DataError;
use crate::colmap::{ColmapModel, find_model};
use crate::frames::{CameraSpec, FrameSpec, Parsed, split_frames};
use crate::options::{LoadOptions, Split};

/// The photographs' folder.
pub(crate) const IMAGES_DIR: &str = "images";
/// The optional edge maps' folder.
const EDGES_DIR: &str = "edges";

/// A COLMAP capture has a model and an `images/` folder.
pub(crate) fn detect(root: &Path) -> bool {
    root.join(IMAGES_DIR).is_dir() && find_model(root).is_some()
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let Some((model_dir, form)) = find_model(root) else {
        return Err(DataError::MissingFile {
            path: root.join("sparse").join("0").join("cameras.txt"),
            detail: "no COLMAP model (cameras and images, .txt or .bin)".into(),
        });
    };
    let images_file = model_dir.join(form.file("images"));
    if opts.split == Split::Val {
        return Err(DataError::NoValSplit { path: images_file });
    }
    let model = ColmapModel::read_form(&model_dir, form)?;
    let cameras = model.camera_map();
    let mut images: Vec<_> = model.images.iter().collect();
    images.sort_by(|a, b| a.name.cmp(&b.name));
    let results = images
        .iter()
        .enumerate()
        .map(|(index, im)| {
            let name = crate::frames::frame_name(Path::new(&im.name));
            let spec =
                (|| -> Result<FrameSpec, DataError> {
                    let cam = cameras.get(&im.camera_id).ok_or_else(|| DataError::Invalid {
                    path: images_file.clone(),
                    detail: format!(
                        "image {} ({}) uses camera {}, which the cameras file does not list",
                        im.id, im.name, im.camera_id
                    ),
                })?;
                    let (intrinsics, distortion) =
                        cam.intrinsics()
                            .map_err(|source| DataError::BadIntrinsics {
                                path: model_dir.join(form.file("cameras")),
                                frame: index,
                                source,
                            })?;
                    let pose = im.pose().map_err(|source| DataError::BadPose {
                        path: images_file.clone(),
                        frame: index,
                        source,
                    })?;
                    let rgb_path = root.join(IMAGES_DIR).join(&im.name);
                    Ok(FrameSpec {
                        index,
                        edge_path: edge_path(root, &im.name),
                        rgb_path,
                        mask_path: None,
                        pose,
                        camera: CameraSpec::Calibrated {
                            intrinsics,
                            distortion,
                        },
                    })
                })();
            (index, name, spec)
        })
        .collect();
    let (frames, skipped) = split_frames(results, opts.strict)?;
    let points = model
        .points
        .iter()
        .map(|&[x, y, z]| Point3::new(x, y, z))
        .collect();
    Parsed::capture(images_file, frames, skipped, points)
}

/// `edges/NAME.png` for image `NAME.ext`.
pub(crate) fn edge_path(root: &Path, name: &str) -> PathBuf {
    root.join(EDGES_DIR)
        .join(Path::new(name).with_extension("png"))
}
