//! numpy's `.npy` arrays and `.npz` archives: numeric arrays in C order, read as `f64`;
//! written as little-endian `f64` (`.npz` members stored, not compressed).

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::DataError;

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Largest member an `.npz` may inflate to (a guard against forged sizes).
const MAX_MEMBER_BYTES: u64 = 1 << 31;

/// A numeric array: its shape and its values in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// The dimensions, outermost first; empty for a scalar.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f64>,
}

impl NpyArray {
    /// Wraps values; fails when their count is not the product of `shape`.
    pub fn new(shape: Vec<usize>, data: Vec<f64>) -> Result<Self, DataError> {
        let n = element_count(&shape).ok_or_else(|| DataError::InvalidArgument {
            detail: format!("array shape {shape:?} overflows"),
        })?;
        if n != data.len() {
            return Err(DataError::InvalidArgument {
                detail: format!(
                    "{} values do not fill an array of shape {shape:?}",
                    data.len()
                ),
            });
        }
        Ok(Self { shape, data })
    }

    /// The array as an `R x C` matrix (row-major), when its shape is exactly `(R, C)`.
    pub fn matrix<const R: usize, const C: usize>(&self) -> Option<[[f64; C]; R]> {
        (self.shape == [R, C])
            .then(|| std::array::from_fn(|i| std::array::from_fn(|j| self.data[i * C + j])))
    }
}

fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
}

/// Reads a `.npy` file (format versions 1 to 3; little- or big-endian floats and integers,
/// converted to `f64`; Fortran order and other dtypes are refused).
pub fn read_npy_f64(path: impl AsRef<Path>) -> Result<NpyArray, DataError> {
    let path = path.as_ref();
    crate::require_file(path)?;
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_npy(&bytes).map_err(|detail| DataError::Npy {
        path: path.to_path_buf(),
        member: None,
        detail,
    })
}

