//! Single curves: lines, circular arcs and circles, cubic Beziers and polylines.

use std::borrow::Cow;
use std::fmt;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Number of intervals (even) of the composite Simpson rule that
/// [`Curve::arc_length`] uses for cubics (as the strict evaluation protocol
/// does). The relative quadrature error is about 1e-12 for gently bent
/// curves and stays near 1e-6 even for a cubic with a near-cusp.
pub const CUBIC_ARC_LENGTH_INTERVALS: usize = 256;

/// Most points [`Curve::sample_arc_length`] returns for one curve: a guard
/// against a tiny spacing exhausting memory.
pub const MAX_ARC_LENGTH_SAMPLES: usize = 1 << 22;

/// The cubic Bernstein basis at `t`: `[(1-t)^3, 3(1-t)^2 t, 3(1-t) t^2, t^3]`,
/// so that `B(t) = sum_j b_j(t) P_j`.
pub fn bernstein(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    [s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t]
}

/// The derivative of [`bernstein`] with respect to `t`, so that
/// `B'(t) = sum_j b'_j(t) P_j`.
pub fn bernstein_derivative(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    [
        -3.0 * s * s,
        3.0 * s * s - 6.0 * s * t,
        6.0 * s * t - 3.0 * t * t,
        3.0 * t * t,
    ]
}

/// The kind of a [`Curve`]; serialised as `"line"`, `"arc"`, `"circle"`, `"cubic"`,
/// `"polyline"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CurveKind {
    /// A straight segment.
    Line,
    /// A circular arc.
    Arc,
    /// A full circle.
    Circle,
    /// A cubic Bezier curve.
    Cubic,
    /// A polyline, parametrised by arc length.
    Polyline,
}

impl CurveKind {
    /// The kind's name in our JSON format.
    pub fn name(self) -> &'static str {
        match self {
            CurveKind::Line => "line",
            CurveKind::Arc => "arc",
            CurveKind::Circle => "circle",
            CurveKind::Cubic => "cubic",
            CurveKind::Polyline => "polyline",
        }
    }
}

impl fmt::Display for CurveKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A parametric 3D curve over `t` in `[0, 1]`, in the world frame.
///
/// All methods clamp `t` to `[0, 1]`. A polyline needs at least two points to
/// be valid, an arc or a circle three points that are not collinear (see
/// [`crate::CurveSet::validate`]); methods never panic on an invalid one: an
/// empty polyline evaluates to NaN, a single point to itself, and an arc or a
/// circle whose points are collinear is traversed as the polyline through them.
///
/// Arcs and circles are stored as three points on them, so that a frame
/// change maps them point by point ([`Curve::map_points`]); that is exact for
/// similarities (rotation, translation, uniform scale), the frame changes this
/// workspace makes.
#[derive(Debug, Clone, PartialEq)]
pub enum Curve {
    /// The segment from `start` (t = 0) to `end` (t = 1).
    Line {
        /// Point at t = 0.
        start: Point3<f64>,
        /// Point at t = 1.
        end: Point3<f64>,
    },
    /// The circular arc from `points[0]` (t = 0) through `points[1]` to
    /// `points[2]` (t = 1), with `t` proportional to the angle.
    Arc {
        /// Start, a point on the arc between the ends, end.
        points: [Point3<f64>; 3],
    },
    /// The full circle through three points, starting and ending at
    /// `points[0]` and passing `points[1]`, then `points[2]`; `t` is
    /// proportional to the angle.
    Circle {
        /// Three distinct points on the circle, in the order of travel.
        points: [Point3<f64>; 3],
    },
    /// The cubic Bezier curve `B(t) = sum_j bernstein(t)[j] * points[j]`.
    Cubic {
        /// The four control points; the curve passes through the first and last.
        points: [Point3<f64>; 4],
    },
    /// A polyline through `points`, with `t` the fraction of its arc length.
    Polyline {
        /// The vertices, in order.
        points: Vec<Point3<f64>>,
    },
}

impl Curve {
    /// A line from `start` to `end`.
    pub fn line(start: Point3<f64>, end: Point3<f64>) -> Self {
        Curve::Line { start, end }
    }

    /// A cubic Bezier curve with the given control points.
    pub fn cubic(points: [Point3<f64>; 4]) -> Self {
        Curve::Cubic { points }
    }

    /// The circular arc from `start` through `through` to `end`.
    pub fn arc(start: Point3<f64>, through: Point3<f64>, end: Point3<f64>) -> Self {
        Curve::Arc {
            points: [start, through, end],
        }
    }

    /// The full circle through `a`, `b` and `c`, travelled in that order from `a`.
    pub fn circle(a: Point3<f64>, b: Point3<f64>, c: Point3<f64>) -> Self {
        Curve::Circle { points: [a, b, c] }
    }

    /// The circle of an arc or a circle, `None` for other kinds and for
    /// collinear points.
    pub fn circle_frame(&self) -> Option<CircleFrame> {
        match self {
            Curve::Arc { points: [a, b, c] } => CircleFrame::through(a, b, c, false),
            Curve::Circle { points: [a, b, c] } => CircleFrame::through(a, b, c, true),
            _ => None,
        }
    }

    /// The polyline an arc or circle with collinear points is traversed as.
    fn degenerate_polyline(&self) -> Option<Vec<Point3<f64>>> {
        match self {
            Curve::Arc { points } if self.circle_frame().is_none() => Some(points.to_vec()),
            Curve::Circle { points } if self.circle_frame().is_none() => {
                Some(vec![points[0], points[1], points[2], points[0]])
            }
            _ => None,
        }
    }

