#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod nvs;
mod topology;

use std::collections::HashMap;
use std::path::Path;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::Point3;
use nef_cloud::Frame;
use nef_curves::{Curve, CurveSet};
pub use nef_data::gt::GtSource;
use nef_data::gt::{AbcGroundTruth, GroundTruthSource};
use rayon::prelude::*;
use serde::ser::SerializeMap;
use serde::{Deserialize, Serialize};
pub use topology::{GtGraph, TOPOLOGY_THRESHOLD, TopologyMetrics, topology_metrics};

/// Errors of the evaluation crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Loading the ground truth failed.
    #[error(transparent)]
    Data(#[from] nef_data::DataError),
    /// Reading a GT point file failed.
    #[error(transparent)]
    Cloud(#[from] nef_cloud::CloudError),
    /// Reading GT curves failed.
    #[error(transparent)]
    Curves(#[from] nef_curves::CurveError),
    /// The ground truth holds no points.
    #[error("the ground truth in {path} holds no points")]
    EmptyGroundTruth {
        /// The GT folder.
        path: std::path::PathBuf,
    },
    /// A novel-view scene lacks views or masks the protocol needs.
    #[error("{}: {detail}", .dir.display())]
    Scene {
        /// The folder (or file) at fault.
        dir: std::path::PathBuf,
        /// What is missing or wrong.
        detail: String,
    },
    /// The renders cannot be matched to the test views.
    #[error("renders in {}: {detail}", .dir.display())]
    Renders {
        /// The renders folder.
        dir: std::path::PathBuf,
        /// Why no match was made.
        detail: String,
    },
    /// A render is not of its ground truth's size.
    #[error("{}: {detail}", .path.display())]
    RenderSize {
        /// The render file.
        path: std::path::PathBuf,
        /// The two sizes.
        detail: String,
    },
    /// A render file is not an image the metrics take.
    #[error("{}: {detail}", .path.display())]
    Render {
        /// The render file.
        path: std::path::PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// An image built in code has the wrong number of pixels.
    #[error("invalid image: {detail}")]
    InvalidImage {
        /// What is wrong.
        detail: String,
    },
}

/// Loads the ground truth of a scene from its GT folder (ABC files, our curve JSON, or a
/// world-frame point file) into both protocols' point sets.
pub fn load_ground_truth(
    gt_dir: impl AsRef<Path>,
    id: Option<&str>,
) -> Result<GroundTruth, EvalError> {
    let gt_dir = gt_dir.as_ref();
    let gt = match nef_data::gt::load_ground_truth(gt_dir, id)? {
        GroundTruthSource::Abc(abc) => GroundTruth::from_abc(&abc),
        GroundTruthSource::Curves(path) => GroundTruth::from_curves(&CurveSet::read_json(&path)?),
        GroundTruthSource::Points(path) => {
            GroundTruth::from_points(nef_cloud::read_ply(&path, Frame::World)?.points)
        }
    };

    if gt.nef.is_empty() || gt.strict.is_empty() {
        return Err(EvalError::EmptyGroundTruth {
            path: gt_dir.to_path_buf(),
        });
    }
    Ok(gt)
}

/// Samples per predicted curve in the NEF protocol (uniform in t).
pub const NEF_SAMPLES_PER_CURVE: usize = 500;
/// Voxel size of the NEF protocol's averaging grid.
pub const NEF_VOXEL: f64 = 1.0 / 64.0;
/// Match threshold of the NEF protocol.
pub const NEF_THRESHOLD: f64 = 0.02;
/// Arc-length spacing of the strict protocol's samples (world units for predictions, CAD
/// units for ABC ground truth).
pub const STRICT_SPACING: f64 = 0.005;
/// Cells per axis of the strict protocol's averaging grid over [-1, 1]^3.
pub const STRICT_GRID: usize = 256;
/// Thresholds of the strict protocol.
pub const STRICT_THRESHOLDS: [f64; 3] = [0.005, 0.01, 0.02];

/// Which protocols to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocols {
    /// The NEF protocol only.
    Nef,
    /// The strict protocol only.
    Strict,
    /// Both.
    Both,
}

impl Protocols {
    fn nef(self) -> bool {
        matches!(self, Self::Nef | Self::Both)
    }
    fn strict(self) -> bool {
        matches!(self, Self::Strict | Self::Both)
    }
}

/// Ground-truth points for both protocols, in the world frame.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    /// NEF protocol GT: for ABC objects the raw normalised sharp-curve mesh vertices.
    pub nef: Vec<Point3<f64>>,
    /// Strict protocol GT: the densely resampled curves.
    pub strict: Vec<Point3<f64>>,
    /// The wireframe graph, when the GT has curves (not for point GT).
    pub graph: Option<GtGraph>,
    /// Where it came from.
    pub source: GtSource,
}

impl GroundTruth {
    /// From ABC ground truth, exactly as the two protocols define it.
    pub fn from_abc(gt: &AbcGroundTruth) -> Self {
        let nef = gt.vertices_world();
        let mut strict = Vec::new();
        for c in &gt.curves {
            for w in c.vertices_raw.windows(2) {
                let (a, b) = (w[0], w[1]);
                let n = ((b - a).norm() / STRICT_SPACING).floor() as usize;
                for k in 0..n {
                    let t = linspace_at(k, n);
                    let p = Point3::from(a.coords * t + b.coords * (1.0 - t));
                    strict.push(gt.normalization.apply(&p));
                }
            }
        }
        Self {
            nef,
            strict,
            graph: Some(GtGraph::from_polylines(&gt.polylines_world())),
            source: gt.source,
        }
    }

    /// From exact curves in the world frame (synthetic scenes): both protocols use samples
    /// every [`STRICT_SPACING`] of arc length.
    pub fn from_curves(set: &CurveSet) -> Self {
        let pts: Vec<Point3<f64>> = set
            .curves
            .iter()
            .flat_map(|c| c.sample_arc_length(STRICT_SPACING))
            .collect();
        let polylines: Vec<Vec<Point3<f64>>> = set
            .curves
            .iter()
            .map(|c| match c {
                Curve::Line { start, end } => vec![*start, *end],
                Curve::Polyline { points } => points.clone(),
                other => other.sample_arc_length(STRICT_SPACING / 5.0),
            })
            .collect();
        Self {
            nef: pts.clone(),
            strict: pts,
            graph: Some(GtGraph::from_polylines(&polylines)),
            source: GtSource::Curves,
        }
    }

    /// From a precomputed world-frame point sample, used for both protocols.
    pub fn from_points(points: Vec<Point3<f64>>) -> Self {
        Self {
            nef: points.clone(),
            strict: points,
            graph: None,
            source: GtSource::SampledPoints,
        }
    }
}

/// `numpy.linspace(0, 1, n)[k]`.
fn linspace_at(k: usize, n: usize) -> f64 {
    if n <= 1 {
        0.0
    } else {
        k as f64 / (n - 1) as f64
    }
}

/// A static k-d tree over a point set for nearest-neighbour distances.
#[derive(Debug)]
pub struct NearestIndex {
    tree: ImmutableKdTree<f64, u32, 3, 32>,
    len: usize,
}

impl NearestIndex {
    /// Builds the index.
    pub fn new(points: &[Point3<f64>]) -> Self {
        let raw: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        Self {
            tree: ImmutableKdTree::new_from_slice(&raw),
            len: points.len(),
        }
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the index is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Distance from `q` to its nearest indexed point (infinite when the index is empty).
    pub fn distance(&self, q: &Point3<f64>) -> f64 {
        if self.len == 0 {
            return f64::INFINITY;
        }
        self.tree
            .nearest_one::<SquaredEuclidean>(&[q.x, q.y, q.z])
            .distance
            .sqrt()
    }

    /// Nearest distances of all `queries`, in parallel, into `out` (resized to fit).
    pub fn distances_into(&self, queries: &[Point3<f64>], out: &mut Vec<f64>) {
        out.clear();
        out.resize(queries.len(), 0.0);
        out.par_iter_mut()
            .zip(queries.par_iter())
            .with_min_len(256)
            .for_each(|(d, q)| *d = self.distance(q));
    }

    /// Nearest distances of all `queries`, in parallel.
    pub fn distances(&self, queries: &[Point3<f64>]) -> Vec<f64> {
        let mut out = Vec::new();
        self.distances_into(queries, &mut out);
        out
    }
}

/// Replaces the points of each voxel by their mean. The grid has cell `size` and its origin at
/// `origin`; the output order is that of the first point seen in each voxel.
pub fn voxel_average(points: &[Point3<f64>], origin: Point3<f64>, size: f64) -> Vec<Point3<f64>> {
    let mut cells: HashMap<[i64; 3], (usize, usize)> = HashMap::with_capacity(points.len());
    let mut sums: Vec<([f64; 3], usize)> = Vec::new();
    for p in points {
        let key = [
            ((p.x - origin.x) / size).floor() as i64,
            ((p.y - origin.y) / size).floor() as i64,
            ((p.z - origin.z) / size).floor() as i64,
        ];
        let slot = cells.entry(key).or_insert_with(|| {
            sums.push(([0.0; 3], 0));
            (sums.len() - 1, 0)
        });
        let s = &mut sums[slot.0];
        s.0[0] += p.x;
        s.0[1] += p.y;
        s.0[2] += p.z;
        s.1 += 1;
    }
    sums.into_iter()
        .map(|(s, n)| {
            let n = n as f64;
            Point3::new(s[0] / n, s[1] / n, s[2] / n)
        })
        .collect()
}

/// The NEF protocol's averaging: voxel 1/64 with the origin at `min(points) - 1/128`.
pub fn nef_downsample(points: &[Point3<f64>]) -> Vec<Point3<f64>> {
    let Some(first) = points.first() else {
        return Vec::new();
    };
    let min = points.iter().fold(*first, |m, p| m.inf(p));
    let origin = min - nalgebra::Vector3::repeat(NEF_VOXEL / 2.0);
    voxel_average(points, origin, NEF_VOXEL)
}

/// The strict protocol's averaging: a 256^3 grid over [-1, 1]^3.
pub fn strict_downsample(points: &[Point3<f64>]) -> Vec<Point3<f64>> {
    voxel_average(
        points,
        Point3::new(-1.0, -1.0, -1.0),
        2.0 / STRICT_GRID as f64,
    )
}

/// NEF protocol samples of a curve set: 500 uniform-t points per curve (before averaging).
pub fn sample_curves_nef(set: &CurveSet) -> Vec<Point3<f64>> {
    set.curves
        .iter()
        .flat_map(|c| c.sample_uniform_t(NEF_SAMPLES_PER_CURVE))
        .collect()
}

/// Strict protocol samples of a curve set: `floor(L / 0.005)` uniform-t points per curve of
/// arc length `L` (before averaging).
pub fn sample_curves_strict(set: &CurveSet) -> Vec<Point3<f64>> {
    set.curves
        .iter()
        .flat_map(|c| {
            let n = (c.arc_length() / STRICT_SPACING).floor();
            let n = if n.is_finite() && n > 0.0 {
                n as usize
            } else {
                0
            };
            c.sample_uniform_t(n)
        })
        .collect()
}

/// Scores of the NEF protocol (fractions; distances in world units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NefMetrics {
    /// Mean pred->GT plus mean GT->pred nearest distance.
    pub chamfer: f64,
    /// Share of predicted points within 0.02 of the GT.
    pub precision: f64,
    /// Share of GT points within 0.02 of the prediction.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub fscore: f64,
    /// `min(cp, cg) / (n_pred + n_gt - max(cp, cg))`.
    pub iou: f64,
    /// Predicted points after averaging.
    pub n_pred: usize,
    /// GT points.
    pub n_gt: usize,
}

/// Precision / recall / F / IoU at one threshold (percent).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdMetrics {
    /// The distance threshold (world units).
    pub threshold: f64,
    /// Percent of predicted points within the threshold.
    pub precision: f64,
    /// Percent of GT points within the threshold.
    pub recall: f64,
    /// Harmonic mean, percent.
    pub fscore: f64,
    /// IoU, percent.
    pub iou: f64,
}

