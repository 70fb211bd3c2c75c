//! Synthetic scenes for novel-view synthesis: a built-in object lit by lights fixed in the
//! world (diffuse, so a surface point has one colour in every view), written in the two
//! layouts [`nef_data::radiance::load_radiance_scene`] reads: NeuS/IDR (as DTU, the object
//! alone on a plain background) and LLFF (forward-facing, the object on a floor before a
//! wall).

use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use nalgebra::{Matrix4, Point3, Vector3};
use nef_data::radiance::{
    DTU_EXCLUDE, DTU_TEST, DTU_TRAIN, NpyArray, RadianceLayout, npy_bytes, npz_bytes,
};
use nef_geometry::{Camera, Intrinsics, Pose};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::generate::{image_err, make_temp_dir, mkdir, swap_into_place, write_json};
use crate::render::{AMBIENT, DIFFUSE, SurfaceHit};
use crate::{Mesh, Renderer, SynthError, build, builtin_objects};

/// Views of a NeuS/IDR scene: DTU's 49, the ids RegNeRF's split (train, test, excluded)
/// partitions.
pub const NEUS_VIEWS: usize = DTU_TRAIN.len() + DTU_TEST.len() + DTU_EXCLUDE.len();
/// LLFF's `images_8/` are 1/8 of the photos whose size `poses_bounds.npy` records.
pub const LLFF_FACTOR: u32 = 8;
/// Most views of an LLFF scene.
pub const MAX_LLFF_VIEWS: usize = 10_000;
/// The record written into every radiance scene ([`RadianceRecord`]).
pub const RADIANCE_JSON: &str = "synth_radiance.json";

/// Rays per pixel along each axis: photos integrate over the pixel, so edges are blended.
const SUPERSAMPLE: u32 = 2;
/// Directions from a surface to the red, green and blue lights (world: z up, cameras on the
/// -y side, above). Three directions give faces of different orientation different colours.
const LIGHTS: [[f64; 3]; 3] = [[-0.6, -0.7, 0.8], [0.7, -0.6, 0.5], [0.0, -0.4, 1.0]];
const OBJECT_ALBEDO: [f32; 3] = [0.9, 0.9, 0.9];
/// Two-tone checkers of the LLFF floor and wall: texture for the radiance field to match.
const FLOOR_ALBEDO: [[f32; 3]; 2] = [[0.80, 0.74, 0.62], [0.45, 0.40, 0.33]];
const WALL_ALBEDO: [[f32; 3]; 2] = [[0.55, 0.66, 0.78], [0.30, 0.38, 0.48]];
/// Side of a checker square (the object is at most 1 across).
const CHECKER: f64 = 0.25;
/// Focal length over image width: NeuS narrow as DTU, LLFF wide as a phone (fern).
const NEUS_FOCAL: f64 = 1.25;
const LLFF_FOCAL: f64 = 0.8;
/// The NeuS unit sphere's radius over the object's bounding sphere's.
const SPHERE_MARGIN: f64 = 1.1;
/// The unit sphere's angular radius is at most 1 / this (in sine) of each half field of view.
const FRUSTUM_MARGIN: f64 = 1.05;
/// NeuS cameras: a DTU-like cap of 7 rows (elevations) by 7 columns (azimuths, 0 = from -y),
/// visited row by row in alternating directions (as a robot arm would), jittered.
const NEUS_ELEVATIONS_DEG: [f64; 7] = [12.0, 20.0, 28.0, 36.0, 44.0, 52.0, 60.0];
const NEUS_AZIMUTHS_DEG: [f64; 7] = [-60.0, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0];
const NEUS_JITTER_DEG: f64 = 2.0;
/// LLFF: the object's bounding sphere spans this share of the half field of view.
const LLFF_OBJECT_FILL: f64 = 0.55;
/// LLFF: the rig looks down at the object by this angle.
const LLFF_PITCH_DEG: f64 = 10.0;
/// LLFF: half width and half height of the camera grid, over the camera distance.
const LLFF_BASELINE: [f64; 2] = [0.12, 0.08];
/// LLFF: position jitter in grid spacings, and along the view in camera distances.
const LLFF_JITTER: [f64; 2] = [0.15, 0.02];
/// LLFF: the depth bounds are these percentiles of the depths a view sees (imgs2poses).
const LLFF_BOUND_PERCENTILES: [f64; 2] = [0.1, 99.9];
/// Largest image side.
const MAX_SIZE: u32 = 8192;

/// What to write: a built-in object, how many views of which size, in which layout.
///
/// Defaults ([`RadianceSceneSpec::neus`]): `cylinder-on-block`, 49 views of 400 x 300 (DTU
/// at RegNeRF's 1/4 size) in the NeuS/IDR layout, seed 0, black background.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadianceSceneSpec {
    /// Name of a built-in object ([`builtin_objects`]).
    pub object: String,
    /// Number of views: NeuS/IDR exactly [`NEUS_VIEWS`]; LLFF 2 to [`MAX_LLFF_VIEWS`].
    pub views: usize,
    /// Image width in pixels (4 to 8192; LLFF: of `images_8/`). NeuS/IDR images of DTU's
    /// 1600 x 1200 are reduced by 4 when loaded, as RegNeRF does.
    pub width: u32,
    /// Image height in pixels (4 to 8192).
    pub height: u32,
    /// The layout written.
    pub layout: RadianceLayout,
    /// Seeds the jitter of the camera positions and the phase of the checkers: the same
    /// spec writes the same files.
    pub seed: u64,
    /// Linear RGB in `[0, 1]` where a ray hits nothing: NeuS/IDR everything but the object;
    /// LLFF nothing with the default framing (the floor and wall fill every view).
    pub background: [f32; 3],
}

impl Default for RadianceSceneSpec {
    fn default() -> Self {
        Self::neus()
    }
}

impl RadianceSceneSpec {
    /// NeuS/IDR defaults: 49 views of 400 x 300.
    pub fn neus() -> Self {
        Self {
            object: "cylinder-on-block".into(),
            views: NEUS_VIEWS,
            width: 400,
            height: 300,
            layout: RadianceLayout::NeusIdr,
            seed: 0,
            background: [0.0; 3],
        }
    }

