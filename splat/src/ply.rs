//! The INRIA 3D Gaussian Splatting PLY format: one `vertex` element with `x y z nx ny nz
//! f_dc_0..2 [f_rest_0..] opacity scale_0..2 rot_0..3` (log-scales, opacity logit, rotation
//! w, x, y, z). `f_rest_*` are channel-major (`f_rest_{c·M + k−1}` is coefficient k of channel
//! c, M = (d+1)² − 1). The reader takes binary little-endian or ASCII files written by any 3DGS
//! tool: properties in any order and of any scalar type, extra properties and extra elements
//! ignored, `f_rest_*` present or absent.

use crate::gaussians::Gaussians;

/// A PLY read error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlyError {
    /// The header is malformed or lacks what 3DGS needs.
    #[error("PLY header: {0}")]
    Header(String),
    /// The body ends early or holds bad values.
    #[error("PLY data: {0}")]
    Data(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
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
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

struct Element {
    name: String,
    count: usize,
    props: Vec<(String, Scalar)>,
    /// List properties (count type, item type) make an element variable-size.
    has_list: bool,
}

/// The parsed header: where the body starts, the `format` line's format (None: no format
/// line) and the elements.
struct Header {
    body: usize,
    format: Option<String>,
    elements: Vec<Element>,
}

/// Parses the header (everything up to `end_header` and its newline).
fn parse_header(bytes: &[u8]) -> Result<Header, PlyError> {
    let header_end =
        find(bytes, b"end_header").ok_or_else(|| PlyError::Header("no end_header".into()))?;
    let mut body = header_end + b"end_header".len();
    // The header ends with a newline (\n or \r\n).
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) == Some(&b'\n') {
        body += 1;
    }
    let header = std::str::from_utf8(&bytes[..header_end])
        .map_err(|_| PlyError::Header("not UTF-8".into()))?;
    let mut lines = header.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err(PlyError::Header("does not start with `ply`".into()));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines.enumerate() {
        let lineno = i + 2;
        let parts: Vec<&str> = line.split_whitespace().collect();
        match parts.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _version] => format = Some(f.to_string()),
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count.parse().map_err(|_| {
                    PlyError::Header(format!("line {lineno}: bad element count `{count}`"))
                })?,
                props: Vec::new(),
                has_list: false,
            }),
            ["property", "list", _, _, _name] => {
                let e = elements.last_mut().ok_or_else(|| {
                    PlyError::Header(format!("line {lineno}: property before element"))
                })?;
                e.has_list = true;
            }
            ["property", ty, name] => {
                let ty = Scalar::parse(ty).ok_or_else(|| {
                    PlyError::Header(format!("line {lineno}: unknown type `{ty}`"))
                })?;
                let e = elements.last_mut().ok_or_else(|| {
                    PlyError::Header(format!("line {lineno}: property before element"))
                })?;
                e.props.push((name.to_string(), ty));
            }
            _ => {
                return Err(PlyError::Header(format!(
                    "line {lineno}: cannot parse `{line}`"
                )));
            }
        }
    }
    Ok(Header {
        body,
        format,
        elements,
    })
}

/// The `vertex` element: the first element with rows, without list properties.
fn vertex_element(elements: &[Element]) -> Result<&Element, PlyError> {
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| PlyError::Header("no `vertex` element".into()))?;
    if elements[..vi].iter().any(|e| e.count > 0) {
        return Err(PlyError::Header(
            "elements before `vertex` are not supported".into(),
        ));
    }
    let v = &elements[vi];
    if v.has_list {
        return Err(PlyError::Header(
            "list properties in `vertex` are not supported".into(),
        ));
    }
    Ok(v)
}

/// Where each Gaussian parameter sits in a vertex row, and the SH degree the `f_rest_*`
/// properties give.
struct Columns {
    xyz: [usize; 3],
    dc: [usize; 3],
    op: usize,
    sc: [usize; 3],
    rot: [usize; 4],
    rest: Vec<usize>,
    degree: u32,
    /// SH coefficients per channel beyond degree 0.
    m: usize,
}

impl Columns {
    fn of(v: &Element) -> Result<Self, PlyError> {
        let col = |name: &str| v.props.iter().position(|(n, _)| n == name);
        let need = |name: &str| {
            col(name).ok_or_else(|| PlyError::Header(format!("missing property `{name}`")))
        };
        let xyz = [need("x")?, need("y")?, need("z")?];
        let dc = [need("f_dc_0")?, need("f_dc_1")?, need("f_dc_2")?];
        let op = need("opacity")?;
        let sc = [need("scale_0")?, need("scale_1")?, need("scale_2")?];
        let rot = [
            need("rot_0")?,
            need("rot_1")?,
            need("rot_2")?,
            need("rot_3")?,
        ];
        let mut rest = Vec::new();
        while let Some(c) = col(&format!("f_rest_{}", rest.len())) {
            rest.push(c);
        }
        let n_rest = rest.len();
        let degree = (0..=4u32)
            .find(|d| 3 * ((d + 1).pow(2) - 1) as usize == n_rest)
            .ok_or_else(|| {
                PlyError::Header(format!("{n_rest} f_rest properties match no SH degree"))
            })?;
        let m = (degree as usize + 1).pow(2) - 1;
        Ok(Self {
            xyz,
            dc,
            op,
            sc,
            rot,
            rest,
            degree,
            m,
        })
    }
}

