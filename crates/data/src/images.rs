//! Edge maps and colour images: decoding, resampling, writing.

use std::path::Path;

use image::imageops::{self, FilterType};
use image::{DynamicImage, ImageBuffer, ImageReader, Luma, Rgba};

use crate::DataError;

/// Rec. 709 luma weights (the same as the `image` crate's grey conversion).
const LUMA: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// A grey-level edge map in `[0, 1]` (1 = edge), row-major: pixel `(i, j)` (column, row)
/// is `data[j * width + i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeMap {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` values in `[0, 1]`, row-major.
    pub data: Vec<f32>,
}

impl EdgeMap {
    /// Wraps a buffer; fails when its length is not `width * height`.
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self, DataError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// From 8-bit grey values (`v / 255`), row-major.
    pub fn from_gray8(width: u32, height: u32, bytes: &[u8]) -> Result<Self, DataError> {
        check_len(width, height, bytes.len())?;
        Ok(Self {
            width,
            height,
            data: bytes.iter().map(|&b| f32::from(b) / 255.0).collect(),
        })
    }

    /// Value at pixel `(i, j)`; 0 (no edge) outside the image.
    pub fn get(&self, i: u32, j: u32) -> f32 {
        if i >= self.width || j >= self.height {
            return 0.0;
        }
        self.data[j as usize * self.width as usize + i as usize]
    }

    /// Bilinear sample at continuous coordinates `(u, v)` (corner origin, pixel centres at
    /// `+0.5`, as in `nef_geometry::Intrinsics`); pixels outside the image count as 0.
    pub fn sample_bilinear(&self, u: f64, v: f64) -> f32 {
        bilinear(u, v, |i, j| [self.get(i, j)])[0]
    }

    /// Resampled to `width x height` with a Lanczos3 filter, clamped back to `[0, 1]`
    /// (Lanczos rings slightly past the input range). Zero sizes are raised to 1.
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let (width, height) = (width.max(1), height.max(1));
        if (width, height) == (self.width, self.height) {
            return self.clone();
        }
        let Some(img) =
            ImageBuffer::<Luma<f32>, _>::from_raw(self.width, self.height, self.data.as_slice())
        else {
            // Unreachable for maps built through the constructors; keep the map as is rather
            // than panic if someone broke the length invariant through the public fields.
            return self.clone();
        };
        let out = imageops::resize(&img, width, height, FilterType::Lanczos3);
        Self {
            width,
            height,
            data: out
                .into_raw()
                .into_iter()
                .map(|v| v.clamp(0.0, 1.0))
                .collect(),
        }
    }

    /// Whether every pixel is below `threshold` (a blank map).
    pub fn is_empty_of_edges(&self, threshold: f32) -> bool {
        self.data.iter().all(|&v| v < threshold)
    }

    /// Writes an 8-bit grey PNG (`round(255 v)`, values clamped to `[0, 1]`).
    pub fn to_png(&self, path: impl AsRef<Path>) -> Result<(), DataError> {
        let path = path.as_ref();
        let bytes: Vec<u8> = self
            .data
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        let img = ImageBuffer::<Luma<u8>, _>::from_raw(self.width, self.height, bytes).ok_or_else(
            || DataError::InvalidArgument {
                detail: format!(
                    "edge map has {} values, expected {}x{}",
                    self.data.len(),
                    self.width,
                    self.height
                ),
            },
        )?;
        img.save_with_format(path, image::ImageFormat::Png)
            .map_err(|source| DataError::Encode {
                path: path.to_path_buf(),
                source,
            })
    }
}

