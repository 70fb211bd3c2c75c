//! The resumable training state: everything [`crate::train`] keeps between steps, written
//! every few seconds so that a killed run continues where it stopped and ends with the same
//! field (bit for bit, for a step budget).
//!
//! File layout: the bytes `NEFSTATE`, a little-endian `u64` header length, the JSON header
//! ([`StateHeader`]), then the arrays it lists, each run-length coded as little-endian `u32`
//! words: a word with the top bit set is a run (the low 31 bits count it) followed by the
//! repeated value's bits; otherwise it counts the literal values that follow. Untouched
//! Adam moments are long runs of zeros, so the state of a 256^3 voxel field is mostly its
//! parameters.

use std::io::Read;
use std::path::Path;

use nef_field::FieldSpec;
use serde::{Deserialize, Serialize};

use crate::RenderError;
use crate::config::LossRecord;

const MAGIC: &[u8; 8] = b"NEFSTATE";
/// The version of the state file this build writes and reads.
pub const STATE_VERSION: u32 = 1;
/// Runs shorter than this are written as literals.
const MIN_RUN: usize = 8;
const RUN_BIT: u32 = 1 << 31;

/// The header of a training state file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateHeader {
    /// [`STATE_VERSION`].
    pub version: u32,
    /// A hash of the settings and scene that a resumed run must share.
    pub fingerprint: String,
    /// Steps taken.
    pub step: u64,
    /// Rays trained on.
    pub total_rays: u64,
    /// Field samples evaluated (forward and backward).
    #[serde(default)]
    pub total_samples: u64,
    /// Upsampling points passed.
    pub next_upsample: usize,
    /// Work chunks per step (kept, so a resumed run splits batches the same way).
    pub chunks: usize,
    /// The density scale.
    pub beta: f32,
    /// `beta`'s Adam moments and step count.
    pub beta_adam: (f32, f32, u32),
    /// The field's Adam step count.
    pub adam_steps: u32,
    /// Training seconds so far.
    pub seconds: f64,
    /// The field (kind and settings at its current resolution).
    pub spec: FieldSpec,
    /// The loss curve so far.
    pub curve: Vec<LossRecord>,
    /// Length of each array that follows, in order: parameters, Adam's first and second
    /// moments, occupancy bits (as pairs of `u32`), when present.
    pub arrays: Vec<usize>,
}

/// A training state: its header and arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainState {
    /// Everything but the arrays.
    pub header: StateHeader,
    /// The field's parameters.
    pub params: Vec<f32>,
    /// Adam's first moments.
    pub adam_m: Vec<f32>,
    /// Adam's second moments.
    pub adam_v: Vec<f32>,
    /// The occupancy grid's cells as bits, when training samples with one.
    pub occupancy: Option<Vec<u64>>,
}

/// Writes a training state atomically, coding the arrays straight from the slices (no copy
/// of the parameters is made).
pub(crate) fn save_state(
    path: &Path,
    header: &StateHeader,
    params: &[f32],
    adam_m: &[f32],
    adam_v: &[f32],
    occupancy: Option<&[u64]>,
) -> Result<(), RenderError> {
    let mut header = header.clone();
    header.arrays = vec![params.len(), adam_m.len(), adam_v.len()];
    if let Some(o) = occupancy {
        header.arrays.push(2 * o.len());
    }
    let json = serde_json::to_vec(&header).map_err(|e| RenderError::Write {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    let occ: Vec<u32> = occupancy
        .unwrap_or_default()
        .iter()
        .flat_map(|w| [*w as u32, (w >> 32) as u32])
        .collect();
    nef_io::write_atomic(path, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&(json.len() as u64).to_le_bytes())?;
        w.write_all(&json)?;
        for a in [params, adam_m, adam_v] {
            encode_f32s(a, w)?;
        }
        if occupancy.is_some() {
            let mut buf = Vec::new();
            encode_words(&occ, &mut buf);
            w.write_all(&buf)?;
        }
        Ok(())
    })?;
    Ok(())
}

