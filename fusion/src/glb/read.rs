//! Reads the Gaussians of a `KHR_gaussian_splatting` .glb: every POINTS primitive that carries
//! the extension, in every node of the default scene (node transforms applied), from files
//! written by mipslam or by other tools. Accessors are decoded here (float, and the normalized
//! integer types the extension allows), since gltf 1.4 refuses the extension's attribute names.

use super::{EXTENSION, OPACITY, ROTATION, SCALE, sh_attribute};
use glam::{DMat3, DMat4, DQuat, DVec3};
use serde::Deserialize;
use serde_json::Value;
use splat::gaussians::Gaussians;
use std::collections::BTreeMap;

/// Why a .glb cannot be read as a Gaussian map.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The binary container is broken.
    #[error("not a valid .glb: {0}")]
    Container(String),
    /// The JSON chunk is not glTF we can read.
    #[error("glTF JSON: {0}")]
    Json(String),
    /// Structure (indices, lengths, types) is inconsistent.
    #[error("{0}")]
    Invalid(String),
    /// No Gaussians.
    #[error(
        "no mesh primitive with the KHR_gaussian_splatting extension in the scene (a plain point cloud or mesh is not a Gaussian map)"
    )]
    NoGaussians,
}

fn invalid(msg: impl Into<String>) -> ReadError {
    ReadError::Invalid(msg.into())
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Doc {
    #[serde(default)]
    accessors: Vec<AccessorJ>,
    #[serde(default)]
    buffer_views: Vec<ViewJ>,
    #[serde(default)]
    buffers: Vec<BufferJ>,
    #[serde(default)]
    meshes: Vec<MeshJ>,
    #[serde(default)]
    nodes: Vec<NodeJ>,
    #[serde(default)]
    scenes: Vec<SceneJ>,
    scene: Option<usize>,
    #[serde(default)]
    extensions_required: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct AccessorJ {
    buffer_view: Option<usize>,
    #[serde(default)]
    byte_offset: u64,
    count: u64,
    component_type: u32,
    #[serde(rename = "type")]
    type_: String,
    #[serde(default)]
    normalized: bool,
    sparse: Option<Value>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct ViewJ {
    buffer: usize,
    #[serde(default)]
    byte_offset: u64,
    byte_length: u64,
    byte_stride: Option<u64>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct BufferJ {
    byte_length: u64,
    uri: Option<String>,
}

#[derive(Debug, Deserialize)]
struct MeshJ {
    #[serde(default)]
    primitives: Vec<PrimitiveJ>,
}

#[derive(Debug, Deserialize)]
struct PrimitiveJ {
    #[serde(default)]
    attributes: BTreeMap<String, usize>,
    #[serde(default = "points_mode_default")]
    mode: u32,
    #[serde(default)]
    extensions: BTreeMap<String, Value>,
}

fn points_mode_default() -> u32 {
    4
}

#[derive(Debug, Deserialize)]
struct NodeJ {
    #[serde(default)]
    children: Vec<usize>,
    mesh: Option<usize>,
    matrix: Option<[f64; 16]>,
    translation: Option<[f64; 3]>,
    rotation: Option<[f64; 4]>,
    scale: Option<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
struct SceneJ {
    #[serde(default)]
    nodes: Vec<usize>,
    extras: Option<Value>,
}

/// The decoded file before Gaussians are assembled.
struct File<'a> {
    doc: Doc,
    bin: &'a [u8],
}

impl File<'_> {
    /// Decodes accessor `index` as `n`-component f64 elements, normalized integers mapped as
    /// glTF 2.0 §3.11 says. `allowed` lists the component types the semantic may use.
    fn read(
        &self,
        index: usize,
        what: &str,
        n: usize,
        allowed: &[u32],
    ) -> Result<Vec<f64>, ReadError> {
        let (a, v, stride, size) = self.checked_accessor(index, what, n, allowed)?;
        let count = a.count;
        let base = (v.byte_offset + a.byte_offset) as usize;
        let mut out = Vec::with_capacity(count as usize * n);
        for e in 0..count as usize {
            let at = base + e * stride as usize;
            for c in 0..n {
                let o = at + c * size as usize;
                let b = &self.bin[o..o + size as usize];
                out.push(component(b, a.component_type, a.normalized));
            }
        }
        Ok(out)
    }

    /// Accessor `index` with its bufferView, element stride and component size (bytes), once
    /// its type, component type and extent are checked against the semantic (`n` components,
    /// `allowed` component types) and the binary chunk.
    fn checked_accessor(
        &self,
        index: usize,
        what: &str,
        n: usize,
        allowed: &[u32],
    ) -> Result<(&AccessorJ, &ViewJ, u64, u64), ReadError> {
        let a = self
            .doc
            .accessors
            .get(index)
            .ok_or_else(|| invalid(format!("{what}: accessor {index} does not exist")))?;
        let want = match n {
            1 => "SCALAR",
            3 => "VEC3",
            4 => "VEC4",
            _ => unreachable!("attribute widths are 1, 3 or 4"),
        };
        if a.type_ != want {
            return Err(invalid(format!(
                "{what}: accessor {index} is {}, expected {want}",
                a.type_
            )));
        }
        if !allowed.contains(&a.component_type) {
            return Err(invalid(format!(
                "{what}: accessor {index} has componentType {}, which the extension does not allow here",
                a.component_type
            )));
        }
        if a.sparse.is_some() {
            return Err(invalid(format!(
                "{what}: sparse accessors are not supported"
            )));
        }
        let size: u64 = match a.component_type {
            5120 | 5121 => 1,
            5122 | 5123 => 2,
            5125 | 5126 => 4,
            t => return Err(invalid(format!("{what}: unknown componentType {t}"))),
        };
        let elem = size * n as u64;
        let count = a.count;
        let Some(vi) = a.buffer_view else {
            return Err(invalid(format!(
                "{what}: accessor {index} has no bufferView"
            )));
        };
        let v = self
            .doc
            .buffer_views
            .get(vi)
            .ok_or_else(|| invalid(format!("{what}: bufferView {vi} does not exist")))?;
        if v.buffer != 0 {
            return Err(invalid(format!(
                "{what}: bufferView {vi} uses buffer {}; only the .glb's own buffer 0 is read",
                v.buffer
            )));
        }
        let stride = v.byte_stride.unwrap_or(elem);
        if stride < elem {
            return Err(invalid(format!(
                "{what}: byteStride {stride} below the element size {elem}"
            )));
        }
        let span = if count == 0 {
            0
        } else {
            (count - 1)
                .checked_mul(stride)
                .and_then(|s| s.checked_add(elem))
                .and_then(|s| s.checked_add(a.byte_offset))
                .ok_or_else(|| invalid(format!("{what}: accessor {index} overflows")))?
        };
        if span > v.byte_length {
            return Err(invalid(format!(
                "{what}: accessor {index} needs {span} bytes, its bufferView {vi} has {}",
                v.byte_length
            )));
        }
        let end = v.byte_offset.checked_add(v.byte_length);
        if end.is_none_or(|e| e > self.bin.len() as u64) {
            return Err(invalid(format!(
                "{what}: bufferView {vi} reaches past the binary chunk ({} bytes); the file is truncated",
                self.bin.len()
            )));
        }
        Ok((a, v, stride, size))
    }
}

/// One component of type `component_type` from its little-endian bytes `b`, normalized
/// integers mapped to [0, 1] or [−1, 1].
fn component(b: &[u8], component_type: u32, normalized: bool) -> f64 {
    match component_type {
        5126 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        5120 => {
            let i = f64::from(b[0] as i8);
            if normalized { (i / 127.0).max(-1.0) } else { i }
        }
        5121 => {
            let i = f64::from(b[0]);
            if normalized { i / 255.0 } else { i }
        }
        5122 => {
            let i = f64::from(i16::from_le_bytes([b[0], b[1]]));
            if normalized {
                (i / 32767.0).max(-1.0)
            } else {
                i
            }
        }
        5123 => {
            let i = f64::from(u16::from_le_bytes([b[0], b[1]]));
            if normalized { i / 65535.0 } else { i }
        }
        _ => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    }
}

fn node_matrix(n: &NodeJ) -> DMat4 {
    if let Some(m) = n.matrix {
        return DMat4::from_cols_array(&m);
    }
    let t = n.translation.map_or(DVec3::ZERO, DVec3::from);
    let r = n.rotation.map_or(DQuat::IDENTITY, |q| {
        DQuat::from_xyzw(q[0], q[1], q[2], q[3]).normalize()
    });
    let s = n.scale.map_or(DVec3::ONE, DVec3::from);
    DMat4::from_scale_rotation_translation(s, r, t)
}

/// Reads the Gaussians of `bytes` (a .glb). Coordinates: the frame the file was exported from
/// when mipslam wrote it (scene `extras.mipslam.frame_to_gltf` undone), else glTF's scene frame
/// turned z-up ((x, y, z)_glTF ↦ (x, −z, y)).
pub fn read(bytes: &[u8]) -> Result<Gaussians, ReadError> {
    let glb = container(bytes)?;
    let doc = document(&glb)?;
    let bin: &[u8] = glb.bin.as_deref().unwrap_or(&[]);
    if let Some(b) = doc.buffers.first()
        && b.byte_length > bin.len() as u64
    {
        return Err(invalid(format!(
            "buffer 0 declares {} bytes, the binary chunk holds {} (truncated?)",
            b.byte_length,
            bin.len()
        )));
    }
    let file = File { doc, bin };
    let doc = &file.doc;
    let scene_index = doc.scene.unwrap_or(0);
    let scene = doc
        .scenes
        .get(scene_index)
        .ok_or_else(|| invalid(format!("scene {scene_index} does not exist")))?;
    let out_of_gltf = frame_to_gltf(scene)?.inverse();
    scene_gaussians(&file, scene, &out_of_gltf)
}

/// The GLB container of `bytes`, its header checked.
fn container(bytes: &[u8]) -> Result<gltf::binary::Glb<'_>, ReadError> {
    if bytes.len() < 20 {
        return Err(ReadError::Container(format!(
            "{} bytes is shorter than a GLB header",
            bytes.len()
        )));
    }
    if &bytes[0..4] != b"glTF" {
        return Err(ReadError::Container(
            "no 'glTF' magic (a .gltf text file is not read; export a .glb)".into(),
        ));
    }
    let version = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
    if version != 2 {
        return Err(ReadError::Container(format!(
            "GLB version {version}, expected 2"
        )));
    }
    let length = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    if length < 20 || length > bytes.len() {
        return Err(ReadError::Container(format!(
            "the header says {length} bytes, the file has {} (truncated?)",
            bytes.len()
        )));
    }
    gltf::binary::Glb::from_slice(&bytes[..length]).map_err(|e| ReadError::Container(e.to_string()))
}

/// The JSON document of `glb`, with the extensions it requires and its buffer 0 checked.
fn document(glb: &gltf::binary::Glb<'_>) -> Result<Doc, ReadError> {
    let doc: Doc = serde_json::from_slice(&glb.json).map_err(|e| ReadError::Json(e.to_string()))?;
    for r in &doc.extensions_required {
        if r != EXTENSION {
            return Err(ReadError::Json(format!(
                "the file requires extension {r}, which mipslam does not implement"
            )));
        }
    }
    if let Some(b) = doc.buffers.first()
        && b.uri.is_some()
    {
        return Err(invalid(
            "buffer 0 has a uri: only self-contained .glb files are read",
        ));
    }
    Ok(doc)
}

/// The scene's frame_to_gltf (mipslam's extras), else the z-up world's.
fn frame_to_gltf(scene: &SceneJ) -> Result<DMat4, ReadError> {
    Ok(scene
        .extras
        .as_ref()
        .and_then(|e| e.pointer("/mipslam/frame_to_gltf"))
        .map(|v| -> Result<DMat4, ReadError> {
            let a: Vec<f64> = serde_json::from_value(v.clone())
                .map_err(|e| ReadError::Json(format!("extras.mipslam.frame_to_gltf: {e}")))?;
            let a: [f64; 16] = a.try_into().map_err(|_| {
                ReadError::Json("extras.mipslam.frame_to_gltf: expected 16 numbers".into())
            })?;
            Ok(DMat4::from_cols_array(&a))
        })
        .transpose()?
        .unwrap_or(super::SourceFrame::ZUpWorld.to_gltf()))
}

/// The Gaussians of every extension primitive of the scene's node tree, mapped by
/// `out_of_gltf` out of glTF's frame.
fn scene_gaussians(
    file: &File,
    scene: &SceneJ,
    out_of_gltf: &DMat4,
) -> Result<Gaussians, ReadError> {
    let doc = &file.doc;
    // Depth-first over the scene graph, with a visited set against cycles.
    let mut out = Gaussians::default();
    let mut any = false;
    let mut visited = vec![false; doc.nodes.len()];
    let mut stack: Vec<(usize, DMat4)> = scene
        .nodes
        .iter()
        .rev()
        .map(|&n| (n, DMat4::IDENTITY))
        .collect();
    while let Some((ni, parent)) = stack.pop() {
        let node = doc
            .nodes
            .get(ni)
            .ok_or_else(|| invalid(format!("node {ni} does not exist")))?;
        if std::mem::replace(&mut visited[ni], true) {
            return Err(invalid(format!(
                "node {ni} is reached twice (the node graph is not a tree)"
            )));
        }
        let world = parent * node_matrix(node);
        if let Some(mi) = node.mesh {
            let mesh = doc
                .meshes
                .get(mi)
                .ok_or_else(|| invalid(format!("mesh {mi} does not exist")))?;
            add_mesh(file, mi, mesh, &(*out_of_gltf * world), &mut out, &mut any)?;
        }
        for &c in node.children.iter().rev() {
            stack.push((c, world));
        }
    }
    if !any {
        return Err(ReadError::NoGaussians);
    }
    Ok(out)
}

/// Adds the Gaussians of mesh `mi`'s extension primitives, mapped by `m`, to `out` (`any`:
/// whether a primitive was added before).
fn add_mesh(
    file: &File,
    mi: usize,
    mesh: &MeshJ,
    m: &DMat4,
    out: &mut Gaussians,
    any: &mut bool,
) -> Result<(), ReadError> {
    for (pi, p) in mesh.primitives.iter().enumerate() {
        if !p.extensions.contains_key(EXTENSION) {
            continue;
        }
        let what = format!("meshes[{mi}].primitives[{pi}]");
        if p.mode != 0 {
            return Err(invalid(format!(
                "{what}: mode {} (the extension requires POINTS, 0)",
                p.mode
            )));
        }
        let g = primitive(file, p, &what)?;
        let transformed = transform(g, m, &what)?;
        if *any && transformed.sh_degree != out.sh_degree {
            return Err(invalid(format!(
                "{what}: SH degree {} differs from an earlier primitive's {}",
                transformed.sh_degree, out.sh_degree
            )));
        }
        if !*any {
            out.sh_degree = transformed.sh_degree;
        }
        out.extend(&transformed);
        *any = true;
    }
    Ok(())
}

const FLOAT: u32 = 5126;

fn primitive(file: &File, p: &PrimitiveJ, what: &str) -> Result<Gaussians, ReadError> {
    let attr = |name: &str| -> Result<usize, ReadError> {
        p.attributes
            .get(name)
            .copied()
            .ok_or_else(|| invalid(format!("{what}: no {name} attribute")))
    };
    let pos = file.read(attr("POSITION")?, &format!("{what} POSITION"), 3, &[FLOAT])?;
    let n = pos.len() / 3;
    let rot = file.read(
        attr(ROTATION)?,
        &format!("{what} {ROTATION}"),
        4,
        &[FLOAT, 5120, 5122],
    )?;
    let scale = file.read(
        attr(SCALE)?,
        &format!("{what} {SCALE}"),
        3,
        &[FLOAT, 5121, 5123],
    )?;
    let opacity = file.read(
        attr(OPACITY)?,
        &format!("{what} {OPACITY}"),
        1,
        &[FLOAT, 5121, 5123],
    )?;
    let mut degree = 0;
    while degree < super::MAX_SH_DEGREE && p.attributes.contains_key(&sh_attribute(degree + 1, 0)) {
        degree += 1;
    }
    let mut coefs = Vec::new();
    for l in 0..=degree {
        for m in 0..(2 * l + 1) {
            let name = sh_attribute(l, m);
            let idx = p.attributes.get(&name).copied().ok_or_else(|| {
                invalid(format!(
                    "{what}: degree {l} is incomplete: no {name} (degrees must be complete)"
                ))
            })?;
            coefs.push(file.read(idx, &format!("{what} {name}"), 3, &[FLOAT])?);
        }
    }
    for (name, len) in [
        (ROTATION, rot.len() / 4),
        (SCALE, scale.len() / 3),
        (OPACITY, opacity.len()),
    ] {
        if len != n {
            return Err(invalid(format!(
                "{what}: {name} has {len} elements, POSITION {n}"
            )));
        }
    }
    if let Some(c) = coefs.iter().find(|c| c.len() / 3 != n) {
        return Err(invalid(format!(
            "{what}: an SH attribute has {} elements, POSITION {n}",
            c.len() / 3
        )));
    }
    let mut g = Gaussians {
        sh_degree: degree,
        ..Default::default()
    };
    for i in 0..n {
        let q = [rot[4 * i + 3], rot[4 * i], rot[4 * i + 1], rot[4 * i + 2]];
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm > 0.0 && norm.is_finite()) {
            return Err(invalid(format!(
                "{what}: Gaussian {i} has a zero or non-finite rotation"
            )));
        }
        let s = [scale[3 * i], scale[3 * i + 1], scale[3 * i + 2]];
        if s.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
            return Err(invalid(format!(
                "{what}: Gaussian {i} has a negative or non-finite scale"
            )));
        }
        let a = opacity[i];
        if !(0.0..=1.0).contains(&a) {
            return Err(invalid(format!(
                "{what}: Gaussian {i} has opacity {a} outside [0, 1]"
            )));
        }
        let p3 = [pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]];
        if p3.iter().any(|x| !x.is_finite()) {
            return Err(invalid(format!(
                "{what}: Gaussian {i} has a non-finite position"
            )));
        }
        g.means.push(p3.map(|x| x as f32));
        // A zero scale (a flat splat) becomes the smallest log-scale an f32 holds.
        g.log_scales.push(s.map(|x| (x.ln() as f32).max(-80.0)));
        g.rotations.push(q.map(|x| (x / norm) as f32));
        // The logit of the opacity, clamped away from ±∞.
        let a = a.clamp(1e-7, 1.0 - 1e-7);
        g.opacity_logits.push((a / (1.0 - a)).ln() as f32);
        for c in &coefs {
            for ch in 0..3 {
                let v = c[3 * i + ch];
                if !v.is_finite() {
                    return Err(invalid(format!(
                        "{what}: Gaussian {i} has a non-finite SH coefficient"
                    )));
                }
                g.sh.push(v as f32);
            }
        }
    }
    Ok(g)
}

