//! Reading and writing curve files: our JSON format and the original NEF's
//! record format. See `docs/formats.md` for both.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Point3;
use nef_cloud::Frame;
use nef_io::write_atomic;
use serde::Deserialize;
use serde::de::IgnoredAny;

use crate::{Curve, CurveEnd, CurveError, CurveKind, CurveSet, Junction};

/// The `format` value of our JSON files.
pub const JSON_FORMAT_NAME: &str = "nef-curves";
/// The `version` our writer emits and our reader understands.
pub const JSON_FORMAT_VERSION: u64 = 1;

#[derive(Deserialize)]
struct FileIn {
    format: Option<String>,
    version: Option<u64>,
    frame: Option<String>,
    curves: Option<Vec<CurveIn>>,
    // Only to recognise an NEF record handed to the wrong reader.
    curves_ctl_pts: Option<IgnoredAny>,
    junctions: Option<Vec<JunctionIn>>,
}

#[derive(Deserialize)]
#[serde(expecting = "a curve object with `kind` and `control_points`")]
struct CurveIn {
    kind: CurveKind,
    control_points: Vec<[f64; 3]>,
    #[serde(default)]
    closed: bool,
}

#[derive(Deserialize)]
struct JunctionIn {
    position: [f64; 3],
    ends: Vec<CurveEnd>,
}

#[derive(Deserialize)]
struct NefRecordIn {
    curves_ctl_pts: Option<Vec<Vec<[f64; 3]>>>,
    // Only to recognise one of our files handed to the wrong reader.
    curves: Option<IgnoredAny>,
}

fn point(a: [f64; 3]) -> Point3<f64> {
    Point3::new(a[0], a[1], a[2])
}