/// Writes `array` as a version-1 `.npy` file of little-endian `f64`.
pub fn write_npy_f64(path: impl AsRef<Path>, array: &NpyArray) -> Result<(), DataError> {
    let path = path.as_ref();
    let bytes = npy_bytes(array)?;
    std::fs::write(path, bytes).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The `.npy` encoding of `array` (version 1, `'<f8'`, C order).
pub fn npy_bytes(array: &NpyArray) -> Result<Vec<u8>, DataError> {
    if element_count(&array.shape) != Some(array.data.len()) {
        return Err(DataError::InvalidArgument {
            detail: format!(
                "{} values do not fill an array of shape {:?}",
                array.data.len(),
                array.shape
            ),
        });
    }
    let shape = match array.shape.as_slice() {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        dims => format!(
            "({})",
            dims.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
    // numpy pads the header with spaces so that the data starts on a multiple of 64.
    let unpadded = MAGIC.len() + 4 + header.len() + 1;
    header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    header.push('\n');
    let header_len = u16::try_from(header.len()).map_err(|_| DataError::InvalidArgument {
        detail: format!(
            "array of {} dimensions has too long a header",
            array.shape.len()
        ),
    })?;
    let mut out = Vec::with_capacity(10 + header.len() + 8 * array.data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in &array.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(out)
}

/// Parses `.npy` bytes; the error is the detail, without the file.
pub fn parse_npy(bytes: &[u8]) -> Result<NpyArray, String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not a .npy array (no \\x93NUMPY magic)".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, start): (usize, usize) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        2 | 3 => return Err("truncated header".into()),
        _ => return Err(format!("unsupported .npy format version {major}.{minor}")),
    };
    let end = start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| {
            format!(
                "truncated header (says {header_len} bytes, the file has {})",
                bytes.len() - start
            )
        })?;
    // Versions 1 and 2 are latin-1, 3 is UTF-8; the keys and values we read are ASCII.
    let header: String = bytes[start..end].iter().map(|&b| char::from(b)).collect();
    let header = Header::parse(&header)?;
    let dtype = Dtype::parse(&header.descr)?;
    if header.fortran_order {
        return Err(
            "fortran_order is True (column-major); save a C-ordered array \
             (numpy.ascontiguousarray) instead"
                .into(),
        );
    }
    let count = element_count(&header.shape)
        .ok_or_else(|| format!("shape {:?} overflows", header.shape))?;
    let need = count
        .checked_mul(dtype.size)
        .ok_or_else(|| format!("shape {:?} overflows", header.shape))?;
    let body = &bytes[end..];
    if body.len() < need {
        return Err(format!(
            "truncated data: shape {:?} of '{}' needs {need} bytes, the file has {}",
            header.shape,
            header.descr,
            body.len()
        ));
    }
    if body.len() > need {
        return Err(format!(
            "{} bytes after the data of shape {:?} of '{}'",
            body.len() - need,
            header.shape,
            header.descr
        ));
    }
    let data = body
        .chunks_exact(dtype.size)
        .map(|c| dtype.read(c))
        .collect();
    Ok(NpyArray {
        shape: header.shape,
        data,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Float,
    Int,
    Uint,
}

#[derive(Debug, Clone, Copy)]
struct Dtype {
    kind: Kind,
    size: usize,
    big_endian: bool,
}

impl Dtype {
    fn parse(descr: &str) -> Result<Self, String> {
        let unsupported = || {
            format!(
                "dtype '{descr}' is not supported (float64 '<f8', float32 '<f4' and \
                 integer arrays are)"
            )
        };
        let mut chars = descr.chars();
        let order = chars.next().ok_or_else(unsupported)?;
        let kind = match chars.next() {
            Some('f') => Kind::Float,
            Some('i') => Kind::Int,
            Some('u') => Kind::Uint,
            _ => return Err(unsupported()),
        };
        let size: usize = chars.as_str().parse().map_err(|_| unsupported())?;
        let ok = match kind {
            Kind::Float => matches!(size, 4 | 8),
            Kind::Int | Kind::Uint => matches!(size, 1 | 2 | 4 | 8),
        };
        let big_endian = match order {
            '<' => false,
            '>' => true,
            '=' => cfg!(target_endian = "big"),
            '|' if size == 1 => false,
            _ => return Err(unsupported()),
        };
        if !ok {
            return Err(unsupported());
        }
        Ok(Self {
            kind,
            size,
            big_endian,
        })
    }

    /// One element from exactly `self.size` bytes.
    fn read(&self, c: &[u8]) -> f64 {
        let mut b = [0u8; 8];
        b[..self.size].copy_from_slice(c);
        if self.big_endian {
            b[..self.size].reverse();
        }
        match (self.kind, self.size) {
            (Kind::Float, 4) => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            (Kind::Float, _) => f64::from_le_bytes(b),
            (Kind::Int, 1) => f64::from(b[0] as i8),
            (Kind::Int, 2) => f64::from(i16::from_le_bytes([b[0], b[1]])),
            (Kind::Int, 4) => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            (Kind::Int, _) => i64::from_le_bytes(b) as f64,
            (Kind::Uint, _) => u64::from_le_bytes(b) as f64,
        }
    }
}

/// The three keys of a `.npy` header dict.
#[derive(Debug)]
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// The Python literals a `.npy` header holds.
#[derive(Debug)]
enum PyValue {
    Str(String),
    Bool(bool),
    Int(usize),
    Seq(Vec<PyValue>),
}

impl Header {
    fn parse(text: &str) -> Result<Self, String> {
        let mut p = Literal {
            s: text.as_bytes(),
            i: 0,
        };
        let bad = |what: &str| format!("malformed header {:?}: {what}", text.trim_end());
        let dict = p.dict().map_err(|e| bad(&e))?;
        let mut descr = None;
        let mut fortran_order = None;
        let mut shape = None;
        for (k, v) in dict {
            match (k.as_str(), v) {
                ("descr", PyValue::Str(s)) => descr = Some(s),
                ("descr", PyValue::Seq(_)) => {
                    return Err("structured dtypes (record arrays) are not supported".into());
                }
                ("fortran_order", PyValue::Bool(b)) => fortran_order = Some(b),
                ("shape", PyValue::Seq(dims)) => {
                    shape = Some(
                        dims.into_iter()
                            .map(|d| match d {
                                PyValue::Int(n) => Ok(n),
                                _ => Err(bad("shape holds a non-integer")),
                            })
                            .collect::<Result<Vec<_>, _>>()?,
                    );
                }
                (k @ ("descr" | "fortran_order" | "shape"), _) => {
                    return Err(bad(&format!("'{k}' has the wrong type")));
                }
                _ => {}
            }
        }
        Ok(Self {
            descr: descr.ok_or_else(|| bad("no 'descr'"))?,
            fortran_order: fortran_order.ok_or_else(|| bad("no 'fortran_order'"))?,
            shape: shape.ok_or_else(|| bad("no 'shape'"))?,
        })
    }
}

/// A tiny reader of the Python literals in a header: dicts, strings, booleans, integers,
/// tuples and lists.
struct Literal<'a> {
    s: &'a [u8],
    i: usize,
}

impl Literal<'_> {
    fn skip_ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_ws();
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        if self.peek() == Some(c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", char::from(c), self.i))
        }
    }

    fn dict(&mut self) -> Result<Vec<(String, PyValue)>, String> {
        self.expect(b'{')?;
        let mut out = Vec::new();
        loop {
            if self.peek() == Some(b'}') {
                self.i += 1;
                return Ok(out);
            }
            let PyValue::Str(k) = self.value(0)? else {
                return Err(format!("dict key at byte {} is not a string", self.i));
            };
            self.expect(b':')?;
            let v = self.value(0)?;
            out.push((k, v));
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b'}') => {}
                _ => return Err(format!("expected ',' or '}}' at byte {}", self.i)),
            }
        }
    }

    fn value(&mut self, depth: usize) -> Result<PyValue, String> {
        if depth > 16 {
            return Err("nested too deeply".into());
        }
        match self.peek() {
            Some(q @ (b'\'' | b'"')) => {
                let start = self.i + 1;
                let len = self.s[start..]
                    .iter()
                    .position(|&c| c == q)
                    .ok_or("unterminated string")?;
                self.i = start + len + 1;
                Ok(PyValue::Str(
                    self.s[start..start + len]
                        .iter()
                        .map(|&b| char::from(b))
                        .collect(),
                ))
            }
            Some(open @ (b'(' | b'[')) => {
                let close = if open == b'(' { b')' } else { b']' };
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(close) {
                        self.i += 1;
                        return Ok(PyValue::Seq(items));
                    }
                    items.push(self.value(depth + 1)?);
                    match self.peek() {
                        Some(b',') => self.i += 1,
                        Some(c) if c == close => {}
                        _ => return Err(format!("expected ',' at byte {}", self.i)),
                    }
                }
            }
            Some(b'{') => {
                self.dict()?;
                Ok(PyValue::Seq(Vec::new()))
            }
            Some(c) if c.is_ascii_alphanumeric() => {
                let start = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_alphanumeric() || self.s[self.i] == b'_')
                {
                    self.i += 1;
                }
                let word = std::str::from_utf8(&self.s[start..self.i]).unwrap_or_default();
                match word {
                    "True" => Ok(PyValue::Bool(true)),
                    "False" => Ok(PyValue::Bool(false)),
                    // Python 2 headers wrote long integers as e.g. `3L`.
                    w => w
                        .trim_end_matches('L')
                        .parse()
                        .map(PyValue::Int)
                        .map_err(|_| format!("unexpected {w:?}")),
                }
            }
            _ => Err(format!("unexpected input at byte {}", self.i)),
        }
    }
}

