//! Novel-view synthesis metrics of sparse-view radiance fields (RegNeRF protocol), the same
//! numbers as `shared/tools/nvs_eval.py`: PSNR, the Gaussian SSIM of mip-NeRF / RegNeRF,
//! scikit-image's default SSIM (FreeNeRF's), and on DTU the masked variants.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nef_data::radiance::{
    self, DTU_DOWNSAMPLE, DTU_TEST, DTU_TRAIN, ExactRgb, dtu_image_files, dtu_mask_path,
    llff_image_files, llff_split,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::EvalError;

/// Version of [`NvsReport`].
pub const NVS_REPORT_VERSION: u32 = 1;

/// An RGB image in `f64`, row-major (pixel `(i, j)` is `data[j * width + i]`), values in
/// `[0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Image3 {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` RGB values.
    pub data: Vec<[f64; 3]>,
}

impl Image3 {
    /// Wraps values; fails when their count is not `width * height`.
    pub fn new(width: u32, height: u32, data: Vec<[f64; 3]>) -> Result<Self, EvalError> {
        if data.len() != width as usize * height as usize {
            return Err(EvalError::InvalidImage {
                detail: format!("{} pixels do not make a {width}x{height} image", data.len()),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Every value clamped to `[0, 1]` (NaN stays NaN, as numpy's `clip`).
    pub fn clipped(mut self) -> Self {
        for p in &mut self.data {
            *p = p.map(|v| v.clamp(0.0, 1.0));
        }
        self
    }

    fn same_size(&self, other: &Self) -> bool {
        self.width == other.width
            && self.height == other.height
            && self.data.len() == other.data.len()
            && self.data.len() == self.width as usize * self.height as usize
    }

    /// One channel as a plane.
    fn plane(&self, c: usize) -> Vec<f64> {
        self.data.iter().map(|p| p[c]).collect()
    }
}

impl From<ExactRgb> for Image3 {
    fn from(i: ExactRgb) -> Self {
        Self {
            width: i.width,
            height: i.height,
            data: i.data,
        }
    }
}

/// `-10 log10(MSE)` over all pixels and channels; infinite for equal images, NaN for
/// images of different sizes or none.
pub fn psnr(a: &Image3, b: &Image3) -> f64 {
    if !a.same_size(b) || a.data.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = a
        .data
        .par_chunks(4096)
        .zip(b.data.par_chunks(4096))
        .map(|(x, y)| sq_sum(x.iter().zip(y).map(|(p, q)| (p, q, [true; 3]))))
        .sum();
    psnr_of_mse(sum / (3 * a.data.len()) as f64)
}

fn psnr_of_mse(mse: f64) -> f64 {
    if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

/// Sum of squared differences of the selected channels.
fn sq_sum<'a>(it: impl Iterator<Item = (&'a [f64; 3], &'a [f64; 3], [bool; 3])>) -> f64 {
    let mut s = 0.0;
    for (p, q, sel) in it {
        for c in 0..3 {
            if sel[c] {
                let d = p[c] - q[c];
                s += d * d;
            }
        }
    }
    s
}

/// PSNR over the pixels where `mask` is exactly 1 (RegNeRF's `psnr_masked`): NaN when no
/// pixel is, or the sizes differ.
pub fn psnr_masked(a: &Image3, b: &Image3, mask: &[f64]) -> f64 {
    let m: Vec<[f64; 3]> = mask.iter().map(|&v| [v; 3]).collect();
    psnr_masked_channels(a, b, &m)
}

/// [`psnr_masked`] with a mask per channel, as `nvs_eval.py` applies the three channels of
/// the mask image: the MSE is over the (pixel, channel) pairs whose mask is exactly 1.
pub fn psnr_masked_channels(a: &Image3, b: &Image3, mask: &[[f64; 3]]) -> f64 {
    if !a.same_size(b) || mask.len() != a.data.len() {
        return f64::NAN;
    }
    let n: usize = mask
        .iter()
        .map(|m| m.iter().filter(|&&v| v == 1.0).count())
        .sum();
    if n == 0 {
        return f64::NAN;
    }
    let sum = sq_sum(
        a.data
            .iter()
            .zip(&b.data)
            .zip(mask)
            .map(|((p, q), m)| (p, q, m.map(|v| v == 1.0))),
    );
    psnr_of_mse(sum / n as f64)
}

/// `img * mask + (1 - mask)`: the object on a white background (RegNeRF's masked SSIM).
/// A mask of the wrong length leaves the image as it is.
pub fn composite_white(img: &Image3, mask: &[f64]) -> Image3 {
    let m: Vec<[f64; 3]> = mask.iter().map(|&v| [v; 3]).collect();
    composite_white_channels(img, &m)
}

/// [`composite_white`] with a mask per channel.
pub fn composite_white_channels(img: &Image3, mask: &[[f64; 3]]) -> Image3 {
    if mask.len() != img.data.len() {
        return img.clone();
    }
    Image3 {
        width: img.width,
        height: img.height,
        data: img
            .data
            .iter()
            .zip(mask)
            .map(|(p, m)| std::array::from_fn(|c| p[c] * m[c] + (1.0 - m[c])))
            .collect(),
    }
}

/// The 11-tap Gaussian of sigma 1.5 of mip-NeRF's `compute_ssim`, normalised.
fn gauss_taps() -> [f64; 11] {
    let f: [f64; 11] = std::array::from_fn(|k| {
        let x = (k as f64 - 5.0) / 1.5;
        (-0.5 * x * x).exp()
    });
    let s: f64 = f.iter().sum();
    f.map(|v| v / s)
}

/// A separable 'valid' correlation of a `w x h` plane with `taps` along rows then columns:
/// a `(w - n + 1) x (h - n + 1)` plane, where every tap lies inside the image.
fn valid_filter(z: &[f64], w: usize, h: usize, taps: &[f64]) -> Vec<f64> {
    let n = taps.len();
    let (ow, oh) = (w + 1 - n, h + 1 - n);
    // Along axis 0 (down the columns) first, as scipy's correlate1d(axis=0) then axis=1.
    let mut tmp = vec![0.0; oh * w];
    for (y, row) in tmp.chunks_exact_mut(w).enumerate() {
        for (k, &t) in taps.iter().enumerate() {
            let src = &z[(y + k) * w..(y + k + 1) * w];
            for (o, &v) in row.iter_mut().zip(src) {
                *o += t * v;
            }
        }
    }
    let mut out = vec![0.0; oh * ow];
    for (y, row) in out.chunks_exact_mut(ow).enumerate() {
        let src = &tmp[y * w..(y + 1) * w];
        for (x, o) in row.iter_mut().enumerate() {
            *o = taps.iter().zip(&src[x..x + n]).map(|(t, v)| t * v).sum();
        }
    }
    out
}

/// The five filtered planes of one channel pair: means, second moments, cross moment.
fn moments(a: &[f64], b: &[f64], w: usize, h: usize, taps: &[f64]) -> [Vec<f64>; 5] {
    let aa: Vec<f64> = a.iter().map(|v| v * v).collect();
    let bb: Vec<f64> = b.iter().map(|v| v * v).collect();
    let ab: Vec<f64> = a.iter().zip(b).map(|(x, y)| x * y).collect();
    [a, b, &aa, &bb, &ab].map(|z| valid_filter(z, w, h, taps))
}

/// Per-channel SSIM maps of two images, each reduced by `reduce`, averaged over all
/// channels and pixels; NaN when the sizes differ or the image is smaller than the window.
fn ssim_with(
    a: &Image3,
    b: &Image3,
    taps: &[f64],
    reduce: impl Fn(&[Vec<f64>; 5]) -> (f64, usize) + Sync,
) -> f64 {
    let (w, h) = (a.width as usize, a.height as usize);
    if !a.same_size(b) || w < taps.len() || h < taps.len() {
        return f64::NAN;
    }
    let per_channel: Vec<(f64, usize)> = (0..3)
        .into_par_iter()
        .map(|c| reduce(&moments(&a.plane(c), &b.plane(c), w, h, taps)))
        .collect();
    per_channel.iter().map(|(s, _)| s).sum::<f64>()
        / per_channel.iter().map(|(_, n)| *n).sum::<usize>() as f64
}

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

/// SSIM as mip-NeRF / RegNeRF `compute_ssim` (and `nvs_eval.py`'s `ssim_gauss`): Gaussian
/// window 11, sigma 1.5, data range 1, 'valid' filtering, variances clamped at 0 and the
/// covariance at their geometric mean, the mean over channels and pixels.
pub fn ssim_gauss(a: &Image3, b: &Image3) -> f64 {
    ssim_with(a, b, &gauss_taps(), |[mu0, mu1, e00, e11, e01]| {
        let mut sum = 0.0;
        for i in 0..mu0.len() {
            let (m0, m1) = (mu0[i], mu1[i]);
            let (m00, m11, m01) = (m0 * m0, m1 * m1, m0 * m1);
            let s00 = (e00[i] - m00).max(0.0);
            let s11 = (e11[i] - m11).max(0.0);
            let s01 = e01[i] - m01;
            let s01 = sign(s01) * (s00 * s11).sqrt().min(s01.abs());
            sum += ((2.0 * m01 + C1) * (2.0 * s01 + C2)) / ((m00 + m11 + C1) * (s00 + s11 + C2));
        }
        (sum, mu0.len())
    })
}

/// numpy's `sign` (0 at 0, NaN for NaN).
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        v
    }
}

/// `skimage.metrics.structural_similarity(a, b, channel_axis=-1, data_range=1)`: a uniform
/// 7x7 window, sample covariance (x 49/48), the map cropped by 3 on each side, the mean
/// per channel, then over channels. The crop keeps exactly the pixels whose window lies
/// inside the image, so scipy's 'reflect' border never enters and a 'valid' box filter
/// computes the same values.
pub fn ssim_uniform7(a: &Image3, b: &Image3) -> f64 {
    const N: f64 = 49.0;
    let cov_norm = N / (N - 1.0);
    ssim_with(a, b, &[1.0 / 7.0; 7], |[ux, uy, uxx, uyy, uxy]| {
        let mut sum = 0.0;
        for i in 0..ux.len() {
            let (x, y) = (ux[i], uy[i]);
            let vx = cov_norm * (uxx[i] - x * x);
            let vy = cov_norm * (uyy[i] - y * y);
            let vxy = cov_norm * (uxy[i] - x * y);
            let a1 = 2.0 * x * y + C1;
            let a2 = 2.0 * vxy + C2;
            let b1 = x * x + y * y + C1;
            let b2 = vx + vy + C2;
            sum += (a1 * a2) / (b1 * b2);
        }
        (sum, ux.len())
    })
}

/// How renders are matched to the test views (`nvs_eval.py --index`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IndexMode {
    /// By the GT file stem, else by a trailing integer that fits exactly one of the two
    /// integer modes.
    #[default]
    Auto,
    /// By the GT file stem only.
    Name,
    /// The trailing integer is the dataset index (LLFF: position in the sorted image list,
    /// DTU: the view id).
    Dataset,
    /// The trailing integer is the position in the test list (RegNeRF's `color_NNN.png`).
    Test,
}

impl std::str::FromStr for IndexMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "name" => Ok(Self::Name),
            "dataset" => Ok(Self::Dataset),
            "test" => Ok(Self::Test),
            _ => Err(format!(
                "unknown index mode {s:?} (auto, name, dataset or test)"
            )),
        }
    }
}

