//! Triangle meshes and the loft builder that makes every solid: stacked rings of a 2D
//! outline, with caps, an optional circular bore, and the sharp feature curves recorded
//! while building (so they are exact mesh edges, not detected afterwards).

use std::path::Path;

use nalgebra::{Point3, Vector3};
use nef_curves::Curve;

use crate::SynthError;

/// Segments of a full circle. A chord of a 256-gon inscribed in a circle of radius r
/// strays at most `r (1 - cos(pi / 256)) = 7.5e-5 r` from the circle, under 4e-5 for any
/// circle inside the unit cube, so circles are exact to < 1e-4 as fine polylines.
pub const CIRCLE_SEGMENTS: usize = 256;
/// Segments of a quarter arc (rounded corners), the same angular step as a full circle.
pub const QUARTER_SEGMENTS: usize = CIRCLE_SEGMENTS / 4;
/// Segments of a fillet's quarter-circle profile (mesh only; 2.8 degrees per facet).
pub const FILLET_SEGMENTS: usize = 32;
/// Relative tolerance for collinearity of outline pieces (they are lines when straight).
const COLLINEAR_TOL: f64 = 1e-9;

/// An indexed triangle mesh (closed and consistently oriented for every built solid:
/// normals point out of the solid).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Adds `other`'s triangles (re-indexed) to this mesh.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// The same mesh with every vertex mapped by `f`.
    pub fn map_points(&self, f: impl Fn(&Point3<f64>) -> Point3<f64>) -> Mesh {
        Mesh {
            vertices: self.vertices.iter().map(f).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The three corners of triangle `t`.
    pub fn corners(&self, t: usize) -> [Point3<f64>; 3] {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    /// Unit outward normal of triangle `t` (zero for a degenerate triangle).
    pub fn face_normal(&self, t: usize) -> Vector3<f64> {
        let [a, b, c] = self.corners(t);
        (b - a)
            .cross(&(c - a))
            .try_normalize(0.0)
            .unwrap_or_default()
    }

    /// Bounding box `(min, max)`; `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let first = *self.vertices.first()?;
        Some(
            self.vertices
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
        )
    }

    /// Writes a Wavefront OBJ (`v` and `f` lines), atomically.
    pub fn write_obj(&self, path: impl AsRef<Path>) -> Result<(), SynthError> {
        let path = path.as_ref();
        nef_io::write_atomic(path, |w| {
            writeln!(w, "# written by nef-synth")?;
            for v in &self.vertices {
                writeln!(w, "v {} {} {}", v.x, v.y, v.z)?;
            }
            for t in &self.triangles {
                writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
            Ok(())
        })?;
        Ok(())
    }
}

/// What an outline vertex is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum VKind {
    /// A sharp corner: the wall edge through it is a sharp curve; curves break here.
    Corner,
    /// A tangent point between a straight side and an arc: curves break, wall is smooth.
    Break,
    /// Inside an arc or a straight side: nothing.
    Smooth,
}

/// A closed 2D outline, counter-clockwise.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Outline {
    pub pts: Vec<[f64; 2]>,
    pub kinds: Vec<VKind>,
}

impl Outline {
    pub fn corners(pts: Vec<[f64; 2]>) -> Self {
        let kinds = vec![VKind::Corner; pts.len()];
        let mut o = Self { pts, kinds };
        if o.signed_area() < 0.0 {
            o.pts.reverse();
            o.kinds.reverse();
        }
        o
    }

    pub fn rect(sx: f64, sy: f64) -> Self {
        let (x, y) = (0.5 * sx, 0.5 * sy);
        Self::corners(vec![[-x, -y], [x, -y], [x, y], [-x, y]])
    }