/// Scores of the strict protocol (accuracy and completeness ×1000, the rest in percent).
#[derive(Debug, Clone, PartialEq)]
pub struct StrictMetrics {
    /// Mean pred->GT distance ×1000.
    pub accuracy: f64,
    /// Mean GT->pred distance ×1000.
    pub completeness: f64,
    /// One entry per threshold of [`STRICT_THRESHOLDS`].
    pub thresholds: Vec<ThresholdMetrics>,
    /// Predicted points after averaging.
    pub n_pred: usize,
    /// GT points.
    pub n_gt: usize,
}

impl StrictMetrics {
    fn at(&self, threshold: f64) -> Option<&ThresholdMetrics> {
        self.thresholds
            .iter()
            .find(|t| (t.threshold - threshold).abs() < 1e-12)
    }
    /// F-score (percent) at a threshold.
    pub fn fscore(&self, threshold: f64) -> Option<f64> {
        self.at(threshold).map(|t| t.fscore)
    }
    /// Precision (percent) at a threshold.
    pub fn precision(&self, threshold: f64) -> Option<f64> {
        self.at(threshold).map(|t| t.precision)
    }
    /// Recall (percent) at a threshold.
    pub fn recall(&self, threshold: f64) -> Option<f64> {
        self.at(threshold).map(|t| t.recall)
    }
}