    /// The curve's kind.
    pub fn kind(&self) -> CurveKind {
        match self {
            Curve::Line { .. } => CurveKind::Line,
            Curve::Arc { .. } => CurveKind::Arc,
            Curve::Circle { .. } => CurveKind::Circle,
            Curve::Cubic { .. } => CurveKind::Cubic,
            Curve::Polyline { .. } => CurveKind::Polyline,
        }
    }

    /// The control points: 2 for a line, 3 for an arc or a circle, 4 for a
    /// cubic, the vertices of a polyline.
    pub fn control_points(&self) -> Cow<'_, [Point3<f64>]> {
        match self {
            Curve::Line { start, end } => Cow::Owned(vec![*start, *end]),
            Curve::Arc { points } | Curve::Circle { points } => Cow::Borrowed(points),
            Curve::Cubic { points } => Cow::Borrowed(points),
            Curve::Polyline { points } => Cow::Borrowed(points),
        }
    }

    /// The point at parameter `t` (clamped to `[0, 1]`).
    pub fn eval(&self, t: f64) -> Point3<f64> {
        let t = t.clamp(0.0, 1.0);
        match self {
            Curve::Line { start, end } => start + (end - start) * t,
            Curve::Arc { .. } | Curve::Circle { .. } => match self.circle_frame() {
                Some(f) => f.at(t),
                None => {
                    let p = self.degenerate_polyline().unwrap_or_default();
                    PolylineTable::new(&p).eval(&p, t)
                }
            },
            Curve::Cubic { points } => cubic_eval(points, t),
            Curve::Polyline { points } => PolylineTable::new(points).eval(points, t),
        }
    }

    /// The derivative `dB/dt` at `t` (clamped to `[0, 1]`). For a polyline it
    /// is the direction of the segment at `t` scaled by the total length (at a
    /// vertex, the segment that starts there; at t = 1, the last one).
    pub fn derivative(&self, t: f64) -> Vector3<f64> {
        let t = t.clamp(0.0, 1.0);
        match self {
            Curve::Line { start, end } => end - start,
            Curve::Arc { .. } | Curve::Circle { .. } => match self.circle_frame() {
                Some(f) => f.derivative(t),
                None => {
                    let p = self.degenerate_polyline().unwrap_or_default();
                    PolylineTable::new(&p).derivative(&p, t)
                }
            },
            Curve::Cubic { points } => cubic_derivative(points, t),
            Curve::Polyline { points } => PolylineTable::new(points).derivative(points, t),
        }
    }

    /// The arc length: exact for lines, arcs, circles and polylines; for a cubic, composite
    /// Simpson quadrature of `|B'(t)|` with [`CUBIC_ARC_LENGTH_INTERVALS`]
    /// intervals.
    pub fn arc_length(&self) -> f64 {
        self.arc_length_simpson(CUBIC_ARC_LENGTH_INTERVALS)
    }

    /// Like [`Curve::arc_length`] with `intervals` Simpson intervals for a
    /// cubic (rounded up to an even number, at least 2). Lines, arcs, circles
    /// and polylines are exact whatever `intervals` is.
    pub fn arc_length_simpson(&self, intervals: usize) -> f64 {
        match self {
            Curve::Line { start, end } => (end - start).norm(),
            Curve::Arc { .. } | Curve::Circle { .. } => match self.circle_frame() {
                Some(f) => f.length(),
                None => polyline_length(&self.degenerate_polyline().unwrap_or_default()),
            },
            Curve::Cubic { points } => {
                simpson(|t| cubic_derivative(points, t).norm(), 0.0, 1.0, intervals)
            }
            Curve::Polyline { points } => polyline_length(points),
        }
    }

    /// `n` points at `t = linspace(0, 1, n)` (both ends included, as numpy
    /// does): `n = 0` gives none, `n = 1` the start point.
    pub fn sample_uniform_t(&self, n: usize) -> Vec<Point3<f64>> {
        let ts = linspace(n);
        if let Some(f) = self.circle_frame() {
            return ts.map(|t| f.at(t)).collect();
        }
        match self {
            Curve::Polyline { points } => {
                let table = PolylineTable::new(points);
                ts.map(|t| table.eval(points, t)).collect()
            }
            _ => ts.map(|t| self.eval(t)).collect(),
        }
    }

    /// Points spaced evenly by arc length, both ends included: the curve is
    /// cut into the fewest equal-length pieces no longer than `spacing`, so
    /// there are at least 2 points (both ends, even for a zero-length curve).
    ///
    /// For a cubic the arc length is inverted with a cumulative length table
    /// (Simpson, consistent with [`Curve::arc_length`]) refined by Newton
    /// steps, so the spacing is even to far better than 1 %.
    ///
    /// A `spacing` that is not a positive finite number gives just the two
    /// ends; at most [`MAX_ARC_LENGTH_SAMPLES`] points are returned.
    pub fn sample_arc_length(&self, spacing: f64) -> Vec<Point3<f64>> {
        if !(spacing > 0.0 && spacing.is_finite()) {
            return vec![self.start(), self.end()];
        }
        if let Some(points) = self.degenerate_polyline() {
            return Curve::Polyline { points }.sample_arc_length(spacing);
        }
        match self {
            // Uniform in t is uniform in length for these.
            Curve::Line { .. } | Curve::Arc { .. } | Curve::Circle { .. } => {
                let k = pieces(self.arc_length(), spacing);
                self.sample_uniform_t(k + 1)
            }
            Curve::Polyline { points } => {
                let table = PolylineTable::new(points);
                let k = pieces(table.total(), spacing);
                linspace(k + 1).map(|t| table.eval(points, t)).collect()
            }
            Curve::Cubic { points } => {
                let table = CubicArcTable::new(points);
                let k = pieces(table.total(), spacing);
                linspace(k + 1)
                    .map(|f| cubic_eval(points, table.t_at_fraction(points, f)))
                    .collect()
            }
        }
    }

    /// The point at t = 0.
    pub fn start(&self) -> Point3<f64> {
        match self {
            Curve::Line { start, .. } => *start,
            Curve::Arc { points } | Curve::Circle { points } => points[0],
            Curve::Cubic { points } => points[0],
            Curve::Polyline { points } => points.first().copied().unwrap_or_else(nan_point),
        }
    }

    /// The point at t = 1.
    pub fn end(&self) -> Point3<f64> {
        match self {
            Curve::Line { end, .. } => *end,
            Curve::Arc { points } => points[2],
            Curve::Circle { points } => points[0],
            Curve::Cubic { points } => points[3],
            Curve::Polyline { points } => points.last().copied().unwrap_or_else(nan_point),
        }
    }

    /// The same curve traversed the other way (`reversed().eval(t) == eval(1 - t)`).
    pub fn reversed(&self) -> Curve {
        match self {
            Curve::Line { start, end } => Curve::Line {
                start: *end,
                end: *start,
            },
            Curve::Arc { points: [a, b, c] } => Curve::Arc {
                points: [*c, *b, *a],
            },
            Curve::Circle { points: [a, b, c] } => Curve::Circle {
                points: [*a, *c, *b],
            },
            Curve::Cubic { points } => {
                let [a, b, c, d] = *points;
                Curve::Cubic {
                    points: [d, c, b, a],
                }
            }
            Curve::Polyline { points } => Curve::Polyline {
                points: points.iter().rev().copied().collect(),
            },
        }
    }

    /// Whether every control point has finite coordinates.
    pub fn is_finite(&self) -> bool {
        self.control_points()
            .iter()
            .all(|p| p.iter().all(|c| c.is_finite()))
    }

    /// A line as the equivalent cubic (inner control points at 1/3 and 2/3,
    /// so the parametrisation is unchanged); other kinds are returned as
    /// they are. This is how stage 2 of the fitter starts.
    pub fn line_to_cubic(&self) -> Curve {
        match self {
            Curve::Line { start, end } => {
                let d = end - start;
                Curve::Cubic {
                    points: [*start, start + d / 3.0, start + d * (2.0 / 3.0), *end],
                }
            }
            other => other.clone(),
        }
    }

    /// The curve with every control point mapped by `f` (for frame changes).
    pub fn map_points(&self, f: impl Fn(&Point3<f64>) -> Point3<f64>) -> Curve {
        match self {
            Curve::Line { start, end } => Curve::Line {
                start: f(start),
                end: f(end),
            },
            Curve::Arc { points } => Curve::Arc {
                points: points.map(|p| f(&p)),
            },
            Curve::Circle { points } => Curve::Circle {
                points: points.map(|p| f(&p)),
            },
            Curve::Cubic { points } => Curve::Cubic {
                points: points.map(|p| f(&p)),
            },
            Curve::Polyline { points } => Curve::Polyline {
                points: points.iter().map(f).collect(),
            },
        }
    }

    /// The curve as lines and cubic Beziers only, for tools that know no
    /// other kinds (the NEF record, NEF's and EMAP's evaluators): an arc or a
    /// circle becomes one cubic per [`BEZIER_ARC_PIECE`] radians or less of
    /// its sweep (radial error below 5e-6 of the radius), the pieces in the
    /// order of travel; other kinds come back as they are.
    pub fn to_beziers(&self) -> Vec<Curve> {
        let Some(f) = self.circle_frame() else {
            return match self.degenerate_polyline() {
                Some(p) => p.windows(2).map(|w| Curve::line(w[0], w[1])).collect(),
                None => vec![self.clone()],
            };
        };
        let n = (f.sweep / BEZIER_ARC_PIECE * (1.0 - 1e-12)).ceil().max(1.0) as usize;
        let phi = f.sweep / n as f64;
        // The classic tangent length: exact at the ends and the middle.
        let h = 4.0 / 3.0 * (phi / 4.0).tan() * f.radius;
        (0..n)
            .map(|i| {
                let (t0, t1) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                let (p0, p3) = (f.at(t0), f.at(t1));
                let d0 = f.derivative(t0).normalize();
                let d1 = f.derivative(t1).normalize();
                Curve::cubic([p0, p0 + d0 * h, p3 - d1 * h, p3])
            })
            .collect()
    }

    /// The distance from `p` to the curve: exact for lines, arcs and
    /// circles; for cubics and polylines the distance to
    /// [`Curve::sample_arc_length`] points `spacing` apart.
    pub fn distance_to(&self, p: &Point3<f64>, spacing: f64) -> f64 {
        match self {
            Curve::Line { start, end } => segment_distance(p, start, end),
            Curve::Arc { .. } | Curve::Circle { .. } if self.circle_frame().is_some() => {
                self.circle_frame().map_or(f64::NAN, |f| f.distance(p))
            }
            _ => {
                let s = self.sample_arc_length(spacing);
                let mut best = f64::INFINITY;
                for w in s.windows(2) {
                    best = best.min(segment_distance(p, &w[0], &w[1]));
                }
                if s.len() == 1 {
                    best = (p - s[0]).norm();
                }
                best
            }
        }
    }

    /// Why the curve is invalid, if it is.
    pub(crate) fn problem(&self) -> Option<String> {
        if let Curve::Polyline { points } = self
            && points.len() < 2
        {
            return Some(format!(
                "a polyline needs at least 2 points, found {}",
                points.len()
            ));
        }
        if !self.is_finite() {
            return Some("a control point is NaN or infinite".to_owned());
        }
        (self.degenerate_polyline().is_some()).then(|| {
            format!(
                "the three points of a {} are collinear or coincide",
                self.kind()
            )
        })
    }
}

