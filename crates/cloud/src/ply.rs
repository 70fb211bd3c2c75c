//! PLY reading and writing.
//!
//! Supports the three PLY 1.0 encodings, every scalar type (with both the
//! classic and the sized names), list properties and any number of elements.
//! Only the `vertex` element is kept: `x`, `y`, `z` become the points and its
//! other scalar properties become [`Property`]s; other elements (faces, edges,
//! ...) and list properties are parsed and skipped.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::path::Path;

use nalgebra::Point3;

use nef_io::write_atomic;

use crate::{CloudError, Frame, PointCloud, Property};

/// How a PLY file stores its data after the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum PlyEncoding {
    /// `format ascii 1.0`: one element per line, values as decimal text.
    #[default]
    Ascii,
    /// `format binary_little_endian 1.0`: packed little-endian values.
    BinaryLittleEndian,
    /// `format binary_big_endian 1.0`: packed big-endian values.
    BinaryBigEndian,
}

impl PlyEncoding {
    /// The name used on the header's `format` line.
    pub fn header_name(self) -> &'static str {
        match self {
            PlyEncoding::Ascii => "ascii",
            PlyEncoding::BinaryLittleEndian => "binary_little_endian",
            PlyEncoding::BinaryBigEndian => "binary_big_endian",
        }
    }
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn range(self) -> Option<(i64, i64)> {
        Some(match self {
            Scalar::I8 => (i8::MIN.into(), i8::MAX.into()),
            Scalar::U8 => (0, u8::MAX.into()),
            Scalar::I16 => (i16::MIN.into(), i16::MAX.into()),
            Scalar::U16 => (0, u16::MAX.into()),
            Scalar::I32 => (i32::MIN.into(), i32::MAX.into()),
            Scalar::U32 => (0, u32::MAX.into()),
            Scalar::F32 | Scalar::F64 => return None,
        })
    }

    /// Parses one ASCII value. Floats declared `float` are rounded to f32
    /// first, so ASCII and binary files with the same header read the same.
    fn parse_text(self, tok: &str) -> Option<f64> {
        match self {
            Scalar::F32 => tok.parse::<f32>().ok().map(f64::from),
            Scalar::F64 => tok.parse::<f64>().ok(),
            _ => {
                let v = tok.parse::<i64>().ok()?;
                let (lo, hi) = self.range()?;
                // Integers of at most 32 bits are exact in f64.
                (lo..=hi).contains(&v).then_some(v as f64)
            }
        }
    }

    fn decode(self, b: &[u8], big: bool) -> f64 {
        macro_rules! conv {
            ($t:ty, $n:literal) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                f64::from(if big {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                })
            }};
        }
        match self {
            Scalar::I8 => conv!(i8, 1),
            Scalar::U8 => conv!(u8, 1),
            Scalar::I16 => conv!(i16, 2),
            Scalar::U16 => conv!(u16, 2),
            Scalar::I32 => conv!(i32, 4),
            Scalar::U32 => conv!(u32, 4),
            Scalar::F32 => conv!(f32, 4),
            Scalar::F64 => conv!(f64, 8),
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct PropDef {
    name: String,
    kind: PropKind,
}

#[derive(Debug)]
struct ElementDef {
    name: String,
    count: usize,
    props: Vec<PropDef>,
    /// Header line of the `element` line, for error messages.
    line: usize,
}

#[derive(Debug)]
struct Header {
    encoding: PlyEncoding,
    elements: Vec<ElementDef>,
    /// Number of header lines, `end_header` included.
    lines: usize,
}

/// Reads a PLY point cloud, converting its points from `frame` to world.
///
/// The file needs an `element vertex` with scalar `x`, `y` and `z` properties
/// (of any type); its other scalar properties are kept as [`Property`]s.
///
/// # Errors
/// [`CloudError::Io`] if the file cannot be read, [`CloudError::Parse`] (with
/// the line number for header and ASCII errors) if it is not a well-formed
/// PLY file (including data that ends early or goes on after the last
/// element), [`CloudError::NonFinite`] if a point has a NaN or infinite
/// coordinate.
pub fn read_ply(path: impl AsRef<Path>, frame: Frame) -> Result<PointCloud, CloudError> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| CloudError::io(path, e))?;
    read_ply_from(file, frame, path)
}