fn read_text(path: &Path) -> Result<String, CurveError> {
    std::fs::read_to_string(path).map_err(|source| CurveError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn json_err(path: &Path, source: serde_json::Error) -> CurveError {
    CurveError::Json {
        path: path.to_path_buf(),
        source,
    }
}

impl CurveSet {
    /// Parses our JSON format; `name_for_errors` names the source in errors.
    ///
    /// Only `curves` is required; `format`, `version`, `frame` (default
    /// `world`; any [`Frame`] name is accepted and converted to world),
    /// `junctions` and each curve's `closed` are optional, and unknown fields
    /// are ignored. A `closed: true` polyline gets its first point appended
    /// (unless it already ends there). An empty `curves` list is accepted
    /// here (the file readers refuse it).
    ///
    /// # Errors
    /// [`CurveError::Json`] for bad JSON or a wrong shape (with line and
    /// column), [`CurveError::Format`] for a wrong `format`/`version`/`frame`
    /// or a missing `curves`, [`CurveError::InvalidCurve`] /
    /// [`CurveError::InvalidJunction`] for wrong point counts, `closed` on a
    /// line or cubic, non-finite values or out-of-range curve indices.
    pub fn from_json_str(s: &str, name_for_errors: impl AsRef<Path>) -> Result<Self, CurveError> {
        let path = name_for_errors.as_ref();
        require_object(s, path)?;
        let file: FileIn = serde_json::from_str(s).map_err(|e| json_err(path, e))?;
        if let Some(f) = &file.format
            && f != JSON_FORMAT_NAME
        {
            return Err(CurveError::format(
                path,
                format!("`format` is \"{f}\", expected \"{JSON_FORMAT_NAME}\""),
            ));
        }
        if let Some(v) = file.version
            && v != JSON_FORMAT_VERSION
        {
            return Err(CurveError::format(
                path,
                format!(
                    "unsupported version {v} (this reader knows version {JSON_FORMAT_VERSION})"
                ),
            ));
        }
        let frame: Frame = match &file.frame {
            Some(f) => f
                .parse()
                .map_err(|e: nef_cloud::CloudError| CurveError::format(path, e.to_string()))?,
            None => Frame::World,
        };
        let Some(curves_in) = file.curves else {
            let hint = if file.curves_ctl_pts.is_some() {
                "; this looks like an original NEF record (`curves_ctl_pts`): read it as one"
            } else {
                ""
            };
            return Err(CurveError::format(path, format!("no `curves` array{hint}")));
        };

        let mut curves = Vec::with_capacity(curves_in.len());
        for (i, c) in curves_in.into_iter().enumerate() {
            let n = c.control_points.len();
            let mut pts = c.control_points.into_iter().map(point);
            let count_err = |want: &str| {
                CurveError::curve(
                    path,
                    i,
                    format!("a {} needs {want} control points, found {n}", c.kind),
                )
            };
            if c.closed && c.kind != CurveKind::Polyline {
                return Err(CurveError::curve(
                    path,
                    i,
                    "`closed` applies only to polylines",
                ));
            }
            let curve = match (c.kind, n) {
                (CurveKind::Line, 2) => match (pts.next(), pts.next()) {
                    (Some(start), Some(end)) => Curve::Line { start, end },
                    _ => return Err(count_err("exactly 2")),
                },
                (CurveKind::Line, _) => return Err(count_err("exactly 2")),
                (CurveKind::Cubic, 4) => {
                    let v: Vec<_> = pts.collect();
                    Curve::Cubic {
                        points: [v[0], v[1], v[2], v[3]],
                    }
                }
                (CurveKind::Cubic, _) => return Err(count_err("exactly 4")),
                (CurveKind::Arc | CurveKind::Circle, 3) => {
                    let v: Vec<_> = pts.collect();
                    let points = [v[0], v[1], v[2]];
                    if c.kind == CurveKind::Arc {
                        Curve::Arc { points }
                    } else {
                        Curve::Circle { points }
                    }
                }
                (CurveKind::Arc | CurveKind::Circle, _) => return Err(count_err("exactly 3")),
                (CurveKind::Polyline, n) if n >= 2 => {
                    let mut points: Vec<_> = pts.collect();
                    if c.closed && points.first() != points.last() {
                        points.push(points[0]);
                    }
                    Curve::Polyline { points }
                }
                (CurveKind::Polyline, _) => return Err(count_err("at least 2")),
            };
            curves.push(curve.map_points(|p| frame.to_world(p)));
        }
        let junctions = file
            .junctions
            .unwrap_or_default()
            .into_iter()
            .map(|j| Junction {
                position: frame.to_world(&point(j.position)),
                ends: j.ends,
            })
            .collect();
        let set = CurveSet { curves, junctions };
        set.validate_named(path)?;
        Ok(set)
    }

    /// Reads a file in our JSON format (see [`CurveSet::from_json_str`]).
    ///
    /// # Errors
    /// As [`CurveSet::from_json_str`], plus [`CurveError::Io`] if the file
    /// cannot be read and [`CurveError::Empty`] if it holds no curves.
    pub fn read_json(path: impl AsRef<Path>) -> Result<Self, CurveError> {
        let path = path.as_ref();
        let set = Self::from_json_str(&read_text(path)?, path)?;
        if set.is_empty() {
            return Err(CurveError::Empty {
                path: path.to_path_buf(),
            });
        }
        Ok(set)
    }

    /// The set in our JSON format (world frame, one curve per line). Numbers
    /// are written in shortest round-trip form, so reading gives the same
    /// values back. Non-finite values cannot be stored in JSON and come out as
    /// `null` (which readers reject); [`CurveSet::write_json`] refuses them.
    pub fn to_json_string(&self) -> String {
        let mut s = String::new();
        // `write!` to a String cannot fail.
        let _ = write!(
            s,
            "{{\n  \"format\": \"{JSON_FORMAT_NAME}\",\n  \"version\": {JSON_FORMAT_VERSION},\n  \"frame\": \"world\",\n  \"curves\": ["
        );
        for (i, c) in self.curves.iter().enumerate() {
            s.push_str(if i == 0 { "\n    " } else { ",\n    " });
            let _ = write!(s, "{{\"kind\": \"{}\", \"control_points\": ", c.kind());
            push_points(&mut s, &c.control_points());
            s.push('}');
        }
        s.push_str(if self.curves.is_empty() {
            "],\n"
        } else {
            "\n  ],\n"
        });
        s.push_str("  \"junctions\": [");
        for (i, j) in self.junctions.iter().enumerate() {
            s.push_str(if i == 0 { "\n    " } else { ",\n    " });
            s.push_str("{\"position\": ");
            push_point(&mut s, &j.position);
            s.push_str(", \"ends\": [");
            for (k, e) in j.ends.iter().enumerate() {
                if k > 0 {
                    s.push_str(", ");
                }
                let _ = write!(s, "{{\"curve\": {}, \"end\": \"{}\"}}", e.curve, e.end);
            }
            s.push_str("]}");
        }
        s.push_str(if self.junctions.is_empty() {
            "]\n}\n"
        } else {
            "\n  ]\n}\n"
        });
        s
    }

    /// Writes the set in our JSON format, atomically (no partial file ever
    /// exists).
    ///
    /// # Errors
    /// [`CurveError::InvalidCurve`] / [`CurveError::InvalidJunction`] (naming
    /// `path`) for an invalid set, [`CurveError::Cloud`] if writing fails.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<(), CurveError> {
        let path = path.as_ref();
        self.validate_named(path)?;
        let text = self.to_json_string();
        write_atomic(path, |w| w.write_all(text.as_bytes()))?;
        Ok(())
    }

    /// Parses the original NEF's record format, converting its coordinates
    /// from `frame` (normally [`Frame::NefVoxel256`]) to world. Entries with 2
    /// points become lines, with 4 cubics. An empty `curves_ctl_pts` is
    /// accepted here (the file reader refuses it).
    ///
    /// # Errors
    /// [`CurveError::Json`] for bad JSON, [`CurveError::Format`] if there is no
    /// `curves_ctl_pts`, [`CurveError::InvalidCurve`] for an entry with another
    /// number of points.
    pub fn from_nef_record_str(
        s: &str,
        frame: Frame,
        name_for_errors: impl AsRef<Path>,
    ) -> Result<Self, CurveError> {
        let path = name_for_errors.as_ref();
        require_object(s, path)?;
        let rec: NefRecordIn = serde_json::from_str(s).map_err(|e| json_err(path, e))?;
        let Some(entries) = rec.curves_ctl_pts else {
            let hint = if rec.curves.is_some() {
                "; this looks like a nef-curves JSON file (`curves`): read it as one"
            } else {
                ""
            };
            return Err(CurveError::format(
                path,
                format!("no `curves_ctl_pts` array{hint}"),
            ));
        };
        let curves = entries
            .into_iter()
            .enumerate()
            .map(|(i, e)| {
                let p: Vec<_> = e.iter().map(|&a| frame.to_world(&point(a))).collect();
                match p[..] {
                    [start, end] => Ok(Curve::Line { start, end }),
                    [a, b, c, d] => Ok(Curve::Cubic { points: [a, b, c, d] }),
                    _ => Err(CurveError::curve(
                        path,
                        i,
                        format!(
                            "`curves_ctl_pts` entry has {} control points; expected 2 (line) or 4 (cubic)",
                            p.len()
                        ),
                    )),
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        let set = CurveSet::new(curves);
        set.validate_named(path)?;
        Ok(set)
    }

    /// Reads an original NEF record file (see [`CurveSet::from_nef_record_str`]).
    ///
    /// # Errors
    /// As [`CurveSet::from_nef_record_str`], plus [`CurveError::Io`] and
    /// [`CurveError::Empty`] for a file with no curves.
    pub fn read_nef_record(path: impl AsRef<Path>, frame: Frame) -> Result<Self, CurveError> {
        let path = path.as_ref();
        let set = Self::from_nef_record_str(&read_text(path)?, frame, path)?;
        if set.is_empty() {
            return Err(CurveError::Empty {
                path: path.to_path_buf(),
            });
        }
        Ok(set)
    }

    /// Writes the set as an original NEF record (`scene_name`, the file's
    /// stem, and `curves_ctl_pts`), with coordinates converted from world to
    /// `frame`, atomically. Junctions are not part of that format and are
    /// dropped.
    ///
    /// # Errors
    /// [`CurveError::InvalidCurve`] naming `path` for a polyline (the format
    /// holds only lines and cubics) or an invalid curve,
    /// [`CurveError::Cloud`] if writing fails.
    pub fn write_nef_record(&self, path: impl AsRef<Path>, frame: Frame) -> Result<(), CurveError> {
        let path = path.as_ref();
        self.validate_named(path)?;
        if let Some(i) = self
            .curves
            .iter()
            .position(|c| c.kind() == CurveKind::Polyline)
        {
            return Err(CurveError::curve(
                path,
                i,
                "an NEF record holds only lines and cubics, not polylines",
            ));
        }
        // Arcs and circles go as their cubic pieces.
        let beziers;
        let curves = if self
            .curves
            .iter()
            .any(|c| matches!(c, Curve::Arc { .. } | Curve::Circle { .. }))
        {
            beziers = self.to_beziers().curves;
            &beziers
        } else {
            &self.curves
        };
        let scene = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut s = String::new();
        let _ = write!(
            s,
            "{{\"scene_name\": {}, \"curves_ctl_pts\": [",
            serde_json::Value::String(scene)
        );
        for (i, c) in curves.iter().enumerate() {
            s.push_str(if i == 0 { "\n  " } else { ",\n  " });
            let pts: Vec<_> = c
                .control_points()
                .iter()
                .map(|p| frame.from_world(p))
                .collect();
            push_points(&mut s, &pts);
        }
        s.push_str("\n]}\n");
        write_atomic(path, |w| w.write_all(s.as_bytes()))?;
        Ok(())
    }
}

fn push_points(s: &mut String, pts: &[Point3<f64>]) {
    s.push('[');
    for (i, p) in pts.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        push_point(s, p);
    }
    s.push(']');
}

fn push_point(s: &mut String, p: &Point3<f64>) {
    s.push('[');
    for (i, &c) in p.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        push_number(s, c);
    }
    s.push(']');
}

/// Shortest round-trip decimal, always with a fraction or exponent (`128.0`,
/// `1e-7`) so every coordinate reads as a float, as Python's `json` writes them.
fn push_number(s: &mut String, v: f64) {
    let _ = if v.is_finite() {
        write!(s, "{v:?}")
    } else {
        write!(s, "null")
    };
}

/// serde would accept a JSON array for a struct (as a tuple of its fields),
/// giving baffling messages; demand an object up front instead.
fn require_object(s: &str, path: &Path) -> Result<(), CurveError> {
    match s.trim_start().chars().next() {
        Some(c) if c != '{' => Err(CurveError::format(
            path,
            "expected a JSON object at the top level",
        )),
        _ => Ok(()),
    }
}
