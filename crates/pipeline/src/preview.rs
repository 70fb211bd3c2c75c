//! Preview images: curves projected over an input edge map or photograph, and curves on
//! white.

use image::{Rgb, RgbImage};
use nef_curves::CurveSet;
use nef_data::EdgeMap;
use nef_geometry::{Camera, GeometryError, Intrinsics, Point3, fibonacci_cameras};

/// Samples per curve when drawing (enough for sub-pixel steps at 800 px).
const SAMPLES_PER_CURVE: usize = 400;
/// The ABC-NEF field of view.
const FOV_X: f64 = 0.691_111_028_194_427_5;

/// `n` viewpoints around the unit cube (Fibonacci-spread, distance 2.2 from its centre).
pub fn preview_cameras(n: usize, size: u32) -> Result<Vec<Camera>, GeometryError> {
    let k = Intrinsics::from_fov_x(FOV_X, size, size)?;
    fibonacci_cameras(n, 2.2, Point3::new(0.5, 0.5, 0.5), k)
}

/// A distinct, saturated colour per curve index.
fn colour(i: usize) -> Rgb<u8> {
    let h = (i as f64 * 0.618_033_988_75).fract() * 6.0;
    let x = (1.0 - (h % 2.0 - 1.0).abs()) * 255.0;
    let (r, g, b) = match h as u32 {
        0 => (255.0, x, 0.0),
        1 => (x, 255.0, 0.0),
        2 => (0.0, 255.0, x),
        3 => (0.0, x, 255.0),
        4 => (x, 0.0, 255.0),
        _ => (255.0, 0.0, x),
    };
    Rgb([r as u8, g as u8, b as u8])
}

/// The curves, one colour each, projected over the view's edge map (shown dark gray with
/// light edges) at the edge map's resolution.
pub fn draw_curves_over_view(camera: &Camera, edge: &EdgeMap, curves: &CurveSet) -> RgbImage {
    let img = RgbImage::from_fn(edge.width, edge.height, |i, j| {
        let v = (30.0 + 150.0 * edge.get(i, j).clamp(0.0, 1.0)) as u8;
        Rgb([v, v, v])
    });
    draw_over(img, camera, curves)
}

/// The curves, one colour each, projected over the view's photograph (dimmed so the
/// curves stand out) at the photograph's resolution.
pub fn draw_curves_over_photo(
    camera: &Camera,
    photo: &nef_data::RgbImage,
    curves: &CurveSet,
) -> RgbImage {
    let img = RgbImage::from_fn(photo.width, photo.height, |i, j| {
        let p = photo.get(i, j);
        Rgb(std::array::from_fn(|c| {
            (20.0 + 160.0 * (p[c] * p[3]).clamp(0.0, 1.0)) as u8
        }))
    });
    draw_over(img, camera, curves)
}

/// Draws the curves seen from `camera` (scaled to the image) over `img`.
fn draw_over(mut img: RgbImage, camera: &Camera, curves: &CurveSet) -> RgbImage {
    let (w, h) = img.dimensions();
    let cam = if camera.intrinsics.width == w && camera.intrinsics.height == h {
        *camera
    } else {
        match camera.scaled(w, h) {
            Ok(c) => c,
            Err(_) => return img,
        }
    };
    for (k, c) in curves.curves.iter().enumerate() {
        draw_polyline(
            &mut img,
            &cam,
            &c.sample_uniform_t(SAMPLES_PER_CURVE),
            colour(k),
            0.8,
        );
    }
    img
}

/// The curves in black on white, seen from `camera`.
pub fn draw_curves_on_white(camera: &Camera, curves: &CurveSet) -> RgbImage {
    let mut img = RgbImage::from_pixel(
        camera.intrinsics.width,
        camera.intrinsics.height,
        Rgb([255, 255, 255]),
    );
    for c in &curves.curves {
        draw_polyline(
            &mut img,
            camera,
            &c.sample_uniform_t(SAMPLES_PER_CURVE),
            Rgb([0, 0, 0]),
            1.2,
        );
    }
    img
}

/// Projects the points and draws the segments between consecutive visible ones as discs of
/// `radius` pixels stamped every half pixel.
fn draw_polyline(img: &mut RgbImage, cam: &Camera, pts: &[Point3<f64>], c: Rgb<u8>, radius: f64) {
    let proj: Vec<Option<(f64, f64)>> = pts
        .iter()
        .map(|p| cam.project(p).map(|q| (q.x, q.y)))
        .collect();
    for w in proj.windows(2) {
        let (Some(a), Some(b)) = (w[0], w[1]) else {
            continue;
        };
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        if !len.is_finite() || len > 4.0 * img.width().max(img.height()) as f64 {
            continue;
        }
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            stamp(img, a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, radius, c);
        }
    }
}

fn stamp(img: &mut RgbImage, u: f64, v: f64, r: f64, c: Rgb<u8>) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (i0, i1) = ((u - r).floor() as i64, (u + r).ceil() as i64);
    let (j0, j1) = ((v - r).floor() as i64, (v + r).ceil() as i64);
    for j in j0.max(0)..=j1.min(h - 1) {
        for i in i0.max(0)..=i1.min(w - 1) {
            let (du, dv) = (i as f64 + 0.5 - u, j as f64 + 0.5 - v);
            if du * du + dv * dv <= r * r + 0.25 {
                img.put_pixel(i as u32, j as u32, c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nef_curves::Curve;

    #[test]
    fn lines_through_the_centre_darken_the_centre() {
        let cams = preview_cameras(1, 64).unwrap();
        let axis = |d: [f64; 3]| Curve::Line {
            start: Point3::new(0.5 - 0.2 * d[0], 0.5 - 0.2 * d[1], 0.5 - 0.2 * d[2]),
            end: Point3::new(0.5 + 0.2 * d[0], 0.5 + 0.2 * d[1], 0.5 + 0.2 * d[2]),
        };
        // Three axis-aligned lines through the centre: whatever the viewpoint, at least two
        // project to long strokes.
        let set = CurveSet::new(vec![
            axis([1.0, 0.0, 0.0]),
            axis([0.0, 1.0, 0.0]),
            axis([0.0, 0.0, 1.0]),
        ]);
        // The centre of the cube projects to the image centre; a line through it must paint
        // a pixel there, while the corners stay white.
        let img = draw_curves_on_white(&cams[0], &set);
        let centre = cams[0].project(&Point3::new(0.5, 0.5, 0.5)).unwrap();
        let p = img.get_pixel(centre.x as u32, centre.y as u32);
        assert_eq!(p, &Rgb([0, 0, 0]));
        assert_eq!(img.get_pixel(0, 0), &Rgb([255, 255, 255]));
        let dark = img.pixels().filter(|p| p[0] == 0).count();
        assert!(dark > 10 && dark < 64 * 64 / 4, "{dark} dark pixels");
    }
}