    pub fn regular(sides: usize, radius: f64) -> Self {
        let pts = (0..sides)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / sides as f64;
                [radius * a.cos(), radius * a.sin()]
            })
            .collect();
        Self::corners(pts)
    }

    pub fn circle(radius: f64) -> Self {
        let mut o = Self::regular(CIRCLE_SEGMENTS, radius);
        o.kinds.fill(VKind::Smooth);
        o
    }

    /// A rectangle with its corners rounded by quarter arcs of `r` (0 < r < half side).
    pub fn rounded_rect(sx: f64, sy: f64, r: f64) -> Self {
        let (hx, hy) = (0.5 * sx - r, 0.5 * sy - r);
        let mut pts = Vec::new();
        let mut kinds = Vec::new();
        for (q, (cx, cy)) in [(hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)]
            .into_iter()
            .enumerate()
        {
            let a0 = std::f64::consts::FRAC_PI_2 * (q as f64 - 1.0);
            for s in 0..=QUARTER_SEGMENTS {
                let a = a0 + std::f64::consts::FRAC_PI_2 * s as f64 / QUARTER_SEGMENTS as f64;
                pts.push([cx + r * a.cos(), cy + r * a.sin()]);
                kinds.push(if s == 0 || s == QUARTER_SEGMENTS {
                    VKind::Break
                } else {
                    VKind::Smooth
                });
            }
        }
        Self { pts, kinds }
    }

    pub fn scaled(&self, s: f64) -> Self {
        Self {
            pts: self.pts.iter().map(|p| [s * p[0], s * p[1]]).collect(),
            kinds: self.kinds.clone(),
        }
    }

    pub fn signed_area(&self) -> f64 {
        let n = self.pts.len();
        (0..n)
            .map(|i| {
                let (a, b) = (self.pts[i], self.pts[(i + 1) % n]);
                a[0] * b[1] - a[1] * b[0]
            })
            .sum::<f64>()
            * 0.5
    }

    /// Largest distance of a vertex from the origin.
    pub fn radius(&self) -> f64 {
        self.pts
            .iter()
            .map(|p| p[0].hypot(p[1]))
            .fold(0.0, f64::max)
    }

    /// Checks that the polygon is simple: at least 3 corners, no repeated or collinear
    /// corners, no crossing sides.
    pub fn validate_simple(&self, object: &str) -> Result<(), SynthError> {
        let n = self.pts.len();
        if n < 3 {
            return Err(SynthError::spec(
                object,
                format!("polygon needs at least 3 corners, got {n}"),
            ));
        }
        if self.pts.iter().flatten().any(|v| !v.is_finite()) {
            return Err(SynthError::spec(
                object,
                "polygon has a non-finite coordinate",
            ));
        }
        let scale = self.radius().max(f64::MIN_POSITIVE);
        for i in 0..n {
            let (a, b, c) = (
                self.pts[(i + n - 1) % n],
                self.pts[i],
                self.pts[(i + 1) % n],
            );
            let len = dist2(a, b).min(dist2(b, c));
            if len <= 1e-9 * scale {
                return Err(SynthError::spec(
                    object,
                    format!("polygon corner {i} repeats its neighbour"),
                ));
            }
            if cross(a, b, c).abs() <= 1e-9 * dist2(a, b) * dist2(b, c) {
                return Err(SynthError::spec(
                    object,
                    format!("polygon corner {i} is collinear with its neighbours (not a corner)"),
                ));
            }
        }
        for i in 0..n {
            for j in i + 1..n {
                if j == i + 1 || (i == 0 && j == n - 1) {
                    continue;
                }
                let (a, b) = (self.pts[i], self.pts[(i + 1) % n]);
                let (c, d) = (self.pts[j], self.pts[(j + 1) % n]);
                if seg_seg_dist(a, b, c, d) <= 1e-9 * scale {
                    return Err(SynthError::spec(
                        object,
                        format!("polygon sides {i} and {j} cross or touch (not a simple polygon)"),
                    ));
                }
            }
        }
        if self.signed_area().abs() <= 1e-9 * scale * scale {
            return Err(SynthError::spec(object, "polygon has zero area"));
        }
        Ok(())
    }
}

pub(crate) fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn point_seg_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist2(p, [a[0] + t * dx, a[1] + t * dy])
}

