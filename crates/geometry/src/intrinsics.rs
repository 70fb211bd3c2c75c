//! Pinhole intrinsics in continuous, corner-origin pixel coordinates.

use nalgebra::{Matrix3, Point2};
use serde::{Deserialize, Serialize};

use crate::GeometryError;

/// Pinhole camera intrinsics.
///
/// Coordinates are *continuous* with the origin at the top-left image **corner**: pixel
/// `(i, j)` (column, row) covers `[i, i+1) x [j, j+1)` and has its centre at `(i + 0.5, j + 0.5)`.
/// A centred 800 px camera therefore has `cx = cy = 400`. In this convention scaling the
/// image scales every parameter by the same factor, with no half-pixel corrections.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "IntrinsicsRepr", into = "IntrinsicsRepr")]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x (continuous coordinates, corner origin).
    pub cx: f64,
    /// Principal point y (continuous coordinates, corner origin).
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

// Deserialising goes through `new` so a file cannot smuggle in a zero focal length.
#[derive(Serialize, Deserialize)]
struct IntrinsicsRepr {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
}

impl TryFrom<IntrinsicsRepr> for Intrinsics {
    type Error = GeometryError;
    fn try_from(r: IntrinsicsRepr) -> Result<Self, Self::Error> {
        Intrinsics::new(r.fx, r.fy, r.cx, r.cy, r.width, r.height)
    }
}

impl From<Intrinsics> for IntrinsicsRepr {
    fn from(k: Intrinsics) -> Self {
        IntrinsicsRepr {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            width: k.width,
            height: k.height,
        }
    }
}

