//! Cameras and ray-cast rendering: shaded RGBA, alpha and depth per view.

use nalgebra::{Point3, Vector3};
use nef_geometry::{Camera, Intrinsics, Pose, Ray, fibonacci_sphere};
use rayon::prelude::*;

use crate::{Mesh, RayCaster, SynthError};

/// Where every camera looks (the centre of the unit cube).
pub const TARGET: [f64; 3] = [0.5, 0.5, 0.5];
/// Ambient share of the shading.
pub(crate) const AMBIENT: f32 = 0.2;
/// Diffuse share of the shading.
pub(crate) const DIFFUSE: f32 = 0.8;
/// Red, green and blue are lit from three different directions (OpenCV camera frame:
/// x right, y down, z forward; these point from the surface to the light). With three
/// independent lights, two faces of different orientation never get the same colour, so
/// every crease shows in the colour image.
const LIGHTS: [[f64; 3]; 3] = [[-0.5, -0.6, -1.0], [0.7, -0.2, -1.0], [-0.1, 0.8, -1.0]];

/// One rendered pixel.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pixel {
    /// Linear RGB in [0, 1] (0 on the background).
    pub color: [f32; 3],
    /// 1 on the object, 0 on the background.
    pub alpha: f32,
    /// Depth (z in the OpenCV camera frame); infinite on the background.
    pub depth: f32,
}

