//! Ground truth for ABC objects: the sharp feature curves of the CAD model.
//!
//! An ABC-NEF `gt/` folder holds the mesh (`*_trimesh_*.obj`, CAD units), the feature file
//! (`*_features_*.yml`, curves with `type`, `sharp` and `vert_indices` into the mesh) and
//! `stats.json` (the bounding box used to normalise the model into the unit cube). A folder
//! may instead hold a precomputed point file, `sampled_pts_0.005.ply`, already in the world
//! frame.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use serde::Deserialize;

use crate::DataError;

/// File name of a precomputed ground-truth point sample (world frame).
pub const GT_POINTS_FILE: &str = "sampled_pts_0.005.ply";
/// File name of exact ground-truth curves in our curve JSON (world frame; synthetic scenes).
pub const GT_CURVES_FILE: &str = "curves.json";

/// One sharp feature curve: its mesh vertices, in raw CAD units, in curve order.
#[derive(Debug, Clone, PartialEq)]
pub struct GtCurve {
    /// ABC curve type (`Line`, `Circle`, `BSpline`, ...).
    pub kind: String,
    /// The curve's mesh vertices in CAD units.
    pub vertices_raw: Vec<Point3<f64>>,
}

/// The CAD-to-world similarity of ABC-NEF: `world = scale * raw + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    /// `1 / max(bbox ranges)`.
    pub scale: f64,
    /// `0.5 - scale * bbox_centre`.
    pub offset: Vector3<f64>,
}

impl Normalization {
    /// Builds the ABC-NEF normalisation from a `stats.json` bbox
    /// `[xmin, ymin, zmin, xmax, ymax, zmax, (ranges...)]`.
    pub fn from_bbox(min: Point3<f64>, max: Point3<f64>) -> Option<Self> {
        let range = max - min;
        let longest = range.x.max(range.y).max(range.z);
        if !(longest.is_finite() && longest > 0.0) {
            return None;
        }
        let scale = 1.0 / longest;
        let centre = nalgebra::center(&min, &max);
        Some(Self {
            scale,
            offset: Vector3::repeat(0.5) - centre.coords * scale,
        })
    }

    /// Maps a point from CAD units to the world frame.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(p.coords * self.scale + self.offset)
    }
}

/// Ground truth of an ABC object.
#[derive(Debug, Clone)]
pub struct AbcGroundTruth {
    /// The ABC id (e.g. `00000006`).
    pub id: String,
    /// The sharp curves only, in file order.
    pub curves: Vec<GtCurve>,
    /// CAD-to-world map.
    pub normalization: Normalization,
}

impl AbcGroundTruth {
    /// Every sharp-curve mesh vertex in the world frame, duplicates kept (the NEF protocol's GT).
    pub fn vertices_world(&self) -> Vec<Point3<f64>> {
        self.curves
            .iter()
            .flat_map(|c| c.vertices_raw.iter().map(|p| self.normalization.apply(p)))
            .collect()
    }

    /// The sharp curves as world-frame polylines.
    pub fn polylines_world(&self) -> Vec<Vec<Point3<f64>>> {
        self.curves
            .iter()
            .map(|c| {
                c.vertices_raw
                    .iter()
                    .map(|p| self.normalization.apply(p))
                    .collect()
            })
            .collect()
    }
}

/// What a ground-truth folder holds.
#[derive(Debug, Clone)]
pub enum GroundTruthSource {
    /// The ABC mesh, features and stats.
    Abc(AbcGroundTruth),
    /// A precomputed world-frame point sample (`sampled_pts_0.005.ply`).
    Points(PathBuf),
    /// Exact curves in our curve JSON, world frame (`curves.json`, synthetic scenes).
    Curves(PathBuf),
}

/// Loads the ground truth found in `dir`: the ABC files when present, else the point file.
///
/// `id` picks the object when the folder holds several; by default it is taken from the
/// feature file's name (the part before the first `_`).
pub fn load_ground_truth(
    dir: impl AsRef<Path>,
    id: Option<&str>,
) -> Result<GroundTruthSource, DataError> {
    let dir = dir.as_ref();
    if !dir.is_dir() {
        return Err(DataError::MissingFolder {
            path: dir.to_path_buf(),
        });
    }
    let has_features = find_by_pattern(dir, "_features_", "yml")?.is_some();
    if has_features {
        return load_abc_ground_truth(dir, id).map(GroundTruthSource::Abc);
    }
    let curves = dir.join(GT_CURVES_FILE);
    if curves.is_file() {
        return Ok(GroundTruthSource::Curves(curves));
    }
    let pts = dir.join(GT_POINTS_FILE);
    if pts.is_file() {
        return Ok(GroundTruthSource::Points(pts));
    }
    Err(DataError::MissingFile {
        path: dir.join("*_features_*.yml"),
        detail: format!(
            "no ground truth here: no ABC mesh/features/stats.json, no {GT_CURVES_FILE}, no {GT_POINTS_FILE}"
        ),
    })
}

