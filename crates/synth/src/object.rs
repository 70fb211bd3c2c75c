//! From specs to solids: shapes, stacks, unions, and the ABC-NEF normalisation.

use nalgebra::{Point3, Vector3};
use nef_curves::{Curve, CurveSet};

use crate::SynthError;
use crate::mesh::{
    Contact, FILLET_SEGMENTS, Hole, Level, Mesh, Outline, Part, inside, loft, loop_loop_dist,
};
use crate::spec::{Bore, ObjectSpec, Shape};

/// Largest corner count of a regular prism or pyramid.
pub const MAX_SIDES: u32 = 64;
/// Relative gap that touching-but-separate boundaries must keep (stack contacts, unions).
const CLEARANCE: f64 = 1e-6;

/// One solid of an object, in the world frame.
#[derive(Debug, Clone)]
pub struct Solid {
    /// Its closed triangle mesh.
    pub mesh: Mesh,
    /// Its sharp feature curves (exact mesh edges).
    pub curves: Vec<Curve>,
}

/// A built object in the ABC-NEF world frame: the unit cube, centred at (0.5, 0.5, 0.5),
/// longest side 1.
#[derive(Debug, Clone)]
pub struct SynthObject {
    /// The spec's name.
    pub name: String,
    /// The solids (one for plain shapes, several for stacks and unions).
    pub solids: Vec<Solid>,
    /// All solids' meshes in one (for rendering and OBJ output).
    pub mesh: Mesh,
    /// All sharp curves: lines for straight edges, closed or open polylines for circles
    /// and arcs (vertices on the true curve, chords within 4e-5 of it).
    pub curves: CurveSet,
    /// Normalisation `world = scale * (p - center) + 0.5` from the transformed spec frame.
    pub scale: f64,
    /// The bounding-box centre the normalisation moves to (0.5, 0.5, 0.5).
    pub center: Point3<f64>,
}

impl SynthObject {
    /// True when every sharp curve is a straight line.
    pub fn is_line_only(&self) -> bool {
        self.curves
            .curves
            .iter()
            .all(|c| matches!(c, Curve::Line { .. }))
    }
}

/// Builds an object: its solids, transformed by the spec's transform and normalised into
/// the unit cube like ABC-NEF (scale `1 / max extent`, bounding-box centre to 0.5).
pub fn build(spec: &ObjectSpec) -> Result<SynthObject, SynthError> {
    let name = spec.name.as_str();
    if name.is_empty() {
        return Err(SynthError::spec("<unnamed>", "object name is empty"));
    }
    spec.transform.validate(name)?;
    let mut parts = build_shape(&spec.shape, name)?;
    for p in &mut parts {
        p.map_points(|q| spec.transform.apply(q));
    }
    let mut mesh = Mesh::default();
    for p in &parts {
        mesh.append(&p.mesh);
    }
    let (lo, hi) = mesh
        .bounds()
        .ok_or_else(|| SynthError::spec(name, "object has no geometry"))?;
    let extent = (hi - lo).max();
    if !(extent.is_finite() && extent > 0.0) {
        return Err(SynthError::spec(
            name,
            format!("object has zero size (extent {extent})"),
        ));
    }
    let scale = 1.0 / extent;
    let center = nalgebra::center(&lo, &hi);
    let norm = |p: &Point3<f64>| Point3::from(scale * (p - center) + Vector3::repeat(0.5));
    let solids: Vec<Solid> = parts
        .iter()
        .map(|p| Solid {
            mesh: p.mesh.map_points(norm),
            curves: p.curves.iter().map(|c| c.map_points(norm)).collect(),
        })
        .collect();
    let mesh = mesh.map_points(norm);
    let curves = CurveSet::new(solids.iter().flat_map(|s| s.curves.clone()).collect());
    Ok(SynthObject {
        name: name.to_owned(),
        solids,
        mesh,
        curves,
        scale,
        center,
    })
}