/// One member of a zip archive, located.
#[derive(Debug, Clone)]
struct ZipEntry {
    name: String,
    method: u16,
    crc: u32,
    compressed: u64,
    uncompressed: u64,
    data_start: usize,
}

/// An opened `.npz` archive (numpy's `savez` / `savez_compressed`): its member list, each
/// member decoded on demand.
#[derive(Debug)]
pub struct NpzFile {
    path: PathBuf,
    bytes: Vec<u8>,
    entries: Vec<ZipEntry>,
}

impl NpzFile {
    /// Opens an archive and reads its central directory (zip64 included).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, DataError> {
        let path = path.as_ref();
        crate::require_file(path)?;
        let bytes = std::fs::read(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let entries = zip_entries(&bytes).map_err(|detail| DataError::Npz {
            path: path.to_path_buf(),
            detail,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
            entries,
        })
    }

    /// The archive.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The arrays' names (member names without `.npy`), in archive order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries
            .iter()
            .map(|e| e.name.strip_suffix(".npy").unwrap_or(&e.name))
    }

    /// Whether the archive has an array of this name.
    pub fn contains(&self, name: &str) -> bool {
        self.entry(name).is_some()
    }

    fn entry(&self, name: &str) -> Option<&ZipEntry> {
        self.entries
            .iter()
            .find(|e| e.name.strip_suffix(".npy") == Some(name) || e.name == name)
    }

    /// Decodes the array `name` (a missing member is an error naming the archive).
    pub fn array(&self, name: &str) -> Result<NpyArray, DataError> {
        let e = self.entry(name).ok_or_else(|| DataError::Npz {
            path: self.path.clone(),
            detail: format!("no array {name:?}"),
        })?;
        let err = |detail: String| DataError::Npy {
            path: self.path.clone(),
            member: Some(e.name.clone()),
            detail,
        };
        let raw = member_bytes(&self.bytes, e).map_err(err)?;
        parse_npy(&raw).map_err(err)
    }
}