/// Applies a similarity `m` (rotation, uniform positive scale, translation) to `g`; exact when
/// `m` is the identity.
fn transform(mut g: Gaussians, m: &DMat4, what: &str) -> Result<Gaussians, ReadError> {
    if *m == DMat4::IDENTITY {
        return Ok(g);
    }
    let a = DMat3::from_mat4(*m);
    let det = a.determinant();
    if !(det > 0.0 && det.is_finite()) {
        return Err(invalid(format!(
            "{what}: its node transform mirrors or collapses space"
        )));
    }
    let s = det.cbrt();
    let r = a * (1.0 / s);
    if (r.transpose() * r - DMat3::IDENTITY)
        .to_cols_array()
        .iter()
        .any(|x| x.abs() > 1e-4)
    {
        return Err(invalid(format!(
            "{what}: its node transform has a non-uniform scale or shear, which a Gaussian's rotation and scale cannot express"
        )));
    }
    if g.sh_degree > 0
        && (r - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .any(|x| x.abs() > 1e-12)
    {
        return Err(invalid(format!(
            "{what}: rotating SH of degree {} by its node transform is not implemented",
            g.sh_degree
        )));
    }
    let q = DQuat::from_mat3(&r).normalize();
    let ls = s.ln();
    for i in 0..g.len() {
        let p = m.transform_point3(DVec3::from(g.means[i].map(f64::from)));
        g.means[i] = p.to_array().map(|x| x as f32);
        let [w, x, y, z] = g.rotations[i].map(f64::from);
        let qr = q * DQuat::from_xyzw(x, y, z, w);
        g.rotations[i] = [qr.w, qr.x, qr.y, qr.z].map(|v| v as f32);
        g.log_scales[i] = g.log_scales[i].map(|v| (f64::from(v) + ls) as f32);
    }
    Ok(g)
}