/// Reads a PLY point cloud from any reader, like [`read_ply`]; `name_for_errors`
/// names the source in error messages.
pub fn read_ply_from(
    reader: impl Read,
    frame: Frame,
    name_for_errors: impl AsRef<Path>,
) -> Result<PointCloud, CloudError> {
    let path = name_for_errors.as_ref();
    let mut r = BufReader::new(reader);
    let header = read_header(&mut r, path)?;
    let layout = VertexLayout::new(&header, path)?;
    let mut body = Body::new(r, path, &header);

    let mut points = Vec::new();
    let mut props: Vec<Vec<f64>> = vec![Vec::new(); layout.kept.len()];
    let mut row = Vec::new();
    for (ei, el) in header.elements.iter().enumerate() {
        let is_vertex = ei == layout.element;
        if is_vertex {
            // Don't trust a huge count in a short file with the allocation.
            points.reserve(el.count.min(1 << 20));
        }
        for k in 0..el.count {
            body.read_instance(el, k, is_vertex.then_some(&mut row))?;
            if is_vertex {
                let p = Point3::new(row[layout.xyz[0]], row[layout.xyz[1]], row[layout.xyz[2]]);
                if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                    return Err(CloudError::NonFinite {
                        path: path.to_path_buf(),
                        index: k,
                    });
                }
                points.push(frame.to_world(&p));
                for (dst, &src) in props.iter_mut().zip(&layout.kept) {
                    dst.push(row[src]);
                }
            }
        }
    }
    body.expect_end()?;

    let properties = layout
        .kept_names
        .into_iter()
        .zip(props)
        .map(|(name, values)| Property { name, values })
        .collect();
    Ok(PointCloud { points, properties })
}

/// Where the vertex data sits in a row of scalar values.
struct VertexLayout {
    element: usize,
    /// Indices of x, y, z among the element's scalar properties.
    xyz: [usize; 3],
    /// Indices of the other kept scalar properties, and their names.
    kept: Vec<usize>,
    kept_names: Vec<String>,
}

impl VertexLayout {
    fn new(header: &Header, path: &Path) -> Result<Self, CloudError> {
        let element = header
            .elements
            .iter()
            .position(|e| e.name == "vertex")
            .ok_or_else(|| CloudError::parse(path, None, "header has no `element vertex`"))?;
        let el = &header.elements[element];
        let mut xyz = [None; 3];
        let mut kept = Vec::new();
        let mut kept_names = Vec::new();
        let mut scalar_index = 0;
        for p in &el.props {
            let axis = ["x", "y", "z"].iter().position(|a| *a == p.name);
            match (p.kind, axis) {
                (PropKind::Scalar(_), Some(a)) => xyz[a] = Some(scalar_index),
                (PropKind::Scalar(_), None) => {
                    kept.push(scalar_index);
                    kept_names.push(p.name.clone());
                }
                (PropKind::List { .. }, Some(_)) => {
                    return Err(CloudError::parse(
                        path,
                        Some(el.line),
                        format!(
                            "vertex property `{}` is a list; it must be a scalar",
                            p.name
                        ),
                    ));
                }
                // Per-vertex lists have no place in a PointCloud; skip them.
                (PropKind::List { .. }, None) => {}
            }
            if let PropKind::Scalar(_) = p.kind {
                scalar_index += 1;
            }
        }
        let mut out = [0; 3];
        for (a, (slot, name)) in xyz.iter().zip(["x", "y", "z"]).enumerate() {
            out[a] = slot.ok_or_else(|| {
                CloudError::parse(
                    path,
                    Some(el.line),
                    format!("element vertex has no `{name}` property"),
                )
            })?;
        }
        Ok(Self {
            element,
            xyz: out,
            kept,
            kept_names,
        })
    }
}

/// Reads one header line (without its line ending); `None` at end of file.
fn header_line(
    r: &mut impl BufRead,
    path: &Path,
    line: usize,
) -> Result<Option<String>, CloudError> {
    let mut buf = Vec::new();
    let n = r
        .read_until(b'\n', &mut buf)
        .map_err(|e| CloudError::io(path, e))?;
    if n == 0 {
        return Ok(None);
    }
    while matches!(buf.last(), Some(b'\n' | b'\r')) {
        buf.pop();
    }
    String::from_utf8(buf)
        .map(Some)
        .map_err(|_| CloudError::parse(path, Some(line), "header line is not valid text"))
}