/// Bilinear sample at continuous coordinates `(u, v)` of the pixels `at` gives (which is
/// zero outside the image); zero where `(u, v)` is not finite.
fn bilinear<const C: usize>(u: f64, v: f64, at: impl Fn(u32, u32) -> [f32; C]) -> [f32; C] {
    let (x, y) = (u - 0.5, v - 0.5);
    if !(x.is_finite() && y.is_finite()) {
        return [0.0; C];
    }
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let px = |i: f64, j: f64| -> [f32; C] {
        if i < 0.0 || j < 0.0 {
            return [0.0; C];
        }
        // Saturating casts: huge coordinates land outside and read 0.
        at(i as u32, j as u32)
    };
    let (a, b, c, d) = (
        px(x0, y0),
        px(x0 + 1.0, y0),
        px(x0, y0 + 1.0),
        px(x0 + 1.0, y0 + 1.0),
    );
    std::array::from_fn(|k| {
        let top = a[k] * (1.0 - fx) + b[k] * fx;
        let bottom = c[k] * (1.0 - fx) + d[k] * fx;
        top * (1.0 - fy) + bottom * fy
    })
}

/// An RGBA colour image in `[0, 1]`, row-major. Images without alpha get alpha 1.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` RGBA values in `[0, 1]`, row-major, not premultiplied.
    pub data: Vec<[f32; 4]>,
}

impl RgbImage {
    /// Value at pixel `(i, j)`; transparent black outside the image.
    pub fn get(&self, i: u32, j: u32) -> [f32; 4] {
        if i >= self.width || j >= self.height {
            return [0.0; 4];
        }
        self.data[j as usize * self.width as usize + i as usize]
    }

    /// [`EdgeMap::sample_bilinear`] for RGBA: transparent black outside the image.
    pub fn sample_bilinear(&self, u: f64, v: f64) -> [f32; 4] {
        bilinear(u, v, |i, j| self.get(i, j))
    }

    /// Resampled to `width x height` with a Lanczos3 filter, clamped to `[0, 1]`.
    /// Zero sizes are raised to 1.
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let (width, height) = (width.max(1), height.max(1));
        if (width, height) == (self.width, self.height) {
            return self.clone();
        }
        let flat: Vec<f32> = self.data.iter().flatten().copied().collect();
        let Some(img) = ImageBuffer::<Rgba<f32>, _>::from_raw(self.width, self.height, flat) else {
            return self.clone();
        };
        let out = imageops::resize(&img, width, height, FilterType::Lanczos3);
        Self {
            width,
            height,
            data: out
                .pixels()
                .map(|p| p.0.map(|v| v.clamp(0.0, 1.0)))
                .collect(),
        }
    }
}

fn check_len(width: u32, height: u32, len: usize) -> Result<(), DataError> {
    if width as usize * height as usize != len {
        return Err(DataError::InvalidArgument {
            detail: format!("{len} values do not make a {width}x{height} image"),
        });
    }
    Ok(())
}

/// Most pixels an image may have: its `f32` RGBA copy (16 bytes a pixel) stays under 1 GiB.
pub const MAX_PIXELS: u64 = 1 << 26;
/// Longest side an image may have.
const MAX_SIDE: u32 = 1 << 15;
/// Most bytes the decoder may allocate for one image.
const MAX_DECODE_BYTES: u64 = 512 << 20;

/// Opens and decodes an image, with errors naming the file. A header that claims more than
/// [`MAX_PIXELS`] is refused before anything that size is allocated.
pub(crate) fn decode(path: &Path) -> Result<DynamicImage, DataError> {
    crate::require_file(path)?;
    let mut reader = ImageReader::open(path)
        .and_then(ImageReader::with_guessed_format)
        .map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    let decode_err = |source| DataError::Decode {
        path: path.to_path_buf(),
        source,
    };
    let decoder = reader.into_decoder().map_err(decode_err)?;
    let (w, h) = image::ImageDecoder::dimensions(&decoder);
    if u64::from(w) * u64::from(h) > MAX_PIXELS
        || image::ImageDecoder::total_bytes(&decoder) > MAX_DECODE_BYTES
    {
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            detail: format!("a {w}x{h} image is larger than {MAX_PIXELS} pixels"),
        });
    }
    DynamicImage::from_decoder(decoder).map_err(decode_err)
}