    /// LLFF defaults: 20 views of 504 x 378 (fern's `images_8/`).
    pub fn llff() -> Self {
        Self {
            views: 20,
            width: 504,
            height: 378,
            layout: RadianceLayout::Llff,
            ..Self::neus()
        }
    }

    /// The defaults of `layout`.
    pub fn for_layout(layout: RadianceLayout) -> Self {
        match layout {
            RadianceLayout::NeusIdr => Self::neus(),
            RadianceLayout::Llff => Self::llff(),
        }
    }

    /// Checks the object name, sizes, view count and background.
    pub fn validate(&self) -> Result<(), SynthError> {
        self.object_spec()?;
        let bad = |detail: String| Err(SynthError::BadOptions { detail });
        if !(4..=MAX_SIZE).contains(&self.width) || !(4..=MAX_SIZE).contains(&self.height) {
            return bad(format!(
                "image size must be 4 to {MAX_SIZE} pixels, got {}x{}",
                self.width, self.height
            ));
        }
        match self.layout {
            RadianceLayout::NeusIdr if self.views != NEUS_VIEWS => {
                return bad(format!(
                    "a NeuS/IDR scene has {NEUS_VIEWS} views (DTU's ids, which RegNeRF's \
                     split covers), got {}",
                    self.views
                ));
            }
            RadianceLayout::Llff if !(2..=MAX_LLFF_VIEWS).contains(&self.views) => {
                return bad(format!(
                    "an LLFF scene needs 2 to {MAX_LLFF_VIEWS} views (a test and a train \
                     view at least), got {}",
                    self.views
                ));
            }
            _ => {}
        }
        if !self
            .background
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
        {
            return bad(format!(
                "background must be linear RGB in [0, 1], got {:?}",
                self.background
            ));
        }
        Ok(())
    }

    fn object_spec(&self) -> Result<crate::ObjectSpec, SynthError> {
        let all = builtin_objects();
        let known = all
            .iter()
            .map(|o| o.name.as_str())
            .collect::<Vec<_>>()
            .join(", ");
        all.iter()
            .find(|o| o.name == self.object)
            .cloned()
            .ok_or_else(|| SynthError::UnknownObject {
                name: self.object.clone(),
                known,
            })
    }
}

/// `synth_radiance.json`: what a radiance scene is and how it was made (inspection only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadianceRecord {
    /// `"nef-synth-radiance"`.
    pub format: String,
    /// Layout version of this record.
    pub version: u32,
    /// What was written.
    pub spec: RadianceSceneSpec,
    /// Centre of the object's bounding sphere (world: the object in the unit cube).
    pub object_center: [f64; 3],
    /// Radius of the object's bounding sphere (from its centre to its farthest vertex).
    pub object_radius: f64,
    /// NeuS/IDR: the world radius of the unit sphere (`scale_mat`, centred at
    /// `object_center`); `None` for LLFF.
    pub sphere_radius: Option<f64>,
    /// Distance of the cameras from `object_center` (world; LLFF: of the rig's centre).
    pub camera_distance: f64,
    /// The bounds the loader reports: LLFF the least near bound in `poses_bounds.npy`;
    /// NeuS/IDR the nearest camera's distance to the unit sphere (normalised frame).
    pub near: f64,
    /// LLFF the greatest far bound; NeuS/IDR the farthest camera's distance to the far side
    /// of the unit sphere.
    pub far: f64,
    /// LLFF: the height of the floor the object stands on (world z); `None` for NeuS/IDR.
    pub floor_z: Option<f64>,
    /// LLFF: where the back wall stands (world y; the cameras are at smaller y).
    pub wall_y: Option<f64>,
}

/// Renders a built-in object and writes it as a radiance scene into `dir`:
///
/// * **NeuS/IDR** ([`RadianceLayout::NeusIdr`], as NeuS ships DTU): [`NEUS_VIEWS`] views
///   with ids 0 to 48 on a cap over the object (elevations 12 to 60 degrees, azimuths
///   -60 to 60 degrees, 7 x 7, jittered), all looking at its centre from the distance at
///   which the unit sphere fits every view; `image/000000.png ...` (RGB, the object over
///   [`RadianceSceneSpec::background`]), `mask/000.png ...` (RGB, 255 on the object, 0
///   elsewhere), `cameras.npz` with `world_mat_i` (`K [R | t]` as 4 x 4, world = the
///   object's frame) and `scale_mat_i` (the unit sphere onto a sphere 1.1 times the
///   object's bounding sphere: radius on the diagonal, centre in the last column).
/// * **LLFF** ([`RadianceLayout::Llff`]): a forward-facing capture of the object standing
///   on a checkered floor before a checkered wall; `views` cameras on a planar grid
///   (jittered) facing the object; `images_8/image000.png ...` and `poses_bounds.npy`
///   (`views` x 17, float64: `[R | C | hwf]` row-major with R's columns down, right,
///   backwards, `hwf` of the 8 times larger photos, then the 0.1 and 99.9 percentiles of
///   the view's rendered depths as near and far bounds, as LLFF's `imgs2poses`).
///
/// Shading is Lambert plus ambient with three lights fixed in the world, no specular: a
/// surface point looks the same from every view. Each pixel averages 2 x 2 rays. A
/// [`RADIANCE_JSON`] record goes beside the data. The scene is written into a hidden
/// folder beside `dir` that replaces `dir` at the end, so a failure leaves no partial
/// scene.
///
/// # Errors
/// [`SynthError::UnknownObject`] for a name that is not built in,
/// [`SynthError::BadOptions`] for a spec [`RadianceSceneSpec::validate`] refuses, and
/// errors naming the file that could not be written.
///
/// # Example
/// ```
/// use nef_data::radiance::{RadianceOptions, load_radiance_scene};
/// use nef_synth::radiance::{RadianceSceneSpec, write_radiance_scene};
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let tmp = tempfile::tempdir()?;
/// let dir = tmp.path().join("box-neus");
/// let spec = RadianceSceneSpec {
///     object: "box".into(),
///     width: 32,
///     height: 24,
///     ..RadianceSceneSpec::neus()
/// };
/// write_radiance_scene(&spec, &dir)?;
/// assert!(dir.join("image/000048.png").is_file() && dir.join("mask/048.png").is_file());
/// let scene = load_radiance_scene(&dir, &RadianceOptions::default())?;
/// let train: Vec<usize> = scene.train_views().map(|v| v.index).collect();
/// assert_eq!(train, [25, 22, 28]);
///
/// let dir = tmp.path().join("box-llff");
/// let spec = RadianceSceneSpec {
///     object: "box".into(),
///     views: 9,
///     width: 32,
///     height: 24,
///     ..RadianceSceneSpec::llff()
/// };
/// write_radiance_scene(&spec, &dir)?;
/// let scene = load_radiance_scene(&dir, &RadianceOptions::default())?;
/// assert_eq!(scene.test, [0, 8]);
/// assert!(0.0 < scene.near && scene.near < scene.far);
/// # Ok(())
/// # }
/// ```
pub fn write_radiance_scene(spec: &RadianceSceneSpec, dir: &Path) -> Result<(), SynthError> {
    let prepared = prepare(spec)?;
    let tmp = make_temp_dir(dir)?;
    let written = match spec.layout {
        RadianceLayout::NeusIdr => write_neus(&tmp, spec, &prepared),
        RadianceLayout::Llff => write_llff(&tmp, spec, &prepared),
    }
    .and_then(|record| write_json(&tmp.join(RADIANCE_JSON), &record))
    .and_then(|()| swap_into_place(&tmp, dir));
    if let Err(e) = written {
        // Best effort: the write error matters more than a failed cleanup.
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    Ok(())
}

/// The floor (`z = floor_z`) and the back wall (`y = wall_y`) of an LLFF scene, as
/// rectangles far larger than any view sees.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Backdrop {
    floor_z: f64,
    wall_y: f64,
    x: [f64; 2],
    front_y: f64,
    top_z: f64,
}