fn positive(object: &str, what: &str, v: f64) -> Result<f64, SynthError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(SynthError::spec(
            object,
            format!("{what} must be positive and finite, got {v}"),
        ))
    }
}

fn sides_ok(object: &str, sides: u32) -> Result<usize, SynthError> {
    if (3..=MAX_SIDES).contains(&sides) {
        Ok(sides as usize)
    } else {
        Err(SynthError::spec(
            object,
            format!("sides must be 3 to {MAX_SIDES}, got {sides}"),
        ))
    }
}

fn extrude(
    outline: Outline,
    height: f64,
    hole: Option<Hole>,
    object: &str,
) -> Result<Part, SynthError> {
    let levels = vec![
        Level {
            z: 0.0,
            outline: outline.clone(),
            crease: true,
        },
        Level {
            z: height,
            outline,
            crease: true,
        },
    ];
    loft(levels, None, hole, object)
}

fn bore_hole(object: &str, b: &Bore) -> Result<Hole, SynthError> {
    positive(object, "bore radius", b.radius)?;
    Ok(Hole {
        center: b.center,
        radius: b.radius,
    })
}

fn centred_hole(object: &str, r: Option<f64>) -> Result<Option<Hole>, SynthError> {
    r.map(|radius| {
        bore_hole(
            object,
            &Bore {
                radius,
                center: [0.0, 0.0],
            },
        )
    })
    .transpose()
}