/// Loads an edge map: 8- or 16-bit grey (alpha ignored), or RGB/RGBA converted to Rec. 709
/// luma with alpha ignored (edge detectors sometimes save RGBA with an arbitrary alpha).
pub fn load_edge_map(path: impl AsRef<Path>) -> Result<EdgeMap, DataError> {
    let path = path.as_ref();
    let img = decode(path)?;
    let (width, height) = (img.width(), img.height());
    let data = if img.color().has_color() {
        img.to_rgb32f()
            .pixels()
            .map(|p| LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2])
            .map(|v| v.clamp(0.0, 1.0))
            .collect()
    } else {
        img.to_luma32f().into_raw()
    };
    Ok(EdgeMap {
        width,
        height,
        data,
    })
}

/// Loads a colour image as RGBA in `[0, 1]` (grey is replicated, missing alpha becomes 1).
pub fn load_rgb(path: impl AsRef<Path>) -> Result<RgbImage, DataError> {
    let path = path.as_ref();
    let img = decode(path)?;
    let (width, height) = (img.width(), img.height());
    let data = img.to_rgba32f().pixels().map(|p| p.0).collect();
    Ok(RgbImage {
        width,
        height,
        data,
    })
}

/// An alpha channel counts as a mask only when some pixel is below this.
const MASK_ALPHA: f32 = 0.5;

/// The alpha channel of a colour image as a coverage map, or `None` when it is opaque
/// everywhere (no alpha, or nothing transparent: no mask to learn from).
pub fn alpha_of(img: &RgbImage) -> Option<EdgeMap> {
    mask_of(
        img.width,
        img.height,
        img.data.iter().map(|p| p[3]).collect(),
    )
}

/// Reads only the alpha channel of a colour image (see [`alpha_of`]); `None` when the image
/// has no alpha channel or is opaque everywhere.
pub fn load_alpha(path: impl AsRef<Path>) -> Result<Option<EdgeMap>, DataError> {
    let path = path.as_ref();
    let img = decode(path)?;
    if !img.color().has_alpha() {
        return Ok(None);
    }
    let data = img
        .to_rgba32f()
        .pixels()
        .map(|p| p.0[3].clamp(0.0, 1.0))
        .collect();
    Ok(mask_of(img.width(), img.height(), data))
}

/// An alpha channel as a mask, unless nothing in it is transparent.
/// Reads an object mask (grey or colour, white on the object; its luminance in `[0, 1]`) as
/// an alpha map; `None` when it is white everywhere.
pub(crate) fn load_mask(path: impl AsRef<Path>) -> Result<Option<EdgeMap>, DataError> {
    let img = decode(path.as_ref())?;
    let data = img
        .to_luma32f()
        .pixels()
        .map(|p| p.0[0].clamp(0.0, 1.0))
        .collect();
    Ok(mask_of(img.width(), img.height(), data))
}