/// Flat keys: `accuracy`, `completeness`, `precision_0.005`, `recall_0.005`, `fscore_0.005`,
/// `iou_0.005`, ... , `n_pred`, `n_gt`.
impl Serialize for StrictMetrics {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(4 + 4 * self.thresholds.len()))?;
        m.serialize_entry("accuracy", &self.accuracy)?;
        m.serialize_entry("completeness", &self.completeness)?;
        for t in &self.thresholds {
            let k = format_threshold(t.threshold);
            m.serialize_entry(&format!("precision_{k}"), &t.precision)?;
            m.serialize_entry(&format!("recall_{k}"), &t.recall)?;
            m.serialize_entry(&format!("fscore_{k}"), &t.fscore)?;
            m.serialize_entry(&format!("iou_{k}"), &t.iou)?;
        }
        m.serialize_entry("n_pred", &self.n_pred)?;
        m.serialize_entry("n_gt", &self.n_gt)?;
        m.end()
    }
}

/// Reads the flat keys back (every `*_T` key group becomes one threshold; a `null`, which is
/// how JSON writes NaN, reads as NaN).
impl<'de> Deserialize<'de> for StrictMetrics {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let map = std::collections::BTreeMap::<String, Option<f64>>::deserialize(d)?;
        let get = |k: &str| -> Result<f64, D::Error> {
            match map.get(k) {
                Some(v) => Ok(v.unwrap_or(f64::NAN)),
                None => Err(D::Error::missing_field("strict metric key")),
            }
        };
        let count = |k: &str| -> Result<usize, D::Error> {
            let v = get(k)?;
            if v.is_finite() && v >= 0.0 && v.fract() == 0.0 {
                Ok(v as usize)
            } else {
                Err(D::Error::custom(format!("{k} must be a count, got {v}")))
            }
        };
        let mut thresholds: Vec<ThresholdMetrics> = Vec::new();
        for key in map.keys() {
            let Some(t) = key.strip_prefix("fscore_") else {
                continue;
            };
            let threshold: f64 = t
                .parse()
                .map_err(|_| D::Error::custom(format!("bad threshold in key {key:?}")))?;
            thresholds.push(ThresholdMetrics {
                threshold,
                precision: get(&format!("precision_{t}"))?,
                recall: get(&format!("recall_{t}"))?,
                fscore: get(key)?,
                iou: get(&format!("iou_{t}"))?,
            });
        }
        thresholds.sort_by(|a, b| a.threshold.total_cmp(&b.threshold));
        Ok(StrictMetrics {
            accuracy: get("accuracy")?,
            completeness: get("completeness")?,
            thresholds,
            n_pred: count("n_pred")?,
            n_gt: count("n_gt")?,
        })
    }
}