/// Distance between two 2D segments (0 when they cross).
pub(crate) fn seg_seg_dist(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> f64 {
    let (d1, d2) = (cross(a, b, c), cross(a, b, d));
    let (d3, d4) = (cross(c, d, a), cross(c, d, b));
    if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
        return 0.0;
    }
    point_seg_dist(a, c, d)
        .min(point_seg_dist(b, c, d))
        .min(point_seg_dist(c, a, b))
        .min(point_seg_dist(d, a, b))
}

/// Distance between two closed polylines.
pub(crate) fn loop_loop_dist(p: &[[f64; 2]], q: &[[f64; 2]]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..p.len() {
        let (a, b) = (p[i], p[(i + 1) % p.len()]);
        for j in 0..q.len() {
            best = best.min(seg_seg_dist(a, b, q[j], q[(j + 1) % q.len()]));
        }
    }
    best
}

/// Even-odd point-in-polygon test.
pub(crate) fn inside(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// Ear-clipping triangulation of a simple counter-clockwise polygon.
fn triangulate(pts: &[[f64; 2]], object: &str) -> Result<Vec<[usize; 3]>, SynthError> {
    let mut idx: Vec<usize> = (0..pts.len()).collect();
    let mut tris = Vec::with_capacity(pts.len().saturating_sub(2));
    while idx.len() > 3 {
        let m = idx.len();
        let ear = (0..m).find(|&k| {
            let (a, b, c) = (idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]);
            let (pa, pb, pc) = (pts[a], pts[b], pts[c]);
            if cross(pa, pb, pc) <= 0.0 {
                return false;
            }
            !idx.iter().any(|&q| {
                q != a
                    && q != b
                    && q != c
                    && cross(pa, pb, pts[q]) >= 0.0
                    && cross(pb, pc, pts[q]) >= 0.0
                    && cross(pc, pa, pts[q]) >= 0.0
            })
        });
        let Some(k) = ear else {
            return Err(SynthError::spec(
                object,
                "cannot triangulate the outline (is the polygon simple?)",
            ));
        };
        tris.push([idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]]);
        idx.remove(k);
    }
    if idx.len() == 3 {
        tris.push([idx[0], idx[1], idx[2]]);
    }
    Ok(tris)
}

/// One ring of a loft.
#[derive(Debug, Clone)]
pub(crate) struct Level {
    pub z: f64,
    pub outline: Outline,
    /// Whether the ring is a sharp edge (wall meets cap, or the wall bends).
    pub crease: bool,
}

/// A footprint where a solid can touch another one in a stack: outline and holes at `z`.
#[derive(Debug, Clone, Default)]
pub(crate) struct Contact {
    pub outline: Vec<[f64; 2]>,
    pub holes: Vec<Vec<[f64; 2]>>,
}

/// A built solid: its mesh and its exact sharp curves, in its own frame.
#[derive(Debug, Clone)]
pub(crate) struct Part {
    pub mesh: Mesh,
    pub curves: Vec<Curve>,
    pub bottom: Contact,
    pub top: Contact,
    pub height: f64,
}

impl Part {
    pub fn map_points(&mut self, f: impl Fn(&Point3<f64>) -> Point3<f64>) {
        self.mesh = self.mesh.map_points(&f);
        self.curves = self.curves.iter().map(|c| c.map_points(&f)).collect();
    }
}

/// A circular hole for [`loft`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hole {
    pub center: [f64; 2],
    pub radius: f64,
}

