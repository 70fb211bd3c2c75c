//! The EMAP layout: `meta_data.json` with OpenCV cameras, `color/` and `edge_*/` folders.

use std::path::Path;

use nalgebra::Matrix4;
use nef_geometry::{Convention, Intrinsics, Pose};
use serde::Deserialize;

use crate::DataError;
use crate::frames::{
    CameraSpec, FrameSpec, Parsed, check_near_far, file_name_of, frame_name, parse_aabb,
    split_frames,
};
use crate::json::{JsonMatrix, read_json, to_matrix, to_matrix3_or_4};
use crate::options::{EdgeMaps, LoadOptions, Split};

pub(crate) const META_JSON: &str = "meta_data.json";
const COLOR_DIR: &str = "color";

#[derive(Deserialize)]
struct Meta {
    camera_model: String,
    height: u32,
    width: u32,
    worldtogt: Option<JsonMatrix>,
    scene_box: SceneBox,
    frames: Vec<Frame>,
}

#[derive(Deserialize)]
struct SceneBox {
    aabb: JsonMatrix,
    near: f64,
    far: f64,
}

#[derive(Deserialize)]
struct Frame {
    rgb_path: String,
    camtoworld: JsonMatrix,
    intrinsics: JsonMatrix,
}

/// An EMAP folder has `meta_data.json`.
pub(crate) fn detect(root: &Path) -> bool {
    root.join(META_JSON).is_file()
}

pub(crate) fn parse(root: &Path, opts: &LoadOptions) -> Result<Parsed, DataError> {
    let json_path = root.join(META_JSON);
    if opts.split == Split::Val {
        return Err(DataError::NoValSplit { path: json_path });
    }
    let meta: Meta = read_json(&json_path)?;
    if meta.camera_model != "OPENCV" {
        return Err(DataError::Invalid {
            path: json_path,
            detail: format!(
                "camera_model {:?} is not supported (only \"OPENCV\")",
                meta.camera_model
            ),
        });
    }
    let edge_dir = root.join(opts.edge_source.folder());
    if !edge_dir.is_dir() && opts.edges == EdgeMaps::Files {
        return Err(DataError::MissingFolder { path: edge_dir });
    }
    let results =
        meta.frames
            .iter()
            .enumerate()
            .map(|(index, fr)| {
                let name = frame_name(Path::new(&fr.rgb_path));
                let spec = (|| -> Result<FrameSpec, DataError> {
                    let m: Matrix4<f64> = to_matrix::<4, 4>(
                        &fr.camtoworld,
                        &format!("frame {index}: camtoworld"),
                        &json_path,
                    )?;
                    let pose = Pose::from_matrix(&m, Convention::OpenCv).map_err(|source| {
                        DataError::BadPose {
                            path: json_path.clone(),
                            frame: index,
                            source,
                        }
                    })?;
                    let k = to_matrix3_or_4(
                        &fr.intrinsics,
                        &format!("frame {index}: intrinsics"),
                        &json_path,
                    )?;
                    Intrinsics::from_opencv_matrix(&k, meta.width.max(1), meta.height.max(1))
                        .map_err(|source| DataError::BadIntrinsics {
                            path: json_path.clone(),
                            frame: index,
                            source,
                        })?;
                    // `rgb_path` may carry a folder prefix; the maps share its file name.
                    let name = file_name_of(&fr.rgb_path, &json_path, index)?;
                    Ok(FrameSpec {
                        index,
                        edge_path: edge_dir.join(&name),
                        rgb_path: root.join(COLOR_DIR).join(&name),
                        mask_path: None,
                        pose,
                        camera: CameraSpec::SizedK {
                            k,
                            width: meta.width,
                            height: meta.height,
                        },
                    })
                })();
                (index, name, spec)
            })
            .collect();
    let (frames, skipped) = split_frames(results, opts.strict)?;
    let bounds = parse_aabb(&meta.scene_box.aabb, "scene_box.aabb", &json_path)?;
    let (near, far) = check_near_far(meta.scene_box.near, meta.scene_box.far, &json_path)?;
    let world_to_gt = match &meta.worldtogt {
        None => None,
        Some(w) => {
            let m = to_matrix::<4, 4>(w, "worldtogt", &json_path)?;
            if !m.iter().all(|v| v.is_finite()) {
                return Err(DataError::Invalid {
                    path: json_path,
                    detail: "worldtogt contains a non-finite value".into(),
                });
            }
            Some(m)
        }
    };
    Ok(Parsed {
        json_path,
        frames,
        skipped,
        bounds,
        near,
        far,
        world_to_gt,
        capture: None,
    })
}