impl TrainState {
    /// Reads a state file, checking its structure.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, RenderError> {
        let path = path.as_ref();
        let bad = |detail: String| RenderError::BadState {
            path: path.to_path_buf(),
            detail,
        };
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|e| bad(format!("cannot read it: {e}")))?;
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(bad("not a nef training state (wrong magic bytes)".into()));
        }
        let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap_or_default()) as usize;
        let body_start = 16usize
            .checked_add(len)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| bad(format!("header length {len} runs past the file's end")))?;
        let header: StateHeader = serde_json::from_slice(&bytes[16..body_start])
            .map_err(|e| bad(format!("header: {e}")))?;
        if header.version != STATE_VERSION {
            return Err(bad(format!(
                "version {} (this build reads {STATE_VERSION})",
                header.version
            )));
        }
        if !(header.arrays.len() == 3 || header.arrays.len() == 4) {
            return Err(bad(format!(
                "{} arrays listed, 3 or 4 expected",
                header.arrays.len()
            )));
        }
        let mut words = bytes[body_start..]
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        if (bytes.len() - body_start) % 4 != 0 {
            return Err(bad("the body is not a whole number of words".into()));
        }
        // Each array is at most as long as the file could code (a run word codes 2^31).
        let budget = (bytes.len() as u64 / 8 + 1) * u64::from(RUN_BIT);
        let mut arrays = Vec::with_capacity(4);
        for (k, &n) in header.arrays.iter().enumerate() {
            if n as u64 > budget {
                return Err(bad(format!("array {k} claims {n} values")));
            }
            let a = decode_runs(&mut words, n).map_err(|e| bad(format!("array {k}: {e}")))?;
            arrays.push(a);
        }
        if words.next().is_some() {
            return Err(bad("data after the last array".into()));
        }
        let mut it = arrays.into_iter();
        let mut f32s = |name: &str| -> Result<Vec<f32>, RenderError> {
            let a = it.next().unwrap_or_default();
            let v: Vec<f32> = a.into_iter().map(f32::from_bits).collect();
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("{name} value {i} is not finite")));
            }
            Ok(v)
        };
        let params = f32s("parameter")?;
        let adam_m = f32s("Adam moment")?;
        let adam_v = f32s("Adam moment")?;
        if adam_m.len() != params.len() || adam_v.len() != params.len() {
            return Err(bad("the Adam moments do not match the parameters".into()));
        }
        let occupancy = it.next().map(|w| {
            w.chunks(2)
                .map(|p| u64::from(p[0]) | u64::from(*p.get(1).unwrap_or(&0)) << 32)
                .collect()
        });
        Ok(Self {
            header,
            params,
            adam_m,
            adam_v,
            occupancy,
        })
    }
}

/// Run-length codes the bits of `values` (see the module docs), a slab at a time so that
/// the copy of the bits stays small (runs simply restart at slab borders). Slabs are coded
/// in parallel, a few at a time, and written in order: the bytes do not depend on it.
fn encode_f32s(values: &[f32], w: &mut dyn std::io::Write) -> std::io::Result<()> {
    use rayon::prelude::*;
    const SLAB: usize = 1 << 20;
    for group in values.chunks(SLAB * 8) {
        let coded: Vec<Vec<u8>> = group
            .par_chunks(SLAB)
            .map(|slab| {
                let bits: Vec<u32> = slab.iter().map(|x| x.to_bits()).collect();
                let mut buf = Vec::new();
                encode_words(&bits, &mut buf);
                buf
            })
            .collect();
        for buf in &coded {
            w.write_all(buf)?;
        }
    }
    Ok(())
}