/// The largest sweep (radians) of one cubic in [`Curve::to_beziers`]: 45 degrees.
pub const BEZIER_ARC_PIECE: f64 = std::f64::consts::FRAC_PI_4;

/// The circle of an arc or a full circle, with the parametrisation of
/// [`Curve::Arc`] and [`Curve::Circle`]:
/// `at(t) = center + radius (cos(t sweep) e1 + sin(t sweep) e2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleFrame {
    /// The centre.
    pub center: Point3<f64>,
    /// The radius.
    pub radius: f64,
    /// Unit normal of the circle's plane; travel is counter-clockwise about it.
    pub normal: Vector3<f64>,
    /// Unit vector from the centre to the start.
    pub e1: Vector3<f64>,
    /// `normal x e1`, the direction of travel at the start.
    pub e2: Vector3<f64>,
    /// The angle travelled from t = 0 to t = 1, in (0, 2 pi].
    pub sweep: f64,
}

impl CircleFrame {
    /// The circle through `a`, `b`, `c` travelled from `a` past `b` to `c`
    /// (`full`: on, back to `a`); `None` when the points are collinear or two
    /// coincide (sine of the angle at `a` below 1e-9).
    pub fn through(
        a: &Point3<f64>,
        b: &Point3<f64>,
        c: &Point3<f64>,
        full: bool,
    ) -> Option<CircleFrame> {
        let u = b - a;
        let v = c - a;
        let w = u.cross(&v);
        let (nu, nv, nw) = (u.norm(), v.norm(), w.norm());
        if !(nw > 1e-9 * nu * nv && nu > 0.0 && nv > 0.0 && (c - b).norm() > 0.0) {
            return None;
        }
        let center =
            a + (v.cross(&w) * u.norm_squared() + w.cross(&u) * v.norm_squared()) / (2.0 * nw * nw);
        let e1v = a - center;
        let radius = e1v.norm();
        if !(radius > 0.0 && radius.is_finite()) {
            return None;
        }
        let normal = w / nw;
        let e1 = e1v / radius;
        let e2 = normal.cross(&e1);
        let mut frame = CircleFrame {
            center,
            radius,
            normal,
            e1,
            e2,
            sweep: std::f64::consts::TAU,
        };
        if !full {
            // a -> b -> c is counter-clockwise about `normal`, so c's angle is the sweep.
            let s = frame.angle_of(c);
            frame.sweep = if s > 0.0 { s } else { std::f64::consts::TAU };
        }
        Some(frame)
    }