fn mask_of(width: u32, height: u32, data: Vec<f32>) -> Option<EdgeMap> {
    data.iter().any(|&a| a < MASK_ALPHA).then_some(EdgeMap {
        width,
        height,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, ImageBuffer, Rgb};

    #[test]
    fn gray8_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("e.png");
        GrayImage::from_raw(3, 2, vec![0, 51, 255, 102, 0, 204])
            .unwrap()
            .save(&p)
            .unwrap();
        let e = load_edge_map(&p).unwrap();
        assert_eq!((e.width, e.height), (3, 2));
        assert_eq!(e.data, vec![0.0, 0.2, 1.0, 0.4, 0.0, 0.8]);
        assert_eq!(e.get(2, 0), 1.0);
        assert_eq!(e.get(0, 1), 0.4);
        assert_eq!(e.get(3, 0), 0.0);
        assert_eq!(e.get(0, 2), 0.0);
    }

    #[test]
    fn gray16_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("e16.png");
        ImageBuffer::<Luma<u16>, _>::from_raw(2, 1, vec![65535u16, 13107])
            .unwrap()
            .save(&p)
            .unwrap();
        let e = load_edge_map(&p).unwrap();
        assert_eq!(e.data, vec![1.0, 0.2]);
    }

    #[test]
    fn rgb_and_rgba_use_luma_and_ignore_alpha() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.png");
        ImageBuffer::<Rgb<u8>, _>::from_raw(2, 1, vec![255, 255, 255, 255, 0, 0])
            .unwrap()
            .save(&p)
            .unwrap();
        let e = load_edge_map(&p).unwrap();
        assert_eq!(e.data, vec![1.0, 0.2126]);
        let q = dir.path().join("rgba.png");
        // White with alpha 0 is still a full edge.
        ImageBuffer::<Rgba<u8>, _>::from_raw(2, 1, vec![255, 255, 255, 0, 0, 255, 0, 128])
            .unwrap()
            .save(&q)
            .unwrap();
        let e = load_edge_map(&q).unwrap();
        assert_eq!(e.data, vec![1.0, 0.7152]);
        let c = load_rgb(&q).unwrap();
        assert_eq!(c.get(0, 0), [1.0, 1.0, 1.0, 0.0]);
        assert_eq!(c.get(1, 0), [0.0, 1.0, 0.0, 128.0 / 255.0]);
        assert_eq!(load_rgb(&p).unwrap().get(1, 0), [1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.png");
        let e = EdgeMap::from_gray8(2, 2, &[0, 1, 128, 255]).unwrap();
        e.to_png(&p).unwrap();
        assert_eq!(load_edge_map(&p).unwrap(), e);
        assert!(EdgeMap::from_gray8(2, 2, &[0, 1, 2]).is_err());
        assert!(EdgeMap::new(1, 1, vec![]).is_err());
    }

    #[test]
    fn resize_keeps_constant_and_halves_size() {
        let e = EdgeMap::new(8, 6, vec![0.25; 48]).unwrap();
        let h = e.resized(4, 3);
        assert_eq!((h.width, h.height, h.data.len()), (4, 3, 12));
        for v in &h.data {
            assert!((v - 0.25).abs() < 1e-6, "{v}");
        }
        // A sharp step overshoots under Lanczos; the result is clamped to [0, 1].
        let step: Vec<f32> = (0..64).map(|k| if k % 8 < 4 { 0.0 } else { 1.0 }).collect();
        let s = EdgeMap::new(8, 8, step).unwrap().resized(5, 5);
        assert!(s.data.iter().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(e.resized(8, 6), e);
        let c = RgbImage {
            width: 4,
            height: 4,
            data: vec![[0.5, 0.25, 1.0, 1.0]; 16],
        }
        .resized(2, 2);
        assert_eq!((c.width, c.height, c.data.len()), (2, 2, 4));
        for p in &c.data {
            for (a, b) in p.iter().zip([0.5, 0.25, 1.0, 1.0]) {
                assert!((a - b).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn empty_check_and_bilinear() {
        let e = EdgeMap::from_gray8(2, 2, &[0, 2, 0, 255]).unwrap();
        assert!(!e.is_empty_of_edges(0.01));
        assert!(
            EdgeMap::from_gray8(2, 1, &[0, 2])
                .unwrap()
                .is_empty_of_edges(0.01)
        );
        // At a pixel centre the sample is the pixel; between the four centres, their mean.
        assert_eq!(e.sample_bilinear(1.5, 1.5), 1.0);
        assert!((e.sample_bilinear(1.0, 1.0) - (2.0 / 255.0 + 1.0) / 4.0).abs() < 1e-7);
        assert_eq!(e.sample_bilinear(-5.0, 1.0), 0.0);
        assert_eq!(e.sample_bilinear(f64::NAN, 1.0), 0.0);
    }

    #[test]
    fn decode_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.png");
        std::fs::write(&p, b"\x89PNG\r\n\x1a\nnot really a png").unwrap();
        let e = load_edge_map(&p).unwrap_err();
        assert!(matches!(e, DataError::Decode { .. }), "{e:?}");
        assert!(e.to_string().contains("bad.png"), "{e}");
        let missing = dir.path().join("none.png");
        let e = load_rgb(&missing).unwrap_err();
        assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
        assert!(e.to_string().contains("none.png"), "{e}");
    }
}