/// The vertex element `v` of a file's `bytes` whose body starts at `body`.
#[derive(Clone, Copy)]
struct VertexBody<'a> {
    bytes: &'a [u8],
    body: usize,
    v: &'a Element,
}

/// The `n` vertex rows of a little-endian binary body starting at `body`.
fn binary_rows(vb: VertexBody, rows: &mut Vec<Vec<f64>>) -> Result<(), PlyError> {
    let VertexBody { bytes, body, v } = vb;
    let n = v.count;
    let stride: usize = v.props.iter().map(|(_, t)| t.size()).sum();
    let offsets: Vec<usize> = v
        .props
        .iter()
        .scan(0, |o, (_, t)| {
            let cur = *o;
            *o += t.size();
            Some(cur)
        })
        .collect();
    let need_bytes = n
        .checked_mul(stride)
        .ok_or_else(|| PlyError::Data("size overflow".into()))?;
    if bytes.len() < body + need_bytes {
        return Err(PlyError::Data(format!(
            "file ends after {} of {n} vertices",
            (bytes.len() - body) / stride.max(1)
        )));
    }
    for r in 0..n {
        let base = body + r * stride;
        rows.push(
            v.props
                .iter()
                .zip(&offsets)
                .map(|((_, t), o)| t.read_le(&bytes[base + o..]))
                .collect(),
        );
    }
    Ok(())
}

/// The `n` vertex rows of an ASCII body starting at `body`.
fn ascii_rows(vb: VertexBody, rows: &mut Vec<Vec<f64>>) -> Result<(), PlyError> {
    let VertexBody { bytes, body, v } = vb;
    let n = v.count;
    let text = std::str::from_utf8(&bytes[body..])
        .map_err(|_| PlyError::Data("ASCII body is not UTF-8".into()))?;
    let mut it = text.lines().filter(|l| !l.trim().is_empty());
    for r in 0..n {
        let line = it
            .next()
            .ok_or_else(|| PlyError::Data(format!("file ends after {r} of {n} vertices")))?;
        let vals: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let vals = vals.map_err(|e| PlyError::Data(format!("vertex {r}: {e}")))?;
        if vals.len() != v.props.len() {
            return Err(PlyError::Data(format!(
                "vertex {r}: {} values for {} properties",
                vals.len(),
                v.props.len()
            )));
        }
        rows.push(vals);
    }
    Ok(())
}

/// The Gaussians of the vertex rows.
fn gaussians_of(rows: Vec<Vec<f64>>, c: &Columns) -> Gaussians {
    let mut g = Gaussians {
        sh_degree: c.degree,
        ..Default::default()
    };
    let m = c.m;
    for row in rows {
        let f = |k: usize| row[k] as f32;
        g.means.push(c.xyz.map(f));
        g.log_scales.push(c.sc.map(f));
        g.rotations.push(c.rot.map(f));
        g.opacity_logits.push(f(c.op));
        g.sh.extend(c.dc.map(f));
        for k in 1..=m {
            for ch in 0..3 {
                g.sh.push(f(c.rest[ch * m + k - 1]));
            }
        }
    }
    g
}

/// Reads a 3DGS PLY file's bytes.
pub fn read(bytes: &[u8]) -> Result<Gaussians, PlyError> {
    let Header {
        body,
        format,
        elements,
    } = parse_header(bytes)?;
    let format = format.ok_or_else(|| PlyError::Header("no format line".into()))?;
    let v = vertex_element(&elements)?;
    let columns = Columns::of(v)?;
    let n = v.count;
    // Every vertex takes at least one byte of the body: a header that claims more vertices than
    // the file has bytes is found out below, without reserving memory for its claim first.
    let mut rows: Vec<Vec<f64>> = Vec::with_capacity(n.min(bytes.len().saturating_sub(body)));
    let vb = VertexBody { bytes, body, v };
    match format.as_str() {
        "binary_little_endian" => binary_rows(vb, &mut rows)?,
        "ascii" => ascii_rows(vb, &mut rows)?,
        other => {
            return Err(PlyError::Header(format!(
                "format `{other}` is not supported (binary_little_endian or ascii)"
            )));
        }
    }
    Ok(gaussians_of(rows, &columns))
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Writes Gaussians as a binary little-endian 3DGS PLY (normals zero).
pub fn write(g: &Gaussians) -> Vec<u8> {
    let m = (g.sh_degree as usize + 1).pow(2) - 1;
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by mipslam\nelement vertex {}\n",
        g.len()
    );
    let mut names: Vec<String> = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    ]
    .map(String::from)
    .to_vec();
    names.extend((0..3 * m).map(|k| format!("f_rest_{k}")));
    names.extend(
        [
            "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
        ]
        .map(String::from),
    );
    for n in &names {
        header += &format!("property float {n}\n");
    }
    header += "end_header\n";
    let mut out = header.into_bytes();
    out.reserve(g.len() * names.len() * 4);
    let sl = g.sh_len();
    for i in 0..g.len() {
        let mut row: Vec<f32> = Vec::with_capacity(names.len());
        row.extend(g.means[i]);
        row.extend([0.0; 3]);
        row.extend(&g.sh[i * sl..i * sl + 3]);
        for ch in 0..3 {
            for k in 1..=m {
                row.push(g.sh[i * sl + 3 * k + ch]);
            }
        }
        row.push(g.opacity_logits[i]);
        row.extend(g.log_scales[i]);
        row.extend(g.rotations[i]);
        for v in row {
            out.extend(v.to_le_bytes());
        }
    }
    out
}