    /// The angle of `p`'s projection about the centre, in [0, 2 pi).
    pub fn angle_of(&self, p: &Point3<f64>) -> f64 {
        let d = p - self.center;
        let a = d.dot(&self.e2).atan2(d.dot(&self.e1));
        if a < 0.0 {
            a + std::f64::consts::TAU
        } else {
            a
        }
    }

    /// The point at `t` (clamped to [0, 1]).
    pub fn at(&self, t: f64) -> Point3<f64> {
        let a = t.clamp(0.0, 1.0) * self.sweep;
        self.center + (self.e1 * a.cos() + self.e2 * a.sin()) * self.radius
    }

    /// `d at / dt` at `t` (clamped to [0, 1]).
    pub fn derivative(&self, t: f64) -> Vector3<f64> {
        let a = t.clamp(0.0, 1.0) * self.sweep;
        (self.e2 * a.cos() - self.e1 * a.sin()) * (self.radius * self.sweep)
    }

    /// The length travelled, `radius * sweep`.
    pub fn length(&self) -> f64 {
        self.radius * self.sweep
    }

    /// The distance from `p` to the arc (the nearest point of the circle if
    /// its angle lies within the sweep, else the nearer end).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        let d = p - self.center;
        let h = d.dot(&self.normal);
        let inplane = d - self.normal * h;
        let rho = inplane.norm();
        let a = self.angle_of(p);
        if rho > 0.0 && a <= self.sweep {
            return ((rho - self.radius).powi(2) + h * h).sqrt();
        }
        if rho == 0.0 {
            return (self.radius * self.radius + h * h).sqrt();
        }
        (p - self.at(0.0)).norm().min((p - self.at(1.0)).norm())
    }
}

fn polyline_length(points: &[Point3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let d = b - a;
    let l2 = d.norm_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(&d) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + d * t)).norm()
}

/// True for zero, negative and NaN: the cases where dividing by `v` is unsafe.
fn not_positive(v: f64) -> bool {
    v.is_nan() || v <= 0.0
}

fn nan_point() -> Point3<f64> {
    Point3::new(f64::NAN, f64::NAN, f64::NAN)
}

fn cubic_eval(p: &[Point3<f64>; 4], t: f64) -> Point3<f64> {
    let b = bernstein(t);
    Point3::from(p[0].coords * b[0] + p[1].coords * b[1] + p[2].coords * b[2] + p[3].coords * b[3])
}

fn cubic_derivative(p: &[Point3<f64>; 4], t: f64) -> Vector3<f64> {
    let b = bernstein_derivative(t);
    p[0].coords * b[0] + p[1].coords * b[1] + p[2].coords * b[2] + p[3].coords * b[3]
}

/// `n` values `linspace(0, 1, n)`, the last exactly 1.
fn linspace(n: usize) -> impl Iterator<Item = f64> {
    let d = n.saturating_sub(1).max(1) as f64;
    (0..n).map(move |i| i as f64 / d)
}

