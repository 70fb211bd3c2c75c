//! JSON reading shared by both layouts.

use std::path::Path;

use nalgebra::SMatrix;
use serde::de::DeserializeOwned;

use crate::DataError;

/// A matrix as written in JSON: rows of numbers. `null` (and `NaN`/`Infinity`, which
/// `read_json` turns into `null`) become NaN so the pose checks report them per frame.
pub type JsonMatrix = Vec<Vec<Option<f64>>>;

/// Reads and parses a JSON file. Python's `json.dump` writes `NaN`, `Infinity` and
/// `-Infinity`, which are not JSON; they are read as `null` so that a NaN pose is reported
/// as a bad pose of its frame rather than as a syntax error.
pub(crate) fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, DataError> {
    crate::require_file(path)?;
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&non_finite_to_null(&text)).map_err(|source| DataError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Replaces the bare tokens `NaN`, `Infinity`, `-Infinity` outside strings by `null`.
fn non_finite_to_null(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
        } else if c == '"' {
            in_string = true;
        } else {
            let token = ["-Infinity", "Infinity", "NaN"]
                .into_iter()
                .find(|t| rest.starts_with(t));
            if let Some(t) = token {
                out.push_str("null");
                rest = &rest[t.len()..];
                continue;
            }
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    out
}

/// Converts a JSON matrix of exactly `R x C` (or, when `R == 4`, a 3 x 4 one, completed with
/// the row `0 0 0 1`) into a matrix; `null` entries become NaN.
pub(crate) fn to_matrix<const R: usize, const C: usize>(
    m: &JsonMatrix,
    what: &str,
    path: &Path,
) -> Result<SMatrix<f64, R, C>, DataError> {
    let complete_last_row = R == 4 && C == 4 && m.len() == 3;
    let shape_ok = (m.len() == R || complete_last_row) && m.iter().all(|row| row.len() == C);
    if !shape_ok {
        let shape: Vec<usize> = m.iter().map(Vec::len).collect();
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            detail: format!(
                "{what} must be a {R}x{C} matrix, got {} rows of lengths {shape:?}",
                m.len()
            ),
        });
    }
    Ok(SMatrix::from_fn(|i, j| {
        if i == m.len() {
            if j + 1 == C { 1.0 } else { 0.0 }
        } else {
            m[i][j].unwrap_or(f64::NAN)
        }
    }))
}

/// The top-left 3x3 of a 3x3 or 4x4 JSON matrix (EMAP files may store K padded to 4x4).
pub(crate) fn to_matrix3_or_4(
    m: &JsonMatrix,
    what: &str,
    path: &Path,
) -> Result<nalgebra::Matrix3<f64>, DataError> {
    if m.len() == 4 {
        Ok(to_matrix::<4, 4>(m, what, path)?
            .fixed_view::<3, 3>(0, 0)
            .into_owned())
    } else {
        to_matrix::<3, 3>(m, what, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_python_non_finite_tokens_outside_strings() {
        let s = r#"{"a": [NaN, -Infinity, Infinity, 1.5], "b": "NaN \" Infinity"}"#;
        assert_eq!(
            non_finite_to_null(s),
            r#"{"a": [null, null, null, 1.5], "b": "NaN \" Infinity"}"#
        );
    }

    #[test]
    fn matrix_shapes() {
        let p = Path::new("x.json");
        let m3x4: JsonMatrix = vec![vec![Some(1.0); 4]; 3];
        let m = to_matrix::<4, 4>(&m3x4, "transform_matrix", p).unwrap();
        assert_eq!(
            m.row(3).iter().copied().collect::<Vec<_>>(),
            [0.0, 0.0, 0.0, 1.0]
        );
        assert_eq!(m[(2, 1)], 1.0);
        let bad: JsonMatrix = vec![vec![Some(1.0); 3]; 4];
        let e = to_matrix::<4, 4>(&bad, "transform_matrix", p).unwrap_err();
        assert!(
            e.to_string().contains("x.json") && e.to_string().contains("4x4"),
            "{e}"
        );
        let with_null: JsonMatrix = vec![vec![None, Some(0.0), Some(0.0)]; 3];
        assert!(to_matrix::<3, 3>(&with_null, "K", p).unwrap()[(0, 0)].is_nan());
        let k4: JsonMatrix = (0..4)
            .map(|i| (0..4).map(|j| Some((4 * i + j) as f64)).collect())
            .collect();
        assert_eq!(to_matrix3_or_4(&k4, "K", p).unwrap()[(2, 2)], 10.0);
    }
}