fn read_header(r: &mut impl BufRead, path: &Path) -> Result<Header, CloudError> {
    let perr = |line, detail: String| CloudError::parse(path, Some(line), detail);
    match header_line(r, path, 1)? {
        Some(l) if l.trim_end() == "ply" => {}
        Some(_) => {
            return Err(perr(
                1,
                "not a PLY file: the first line must be `ply`".into(),
            ));
        }
        None => return Err(perr(1, "empty file; expected a PLY header".into())),
    }
    let mut encoding = None;
    let mut elements: Vec<ElementDef> = Vec::new();
    let mut line = 1;
    loop {
        line += 1;
        let Some(text) = header_line(r, path, line)? else {
            return Err(perr(
                line - 1,
                "file ends inside the header (missing `end_header`)".into(),
            ));
        };
        let toks: Vec<&str> = text.split_ascii_whitespace().collect();
        let Some((&keyword, args)) = toks.split_first() else {
            continue;
        };
        match keyword {
            "comment" | "obj_info" => {}
            "format" => {
                if encoding.is_some() {
                    return Err(perr(line, "second `format` line".into()));
                }
                let [fmt, version] = args else {
                    return Err(perr(line, format!("bad format line `{text}`")));
                };
                encoding = Some(match *fmt {
                    "ascii" => PlyEncoding::Ascii,
                    "binary_little_endian" => PlyEncoding::BinaryLittleEndian,
                    "binary_big_endian" => PlyEncoding::BinaryBigEndian,
                    other => return Err(perr(line, format!("unknown PLY format `{other}`"))),
                });
                if *version != "1.0" {
                    return Err(perr(line, format!("unsupported PLY version `{version}`")));
                }
            }
            "element" => {
                let [name, count] = args else {
                    return Err(perr(line, format!("bad element line `{text}`")));
                };
                let count = count
                    .parse::<usize>()
                    .map_err(|_| perr(line, format!("bad element count `{count}`")))?;
                if elements.iter().any(|e| e.name == *name) {
                    return Err(perr(line, format!("element `{name}` declared twice")));
                }
                elements.push(ElementDef {
                    name: (*name).to_owned(),
                    count,
                    props: Vec::new(),
                    line,
                });
            }
            "property" => {
                let Some(el) = elements.last_mut() else {
                    return Err(perr(line, "`property` before any `element`".into()));
                };
                let scalar = |s: &str| {
                    Scalar::parse(s)
                        .ok_or_else(|| perr(line, format!("unknown property type `{s}`")))
                };
                let (kind, name) = match args {
                    ["list", count, item, name] => {
                        let count = scalar(count)?;
                        if count.range().is_none() {
                            return Err(perr(
                                line,
                                "list count type must be an integer type".into(),
                            ));
                        }
                        (
                            PropKind::List {
                                count,
                                item: scalar(item)?,
                            },
                            *name,
                        )
                    }
                    [ty, name] if *ty != "list" => (PropKind::Scalar(scalar(ty)?), *name),
                    _ => return Err(perr(line, format!("bad property line `{text}`"))),
                };
                if el.props.iter().any(|p| p.name == name) {
                    return Err(perr(
                        line,
                        format!("property `{name}` declared twice in element `{}`", el.name),
                    ));
                }
                el.props.push(PropDef {
                    name: name.to_owned(),
                    kind,
                });
            }
            "end_header" => {
                let encoding =
                    encoding.ok_or_else(|| perr(line, "header has no `format` line".into()))?;
                return Ok(Header {
                    encoding,
                    elements,
                    lines: line,
                });
            }
            other => return Err(perr(line, format!("unknown header keyword `{other}`"))),
        }
    }
}

/// The data section, in either encoding.
struct Body<'a, R> {
    r: BufReader<R>,
    path: &'a Path,
    encoding: PlyEncoding,
    /// Last line read (ASCII), 1-based over the whole file.
    line: usize,
    buf: Vec<u8>,
}

impl<'a, R: Read> Body<'a, R> {
    fn new(r: BufReader<R>, path: &'a Path, header: &Header) -> Self {
        Self {
            r,
            path,
            encoding: header.encoding,
            line: header.lines,
            buf: Vec::new(),
        }
    }

    /// Reads instance `k` of `el`; if `row` is given, fills it with the
    /// instance's scalar values (list values are checked and dropped).
    fn read_instance(
        &mut self,
        el: &ElementDef,
        k: usize,
        row: Option<&mut Vec<f64>>,
    ) -> Result<(), CloudError> {
        match self.encoding {
            PlyEncoding::Ascii => self.read_ascii(el, k, row),
            PlyEncoding::BinaryLittleEndian => self.read_binary(el, k, row, false),
            PlyEncoding::BinaryBigEndian => self.read_binary(el, k, row, true),
        }
    }

    fn ends_early(&self, el: &ElementDef, k: usize, line: Option<usize>) -> CloudError {
        CloudError::parse(
            self.path,
            line,
            format!(
                "file ends early: the header declares {} `{}` elements but the data stops in element {k}",
                el.count, el.name
            ),
        )
    }

    /// Next line that is not blank, as text; `None` at end of file.
    fn next_line(&mut self) -> Result<Option<String>, CloudError> {
        loop {
            self.buf.clear();
            let n = self
                .r
                .read_until(b'\n', &mut self.buf)
                .map_err(|e| CloudError::io(self.path, e))?;
            if n == 0 {
                return Ok(None);
            }
            self.line += 1;
            let text = std::str::from_utf8(&self.buf)
                .map_err(|_| CloudError::parse(self.path, Some(self.line), "not valid text"))?;
            if !text.trim().is_empty() {
                return Ok(Some(text.to_owned()));
            }
        }
    }

