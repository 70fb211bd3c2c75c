//! Object specs: the small serde types that suite files list.

use std::path::Path;

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::SynthError;

/// One synthetic object: a name, a shape and a placement.
///
/// JSON: `{"name": "hex-nut", "shape": {"kind": "prism", "sides": 6, "radius": 0.5,
/// "height": 0.3, "bore": 0.2}, "transform": {"rotate_deg": [20, 0, 35]}}`.
/// The object is normalised into the unit cube afterwards, so the transform's scale and
/// translation only matter inside unions; its rotation sets the pose seen by the cameras.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Name, used for folder names and error messages.
    pub name: String,
    /// The solid.
    pub shape: Shape,
    /// Placement before normalisation.
    #[serde(default, skip_serializing_if = "Transform::is_identity")]
    pub transform: Transform,
}

impl ObjectSpec {
    /// Parses a spec from JSON text; `name_for_errors` names the source in errors.
    pub fn from_json_str(s: &str, name_for_errors: &Path) -> Result<Self, SynthError> {
        serde_json::from_str(s).map_err(|e| SynthError::Parse {
            path: name_for_errors.to_path_buf(),
            detail: e.to_string(),
        })
    }

    /// Reads a spec file.
    pub fn read_json(path: impl AsRef<Path>) -> Result<Self, SynthError> {
        let path = path.as_ref();
        let s = std::fs::read_to_string(path).map_err(|e| SynthError::io(path, e))?;
        Self::from_json_str(&s, path)
    }

    /// Pretty JSON of this spec, with innermost arrays on one line.
    pub fn to_json_string(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        compact_arrays(&serde_json::to_string_pretty(self).unwrap_or_default())
    }
}

/// A circular through-bore along the shape's z axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bore {
    /// Radius of the hole.
    pub radius: f64,
    /// Centre of the hole in the shape's xy plane.
    #[serde(default, skip_serializing_if = "is_zero2")]
    pub center: [f64; 2],
}

/// The solids. Every shape stands on z = 0 in its own frame, centred on the z axis
/// (extrusions keep their polygon's coordinates), with z as the extrusion axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// Axis-aligned box `size = [x, y, z]`, optionally with a bore along z.
    Box {
        /// Edge lengths.
        size: [f64; 3],
        /// Optional through-hole along z.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        bore: Option<Bore>,
    },
    /// Prism over a regular polygon with `sides` corners on a circle of `radius`
    /// (a hex nut is `sides: 6` with a `bore`).
    Prism {
        /// Number of corners (3 to 64).
        sides: u32,
        /// Circumradius.
        radius: f64,
        /// Height along z.
        height: f64,
        /// Optional centred bore radius.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        bore: Option<f64>,
    },
    /// Extrusion of a simple polygon (convex or not) along z.
    Extrusion {
        /// Polygon corners `[x, y]`, either orientation, no repeated closing point.
        polygon: Vec<[f64; 2]>,
        /// Height along z.
        height: f64,
        /// Optional through-hole; needs every corner visible from its centre.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        bore: Option<Bore>,
    },
    /// Circular cylinder, optionally a tube (centred bore).
    Cylinder {
        /// Radius.
        radius: f64,
        /// Height.
        height: f64,
        /// Optional centred bore radius.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        bore: Option<f64>,
    },
    /// Cone (`top_radius` 0) or frustum; circular, or a regular pyramid with `sides`.
    Cone {
        /// Radius at z = 0.
        bottom_radius: f64,
        /// Radius at z = height; 0 makes an apex.
        top_radius: f64,
        /// Height.
        height: f64,
        /// Regular-polygon cross-section with this many corners; circular when absent.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        sides: Option<u32>,
    },
    /// A box whose four top edges are chamfered at 45 degrees by `chamfer`.
    ChamferedBox {
        /// Edge lengths.
        size: [f64; 3],
        /// Chamfer leg length.
        chamfer: f64,
    },
    /// A box whose four vertical edges are filleted with `radius` (a rounded-rectangle
    /// extrusion). The fillets' tangent boundaries are smooth, so not sharp edges.
    RoundedBox {
        /// Edge lengths.
        size: [f64; 3],
        /// Fillet radius, less than half the shorter side.
        radius: f64,
    },
    /// A cylinder whose top rim is filleted with `fillet`: only the bottom rim stays sharp.
    FilletedCylinder {
        /// Radius.
        radius: f64,
        /// Height.
        height: f64,
        /// Fillet radius (less than both radius and height).
        fillet: f64,
    },
    /// Solids stacked along z, each centred on the axis (plus `offset`) and standing on the
    /// previous one's top face. At each contact the smaller footprint must lie strictly
    /// inside the larger face, so every part's sharp edges stay sharp edges of the union.
    Stack {
        /// Bottom part first.
        parts: Vec<StackPart>,
    },
    /// Solids placed by their own transforms; their bounding boxes must not touch.
    Union {
        /// The parts.
        parts: Vec<UnionPart>,
    },
}

