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
use serde::{Deserialize, Serialize};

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
    /// The mesh, or the features file alone.
    pub source: GtSource,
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

/// Where a ground truth came from (`report.json` and `nef eval --json` say which).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtSource {
    /// The ABC mesh with the features file: the sharp curves' mesh vertices.
    Mesh,
    /// The features file alone: each sharp curve evaluated at its `vert_parameters`, which
    /// gives the mesh's vertices (to the 6 decimals ABC's OBJ files print).
    YmlParametric,
    /// Exact curves in our curve JSON (synthetic scenes).
    Curves,
    /// A precomputed point sample (`sampled_pts_*.ply`, world frame), used as it is by both
    /// protocols.
    SampledPoints,
}

/// What a ground-truth folder holds.
#[derive(Debug, Clone)]
pub enum GroundTruthSource {
    /// ABC sharp curves, from the mesh or from the features file alone.
    Abc(AbcGroundTruth),
    /// A precomputed world-frame point sample (`sampled_pts_0.005.ply`).
    Points(PathBuf),
    /// Exact curves in our curve JSON, world frame (`curves.json`, synthetic scenes).
    Curves(PathBuf),
}

impl GroundTruthSource {
    /// Which kind of ground truth it is.
    pub fn source(&self) -> GtSource {
        match self {
            GroundTruthSource::Abc(gt) => gt.source,
            GroundTruthSource::Points(_) => GtSource::SampledPoints,
            GroundTruthSource::Curves(_) => GtSource::Curves,
        }
    }
}

/// Loads the ground truth found in `dir`, from the first source that reads, in this order:
/// the ABC mesh with the features file and `stats.json`; the features file and `stats.json`
/// alone (curves evaluated at their `vert_parameters`); our `curves.json`;
/// `sampled_pts_*.ply`. A source whose files are there but cannot be read is reported as a
/// warning and the next is tried; the error lists every failure when none reads.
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
    let mut failures: Vec<DataError> = Vec::new();
    let features = find_by_pattern(dir, "features", "yml")?;
    if let Some(features) = &features {
        match AbcBase::read(dir, features, id) {
            Ok(base) => {
                if let Some(mesh) = find_by_pattern(dir, "_trimesh_", "obj")? {
                    match mesh_curves(features, &mesh, &base.sharp) {
                        Ok(curves) => {
                            return Ok(GroundTruthSource::Abc(
                                base.into_gt(curves, GtSource::Mesh),
                            ));
                        }
                        Err(e) => {
                            tracing::warn!(
                                "ground truth: the mesh is unusable ({e}); evaluating the features file instead"
                            );
                            failures.push(e);
                        }
                    }
                }
                match crate::features::evaluate_sharp_curves(features, &base.sharp) {
                    Ok(curves) => {
                        return Ok(GroundTruthSource::Abc(
                            base.into_gt(curves, GtSource::YmlParametric),
                        ));
                    }
                    Err(e) => failures.push(e),
                }
            }
            Err(e) => failures.push(e),
        }
    }
    let curves = dir.join(GT_CURVES_FILE);
    if curves.is_file() {
        return Ok(GroundTruthSource::Curves(curves));
    }
    if let Some(pts) = sampled_points_file(dir)? {
        return Ok(GroundTruthSource::Points(pts));
    }
    if failures.len() == 1 {
        return Err(failures.remove(0));
    }
    Err(DataError::MissingFile {
        path: dir.join("*_features_*.yml"),
        detail: if failures.is_empty() {
            format!(
                "no ground truth here: no ABC features file with stats.json, no {GT_CURVES_FILE}, \
                 no sampled_pts_*.ply"
            )
        } else {
            let why: Vec<String> = failures.iter().map(ToString::to_string).collect();
            format!("no ground truth could be read: {}", why.join("; "))
        },
    })
}

/// `sampled_pts_*.ply` in `dir`, preferring [`GT_POINTS_FILE`].
fn sampled_points_file(dir: &Path) -> Result<Option<PathBuf>, DataError> {
    let exact = dir.join(GT_POINTS_FILE);
    if exact.is_file() {
        return Ok(Some(exact));
    }
    find_by_pattern(dir, "sampled_pts", "ply")
}

/// Loads the ABC ground truth from `dir`: from the mesh when there is one (with the features
/// file and `stats.json`), else from the features file alone.
pub fn load_abc_ground_truth(
    dir: impl AsRef<Path>,
    id: Option<&str>,
) -> Result<AbcGroundTruth, DataError> {
    let dir = dir.as_ref();
    let features =
        find_by_pattern(dir, "features", "yml")?.ok_or_else(|| DataError::MissingFile {
            path: dir.join("*_features_*.yml"),
            detail: "no ABC feature file in the ground-truth folder".into(),
        })?;
    let mesh = find_by_pattern(dir, "_trimesh_", "obj")?;
    load_abc(dir, &features, mesh.as_deref(), id)
}