    fn read_ascii(
        &mut self,
        el: &ElementDef,
        k: usize,
        mut row: Option<&mut Vec<f64>>,
    ) -> Result<(), CloudError> {
        let Some(text) = self.next_line()? else {
            return Err(self.ends_early(el, k, Some(self.line)));
        };
        let line = self.line;
        let path = self.path;
        if let Some(row) = row.as_deref_mut() {
            row.clear();
        }
        let mut toks = text.split_ascii_whitespace();
        let mut value = |ty: Scalar, what: &str| -> Result<f64, CloudError> {
            let tok = toks.next().ok_or_else(|| {
                CloudError::parse(
                    path,
                    Some(line),
                    format!("`{}` element {k} is missing its `{what}` value", el.name),
                )
            })?;
            ty.parse_text(tok).ok_or_else(|| {
                CloudError::parse(
                    path,
                    Some(line),
                    format!("bad number `{tok}` for `{what}` ({})", ty.name()),
                )
            })
        };
        for p in &el.props {
            match p.kind {
                PropKind::Scalar(ty) => {
                    let v = value(ty, &p.name)?;
                    if let Some(row) = row.as_deref_mut() {
                        row.push(v);
                    }
                }
                PropKind::List { count, item } => {
                    let n = value(count, &p.name)?;
                    if n < 0.0 {
                        return Err(CloudError::parse(
                            path,
                            Some(line),
                            format!("negative list length for `{}`", p.name),
                        ));
                    }
                    for _ in 0..(n as u64) {
                        value(item, &p.name)?;
                    }
                }
            }
        }
        if toks.next().is_some() {
            return Err(CloudError::parse(
                path,
                Some(line),
                format!(
                    "`{}` element {k} has more values than its {} properties",
                    el.name,
                    el.props.len()
                ),
            ));
        }
        Ok(())
    }

    fn read_binary(
        &mut self,
        el: &ElementDef,
        k: usize,
        mut row: Option<&mut Vec<f64>>,
        big: bool,
    ) -> Result<(), CloudError> {
        if let Some(row) = row.as_deref_mut() {
            row.clear();
        }
        let mut b = [0u8; 8];
        for p in &el.props {
            let mut read = |ty: Scalar, this: &mut Self| -> Result<f64, CloudError> {
                this.r.read_exact(&mut b[..ty.size()]).map_err(|e| {
                    if e.kind() == io::ErrorKind::UnexpectedEof {
                        this.ends_early(el, k, None)
                    } else {
                        CloudError::io(this.path, e)
                    }
                })?;
                Ok(ty.decode(&b, big))
            };
            match p.kind {
                PropKind::Scalar(ty) => {
                    let v = read(ty, self)?;
                    if let Some(row) = row.as_deref_mut() {
                        row.push(v);
                    }
                }
                PropKind::List { count, item } => {
                    let n = read(count, self)?;
                    if n < 0.0 {
                        return Err(CloudError::parse(
                            self.path,
                            None,
                            format!(
                                "negative list length for `{}` in `{}` element {k}",
                                p.name, el.name
                            ),
                        ));
                    }
                    // Lists are skipped, never kept: copy the bytes to nowhere.
                    let bytes = n as u64 * item.size() as u64;
                    let got = io::copy(&mut (&mut self.r).take(bytes), &mut io::sink())
                        .map_err(|e| CloudError::io(self.path, e))?;
                    if got < bytes {
                        return Err(self.ends_early(el, k, None));
                    }
                }
            }
        }
        Ok(())
    }

    /// Everything after the last element must be blank (ASCII) or absent
    /// (binary): more data means the header's counts are wrong.
    fn expect_end(&mut self) -> Result<(), CloudError> {
        let extra = match self.encoding {
            PlyEncoding::Ascii => self.next_line()?.is_some(),
            _ => {
                let mut one = [0u8; 1];
                self.r
                    .read(&mut one)
                    .map_err(|e| CloudError::io(self.path, e))?
                    > 0
            }
        };
        if extra {
            let line = (self.encoding == PlyEncoding::Ascii).then_some(self.line);
            return Err(CloudError::parse(
                self.path,
                line,
                "unexpected data after the last element declared in the header",
            ));
        }
        Ok(())
    }
}

/// Writes `cloud` as a PLY file, atomically (see [`nef_io::write_atomic`]), with its
/// points converted from world to `frame`.
///
/// Coordinates are written as `double`; `red`, `green` and `blue` as `uchar`
/// when every value is an integer in 0..=255 (viewers colour points from
/// those); every other property as `float` when every value is exactly
/// representable in 32 bits (so nothing is lost) and as `double` otherwise. Reading the file back with the same frame gives the
/// same values (exactly, for the world frame).
///
/// # Errors
/// [`CloudError::PropertyLength`] / [`CloudError::InvalidPropertyName`] for an
/// inconsistent cloud, [`CloudError::NonFinite`] for a NaN or infinite
/// point, [`CloudError::Io`] if writing fails. No file is created on error.
pub fn write_ply(
    path: impl AsRef<Path>,
    cloud: &PointCloud,
    frame: Frame,
    encoding: PlyEncoding,
) -> Result<(), CloudError> {
    let path = path.as_ref();
    let prepared = Prepared::new(cloud, frame, path)?;
    Ok(write_atomic(path, |w| prepared.write(w, encoding))?)
}

