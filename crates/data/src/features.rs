//! ABC feature curves evaluated from their parameters: the ground truth of an object whose
//! mesh is not shipped (EMAP's downloads, 00000325).
//!
//! Each sharp curve is evaluated at its `vert_parameters`, in raw CAD units, which gives the
//! points the mesh holds at its `vert_indices`:
//!
//! | type | point at parameter `t` |
//! |---|---|
//! | `Line` | `location + t direction` |
//! | `Circle` | `location + radius (cos t x_axis + sin t y_axis)` |
//! | `Ellipse` | `centre + maj_radius cos t x_axis + min_radius sin t y_axis`, centre = `location` or the foci's midpoint |
//! | `BSpline` | de Boor on the flat knot vector (rational: homogeneous with the weights; periodic, with `n_poles + 2 degree + 1` knots: the first `degree` poles wrapped) |
//!
//! Two ABC conventions are followed: for circles and B-splines only the first and last
//! `vert_parameters` are curve parameters and the ones between are 1000 times too large (the
//! factor 1 or 1/1000 that makes them monotone inside the curve's domain is used), and a
//! vertex shared by several curves gets the mean of its evaluations, rounded like the OBJ
//! text (6 decimals). On 00000006 this gives every sharp-curve vertex of the mesh bit for bit.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::DataError;
use crate::gt::{FeatureCurve, GtCurve};

/// Decimals ABC's OBJ files print (`%f`).
const OBJ_DECIMALS: usize = 6;

/// The sharp curves' vertices (raw CAD units), evaluated from their parameters.
pub(crate) fn evaluate_sharp_curves(
    path: &Path,
    sharp: &[(usize, FeatureCurve)],
) -> Result<Vec<GtCurve>, DataError> {
    let mut sums: BTreeMap<usize, (Vector3<f64>, usize)> = BTreeMap::new();
    for (index, c) in sharp {
        let bad = |detail: String| DataError::Parse {
            path: path.to_path_buf(),
            line: None,
            detail: format!("sharp curve {index} ({}): {detail}", c.kind),
        };
        let params = vertex_parameters(c).map_err(bad)?;
        for (&vi, &t) in c.vert_indices.iter().zip(&params) {
            let p = point_at(c, t).map_err(bad)?;
            if !p.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("the point at parameter {t} is not finite")));
            }
            let e = sums.entry(vi).or_insert((Vector3::zeros(), 0));
            e.0 += p;
            e.1 += 1;
        }
    }
    let table: BTreeMap<usize, Point3<f64>> = sums
        .into_iter()
        .map(|(vi, (sum, n))| (vi, Point3::from((sum / n as f64).map(round_like_obj))))
        .collect();
    Ok(sharp
        .iter()
        .map(|(_, c)| GtCurve {
            kind: c.kind.clone(),
            vertices_raw: c
                .vert_indices
                .iter()
                .filter_map(|vi| table.get(vi).copied())
                .collect(),
        })
        .collect())
}

/// `x` as ABC's OBJ text has it: printed with 6 decimals and read back.
fn round_like_obj(x: f64) -> f64 {
    format!("{x:.OBJ_DECIMALS$}").parse().unwrap_or(x)
}

/// The curve parameters of the vertices at `vert_indices` (see the module docs).
fn vertex_parameters(c: &FeatureCurve) -> Result<Vec<f64>, String> {
    let vp = &c.vert_parameters;
    if vp.len() != c.vert_indices.len() {
        return Err(format!(
            "{} vert_parameters for {} vert_indices",
            vp.len(),
            c.vert_indices.len()
        ));
    }
    if vp.iter().any(|v| !v.is_finite()) {
        return Err("a vert_parameter is not finite".into());
    }
    if vp.len() <= 2 {
        return Ok(vp.clone());
    }
    let (first, last) = (vp[0], vp[vp.len() - 1]);
    let (mut lo, mut hi) = (first.min(last), first.max(last));
    if c.kind == "BSpline"
        && let (Some(knots), Some(deg)) = (&c.knots, c.degree)
        && deg < knots.len()
        && knots.len() > deg + 1
    {
        lo = lo.min(knots[deg]);
        hi = hi.max(knots[knots.len() - deg - 1]);
    }
    let tol = 1e-9 * (hi - lo).max(1.0);
    for factor in [1.0, 1e-3] {
        let mut q = Vec::with_capacity(vp.len());
        q.push(first);
        q.extend(vp[1..vp.len() - 1].iter().map(|v| v * factor));
        q.push(last);
        let inside = q.iter().all(|&v| v >= lo - tol && v <= hi + tol);
        let up = q.windows(2).all(|w| w[1] > w[0]);
        let down = q.windows(2).all(|w| w[1] < w[0]);
        if inside && (up || down) {
            return Ok(q);
        }
    }
    Err(format!(
        "vert_parameters are neither monotone inside [{lo}, {hi}] nor so after scaling the \
         interior ones by 1/1000"
    ))
}