/// The metrics of one test view. Keys as `nvs_eval.py`'s `per_image` rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NvsViewMetrics {
    /// Dataset index (LLFF: position in the sorted image list; DTU: view id).
    pub index: usize,
    /// The GT file's name.
    pub gt: String,
    /// The render's file name.
    pub render: String,
    /// PSNR over the whole image.
    #[serde(with = "json_f64")]
    pub psnr: f64,
    /// Gaussian SSIM over the whole image.
    #[serde(with = "json_f64")]
    pub ssim: f64,
    /// scikit-image SSIM over the whole image.
    #[serde(with = "json_f64")]
    pub ssim_skimage7: f64,
    /// DTU: PSNR over the mask.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub psnr_masked: Option<f64>,
    /// DTU: Gaussian SSIM of the object on white.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub ssim_masked: Option<f64>,
    /// DTU: scikit-image SSIM of the object on white.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub ssim_skimage7_masked: Option<f64>,
    /// DTU: the fraction of pixels inside the mask.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub mask_frac: Option<f64>,
}

/// The means over the test views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NvsMeans {
    /// Mean PSNR.
    #[serde(with = "json_f64")]
    pub psnr: f64,
    /// Mean Gaussian SSIM.
    #[serde(with = "json_f64")]
    pub ssim: f64,
    /// Mean scikit-image SSIM.
    #[serde(with = "json_f64")]
    pub ssim_skimage7: f64,
    /// DTU: mean masked PSNR.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub psnr_masked: Option<f64>,
    /// DTU: mean masked Gaussian SSIM.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub ssim_masked: Option<f64>,
    /// DTU: mean masked scikit-image SSIM.
    #[serde(
        default,
        with = "json_f64_opt",
        skip_serializing_if = "Option::is_none"
    )]
    pub ssim_skimage7_masked: Option<f64>,
}

