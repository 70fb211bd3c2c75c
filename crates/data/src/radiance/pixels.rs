//! Colour images and masks as the radiance metrics see them: the stored values over their
//! maximum, in `f64` with no rounding, and the exact linear `1/f` reduction.

use std::path::Path;

use image::DynamicImage;

use crate::DataError;
use crate::images::decode;

/// An RGB image in `f64`, row-major: pixel `(i, j)` (column, row) is `data[j * width + i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExactRgb {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` RGB values.
    pub data: Vec<[f64; 3]>,
}

impl ExactRgb {
    /// Reduced by the exact factor `f` with [`resize_linear_exact`].
    pub fn reduced(&self, f: u32) -> Self {
        let (width, height, data) = resize_linear_exact(self.width, self.height, &self.data, f);
        Self {
            width,
            height,
            data,
        }
    }
}

/// Whether the image stores more than 8 bits a channel (float images count as 16).
fn is_wide(img: &DynamicImage) -> bool {
    img.color().bytes_per_pixel() / img.color().channel_count() > 1
}

/// Loads a colour image as RGB: 8-bit values / 255, 16-bit values / 65535 (float images
/// as they are), grey replicated, alpha dropped (not composited).
pub fn load_rgb_exact(path: impl AsRef<Path>) -> Result<ExactRgb, DataError> {
    let img = decode(path.as_ref())?;
    let (width, height) = (img.width(), img.height());
    let data = match &img {
        DynamicImage::ImageRgb32F(_) | DynamicImage::ImageRgba32F(_) => img
            .to_rgb32f()
            .pixels()
            .map(|p| p.0.map(f64::from))
            .collect(),
        _ if is_wide(&img) => img
            .to_rgb16()
            .pixels()
            .map(|p| p.0.map(|v| f64::from(v) / 65535.0))
            .collect(),
        _ => img
            .to_rgb8()
            .pixels()
            .map(|p| p.0.map(|v| f64::from(v) / 255.0))
            .collect(),
    };
    Ok(ExactRgb {
        width,
        height,
        data,
    })
}

/// Loads a mask as RGB of 0 and 1: 1 exactly where the stored channel is at its maximum
/// (RegNeRF's `mask / 255 == 1`), per channel.
pub fn load_mask_exact(path: impl AsRef<Path>) -> Result<ExactRgb, DataError> {
    let img = decode(path.as_ref())?;
    let (width, height) = (img.width(), img.height());
    let on = |b: bool| if b { 1.0 } else { 0.0 };
    let data = if is_wide(&img) {
        img.to_rgb16()
            .pixels()
            .map(|p| p.0.map(|v| on(v == u16::MAX)))
            .collect()
    } else {
        img.to_rgb8()
            .pixels()
            .map(|p| p.0.map(|v| on(v == u8::MAX)))
            .collect()
    };
    Ok(ExactRgb {
        width,
        height,
        data,
    })
}

