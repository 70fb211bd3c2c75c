//! Sets of curves and the junctions between their ends.

use std::fmt;
use std::path::Path;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::{Curve, CurveError, CurveKind};

/// Which end of a curve: t = 0 or t = 1. Serialised as `"start"` / `"end"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum End {
    /// The end at t = 0.
    Start,
    /// The end at t = 1.
    End,
}

impl fmt::Display for End {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            End::Start => "start",
            End::End => "end",
        })
    }
}

/// One end of one curve of a [`CurveSet`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CurveEnd {
    /// Index of the curve in [`CurveSet::curves`].
    pub curve: usize,
    /// Which of its ends.
    pub end: End,
}

/// A point where curve ends meet.
#[derive(Debug, Clone, PartialEq)]
pub struct Junction {
    /// Where the ends meet, in the world frame.
    pub position: Point3<f64>,
    /// The curve ends that meet there.
    pub ends: Vec<CurveEnd>,
}

/// How many curves of each kind a set holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct KindCounts {
    /// Number of lines.
    pub lines: usize,
    /// Number of circular arcs.
    pub arcs: usize,
    /// Number of full circles.
    pub circles: usize,
    /// Number of cubic Beziers.
    pub cubics: usize,
    /// Number of polylines.
    pub polylines: usize,
}

impl fmt::Display for KindCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} lines, {} arcs, {} circles, {} cubics, {} polylines",
            self.lines, self.arcs, self.circles, self.cubics, self.polylines
        )
    }
}

/// The reconstructed edges of a scene: curves in the world frame, and
/// optionally the junctions where their ends meet.
///
/// An empty set is valid in memory; the file readers refuse files with no
/// curves ([`CurveError::Empty`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CurveSet {
    /// The curves.
    pub curves: Vec<Curve>,
    /// Junctions between curve ends (indices into `curves`).
    pub junctions: Vec<Junction>,
}

/// The name errors use for a set that is not (yet) in a file.
pub(crate) const IN_MEMORY: &str = "<in-memory curve set>";

impl CurveSet {
    /// The set with every control point and junction mapped by `f` (an affine frame change
    /// keeps every curve's kind and every junction's ends).
    pub fn map_points(&self, f: impl Fn(&Point3<f64>) -> Point3<f64>) -> CurveSet {
        CurveSet {
            curves: self.curves.iter().map(|c| c.map_points(&f)).collect(),
            junctions: self
                .junctions
                .iter()
                .map(|j| Junction {
                    position: f(&j.position),
                    ends: j.ends.clone(),
                })
                .collect(),
        }
    }

    /// A set of `curves` without junctions.
    pub fn new(curves: Vec<Curve>) -> Self {
        Self {
            curves,
            junctions: Vec::new(),
        }
    }

    /// Number of curves.
    pub fn len(&self) -> usize {
        self.curves.len()
    }

    /// Whether the set has no curves.
    pub fn is_empty(&self) -> bool {
        self.curves.is_empty()
    }

    /// Number of curves of each kind.
    pub fn count_by_kind(&self) -> KindCounts {
        let mut k = KindCounts::default();
        for c in &self.curves {
            match c.kind() {
                CurveKind::Line => k.lines += 1,
                CurveKind::Arc => k.arcs += 1,
                CurveKind::Circle => k.circles += 1,
                CurveKind::Cubic => k.cubics += 1,
                CurveKind::Polyline => k.polylines += 1,
            }
        }
        k
    }

    /// The set with every arc and circle replaced by its cubic pieces
    /// ([`Curve::to_beziers`]), junctions kept on the pieces at the old ends:
    /// for tools that know only lines and cubics.
    pub fn to_beziers(&self) -> CurveSet {
        let mut curves = Vec::with_capacity(self.curves.len());
        let mut range = Vec::with_capacity(self.curves.len());
        for c in &self.curves {
            let first = curves.len();
            curves.extend(c.to_beziers());
            range.push((first, curves.len().saturating_sub(1).max(first)));
        }
        let junctions = self
            .junctions
            .iter()
            .map(|j| Junction {
                position: j.position,
                ends: j
                    .ends
                    .iter()
                    .map(|e| {
                        let (first, last) =
                            range.get(e.curve).copied().unwrap_or((e.curve, e.curve));
                        CurveEnd {
                            curve: if e.end == End::Start { first } else { last },
                            end: e.end,
                        }
                    })
                    .collect(),
            })
            .collect();
        CurveSet { curves, junctions }
    }