/// Builds the parts of a shape in its own frame.
fn build_shape(shape: &Shape, object: &str) -> Result<Vec<Part>, SynthError> {
    let one = |p: Result<Part, SynthError>| p.map(|p| vec![p]);
    match shape {
        Shape::Box { size, bore } => {
            let [x, y, z] = size_ok(object, size)?;
            let hole = bore.as_ref().map(|b| bore_hole(object, b)).transpose()?;
            one(extrude(Outline::rect(x, y), z, hole, object))
        }
        Shape::Prism {
            sides,
            radius,
            height,
            bore,
        } => {
            let n = sides_ok(object, *sides)?;
            let r = positive(object, "radius", *radius)?;
            let h = positive(object, "height", *height)?;
            one(extrude(
                Outline::regular(n, r),
                h,
                centred_hole(object, *bore)?,
                object,
            ))
        }
        Shape::Extrusion {
            polygon,
            height,
            bore,
        } => {
            let outline = Outline::corners(polygon.clone());
            outline.validate_simple(object)?;
            let h = positive(object, "height", *height)?;
            let hole = bore.as_ref().map(|b| bore_hole(object, b)).transpose()?;
            one(extrude(outline, h, hole, object))
        }
        Shape::Cylinder {
            radius,
            height,
            bore,
        } => {
            let r = positive(object, "radius", *radius)?;
            let h = positive(object, "height", *height)?;
            one(extrude(
                Outline::circle(r),
                h,
                centred_hole(object, *bore)?,
                object,
            ))
        }
        Shape::Cone {
            bottom_radius,
            top_radius,
            height,
            sides,
        } => {
            let r0 = positive(object, "bottom_radius", *bottom_radius)?;
            let h = positive(object, "height", *height)?;
            if !(top_radius.is_finite() && *top_radius >= 0.0) {
                return Err(SynthError::spec(
                    object,
                    format!("top_radius must be >= 0 and finite, got {top_radius}"),
                ));
            }
            let base = match sides {
                Some(s) => Outline::regular(sides_ok(object, *s)?, r0),
                None => Outline::circle(r0),
            };
            let mut levels = vec![Level {
                z: 0.0,
                outline: base.clone(),
                crease: true,
            }];
            let apex = if *top_radius > 0.0 {
                levels.push(Level {
                    z: h,
                    outline: base.scaled(top_radius / r0),
                    crease: true,
                });
                None
            } else {
                Some(h)
            };
            one(loft(levels, apex, None, object))
        }
        Shape::ChamferedBox { size, chamfer } => {
            let [x, y, z] = size_ok(object, size)?;
            let c = positive(object, "chamfer", *chamfer)?;
            if c >= 0.5 * x.min(y) || c >= z {
                return Err(SynthError::spec(
                    object,
                    format!("chamfer {c} must be less than half the shorter side and the height"),
                ));
            }
            let levels = vec![
                Level {
                    z: 0.0,
                    outline: Outline::rect(x, y),
                    crease: true,
                },
                Level {
                    z: z - c,
                    outline: Outline::rect(x, y),
                    crease: true,
                },
                Level {
                    z,
                    outline: Outline::rect(x - 2.0 * c, y - 2.0 * c),
                    crease: true,
                },
            ];
            one(loft(levels, None, None, object))
        }
        Shape::RoundedBox { size, radius } => {
            let [x, y, z] = size_ok(object, size)?;
            let r = positive(object, "radius", *radius)?;
            if r >= 0.5 * x.min(y) {
                return Err(SynthError::spec(
                    object,
                    format!("fillet radius {r} must be less than half the shorter side"),
                ));
            }
            one(extrude(Outline::rounded_rect(x, y, r), z, None, object))
        }
        Shape::FilletedCylinder {
            radius,
            height,
            fillet,
        } => {
            let r = positive(object, "radius", *radius)?;
            let h = positive(object, "height", *height)?;
            let f = positive(object, "fillet", *fillet)?;
            if f >= r || f >= h {
                return Err(SynthError::spec(
                    object,
                    format!("fillet {f} must be less than the radius and the height"),
                ));
            }
            let base = Outline::circle(1.0);
            let mut levels = vec![Level {
                z: 0.0,
                outline: base.scaled(r),
                crease: true,
            }];
            // The fillet meets wall and cap tangentially: its rings are not sharp.
            for s in 0..=FILLET_SEGMENTS {
                let a = std::f64::consts::FRAC_PI_2 * s as f64 / FILLET_SEGMENTS as f64;
                levels.push(Level {
                    z: h - f + f * a.sin(),
                    outline: base.scaled(r - f + f * a.cos()),
                    crease: false,
                });
            }
            one(loft(levels, None, None, object))
        }
        Shape::Stack { parts } => build_stack(parts, object),
        Shape::Union { parts } => {
            let mut groups = Vec::with_capacity(parts.len());
            for (k, up) in parts.iter().enumerate() {
                up.transform.validate(object)?;
                let mut ps = build_shape(&up.shape, object)?;
                for p in &mut ps {
                    p.map_points(|q| up.transform.apply(q));
                }
                if ps.is_empty() {
                    return Err(SynthError::spec(object, format!("union part {k} is empty")));
                }
                groups.push(ps);
            }
            if groups.is_empty() {
                return Err(SynthError::spec(object, "union has no parts"));
            }
            check_union_disjoint(&groups, object)?;
            Ok(groups.into_iter().flatten().collect())
        }
    }
}

fn size_ok(object: &str, size: &[f64; 3]) -> Result<[f64; 3], SynthError> {
    for (v, axis) in size.iter().zip(["x", "y", "z"]) {
        positive(object, &format!("size {axis}"), *v)?;
    }
    Ok(*size)
}