fn need<T: Copy>(v: Option<T>, key: &str) -> Result<T, String> {
    v.ok_or_else(|| format!("no {key}"))
}

fn vec3(v: Option<[f64; 3]>, key: &str) -> Result<Vector3<f64>, String> {
    need(v, key).map(Vector3::from)
}

/// The curve's point at parameter `t`, raw CAD units.
fn point_at(c: &FeatureCurve, t: f64) -> Result<Vector3<f64>, String> {
    match c.kind.as_str() {
        "Line" => Ok(vec3(c.location, "location")? + t * vec3(c.direction, "direction")?),
        "Circle" => {
            let r = need(c.radius, "radius")?;
            Ok(vec3(c.location, "location")?
                + r * t.cos() * vec3(c.x_axis, "x_axis")?
                + r * t.sin() * vec3(c.y_axis, "y_axis")?)
        }
        "Ellipse" => {
            let centre = match c.location {
                Some(l) => Vector3::from(l),
                None => (vec3(c.focus1, "focus1")? + vec3(c.focus2, "focus2")?) / 2.0,
            };
            Ok(centre
                + need(c.maj_radius, "maj_radius")? * t.cos() * vec3(c.x_axis, "x_axis")?
                + need(c.min_radius, "min_radius")? * t.sin() * vec3(c.y_axis, "y_axis")?)
        }
        "BSpline" => bspline_at(c, t),
        other => Err(format!(
            "curve type {other:?} cannot be evaluated (Line, Circle, Ellipse and BSpline can)"
        )),
    }
}