    /// Sum of the curves' arc lengths.
    pub fn total_length(&self) -> f64 {
        self.curves.iter().map(Curve::arc_length).sum()
    }

    /// `n_per_curve` points per curve at uniform t (see
    /// [`Curve::sample_uniform_t`]), concatenated in curve order. The NEF
    /// evaluation protocol uses 500.
    pub fn sample_uniform_t(&self, n_per_curve: usize) -> Vec<Point3<f64>> {
        self.curves
            .iter()
            .flat_map(|c| c.sample_uniform_t(n_per_curve))
            .collect()
    }

    /// Points evenly spaced by arc length on every curve (see
    /// [`Curve::sample_arc_length`]), concatenated in curve order.
    pub fn sample_arc_length(&self, spacing: f64) -> Vec<Point3<f64>> {
        self.curves
            .iter()
            .flat_map(|c| c.sample_arc_length(spacing))
            .collect()
    }

    /// Checks that every polyline has at least 2 points, every coordinate is
    /// finite and every junction refers to existing curves.
    ///
    /// # Errors
    /// [`CurveError::InvalidCurve`] / [`CurveError::InvalidJunction`] with the
    /// offending index.
    pub fn validate(&self) -> Result<(), CurveError> {
        self.validate_named(Path::new(IN_MEMORY))
    }

    pub(crate) fn validate_named(&self, path: &Path) -> Result<(), CurveError> {
        for (i, c) in self.curves.iter().enumerate() {
            if let Some(detail) = c.problem() {
                return Err(CurveError::curve(path, i, detail));
            }
        }
        for (index, j) in self.junctions.iter().enumerate() {
            let err = |detail: String| CurveError::InvalidJunction {
                path: path.to_path_buf(),
                index,
                detail,
            };
            if !j.position.iter().all(|c| c.is_finite()) {
                return Err(err("its position is NaN or infinite".into()));
            }
            if let Some(e) = j.ends.iter().find(|e| e.curve >= self.curves.len()) {
                return Err(err(format!(
                    "refers to curve {} but there are only {} curves",
                    e.curve,
                    self.curves.len()
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    fn set() -> CurveSet {
        CurveSet::new(vec![
            Curve::line(p(0.0, 0.0, 0.0), p(2.0, 0.0, 0.0)),
            Curve::line(p(0.0, 0.0, 0.0), p(0.0, 1.0, 0.0)).line_to_cubic(),
            Curve::Polyline {
                points: vec![p(0.0, 0.0, 0.0), p(0.0, 0.0, 3.0), p(0.0, 4.0, 3.0)],
            },
        ])
    }

    #[test]
    fn counts_lengths_and_samples() {
        let s = set();
        assert_eq!(s.len(), 3);
        assert!(!s.is_empty() && CurveSet::default().is_empty());
        let k = s.count_by_kind();
        assert_eq!(
            k,
            KindCounts {
                lines: 1,
                arcs: 0,
                circles: 0,
                cubics: 1,
                polylines: 1
            }
        );
        assert_eq!(
            k.to_string(),
            "1 lines, 0 arcs, 0 circles, 1 cubics, 1 polylines"
        );
        assert!((s.total_length() - 10.0).abs() < 1e-12);
        let pts = s.sample_uniform_t(5);
        assert_eq!(pts.len(), 15);
        assert_eq!(pts[4], p(2.0, 0.0, 0.0));
        assert_eq!(s.sample_arc_length(0.5).len(), 5 + 3 + 15);
    }

    #[test]
    fn validation_names_the_index() {
        let mut s = set();
        s.validate().unwrap();
        s.junctions.push(Junction {
            position: p(0.0, 0.0, 0.0),
            ends: vec![
                CurveEnd {
                    curve: 0,
                    end: End::Start,
                },
                CurveEnd {
                    curve: 3,
                    end: End::End,
                },
            ],
        });
        let e = s.validate().unwrap_err();
        assert!(
            matches!(e, CurveError::InvalidJunction { index: 0, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("curve 3"), "{e}");
        let mut s = set();
        s.curves.push(Curve::Polyline {
            points: vec![p(0.0, 0.0, 0.0)],
        });
        let e = s.validate().unwrap_err();
        assert!(
            matches!(e, CurveError::InvalidCurve { index: 3, .. }),
            "{e}"
        );
        let mut s = set();
        s.curves[1] = Curve::cubic([p(0.0, 0.0, f64::INFINITY); 4]);
        assert!(matches!(
            s.validate(),
            Err(CurveError::InvalidCurve { index: 1, .. })
        ));
    }
}