/// A rendered view, row-major.
#[derive(Debug, Clone)]
pub struct SynthView {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` pixels, row by row.
    pub pixels: Vec<Pixel>,
}

impl SynthView {
    /// 8-bit RGBA, transparent background.
    pub fn rgba8(&self) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|p| {
                let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                [q(p.color[0]), q(p.color[1]), q(p.color[2]), q(p.alpha)]
            })
            .collect()
    }

    /// Linear RGBA in `[0, 1]`, not premultiplied, row-major (what nef-data's detector takes).
    pub fn rgba(&self) -> Vec<[f32; 4]> {
        self.pixels
            .iter()
            .map(|p| [p.color[0], p.color[1], p.color[2], p.alpha])
            .collect()
    }

    /// Depth in units of `scale` as 16-bit values, 0 on the background.
    pub fn depth16(&self, scale: f64) -> Vec<u16> {
        self.pixels
            .iter()
            .map(|p| {
                if p.depth.is_finite() {
                    (f64::from(p.depth) / scale).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect()
    }
}

/// Faces that meet at less than this many degrees are shaded as one smooth surface. The
/// facets of our curved surfaces turn by 1.4 to 2.8 degrees; the sharpest crease of the
/// suite's objects, which must stay visible, turns by 30.
pub const DEFAULT_SMOOTH_ANGLE_DEG: f64 = 20.0;

/// Renders views of one mesh (ray caster and shading normals built once).
#[derive(Debug, Clone)]
pub struct Renderer {
    caster: RayCaster,
    normals: Vec<Vector3<f64>>,
    /// Per triangle: its corners and their shading normals (`None`: flat-shaded).
    smooth: Option<Vec<SmoothTriangle>>,
}

/// A ray's first hit (see [`Renderer::surface`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct SurfaceHit {
    /// The hit point (world).
    pub point: Point3<f64>,
    /// Unit shading normal, on the side the ray came from.
    pub normal: Vector3<f64>,
    /// The triangle hit.
    pub triangle: usize,
    /// Distance along the ray.
    pub t: f64,
}

#[derive(Debug, Clone, Copy)]
struct SmoothTriangle {
    corners: [Point3<f64>; 3],
    normals: [Vector3<f64>; 3],
}

impl Renderer {
    /// Prepares a mesh for ray casting, shading faces that meet at less than
    /// [`DEFAULT_SMOOTH_ANGLE_DEG`] smoothly (as ABC-NEF's renders do).
    pub fn new(mesh: &Mesh) -> Self {
        Self::with_smoothing(mesh, DEFAULT_SMOOTH_ANGLE_DEG)
    }

    /// Prepares a mesh for ray casting. Faces meeting at less than `smooth_angle_deg` get
    /// interpolated corner normals (the mean of the adjacent face normals within that angle,
    /// weighted by area), so a tessellated curved surface shades without facet steps; `0`
    /// gives flat shading.
    pub fn with_smoothing(mesh: &Mesh, smooth_angle_deg: f64) -> Self {
        let normals: Vec<Vector3<f64>> = (0..mesh.triangles.len())
            .map(|t| mesh.face_normal(t))
            .collect();
        let smooth = (smooth_angle_deg > 0.0)
            .then(|| smooth_normals(mesh, &normals, smooth_angle_deg.to_radians().cos()));
        Self {
            caster: RayCaster::new(mesh),
            normals,
            smooth,
        }
    }

    /// The ray caster.
    pub fn caster(&self) -> &RayCaster {
        &self.caster
    }

    /// Renders one view: one ray per pixel centre, Lambert shading plus ambient with the
    /// three camera-fixed lights, both cores over rows.
    pub fn render(&self, camera: &Camera) -> SynthView {
        let (w, h) = (camera.width(), camera.height());
        let mut pixels = vec![Pixel::default(); w as usize * h as usize];
        let rot_t = camera.pose.rotation().transpose();
        let lights = LIGHTS.map(|l| Vector3::from(l).normalize());
        let forward = camera.pose.forward();
        pixels
            .par_chunks_mut(w as usize)
            .enumerate()
            .for_each(|(j, row)| {
                for (i, px) in row.iter_mut().enumerate() {
                    let ray = camera.ray(i as u32, j as u32);
                    let Some(hit) = self.surface(&ray) else {
                        *px = Pixel {
                            color: [0.0; 3],
                            alpha: 0.0,
                            depth: f32::INFINITY,
                        };
                        continue;
                    };
                    let nc = rot_t * hit.normal;
                    let shade = |l: &Vector3<f64>| AMBIENT + DIFFUSE * (nc.dot(l).max(0.0) as f32);
                    *px = Pixel {
                        color: [shade(&lights[0]), shade(&lights[1]), shade(&lights[2])],
                        alpha: 1.0,
                        depth: (hit.t * ray.dir.dot(&forward)) as f32,
                    };
                }
            });
        SynthView {
            width: w,
            height: h,
            pixels,
        }
    }

    /// The first surface a ray hits, with the shading normal turned to face the ray.
    pub(crate) fn surface(&self, ray: &Ray) -> Option<SurfaceHit> {
        let hit = self.caster.cast(&ray.origin, &ray.dir, f64::INFINITY)?;
        let face = self.normals[hit.triangle];
        let point = ray.at(hit.t);
        let mut normal = match &self.smooth {
            Some(st) => st[hit.triangle].normal_at(&point),
            None => face,
        };
        if face.dot(&ray.dir) > 0.0 {
            normal = -normal;
        }
        Some(SurfaceHit {
            point,
            normal,
            triangle: hit.triangle,
            t: hit.t,
        })
    }

    /// Whether `p` is visible from `camera`: nothing on the segment from the camera centre
    /// to `p` is hit before `p` itself (tolerance `1e-6` relative). This is the exact form
    /// of comparing the point's depth with the depth buffer.
    pub fn visible(&self, camera: &Camera, p: &Point3<f64>) -> bool {
        let o = camera.pose.center();
        let v = p - o;
        let dist = v.norm();
        if dist <= 0.0 {
            return false;
        }
        let tol = 1e-6 * dist.max(1.0);
        !self.caster.hits(&o, &(v / dist), dist - tol)
    }
}

/// `n` cameras on the sphere of `distance` around the world origin (Fibonacci spiral,
/// turned by `azimuth` radians about z), looking at (0.5, 0.5, 0.5) with world +z up
/// (+y for a vertical view), as ABC-NEF places its cameras.
pub fn orbit_cameras(
    n: usize,
    distance: f64,
    azimuth: f64,
    intrinsics: Intrinsics,
) -> Result<Vec<Camera>, SynthError> {
    let target = Point3::from(TARGET);
    let (s, c) = azimuth.sin_cos();
    fibonacci_sphere(n, distance, Point3::origin())
        .into_iter()
        .map(|e| {
            let eye = Point3::new(c * e.x - s * e.y, s * e.x + c * e.y, e.z);
            let view = target - eye;
            let up = if view.cross(&Vector3::z()).norm() < 1e-6 * view.norm() {
                Vector3::y()
            } else {
                Vector3::z()
            };
            Ok(Camera::new(intrinsics, Pose::look_at(&eye, &target, &up)?))
        })
        .collect()
}

impl SmoothTriangle {
    /// The shading normal at a point of the triangle: corner normals blended by the point's
    /// barycentric coordinates (clamped, for hits a rounding error outside).
    fn normal_at(&self, p: &Point3<f64>) -> Vector3<f64> {
        let [a, b, c] = self.corners;
        let (e0, e1, e2) = (b - a, c - a, p - a);
        let (d00, d01, d11) = (e0.dot(&e0), e0.dot(&e1), e1.dot(&e1));
        let (d20, d21) = (e2.dot(&e0), e2.dot(&e1));
        let den = d00 * d11 - d01 * d01;
        if den.abs() < f64::MIN_POSITIVE {
            return self.normals[0];
        }
        let v = ((d11 * d20 - d01 * d21) / den).clamp(0.0, 1.0);
        let w = ((d00 * d21 - d01 * d20) / den).clamp(0.0, 1.0 - v);
        let n = self.normals[0] * (1.0 - v - w) + self.normals[1] * v + self.normals[2] * w;
        n.try_normalize(0.0).unwrap_or(self.normals[0])
    }
}

/// Corner normals: at each corner, the area-weighted mean of the normals of the triangles
/// that share the corner's position and turn from this one by less than the angle whose
/// cosine is `min_cos`. Corners are matched by position, since the loft builder repeats
/// vertices along seams and cap rims.
fn smooth_normals(mesh: &Mesh, normals: &[Vector3<f64>], min_cos: f64) -> Vec<SmoothTriangle> {
    use std::collections::HashMap;
    let key = |p: &Point3<f64>| p.coords.map(|x| (x * 1e9).round() as i64);
    let mut at: HashMap<_, Vec<u32>> = HashMap::new();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for &v in tri {
            at.entry(key(&mesh.vertices[v as usize]))
                .or_default()
                .push(t as u32);
        }
    }
    let area: Vec<f64> = (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.corners(t);
            0.5 * (b - a).cross(&(c - a)).norm()
        })
        .collect();
    (0..mesh.triangles.len())
        .map(|t| {
            let corners = mesh.corners(t);
            let n0 = normals[t];
            let normals = corners.map(|p| {
                let mut sum = Vector3::zeros();
                for &u in at.get(&key(&p)).map_or(&[][..], Vec::as_slice) {
                    let nu = normals[u as usize];
                    if nu.dot(&n0) >= min_cos {
                        sum += nu * area[u as usize];
                    }
                }
                sum.try_normalize(0.0).unwrap_or(n0)
            });
            SmoothTriangle { corners, normals }
        })
        .collect()
}