/// Loads the ABC ground truth (mesh + features + stats) from `dir`.
pub fn load_abc_ground_truth(
    dir: impl AsRef<Path>,
    id: Option<&str>,
) -> Result<AbcGroundTruth, DataError> {
    let dir = dir.as_ref();
    let features =
        find_by_pattern(dir, "_features_", "yml")?.ok_or_else(|| DataError::MissingFile {
            path: dir.join("*_features_*.yml"),
            detail: "no ABC feature file in the ground-truth folder".into(),
        })?;
    let mesh = find_by_pattern(dir, "_trimesh_", "obj")?.ok_or_else(|| DataError::MissingFile {
        path: dir.join("*_trimesh_*.obj"),
        detail: "no ABC mesh in the ground-truth folder".into(),
    })?;
    let stats = dir.join("stats.json");
    let id = match id {
        Some(id) => id.to_string(),
        None => features
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.split('_').next())
            .unwrap_or_default()
            .to_string(),
    };
    let normalization = read_stats(&stats, &id)?;
    let vertices = read_obj_vertices(&mesh)?;
    let feats = read_features(&features)?;
    let mut curves = Vec::new();
    for (ci, c) in feats.curves.into_iter().enumerate() {
        if !c.sharp {
            continue;
        }
        let mut vertices_raw = Vec::with_capacity(c.vert_indices.len());
        for &vi in &c.vert_indices {
            let v = vertices.get(vi).ok_or_else(|| DataError::Parse {
                path: features.clone(),
                line: None,
                detail: format!(
                    "curve {ci} refers to vertex {vi}, but the mesh {} has {} vertices",
                    mesh.display(),
                    vertices.len()
                ),
            })?;
            vertices_raw.push(*v);
        }
        curves.push(GtCurve {
            kind: c.kind,
            vertices_raw,
        });
    }
    if curves.is_empty() {
        return Err(DataError::Parse {
            path: features,
            line: None,
            detail: "the feature file has no sharp curves".into(),
        });
    }
    Ok(AbcGroundTruth {
        id,
        curves,
        normalization,
    })
}

fn find_by_pattern(dir: &Path, infix: &str, ext: &str) -> Result<Option<PathBuf>, DataError> {
    let entries = fs::read_dir(dir).map_err(|source| DataError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == ext)
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.contains(infix))
        })
        .collect();
    found.sort();
    Ok(found.into_iter().next())
}

#[derive(Deserialize)]
struct StatsEntry {
    bbox: Vec<f64>,
}

fn read_stats(path: &Path, id: &str) -> Result<Normalization, DataError> {
    let text = fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let stats: BTreeMap<String, serde_json::Value> =
        serde_json::from_str(&text).map_err(|e| DataError::Parse {
            path: path.to_path_buf(),
            line: Some(e.line()),
            detail: e.to_string(),
        })?;
    let entry = stats.get(id).ok_or_else(|| DataError::GtIdNotFound {
        path: path.to_path_buf(),
        id: id.to_string(),
        available: stats.keys().cloned().collect::<Vec<_>>().join(", "),
    })?;
    let entry: StatsEntry =
        serde_json::from_value(entry.clone()).map_err(|e| DataError::Parse {
            path: path.to_path_buf(),
            line: None,
            detail: format!("entry {id}: {e}"),
        })?;
    let b = &entry.bbox;
    if b.len() < 6 || b.iter().any(|v| !v.is_finite()) {
        return Err(DataError::Parse {
            path: path.to_path_buf(),
            line: None,
            detail: format!("entry {id}: bbox must hold at least 6 finite numbers"),
        });
    }
    Normalization::from_bbox(Point3::new(b[0], b[1], b[2]), Point3::new(b[3], b[4], b[5]))
        .ok_or_else(|| DataError::Parse {
            path: path.to_path_buf(),
            line: None,
            detail: format!("entry {id}: bbox is degenerate"),
        })
}

/// Reads the `v x y z` lines of a Wavefront OBJ file.
pub fn read_obj_vertices(path: impl AsRef<Path>) -> Result<Vec<Point3<f64>>, DataError> {
    let path = path.as_ref();
    let text = fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let mut it = line.split_ascii_whitespace();
        if it.next() != Some("v") {
            continue;
        }
        let mut xyz = [0.0; 3];
        for c in &mut xyz {
            let tok = it.next().ok_or_else(|| DataError::Parse {
                path: path.to_path_buf(),
                line: Some(ln + 1),
                detail: "vertex line with fewer than 3 coordinates".into(),
            })?;
            *c = tok
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| DataError::Parse {
                    path: path.to_path_buf(),
                    line: Some(ln + 1),
                    detail: format!("bad vertex coordinate {tok:?}"),
                })?;
        }
        out.push(Point3::from(xyz));
    }
    if out.is_empty() {
        return Err(DataError::Parse {
            path: path.to_path_buf(),
            line: None,
            detail: "the mesh has no vertices".into(),
        });
    }
    Ok(out)
}