/// De Boor's algorithm on the flat knot vector, in homogeneous coordinates.
fn bspline_at(c: &FeatureCurve, t: f64) -> Result<Vector3<f64>, String> {
    let deg = need(c.degree, "degree")?;
    let knots = c.knots.as_deref().ok_or("no knots")?;
    let poles = c.poles.as_deref().ok_or("no poles")?;
    let ones = vec![1.0; poles.len()];
    let w = match (&c.weights, c.rational) {
        (Some(w), true) if !w.is_empty() => w.as_slice(),
        _ => ones.as_slice(),
    };
    let mut hom: Vec<[f64; 4]> = poles
        .iter()
        .zip(w)
        .map(|(p, &w)| [p[0] * w, p[1] * w, p[2] * w, w])
        .collect();
    if w.len() != poles.len() {
        return Err(format!("{} weights for {} poles", w.len(), poles.len()));
    }
    let mut n = hom.len();
    // A periodic curve (OCC's flat knots: n + 2 deg + 1) wraps its first `deg` poles.
    if deg <= n && knots.len() == n + 2 * deg + 1 {
        hom.extend_from_within(..deg);
        n = hom.len();
    }
    if deg < 1 || n <= deg || knots.len() != n + deg + 1 {
        return Err(format!(
            "{} poles, {} knots, degree {deg}: not a B-spline",
            poles.len(),
            knots.len()
        ));
    }
    // The span k with knots[k] <= t < knots[k + 1], clamped to [deg, n - 1].
    let k = knots
        .partition_point(|&u| u <= t)
        .saturating_sub(1)
        .clamp(deg, n - 1);
    let mut d: Vec<[f64; 4]> = hom[k - deg..=k].to_vec();
    for r in 1..=deg {
        for j in (r..=deg).rev() {
            let i = k - deg + j;
            let den = knots[i + deg - r + 1] - knots[i];
            let a = if den == 0.0 {
                0.0
            } else {
                (t - knots[i]) / den
            };
            let prev = d[j - 1];
            for (x, p) in d[j].iter_mut().zip(prev) {
                *x = (1.0 - a) * p + a * *x;
            }
        }
    }
    let h = d[deg];
    if h[3] == 0.0 {
        return Err(format!("zero weight at parameter {t}"));
    }
    Ok(Vector3::new(h[0] / h[3], h[1] / h[3], h[2] / h[3]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(kind: &str) -> FeatureCurve {
        FeatureCurve {
            kind: kind.into(),
            sharp: true,
            ..FeatureCurve::default()
        }
    }

    #[test]
    fn lines_circles_and_ellipses() {
        let mut l = curve("Line");
        l.location = Some([1.0, 2.0, 3.0]);
        l.direction = Some([0.0, 0.0, -1.0]);
        assert_eq!(point_at(&l, 2.0).unwrap(), Vector3::new(1.0, 2.0, 1.0));
        let mut c = curve("Circle");
        c.location = Some([0.0, 0.0, 1.0]);
        c.radius = Some(2.0);
        c.x_axis = Some([1.0, 0.0, 0.0]);
        c.y_axis = Some([0.0, 1.0, 0.0]);
        let p = point_at(&c, std::f64::consts::FRAC_PI_2).unwrap();
        assert!((p - Vector3::new(0.0, 2.0, 1.0)).norm() < 1e-12);
        let mut e = curve("Ellipse");
        e.focus1 = Some([-1.0, 0.0, 0.0]);
        e.focus2 = Some([1.0, 0.0, 0.0]);
        e.maj_radius = Some(3.0);
        e.min_radius = Some(2.0);
        e.x_axis = Some([1.0, 0.0, 0.0]);
        e.y_axis = Some([0.0, 1.0, 0.0]);
        assert!((point_at(&e, 0.0).unwrap() - Vector3::new(3.0, 0.0, 0.0)).norm() < 1e-12);
        let p = point_at(&e, std::f64::consts::FRAC_PI_2).unwrap();
        assert!((p - Vector3::new(0.0, 2.0, 0.0)).norm() < 1e-12);
        // Missing parameters and unknown types are errors, not panics.
        assert!(
            point_at(&curve("Line"), 0.0)
                .unwrap_err()
                .contains("location")
        );
        assert!(
            point_at(&curve("Other"), 0.0)
                .unwrap_err()
                .contains("Other")
        );
    }

    #[test]
    fn bsplines_interpolate_their_ends_and_follow_their_control_polygon() {
        // A clamped cubic with 4 poles is the Bezier curve of those poles.
        let mut b = curve("BSpline");
        b.degree = Some(3);
        b.knots = Some(vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
        let poles = [
            [0.0, 0.0, 0.0],
            [1.0, 2.0, 0.0],
            [3.0, 2.0, 0.0],
            [4.0, 0.0, 0.0],
        ];
        b.poles = Some(poles.to_vec());
        for t in [0.0, 0.25, 0.5, 1.0] {
            let s = 1.0 - t;
            let bern = [s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t];
            let want: Vector3<f64> = (0..4).map(|j| bern[j] * Vector3::from(poles[j])).sum();
            assert!(
                (bspline_at(&b, t).unwrap() - want).norm() < 1e-12,
                "t = {t}"
            );
        }
        // Rational with equal weights is the same curve.
        b.rational = true;
        b.weights = Some(vec![2.0; 4]);
        let p = bspline_at(&b, 0.3).unwrap();
        b.rational = false;
        assert!((p - bspline_at(&b, 0.3).unwrap()).norm() < 1e-12);
        // A knot vector of the wrong length is refused.
        b.knots = Some(vec![0.0, 1.0]);
        assert!(bspline_at(&b, 0.5).unwrap_err().contains("not a B-spline"));
    }

    #[test]
    fn interior_parameters_scaled_by_1000_are_recovered() {
        let mut c = curve("Circle");
        c.vert_indices = vec![0, 1, 2, 3];
        c.vert_parameters = vec![0.0, 1000.0, 2000.0, 3.0];
        assert_eq!(vertex_parameters(&c).unwrap(), vec![0.0, 1.0, 2.0, 3.0]);
        c.vert_parameters = vec![0.0, 1.0, 2.0, 3.0];
        assert_eq!(vertex_parameters(&c).unwrap(), vec![0.0, 1.0, 2.0, 3.0]);
        c.vert_parameters = vec![0.0, 2.0, 1.0, 3.0];
        assert!(vertex_parameters(&c).is_err());
        c.vert_parameters = vec![0.0, 1.0];
        assert!(
            vertex_parameters(&c)
                .unwrap_err()
                .contains("2 vert_parameters for 4")
        );
    }

    #[test]
    fn shared_vertices_are_averaged_and_rounded_like_the_obj() {
        let mut a = curve("Line");
        a.location = Some([0.0, 0.0, 0.0]);
        a.direction = Some([1.0, 0.0, 0.0]);
        a.vert_indices = vec![0, 1];
        a.vert_parameters = vec![0.0, 1.000_000_4];
        let mut b = a.clone();
        b.location = Some([1.0, 0.0, 0.0]);
        b.vert_indices = vec![1, 2];
        b.vert_parameters = vec![0.0, 1.0];
        let out = evaluate_sharp_curves(Path::new("f.yml"), &[(0, a), (1, b)]).unwrap();
        // Vertex 1: mean of 1.0000004 and 1.0, printed with 6 decimals.
        assert_eq!(out[0].vertices_raw[1], Point3::new(1.0, 0.0, 0.0));
        assert_eq!(out[1].vertices_raw[0], out[0].vertices_raw[1]);
        assert_eq!(out[1].vertices_raw[1], Point3::new(2.0, 0.0, 0.0));
    }
}
