//! A tiny synthetic scene for tests and benches: the 12 edges of a cube seen by
//! Fibonacci-placed cameras.

use nef_data::{EdgeMap, Layout, Scene, View};
use nef_geometry::{Aabb, Intrinsics, Point3, fibonacci_cameras};

use crate::RenderError;

/// The 12 edges of the cube `[0.25, 0.75]^3` as dense points.
pub fn wire_cube_points() -> Vec<Point3<f64>> {
    let mut pts = Vec::new();
    for a in 0..3 {
        for (u, v) in [(0.25, 0.25), (0.25, 0.75), (0.75, 0.25), (0.75, 0.75)] {
            for s in 0..400 {
                let t = 0.25 + 0.5 * f64::from(s) / 399.0;
                let mut p = [0.0; 3];
                p[a] = t;
                p[(a + 1) % 3] = u;
                p[(a + 2) % 3] = v;
                pts.push(Point3::new(p[0], p[1], p[2]));
            }
        }
    }
    pts
}

/// `n_views` cameras 4 units from (0.5, 0.5, 0.5) with `size x size` edge maps of the wire
/// cube (one-pixel lines), bounds `[-0.1, 1.1]^3`, near 2, far 6.
pub fn wire_cube_scene(n_views: usize, size: u32) -> Result<Scene, RenderError> {
    let s = f64::from(size);
    let k = Intrinsics::new(s * 1.4, s * 1.4, s / 2.0, s / 2.0, size, size)
        .map_err(nef_data::DataError::from)?;
    let cams = fibonacci_cameras(n_views, 4.0, Point3::new(0.5, 0.5, 0.5), k)
        .map_err(nef_data::DataError::from)?;
    let pts = wire_cube_points();
    let mut views = Vec::with_capacity(cams.len());
    for (i, cam) in cams.iter().enumerate() {
        let mut data = vec![0.0f32; (size * size) as usize];
        for p in &pts {
            if let Some(uv) = cam.project(p)
                && uv.x >= 0.0
                && uv.y >= 0.0
                && uv.x < s
                && uv.y < s
            {
                data[uv.y as usize * size as usize + uv.x as usize] = 1.0;
            }
        }
        views.push(View {
            name: format!("{i}"),
            camera: *cam,
            edge: EdgeMap::new(size, size, data)?,
            rgb: None,
            alpha: None,
            edge_path: format!("{i}.png").into(),
            colour: None,
        });
    }
    Ok(Scene {
        root: "synthetic-wire-cube".into(),
        layout: Layout::NerfBlender,
        views,
        edge_origin: nef_data::EdgeOrigin::Files,
        edge_reason: "made in memory".into(),
        bounds: Aabb::cube(-0.1, 1.1).map_err(nef_data::DataError::from)?,
        near: 2.0,
        far: 6.0,
        world_to_gt: None,
        capture: None,
        skipped: Vec::new(),
    })
}
