//! Whole-view renders for inspection (edge and depth maps as PNG).

use std::path::Path;

use nef_field::Field;
use nef_geometry::{Aabb, Camera};
use rayon::prelude::*;

use crate::RenderError;
use crate::march::{RenderBuf, render_segment};
use crate::rays::segment_of;
use crate::sampler::Sampler;

/// A rendered view: per-pixel edge value and expected depth (0 where nothing was hit).
#[derive(Debug, Clone, PartialEq)]
pub struct FieldRender {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Rendered edge value per pixel, row-major.
    pub edge: Vec<f32>,
    /// Expected depth along the ray (weights-normalised distance from the camera).
    pub depth: Vec<f32>,
}

/// Renders every pixel of `camera` through the field (rows in parallel).
#[allow(clippy::too_many_arguments)]
pub fn render_view<F: Field>(
    field: &F,
    beta: f32,
    camera: &Camera,
    bounds: &Aabb,
    near: f32,
    far: f32,
    sampler: &dyn Sampler,
) -> FieldRender {
    let (w, h) = (camera.width(), camera.height());
    let rows: Vec<(Vec<f32>, Vec<f32>)> = (0..h)
        .into_par_iter()
        .map_init(RenderBuf::<F::Tape>::default, |buf, j| {
            let mut e = Vec::with_capacity(w as usize);
            let mut d = Vec::with_capacity(w as usize);
            for i in 0..w {
                let seg = segment_of(camera, bounds, near, far, i, j);
                let (v, depth) = render_segment(field, beta, &seg, sampler, buf);
                e.push(v);
                d.push(depth);
            }
            (e, d)
        })
        .collect();
    let mut out = FieldRender {
        width: w,
        height: h,
        edge: Vec::with_capacity((w * h) as usize),
        depth: Vec::with_capacity((w * h) as usize),
    };
    for (e, d) in rows {
        out.edge.extend(e);
        out.depth.extend(d);
    }
    out
}

/// Writes values in \[0, 1\] as an 8-bit gray PNG, atomically.
pub fn write_gray_png(
    path: &Path,
    width: u32,
    height: u32,
    values: &[f32],
) -> Result<(), RenderError> {
    use image::ImageEncoder;
    if values.len() != (width * height) as usize {
        return Err(RenderError::InvalidConfig {
            detail: format!(
                "{}: {} values for a {width}x{height} image",
                path.display(),
                values.len()
            ),
        });
    }
    let bytes: Vec<u8> = values
        .iter()
        .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    nef_io::write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(&bytes, width, height, image::ExtendedColorType::L8)
            .map_err(std::io::Error::other)
    })?;
    Ok(())
}

impl FieldRender {
    /// Writes `edge.png` and `depth.png` (depth mapped from `[near, far]` to white..black,
    /// empty pixels black) with the given file stem prefix into `dir`.
    pub fn write_pngs(
        &self,
        dir: &Path,
        prefix: &str,
        near: f32,
        far: f32,
    ) -> Result<(), RenderError> {
        write_gray_png(
            &dir.join(format!("{prefix}edge.png")),
            self.width,
            self.height,
            &self.edge,
        )?;
        let span = (far - near).max(1e-6);
        let d: Vec<f32> = self
            .depth
            .iter()
            .zip(&self.edge)
            .map(|(&d, &e)| {
                if e > 0.05 {
                    1.0 - (d / e.max(1e-6) - near) / span
                } else {
                    0.0
                }
            })
            .collect();
        write_gray_png(
            &dir.join(format!("{prefix}depth.png")),
            self.width,
            self.height,
            &d,
        )
    }
}