/// Reads every array of an `.npz` archive, by name.
pub fn read_npz(path: impl AsRef<Path>) -> Result<BTreeMap<String, NpyArray>, DataError> {
    let npz = NpzFile::open(path)?;
    npz.names()
        .map(|n| Ok((n.to_string(), npz.array(n)?)))
        .collect()
}

/// Writes arrays as an `.npz` archive (members `NAME.npy`, stored uncompressed), which
/// `numpy.load` reads.
pub fn write_npz(path: impl AsRef<Path>, arrays: &[(&str, &NpyArray)]) -> Result<(), DataError> {
    let path = path.as_ref();
    let bytes = npz_bytes(arrays)?;
    std::fs::write(path, bytes).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The `.npz` encoding of `arrays` (see [`write_npz`]).
pub fn npz_bytes(arrays: &[(&str, &NpyArray)]) -> Result<Vec<u8>, DataError> {
    let too_big = || DataError::InvalidArgument {
        detail: "an .npz over 4 GiB needs zip64, which the writer does not do".into(),
    };
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, array) in arrays {
        let name = format!("{name}.npy");
        let data = npy_bytes(array)?;
        let mut crc = flate2::Crc::new();
        crc.update(&data);
        let size = u32::try_from(data.len()).map_err(|_| too_big())?;
        let name_len = u16::try_from(name.len()).map_err(|_| DataError::InvalidArgument {
            detail: format!("array name of {} bytes is too long", name.len()),
        })?;
        let offset = u32::try_from(out.len()).map_err(|_| too_big())?;
        // Shared fields of the local and the central header: version 2.0, no flags,
        // stored, 1980-01-01 00:00, crc, sizes, name length.
        let mut common = Vec::new();
        for v in [20u16, 0, 0, 0, 0x21] {
            common.extend_from_slice(&v.to_le_bytes());
        }
        for v in [crc.sum(), size, size] {
            common.extend_from_slice(&v.to_le_bytes());
        }
        common.extend_from_slice(&name_len.to_le_bytes());
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        out.extend_from_slice(&common);
        out.extend_from_slice(&0u16.to_le_bytes()); // extra length
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&data);
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes()); // made by
        central.extend_from_slice(&common);
        for v in [0u16, 0, 0, 0] {
            // extra, comment, disk, internal attributes
            central.extend_from_slice(&v.to_le_bytes());
        }
        central.extend_from_slice(&0u32.to_le_bytes()); // external attributes
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
    }
    let count = u16::try_from(arrays.len()).map_err(|_| DataError::InvalidArgument {
        detail: format!(
            "{} arrays are more than a zip without zip64 holds",
            arrays.len()
        ),
    })?;
    let cd_offset = u32::try_from(out.len()).map_err(|_| too_big())?;
    let cd_size = u32::try_from(central.len()).map_err(|_| too_big())?;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    for v in [0u16, 0, count, count] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&cd_size.to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    Ok(out)
}