/// OpenCV's `INTER_LINEAR` for an exact `1/f` reduction, as `nvs_eval.py`'s
/// `resize_linear_exact`: the output is `floor(w / f) x floor(h / f)`, output pixel `X`
/// samples source `x = (X + 0.5) f - 0.5` linearly (clamped at the last pixel), rows first,
/// then columns. `f <= 1` copies.
pub fn resize_linear_exact<const C: usize>(
    width: u32,
    height: u32,
    data: &[[f64; C]],
    f: u32,
) -> (u32, u32, Vec<[f64; C]>) {
    if f <= 1 || data.len() != width as usize * height as usize {
        return (width, height, data.to_vec());
    }
    let (w, h) = (width as usize, height as usize);
    let (nw, nh) = (w / f as usize, h / f as usize);
    let taps = |n: usize, len: usize| -> Vec<(usize, usize, f64)> {
        (0..n)
            .map(|x| {
                let s = (x as f64 + 0.5) * f64::from(f) - 0.5;
                let i0 = s.floor();
                let t = s - i0;
                let i0 = i0 as usize;
                (i0, (i0 + 1).min(len - 1), t)
            })
            .collect()
    };
    let lerp = |a: &[f64; C], b: &[f64; C], t: f64| -> [f64; C] {
        std::array::from_fn(|c| a[c] * (1.0 - t) + b[c] * t)
    };
    let mut rows = Vec::with_capacity(nh * w);
    for (i0, i1, t) in taps(nh, h) {
        for x in 0..w {
            rows.push(lerp(&data[i0 * w + x], &data[i1 * w + x], t));
        }
    }
    let cols = taps(nw, w);
    let mut out = Vec::with_capacity(nh * nw);
    for y in 0..nh {
        for &(i0, i1, t) in &cols {
            out.push(lerp(&rows[y * w + i0], &rows[y * w + i1], t));
        }
    }
    (nw as u32, nh as u32, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb, Rgba};

    #[test]
    fn exact_values_for_8_and_16_bit_grey_and_alpha() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgba.png");
        ImageBuffer::<Rgba<u8>, _>::from_raw(2, 1, vec![255, 1, 128, 0, 3, 4, 5, 255])
            .unwrap()
            .save(&p)
            .unwrap();
        let a = load_rgb_exact(&p).unwrap();
        assert_eq!(
            a.data,
            vec![
                [1.0, 1.0 / 255.0, 128.0 / 255.0],
                [3.0 / 255.0, 4.0 / 255.0, 5.0 / 255.0]
            ]
        );
        let p = dir.path().join("rgb16.png");
        ImageBuffer::<Rgb<u16>, _>::from_raw(1, 1, vec![65535, 300, 40000])
            .unwrap()
            .save(&p)
            .unwrap();
        assert_eq!(
            load_rgb_exact(&p).unwrap().data,
            vec![[1.0, 300.0 / 65535.0, 40000.0 / 65535.0]]
        );
        let p = dir.path().join("g.png");
        ImageBuffer::<Luma<u8>, _>::from_raw(1, 1, vec![51])
            .unwrap()
            .save(&p)
            .unwrap();
        assert_eq!(load_rgb_exact(&p).unwrap().data, vec![[0.2; 3]]);
        let m = dir.path().join("m.png");
        ImageBuffer::<Rgb<u8>, _>::from_raw(2, 1, vec![255, 255, 254, 0, 255, 0])
            .unwrap()
            .save(&m)
            .unwrap();
        assert_eq!(
            load_mask_exact(&m).unwrap().data,
            vec![[1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
        );
        let e = load_rgb_exact(dir.path().join("none.png")).unwrap_err();
        assert!(e.to_string().contains("none.png"), "{e}");
    }

    #[test]
    fn linear_reduction_by_four_is_the_mean_of_the_central_2x2() {
        // 9 x 5 source: the output is 2 x 1 (floor), from rows 1-2 and columns 1-2 / 5-6.
        let (w, h) = (9u32, 5u32);
        let data: Vec<[f64; 1]> = (0..w * h).map(|k| [f64::from(k * k % 17)]).collect();
        let at = |x: u32, y: u32| data[(y * w + x) as usize][0];
        let (nw, nh, out) = resize_linear_exact(w, h, &data, 4);
        assert_eq!((nw, nh), (2, 1));
        for (x, o) in out.iter().enumerate() {
            let x0 = 4 * x as u32 + 1;
            let mean = (at(x0, 1) + at(x0 + 1, 1) + at(x0, 2) + at(x0 + 1, 2)) / 4.0;
            assert!((o[0] - mean).abs() < 1e-12);
        }
        // Factor 3: source x = 3X + 1 exactly, so it picks pixels.
        let (_, _, out3) = resize_linear_exact(w, h, &data, 3);
        assert_eq!(out3[0][0], at(1, 1));
        assert_eq!(out3[2][0], at(7, 1));
        // Factor 1 copies.
        assert_eq!(resize_linear_exact(w, h, &data, 1).2, data);
    }
}