impl Backdrop {
    /// Two triangles of floor, then two of wall.
    fn mesh(&self) -> Mesh {
        let [x0, x1] = self.x;
        let (fz, wy) = (self.floor_z, self.wall_y);
        let p = Point3::new;
        Mesh {
            vertices: vec![
                p(x0, self.front_y, fz),
                p(x1, self.front_y, fz),
                p(x1, wy, fz),
                p(x0, wy, fz),
                p(x0, wy, fz),
                p(x1, wy, fz),
                p(x1, wy, self.top_z),
                p(x0, wy, self.top_z),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]],
        }
    }
}

/// What the rays see and how it is lit.
#[derive(Debug, Clone)]
struct Stage {
    renderer: Renderer,
    /// Triangles `0..object_triangles` are the object's, the rest the backdrop's.
    object_triangles: usize,
    checker_phase: [f64; 2],
    background: [f32; 3],
}

/// One rendered view: colour and object coverage per pixel, and (when asked) the depth of
/// every pixel that shows a surface (the mean over its rays that hit one).
#[derive(Debug, Clone)]
struct Shot {
    rgb: Vec<[f32; 3]>,
    coverage: Vec<f32>,
    depths: Vec<f64>,
}

impl Stage {
    fn new(object: &Mesh, backdrop: Option<&Backdrop>, phase: [f64; 2], bg: [f32; 3]) -> Self {
        let mut mesh = object.clone();
        if let Some(b) = backdrop {
            mesh.append(&b.mesh());
        }
        Self {
            renderer: Renderer::new(&mesh),
            object_triangles: object.triangles.len(),
            checker_phase: phase,
            background: bg,
        }
    }

    fn albedo(&self, hit: &SurfaceHit) -> [f32; 3] {
        let Some(k) = hit.triangle.checked_sub(self.object_triangles) else {
            return OBJECT_ALBEDO;
        };
        let (tones, a, b) = if k < 2 {
            (&FLOOR_ALBEDO, hit.point.x, hit.point.y)
        } else {
            (&WALL_ALBEDO, hit.point.x, hit.point.z)
        };
        let cell = |v: f64, phase: f64| ((v + phase) / CHECKER).floor() as i64;
        let odd = (cell(a, self.checker_phase[0]) + cell(b, self.checker_phase[1])).rem_euclid(2);
        tones[odd as usize]
    }

    /// Lambert plus ambient per channel, each channel its own world-fixed light.
    fn color(&self, hit: &SurfaceHit, lights: &[Vector3<f64>; 3]) -> [f32; 3] {
        let a = self.albedo(hit);
        std::array::from_fn(|c| {
            a[c] * (AMBIENT + DIFFUSE * (hit.normal.dot(&lights[c]).max(0.0) as f32))
        })
    }

    /// Renders `camera` with [`SUPERSAMPLE`]^2 rays per pixel, both cores over rows.
    fn shoot(&self, camera: &Camera, keep_depths: bool) -> Shot {
        let (w, h) = (camera.width(), camera.height());
        let lights = LIGHTS.map(|l| Vector3::from(l).normalize());
        let forward = camera.pose.forward();
        let s = f64::from(SUPERSAMPLE);
        let share = 1.0 / (SUPERSAMPLE * SUPERSAMPLE) as f32;
        let rows: Vec<Shot> = (0..h)
            .into_par_iter()
            .map(|j| {
                let mut row = Shot {
                    rgb: Vec::with_capacity(w as usize),
                    coverage: Vec::with_capacity(w as usize),
                    depths: Vec::new(),
                };
                for i in 0..w {
                    let (mut rgb, mut cover) = ([0.0f32; 3], 0.0f32);
                    let (mut depth, mut hits) = (0.0, 0u32);
                    for b in 0..SUPERSAMPLE {
                        for a in 0..SUPERSAMPLE {
                            let u = f64::from(i) + (f64::from(a) + 0.5) / s;
                            let v = f64::from(j) + (f64::from(b) + 0.5) / s;
                            let ray = camera.ray_at(u, v);
                            let c = match self.renderer.surface(&ray) {
                                Some(hit) => {
                                    if hit.triangle < self.object_triangles {
                                        cover += share;
                                    }
                                    depth += hit.t * ray.dir.dot(&forward);
                                    hits += 1;
                                    self.color(&hit, &lights)
                                }
                                None => self.background,
                            };
                            for (acc, v) in rgb.iter_mut().zip(c) {
                                *acc += v * share;
                            }
                        }
                    }
                    row.rgb.push(rgb);
                    row.coverage.push(cover);
                    if keep_depths && hits > 0 {
                        row.depths.push(depth / f64::from(hits));
                    }
                }
                row
            })
            .collect();
        let mut shot = Shot {
            rgb: Vec::with_capacity(w as usize * h as usize),
            coverage: Vec::with_capacity(w as usize * h as usize),
            depths: Vec::new(),
        };
        for r in rows {
            shot.rgb.extend(r.rgb);
            shot.coverage.extend(r.coverage);
            shot.depths.extend(r.depths);
        }
        shot
    }
}