fn u16_at(b: &[u8], i: usize) -> Result<u16, String> {
    b.get(i..i + 2)
        .map(|s| u16::from_le_bytes([s[0], s[1]]))
        .ok_or_else(|| format!("truncated at byte {i}"))
}

fn u32_at(b: &[u8], i: usize) -> Result<u32, String> {
    b.get(i..i + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        .ok_or_else(|| format!("truncated at byte {i}"))
}

fn u64_at(b: &[u8], i: usize) -> Result<u64, String> {
    Ok(u64::from(u32_at(b, i)?) | (u64::from(u32_at(b, i + 4)?) << 32))
}

fn to_usize(v: u64) -> Result<usize, String> {
    usize::try_from(v).map_err(|_| format!("offset {v} is out of range"))
}

/// The members of a zip archive, from its central directory.
fn zip_entries(b: &[u8]) -> Result<Vec<ZipEntry>, String> {
    const EOCD: u32 = 0x0605_4b50;
    if b.len() < 22 {
        return Err(format!("{} bytes are too short for a zip archive", b.len()));
    }
    // The end record sits in the last 22 + 65535 (the longest comment) bytes.
    let lowest = b.len().saturating_sub(22 + 0xFFFF);
    let eocd = (lowest..=b.len() - 22)
        .rev()
        .find(|&i| u32_at(b, i) == Ok(EOCD))
        .ok_or("no end-of-central-directory record (not a zip file, or truncated)")?;
    let mut count = u64::from(u16_at(b, eocd + 10)?);
    let mut cd_offset = u64::from(u32_at(b, eocd + 16)?);
    if count == 0xFFFF || cd_offset == 0xFFFF_FFFF {
        // zip64: the locator just before the end record points at the zip64 end record.
        let loc = eocd.checked_sub(20).ok_or("truncated zip64 locator")?;
        if u32_at(b, loc)? != 0x0706_4b50 {
            return Err("zip64 end-of-central-directory locator missing".into());
        }
        let z = to_usize(u64_at(b, loc + 8)?)?;
        if u32_at(b, z)? != 0x0606_4b50 {
            return Err("zip64 end-of-central-directory record missing".into());
        }
        count = u64_at(b, z + 32)?;
        cd_offset = u64_at(b, z + 48)?;
    }
    let mut entries = Vec::new();
    let mut at = to_usize(cd_offset)?;
    for k in 0..count {
        if u32_at(b, at)? != 0x0201_4b50 {
            return Err(format!(
                "central directory entry {k} is corrupt (bad signature)"
            ));
        }
        let flags = u16_at(b, at + 8)?;
        let method = u16_at(b, at + 10)?;
        let crc = u32_at(b, at + 16)?;
        let mut compressed = u64::from(u32_at(b, at + 20)?);
        let mut uncompressed = u64::from(u32_at(b, at + 24)?);
        let name_len = usize::from(u16_at(b, at + 28)?);
        let extra_len = usize::from(u16_at(b, at + 30)?);
        let comment_len = usize::from(u16_at(b, at + 32)?);
        let mut local = u64::from(u32_at(b, at + 42)?);
        let name_bytes = b
            .get(at + 46..at + 46 + name_len)
            .ok_or("truncated central directory")?;
        let name = String::from_utf8_lossy(name_bytes).into_owned();
        let extra = b
            .get(at + 46 + name_len..at + 46 + name_len + extra_len)
            .ok_or("truncated central directory")?;
        zip64_sizes(extra, &mut uncompressed, &mut compressed, &mut local)?;
        at += 46 + name_len + extra_len + comment_len;
        if flags & 1 != 0 {
            return Err(format!("member {name} is encrypted"));
        }
        if name.ends_with('/') {
            continue;
        }
        let local = to_usize(local)?;
        if u32_at(b, local)? != 0x0403_4b50 {
            return Err(format!(
                "member {name}: local header is corrupt (bad signature)"
            ));
        }
        let data_start =
            local + 30 + usize::from(u16_at(b, local + 26)?) + usize::from(u16_at(b, local + 28)?);
        entries.push(ZipEntry {
            name,
            method,
            crc,
            compressed,
            uncompressed,
            data_start,
        });
    }
    Ok(entries)
}

/// Replaces the sizes and offset saturated at `0xFFFFFFFF` by their zip64 extra field.
fn zip64_sizes(
    mut extra: &[u8],
    uncompressed: &mut u64,
    compressed: &mut u64,
    local: &mut u64,
) -> Result<(), String> {
    while extra.len() >= 4 {
        let id = u16_at(extra, 0)?;
        let len = usize::from(u16_at(extra, 2)?);
        let field = extra.get(4..4 + len).ok_or("truncated extra field")?;
        if id == 0x0001 {
            let mut i = 0;
            for v in [uncompressed, compressed, local] {
                if *v == 0xFFFF_FFFF {
                    *v = u64_at(field, i)?;
                    i += 8;
                }
            }
            return Ok(());
        }
        extra = &extra[4 + len..];
    }
    Ok(())
}

/// A member's bytes, inflated when deflated, checked against its CRC.
fn member_bytes(b: &[u8], e: &ZipEntry) -> Result<Vec<u8>, String> {
    if e.uncompressed > MAX_MEMBER_BYTES {
        return Err(format!("{} bytes is larger than allowed", e.uncompressed));
    }
    let end = usize::try_from(e.compressed)
        .ok()
        .and_then(|c| e.data_start.checked_add(c))
        .filter(|&end| end <= b.len())
        .ok_or_else(|| {
            format!(
                "truncated: {} compressed bytes from offset {}, the archive has {}",
                e.compressed,
                e.data_start,
                b.len()
            )
        })?;
    let raw = &b[e.data_start..end];
    let out = match e.method {
        0 => raw.to_vec(),
        8 => {
            let mut out = Vec::new();
            flate2::read::DeflateDecoder::new(raw)
                .take(e.uncompressed + 1)
                .read_to_end(&mut out)
                .map_err(|err| format!("corrupt deflate data: {err}"))?;
            out
        }
        m => {
            return Err(format!(
                "compression method {m} is not supported (stored and deflate are)"
            ));
        }
    };
    if out.len() as u64 != e.uncompressed {
        return Err(format!(
            "holds {} bytes, its header says {}",
            out.len(),
            e.uncompressed
        ));
    }
    let mut crc = flate2::Crc::new();
    crc.update(&out);
    if crc.sum() != e.crc {
        return Err("CRC mismatch (the member is corrupt)".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> NpyArray {
        NpyArray::new(vec![2, 3], vec![1.0, -2.5, 3.25, f64::MAX, 0.0, 1e-300]).unwrap()
    }

    /// `numpy.savez(f, a=np.arange(6.).reshape(2, 3), b=np.float32([1.5, -2]))`
    /// (numpy 2.4: stored members with zip64 extra fields).
    const NUMPY_SAVEZ: &str = "\
        504b03042d000000000000002100f0cd3b46ffffffffffffffff05001400612e6e707901001000b000000000000000b0\
        00000000000000934e554d5059010076007b276465736372273a20273c6638272c2027666f727472616e5f6f72646572\
        273a2046616c73652c20277368617065273a2028322c2033292c207d2020202020202020202020202020202020202020\
        20202020202020202020202020202020202020202020202020202020202020202020202020200a000000000000000000\
        0000000000f03f0000000000000040000000000000084000000000000010400000000000001440504b03042d00000000\
        0000002100d6434b05ffffffffffffffff05001400622e6e70790100100088000000000000008800000000000000934e\
        554d5059010076007b276465736372273a20273c6634272c2027666f727472616e5f6f72646572273a2046616c73652c\
        20277368617065273a2028322c292c207d20202020202020202020202020202020202020202020202020202020202020\
        20202020202020202020202020202020202020202020202020202020200a0000c03f000000c0504b01022d032d000000\
        000000002100f0cd3b46b0000000b0000000050000000000000000000000800100000000612e6e7079504b01022d032d\
        000000000000002100d6434b0588000000880000000500000000000000000000008001e7000000622e6e7079504b0506\
        000000000200020066000000a60100000000\
    ";
    /// The same arrays through `numpy.savez_compressed` (deflated members).
    const NUMPY_SAVEZ_COMPRESSED: &str = "\
        504b03042d000000080000002100f0cd3b46ffffffffffffffff05001400612e6e707901001000b00000000000000057\
        000000000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e9366a1aea3a09e965f54529498179f5f94920a\
        12774bcc294e058a17672416a402f91a463a0ac69a3a0ab50a64032e0614f0c11eca7080501c505a004a8b380000504b\
        03042d000000080000002100d6434b05ffffffffffffffff05001400622e6e70790100100088000000000000004b0000\
        00000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e9366a2aea3a09e965f54529498179f5f94920a1277\
        4bcc294e058a17672416a402f91a463a9a3a0ab50a14002e068603f60c400200504b01022d032d000000080000002100\
        f0cd3b4657000000b0000000050000000000000000000000800100000000612e6e7079504b01022d032d000000080000\
        002100d6434b054b0000008800000005000000000000000000000080018e000000622e6e7079504b0506000000000200\
        020066000000100100000000\
    ";

    fn unhex(s: &str) -> Vec<u8> {
        let s: String = s.split_whitespace().collect();
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn npy_round_trip_and_header_alignment() {
        let dir = tempfile::tempdir().unwrap();
        for a in [
            sample(),
            NpyArray::new(vec![], vec![7.0]).unwrap(),
            NpyArray::new(vec![4], vec![1.0, 2.0, 3.0, 4.0]).unwrap(),
            NpyArray::new(vec![0, 3], vec![]).unwrap(),
        ] {
            let bytes = npy_bytes(&a).unwrap();
            let header_len = usize::from(u16::from_le_bytes([bytes[8], bytes[9]]));
            assert_eq!((10 + header_len) % 64, 0);
            let p = dir.path().join("a.npy");
            write_npy_f64(&p, &a).unwrap();
            assert_eq!(read_npy_f64(&p).unwrap(), a);
        }
        assert!(NpyArray::new(vec![2, 2], vec![1.0]).is_err());
        assert_eq!(sample().matrix::<2, 3>().unwrap()[1][0], f64::MAX);
        assert!(sample().matrix::<3, 2>().is_none());
    }

    fn header_v(version: u8, dict: &str) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&[version, 0]);
        if version == 1 {
            out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        } else {
            out.extend_from_slice(&(dict.len() as u32).to_le_bytes());
        }
        out.extend_from_slice(dict.as_bytes());
        out
    }

    #[test]
    fn npy_versions_dtypes_and_byte_orders() {
        for version in [1, 2, 3] {
            let mut b = header_v(
                version,
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }\n",
            );
            b.extend_from_slice(&1.5f32.to_le_bytes());
            b.extend_from_slice(&(-2.0f32).to_le_bytes());
            let a = parse_npy(&b).unwrap();
            assert_eq!((a.shape, a.data), (vec![2], vec![1.5, -2.0]));
        }
        let mut b = header_v(1, "{'descr':'>f8','fortran_order':False,'shape':(1, 1)}");
        b.extend_from_slice(&0.1f64.to_be_bytes());
        assert_eq!(parse_npy(&b).unwrap().data, vec![0.1]);
        let mut b = header_v(1, "{'descr': '<i2', 'fortran_order': False, 'shape': (2,)}");
        b.extend_from_slice(&(-3i16).to_le_bytes());
        b.extend_from_slice(&300i16.to_le_bytes());
        assert_eq!(parse_npy(&b).unwrap().data, vec![-3.0, 300.0]);
        let mut b = header_v(1, "{'descr': '|u1', 'fortran_order': False, 'shape': (1,)}");
        b.push(255);
        assert_eq!(parse_npy(&b).unwrap().data, vec![255.0]);
    }

    #[test]
    fn npy_corrupt_files_are_refused_with_the_reason() {
        let good = npy_bytes(&sample()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.npy");
        let check = |bytes: &[u8], needle: &str| {
            std::fs::write(&p, bytes).unwrap();
            let e = read_npy_f64(&p).unwrap_err();
            assert!(matches!(e, DataError::Npy { .. }), "{e:?}");
            let msg = e.to_string();
            assert!(msg.contains("bad.npy") && msg.contains(needle), "{msg}");
        };
        check(&good[..good.len() - 3], "truncated data");
        check(&good[..40], "truncated header");
        check(&good[..5], "magic");
        let mut bad_magic = good.clone();
        bad_magic[1] = b'X';
        check(&bad_magic, "magic");
        let mut trailing = good.clone();
        trailing.push(0);
        check(&trailing, "bytes after the data");
        let mut v9 = good.clone();
        v9[6] = 9;
        check(&v9, "version 9");
        for (dict, needle) in [
            (
                "{'descr': '<c16', 'fortran_order': False, 'shape': (1,)}",
                "'<c16'",
            ),
            (
                "{'descr': '|O', 'fortran_order': False, 'shape': (1,)}",
                "'|O'",
            ),
            (
                "{'descr': '<f2', 'fortran_order': False, 'shape': (1,)}",
                "'<f2'",
            ),
            (
                "{'descr': '<f8', 'fortran_order': True, 'shape': (1,)}",
                "fortran_order",
            ),
            (
                "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,)}",
                "structured",
            ),
            ("{'descr': '<f8', 'shape': (1,)}", "no 'fortran_order'"),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1.5,)}",
                "malformed",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1,",
                "malformed",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (99999999999, 99999999999)}",
                "overflows",
            ),
        ] {
            let mut b = header_v(1, dict);
            b.extend_from_slice(&[0; 16]);
            check(&b, needle);
        }
        let e = read_npy_f64(dir.path().join("none.npy")).unwrap_err();
        assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    }

    #[test]
    fn npz_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.npz");
        let b = NpyArray::new(vec![1], vec![42.0]).unwrap();
        write_npz(&p, &[("world_mat_0", &sample()), ("scale_mat_0", &b)]).unwrap();
        let all = read_npz(&p).unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!(all["world_mat_0"], sample());
        assert_eq!(all["scale_mat_0"], b);
        let npz = NpzFile::open(&p).unwrap();
        assert_eq!(
            npz.names().collect::<Vec<_>>(),
            ["world_mat_0", "scale_mat_0"]
        );
        assert!(npz.contains("scale_mat_0") && !npz.contains("scale_mat_1"));
        let e = npz.array("scale_mat_1").unwrap_err();
        assert!(e.to_string().contains("c.npz") && e.to_string().contains("scale_mat_1"));
    }

    #[test]
    fn npz_written_by_numpy_reads() {
        for hex in [NUMPY_SAVEZ, NUMPY_SAVEZ_COMPRESSED] {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("np.npz");
            std::fs::write(&p, unhex(hex)).unwrap();
            let all = read_npz(&p).unwrap();
            assert_eq!(all["a"].shape, vec![2, 3]);
            assert_eq!(all["a"].data, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
            assert_eq!(all["b"].data, vec![1.5, -2.0]);
        }
    }

    #[test]
    fn npz_corrupt_archives_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.npz");
        let good = npz_bytes(&[("a", &sample())]).unwrap();
        std::fs::write(&p, &good[..good.len() - 10]).unwrap();
        let e = NpzFile::open(&p).unwrap_err();
        assert!(matches!(e, DataError::Npz { .. }), "{e:?}");
        assert!(e.to_string().contains("bad.npz"), "{e}");
        std::fs::write(
            &p,
            b"PK\x03\x04 this is not a zip at all, only its first bytes",
        )
        .unwrap();
        assert!(matches!(NpzFile::open(&p), Err(DataError::Npz { .. })));
        // A flipped data byte fails the CRC, named by its member.
        let mut flipped = good.clone();
        flipped[120] ^= 0xFF;
        std::fs::write(&p, &flipped).unwrap();
        let e = NpzFile::open(&p).unwrap().array("a").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("a.npy") && msg.contains("CRC"), "{msg}");
        // Corrupt deflate data.
        let mut deflated = unhex(NUMPY_SAVEZ_COMPRESSED);
        let npz = zip_entries(&deflated).unwrap();
        let start = npz[0].data_start;
        for b in &mut deflated[start..start + 8] {
            *b = 0xFF;
        }
        std::fs::write(&p, &deflated).unwrap();
        assert!(NpzFile::open(&p).unwrap().array("a").is_err());
    }
}