/// Number of equal pieces of at most `spacing` for a length `len`.
fn pieces(len: f64, spacing: f64) -> usize {
    // The small slack keeps e.g. 1.0 / 0.1 = 10.000000000000002 at 10 pieces.
    let k = (len / spacing * (1.0 - 1e-12)).ceil();
    if k.is_nan() || k < 1.0 {
        1
    } else if k >= MAX_ARC_LENGTH_SAMPLES as f64 {
        MAX_ARC_LENGTH_SAMPLES - 1
    } else {
        k as usize
    }
}

/// Composite Simpson rule with `n` intervals (rounded up to even, >= 2).
pub(crate) fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let n = (n.max(2) + 1) & !1;
    let h = (b - a) / n as f64;
    let mut sum = f(a) + f(b);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * f(a + h * i as f64);
    }
    sum * h / 3.0
}

/// Cumulative lengths of a polyline's vertices.
struct PolylineTable {
    cum: Vec<f64>,
}

impl PolylineTable {
    fn new(points: &[Point3<f64>]) -> Self {
        let mut cum = Vec::with_capacity(points.len());
        let mut s = 0.0;
        cum.push(0.0);
        for w in points.windows(2) {
            s += (w[1] - w[0]).norm();
            cum.push(s);
        }
        Self { cum }
    }