/// Builds a solid from rings (all with the same vertex count), closing the bottom with a
/// cap, and the top with a cap or, with `apex`, a fan to the point `(0, 0, apex)`.
/// A `hole` needs exactly two levels with the same outline (a through-bore of an
/// extrusion).
pub(crate) fn loft(
    mut levels: Vec<Level>,
    apex: Option<f64>,
    hole: Option<Hole>,
    object: &str,
) -> Result<Part, SynthError> {
    let mut inner: Option<Vec<[f64; 2]>> = None;
    if let Some(h) = hole {
        if levels.len() != 2 || apex.is_some() {
            return Err(SynthError::spec(object, "a bore needs a plain extrusion"));
        }
        let (outer, ring) = merge_with_circle(&levels[0].outline, h, object)?;
        levels[0].outline = outer.clone();
        levels[1].outline = outer;
        inner = Some(ring);
    }
    let n = levels[0].outline.pts.len();
    let mut mesh = Mesh::default();
    let mut ring_ids = Vec::with_capacity(levels.len());
    for lv in &levels {
        let base = mesh.vertices.len() as u32;
        mesh.vertices
            .extend(lv.outline.pts.iter().map(|p| Point3::new(p[0], p[1], lv.z)));
        ring_ids.push((0..n as u32).map(|i| base + i).collect::<Vec<_>>());
    }
    let mut tri = |mesh: &mut Mesh, t: [u32; 3]| {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        // Zero-area triangles (a quad collapsing at an apex-like ring) add nothing.
        if (b - a).cross(&(c - a)).norm() > 0.0 {
            mesh.triangles.push(t);
        }
    };
    let quad = |mesh: &mut Mesh, t: &mut dyn FnMut(&mut Mesh, [u32; 3]), q: [u32; 4]| {
        t(mesh, [q[0], q[1], q[2]]);
        t(mesh, [q[0], q[2], q[3]]);
    };
    for w in ring_ids.windows(2) {
        for i in 0..n {
            let j = (i + 1) % n;
            quad(&mut mesh, &mut tri, [w[0][i], w[0][j], w[1][j], w[1][i]]);
        }
    }
    let last = levels.len() - 1;
    let mut curves = Vec::new();
    match &inner {
        Some(ring) => {
            let (z0, z1) = (levels[0].z, levels[1].z);
            let mut ids = [0u32; 2];
            for (k, z) in [z0, z1].into_iter().enumerate() {
                ids[k] = mesh.vertices.len() as u32;
                mesh.vertices
                    .extend(ring.iter().map(|p| Point3::new(p[0], p[1], z)));
            }
            let (ib, it) = (ids[0], ids[1]);
            for i in 0..n {
                let j = (i + 1) % n;
                let (ob, ot) = (&ring_ids[0], &ring_ids[1]);
                // Top annulus faces +z, bottom -z, the bore wall faces the axis.
                quad(
                    &mut mesh,
                    &mut tri,
                    [ot[i], ot[j], it + j as u32, it + i as u32],
                );
                quad(
                    &mut mesh,
                    &mut tri,
                    [ob[j], ob[i], ib + i as u32, ib + j as u32],
                );
                quad(
                    &mut mesh,
                    &mut tri,
                    [ib + j as u32, ib + i as u32, it + i as u32, it + j as u32],
                );
            }
            for z in [z0, z1] {
                let mut pts: Vec<Point3<f64>> =
                    ring.iter().map(|p| Point3::new(p[0], p[1], z)).collect();
                pts.push(pts[0]);
                curves.push(Curve::Polyline { points: pts });
            }
        }
        None => {
            let bottom = triangulate(&levels[0].outline.pts, object)?;
            for t in bottom {
                tri(&mut mesh, [t[0], t[2], t[1]].map(|i| ring_ids[0][i]));
            }
            match apex {
                Some(z) => {
                    let a = mesh.vertices.len() as u32;
                    mesh.vertices.push(Point3::new(0.0, 0.0, z));
                    for i in 0..n {
                        tri(
                            &mut mesh,
                            [ring_ids[last][i], ring_ids[last][(i + 1) % n], a],
                        );
                    }
                }
                None => {
                    for t in triangulate(&levels[last].outline.pts, object)? {
                        tri(&mut mesh, t.map(|i| ring_ids[last][i]));
                    }
                }
            }
        }
    }
    // Ring curves where the surface bends, wall curves through every corner.
    let ring3 = |k: usize| -> Vec<Point3<f64>> {
        let z = levels[k].z;
        levels[k]
            .outline
            .pts
            .iter()
            .map(|p| Point3::new(p[0], p[1], z))
            .collect()
    };
    let rings3: Vec<Vec<Point3<f64>>> = (0..levels.len()).map(ring3).collect();
    for (lv, ring) in levels.iter().zip(&rings3) {
        if lv.crease {
            curves.extend(outline_curves(ring, &lv.outline.kinds));
        }
    }
    for i in 0..n {
        if levels[0].outline.kinds[i] != VKind::Corner {
            continue;
        }
        let mut chain = vec![rings3[0][i]];
        for (k, (lv, ring)) in levels.iter().zip(&rings3).enumerate().skip(1) {
            chain.push(ring[i]);
            if lv.crease && k < last {
                curves.push(piece(std::mem::take(&mut chain)));
                chain.push(ring[i]);
            }
        }
        if let Some(z) = apex {
            chain.push(Point3::new(0.0, 0.0, z));
        }
        curves.push(piece(chain));
    }
    let contact = |k: usize| Contact {
        outline: levels[k].outline.pts.clone(),
        holes: inner.iter().cloned().collect(),
    };
    Ok(Part {
        bottom: contact(0),
        top: if apex.is_some() {
            Contact::default()
        } else {
            contact(last)
        },
        height: apex.unwrap_or(levels[last].z),
        mesh,
        curves,
    })
}