/// The object, its stage and the cameras of a spec.
#[derive(Debug, Clone)]
struct Prepared {
    stage: Stage,
    cameras: Vec<Camera>,
    center: Point3<f64>,
    radius: f64,
    camera_distance: f64,
    backdrop: Option<Backdrop>,
}

fn prepare(spec: &RadianceSceneSpec) -> Result<Prepared, SynthError> {
    spec.validate()?;
    let object = build(&spec.object_spec()?)?;
    let (lo, hi) = object
        .mesh
        .bounds()
        .ok_or_else(|| SynthError::spec(&spec.object, "object has no geometry"))?;
    let center = nalgebra::center(&lo, &hi);
    let radius = object
        .mesh
        .vertices
        .iter()
        .map(|v| (v - center).norm())
        .fold(0.0, f64::max);
    let mut rng = SplitMix64(spec.seed);
    let phase = [rng.uniform(0.0, CHECKER), rng.uniform(0.0, CHECKER)];
    let (cameras, camera_distance, backdrop) = match spec.layout {
        RadianceLayout::NeusIdr => {
            let (cams, d) = neus_cameras(spec, &center, SPHERE_MARGIN * radius, &mut rng)?;
            (cams, d, None)
        }
        RadianceLayout::Llff => {
            let (cams, d) = llff_cameras(spec, &center, radius, &mut rng)?;
            let rig_y = center.y - d * LLFF_PITCH_DEG.to_radians().cos();
            let far = 20.0 * d;
            let backdrop = Backdrop {
                // Just below the object, so its lowest face never coincides with the floor.
                floor_z: lo.z - 1e-3,
                wall_y: hi.y + 0.5 * radius,
                x: [center.x - far, center.x + far],
                front_y: rig_y - far,
                top_z: lo.z + far,
            };
            (cams, d, Some(backdrop))
        }
    };
    let stage = Stage::new(&object.mesh, backdrop.as_ref(), phase, spec.background);
    Ok(Prepared {
        stage,
        cameras,
        center,
        radius,
        camera_distance,
        backdrop,
    })
}

/// Square pixels, focal `focal_ratio * width`, principal point at the image centre (what
/// the LLFF reader assumes).
fn intrinsics(spec: &RadianceSceneSpec, focal_ratio: f64) -> Result<Intrinsics, SynthError> {
    let f = focal_ratio * f64::from(spec.width);
    Ok(Intrinsics::new(
        f,
        f,
        0.5 * f64::from(spec.width),
        0.5 * f64::from(spec.height),
        spec.width,
        spec.height,
    )?)
}

/// The smaller half field of view (radians).
fn half_fov(k: &Intrinsics) -> f64 {
    (0.5 * f64::from(k.width) / k.fx)
        .min(0.5 * f64::from(k.height) / k.fy)
        .atan()
}

/// The NeuS cameras and their distance from `center`: the sphere of `sphere_radius` fits
/// every view with [`FRUSTUM_MARGIN`] to spare.
fn neus_cameras(
    spec: &RadianceSceneSpec,
    center: &Point3<f64>,
    sphere_radius: f64,
    rng: &mut SplitMix64,
) -> Result<(Vec<Camera>, f64), SynthError> {
    let k = intrinsics(spec, NEUS_FOCAL)?;
    let d = sphere_radius * FRUSTUM_MARGIN / half_fov(&k).sin();
    let n = NEUS_AZIMUTHS_DEG.len();
    let mut cams = Vec::with_capacity(NEUS_VIEWS);
    for (row, el) in NEUS_ELEVATIONS_DEG.iter().enumerate() {
        for col in 0..n {
            let col = if row % 2 == 0 { col } else { n - 1 - col };
            let az =
                (NEUS_AZIMUTHS_DEG[col] + rng.uniform(-1.0, 1.0) * NEUS_JITTER_DEG).to_radians();
            let el = (el + rng.uniform(-1.0, 1.0) * NEUS_JITTER_DEG).to_radians();
            let dir = Vector3::new(az.sin() * el.cos(), -az.cos() * el.cos(), el.sin());
            let eye = center + dir * d;
            cams.push(Camera::new(k, Pose::look_at(&eye, center, &Vector3::z())?));
        }
    }
    Ok((cams, d))
}

/// The LLFF cameras and the rig's distance from `center`: a grid of `views` cameras, row
/// by row in alternating directions, in the plane across the rig's view, all facing the
/// object.
fn llff_cameras(
    spec: &RadianceSceneSpec,
    center: &Point3<f64>,
    radius: f64,
    rng: &mut SplitMix64,
) -> Result<(Vec<Camera>, f64), SynthError> {
    let k = intrinsics(spec, LLFF_FOCAL)?;
    let d = radius / (LLFF_OBJECT_FILL * half_fov(&k)).sin();
    let (sp, cp) = LLFF_PITCH_DEG.to_radians().sin_cos();
    let forward = Vector3::new(0.0, cp, -sp);
    let right = Vector3::x();
    let up = right.cross(&forward);
    let rig = center - forward * d;
    let n = spec.views;
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let step_x = 2.0 * LLFF_BASELINE[0] * d / (cols.max(2) - 1) as f64;
    let step_z = if rows > 1 {
        2.0 * LLFF_BASELINE[1] * d / (rows - 1) as f64
    } else {
        step_x
    };
    (0..n)
        .map(|slot| {
            let (row, c) = (slot / cols, slot % cols);
            let col = if row % 2 == 0 { c } else { cols - 1 - c };
            let x = (col as f64 - 0.5 * (cols - 1) as f64
                + rng.uniform(-1.0, 1.0) * LLFF_JITTER[0])
                * step_x;
            let z = (0.5 * (rows - 1) as f64 - row as f64
                + rng.uniform(-1.0, 1.0) * LLFF_JITTER[0])
                * step_z;
            let along = rng.uniform(-1.0, 1.0) * LLFF_JITTER[1] * d;
            let eye = rig + right * x + up * z + forward * along;
            Ok(Camera::new(k, Pose::look_at(&eye, center, &Vector3::z())?))
        })
        .collect::<Result<Vec<_>, SynthError>>()
        .map(|cams| (cams, d))
}