/// Writes `cloud` as PLY to any writer, like [`write_ply`] but not atomic;
/// `name_for_errors` names the destination in error messages.
pub fn write_ply_to(
    writer: &mut dyn Write,
    cloud: &PointCloud,
    frame: Frame,
    encoding: PlyEncoding,
    name_for_errors: impl AsRef<Path>,
) -> Result<(), CloudError> {
    let path = name_for_errors.as_ref();
    let prepared = Prepared::new(cloud, frame, path)?;
    let mut w = io::BufWriter::new(writer);
    prepared
        .write(&mut w, encoding)
        .and_then(|()| w.flush())
        .map_err(|e| CloudError::io(path, e))
}

/// A cloud checked and converted, ready to be written.
struct Prepared<'a> {
    points: Vec<Point3<f64>>,
    frame: Frame,
    props: Vec<(&'a Property, Scalar)>,
}

impl<'a> Prepared<'a> {
    fn new(cloud: &'a PointCloud, frame: Frame, path: &Path) -> Result<Self, CloudError> {
        cloud.validate()?;
        let points = cloud
            .points
            .iter()
            .enumerate()
            .map(|(index, p)| {
                let q = frame.from_world(p);
                if q.iter().all(|c| c.is_finite()) {
                    Ok(q)
                } else {
                    Err(CloudError::NonFinite {
                        path: path.to_path_buf(),
                        index,
                    })
                }
            })
            .collect::<Result<_, _>>()?;
        let props = cloud
            .properties
            .iter()
            .map(|p| {
                let fits_f32 = p
                    .values
                    .iter()
                    .all(|&v| v.is_nan() || f64::from(v as f32) == v);
                // Viewers colour points only from `uchar` channels.
                let colour = matches!(p.name.as_str(), "red" | "green" | "blue")
                    && p.values
                        .iter()
                        .all(|&v| v.fract() == 0.0 && (0.0..=255.0).contains(&v));
                let ty = if colour {
                    Scalar::U8
                } else if fits_f32 {
                    Scalar::F32
                } else {
                    Scalar::F64
                };
                (p, ty)
            })
            .collect();
        Ok(Self {
            points,
            frame,
            props,
        })
    }

    fn header(&self, encoding: PlyEncoding) -> String {
        let mut h = String::new();
        // Writing to a String cannot fail.
        let _ = write!(
            h,
            "ply\nformat {} 1.0\ncomment written by nef-cloud\ncomment frame {}\n\
             element vertex {}\nproperty double x\nproperty double y\nproperty double z\n",
            encoding.header_name(),
            self.frame,
            self.points.len()
        );
        for (p, ty) in &self.props {
            let _ = writeln!(h, "property {} {}", ty.name(), p.name);
        }
        h.push_str("end_header\n");
        h
    }