impl Intrinsics {
    /// Validated constructor: all values finite, focal lengths positive, size nonzero.
    pub fn new(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        width: u32,
        height: u32,
    ) -> Result<Self, GeometryError> {
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) {
            return Err(GeometryError::non_finite("intrinsics"));
        }
        if fx <= 0.0 || fy <= 0.0 {
            return Err(GeometryError::InvalidIntrinsics {
                detail: format!("focal lengths must be positive, got fx = {fx}, fy = {fy}"),
            });
        }
        if width == 0 || height == 0 {
            return Err(GeometryError::InvalidIntrinsics {
                detail: format!("image size must be nonzero, got {width}x{height}"),
            });
        }
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        })
    }

    /// From a horizontal field of view in radians (NeRF's `camera_angle_x`):
    /// `f = 0.5 * W / tan(0.5 * angle)`, square pixels, principal point at the image centre.
    pub fn from_fov_x(camera_angle_x: f64, width: u32, height: u32) -> Result<Self, GeometryError> {
        if !camera_angle_x.is_finite() {
            return Err(GeometryError::non_finite("camera_angle_x"));
        }
        if camera_angle_x <= 0.0 || camera_angle_x >= std::f64::consts::PI {
            return Err(GeometryError::InvalidIntrinsics {
                detail: format!("camera_angle_x must lie in (0, pi), got {camera_angle_x}"),
            });
        }
        let f = 0.5 * f64::from(width) / (0.5 * camera_angle_x).tan();
        Self::new(
            f,
            f,
            0.5 * f64::from(width),
            0.5 * f64::from(height),
            width,
            height,
        )
    }

    /// From an OpenCV camera matrix `K`. OpenCV puts pixel centres at integer coordinates,
    /// so the principal point moves by +0.5 (399.5 at 800 px becomes 400). Skew is ignored.
    pub fn from_opencv_matrix(
        k: &Matrix3<f64>,
        width: u32,
        height: u32,
    ) -> Result<Self, GeometryError> {
        if !k.iter().all(|v| v.is_finite()) {
            return Err(GeometryError::non_finite("camera matrix K"));
        }
        if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
            return Err(GeometryError::InvalidIntrinsics {
                detail: format!(
                    "K must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got rows \
                     [{}, {}, {}] and [{}, {}, {}]",
                    k[(1, 0)],
                    k[(1, 1)],
                    k[(1, 2)],
                    k[(2, 0)],
                    k[(2, 1)],
                    k[(2, 2)]
                ),
            });
        }
        Self::new(
            k[(0, 0)],
            k[(1, 1)],
            k[(0, 2)] + 0.5,
            k[(1, 2)] + 0.5,
            width,
            height,
        )
    }

    /// The OpenCV camera matrix (pixel centres at integers): inverse of
    /// [`Intrinsics::from_opencv_matrix`].
    pub fn to_opencv_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx,
            0.0,
            self.cx - 0.5,
            0.0,
            self.fy,
            self.cy - 0.5,
            0.0,
            0.0,
            1.0,
        )
    }

    /// The same camera for an image resampled to `width x height`: x parameters scale by
    /// `width / self.width`, y parameters by `height / self.height` (exact in this convention).
    pub fn scaled(&self, width: u32, height: u32) -> Result<Self, GeometryError> {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Self::new(
            self.fx * sx,
            self.fy * sy,
            self.cx * sx,
            self.cy * sy,
            width,
            height,
        )
    }

    /// Whether a continuous point lies on the image: `0 <= u < width` and `0 <= v < height`.
    pub fn contains(&self, p: Point2<f64>) -> bool {
        p.x >= 0.0 && p.y >= 0.0 && p.x < f64::from(self.width) && p.y < f64::from(self.height)
    }

    /// Centre of pixel `(i, j)` (column, row): `(i + 0.5, j + 0.5)`.
    pub fn pixel_center(i: u32, j: u32) -> Point2<f64> {
        Point2::new(f64::from(i) + 0.5, f64::from(j) + 0.5)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NEF_ANGLE: f64 = 0.6911110281944275;

    #[test]
    fn fov_matches_nerf_focal() {
        let k = Intrinsics::from_fov_x(NEF_ANGLE, 800, 800).unwrap();
        // 0.5 * 800 / tan(0.5 * angle); the JSON K (computed in f32 upstream) says 1111.11137.
        assert!((k.fx - 1111.1113429040224).abs() < 1e-9, "{}", k.fx);
        assert_eq!(k.fx, k.fy);
        assert_eq!((k.cx, k.cy), (400.0, 400.0));
    }

    #[test]
    fn scaling_800_to_400() {
        let k = Intrinsics::from_fov_x(NEF_ANGLE, 800, 800).unwrap();
        let h = k.scaled(400, 400).unwrap();
        assert!((h.fx - 555.5556714520112).abs() < 1e-9, "{}", h.fx);
        assert_eq!(h.fx, k.fx / 2.0);
        assert_eq!((h.cx, h.cy), (200.0, 200.0));
        assert_eq!((h.width, h.height), (400, 400));
        // Anisotropic scaling scales each axis on its own.
        let a = Intrinsics::new(100.0, 80.0, 50.0, 30.0, 100, 60)
            .unwrap()
            .scaled(50, 120)
            .unwrap();
        assert_eq!((a.fx, a.fy, a.cx, a.cy), (50.0, 160.0, 25.0, 60.0));
        assert!(k.scaled(0, 400).is_err());
    }

    #[test]
    fn opencv_matrix_shifts_half_pixel() {
        let k = Matrix3::new(1111.0, 0.0, 399.5, 0.0, 1111.0, 399.5, 0.0, 0.0, 1.0);
        let i = Intrinsics::from_opencv_matrix(&k, 800, 800).unwrap();
        assert_eq!((i.cx, i.cy), (400.0, 400.0));
        assert_eq!(i.to_opencv_matrix(), k);
        let bad = Matrix3::new(1111.0, 0.0, 399.5, 0.0, 1111.0, 399.5, 0.0, 0.0, 2.0);
        assert!(Intrinsics::from_opencv_matrix(&bad, 800, 800).is_err());
    }

    #[test]
    fn validation() {
        assert!(matches!(
            Intrinsics::new(f64::NAN, 1.0, 0.0, 0.0, 1, 1),
            Err(GeometryError::NonFinite { .. })
        ));
        assert!(matches!(
            Intrinsics::new(-1.0, 1.0, 0.0, 0.0, 1, 1),
            Err(GeometryError::InvalidIntrinsics { .. })
        ));
        assert!(Intrinsics::new(1.0, 1.0, 0.0, 0.0, 0, 1).is_err());
        assert!(Intrinsics::from_fov_x(0.0, 8, 8).is_err());
        assert!(Intrinsics::from_fov_x(f64::INFINITY, 8, 8).is_err());
    }

    #[test]
    fn contains_is_half_open() {
        let k = Intrinsics::new(10.0, 10.0, 2.0, 2.0, 4, 3).unwrap();
        assert!(k.contains(Point2::new(0.0, 0.0)));
        assert!(k.contains(Point2::new(3.999, 2.999)));
        assert!(!k.contains(Point2::new(4.0, 1.0)));
        assert!(!k.contains(Point2::new(1.0, 3.0)));
        assert!(!k.contains(Point2::new(-0.001, 1.0)));
        assert!(!k.contains(Point2::new(f64::NAN, 1.0)));
        assert_eq!(Intrinsics::pixel_center(3, 2), Point2::new(3.5, 2.5));
    }

    #[test]
    fn serde_validates() {
        let k = Intrinsics::new(10.0, 11.0, 2.0, 3.0, 4, 5).unwrap();
        let s = serde_json::to_string(&k).unwrap();
        assert_eq!(serde_json::from_str::<Intrinsics>(&s).unwrap(), k);
        let bad = r#"{"fx":0,"fy":1,"cx":0,"cy":0,"width":4,"height":4}"#;
        assert!(serde_json::from_str::<Intrinsics>(bad).is_err());
    }
}