/// A novel-view evaluation, keyed as `nvs_eval.py`'s JSON output so the two can be diffed
/// (non-finite values are written `"inf"`, `"-inf"` and `null` for NaN, where Python writes
/// `Infinity` and `NaN`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NvsReport {
    /// [`NVS_REPORT_VERSION`].
    pub version: u32,
    /// The scene folder's name.
    pub scene: String,
    /// `"llff"` or `"dtu"`.
    pub kind: String,
    /// Train views of the split.
    pub n_train: usize,
    /// The train views' GT file names.
    pub train: Vec<String>,
    /// The test views' GT file names.
    pub test: Vec<String>,
    /// `"name"`, `"dataset index"` or `"test position"`.
    pub renders_matched_by: String,
    /// DTU: how GT and mask were reduced (`"linear"`); `None` for LLFF.
    pub dtu_resize: Option<String>,
    /// Means over the test views.
    pub mean: NvsMeans,
    /// One row per test view, in test order.
    pub per_image: Vec<NvsViewMetrics>,
}

/// The two kinds of scene the protocol scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Llff,
    Dtu,
}

/// (dataset index, GT path) of the train and test views, as `nvs_eval.py`'s `get_split`.
type Split = (Vec<(usize, PathBuf)>, Vec<(usize, PathBuf)>);

fn get_split(scene: &Path, kind: Kind, n_train: usize) -> Result<Split, EvalError> {
    if kind == Kind::Llff {
        let files = llff_image_files(scene)?;
        let (tr, te) = llff_split(files.len(), n_train);
        let pick = |ix: Vec<usize>| ix.into_iter().map(|i| (i, files[i].clone())).collect();
        return Ok((pick(tr), pick(te)));
    }
    let (by_id, _) = dtu_image_files(scene)?;
    let train_ids = &DTU_TRAIN[..n_train.min(DTU_TRAIN.len())];
    let missing: Vec<String> = train_ids
        .iter()
        .chain(&DTU_TEST)
        .filter(|i| !by_id.contains_key(i))
        .map(ToString::to_string)
        .collect();
    if !missing.is_empty() {
        return Err(EvalError::Scene {
            dir: scene.join("image"),
            detail: format!("DTU views missing: {}", missing.join(", ")),
        });
    }
    let pick = |ids: &[usize]| ids.iter().map(|&i| (i, by_id[&i].clone())).collect();
    Ok((pick(train_ids), pick(&DTU_TEST)))
}