    fn write(&self, w: &mut dyn Write, encoding: PlyEncoding) -> io::Result<()> {
        w.write_all(self.header(encoding).as_bytes())?;
        let mut line = String::new();
        for (i, p) in self.points.iter().enumerate() {
            match encoding {
                PlyEncoding::Ascii => {
                    line.clear();
                    for (j, c) in p.iter().enumerate() {
                        if j > 0 {
                            line.push(' ');
                        }
                        push_f64(&mut line, *c);
                    }
                    for (prop, ty) in &self.props {
                        line.push(' ');
                        let v = prop.values[i];
                        match ty {
                            Scalar::U8 => {
                                let _ = write!(line, "{}", v as u8);
                            }
                            Scalar::F32 => push_f32(&mut line, v as f32),
                            _ => push_f64(&mut line, v),
                        }
                    }
                    line.push('\n');
                    w.write_all(line.as_bytes())?;
                }
                PlyEncoding::BinaryLittleEndian | PlyEncoding::BinaryBigEndian => {
                    let big = encoding == PlyEncoding::BinaryBigEndian;
                    for c in p.iter() {
                        w.write_all(&if big {
                            c.to_be_bytes()
                        } else {
                            c.to_le_bytes()
                        })?;
                    }
                    for (prop, ty) in &self.props {
                        let v = prop.values[i];
                        match ty {
                            Scalar::U8 => w.write_all(&[v as u8])?,
                            Scalar::F32 => {
                                let f = v as f32;
                                w.write_all(&if big {
                                    f.to_be_bytes()
                                } else {
                                    f.to_le_bytes()
                                })?;
                            }
                            _ => w.write_all(&if big {
                                v.to_be_bytes()
                            } else {
                                v.to_le_bytes()
                            })?,
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

// Rust's float formatting is shortest-round-trip, so parsing gives the same
// bits back. Plain notation for ordinary magnitudes, exponent otherwise (plain
// notation of 1e-300 would be 300 digits long).
fn push_f64(s: &mut String, v: f64) {
    let a = v.abs();
    let _ = if a == 0.0 || !a.is_finite() || (1e-5..1e16).contains(&a) {
        write!(s, "{v}")
    } else {
        write!(s, "{v:e}")
    };
}

fn push_f32(s: &mut String, v: f32) {
    let a = v.abs();
    let _ = if a == 0.0 || !a.is_finite() || (1e-5..1e16).contains(&a) {
        write!(s, "{v}")
    } else {
        write!(s, "{v:e}")
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAME: &str = "test-input.ply";

    fn read_str(s: &str) -> Result<PointCloud, CloudError> {
        read_ply_from(s.as_bytes(), Frame::World, NAME)
    }

    fn parse_err(s: &str) -> (Option<usize>, String) {
        match read_str(s) {
            Err(e @ CloudError::Parse { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.starts_with(NAME),
                    "message does not name the file: {msg}"
                );
                let CloudError::Parse { line, .. } = e else {
                    unreachable!()
                };
                (line, msg)
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    fn awkward_cloud() -> PointCloud {
        PointCloud::new(vec![
            Point3::new(0.1, -1.0 / 3.0, 1e-300),
            Point3::new(123456.789, -0.0, 2.5e17),
            Point3::new(f64::MIN_POSITIVE, f64::MAX, -7.0),
        ])
        .with_property("density", vec![0.75, 0.5, -2.0]) // f32-exact: written as float
        .unwrap()
        .with_property("score", vec![0.1, f64::NAN, 1e-310]) // needs double
        .unwrap()
    }

    fn same(a: &PointCloud, b: &PointCloud) {
        assert_eq!(a.points.len(), b.points.len());
        for (p, q) in a.points.iter().zip(&b.points) {
            for (x, y) in p.iter().zip(q.iter()) {
                assert_eq!(x.to_bits(), y.to_bits(), "{p} vs {q}");
            }
        }
        assert_eq!(a.properties.len(), b.properties.len());
        for (p, q) in a.properties.iter().zip(&b.properties) {
            assert_eq!(p.name, q.name);
            for (x, y) in p.values.iter().zip(&q.values) {
                assert!(
                    x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()),
                    "{x} vs {y}"
                );
            }
        }
    }

    #[test]
    fn round_trips_are_exact_in_every_encoding() {
        let cloud = awkward_cloud();
        let dir = tempfile::tempdir().unwrap();
        for enc in [
            PlyEncoding::Ascii,
            PlyEncoding::BinaryLittleEndian,
            PlyEncoding::BinaryBigEndian,
        ] {
            let path = dir.path().join(format!("{}.ply", enc.header_name()));
            write_ply(&path, &cloud, Frame::World, enc).unwrap();
            let back = read_ply(&path, Frame::World).unwrap();
            same(&cloud, &back);
            let text = std::fs::read(&path).unwrap();
            let head = String::from_utf8_lossy(&text[..200]);
            assert!(head.contains("property float density"), "{head}");
            assert!(head.contains("property double score"), "{head}");
        }
    }

    #[test]
    fn colour_channels_are_written_as_uchar() {
        let dir = tempfile::tempdir().unwrap();
        let pts = vec![Point3::new(0.0, 1.0, 2.0), Point3::new(3.0, 4.0, 5.0)];
        let cloud = PointCloud::new(pts)
            .with_property("red", vec![0.0, 255.0])
            .unwrap()
            .with_property("green", vec![12.0, 200.0])
            .unwrap()
            // Not an integer: stays a float.
            .with_property("blue", vec![0.5, 1.0])
            .unwrap();
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
            let path = dir.path().join(format!("c-{}.ply", enc.header_name()));
            write_ply(&path, &cloud, Frame::World, enc).unwrap();
            let text = std::fs::read(&path).unwrap();
            let head = String::from_utf8_lossy(&text[..text.len().min(300)]);
            assert!(head.contains("property uchar red"), "{head}");
            assert!(head.contains("property uchar green"), "{head}");
            assert!(head.contains("property float blue"), "{head}");
            same(&cloud, &read_ply(&path, Frame::World).unwrap());
        }
    }

    #[test]
    fn voxel_frame_round_trip_and_file_values() {
        let cloud = PointCloud::new(vec![
            Frame::NefVoxel256.to_world(&Point3::new(126.0, 178.0, 170.0)),
            Point3::new(0.5, 0.25, 1.0),
        ]);
        let mut buf = Vec::new();
        write_ply_to(
            &mut buf,
            &cloud,
            Frame::NefVoxel256,
            PlyEncoding::Ascii,
            "mem",
        )
        .unwrap();
        let text = String::from_utf8(buf.clone()).unwrap();
        assert!(text.contains("comment frame nef-voxel256\n"));
        let first: Vec<f64> = text
            .lines()
            .nth(9)
            .unwrap()
            .split(' ')
            .map(|t| t.parse().unwrap())
            .collect();
        for (got, want) in first.iter().zip([126.0, 178.0, 170.0]) {
            assert!((got - want).abs() < 1e-10, "{first:?}");
        }
        for frame in Frame::ALL {
            let mut buf = Vec::new();
            write_ply_to(
                &mut buf,
                &cloud,
                frame,
                PlyEncoding::BinaryLittleEndian,
                "mem",
            )
            .unwrap();
            let back = read_ply_from(&buf[..], frame, "mem").unwrap();
            for (p, q) in cloud.points.iter().zip(&back.points) {
                assert!((p - q).norm() < 1e-12, "{frame}");
            }
        }
    }

    #[test]
    fn empty_cloud_round_trips() {
        let mut buf = Vec::new();
        write_ply_to(
            &mut buf,
            &PointCloud::default(),
            Frame::World,
            PlyEncoding::Ascii,
            "m",
        )
        .unwrap();
        assert!(
            read_ply_from(&buf[..], Frame::World, "m")
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn faces_extra_properties_and_crlf() {
        // Face element first, uchar colours, a per-vertex list, CRLF endings.
        let s = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nobj_info nothing\r\n\
                 element face 2\r\nproperty list uchar int vertex_indices\r\n\
                 element vertex 3\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                 property uchar red\r\nproperty list uchar float extra\r\nproperty int label\r\n\
                 element edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\n\
                 end_header\r\n\
                 3 0 1 2\r\n4 0 1 2 0\r\n\
                 0.5 1 2 255 2 9 9 -7\r\n1.5 0 0 0 0 3\r\n\r\n2 2 2 10 1 1 2147483647\r\n\
                 0 1\r\n";
        let c = read_str(s).unwrap();
        assert_eq!(
            c.points,
            vec![
                Point3::new(0.5, 1.0, 2.0),
                Point3::new(1.5, 0.0, 0.0),
                Point3::new(2.0, 2.0, 2.0)
            ]
        );
        assert_eq!(c.properties.len(), 2);
        assert_eq!(c.property("red"), Some(&[255.0, 0.0, 10.0][..]));
        assert_eq!(c.property("label"), Some(&[-7.0, 3.0, 2147483647.0][..]));
    }

    /// Builds a little- or big-endian binary file by hand.
    fn binary_file(big: bool) -> Vec<u8> {
        let fmt = if big {
            "binary_big_endian"
        } else {
            "binary_little_endian"
        };
        let mut b = format!(
            "ply\nformat {fmt} 1.0\nelement vertex 2\nproperty char a\nproperty int8 a8\n\
             property uchar b\nproperty short c\nproperty int16 c16\nproperty ushort d\n\
             property int e\nproperty uint32 f\nproperty float32 x\nproperty double y\n\
             property float64 z\nproperty float g\nelement face 1\n\
             property list uint8 uint vertex_indices\nend_header\n"
        )
        .into_bytes();
        macro_rules! put {
            ($v:expr) => {
                b.extend_from_slice(&if big {
                    $v.to_be_bytes()
                } else {
                    $v.to_le_bytes()
                })
            };
        }
        for i in 0..2i32 {
            let s = if i == 0 { 1 } else { -1 };
            put!(-100i8 * s as i8);
            put!(5i8);
            put!(200u8);
            put!(-30000i16 * s as i16);
            put!(7i16);
            put!(60000u16);
            put!(-2_000_000_000i32 * s);
            put!(4_000_000_000u32);
            put!(0.1f32);
            put!(0.1f64 * f64::from(i));
            put!(-3.5f64);
            put!(1e-3f32);
        }
        b.push(3);
        for v in [0u32, 1, 1] {
            put!(v);
        }
        b
    }

    #[test]
    fn binary_every_scalar_type_both_endians() {
        for big in [false, true] {
            let c = read_ply_from(&binary_file(big)[..], Frame::World, "bin.ply").unwrap();
            assert_eq!(c.len(), 2);
            assert_eq!(c.points[0], Point3::new(f64::from(0.1f32), 0.0, -3.5));
            assert_eq!(c.points[1], Point3::new(f64::from(0.1f32), 0.1, -3.5));
            let names: Vec<_> = c.properties.iter().map(|p| p.name.as_str()).collect();
            assert_eq!(names, ["a", "a8", "b", "c", "c16", "d", "e", "f", "g"]);
            assert_eq!(c.property("a"), Some(&[-100.0, 100.0][..]));
            assert_eq!(c.property("b"), Some(&[200.0, 200.0][..]));
            assert_eq!(c.property("c"), Some(&[-30000.0, 30000.0][..]));
            assert_eq!(c.property("d"), Some(&[60000.0, 60000.0][..]));
            assert_eq!(c.property("e"), Some(&[-2e9, 2e9][..]));
            assert_eq!(c.property("f"), Some(&[4e9, 4e9][..]));
            assert_eq!(c.property("g").unwrap()[0], f64::from(1e-3f32));
        }
    }

    #[test]
    fn binary_truncated_or_overlong_is_an_error() {
        let full = binary_file(false);
        let e = read_ply_from(&full[..full.len() - 2], Frame::World, "bin.ply").unwrap_err();
        assert!(matches!(e, CloudError::Parse { .. }), "{e}");
        assert!(
            e.to_string().contains("bin.ply") && e.to_string().contains("face"),
            "{e}"
        );
        let cut = full.len() - 13 - 60; // inside the second vertex
        let e = read_ply_from(&full[..cut], Frame::World, "bin.ply").unwrap_err();
        assert!(e.to_string().contains("vertex"), "{e}");
        let mut long = full.clone();
        long.push(0);
        let e = read_ply_from(&long[..], Frame::World, "bin.ply").unwrap_err();
        assert!(e.to_string().contains("after the last element"), "{e}");
    }

    #[test]
    fn ascii_types_and_aliases() {
        let s = "ply\nformat ascii 1.0\nelement vertex 1\nproperty int8 x\nproperty uint16 y\n\
                 property float32 z\nproperty uint u\nproperty short s\nend_header\n-128 65535 0.1 4294967295 -5\n";
        let c = read_str(s).unwrap();
        assert_eq!(c.points[0], Point3::new(-128.0, 65535.0, f64::from(0.1f32)));
        assert_eq!(c.property("u"), Some(&[4294967295.0][..]));
        let (line, msg) = parse_err(&s.replace("65535", "65536"));
        assert_eq!(line, Some(10));
        assert!(msg.contains("65536") && msg.contains("ushort"), "{msg}");
        parse_err(&s.replace("-128", "1.5"));
    }

    const GOOD: &str = "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\n\
                        property double y\nproperty double z\nend_header\n1 2 3\n4 5 6\n";

    #[test]
    fn malformed_headers_name_file_and_line() {
        read_str(GOOD).unwrap();
        let cases: &[(&str, Option<usize>, &str)] = &[
            (
                "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\n",
                Some(4),
                "end_header",
            ),
            ("", Some(1), "empty"),
            ("plx\n", Some(1), "first line"),
            ("ply\nformat ascii2 1.0\nend_header\n", Some(2), "ascii2"),
            ("ply\nformat ascii 2.0\nend_header\n", Some(2), "version"),
            ("ply\nelement vertex 0\nend_header\n", Some(3), "format"),
            (
                "ply\nformat ascii 1.0\nelement vertex -1\nend_header\n",
                Some(3),
                "count",
            ),
            (
                "ply\nformat ascii 1.0\nproperty float x\nend_header\n",
                Some(3),
                "before any",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty half x\nend_header\n",
                Some(4),
                "half",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float x\nend_header\n",
                Some(5),
                "twice",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty list float int x\nend_header\n",
                Some(4),
                "integer",
            ),
            (
                "ply\nformat ascii 1.0\nelemnt vertex 0\nend_header\n",
                Some(3),
                "elemnt",
            ),
            (
                "ply\nformat ascii 1.0\nelement face 0\nend_header\n",
                None,
                "element vertex",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nend_header\n",
                Some(3),
                "`z`",
            ),
        ];
        for (text, line, needle) in cases {
            let (got, msg) = parse_err(text);
            assert_eq!(got, *line, "{msg}");
            assert!(msg.contains(needle), "{msg} should mention {needle}");
        }
    }

    #[test]
    fn malformed_ascii_data_names_file_and_line() {
        let (line, msg) = parse_err(&GOOD.replace("4 5 6\n", ""));
        assert!(
            msg.contains("2 `vertex`") && msg.contains("ends early"),
            "{msg}"
        );
        assert_eq!(line, Some(8));
        let (line, msg) = parse_err(&GOOD.replace("4 5 6", "4 five 6"));
        assert_eq!(line, Some(9));
        assert!(msg.contains("`five`") && msg.contains("`y`"), "{msg}");
        let (line, msg) = parse_err(&GOOD.replace("4 5 6", "4 5"));
        assert_eq!(line, Some(9));
        assert!(msg.contains("missing") && msg.contains("`z`"), "{msg}");
        let (line, msg) = parse_err(&GOOD.replace("4 5 6", "4 5 6 7"));
        assert_eq!(line, Some(9));
        assert!(msg.contains("more values"), "{msg}");
        let (line, msg) = parse_err(&format!("{GOOD}7 8 9\n"));
        assert_eq!(line, Some(10));
        assert!(msg.contains("after the last element"), "{msg}");
        // Trailing blank lines are fine.
        read_str(&format!("{GOOD}\n  \n")).unwrap();
    }

    #[test]
    fn non_finite_points_are_rejected() {
        for bad in ["nan", "inf", "-infinity", "1e999"] {
            let e = read_str(&GOOD.replace("5", bad)).unwrap_err();
            assert!(matches!(e, CloudError::NonFinite { index: 1, .. }), "{e}");
            assert!(
                e.to_string().contains(NAME) && e.to_string().contains("point 1"),
                "{e}"
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.ply");
        let cloud = PointCloud::new(vec![Point3::origin(), Point3::new(0.0, f64::NAN, 0.0)]);
        let e = write_ply(&path, &cloud, Frame::World, PlyEncoding::Ascii).unwrap_err();
        assert!(matches!(e, CloudError::NonFinite { index: 1, .. }), "{e}");
        assert!(e.to_string().contains("out.ply"));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn missing_file_is_io_error_naming_it() {
        let e = read_ply(Path::new("/no/such/cloud.ply"), Frame::World).unwrap_err();
        assert!(matches!(e, CloudError::Io { .. }));
        assert!(e.to_string().contains("/no/such/cloud.ply"), "{e}");
    }
}