fn quantize(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Writes an 8-bit RGB PNG atomically.
fn write_png(path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<(), SynthError> {
    let mut buf = Vec::new();
    PngEncoder::new_with_quality(&mut buf, CompressionType::Fast, FilterType::Adaptive)
        .write_image(rgb, w, h, ExtendedColorType::Rgb8)
        .map_err(|e| image_err(path, e))?;
    nef_io::write_atomic(path, |f| f.write_all(&buf))?;
    Ok(())
}

pub(crate) fn write_bytes(
    path: &Path,
    bytes: Result<Vec<u8>, nef_data::DataError>,
) -> Result<(), SynthError> {
    let bytes = bytes.map_err(|e| SynthError::Array {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    nef_io::write_atomic(path, |f| f.write_all(&bytes))?;
    Ok(())
}

pub(crate) fn rows4(m: &Matrix4<f64>) -> Result<NpyArray, nef_data::DataError> {
    NpyArray::new(vec![4, 4], m.transpose().as_slice().to_vec())
}

/// NeuS's `world_mat`: `K [R | t]` (OpenCV pixel coordinates) as a 4 x 4.
pub(crate) fn world_mat(cam: &Camera) -> Matrix4<f64> {
    let mut k = Matrix4::identity();
    k.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&cam.intrinsics.to_opencv_matrix());
    let r = cam.pose.rotation().transpose();
    let mut w2c = Matrix4::identity();
    w2c.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    w2c.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&(-(r * cam.pose.center().coords)));
    k * w2c
}

/// NeuS's `scale_mat`: the unit sphere onto the sphere of `radius` about `center`.
pub(crate) fn scale_mat(center: &Point3<f64>, radius: f64) -> Matrix4<f64> {
    let mut s = Matrix4::from_diagonal(&nalgebra::Vector4::new(radius, radius, radius, 1.0));
    s.fixed_view_mut::<3, 1>(0, 3).copy_from(&center.coords);
    s
}

fn write_neus(
    dir: &Path,
    spec: &RadianceSceneSpec,
    p: &Prepared,
) -> Result<RadianceRecord, SynthError> {
    let (image_dir, mask_dir) = (dir.join("image"), dir.join("mask"));
    mkdir(&image_dir)?;
    mkdir(&mask_dir)?;
    p.cameras.par_iter().enumerate().try_for_each(|(id, cam)| {
        let shot = p.stage.shoot(cam, false);
        let rgb: Vec<u8> = shot.rgb.iter().flatten().map(|&v| quantize(v)).collect();
        write_png(
            &image_dir.join(format!("{id:06}.png")),
            spec.width,
            spec.height,
            &rgb,
        )?;
        // Object where at least half the pixel is (the reader wants exactly 255).
        let mask: Vec<u8> = shot
            .coverage
            .iter()
            .flat_map(|&c| [if c >= 0.5 { 255 } else { 0 }; 3])
            .collect();
        write_png(
            &mask_dir.join(format!("{id:03}.png")),
            spec.width,
            spec.height,
            &mask,
        )
    })?;
    let sphere = SPHERE_MARGIN * p.radius;
    let scale = scale_mat(&p.center, sphere);
    let path = dir.join("cameras.npz");
    let arrays = (|| {
        let s = rows4(&scale)?;
        p.cameras
            .iter()
            .enumerate()
            .flat_map(|(id, cam)| {
                [
                    rows4(&world_mat(cam)).map(|a| (format!("world_mat_{id}"), a)),
                    Ok((format!("scale_mat_{id}"), s.clone())),
                ]
            })
            .collect::<Result<Vec<_>, _>>()
    })();
    let bytes = arrays.and_then(|arrays| {
        let named: Vec<(&str, &NpyArray)> = arrays.iter().map(|(n, a)| (n.as_str(), a)).collect();
        npz_bytes(&named)
    });
    write_bytes(&path, bytes)?;
    // The loader's bounds: the unit sphere seen from the cameras (all at one distance).
    let d = p.camera_distance / sphere;
    Ok(record(spec, p, Some(sphere), d - 1.0, d + 1.0))
}

fn record(
    spec: &RadianceSceneSpec,
    p: &Prepared,
    sphere_radius: Option<f64>,
    near: f64,
    far: f64,
) -> RadianceRecord {
    RadianceRecord {
        format: "nef-synth-radiance".into(),
        version: 1,
        spec: spec.clone(),
        object_center: p.center.coords.into(),
        object_radius: p.radius,
        sphere_radius,
        camera_distance: p.camera_distance,
        near,
        far,
        floor_z: p.backdrop.map(|b| b.floor_z),
        wall_y: p.backdrop.map(|b| b.wall_y),
    }
}

/// numpy's `percentile` (linear interpolation) of sorted values.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// One `poses_bounds.npy` row: `[R | C | hwf]` row-major with R's columns [down, right,
/// backwards] (from OpenCV's [right, down, forward]), hwf of the full-size photos, bounds.
fn llff_row(cam: &Camera, bounds: [f64; 2]) -> [f64; 17] {
    let r = cam.pose.rotation();
    let c = cam.pose.center();
    let f = f64::from(LLFF_FACTOR);
    let hwf = [
        f * f64::from(cam.height()),
        f * f64::from(cam.width()),
        f * cam.intrinsics.fx,
    ];
    let mut row = [0.0; 17];
    for i in 0..3 {
        row[5 * i..5 * i + 5].copy_from_slice(&[r[(i, 1)], r[(i, 0)], -r[(i, 2)], c[i], hwf[i]]);
    }
    row[15] = bounds[0];
    row[16] = bounds[1];
    row
}

fn write_llff(
    dir: &Path,
    spec: &RadianceSceneSpec,
    p: &Prepared,
) -> Result<RadianceRecord, SynthError> {
    let images = dir.join("images_8");
    mkdir(&images)?;
    // Zero-padded to one width, so that sorting the names keeps the views in order.
    let digits = (spec.views - 1).to_string().len().max(3);
    let bounds: Vec<[f64; 2]> = p
        .cameras
        .par_iter()
        .enumerate()
        .map(|(i, cam)| {
            let mut shot = p.stage.shoot(cam, true);
            let path = images.join(format!("image{i:0digits$}.png"));
            let rgb: Vec<u8> = shot.rgb.iter().flatten().map(|&v| quantize(v)).collect();
            write_png(&path, spec.width, spec.height, &rgb)?;
            if shot.depths.is_empty() {
                return Err(SynthError::BadOptions {
                    detail: format!("{}: the view sees no surface", path.display()),
                });
            }
            shot.depths.sort_unstable_by(f64::total_cmp);
            Ok(LLFF_BOUND_PERCENTILES.map(|q| percentile(&shot.depths, q)))
        })
        .collect::<Result<_, SynthError>>()?;
    let data: Vec<f64> = p
        .cameras
        .iter()
        .zip(&bounds)
        .flat_map(|(cam, b)| llff_row(cam, *b))
        .collect();
    let path = dir.join("poses_bounds.npy");
    write_bytes(
        &path,
        NpyArray::new(vec![spec.views, 17], data).and_then(|a| npy_bytes(&a)),
    )?;
    let near = bounds.iter().map(|b| b[0]).fold(f64::INFINITY, f64::min);
    let far = bounds.iter().map(|b| b[1]).fold(0.0, f64::max);
    Ok(record(spec, p, None, near, far))
}

/// SplitMix64: a tiny deterministic generator for the jitter (no dependency needed).
#[derive(Debug, Clone)]
pub(crate) struct SplitMix64(pub(crate) u64);

impl SplitMix64 {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix4, Vector4};
    use nef_data::radiance::{RadianceOptions, RadianceScene, load_radiance_scene, read_npy_f64};
    use nef_geometry::fibonacci_sphere;

    fn spec(layout: RadianceLayout, views: usize) -> RadianceSceneSpec {
        RadianceSceneSpec {
            object: "box".into(),
            views,
            width: 64,
            height: 48,
            ..RadianceSceneSpec::for_layout(layout)
        }
    }

    /// Writes `spec` into a fresh folder and loads it; checks that nothing is left beside it.
    fn write_and_load(spec: &RadianceSceneSpec) -> (tempfile::TempDir, RadianceScene) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("scene");
        write_radiance_scene(spec, &dir).unwrap();
        let entries: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert_eq!(entries.len(), 1, "leftovers beside the scene");
        // At the written size: the default would reduce NeuS images by 4 as DTU's.
        let opts = RadianceOptions {
            downsample: Some(1),
            ..RadianceOptions::default()
        };
        let scene = load_radiance_scene(&dir, &opts).unwrap();
        assert!(scene.skipped.is_empty(), "{:?}", scene.skipped);
        assert_eq!((scene.width, scene.height), (spec.width, spec.height));
        assert_eq!(scene.views.len(), spec.views);
        assert!(
            0.0 < scene.near && scene.near < scene.far,
            "{} {}",
            scene.near,
            scene.far
        );
        let record: RadianceRecord =
            serde_json::from_str(&std::fs::read_to_string(dir.join(RADIANCE_JSON)).unwrap())
                .unwrap();
        assert_eq!(&record.spec, spec);
        assert!((record.near - scene.near).abs() < 1e-9 * scene.far);
        assert!((record.far - scene.far).abs() < 1e-9 * scene.far);
        (tmp, scene)
    }

    /// The pixel (column, row) a continuous image point falls in, if on the image.
    fn pixel(k: &Intrinsics, u: f64, v: f64) -> Option<(usize, usize)> {
        k.contains(nalgebra::Point2::new(u, v))
            .then(|| (u.floor() as usize, v.floor() as usize))
    }

    /// Whether `hit` holds for some pixel within `r` of `(i, j)`.
    fn near_pixel(
        k: &Intrinsics,
        (i, j): (usize, usize),
        r: usize,
        hit: impl Fn(usize) -> bool,
    ) -> bool {
        let (w, h) = (k.width as usize, k.height as usize);
        (j.saturating_sub(r)..(j + r + 1).min(h))
            .any(|y| (i.saturating_sub(r)..(i + r + 1).min(w)).any(|x| hit(y * w + x)))
    }

    #[test]
    fn neus_scene_loads_with_the_dtu_split_and_its_cameras() {
        let spec = spec(RadianceLayout::NeusIdr, NEUS_VIEWS);
        let (tmp, scene) = write_and_load(&spec);
        let dir = tmp.path().join("scene");
        for f in [
            "image/000000.png",
            "image/000048.png",
            "mask/000.png",
            "mask/048.png",
        ] {
            assert!(dir.join(f).is_file(), "{f}");
        }
        assert_eq!(scene.layout, RadianceLayout::NeusIdr);
        let ids = |pos: &[usize]| {
            pos.iter()
                .map(|&p| scene.views[p].index)
                .collect::<Vec<_>>()
        };
        assert_eq!(ids(&scene.train), [25, 22, 28]);
        assert_eq!(ids(&scene.test), DTU_TEST);
        assert_eq!(
            scene.views.iter().map(|v| v.index).collect::<Vec<_>>(),
            (0..NEUS_VIEWS).collect::<Vec<_>>()
        );

        let p = prepare(&spec).unwrap();
        let object = build(&spec.object_spec().unwrap()).unwrap();
        let s = scene.scale_mat.unwrap();
        let s = Matrix4::from_fn(|i, j| s[i][j]);
        let r = SPHERE_MARGIN * p.radius;
        assert!((s - scale_mat(&p.center, r)).abs().max() < 1e-12);
        let s_inv = s.try_inverse().unwrap();
        let to_unit =
            |q: &Point3<f64>| Point3::from_homogeneous(s_inv * q.to_homogeneous()).unwrap();
        let unit_sphere = fibonacci_sphere(300, 1.0, Point3::origin());
        let mut object_pixels = 0;
        for (v, cam) in scene.views.iter().zip(&p.cameras) {
            // The loaded camera is the written one, in the unit-sphere frame.
            let k = &v.intrinsics;
            assert!(
                (k.fx - cam.intrinsics.fx).abs() < 1e-6 && (k.cx - cam.intrinsics.cx).abs() < 1e-6
            );
            assert!((k.cy - cam.intrinsics.cy).abs() < 1e-6 && (k.fy - k.fx).abs() < 1e-6);
            assert!((v.pose.center() - to_unit(&cam.pose.center())).norm() < 1e-9);
            assert!((v.pose.rotation() - cam.pose.rotation()).abs().max() < 1e-9);
            let loaded = Camera::new(*k, v.pose);
            // The whole unit sphere is in view, beyond the near bound.
            for q in &unit_sphere {
                let uv = loaded.project(q).unwrap();
                assert!(k.contains(uv), "view {}: {q} projects to {uv}", v.index);
                assert!(loaded.depth(q) > scene.near);
            }
            // The box's centre (inside it) lands on the mask; each corner next to it.
            let mask = v.mask.as_ref().unwrap();
            let uv = loaded.project(&to_unit(&p.center)).unwrap();
            let px = pixel(k, uv.x, uv.y).unwrap();
            let at = px.1 * k.width as usize + px.0;
            assert_eq!(mask[at], 1.0, "view {}", v.index);
            assert!(
                v.rgb[at].iter().sum::<f32>() > 0.1,
                "the background is black"
            );
            for q in &object.mesh.vertices {
                let uv = loaded.project(&to_unit(q)).unwrap();
                let px = pixel(k, uv.x, uv.y).unwrap();
                assert!(
                    near_pixel(k, px, 2, |i| mask[i] == 1.0),
                    "view {} vertex {q}",
                    v.index
                );
            }
            // Mask and image agree: background pixels are the background colour.
            for (m, c) in mask.iter().zip(&v.rgb) {
                if *m == 1.0 {
                    object_pixels += 1;
                } else if c.iter().any(|&x| x > 0.0) {
                    // Edge pixels blend object and background: they are under half object.
                    assert!(c.iter().all(|&x| x < 0.5), "{c:?}");
                }
            }
        }
        assert!(object_pixels > 49 * 100, "{object_pixels}");
    }

    #[test]
    fn llff_scene_loads_as_a_capture_with_the_radiance_readers_rays() {
        let spec = spec(RadianceLayout::Llff, 20);
        let (tmp, radiance) = write_and_load(&spec);
        let dir = tmp.path().join("scene");
        let loaded = nef_data::load_scene(
            &dir,
            &nef_data::LoadOptions {
                load_rgb: true,
                edges: nef_data::EdgeMaps::Auto(nef_data::EdgeDetector::default()),
                ..nef_data::LoadOptions::default()
            },
        )
        .unwrap();
        assert_eq!(loaded.layout, nef_data::Layout::Llff);
        assert_eq!(loaded.edge_origin, nef_data::EdgeOrigin::DetectedPhoto);
        assert_eq!(loaded.views.len(), 20);
        let capture = loaded.capture.unwrap();
        // No sparse points: the region comes from the views' depth bounds.
        assert_eq!(capture.roi_source, nef_data::RoiSource::Points);
        for (view, rv) in loaded.views.iter().zip(&radiance.views) {
            let pose = capture.to_train.apply_pose(&rv.pose).unwrap();
            let want = nef_geometry::Camera::new(rv.intrinsics, pose);
            for (i, j) in [(0, 0), (63, 0), (17, 40), (63, 47)] {
                let (a, b) = (view.camera.ray(i, j), want.ray(i, j));
                assert!(
                    (a.origin - b.origin).norm() < 1e-9,
                    "{} ({i}, {j})",
                    view.name
                );
                assert!((a.dir - b.dir).norm() < 1e-9, "{} ({i}, {j})", view.name);
            }
        }
        // The region holds the object (in the capture's frame, the object's own).
        let object = build(&spec.object_spec().unwrap()).unwrap();
        let roi = [capture.roi.min, capture.roi.max];
        for c in &object.curves.curves {
            for p in c.sample_uniform_t(5) {
                assert!(
                    (0..3).all(|a| roi[0][a] - 1e-9 <= p[a] && p[a] <= roi[1][a] + 1e-9),
                    "{p} outside {roi:?}"
                );
            }
        }
    }

    #[test]
    fn llff_scene_loads_with_the_llff_split_and_its_cameras() {
        let spec = spec(RadianceLayout::Llff, 20);
        let (tmp, scene) = write_and_load(&spec);
        let dir = tmp.path().join("scene");
        assert!(dir.join("images_8/image000.png").is_file());
        assert!(dir.join("images_8/image019.png").is_file());
        assert_eq!(scene.layout, RadianceLayout::Llff);
        assert_eq!(scene.test, [0, 8, 16]);
        assert_eq!(scene.train, [1, 10, 19]);
        assert!(scene.views.iter().enumerate().all(|(i, v)| v.index == i));

        let pb = read_npy_f64(dir.join("poses_bounds.npy")).unwrap();
        assert_eq!(pb.shape, [20, 17]);
        let p = prepare(&spec).unwrap();
        let object = build(&spec.object_spec().unwrap()).unwrap();
        let f = p.cameras[0].intrinsics.fx;
        let backdrop = Stage::new(
            &Mesh::default(),
            p.backdrop.as_ref(),
            p.stage.checker_phase,
            spec.background,
        );
        for ((v, cam), row) in scene
            .views
            .iter()
            .zip(&p.cameras)
            .zip(pb.data.chunks_exact(17))
        {
            // hwf of the 8x photos; the reader's focal at images_8 size is the rendered one.
            assert_eq!([row[4], row[9]], [384.0, 512.0]);
            assert!((row[14] - 8.0 * f).abs() < 1e-9);
            let k = &v.intrinsics;
            assert!(
                (k.fx - f).abs() < 1e-9
                    && (k.cx - 32.0).abs() < 1e-12
                    && (k.cy - 24.0).abs() < 1e-12
            );
            assert!((v.pose.center() - cam.pose.center()).norm() < 1e-12);
            assert!((v.pose.rotation() - cam.pose.rotation()).abs().max() < 1e-12);
            // The bounds bracket the object, and the backdrop is no farther than far.
            let (near, far) = (row[15], row[16]);
            assert!(0.0 < near && near < cam.depth(&p.center) && cam.depth(&p.center) < far);
            let loaded = Camera::new(*k, v.pose);
            // The object is where it projects: its colour differs from the backdrop's there.
            let behind = backdrop.shoot(&loaded, false);
            let differs = |i: usize| {
                v.rgb[i]
                    .iter()
                    .zip(&behind.rgb[i])
                    .any(|(a, b)| (a - b).abs() > 0.03)
            };
            let uv = loaded.project(&p.center).unwrap();
            let px = pixel(k, uv.x, uv.y).unwrap();
            assert!(differs(px.1 * 64 + px.0), "view {}", v.index);
            for q in &object.mesh.vertices {
                let uv = loaded.project(q).unwrap();
                let px = pixel(k, uv.x, uv.y).unwrap();
                assert!(near_pixel(k, px, 2, differs), "view {} vertex {q}", v.index);
            }
            // Every ray meets the floor or the wall: the backdrop's depth is finite.
            let depths = p.stage.shoot(cam, true).depths;
            assert_eq!(depths.len(), 64 * 48);
            assert!(depths.iter().all(|&d| d > 0.75 * near && d <= 1.2 * far));
        }
    }

    #[test]
    fn a_surface_point_has_one_colour_from_every_view() {
        let p = prepare(&spec(RadianceLayout::NeusIdr, NEUS_VIEWS)).unwrap();
        let lights = LIGHTS.map(|l| Vector3::from(l).normalize());
        let a = &p.cameras[24];
        let hit = p.stage.renderer.surface(&a.ray(32, 24)).unwrap();
        let color = p.stage.color(&hit, &lights);
        let mut seen = 0;
        for b in &p.cameras {
            let o = b.pose.center();
            let ray = nef_geometry::Ray::new(o, hit.point - o).unwrap();
            let h = p.stage.renderer.surface(&ray).unwrap();
            if (h.point - hit.point).norm() < 1e-9 {
                seen += 1;
                let c = p.stage.color(&h, &lights);
                assert!(
                    c.iter().zip(color).all(|(x, y)| (x - y).abs() < 1e-6),
                    "{c:?} {color:?}"
                );
            }
        }
        assert!(seen > 10, "{seen}");
    }

    #[test]
    fn specs_are_checked_and_nothing_is_left_behind() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("scene");
        let neus = spec(RadianceLayout::NeusIdr, NEUS_VIEWS);
        let bad = [
            RadianceSceneSpec {
                object: "no-such".into(),
                ..neus.clone()
            },
            RadianceSceneSpec {
                views: 48,
                ..neus.clone()
            },
            RadianceSceneSpec {
                views: 1,
                ..spec(RadianceLayout::Llff, 2)
            },
            RadianceSceneSpec {
                width: 2,
                ..neus.clone()
            },
            RadianceSceneSpec {
                height: 9000,
                ..neus.clone()
            },
            RadianceSceneSpec {
                background: [0.0, f32::NAN, 0.0],
                ..neus.clone()
            },
            RadianceSceneSpec {
                background: [1.5, 0.0, 0.0],
                ..neus
            },
        ];
        for s in &bad {
            let e = write_radiance_scene(s, &dir).unwrap_err();
            let ok = match e {
                SynthError::UnknownObject { ref known, .. } => known.contains("hex-nut"),
                SynthError::BadOptions { .. } => true,
                _ => false,
            };
            assert!(ok, "{e}");
        }
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
        // A file where the folder should go is refused, naming it.
        std::fs::write(&dir, "x").unwrap();
        let e = write_radiance_scene(&spec(RadianceLayout::Llff, 2), &dir).unwrap_err();
        assert!(e.to_string().contains("scene"), "{e}");
    }

    #[test]
    fn the_seed_fixes_the_scene() {
        let small = RadianceSceneSpec {
            width: 16,
            height: 12,
            ..spec(RadianceLayout::Llff, 4)
        };
        let tmp = tempfile::tempdir().unwrap();
        let write = |s: &RadianceSceneSpec, name: &str| {
            let d = tmp.path().join(name);
            write_radiance_scene(s, &d).unwrap();
            (
                std::fs::read(d.join("poses_bounds.npy")).unwrap(),
                std::fs::read(d.join("images_8/image003.png")).unwrap(),
            )
        };
        let a = write(&small, "a");
        assert_eq!(a, write(&small, "b"));
        // Rewriting replaces the scene in place.
        assert_eq!(a, write(&small, "a"));
        let c = write(&RadianceSceneSpec { seed: 7, ..small }, "c");
        assert_ne!(a.0, c.0);
    }

    #[test]
    fn percentiles_are_numpys() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert!((percentile(&v, 10.0) - 1.3).abs() < 1e-12);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 100.0), 4.0);
        assert_eq!(percentile(&[5.0], 99.9), 5.0);
    }

    #[test]
    fn world_and_scale_mats_project_as_neus_reads_them() {
        let p = prepare(&spec(RadianceLayout::NeusIdr, NEUS_VIEWS)).unwrap();
        let cam = &p.cameras[3];
        let x = Point3::new(0.6, 0.4, 0.55);
        let h = world_mat(cam) * x.to_homogeneous();
        let uv = cam.project(&x).unwrap();
        // OpenCV pixel coordinates are ours less a half pixel.
        assert!((h.x / h.z + 0.5 - uv.x).abs() < 1e-9 && (h.y / h.z + 0.5 - uv.y).abs() < 1e-9);
        let s = scale_mat(&p.center, 2.0);
        let q = s * Vector4::new(1.0, 0.0, 0.0, 1.0);
        assert!((q.xyz() - (p.center.coords + Vector3::new(2.0, 0.0, 0.0))).norm() < 1e-12);
    }
}
