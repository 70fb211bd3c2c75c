//! Wavefront OBJ export of curve sets as polylines, for any 3D viewer.

use std::path::Path;

use nef_io::write_atomic;

use crate::{Curve, CurveError, CurveSet};

impl CurveSet {
    /// Writes the curves as OBJ polylines (`v x y z` vertices, one
    /// `l i j k ...` element per curve, 1-based), atomically. Cubics, arcs
    /// and circles get `samples_per_curve` uniform-t points (a circle's
    /// last one is its first), lines their two ends and
    /// polylines their vertices. Junctions are not written.
    ///
    /// # Errors
    /// [`CurveError::InvalidConfig`] when `samples_per_curve < 2`, the
    /// errors of [`CurveSet::validate`], and [`CurveError::Cloud`] when the
    /// file cannot be written.
    pub fn write_obj(
        &self,
        path: impl AsRef<Path>,
        samples_per_curve: usize,
    ) -> Result<(), CurveError> {
        let path = path.as_ref();
        if samples_per_curve < 2 {
            return Err(CurveError::config(format!(
                "an OBJ polyline needs at least 2 samples per curve, got {samples_per_curve}"
            )));
        }
        self.validate_named(path)?;
        let text = self.obj_text(samples_per_curve);
        write_atomic(path, |w| w.write_all(text.as_bytes()))?;
        Ok(())
    }

    fn obj_text(&self, samples_per_curve: usize) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(s, "# nef-curves: {} curves as polylines", self.curves.len());
        let mut next = 1usize;
        for c in &self.curves {
            let pts = match c {
                Curve::Line { start, end } => vec![*start, *end],
                Curve::Cubic { .. } | Curve::Arc { .. } | Curve::Circle { .. } => {
                    c.sample_uniform_t(samples_per_curve)
                }
                Curve::Polyline { points } => points.clone(),
            };
            for p in &pts {
                let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
            }
            s.push('l');
            for k in 0..pts.len() {
                let _ = write!(s, " {}", next + k);
            }
            s.push('\n');
            next += pts.len();
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use super::*;

    #[test]
    fn obj_has_vertices_and_polylines() {
        let set = CurveSet::new(vec![
            Curve::line(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)),
            Curve::line(Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.5)).line_to_cubic(),
        ]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.obj");
        set.write_obj(&path, 5).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let v = text.lines().filter(|l| l.starts_with("v ")).count();
        let l: Vec<&str> = text.lines().filter(|l| l.starts_with("l ")).collect();
        assert_eq!(v, 2 + 5);
        assert_eq!(l, vec!["l 1 2", "l 3 4 5 6 7"]);
        assert!(text.contains("v 0 0.5 0.25"), "{text}");
        assert!(matches!(
            set.write_obj(&path, 1),
            Err(CurveError::InvalidConfig { .. })
        ));
        let bad = CurveSet::new(vec![Curve::line(
            Point3::new(f64::NAN, 0.0, 0.0),
            Point3::origin(),
        )]);
        assert!(bad.write_obj(dir.path().join("bad.obj"), 4).is_err());
        assert!(!dir.path().join("bad.obj").exists());
    }
}