/// Python's `os.path.splitext(name)[0]`: up to the last dot, unless only dots precede it.
fn py_stem(name: &str) -> &str {
    let lead = name.len() - name.trim_start_matches('.').len();
    match name[lead..].rfind('.') {
        Some(i) => &name[..lead + i],
        None => name,
    }
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The extensions a render may have (compared in lower case).
const RENDER_EXTS: [&str; 4] = [".png", ".jpg", ".jpeg", ".npy"];

/// The render of each test view and how they were matched, as `nvs_eval.py`'s
/// `find_renders`.
fn find_renders(
    dir: &Path,
    test: &[(usize, PathBuf)],
    mode: IndexMode,
) -> Result<(BTreeMap<usize, PathBuf>, &'static str), EvalError> {
    let err = |detail: String| EvalError::Renders {
        dir: dir.to_path_buf(),
        detail,
    };
    let read = std::fs::read_dir(dir).map_err(|e| err(format!("cannot list the folder: {e}")))?;
    let mut files: Vec<String> = read
        .filter_map(Result::ok)
        .filter(|e| e.path().is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| {
            let l = f.to_lowercase();
            RENDER_EXTS.iter().any(|x| l.ends_with(x))
        })
        .collect();
    files.sort();
    // stem -> path, the first file of a stem in name order winning; insertion order kept.
    let mut stems: Vec<(String, PathBuf)> = Vec::new();
    for f in &files {
        let s = py_stem(f);
        if !stems.iter().any(|(t, _)| t == s) {
            stems.push((s.to_string(), dir.join(f)));
        }
    }
    let by_stem: BTreeMap<&str, &PathBuf> = stems.iter().map(|(s, p)| (s.as_str(), p)).collect();
    let by_name: Vec<Option<&PathBuf>> = test
        .iter()
        .map(|(_, p)| by_stem.get(py_stem(&file_name(p))).copied())
        .collect();
    if matches!(mode, IndexMode::Auto | IndexMode::Name) && by_name.iter().all(Option::is_some) {
        let m = test
            .iter()
            .zip(&by_name)
            .filter_map(|((i, _), p)| Some((*i, (*p)?.clone())))
            .collect();
        return Ok((m, "name"));
    }
    if mode == IndexMode::Name {
        let missing: Vec<String> = test
            .iter()
            .zip(&by_name)
            .filter(|(_, p)| p.is_none())
            .map(|((_, p), _)| file_name(p))
            .collect();
        return Err(err(format!("renders missing for: {}", missing.join(", "))));
    }
    // Trailing integer -> path, the first stem of an integer winning. Integers too long
    // for u128 match no view but still count as present.
    let mut ints: BTreeMap<u128, PathBuf> = BTreeMap::new();
    for (s, p) in &stems {
        let digits = s.len() - s.trim_end_matches(|c: char| c.is_ascii_digit()).len();
        if digits > 0 {
            let v = s[s.len() - digits..].parse::<u128>().unwrap_or(u128::MAX);
            ints.entry(v).or_insert_with(|| p.clone());
        }
    }
    let ds: Vec<u128> = test.iter().map(|(i, _)| *i as u128).collect();
    let positions: Vec<u128> = (0..ds.len() as u128).collect();
    let mut modes = Vec::new();
    if matches!(mode, IndexMode::Auto | IndexMode::Dataset)
        && ds.iter().all(|i| ints.contains_key(i))
    {
        modes.push(IndexMode::Dataset);
    }
    if matches!(mode, IndexMode::Auto | IndexMode::Test)
        && positions.iter().all(|i| ints.contains_key(i))
    {
        modes.push(IndexMode::Test);
    }
    if mode == IndexMode::Auto && modes.len() == 2 {
        let have: BTreeSet<u128> = ints.keys().copied().collect();
        let ds_set: BTreeSet<u128> = ds.iter().copied().collect();
        let pos_set: BTreeSet<u128> = positions.iter().copied().collect();
        modes.retain(|m| {
            have == if *m == IndexMode::Dataset {
                ds_set.clone()
            } else {
                pos_set.clone()
            }
        });
        if modes.len() != 1 {
            return Err(err(
                "renders named by integers fit both --index dataset and --index test; \
                 pass the index mode"
                    .into(),
            ));
        }
    }
    let shown: Vec<String> = ds.iter().map(ToString::to_string).collect();
    match modes.first() {
        Some(IndexMode::Dataset) => Ok((
            test.iter()
                .map(|(i, _)| (*i, ints[&(*i as u128)].clone()))
                .collect(),
            "dataset index",
        )),
        Some(_) => Ok((
            test.iter()
                .enumerate()
                .map(|(k, (i, _))| (*i, ints[&(k as u128)].clone()))
                .collect(),
            "test position",
        )),
        None => Err(err(format!(
            "renders match neither the GT names nor the dataset/test indices [{}]",
            shown.join(", ")
        ))),
    }
}

/// A render as `nvs_eval.py` loads it: PNG (8- or 16-bit) or JPEG as stored / max, or a
/// `.npy` float array of shape (H, W, C >= 3); the first three channels.
pub fn load_render(path: &Path) -> Result<Image3, EvalError> {
    let is_npy = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"));
    if !is_npy {
        return Ok(radiance::load_rgb_exact(path)?.into());
    }
    let a = radiance::read_npy_f64(path)?;
    let [h, w, c] = a.shape[..] else {
        return Err(EvalError::Render {
            path: path.to_path_buf(),
            detail: format!(
                "array of shape {:?}, expected (H, W, 3) or (H, W, 4)",
                a.shape
            ),
        });
    };
    let (Ok(width), Ok(height)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(EvalError::Render {
            path: path.to_path_buf(),
            detail: format!("array of shape {:?} is too large", a.shape),
        });
    };
    if c < 3 {
        return Err(EvalError::Render {
            path: path.to_path_buf(),
            detail: format!("array of shape {:?} has fewer than 3 channels", a.shape),
        });
    }
    let data = a.data.chunks_exact(c).map(|p| [p[0], p[1], p[2]]).collect();
    Image3::new(width, height, data)
}

/// A mask with a value per pixel and channel.
type ChannelMask = Vec<[f64; 3]>;

/// GT (and DTU mask, per channel) of one test view, as `nvs_eval.py` loads them: LLFF the
/// image as it is; DTU image and mask reduced by 4 with the exact linear reduction.
fn load_gt(
    scene: &Path,
    kind: Kind,
    id: usize,
    path: &Path,
) -> Result<(Image3, Option<ChannelMask>), EvalError> {
    let img = radiance::load_rgb_exact(path)?;
    if kind == Kind::Llff {
        return Ok((img.into(), None));
    }
    let mask_path = dtu_mask_path(scene, id).ok_or_else(|| EvalError::Scene {
        dir: scene.join("mask"),
        detail: format!("no mask for view {id} ({id:03}.png or {id:06}.png)"),
    })?;
    let mask = radiance::load_mask_exact(&mask_path)?;
    if (mask.width, mask.height) != (img.width, img.height) {
        return Err(EvalError::Scene {
            dir: mask_path,
            detail: format!(
                "mask is {}x{}, its image {} is {}x{}",
                mask.width,
                mask.height,
                file_name(path),
                img.width,
                img.height
            ),
        });
    }
    Ok((
        img.reduced(DTU_DOWNSAMPLE).into(),
        Some(mask.reduced(DTU_DOWNSAMPLE).data),
    ))
}

fn metrics_of(
    scene: &Path,
    kind: Kind,
    id: usize,
    gt_path: &Path,
    render_path: &Path,
) -> Result<NvsViewMetrics, EvalError> {
    let (gt, mask) = load_gt(scene, kind, id, gt_path)?;
    let pr = load_render(render_path)?;
    if (pr.width, pr.height) != (gt.width, gt.height) {
        return Err(EvalError::RenderSize {
            path: render_path.to_path_buf(),
            detail: format!(
                "render is {}x{}, its ground truth {} is {}x{}",
                pr.width,
                pr.height,
                file_name(gt_path),
                gt.width,
                gt.height
            ),
        });
    }
    let pr = pr.clipped();
    let ((psnr_v, ssim_v), sk7) = rayon::join(
        || rayon::join(|| psnr(&pr, &gt), || ssim_gauss(&pr, &gt)),
        || ssim_uniform7(&pr, &gt),
    );
    let mut row = NvsViewMetrics {
        index: id,
        gt: file_name(gt_path),
        render: file_name(render_path),
        psnr: psnr_v,
        ssim: ssim_v,
        ssim_skimage7: sk7,
        psnr_masked: None,
        ssim_masked: None,
        ssim_skimage7_masked: None,
        mask_frac: None,
    };
    if let Some(mask) = mask {
        let gf = composite_white_channels(&gt, &mask);
        let pf = composite_white_channels(&pr, &mask);
        let (sm, sk7m) = rayon::join(|| ssim_gauss(&pf, &gf), || ssim_uniform7(&pf, &gf));
        row.psnr_masked = Some(psnr_masked_channels(&pr, &gt, &mask));
        row.ssim_masked = Some(sm);
        row.ssim_skimage7_masked = Some(sk7m);
        row.mask_frac =
            Some(mask.iter().filter(|m| m[0] == 1.0).count() as f64 / mask.len().max(1) as f64);
    }
    Ok(row)
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// The scene folder's name, as Python's `basename(normpath(scene))`.
fn scene_name(scene: &Path) -> String {
    scene
        .components()
        .next_back()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .filter(|s| s != "." && s != "..")
        .or_else(|| {
            std::fs::canonicalize(scene)
                .ok()
                .and_then(|p| p.file_name().map(|s| s.to_string_lossy().into_owned()))
        })
        .unwrap_or_default()
}

/// Scores the renders in `renders` against the test views of `scene`, exactly as
/// `nvs_eval.py`'s `evaluate()`: LLFF (`poses_bounds.npy`) or DTU in the NeuS/IDR layout
/// (`image/`, `mask/`; GT and mask reduced by 4 as RegNeRF does); renders matched by GT
/// stem or trailing integer ([`IndexMode`]), clipped to `[0, 1]`, of the GT's size.
pub fn evaluate_renders(
    scene: &Path,
    renders: &Path,
    n_train: usize,
    index: IndexMode,
) -> Result<NvsReport, EvalError> {
    let kind = if scene.join("poses_bounds.npy").is_file() {
        Kind::Llff
    } else if scene.join("image").is_dir() {
        Kind::Dtu
    } else if !scene.is_dir() {
        return Err(nef_data::DataError::MissingFolder {
            path: scene.to_path_buf(),
        }
        .into());
    } else {
        return Err(nef_data::DataError::UnknownRadianceLayout {
            dir: scene.to_path_buf(),
        }
        .into());
    };
    let (train, test) = get_split(scene, kind, n_train)?;
    let (matched, how) = find_renders(renders, &test, index)?;
    let rows: Vec<NvsViewMetrics> = test
        .par_iter()
        .map(|(i, gp)| metrics_of(scene, kind, *i, gp, &matched[i]))
        .collect::<Result<_, _>>()?;
    let avg = |f: fn(&NvsViewMetrics) -> f64| mean(rows.iter().map(f));
    let avg_opt = |f: fn(&NvsViewMetrics) -> Option<f64>| {
        (kind == Kind::Dtu).then(|| mean(rows.iter().map(|r| f(r).unwrap_or(f64::NAN))))
    };
    let mean = NvsMeans {
        psnr: avg(|r| r.psnr),
        ssim: avg(|r| r.ssim),
        ssim_skimage7: avg(|r| r.ssim_skimage7),
        psnr_masked: avg_opt(|r| r.psnr_masked),
        ssim_masked: avg_opt(|r| r.ssim_masked),
        ssim_skimage7_masked: avg_opt(|r| r.ssim_skimage7_masked),
    };
    Ok(NvsReport {
        version: NVS_REPORT_VERSION,
        scene: scene_name(scene),
        kind: match kind {
            Kind::Llff => "llff",
            Kind::Dtu => "dtu",
        }
        .into(),
        n_train,
        train: train.iter().map(|(_, p)| file_name(p)).collect(),
        test: test.iter().map(|(_, p)| file_name(p)).collect(),
        renders_matched_by: how.into(),
        dtu_resize: (kind == Kind::Dtu).then(|| "linear".into()),
        mean,
        per_image: rows,
    })
}

/// `f64` in JSON with its non-finite values: `"inf"`, `"-inf"`, and `null` for NaN; reads
/// those, numbers, and `"nan"` / `"Infinity"`.
mod json_f64 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else if v.is_nan() {
            s.serialize_none()
        } else if *v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Num(f64),
        Text(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        match Option::<Repr>::deserialize(d)? {
            None => Ok(f64::NAN),
            Some(Repr::Num(v)) => Ok(v),
            Some(Repr::Text(t)) => match t.to_ascii_lowercase().as_str() {
                "inf" | "infinity" | "+inf" => Ok(f64::INFINITY),
                "-inf" | "-infinity" => Ok(f64::NEG_INFINITY),
                "nan" => Ok(f64::NAN),
                _ => Err(serde::de::Error::custom(format!(
                    "expected a number, \"inf\", \"-inf\" or null, got {t:?}"
                ))),
            },
        }
    }
}

/// [`json_f64`] for optional values that are left out when `None` (a present `null` is NaN).
mod json_f64_opt {
    use serde::{Deserializer, Serializer};

    // serde's `with` hands over `&Option<f64>`.
    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => super::json_f64::serialize(v, s),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        super::json_f64::deserialize(d).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The test images of `/tmp/tiny_ref.py` (python3 with nvs_eval.py's functions).
    fn img(w: u32, h: u32, seed: u32) -> Image3 {
        let data = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| {
                std::array::from_fn(|c| {
                    let c = c as u32;
                    if seed == 0 {
                        f64::from((x * 7 + y * 13 + c * 29) % 31) / 30.0
                    } else {
                        f64::from((x * 5 + y * 11 + c * 17 + 3) % 23) / 22.0 * 0.8 + 0.1
                    }
                })
            })
            .collect();
        Image3::new(w, h, data).unwrap()
    }

    /// `0.8 a + 0.1 + 0.05 sin(0.7 x + 0.3 y + c)`: close to `a`.
    fn near_copy(a: &Image3) -> Image3 {
        let w = a.width as usize;
        let data = a
            .data
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let (x, y) = ((k % w) as f64, (k / w) as f64);
                std::array::from_fn(|c| {
                    0.8 * p[c] + 0.1 + 0.05 * (0.7 * x + 0.3 * y + c as f64).sin()
                })
            })
            .collect();
        Image3::new(a.width, a.height, data).unwrap()
    }

    /// 1 where (x + y) % 3 != 0, else 0 or 0.5.
    fn mask(w: u32, h: u32) -> Vec<f64> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| {
                if (x + y) % 3 != 0 {
                    1.0
                } else if (x * y) % 2 == 0 {
                    0.0
                } else {
                    0.5
                }
            })
            .collect()
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn metrics_match_nvs_eval_on_tiny_images() {
        // (w, h, psnr, ssim, ssim_skimage7, psnr_masked, ssim_masked, ssim_skimage7_masked)
        let cases = [
            (
                12,
                12,
                8.363665834617308,
                -0.012866050880711272,
                0.014025739523922129,
                8.169235162283767,
                0.5189612166272698,
                0.4730498137100258,
            ),
            (
                16,
                13,
                8.29983839212904,
                -0.01670648622770332,
                -0.0011826719975150297,
                8.196712353495254,
                0.46584878955040104,
                0.46531397171734845,
            ),
        ];
        for (w, h, p, s, s7, pm, sm, s7m) in cases {
            let (a, b) = (img(w, h, 0), img(w, h, 1));
            close(psnr(&a, &b), p);
            close(ssim_gauss(&a, &b), s);
            close(ssim_uniform7(&a, &b), s7);
            let m = mask(w, h);
            close(psnr_masked(&a, &b, &m), pm);
            let (af, bf) = (composite_white(&a, &m), composite_white(&b, &m));
            close(ssim_gauss(&af, &bf), sm);
            close(ssim_uniform7(&af, &bf), s7m);
        }
        for (w, h, p, s, s7) in [
            (
                12,
                12,
                23.32624886202526,
                0.9700681813592523,
                0.9688146648904556,
            ),
            (
                16,
                13,
                23.303493465659248,
                0.9703740053133062,
                0.9688339872561453,
            ),
        ] {
            let a = img(w, h, 0);
            let b = near_copy(&a);
            close(psnr(&a, &b), p);
            close(ssim_gauss(&a, &b), s);
            close(ssim_uniform7(&a, &b), s7);
        }
    }

    #[test]
    fn identical_images_and_degenerate_inputs() {
        let a = img(16, 13, 0);
        assert_eq!(psnr(&a, &a), f64::INFINITY);
        close(ssim_gauss(&a, &a), 1.0);
        close(ssim_uniform7(&a, &a), 1.0);
        assert_eq!(psnr_masked(&a, &a, &mask(16, 13)), f64::INFINITY);
        // Different sizes, too small for the window, an empty mask: NaN, not a panic.
        let b = img(12, 12, 0);
        assert!(psnr(&a, &b).is_nan() && ssim_gauss(&a, &b).is_nan());
        let tiny = img(8, 8, 0);
        assert!(ssim_gauss(&tiny, &tiny).is_nan());
        close(ssim_uniform7(&tiny, &tiny), 1.0);
        assert!(psnr_masked(&a, &a, &vec![0.0; 16 * 13]).is_nan());
        assert!(psnr_masked(&a, &a, &[1.0]).is_nan());
        assert!(Image3::new(2, 2, vec![[0.0; 3]; 3]).is_err());
        let white = composite_white(&a, &vec![0.0; 16 * 13]);
        assert!(white.data.iter().all(|p| *p == [1.0; 3]));
    }

    #[test]
    fn ssim_of_a_full_size_image_takes_milliseconds() {
        let (a, b) = (img(504, 378, 0), img(504, 378, 1));
        let t = std::time::Instant::now();
        let _ = (ssim_gauss(&a, &b), ssim_uniform7(&a, &b));
        let dt = t.elapsed();
        assert!(dt.as_secs_f64() < 1.0, "{dt:?}");
    }

    fn test_views(ids: &[usize], names: &[&str]) -> Vec<(usize, PathBuf)> {
        ids.iter()
            .zip(names)
            .map(|(i, n)| (*i, PathBuf::from(format!("/scene/{n}"))))
            .collect()
    }

    fn touch(dir: &Path, names: &[&str]) {
        for n in names {
            std::fs::write(dir.join(n), b"").unwrap();
        }
    }

    #[test]
    fn renders_are_matched_as_find_renders() {
        let test = test_views(
            &[0, 8, 16],
            &["image000.png", "image008.png", "image016.png"],
        );
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        // By GT stem, any extension; the first file of a stem in name order wins.
        touch(
            d,
            &[
                "image000.npy",
                "image000.png",
                "image008.JPG",
                "image016.png",
                "x.txt",
            ],
        );
        let (m, how) = find_renders(d, &test, IndexMode::Auto).unwrap();
        assert_eq!(how, "name");
        assert_eq!(m[&0], d.join("image000.npy"));
        assert_eq!(m[&8], d.join("image008.JPG"));
        // The trailing integers fit the dataset indices ...
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(d, &["r_0.png", "r_16.png", "r_8.png"]);
        let (m, how) = find_renders(d, &test, IndexMode::Auto).unwrap();
        assert_eq!(how, "dataset index");
        assert_eq!(m[&16], d.join("r_16.png"));
        assert!(matches!(
            find_renders(d, &test, IndexMode::Test),
            Err(EvalError::Renders { .. })
        ));
        let e = find_renders(d, &test, IndexMode::Name).unwrap_err();
        assert!(
            e.to_string().contains("renders missing for: image000.png"),
            "{e}"
        );
        // ... or the test positions (RegNeRF's color_NNN.png).
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(d, &["color_000.png", "color_001.png", "color_002.png"]);
        let (m, how) = find_renders(d, &test, IndexMode::Auto).unwrap();
        assert_eq!(how, "test position");
        assert_eq!(m[&8], d.join("color_001.png"));
        // Both fit: only the exact set decides; otherwise the mode must be given.
        let test2 = test_views(&[0, 1], &["a.png", "b.png"]);
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(d, &["0.png", "1.png"]);
        assert_eq!(
            find_renders(d, &test2, IndexMode::Dataset).unwrap().1,
            "dataset index"
        );
        let e = find_renders(d, &test2, IndexMode::Auto).unwrap_err();
        assert!(e.to_string().contains("fit both"), "{e}");
        touch(d, &["2.png"]);
        assert!(find_renders(d, &test2, IndexMode::Auto).is_err());
        let test3 = test_views(&[0, 2], &["a.png", "b.png"]);
        // Integers {0, 1, 2}: dataset {0, 2} and test {0, 1} both fit, neither exactly.
        assert!(find_renders(d, &test3, IndexMode::Auto).is_err());
        std::fs::remove_file(d.join("1.png")).unwrap();
        assert_eq!(
            find_renders(d, &test3, IndexMode::Auto).unwrap().1,
            "dataset index"
        );
        let e = find_renders(&d.join("none"), &test3, IndexMode::Auto).unwrap_err();
        assert!(e.to_string().contains("none"), "{e}");
    }

    #[test]
    fn python_stems() {
        assert_eq!(py_stem("a.png"), "a");
        assert_eq!(py_stem("a.b.png"), "a.b");
        assert_eq!(py_stem(".png"), ".png");
        assert_eq!(py_stem("..png"), "..png");
        assert_eq!(py_stem("a"), "a");
        assert_eq!(scene_name(Path::new("/data/real/fern/")), "fern");
    }

    /// A 3x3 box blur (edges clamped) plus a brightness offset, as 8-bit values.
    fn perturb(img: &Image3, offset: f64) -> image::RgbImage {
        let (w, h) = (img.width as i64, img.height as i64);
        image::RgbImage::from_fn(img.width, img.height, |x, y| {
            let mut s = [0.0; 3];
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    let xx = (i64::from(x) + dx).clamp(0, w - 1);
                    let yy = (i64::from(y) + dy).clamp(0, h - 1);
                    let p = img.data[(yy * w + xx) as usize];
                    for c in 0..3 {
                        s[c] += p[c] / 9.0;
                    }
                }
            }
            image::Rgb(s.map(|v| ((v + offset).clamp(0.0, 1.0) * 255.0).round() as u8))
        })
    }

    /// fern (real LLFF data), when `NEF_DATA` points at the data: blurred, brightened GT
    /// test views as renders.
    #[test]
    fn real_fern_blurred_renders_score_plausibly() {
        let Some(root) = std::env::var_os("NEF_DATA") else {
            eprintln!("NEF_DATA is not set: skipping the fern novel-view test");
            return;
        };
        let scene = Path::new(&root).join("real/fern");
        let out = tempfile::tempdir().unwrap();
        for n in ["image000", "image008", "image016"] {
            let gt: Image3 = radiance::load_rgb_exact(scene.join(format!("images_8/{n}.png")))
                .unwrap()
                .into();
            perturb(&gt, 0.02)
                .save(out.path().join(format!("{n}.png")))
                .unwrap();
        }
        let r = evaluate_renders(&scene, out.path(), 3, IndexMode::Auto).unwrap();
        assert_eq!((r.kind.as_str(), r.scene.as_str()), ("llff", "fern"));
        assert_eq!(r.train, ["image001.png", "image010.png", "image019.png"]);
        assert_eq!(r.test, ["image000.png", "image008.png", "image016.png"]);
        assert_eq!(r.renders_matched_by, "name");
        assert_eq!(r.per_image.len(), 3);
        for row in &r.per_image {
            assert!((15.0..40.0).contains(&row.psnr), "{row:?}");
            assert!((0.3..1.0).contains(&row.ssim), "{row:?}");
            assert!((0.3..1.0).contains(&row.ssim_skimage7), "{row:?}");
            assert!(row.psnr_masked.is_none() && row.mask_frac.is_none());
        }
        assert!(r.mean.psnr.is_finite() && r.mean.psnr_masked.is_none());
        // The GT itself scores inf / 1.
        let same = tempfile::tempdir().unwrap();
        for (k, n) in r.test.iter().enumerate() {
            std::fs::copy(
                scene.join("images_8").join(n),
                same.path().join(format!("color_{k:03}.png")),
            )
            .unwrap();
        }
        let r = evaluate_renders(&scene, same.path(), 3, IndexMode::Auto).unwrap();
        assert_eq!(r.renders_matched_by, "test position");
        assert_eq!(r.mean.psnr, f64::INFINITY);
        close(r.mean.ssim, 1.0);
        close(r.mean.ssim_skimage7, 1.0);
    }

    /// A DTU scene in the NeuS/IDR layout (images and masks only, which is all the metrics
    /// read): 49 views of `size x size`, masks with the object in a disc.
    fn write_dtu(dir: &Path, size: u32) {
        std::fs::create_dir_all(dir.join("image")).unwrap();
        std::fs::create_dir_all(dir.join("mask")).unwrap();
        for id in 0..49u32 {
            image::RgbImage::from_fn(size, size, |x, y| {
                image::Rgb([
                    ((x * 5 + y * 3 + id) % 256) as u8,
                    ((x * y + 7 * id) % 256) as u8,
                    ((x + 2 * y) * 4 % 256) as u8,
                ])
            })
            .save(dir.join(format!("image/{id:06}.png")))
            .unwrap();
            let c = f64::from(size) / 2.0;
            image::RgbImage::from_fn(size, size, |x, y| {
                let r = (f64::from(x) - c).hypot(f64::from(y) - c);
                image::Rgb([if r < 0.35 * f64::from(size) { 255 } else { 0 }; 3])
            })
            .save(dir.join(format!("mask/{id:03}.png")))
            .unwrap();
        }
    }

    #[test]
    fn dtu_renders_score_with_masks() {
        let dir = tempfile::tempdir().unwrap();
        let scene = dir.path().join("scan_tiny");
        write_dtu(&scene, 64);
        let renders = dir.path().join("renders");
        std::fs::create_dir_all(&renders).unwrap();
        for &id in &DTU_TEST {
            let gt: Image3 = radiance::load_rgb_exact(scene.join(format!("image/{id:06}.png")))
                .unwrap()
                .reduced(4)
                .into();
            perturb(&gt, -0.03)
                .save(renders.join(format!("{id:06}.png")))
                .unwrap();
        }
        let r = evaluate_renders(&scene, &renders, 3, IndexMode::Auto).unwrap();
        assert_eq!((r.kind.as_str(), r.scene.as_str()), ("dtu", "scan_tiny"));
        assert_eq!(r.train, ["000025.png", "000022.png", "000028.png"]);
        assert_eq!(r.test.len(), 25);
        assert_eq!(r.dtu_resize.as_deref(), Some("linear"));
        for row in &r.per_image {
            let frac = row.mask_frac.unwrap();
            assert!((0.2..0.5).contains(&frac), "{row:?}");
            assert!(row.psnr_masked.unwrap().is_finite() && row.psnr.is_finite());
            assert!(row.ssim_masked.unwrap() > row.ssim - 1.0);
        }
        assert!(r.mean.ssim_skimage7_masked.is_some());
        // A render of the wrong size is an error naming it.
        image::RgbImage::new(10, 10)
            .save(renders.join("000001.png"))
            .unwrap();
        let e = evaluate_renders(&scene, &renders, 3, IndexMode::Auto).unwrap_err();
        assert!(matches!(e, EvalError::RenderSize { .. }), "{e:?}");
        assert!(
            e.to_string().contains("000001.png") && e.to_string().contains("10x10"),
            "{e}"
        );
        // A missing mask, and a missing test view, name the folder.
        std::fs::remove_file(scene.join("mask/002.png")).unwrap();
        std::fs::remove_file(renders.join("000001.png")).unwrap();
        let npy = nef_data::radiance::NpyArray::new(vec![16, 16, 3], vec![0.5; 16 * 16 * 3]);
        nef_data::radiance::write_npy_f64(renders.join("000001.npy"), &npy.unwrap()).unwrap();
        let e = evaluate_renders(&scene, &renders, 3, IndexMode::Auto).unwrap_err();
        assert!(e.to_string().contains("no mask for view 2"), "{e}");
        std::fs::remove_file(scene.join("image/000047.png")).unwrap();
        let e = evaluate_renders(&scene, &renders, 3, IndexMode::Auto).unwrap_err();
        assert!(e.to_string().contains("DTU views missing: 47"), "{e}");
    }

    #[test]
    fn report_json_round_trips_with_infinities() {
        let row = NvsViewMetrics {
            index: 0,
            gt: "image000.png".into(),
            render: "image000.png".into(),
            psnr: f64::INFINITY,
            ssim: 1.0,
            ssim_skimage7: 1.0,
            psnr_masked: Some(f64::NAN),
            ssim_masked: None,
            ssim_skimage7_masked: None,
            mask_frac: None,
        };
        let text = serde_json::to_string(&row).unwrap();
        assert!(text.contains(r#""psnr":"inf""#) && text.contains(r#""psnr_masked":null"#));
        assert!(!text.contains("ssim_masked"));
        let back: NvsViewMetrics = serde_json::from_str(&text).unwrap();
        assert_eq!(back.psnr, f64::INFINITY);
        assert!(back.psnr_masked.unwrap().is_nan());
        assert_eq!(back.ssim_masked, None);
        let e = serde_json::from_str::<NvsViewMetrics>(&text.replace("\"inf\"", "\"x\""));
        assert!(e.is_err());
    }
}