fn build_stack(parts: &[crate::spec::StackPart], object: &str) -> Result<Vec<Part>, SynthError> {
    if parts.is_empty() {
        return Err(SynthError::spec(object, "stack has no parts"));
    }
    let mut out: Vec<Part> = Vec::with_capacity(parts.len());
    let mut z = 0.0;
    for (k, sp) in parts.iter().enumerate() {
        if matches!(sp.shape, Shape::Stack { .. } | Shape::Union { .. }) {
            return Err(SynthError::spec(
                object,
                format!("stack part {k} must be a single solid, not a stack or union"),
            ));
        }
        if !sp.offset.iter().all(|v| v.is_finite()) {
            return Err(SynthError::spec(
                object,
                format!("stack part {k}: offset is not finite"),
            ));
        }
        let mut built = build_shape(&sp.shape, object)?;
        let Some(mut part) = built.pop() else {
            return Err(SynthError::spec(object, format!("stack part {k} is empty")));
        };
        let [dx, dy] = sp.offset;
        let shift = |c: &Contact| Contact {
            outline: c.outline.iter().map(|p| [p[0] + dx, p[1] + dy]).collect(),
            holes: c
                .holes
                .iter()
                .map(|h| h.iter().map(|p| [p[0] + dx, p[1] + dy]).collect())
                .collect(),
        };
        part.bottom = shift(&part.bottom);
        part.top = shift(&part.top);
        part.map_points(|p| p + Vector3::new(dx, dy, z));
        if let Some(below) = out.last() {
            check_contact(&below.top, &part.bottom, k, object)?;
        }
        z += part.height;
        out.push(part);
    }
    Ok(out)
}

/// At a stack contact, one footprint must lie strictly inside the other's face (clear of
/// its holes), so that no edge of either part vanishes or gets split by the union.
fn check_contact(
    lower: &Contact,
    upper: &Contact,
    k: usize,
    object: &str,
) -> Result<(), SynthError> {
    let err = |why: &str| {
        Err(SynthError::spec(
            object,
            format!("stack part {k} cannot stand on part {}: {why}", k - 1),
        ))
    };
    if lower.outline.is_empty() {
        return err("the part below ends in an apex");
    }
    let scale = lower
        .outline
        .iter()
        .chain(&upper.outline)
        .map(|p| p[0].abs().max(p[1].abs()))
        .fold(1e-300, f64::max);
    let tol = CLEARANCE * scale;
    let a: Vec<&Vec<[f64; 2]>> = std::iter::once(&lower.outline)
        .chain(&lower.holes)
        .collect();
    let b: Vec<&Vec<[f64; 2]>> = std::iter::once(&upper.outline)
        .chain(&upper.holes)
        .collect();
    for p in &a {
        for q in &b {
            if loop_loop_dist(p, q) <= tol {
                return err("their outlines or bores touch or cross (edges would merge)");
            }
        }
    }
    let (small, large) = if inside(upper.outline[0], &lower.outline) {
        (upper, lower)
    } else if inside(lower.outline[0], &upper.outline) {
        (lower, upper)
    } else {
        return err("neither footprint lies inside the other");
    };
    if large.holes.iter().any(|h| inside(small.outline[0], h)) {
        return err("the smaller footprint lies inside the other part's bore");
    }
    Ok(())
}

fn check_union_disjoint(groups: &[Vec<Part>], object: &str) -> Result<(), SynthError> {
    let boxes: Vec<(Point3<f64>, Point3<f64>)> = groups
        .iter()
        .map(|g| {
            let mut m = Mesh::default();
            for p in g {
                m.append(&p.mesh);
            }
            m.bounds().unwrap_or((Point3::origin(), Point3::origin()))
        })
        .collect();
    let scale = boxes
        .iter()
        .map(|(lo, hi)| lo.coords.amax().max(hi.coords.amax()))
        .fold(1e-300, f64::max);
    for i in 0..boxes.len() {
        for j in i + 1..boxes.len() {
            let (a, b) = (boxes[i], boxes[j]);
            let gap = (0..3)
                .map(|d| (b.0[d] - a.1[d]).max(a.0[d] - b.1[d]))
                .fold(f64::NEG_INFINITY, f64::max);
            if gap <= CLEARANCE * scale {
                return Err(SynthError::spec(
                    object,
                    format!(
                        "union parts {i} and {j} touch or overlap (their bounding boxes must be apart; use a stack for parts that touch)"
                    ),
                ));
            }
        }
    }
    Ok(())
}