/// The curves along a closed ring: split at corners and tangent points, straight pieces
/// as lines, the rest as polylines (a ring without any break is one closed polyline).
fn outline_curves(pts: &[Point3<f64>], kinds: &[VKind]) -> Vec<Curve> {
    let n = pts.len();
    let breaks: Vec<usize> = (0..n).filter(|&i| kinds[i] != VKind::Smooth).collect();
    if breaks.is_empty() {
        let mut closed = pts.to_vec();
        closed.push(pts[0]);
        return vec![Curve::Polyline { points: closed }];
    }
    let mut out = Vec::with_capacity(breaks.len());
    for (j, &s) in breaks.iter().enumerate() {
        let e = breaks[(j + 1) % breaks.len()];
        let len = if e > s { e - s } else { e + n - s };
        out.push(piece((0..=len).map(|k| pts[(s + k) % n]).collect()));
    }
    out
}

/// A line when all points are collinear (within a relative 1e-9), else a polyline.
fn piece(points: Vec<Point3<f64>>) -> Curve {
    let (a, b) = (points[0], points[points.len() - 1]);
    let chord = b - a;
    let len = chord.norm();
    let straight = len > 0.0
        && points
            .iter()
            .all(|p| (p - a).cross(&chord).norm() / len <= COLLINEAR_TOL * len.max(1.0));
    if straight {
        Curve::line(a, b)
    } else {
        Curve::Polyline { points }
    }
}