/// `0.005` -> `"0.005"`, `0.01` -> `"0.01"`.
pub fn format_threshold(t: f64) -> String {
    let s = format!("{t:.6}");
    let s = s.trim_end_matches('0');
    s.trim_end_matches('.').to_string()
}

/// The result of evaluating one prediction.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// NEF protocol scores, when run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nef: Option<NefMetrics>,
    /// Which ground truth was scored against.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_source: Option<GtSource>,
    /// Strict protocol scores, when run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strict: Option<StrictMetrics>,
    /// The wireframe graph's scores, for curves against GT that has curves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topology: Option<TopologyMetrics>,
}

/// Counts within a threshold, both directions, from precomputed nearest distances.
struct Matched {
    cp: usize,
    cg: usize,
}

fn matched(d_pred: &[f64], d_gt: &[f64], thr: f64) -> Matched {
    Matched {
        cp: d_pred.iter().filter(|&&d| d < thr).count(),
        cg: d_gt.iter().filter(|&&d| d < thr).count(),
    }
}

fn harmonic(p: f64, r: f64) -> f64 {
    if p + r > 0.0 {
        2.0 * p * r / (p + r)
    } else {
        0.0
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn iou(m: &Matched, n_pred: usize, n_gt: usize) -> f64 {
    let denom = (n_pred + n_gt) as f64 - m.cp.max(m.cg) as f64;
    if denom > 0.0 {
        m.cp.min(m.cg) as f64 / denom
    } else {
        0.0
    }
}

/// Both directions' nearest distances between two point sets.
pub fn bidirectional_distances(pred: &[Point3<f64>], gt: &[Point3<f64>]) -> (Vec<f64>, Vec<f64>) {
    let (d_pred, d_gt) = rayon::join(
        || NearestIndex::new(gt).distances(pred),
        || NearestIndex::new(pred).distances(gt),
    );
    (d_pred, d_gt)
}

/// NEF protocol metrics of already-averaged predicted points against the GT points.
pub fn nef_metrics(pred: &[Point3<f64>], gt: &[Point3<f64>]) -> NefMetrics {
    let (d_pred, d_gt) = bidirectional_distances(pred, gt);
    let m = matched(&d_pred, &d_gt, NEF_THRESHOLD);
    let precision = ratio(m.cp, pred.len());
    let recall = ratio(m.cg, gt.len());
    NefMetrics {
        chamfer: mean(&d_pred) + mean(&d_gt),
        precision,
        recall,
        fscore: harmonic(precision, recall),
        iou: iou(&m, pred.len(), gt.len()),
        n_pred: pred.len(),
        n_gt: gt.len(),
    }
}

/// Strict protocol metrics of already-averaged predicted points against the GT points.
pub fn strict_metrics(pred: &[Point3<f64>], gt: &[Point3<f64>]) -> StrictMetrics {
    let (d_pred, d_gt) = bidirectional_distances(pred, gt);
    let thresholds = STRICT_THRESHOLDS
        .iter()
        .map(|&thr| {
            let m = matched(&d_pred, &d_gt, thr);
            let precision = 100.0 * ratio(m.cp, pred.len());
            let recall = 100.0 * ratio(m.cg, gt.len());
            ThresholdMetrics {
                threshold: thr,
                precision,
                recall,
                fscore: harmonic(precision, recall),
                iou: 100.0 * iou(&m, pred.len(), gt.len()),
            }
        })
        .collect();
    StrictMetrics {
        accuracy: 1000.0 * mean(&d_pred),
        completeness: 1000.0 * mean(&d_gt),
        thresholds,
        n_pred: pred.len(),
        n_gt: gt.len(),
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// Evaluates a curve set with the chosen protocols.
pub fn evaluate_curves(set: &CurveSet, gt: &GroundTruth, protocols: Protocols) -> Evaluation {
    let ((nef, strict), topology) = rayon::join(
        || {
            rayon::join(
                || {
                    protocols
                        .nef()
                        .then(|| nef_metrics(&nef_downsample(&sample_curves_nef(set)), &gt.nef))
                },
                || {
                    protocols.strict().then(|| {
                        strict_metrics(&strict_downsample(&sample_curves_strict(set)), &gt.strict)
                    })
                },
            )
        },
        || gt.graph.as_ref().map(|g| topology_metrics(set, g)),
    );
    Evaluation {
        nef,
        gt_source: Some(gt.source),
        strict,
        topology,
    }
}

/// Evaluates a raw point cloud (world frame) with the chosen protocols; each protocol
/// averages the points on its own grid first.
pub fn evaluate_points(
    points: &[Point3<f64>],
    gt: &GroundTruth,
    protocols: Protocols,
) -> Evaluation {
    let (nef, strict) = rayon::join(
        || {
            protocols
                .nef()
                .then(|| nef_metrics(&nef_downsample(points), &gt.nef))
        },
        || {
            protocols
                .strict()
                .then(|| strict_metrics(&strict_downsample(points), &gt.strict))
        },
    );
    Evaluation {
        nef,
        gt_source: Some(gt.source),
        strict,
        topology: None,
    }
}

/// Where a prediction fails the NEF protocol: its (averaged) points farther than
/// [`NEF_THRESHOLD`] from the GT, and the GT points farther than that from it, each with its
/// distance. These are the points that cost precision and recall.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NefMisses {
    /// Predicted points with no GT point within the threshold, and their distances.
    pub far_predictions: Vec<(Point3<f64>, f64)>,
    /// GT points with no predicted point within the threshold, and their distances.
    pub missed_gt: Vec<(Point3<f64>, f64)>,
}

/// The NEF protocol's misses of already-averaged predicted points.
pub fn nef_misses(pred: &[Point3<f64>], gt: &[Point3<f64>]) -> NefMisses {
    let (d_pred, d_gt) = bidirectional_distances(pred, gt);
    let far = |pts: &[Point3<f64>], d: &[f64]| -> Vec<(Point3<f64>, f64)> {
        pts.iter()
            .zip(d)
            .filter(|(_, d)| **d > NEF_THRESHOLD)
            .map(|(p, d)| (*p, *d))
            .collect()
    };
    NefMisses {
        far_predictions: far(pred, &d_pred),
        missed_gt: far(gt, &d_gt),
    }
}

/// The NEF protocol's misses of a curve set (sampled and averaged as the protocol does).
pub fn nef_misses_of_curves(set: &CurveSet, gt: &GroundTruth) -> NefMisses {
    nef_misses(&nef_downsample(&sample_curves_nef(set)), &gt.nef)
}

/// The NEF protocol's misses of a raw point cloud (averaged as the protocol does).
pub fn nef_misses_of_points(points: &[Point3<f64>], gt: &GroundTruth) -> NefMisses {
    nef_misses(&nef_downsample(points), &gt.nef)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn misses_name_the_far_points_on_both_sides() {
        let gt = [p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0)];
        let pred = [p(0.0, 0.01, 0.0), p(0.0, 0.5, 0.0)];
        let m = nef_misses(&pred, &gt);
        assert_eq!(m.far_predictions.len(), 1);
        assert_eq!(m.far_predictions[0].0, pred[1]);
        assert!((m.far_predictions[0].1 - 0.5).abs() < 1e-12);
        assert_eq!(m.missed_gt.len(), 1);
        assert_eq!(m.missed_gt[0].0, gt[1]);
        // Their counts are what precision and recall lose.
        let metrics = nef_metrics(&pred, &gt);
        assert_eq!(metrics.precision, 0.5);
        assert_eq!(metrics.recall, 0.5);
        assert_eq!(nef_misses(&gt, &gt), NefMisses::default());
    }

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    #[test]
    fn nef_metrics_on_hand_made_sets() {
        // pred: two points, one on the GT and one 0.1 away; GT: two points.
        let pred = [p(0.0, 0.0, 0.0), p(0.0, 0.1, 0.0)];
        let gt = [p(0.0, 0.0, 0.0), p(0.01, 0.0, 0.0)];
        let m = nef_metrics(&pred, &gt);
        // pred->gt: 0, 0.1 -> mean 0.05; gt->pred: 0, 0.01 -> mean 0.005.
        assert!((m.chamfer - 0.055).abs() < 1e-12);
        assert_eq!(m.precision, 0.5);
        assert_eq!(m.recall, 1.0);
        assert!((m.fscore - 2.0 / 3.0).abs() < 1e-12);
        // cp = 1, cg = 2 -> 1 / (2 + 2 - 2) = 0.5
        assert_eq!(m.iou, 0.5);
        assert_eq!((m.n_pred, m.n_gt), (2, 2));
    }

    #[test]
    fn strict_metrics_on_hand_made_sets() {
        let pred = [p(0.0, 0.0, 0.0), p(0.0, 0.007, 0.0), p(0.0, 0.5, 0.0)];
        let gt = [p(0.0, 0.0, 0.0), p(0.0, 0.0, 0.015)];
        let m = strict_metrics(&pred, &gt);
        // pred->gt: 0, 0.007, 0.5 ; gt->pred: 0, 0.015
        assert!((m.accuracy - 1000.0 * 0.507 / 3.0).abs() < 1e-9);
        assert!((m.completeness - 7.5).abs() < 1e-9);
        let t5 = m.at(0.005).unwrap();
        assert!((t5.precision - 100.0 / 3.0).abs() < 1e-9);
        assert!((t5.recall - 50.0).abs() < 1e-9);
        let t1 = m.at(0.01).unwrap();
        assert!((t1.precision - 200.0 / 3.0).abs() < 1e-9);
        assert!((t1.recall - 50.0).abs() < 1e-9);
        let t2 = m.at(0.02).unwrap();
        assert!((t2.recall - 100.0).abs() < 1e-9);
        // cp = 2, cg = 2 at 0.02 -> 2 / (3 + 2 - 2)
        assert!((t2.iou - 200.0 / 3.0).abs() < 1e-9);
    }

    #[test]
    fn empty_prediction_scores_zero() {
        let m = nef_metrics(&[], &[p(0.0, 0.0, 0.0)]);
        assert_eq!(m.precision, 0.0);
        assert_eq!(m.recall, 0.0);
        assert_eq!(m.fscore, 0.0);
        assert!(m.chamfer.is_nan() || m.chamfer.is_infinite());
    }

    #[test]
    fn voxel_average_means_per_cell() {
        let pts = [p(0.01, 0.01, 0.01), p(0.03, 0.03, 0.03), p(0.9, 0.9, 0.9)];
        let out = voxel_average(&pts, p(0.0, 0.0, 0.0), 0.5);
        assert_eq!(out.len(), 2);
        assert!((out[0] - p(0.02, 0.02, 0.02)).norm() < 1e-15);
        assert_eq!(out[1], p(0.9, 0.9, 0.9));
        // NEF grid: origin at min - 1/128, so the first cell reaches 1/128 past the minimum.
        assert_eq!(
            nef_downsample(&[p(0.0, 0.0, 0.0), p(0.0078, 0.0, 0.0)]).len(),
            1
        );
        assert_eq!(
            nef_downsample(&[p(0.0, 0.0, 0.0), p(0.0079, 0.0, 0.0)]).len(),
            2
        );
        // strict grid: cells of 1/128 on [-1, 1].
        assert_eq!(
            strict_downsample(&[p(0.0, 0.0, 0.0), p(0.0078, 0.0, 0.0)]).len(),
            1
        );
        assert_eq!(
            strict_downsample(&[p(0.0, 0.0, 0.0), p(0.008, 0.0, 0.0)]).len(),
            2
        );
    }

    #[test]
    fn linspace_matches_numpy() {
        assert_eq!(linspace_at(0, 1), 0.0);
        assert_eq!(linspace_at(0, 3), 0.0);
        assert_eq!(linspace_at(1, 3), 0.5);
        assert_eq!(linspace_at(2, 3), 1.0);
    }

    #[test]
    fn threshold_keys() {
        assert_eq!(format_threshold(0.005), "0.005");
        assert_eq!(format_threshold(0.01), "0.01");
        assert_eq!(format_threshold(0.02), "0.02");
    }

    #[test]
    fn nearest_index_matches_brute_force() {
        let pts: Vec<_> = (0..200)
            .map(|i| {
                let f = i as f64;
                p((f * 0.37).sin(), (f * 0.11).cos(), (f * 0.07).sin())
            })
            .collect();
        let idx = NearestIndex::new(&pts);
        for q in [p(0.1, 0.2, 0.3), p(-1.0, 0.5, 2.0), p(0.0, 0.0, 0.0)] {
            let brute = pts
                .iter()
                .map(|a| (a - q).norm())
                .fold(f64::INFINITY, f64::min);
            assert!((idx.distance(&q) - brute).abs() < 1e-12);
        }
    }

    #[test]
    fn strict_json_keys() {
        let m = strict_metrics(&[p(0.0, 0.0, 0.0)], &[p(0.0, 0.0, 0.0)]);
        let v = serde_json::to_value(&m).unwrap();
        for k in [
            "accuracy",
            "completeness",
            "precision_0.005",
            "recall_0.01",
            "fscore_0.01",
            "iou_0.02",
            "n_pred",
            "n_gt",
        ] {
            assert!(v.get(k).is_some(), "{k} missing in {v}");
        }
        assert_eq!(v["fscore_0.005"], 100.0);
        // The flat keys read back into the same metrics, and a whole evaluation too.
        let back: StrictMetrics = serde_json::from_value(v).unwrap();
        assert_eq!(back, m);
        let e = Evaluation {
            nef: Some(nef_metrics(&[p(0.0, 0.0, 0.0)], &[p(0.1, 0.0, 0.0)])),
            gt_source: Some(GtSource::YmlParametric),
            strict: Some(m),
            topology: None,
        };
        assert!(
            serde_json::to_string(&e)
                .unwrap()
                .contains("\"gt_source\":\"yml_parametric\"")
        );
        let text = serde_json::to_string(&e).unwrap();
        assert_eq!(serde_json::from_str::<Evaluation>(&text).unwrap(), e);
        assert!(serde_json::from_str::<StrictMetrics>(r#"{"accuracy": 1}"#).is_err());
    }
}