/// What the mesh and the features-only paths share: the id, the normalisation and the
/// sharp curves of the features file.
struct AbcBase {
    id: String,
    normalization: Normalization,
    sharp: Vec<(usize, FeatureCurve)>,
}

impl AbcBase {
    fn read(dir: &Path, features: &Path, id: Option<&str>) -> Result<Self, DataError> {
        let id = match id {
            Some(id) => id.to_string(),
            None => features
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.split('_').next())
                .unwrap_or_default()
                .to_string(),
        };
        let normalization = read_stats(&stats_file(dir)?, &id)?;
        let sharp: Vec<(usize, FeatureCurve)> = read_features(features)?
            .curves
            .into_iter()
            .enumerate()
            .filter(|(_, c)| c.sharp)
            .collect();
        if sharp.is_empty() {
            return Err(DataError::Parse {
                path: features.to_path_buf(),
                line: None,
                detail: "the feature file has no sharp curves".into(),
            });
        }
        Ok(Self {
            id,
            normalization,
            sharp,
        })
    }

    fn into_gt(self, curves: Vec<GtCurve>, source: GtSource) -> AbcGroundTruth {
        AbcGroundTruth {
            id: self.id,
            curves,
            normalization: self.normalization,
            source,
        }
    }
}

/// The ABC ground truth from a features file, with the mesh's vertices or, without a mesh,
/// the curves evaluated at their `vert_parameters`.
fn load_abc(
    dir: &Path,
    features: &Path,
    mesh: Option<&Path>,
    id: Option<&str>,
) -> Result<AbcGroundTruth, DataError> {
    let base = AbcBase::read(dir, features, id)?;
    Ok(match mesh {
        Some(mesh) => {
            let curves = mesh_curves(features, mesh, &base.sharp)?;
            base.into_gt(curves, GtSource::Mesh)
        }
        None => {
            let curves = crate::features::evaluate_sharp_curves(features, &base.sharp)?;
            base.into_gt(curves, GtSource::YmlParametric)
        }
    })
}

/// `stats.json` in `dir`, else the first `*stats*.json` (ABC's `chunk_0000_stats.json`).
fn stats_file(dir: &Path) -> Result<PathBuf, DataError> {
    let exact = dir.join("stats.json");
    if exact.is_file() {
        return Ok(exact);
    }
    Ok(find_by_pattern(dir, "stats", "json")?.unwrap_or(exact))
}

/// The sharp curves' vertices, read from the mesh.
fn mesh_curves(
    features: &Path,
    mesh: &Path,
    sharp: &[(usize, FeatureCurve)],
) -> Result<Vec<GtCurve>, DataError> {
    let vertices = read_obj_vertices(mesh)?;
    let mut curves = Vec::with_capacity(sharp.len());
    for (ci, c) in sharp {
        let mut vertices_raw = Vec::with_capacity(c.vert_indices.len());
        for &vi in &c.vert_indices {
            let v = vertices.get(vi).ok_or_else(|| DataError::Parse {
                path: features.to_path_buf(),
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
            kind: c.kind.clone(),
            vertices_raw,
        });
    }
    Ok(curves)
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
    parse_obj_vertices(&text, path)
}

/// The `v x y z` lines of OBJ text; `path` names it in errors.
pub fn parse_obj_vertices(text: &str, path: &Path) -> Result<Vec<Point3<f64>>, DataError> {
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

/// One curve of an ABC features file: its type, whether it is sharp, its mesh vertices and
/// their curve parameters, and the parameters of its type (each present for some types).
#[derive(Debug, Clone, Default, Deserialize)]
pub(crate) struct FeatureCurve {
    #[serde(rename = "type", default)]
    pub kind: String,
    #[serde(default)]
    pub sharp: bool,
    #[serde(default)]
    pub vert_indices: Vec<usize>,
    #[serde(default)]
    pub vert_parameters: Vec<f64>,
    pub location: Option<[f64; 3]>,
    pub direction: Option<[f64; 3]>,
    pub radius: Option<f64>,
    pub x_axis: Option<[f64; 3]>,
    pub y_axis: Option<[f64; 3]>,
    pub focus1: Option<[f64; 3]>,
    pub focus2: Option<[f64; 3]>,
    pub maj_radius: Option<f64>,
    pub min_radius: Option<f64>,
    pub degree: Option<usize>,
    pub poles: Option<Vec<[f64; 3]>>,
    pub knots: Option<Vec<f64>>,
    pub weights: Option<Vec<f64>>,
    #[serde(default)]
    pub rational: bool,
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