/// One level of a [`Shape::Stack`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackPart {
    /// The solid (not itself a stack or union).
    pub shape: Shape,
    /// Shift in xy from the stack axis.
    #[serde(default, skip_serializing_if = "is_zero2")]
    pub offset: [f64; 2],
}

/// One solid of a [`Shape::Union`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnionPart {
    /// The solid.
    pub shape: Shape,
    /// Its placement inside the union.
    #[serde(default, skip_serializing_if = "Transform::is_identity")]
    pub transform: Transform,
}

/// A similarity transform: `p' = scale * Rz Ry Rx p + translate` (x rotation first).
/// Scale is uniform so circles stay circles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Transform {
    /// Translation.
    pub translate: [f64; 3],
    /// Rotations about x, y, z in degrees, applied in that order (extrinsic axes).
    pub rotate_deg: [f64; 3],
    /// Uniform scale (positive).
    pub scale: f64,
}

impl Default for Transform {
    fn default() -> Self {
        Self {
            translate: [0.0; 3],
            rotate_deg: [0.0; 3],
            scale: 1.0,
        }
    }
}

fn is_zero2(v: &[f64; 2]) -> bool {
    *v == [0.0, 0.0]
}

impl Transform {
    /// True for the identity (the default, omitted when writing specs).
    pub fn is_identity(&self) -> bool {
        *self == Self::default()
    }

    /// The rotation matrix `Rz Ry Rx`.
    pub fn rotation(&self) -> Matrix3<f64> {
        let [rx, ry, rz] = self.rotate_deg.map(f64::to_radians);
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), rz)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), ry)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), rx);
        *r.matrix()
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        let t = Vector3::from(self.translate);
        Point3::from(self.scale * (self.rotation() * p.coords) + t)
    }

    pub(crate) fn validate(&self, object: &str) -> Result<(), SynthError> {
        let finite = self
            .translate
            .iter()
            .chain(&self.rotate_deg)
            .all(|v| v.is_finite());
        if !finite || !self.scale.is_finite() || self.scale <= 0.0 {
            return Err(SynthError::spec(
                object,
                format!(
                    "transform needs finite values and a positive scale, got {:?}",
                    self
                ),
            ));
        }
        Ok(())
    }
}

/// Puts every array that holds no array or object on one line: `[1.0, 2.0]`.
fn compact_arrays(pretty: &str) -> String {
    let mut out = String::with_capacity(pretty.len());
    let mut rest = pretty;
    while let Some(open) = rest.find('[') {
        out.push_str(&rest[..=open]);
        rest = &rest[open + 1..];
        let close = rest.find(']').unwrap_or(rest.len());
        let inner = &rest[..close];
        if inner.contains(['[', '{']) {
            continue;
        }
        let items: Vec<&str> = inner.split(',').map(str::trim).collect();
        out.push_str(&items.join(", "));
        rest = &rest[close..];
    }
    out.push_str(rest);
    out
}