/// Merges an outline with a concentric-angle sampling of a circle: returns the outline
/// with extra (smooth) vertices where the circle's sample rays cross it, and the circle
/// sampled at the same angles, so caps become quad strips between the two rings.
fn merge_with_circle(
    outline: &Outline,
    h: Hole,
    object: &str,
) -> Result<(Outline, Vec<[f64; 2]>), SynthError> {
    let c = h.center;
    let n = outline.pts.len();
    let rel = |p: [f64; 2]| [p[0] - c[0], p[1] - c[1]];
    let angle = |p: [f64; 2]| {
        let r = rel(p);
        r[1].atan2(r[0])
    };
    if !(h.radius.is_finite() && h.radius > 0.0 && c.iter().all(|v| v.is_finite())) {
        return Err(SynthError::spec(
            object,
            format!("bore radius must be positive and finite, got {}", h.radius),
        ));
    }
    let clearance = (0..n)
        .map(|i| point_seg_dist(c, outline.pts[i], outline.pts[(i + 1) % n]))
        .fold(f64::INFINITY, f64::min);
    if !inside(c, &outline.pts) || clearance <= h.radius * (1.0 + 1e-6) {
        return Err(SynthError::spec(
            object,
            format!(
                "bore of radius {} at {:?} does not fit inside the outline (clearance {clearance})",
                h.radius, c
            ),
        ));
    }
    // Angle steps between consecutive corners as seen from the bore centre.
    let mut steps = Vec::with_capacity(n);
    for i in 0..n {
        let mut d = angle(outline.pts[(i + 1) % n]) - angle(outline.pts[i]);
        if d <= -std::f64::consts::PI {
            d += std::f64::consts::TAU;
        } else if d > std::f64::consts::PI {
            d -= std::f64::consts::TAU;
        }
        if d <= 1e-9 {
            return Err(SynthError::spec(
                object,
                format!(
                    "outline side {i} is not visible from the bore centre (outline must be star-shaped about it)"
                ),
            ));
        }
        steps.push(d);
    }
    if (steps.iter().sum::<f64>() - std::f64::consts::TAU).abs() > 1e-6 {
        return Err(SynthError::spec(
            object,
            "outline must wind once around the bore centre",
        ));
    }
    let step = std::f64::consts::TAU / CIRCLE_SEGMENTS as f64;
    let a0 = angle(outline.pts[0]);
    let (mut pts, mut kinds, mut ring) = (Vec::new(), Vec::new(), Vec::new());
    let on_circle = |a: f64| [c[0] + h.radius * a.cos(), c[1] + h.radius * a.sin()];
    let mut acc = 0.0;
    // Circle samples at a0 + k * step; k = 0 coincides with corner 0.
    let mut k = 1usize;
    for (i, step_i) in steps.iter().enumerate() {
        let (p, q) = (outline.pts[i], outline.pts[(i + 1) % n]);
        pts.push(p);
        kinds.push(outline.kinds[i]);
        ring.push(on_circle(a0 + acc));
        let end = acc + step_i;
        while k < CIRCLE_SEGMENTS && (k as f64) * step < end - 1e-9 {
            let a = a0 + k as f64 * step;
            if (k as f64) * step > acc + 1e-9 {
                // Ray from the centre at angle a meets side p-q.
                let d = [a.cos(), a.sin()];
                let e = [q[0] - p[0], q[1] - p[1]];
                let w = rel(p);
                let den = d[0] * e[1] - d[1] * e[0];
                let u = (d[1] * w[0] - d[0] * w[1]) / den;
                pts.push([p[0] + u * e[0], p[1] + u * e[1]]);
                kinds.push(VKind::Smooth);
                ring.push(on_circle(a));
            }
            k += 1;
        }
        acc = end;
    }
    Ok((Outline { pts, kinds }, ring))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ear_clipping_concave() {
        let l = Outline::corners(vec![
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
        ]);
        let t = triangulate(&l.pts, "l").unwrap();
        assert_eq!(t.len(), 4);
        let area: f64 = t
            .iter()
            .map(|t| 0.5 * cross(l.pts[t[0]], l.pts[t[1]], l.pts[t[2]]))
            .sum();
        assert!((area - 3.0).abs() < 1e-12);
    }

    #[test]
    fn simple_polygon_checks() {
        let bow = Outline::corners(vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]);
        assert!(bow.validate_simple("x").is_err());
        let col = Outline::corners(vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 1.0]]);
        assert!(col.validate_simple("x").is_err());
        assert!(Outline::rect(1.0, 2.0).validate_simple("x").is_ok());
    }

    #[test]
    fn merged_rings_match() {
        let (o, ring) = merge_with_circle(
            &Outline::regular(6, 1.0),
            Hole {
                center: [0.0, 0.0],
                radius: 0.4,
            },
            "nut",
        )
        .unwrap();
        assert_eq!(o.pts.len(), ring.len());
        // 6 corners plus the circle samples k = 1..255, less k = 128 which falls on the
        // corner at 180 degrees.
        assert_eq!(o.pts.len(), CIRCLE_SEGMENTS + 4);
        for (p, q) in o.pts.iter().zip(&ring) {
            assert!((q[0].hypot(q[1]) - 0.4).abs() < 1e-12);
            assert!((p[1].atan2(p[0]) - q[1].atan2(q[0])).abs() < 1e-9);
        }
        assert_eq!(o.kinds.iter().filter(|k| **k == VKind::Corner).count(), 6);
    }
}