/// Run-length codes `values` onto `out`.
fn encode_words(values: &[u32], out: &mut Vec<u8>) {
    let max = (RUN_BIT - 1) as usize;
    let flush = |from: usize, to: usize, out: &mut Vec<u8>| {
        for chunk in values[from..to].chunks(max) {
            out.reserve(4 * (chunk.len() + 1));
            out.extend_from_slice(&(chunk.len() as u32).to_le_bytes());
            for v in chunk {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    };
    let (mut lit_start, mut i) = (0, 0);
    while i < values.len() {
        let v = values[i];
        let mut j = i + 1;
        // Long runs (empty space) a block at a time; the same runs as one at a time. A
        // literal (the next word differs) skips the block compare.
        while j + RUN_BLOCK <= values.len()
            && values[j] == v
            && j - i + RUN_BLOCK <= max
            && values[j..j + RUN_BLOCK] == [v; RUN_BLOCK]
        {
            j += RUN_BLOCK;
        }
        while j < values.len() && values[j] == v && j - i < max {
            j += 1;
        }
        if j - i >= MIN_RUN {
            flush(lit_start, i, out);
            out.extend_from_slice(&(RUN_BIT | (j - i) as u32).to_le_bytes());
            out.extend_from_slice(&v.to_le_bytes());
            lit_start = j;
        }
        i = j;
    }
    flush(lit_start, values.len(), out);
}

/// Words compared at once while scanning a run.
const RUN_BLOCK: usize = 16;

/// Decodes `n` values coded by [`encode_words`].
fn decode_runs(words: &mut impl Iterator<Item = u32>, n: usize) -> Result<Vec<u32>, String> {
    let mut out = Vec::with_capacity(n.min(1 << 24));
    while out.len() < n {
        let w = words.next().ok_or("truncated")?;
        let count = (w & !RUN_BIT) as usize;
        if count == 0 || out.len() + count > n {
            return Err(format!(
                "a block of {count} values where {} remain",
                n - out.len()
            ));
        }
        if w & RUN_BIT != 0 {
            let v = words.next().ok_or("truncated run")?;
            out.resize(out.len() + count, v);
        } else {
            for _ in 0..count {
                out.push(words.next().ok_or("truncated literals")?);
            }
        }
    }
    Ok(out)
}

/// FNV-1a of `bytes`, as hex: the fingerprint of a run's settings.
pub(crate) fn fingerprint(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The coder one value at a time, as it was first written: the block scan must give
    /// the same bytes.
    fn encode_reference(values: &[u32]) -> Vec<u8> {
        let mut out = Vec::new();
        let (mut lit_start, mut i) = (0, 0);
        let lit = |from: usize, to: usize, out: &mut Vec<u8>| {
            if to > from {
                out.extend_from_slice(&((to - from) as u32).to_le_bytes());
                values[from..to]
                    .iter()
                    .for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
            }
        };
        while i < values.len() {
            let mut j = i + 1;
            while j < values.len() && values[j] == values[i] {
                j += 1;
            }
            if j - i >= MIN_RUN {
                lit(lit_start, i, &mut out);
                out.extend_from_slice(&(RUN_BIT | (j - i) as u32).to_le_bytes());
                out.extend_from_slice(&values[i].to_le_bytes());
                lit_start = j;
            }
            i = j;
        }
        lit(lit_start, values.len(), &mut out);
        out
    }

    #[test]
    fn block_scan_codes_the_same_bytes() {
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut v = Vec::new();
        for _ in 0..400 {
            rng = rng.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let len = (rng >> 33) as usize % 70;
            let value = (rng >> 20) as u32 % 4;
            if rng >> 63 == 1 {
                v.extend(std::iter::repeat_n(value, len));
            } else {
                v.extend((0..len as u32).map(|k| value + k % 3));
            }
        }
        for n in [0, 1, 7, 8, 16, 17, 33, v.len()] {
            let mut bytes = Vec::new();
            encode_words(&v[..n], &mut bytes);
            assert_eq!(bytes, encode_reference(&v[..n]), "first {n} values");
        }
    }

    #[test]
    fn runs_round_trip() {
        let mut v: Vec<u32> = vec![0; 1000];
        v.extend(1..20);
        v.extend([7; 5]);
        v.extend([3; 30]);
        let mut bytes = Vec::new();
        encode_words(&v, &mut bytes);
        assert!(bytes.len() < 4 * v.len() / 4, "{} bytes", bytes.len());
        let mut words = bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        assert_eq!(decode_runs(&mut words, v.len()).unwrap(), v);
        assert!(words.next().is_none());
        // Too short a stream, or a block longer than what is left, is an error.
        let mut w = [RUN_BIT | 5].into_iter();
        assert!(decode_runs(&mut w, 5).is_err());
        let mut w = [RUN_BIT | 9, 0].into_iter();
        assert!(decode_runs(&mut w, 5).is_err());
    }
}