    fn total(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    /// Segment containing arc-length fraction `t` and the fraction within it.
    fn locate(&self, t: f64) -> (usize, f64) {
        let segments = self.cum.len().saturating_sub(1);
        let total = self.total();
        if segments == 0 || not_positive(total) {
            return (0, 0.0);
        }
        let s = t * total;
        // Last vertex at or before s, so zero-length segments are skipped.
        let i = self
            .cum
            .partition_point(|&c| c <= s)
            .saturating_sub(1)
            .min(segments - 1);
        let len = self.cum[i + 1] - self.cum[i];
        let f = if len > 0.0 {
            ((s - self.cum[i]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (i, f)
    }

    fn eval(&self, points: &[Point3<f64>], t: f64) -> Point3<f64> {
        match points {
            [] => nan_point(),
            [p] => *p,
            _ => {
                let (i, f) = self.locate(t);
                points[i] + (points[i + 1] - points[i]) * f
            }
        }
    }

    fn derivative(&self, points: &[Point3<f64>], t: f64) -> Vector3<f64> {
        let total = self.total();
        if points.len() < 2 || not_positive(total) {
            return Vector3::zeros();
        }
        let (i, _) = self.locate(t);
        // A zero-length last segment has no direction: use the nearest real one.
        let seg = (0..=i)
            .rev()
            .chain(i + 1..points.len() - 1)
            .find(|&j| self.cum[j + 1] > self.cum[j])
            .unwrap_or(i);
        let d = points[seg + 1] - points[seg];
        d * (total / (self.cum[seg + 1] - self.cum[seg]))
    }
}

/// Cumulative arc length of a cubic at `CUBIC_ARC_LENGTH_INTERVALS / 2`
/// equal steps of t, each step a two-interval Simpson rule: the table's total
/// is exactly the composite rule of [`Curve::arc_length`].
struct CubicArcTable {
    cum: Vec<f64>,
}

impl CubicArcTable {
    const CELLS: usize = CUBIC_ARC_LENGTH_INTERVALS / 2;

    fn new(p: &[Point3<f64>; 4]) -> Self {
        let h = 1.0 / Self::CELLS as f64;
        let mut cum = Vec::with_capacity(Self::CELLS + 1);
        let mut s = 0.0;
        cum.push(0.0);
        for i in 0..Self::CELLS {
            let a = i as f64 * h;
            s += simpson(|t| cubic_derivative(p, t).norm(), a, a + h, 2);
            cum.push(s);
        }
        Self { cum }
    }

    fn total(&self) -> f64 {
        self.cum[Self::CELLS]
    }

    /// The t at which the arc length is `f` times the total.
    fn t_at_fraction(&self, p: &[Point3<f64>; 4], f: f64) -> f64 {
        let total = self.total();
        if f <= 0.0 || not_positive(total) {
            return 0.0;
        }
        if f >= 1.0 {
            return 1.0;
        }
        let s = f * total;
        let h = 1.0 / Self::CELLS as f64;
        let i = self
            .cum
            .partition_point(|&c| c <= s)
            .saturating_sub(1)
            .min(Self::CELLS - 1);
        let (a, b) = (i as f64 * h, (i + 1) as f64 * h);
        let cell = self.cum[i + 1] - self.cum[i];
        if not_positive(cell) {
            return a;
        }
        // Linear guess inside the cell, then Newton on S(t) - s with S' = |B'|.
        let mut t = a + (s - self.cum[i]) / cell * h;
        for _ in 0..3 {
            let speed = cubic_derivative(p, t).norm();
            if not_positive(speed - 1e-12 * total) {
                break;
            }
            let st = self.cum[i] + simpson(|u| cubic_derivative(p, u).norm(), a, t, 4);
            t = (t - (st - s) / speed).clamp(a, b);
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    const K: f64 = 0.552_284_749_830_793_4; // 4/3 (sqrt 2 - 1): the classic circle fit

    fn quarter_circle() -> Curve {
        Curve::cubic([
            p(1.0, 0.0, 0.0),
            p(1.0, K, 0.0),
            p(K, 1.0, 0.0),
            p(0.0, 1.0, 0.0),
        ])
    }

    fn wiggly() -> Curve {
        Curve::cubic([
            p(0.0, 0.0, 0.0),
            p(0.02, 0.0, 0.0),
            p(1.0, 2.0, -1.0),
            p(1.0, 0.0, 1.0),
        ])
    }

    fn zigzag() -> Curve {
        // Includes a zero-length segment (repeated vertex).
        Curve::Polyline {
            points: vec![
                p(0.0, 0.0, 0.0),
                p(3.0, 0.0, 0.0),
                p(3.0, 0.0, 0.0),
                p(3.0, 4.0, 0.0),
                p(3.0, 4.0, 1.0),
            ],
        }
    }

    /// Adaptive Simpson written independently of the crate's code: the speed
    /// comes from the explicit power-basis derivative, not from `derivative`.
    fn reference_length(c: &[Point3<f64>; 4]) -> f64 {
        let (p0, p1, p2, p3) = (c[0].coords, c[1].coords, c[2].coords, c[3].coords);
        // B'(t) = 3 (a t^2 + b t + c)
        let a = p3 - p2 * 3.0 + p1 * 3.0 - p0;
        let b = (p2 - p1 * 2.0 + p0) * 2.0;
        let cc = p1 - p0;
        let speed = |t: f64| ((a * t + b) * t + cc).norm() * 3.0;
        #[allow(clippy::too_many_arguments)]
        fn rec(
            f: &dyn Fn(f64) -> f64,
            a: f64,
            b: f64,
            fa: f64,
            fm: f64,
            fb: f64,
            whole: f64,
            eps: f64,
            depth: u32,
        ) -> f64 {
            let m = 0.5 * (a + b);
            let (lm, rm) = (0.5 * (a + m), 0.5 * (m + b));
            let (flm, frm) = (f(lm), f(rm));
            let left = (m - a) / 6.0 * (fa + 4.0 * flm + fm);
            let right = (b - m) / 6.0 * (fm + 4.0 * frm + fb);
            if depth == 0 || (left + right - whole).abs() <= 15.0 * eps {
                return left + right + (left + right - whole) / 15.0;
            }
            rec(f, a, m, fa, flm, fm, left, eps / 2.0, depth - 1)
                + rec(f, m, b, fm, frm, fb, right, eps / 2.0, depth - 1)
        }
        let (fa, fm, fb) = (speed(0.0), speed(0.5), speed(1.0));
        rec(
            &speed,
            0.0,
            1.0,
            fa,
            fm,
            fb,
            (fa + 4.0 * fm + fb) / 6.0,
            1e-14,
            40,
        )
    }

    #[test]
    fn bernstein_is_a_partition_of_unity_and_derivative_matches() {
        for i in 0..=10 {
            let t = f64::from(i) / 10.0;
            let b = bernstein(t);
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-15);
            let db = bernstein_derivative(t);
            assert!(db.iter().sum::<f64>().abs() < 1e-14);
            let h = 1e-6;
            let (bp, bm) = (bernstein(t + h), bernstein(t - h));
            for j in 0..4 {
                assert!(((bp[j] - bm[j]) / (2.0 * h) - db[j]).abs() < 1e-8);
            }
        }
        assert_eq!(bernstein(0.0), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(bernstein(1.0), [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn straight_cubics_have_the_segment_length() {
        let (a, b) = (p(0.1, -0.2, 0.3), p(0.9, 0.4, -0.5));
        let len = (b - a).norm();
        let even = Curve::line(a, b).line_to_cubic();
        assert!((even.arc_length() - len).abs() < 1e-12);
        let d = b - a;
        let uneven = Curve::cubic([a, a + d * 0.05, a + d * 0.9, b]);
        assert!((uneven.arc_length() - len).abs() < 1e-6);
        // Converges as the rule is refined.
        assert!((uneven.arc_length_simpson(1024) - len).abs() < 1e-9);
    }

    #[test]
    fn quarter_circle_length_matches_independent_quadrature() {
        let Curve::Cubic { points } = quarter_circle() else {
            unreachable!()
        };
        let reference = reference_length(&points);
        assert!(
            (reference - std::f64::consts::FRAC_PI_2).abs() < 1e-3,
            "{reference}"
        );
        assert!((quarter_circle().arc_length() - reference).abs() < 1e-10);
        let Curve::Cubic { points } = wiggly() else {
            unreachable!()
        };
        let (got, want) = (wiggly().arc_length(), reference_length(&points));
        // Near-cusp speed dip: the 256-interval rule is good to ~1e-6 here and
        // converges as it is refined.
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        assert!((wiggly().arc_length_simpson(4096) - want).abs() < 1e-10);
        // Odd or tiny interval counts are made even and still work.
        assert!((quarter_circle().arc_length_simpson(3) - reference).abs() < 1e-3);
        assert!((quarter_circle().arc_length_simpson(0) - reference).abs() < 1e-2);
    }

    #[test]
    fn eval_and_derivative_agree_with_finite_differences() {
        let h = 1e-6;
        for c in [
            quarter_circle(),
            wiggly(),
            Curve::line(p(0.0, 1.0, 2.0), p(3.0, -1.0, 0.5)),
            zigzag(),
        ] {
            for t in [0.1, 0.37, 0.5, 0.81, 0.95] {
                let fd = (c.eval(t + h) - c.eval(t - h)) / (2.0 * h);
                let d = c.derivative(t);
                assert!(
                    (fd - d).norm() < 1e-6 * (1.0 + d.norm()),
                    "{:?} t={t}: {fd} vs {d}",
                    c.kind()
                );
            }
            assert_eq!(c.eval(0.0), c.start());
            assert!((c.eval(1.0) - c.end()).norm() < 1e-15);
            assert_eq!(c.eval(-3.0), c.eval(0.0));
            assert_eq!(c.eval(7.0), c.eval(1.0));
        }
        // B(1/2) = (P0 + 3 P1 + 3 P2 + P3) / 8
        let mid = quarter_circle().eval(0.5);
        assert!((mid - p((4.0 + 3.0 * K) / 8.0, (4.0 + 3.0 * K) / 8.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn polyline_is_parametrised_by_arc_length() {
        let c = zigzag(); // lengths 3, 0, 4, 1: total 8
        assert_eq!(c.arc_length(), 8.0);
        assert_eq!(c.eval(0.25), p(2.0, 0.0, 0.0));
        assert_eq!(c.eval(3.0 / 8.0), p(3.0, 0.0, 0.0));
        assert_eq!(c.eval(0.5), p(3.0, 1.0, 0.0));
        assert_eq!(c.eval(15.0 / 16.0), p(3.0, 4.0, 0.5));
        assert_eq!(c.derivative(0.1), Vector3::new(8.0, 0.0, 0.0));
        assert_eq!(c.derivative(0.5), Vector3::new(0.0, 8.0, 0.0));
        assert_eq!(c.derivative(1.0), Vector3::new(0.0, 0.0, 8.0));
        // Degenerate polylines never panic.
        let one = Curve::Polyline {
            points: vec![p(1.0, 2.0, 3.0)],
        };
        assert_eq!(one.eval(0.5), p(1.0, 2.0, 3.0));
        assert_eq!(one.derivative(0.5), Vector3::zeros());
        let none = Curve::Polyline { points: vec![] };
        assert!(none.eval(0.5).x.is_nan() && none.start().x.is_nan());
        assert_eq!(none.sample_arc_length(0.1).len(), 2);
        assert_eq!(none.arc_length(), 0.0);
    }

    #[test]
    fn sample_uniform_t_matches_numpy_linspace() {
        let c = wiggly();
        assert!(c.sample_uniform_t(0).is_empty());
        assert_eq!(c.sample_uniform_t(1), vec![c.start()]);
        let s = c.sample_uniform_t(500);
        assert_eq!(s.len(), 500);
        assert_eq!(s[0], c.start());
        assert_eq!(s[499], c.end());
        assert_eq!(s[100], c.eval(100.0 / 499.0));
        let z = zigzag().sample_uniform_t(9);
        assert_eq!(z[2], p(2.0, 0.0, 0.0));
        assert_eq!(z[8], p(3.0, 4.0, 1.0));
    }

    #[test]
    fn sample_arc_length_is_evenly_spaced() {
        for c in [
            quarter_circle(),
            wiggly(),
            zigzag(),
            Curve::line(p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0)),
        ] {
            let spacing = 0.01;
            let s = c.sample_arc_length(spacing);
            assert_eq!(s[0], c.start());
            assert!((s[s.len() - 1] - c.end()).norm() < 1e-12);
            let n_pieces = (s.len() - 1) as f64;
            let piece = c.arc_length() / n_pieces;
            assert!(
                piece <= spacing * (1.0 + 1e-9) && piece > spacing * 0.9,
                "{piece}"
            );
            if c.kind() == CurveKind::Polyline {
                continue; // chords cut corners at vertices
            }
            // Chords of 1/100 of the length differ from the arc by < 1e-4.
            let gaps: Vec<f64> = s.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
            let (lo, hi) = gaps
                .iter()
                .fold((f64::MAX, 0.0f64), |(l, h), &g| (l.min(g), h.max(g)));
            assert!(hi / lo < 1.01, "{:?}: gaps {lo}..{hi}", c.kind());
            assert!((hi - piece).abs() / piece < 0.01);
        }
        let line = Curve::line(p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0));
        assert_eq!(line.sample_arc_length(0.1).len(), 11);
        assert_eq!(line.sample_arc_length(0.3).len(), 5);
        assert_eq!(line.sample_arc_length(5.0).len(), 2);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(line.sample_arc_length(bad), vec![line.start(), line.end()]);
        }
        assert_eq!(pieces(1.0, 1e-300), MAX_ARC_LENGTH_SAMPLES - 1);
    }

    #[test]
    fn reversed_line_to_cubic_and_finiteness() {
        for c in [
            quarter_circle(),
            zigzag(),
            Curve::line(p(0.0, 0.0, 0.0), p(1.0, 2.0, 3.0)),
        ] {
            let r = c.reversed();
            for t in [0.0, 0.3, 1.0] {
                assert!((r.eval(t) - c.eval(1.0 - t)).norm() < 1e-12);
            }
            assert!(c.is_finite());
            assert_eq!(r.reversed(), c);
        }
        let line = Curve::line(p(0.0, 0.0, 0.0), p(3.0, 6.0, 9.0));
        let cubic = line.line_to_cubic();
        assert_eq!(cubic.control_points()[1], p(1.0, 2.0, 3.0));
        assert_eq!(cubic.control_points()[2], p(2.0, 4.0, 6.0));
        for t in [0.2, 0.5, 0.9] {
            assert!((cubic.eval(t) - line.eval(t)).norm() < 1e-14);
        }
        assert_eq!(quarter_circle().line_to_cubic(), quarter_circle());
        assert!(!Curve::line(p(f64::NAN, 0.0, 0.0), p(0.0, 0.0, 0.0)).is_finite());
        assert_eq!(line.control_points().len(), 2);
        assert_eq!(zigzag().control_points().len(), 5);
    }

    /// A tilted circle of radius 2 about (1, -1, 0.5) and the point at angle `a`.
    fn tilted() -> (Point3<f64>, Vector3<f64>, Vector3<f64>) {
        let e1 = Vector3::new(1.0, 1.0, 0.0).normalize();
        let e2 = Vector3::new(-1.0, 1.0, 2.0).normalize();
        (p(1.0, -1.0, 0.5), e1, e2)
    }

    fn on_tilted(a: f64) -> Point3<f64> {
        let (c, e1, e2) = tilted();
        c + (e1 * a.cos() + e2 * a.sin()) * 2.0
    }

    #[test]
    fn arcs_and_circles_have_their_geometry() {
        let sweep = 250f64.to_radians();
        let arc = Curve::arc(on_tilted(0.0), on_tilted(1.0), on_tilted(sweep));
        let f = arc.circle_frame().unwrap();
        assert!((f.center - tilted().0).norm() < 1e-12, "{f:?}");
        assert!((f.radius - 2.0).abs() < 1e-12 && (f.sweep - sweep).abs() < 1e-12);
        assert_eq!(arc.kind(), CurveKind::Arc);
        assert!((arc.start() - on_tilted(0.0)).norm() < 1e-12);
        assert!((arc.end() - on_tilted(sweep)).norm() < 1e-12);
        for t in [0.0, 0.3, 0.77, 1.0] {
            assert!((arc.eval(t) - on_tilted(t * sweep)).norm() < 1e-12);
        }
        assert!((arc.arc_length() - 2.0 * sweep).abs() < 1e-12);
        // The length against a fine polyline.
        let poly = Curve::Polyline {
            points: arc.sample_uniform_t(20001),
        };
        assert!((poly.arc_length() - arc.arc_length()).abs() < 1e-6);
        // Derivative by central differences.
        for t in [0.1, 0.5, 0.9] {
            let h = 1e-6;
            let fd = (arc.eval(t + h) - arc.eval(t - h)) / (2.0 * h);
            assert!((fd - arc.derivative(t)).norm() < 1e-6 * fd.norm());
        }
        // Reversed, evenly spaced samples, a similarity.
        let rev = arc.reversed();
        for t in [0.0, 0.4, 1.0] {
            assert!((rev.eval(t) - arc.eval(1.0 - t)).norm() < 1e-12);
        }
        let s = arc.sample_arc_length(0.1);
        let steps: Vec<f64> = s.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
        let (lo, hi) = steps
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &d| (l.min(d), h.max(d)));
        assert!(hi <= 0.1 && hi - lo < 1e-12, "{lo} {hi}");
        let moved = arc.map_points(|q| p(-q.y, q.x, q.z) * 3.0 + Vector3::new(1.0, 2.0, 3.0));
        let g = moved.circle_frame().unwrap();
        assert!((g.radius - 6.0).abs() < 1e-12 && (g.sweep - sweep).abs() < 1e-12);

        // A circle: closed, one full turn, reversed goes the other way.
        let circle = Curve::circle(on_tilted(0.5), on_tilted(2.0), on_tilted(4.0));
        assert_eq!(circle.start(), circle.end());
        assert!((circle.arc_length() - 4.0 * std::f64::consts::PI).abs() < 1e-12);
        assert!((circle.eval(0.5) - on_tilted(0.5 + std::f64::consts::PI)).norm() < 1e-12);
        let back = circle.reversed();
        assert!((back.eval(0.25) - circle.eval(0.75)).norm() < 1e-12);
        assert_eq!(circle.sample_uniform_t(5).len(), 5);
    }

    #[test]
    fn arc_distances_and_bezier_pieces() {
        let sweep = 200f64.to_radians();
        let arc = Curve::arc(on_tilted(0.0), on_tilted(0.7), on_tilted(sweep));
        let dense = arc.sample_uniform_t(200_001);
        let brute = |q: &Point3<f64>| {
            dense
                .iter()
                .map(|d| (d - q).norm())
                .fold(f64::MAX, f64::min)
        };
        // Points around, beyond the ends, on the axis.
        let (c, e1, e2) = tilted();
        let n = e1.cross(&e2);
        for q in [
            c + e1 * 3.0 + n * 0.5,
            c + e2 * 0.2,
            c - e2 * 1.5 + n,
            c + n * 2.0,
            on_tilted(4.0) * 1.1,
        ] {
            let d = arc.distance_to(&q, 0.01);
            assert!((d - brute(&q)).abs() < 1e-6, "{q:?}: {d} vs {}", brute(&q));
        }
        // Beziers: 5 pieces of 40 degrees, within 5e-6 of the radius.
        let pieces = arc.to_beziers();
        assert_eq!(pieces.len(), 5);
        assert!((pieces[0].start() - arc.start()).norm() < 1e-12);
        assert!((pieces[4].end() - arc.end()).norm() < 1e-12);
        for w in pieces.windows(2) {
            assert!((w[0].end() - w[1].start()).norm() < 1e-12);
        }
        let f = arc.circle_frame().unwrap();
        let worst = pieces
            .iter()
            .flat_map(|b| b.sample_uniform_t(101))
            .map(|q| f.distance(&q))
            .fold(0.0f64, f64::max);
        assert!(worst < 5e-6 * 2.0 && worst > 0.0, "{worst}");
        let circle = Curve::circle(on_tilted(0.0), on_tilted(1.0), on_tilted(2.0));
        assert_eq!(circle.to_beziers().len(), 8);
        assert_eq!(quarter_circle().to_beziers(), vec![quarter_circle()]);
    }

    #[test]
    fn collinear_arcs_are_invalid_but_never_panic() {
        let bad = Curve::arc(p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(2.0, 0.0, 0.0));
        assert!(bad.circle_frame().is_none());
        assert!(bad.problem().unwrap().contains("collinear"));
        assert!((bad.eval(0.5) - p(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((bad.arc_length() - 2.0).abs() < 1e-12);
        assert_eq!(bad.to_beziers().len(), 2);
        let same = Curve::circle(p(1.0, 1.0, 1.0), p(1.0, 1.0, 1.0), p(2.0, 0.0, 0.0));
        assert!(same.problem().is_some());
        assert!(same.sample_arc_length(0.1).len() >= 2);
        assert!(
            Curve::arc(on_tilted(0.0), on_tilted(1.0), on_tilted(2.0))
                .problem()
                .is_none()
        );
    }
}