#[derive(Deserialize)]
struct FeatureFile {
    #[serde(default)]
    curves: Vec<FeatureCurve>,
}

#[derive(Deserialize)]
struct FeatureCurve {
    #[serde(rename = "type", default)]
    kind: String,
    #[serde(default)]
    sharp: bool,
    #[serde(default)]
    vert_indices: Vec<usize>,
}

fn read_features(path: &Path) -> Result<FeatureFile, DataError> {
    let text = fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_yaml_ng::from_str(&text).map_err(|e| DataError::Parse {
        path: path.to_path_buf(),
        line: e.location().map(|l| l.line()),
        detail: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_gt(dir: &Path, yml: &str, stats: &str) {
        fs::write(
            dir.join("00000001_abc_trimesh_000.obj"),
            "v 0 0 0\nv 2 0 0\nv 2 1 0\nv 0 1 0.5\nf 1 2 3\n",
        )
        .unwrap();
        fs::write(dir.join("00000001_abc_features_000.yml"), yml).unwrap();
        fs::write(dir.join("stats.json"), stats).unwrap();
    }

    const YML: &str = "curves:\n- type: Line\n  sharp: true\n  vert_indices: [0, 1]\n- type: Line\n  sharp: false\n  vert_indices: [1, 2]\n- type: Circle\n  sharp: true\n  vert_indices: [2, 3, 0]\n";
    const STATS: &str = r#"{"00000001": {"bbox": [0, 0, 0, 2, 1, 0.5, 2, 1, 0.5]}}"#;

    #[test]
    fn loads_sharp_curves_and_normalises() {
        let d = tempfile::tempdir().unwrap();
        write_gt(d.path(), YML, STATS);
        let GroundTruthSource::Abc(gt) = load_ground_truth(d.path(), None).unwrap() else {
            panic!("expected ABC ground truth");
        };
        assert_eq!(gt.id, "00000001");
        assert_eq!(gt.curves.len(), 2);
        assert_eq!(gt.curves[1].kind, "Circle");
        // scale 1/2, centre (1, 0.5, 0.25) -> offset (0, 0.25, 0.375)
        assert_eq!(gt.normalization.scale, 0.5);
        let w = gt.vertices_world();
        assert_eq!(w.len(), 5);
        assert_eq!(w[0], Point3::new(0.0, 0.25, 0.375));
        assert_eq!(w[1], Point3::new(1.0, 0.25, 0.375));
        assert_eq!(w[3], Point3::new(0.0, 0.75, 0.625));
    }

    #[test]
    fn id_absent_from_stats_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        write_gt(d.path(), YML, r#"{"00000099": {"bbox": [0,0,0,1,1,1]}}"#);
        let err = load_ground_truth(d.path(), None).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, DataError::GtIdNotFound { .. }), "{msg}");
        assert!(
            msg.contains("stats.json") && msg.contains("00000001"),
            "{msg}"
        );
    }

    #[test]
    fn malformed_yaml_names_the_file() {
        let d = tempfile::tempdir().unwrap();
        write_gt(
            d.path(),
            "curves: [ {type: Line, sharp: true, vert_indices: [0, 1",
            STATS,
        );
        let err = load_ground_truth(d.path(), None).unwrap_err();
        assert!(matches!(err, DataError::Parse { .. }));
        assert!(err.to_string().contains("features_000.yml"), "{err}");
    }

    #[test]
    fn out_of_range_vertex_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        write_gt(
            d.path(),
            "curves:\n- type: Line\n  sharp: true\n  vert_indices: [0, 9]\n",
            STATS,
        );
        let err = load_ground_truth(d.path(), None).unwrap_err();
        assert!(err.to_string().contains("vertex 9"), "{err}");
    }

    #[test]
    fn malformed_obj_names_line() {
        let d = tempfile::tempdir().unwrap();
        write_gt(d.path(), YML, STATS);
        fs::write(
            d.path().join("00000001_abc_trimesh_000.obj"),
            "v 0 0 0\nv 1 x 0\n",
        )
        .unwrap();
        let err = load_ground_truth(d.path(), None).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("trimesh_000.obj") && msg.contains('2'),
            "{msg}"
        );
    }

    #[test]
    fn missing_folder_and_empty_folder() {
        let d = tempfile::tempdir().unwrap();
        let missing = d.path().join("nope");
        assert!(matches!(
            load_ground_truth(&missing, None),
            Err(DataError::MissingFolder { .. })
        ));
        assert!(matches!(
            load_ground_truth(d.path(), None),
            Err(DataError::MissingFile { .. })
        ));
    }

    #[test]
    fn points_file_is_found_without_mesh() {
        let d = tempfile::tempdir().unwrap();
        fs::write(d.path().join(GT_POINTS_FILE), "ply\n").unwrap();
        assert!(matches!(
            load_ground_truth(d.path(), None).unwrap(),
            GroundTruthSource::Points(_)
        ));
    }
}
