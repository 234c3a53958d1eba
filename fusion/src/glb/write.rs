//! Writes a [`MapScene`] as one binary glTF (.glb) with one buffer.
//!
//! Everything is built from `gltf::json`'s types. Two things those types cannot express are added
//! to their serialised JSON afterwards, by key: the `KHR_gaussian_splatting:*` attribute names
//! (gltf 1.4's `Semantic` knows only the core names) and the primitive's extension object.

use super::{COLOR_SPACE, EXTENSION, OPACITY, ROTATION, SCALE, SourceFrame, sh_attribute};
use datasets_synth::camera::Intrinsics;
use glam::{DMat4, DVec3};
use gltf::json::{
    self, Accessor, Index, Root, Value,
    accessor::{ComponentType, GenericComponentType, Type},
    buffer::{Target, View},
    camera,
    material::{AlphaMode, PbrBaseColorFactor, PbrMetallicRoughness, StrengthFactor},
    mesh::{Mode, Primitive, Semantic},
    validation::{Checked, USize64},
};
use splat::gaussians::Gaussians;
use std::collections::BTreeMap;

/// A polyline (a trajectory).
#[derive(Debug, Clone)]
pub struct Polyline {
    /// Node and mesh name.
    pub name: String,
    /// Vertices in the scene's frame.
    pub points: Vec<[f64; 3]>,
    /// Linear RGBA colour.
    pub color: [f32; 4],
}

/// A keyframe camera.
#[derive(Debug, Clone)]
pub struct KeyframeCamera {
    /// Node name.
    pub name: String,
    /// Frame index in the sequence.
    pub frame: usize,
    /// Camera-to-frame pose (OpenCV camera axes).
    pub c2w: DMat4,
    /// Intrinsics (written as a perspective camera and, exactly, in `extras`).
    pub intrinsics: Intrinsics,
}

/// What a marker stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkerKind {
    /// A base station (physical anchor).
    BaseStation,
    /// A virtual anchor (a base station mirrored in walls).
    VirtualAnchor,
}

/// A named point (a base station or a virtual anchor).
#[derive(Debug, Clone)]
pub struct Marker {
    /// Node name.
    pub name: String,
    /// What it is.
    pub kind: MarkerKind,
    /// Position in the scene's frame.
    pub position: [f64; 3],
    /// Written as the node's `extras` (existence, visible frames, ...).
    pub extras: Value,
}

/// A planar quad (a reflecting wall).
#[derive(Debug, Clone)]
pub struct Wall {
    /// Node name.
    pub name: String,
    /// Corners in order around the quad.
    pub corners: [[f64; 3]; 4],
    /// Written as the node's `extras`.
    pub extras: Value,
}

/// Everything a map file holds.
#[derive(Debug, Clone)]
pub struct MapScene {
    /// The Gaussians (in `frame`).
    pub gaussians: Gaussians,
    /// Their frame (and that of everything else here).
    pub frame: SourceFrame,
    /// Trajectories (estimate, ground truth, ...).
    pub polylines: Vec<Polyline>,
    /// Keyframe cameras.
    pub cameras: Vec<KeyframeCamera>,
    /// Base stations and virtual anchors.
    pub markers: Vec<Marker>,
    /// Reflecting walls.
    pub walls: Vec<Wall>,
    /// Merged into the scene's `extras.mipslam` (protocol, metrics, run).
    pub extras: serde_json::Map<String, Value>,
}

/// Why a map cannot be exported.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// Nothing to export.
    #[error("the map has no Gaussians (after --min-opacity / --max-gaussians)")]
    Empty,
    /// A Gaussian holds NaN or infinity.
    #[error("Gaussian {index} has a non-finite {what}; refusing to export a broken map")]
    NonFinite {
        /// Which Gaussian.
        index: usize,
        /// Which field.
        what: &'static str,
    },
    /// The SH degree is beyond the extension.
    #[error("SH degree {0} is beyond the extension's 3")]
    ShDegree(u32),
    /// A count does not fit glTF's 32-bit fields.
    #[error("{0} exceeds glTF's 32-bit lengths")]
    TooLarge(&'static str),
    /// Serialisation failed.
    #[error("glTF serialisation: {0}")]
    Json(String),
}

fn sigmoid(x: f32) -> f32 {
    (1.0 / (1.0 + (-f64::from(x)).exp())) as f32
}

/// The Gaussians kept by `--min-opacity A` and `--max-gaussians N`: opacity ≥ A, then the N of
/// highest opacity × projected size (opacity · the product of the two largest scales), ties by
/// index; the kept ones stay in their original order.
pub fn select(g: &Gaussians, min_opacity: f32, max_gaussians: Option<usize>) -> Gaussians {
    let mut keep: Vec<bool> = g
        .opacity_logits
        .iter()
        .map(|&l| sigmoid(l) >= min_opacity)
        .collect();
    if let Some(n) = max_gaussians {
        let mut ranked: Vec<(f64, usize)> = (0..g.len())
            .filter(|&i| keep[i])
            .map(|i| {
                let mut s = g.log_scales[i].map(f64::from);
                s.sort_by(|a, b| b.total_cmp(a));
                (
                    f64::from(sigmoid(g.opacity_logits[i])) * (s[0] + s[1]).exp(),
                    i,
                )
            })
            .collect();
        if ranked.len() > n {
            ranked.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            for &(_, i) in &ranked[n..] {
                keep[i] = false;
            }
        }
    }
    g.select(&keep)
}

/// The binary chunk under construction and the views/accessors into it.
struct Bin<'r> {
    root: &'r mut Root,
    data: Vec<u8>,
}

impl Bin<'_> {
    fn view(&mut self, bytes: &[u8], target: Option<Target>) -> Index<View> {
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
        let offset = self.data.len();
        self.data.extend_from_slice(bytes);
        self.root.push(View {
            buffer: Index::new(0),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    /// An accessor over f32 values, `ty`'s component count per element; min/max per component
    /// when `bounds`.
    fn floats(&mut self, name: &str, values: &[f32], ty: Type, bounds: bool) -> Index<Accessor> {
        let n = ty.multiplicity();
        let count = values.len() / n;
        let (min, max) = if bounds {
            let mut lo = vec![f32::INFINITY; n];
            let mut hi = vec![f32::NEG_INFINITY; n];
            for e in values.chunks_exact(n) {
                for c in 0..n {
                    lo[c] = lo[c].min(e[c]);
                    hi[c] = hi[c].max(e[c]);
                }
            }
            (Some(json_floats(&lo)), Some(json_floats(&hi)))
        } else {
            (None, None)
        };
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(Target::ArrayBuffer));
        self.root.push(Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64(count as u64),
            component_type: Checked::Valid(GenericComponentType(ComponentType::F32)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(ty),
            min,
            max,
            name: Some(name.to_owned()),
            normalized: false,
            sparse: None,
        })
    }

    fn indices(&mut self, name: &str, values: &[u16]) -> Index<Accessor> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(Target::ElementArrayBuffer));
        self.root.push(Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64(values.len() as u64),
            component_type: Checked::Valid(GenericComponentType(ComponentType::U16)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(Type::Scalar),
            min: None,
            max: None,
            name: Some(name.to_owned()),
            normalized: false,
            sparse: None,
        })
    }
}

fn json_floats(v: &[f32]) -> Value {
    Value::Array(v.iter().map(|&x| Value::from(f64::from(x))).collect())
}

fn raw(v: &Value) -> Result<json::Extras, WriteError> {
    serde_json::value::to_raw_value(v)
        .map(Some)
        .map_err(|e| WriteError::Json(e.to_string()))
}

fn f32s(p: &[f64; 3]) -> [f32; 3] {
    p.map(|x| x as f32)
}

fn column_major(m: &DMat4) -> [f32; 16] {
    m.to_cols_array().map(|x| x as f32)
}

fn material(root: &mut Root, name: &str, color: [f32; 4]) -> Index<json::Material> {
    root.push(json::Material {
        name: Some(name.to_owned()),
        alpha_mode: Checked::Valid(if color[3] < 1.0 {
            AlphaMode::Blend
        } else {
            AlphaMode::Opaque
        }),
        double_sided: true,
        pbr_metallic_roughness: PbrMetallicRoughness {
            base_color_factor: PbrBaseColorFactor(color),
            metallic_factor: StrengthFactor(0.0),
            roughness_factor: StrengthFactor(1.0),
            ..Default::default()
        },
        ..Default::default()
    })
}

fn primitive(
    position: Index<Accessor>,
    mode: Mode,
    indices: Option<Index<Accessor>>,
    material: Option<Index<json::Material>>,
) -> Primitive {
    let mut attributes = BTreeMap::new();
    attributes.insert(Checked::Valid(Semantic::Positions), position);
    Primitive {
        attributes,
        extensions: None,
        extras: Default::default(),
        indices,
        material,
        mode: Checked::Valid(mode),
        targets: None,
    }
}

fn mesh(root: &mut Root, name: &str, p: Primitive) -> Index<json::Mesh> {
    root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some(name.to_owned()),
        primitives: vec![p],
        weights: None,
    })
}

fn node(name: &str) -> json::Node {
    json::Node {
        name: Some(name.to_owned()),
        ..Default::default()
    }
}

/// Checks that every value the file will hold is finite.
fn check(g: &Gaussians) -> Result<(), WriteError> {
    if g.is_empty() {
        return Err(WriteError::Empty);
    }
    if g.sh_degree > super::MAX_SH_DEGREE {
        return Err(WriteError::ShDegree(g.sh_degree));
    }
    let per = g.sh_len();
    for i in 0..g.len() {
        let bad = |what| WriteError::NonFinite { index: i, what };
        if !g.means[i].iter().all(|x| x.is_finite()) {
            return Err(bad("mean"));
        }
        if !g.log_scales[i]
            .iter()
            .all(|x| x.is_finite() && x.exp().is_finite())
        {
            return Err(bad("scale"));
        }
        let q = g.rotations[i];
        if !q.iter().all(|x| x.is_finite()) || q.iter().all(|&x| x == 0.0) {
            return Err(bad("rotation"));
        }
        if !g.opacity_logits[i].is_finite() {
            return Err(bad("opacity"));
        }
        if !g.sh[i * per..(i + 1) * per].iter().all(|x| x.is_finite()) {
            return Err(bad("colour"));
        }
    }
    Ok(())
}

/// The Gaussians' primitive: core attributes through the typed API, the extension's attribute
/// accessors returned for [`write`] to add by name.
fn gaussian_primitive(bin: &mut Bin, g: &Gaussians) -> (Primitive, Vec<(String, Index<Accessor>)>) {
    let n = g.len();
    let means: Vec<f32> = g.means.iter().flatten().copied().collect();
    let mut rot = Vec::with_capacity(4 * n);
    for q in &g.rotations {
        let q = q.map(f64::from);
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        // Ours: w x y z; glTF: x y z w.
        rot.extend([q[1], q[2], q[3], q[0]].map(|x| (x / norm) as f32));
    }
    let scale: Vec<f32> = g
        .log_scales
        .iter()
        .flatten()
        .map(|&s| f64::from(s).exp() as f32)
        .collect();
    let opacity: Vec<f32> = g.opacity_logits.iter().map(|&l| sigmoid(l)).collect();
    let per = g.sh_len();
    let mut color = Vec::with_capacity(4 * n);
    for i in 0..n {
        let c = g.color(i);
        color.extend(c.map(|x| x.clamp(0.0, 1.0) as f32));
        color.push(opacity[i]);
    }
    let position = bin.floats("gaussians/POSITION", &means, Type::Vec3, true);
    let color0 = bin.floats("gaussians/COLOR_0", &color, Type::Vec4, false);
    let mut extension = vec![
        (
            ROTATION.to_owned(),
            bin.floats("gaussians/ROTATION", &rot, Type::Vec4, false),
        ),
        (
            SCALE.to_owned(),
            bin.floats("gaussians/SCALE", &scale, Type::Vec3, false),
        ),
        (
            OPACITY.to_owned(),
            bin.floats("gaussians/OPACITY", &opacity, Type::Scalar, false),
        ),
    ];
    for l in 0..=g.sh_degree {
        for m in 0..(2 * l + 1) {
            let k = (l * l + m) as usize;
            let values: Vec<f32> = (0..n)
                .flat_map(|i| g.sh[i * per + 3 * k..i * per + 3 * k + 3].iter().copied())
                .collect();
            let name = sh_attribute(l, m);
            let acc = bin.floats(
                &format!("gaussians/SH_DEGREE_{l}_COEF_{m}"),
                &values,
                Type::Vec3,
                false,
            );
            extension.push((name, acc));
        }
    }
    let mut p = primitive(position, Mode::Points, None, None);
    p.attributes
        .insert(Checked::Valid(Semantic::Colors(0)), color0);
    (p, extension)
}

fn camera_node(root: &mut Root, c: &KeyframeCamera) -> Result<json::Node, WriteError> {
    let k = &c.intrinsics;
    let cam = root.push(json::Camera {
        name: Some(c.name.clone()),
        orthographic: None,
        perspective: Some(camera::Perspective {
            aspect_ratio: Some((f64::from(k.width) / f64::from(k.height)) as f32),
            yfov: (2.0 * (f64::from(k.height) / (2.0 * k.fy)).atan()) as f32,
            zfar: Some(100.0),
            znear: 0.01,
            extensions: None,
            extras: Default::default(),
        }),
        type_: Checked::Valid(camera::Type::Perspective),
        extensions: None,
        extras: raw(&serde_json::json!({
            "width": k.width, "height": k.height,
            "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
            "convention": "pixel centres at integer coordinates; fx, fy, cx, cy in pixels",
        }))?,
    });
    let mut n = node(&c.name);
    n.camera = Some(cam);
    n.matrix = Some(column_major(&(c.c2w * super::opencv_to_gltf_camera())));
    n.extras = raw(&serde_json::json!({ "frame": c.frame }))?;
    Ok(n)
}

/// Encodes `scene` as .glb bytes.
pub fn write(scene: &MapScene) -> Result<Vec<u8>, WriteError> {
    let g = &scene.gaussians;
    check(g)?;
    if g.len() > u32::MAX as usize / 64 {
        return Err(WriteError::TooLarge("the Gaussian count"));
    }
    let mut root = Root {
        asset: json::Asset {
            generator: Some(format!("mipslam {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        extensions_used: vec![EXTENSION.to_owned()],
        ..Default::default()
    };
    let mut bin = Bin {
        root: &mut root,
        data: Vec::new(),
    };
    let (gp, extension_attributes) = gaussian_primitive(&mut bin, g);
    let accessors = SceneAccessors::write(&mut bin, scene);
    let data = std::mem::take(&mut bin.data);
    drop(bin);

    let gaussian_mesh = mesh(&mut root, "gaussians", gp);
    let mut gn = node("gaussians");
    gn.mesh = Some(gaussian_mesh);
    let mut children = vec![root.push(gn)];
    accessors.push_nodes(&mut root, scene, &mut children)?;
    push_scene(&mut root, scene, children, data.len())?;
    let value = gltf_json(&root, gaussian_mesh, extension_attributes)?;
    let text = serde_json::to_vec(&value).map_err(|e| WriteError::Json(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: text.into(),
        bin: Some(data.into()),
    };
    glb.to_vec().map_err(|e| WriteError::Json(e.to_string()))
}

/// The accessors of the scene's polylines, walls and markers in the binary chunk.
struct SceneAccessors<'s> {
    lines: Vec<(&'s Polyline, Index<Accessor>)>,
    walls: Vec<(&'s Wall, Index<Accessor>, Index<Accessor>)>,
    /// The one point every marker's mesh draws (None without markers).
    marker_position: Option<Index<Accessor>>,
}

impl<'s> SceneAccessors<'s> {
    /// Writes the vertices (and the walls' indices) into `bin`.
    fn write(bin: &mut Bin, scene: &'s MapScene) -> Self {
        let mut lines = Vec::new();
        for pl in scene.polylines.iter().filter(|p| p.points.len() >= 2) {
            let v: Vec<f32> = pl.points.iter().flat_map(f32s).collect();
            let pos = bin.floats(&format!("{}/POSITION", pl.name), &v, Type::Vec3, true);
            lines.push((pl, pos));
        }
        let mut walls = Vec::new();
        for w in &scene.walls {
            let v: Vec<f32> = w.corners.iter().flat_map(f32s).collect();
            let pos = bin.floats(&format!("{}/POSITION", w.name), &v, Type::Vec3, true);
            let idx = bin.indices(&format!("{}/indices", w.name), &[0, 1, 2, 0, 2, 3]);
            walls.push((w, pos, idx));
        }
        let marker_position = if scene.markers.is_empty() {
            None
        } else {
            Some(bin.floats("marker/POSITION", &[0.0; 3], Type::Vec3, true))
        };
        Self {
            lines,
            walls,
            marker_position,
        }
    }

    /// The nodes of the polylines, the cameras, the markers and the walls, in that order,
    /// into `children`.
    fn push_nodes(
        self,
        root: &mut Root,
        scene: &MapScene,
        children: &mut Vec<Index<json::Node>>,
    ) -> Result<(), WriteError> {
        for (pl, pos) in self.lines {
            let mat = material(root, &pl.name, pl.color);
            let m = mesh(
                root,
                &pl.name,
                primitive(pos, Mode::LineStrip, None, Some(mat)),
            );
            let mut n = node(&pl.name);
            n.mesh = Some(m);
            children.push(root.push(n));
        }
        for c in &scene.cameras {
            let n = camera_node(root, c)?;
            children.push(root.push(n));
        }
        if let Some(pos) = self.marker_position {
            push_markers(root, &scene.markers, pos, children)?;
        }
        if !self.walls.is_empty() {
            let mat = material(root, "wall", [0.95, 0.6, 0.2, 0.35]);
            for (w, pos, idx) in self.walls {
                let m = mesh(
                    root,
                    &w.name,
                    primitive(pos, Mode::Triangles, Some(idx), Some(mat)),
                );
                let mut n = node(&w.name);
                n.mesh = Some(m);
                n.extras = raw(&w.extras)?;
                children.push(root.push(n));
            }
        }
        Ok(())
    }
}

/// A node per marker (one mesh per kind, drawing the point `pos`), into `children`.
fn push_markers(
    root: &mut Root,
    markers: &[Marker],
    pos: Index<Accessor>,
    children: &mut Vec<Index<json::Node>>,
) -> Result<(), WriteError> {
    let mut meshes = BTreeMap::new();
    for m in markers {
        let (label, color) = match m.kind {
            MarkerKind::BaseStation => ("base-station", [1.0, 0.1, 0.1, 1.0]),
            MarkerKind::VirtualAnchor => ("virtual-anchor", [0.1, 0.3, 1.0, 1.0]),
        };
        let mesh_index = *meshes.entry(label).or_insert_with(|| {
            let mat = material(root, label, color);
            mesh(root, label, primitive(pos, Mode::Points, None, Some(mat)))
        });
        let mut n = node(&m.name);
        n.mesh = Some(mesh_index);
        n.translation = Some(f32s(&m.position));
        let mut extras = m.extras.clone();
        if let Value::Object(o) = &mut extras {
            o.insert("kind".into(), Value::from(label));
        }
        n.extras = raw(&extras)?;
        children.push(root.push(n));
    }
    Ok(())
}

/// The top node (the source frame to glTF's) over `children`, the scene with the file's
/// metadata, and the buffer of `data_len` bytes.
fn push_scene(
    root: &mut Root,
    scene: &MapScene,
    children: Vec<Index<json::Node>>,
    data_len: usize,
) -> Result<(), WriteError> {
    let g = &scene.gaussians;
    let to_gltf = scene.frame.to_gltf();
    let mut top = node("mipslam");
    top.matrix = Some(column_major(&to_gltf));
    top.children = Some(children);
    let top = root.push(top);
    let mut meta = scene.extras.clone();
    meta.insert("format".into(), Value::from("mipslam-glb-1"));
    meta.insert("frame".into(), Value::from(scene.frame.describe()));
    meta.insert("frame_to_gltf".into(), json_floats(&column_major(&to_gltf)));
    meta.insert("gaussians".into(), Value::from(g.len()));
    meta.insert("sh_degree".into(), Value::from(g.sh_degree));
    let scene_index = root.push(json::Scene {
        extensions: None,
        extras: raw(&serde_json::json!({ "mipslam": meta }))?,
        name: Some("mipslam map".into()),
        nodes: vec![top],
    });
    root.scene = Some(scene_index);
    let len = u32::try_from(data_len).map_err(|_| WriteError::TooLarge("the buffer"))?;
    root.push(json::Buffer {
        byte_length: USize64(u64::from(len)),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    Ok(())
}

/// The glTF JSON of `root` with what its types cannot express added by key: the Gaussians'
/// extension attributes and the primitive's extension object.
fn gltf_json(
    root: &Root,
    gaussian_mesh: Index<json::Mesh>,
    extension_attributes: Vec<(String, Index<Accessor>)>,
) -> Result<Value, WriteError> {
    let mut value = json::serialize::to_value(root).map_err(|e| WriteError::Json(e.to_string()))?;
    let prim = &mut value["meshes"][gaussian_mesh.value()]["primitives"][0];
    let Some(attributes) = prim["attributes"].as_object_mut() else {
        return Err(WriteError::Json(
            "the Gaussians' primitive has no attributes".into(),
        ));
    };
    for (name, acc) in extension_attributes {
        attributes.insert(name, Value::from(acc.value()));
    }
    prim["extensions"] = serde_json::json!({
        EXTENSION: {
            "kernel": "ellipse",
            "colorSpace": COLOR_SPACE,
            "projection": "perspective",
            "sortingMethod": "cameraDistance",
        }
    });
    Ok(value)
}

/// The corners of the rectangle of plane (unit `normal`, point `centroid`) that covers `points`
/// (projected onto it) between their `lo` and `1 − lo` quantiles along two in-plane axes.
pub fn plane_quad(
    normal: [f64; 3],
    centroid: [f64; 3],
    points: &[[f64; 3]],
    lo: f64,
) -> [[f64; 3]; 4] {
    let n = DVec3::from(normal).normalize();
    let c = DVec3::from(centroid);
    let helper = if n.z.abs() < 0.9 { DVec3::Z } else { DVec3::X };
    let u = helper.cross(n).normalize();
    let v = n.cross(u);
    let mut a: Vec<f64> = points
        .iter()
        .map(|p| (DVec3::from(*p) - c).dot(u))
        .collect();
    let mut b: Vec<f64> = points
        .iter()
        .map(|p| (DVec3::from(*p) - c).dot(v))
        .collect();
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let q = |s: &[f64], f: f64| -> f64 {
        if s.is_empty() {
            return if f < 0.5 { -0.5 } else { 0.5 };
        }
        s[((s.len() - 1) as f64 * f).round() as usize]
    };
    let (a0, a1, b0, b1) = (q(&a, lo), q(&a, 1.0 - lo), q(&b, lo), q(&b, 1.0 - lo));
    [(a0, b0), (a1, b0), (a1, b1), (a0, b1)].map(|(x, y)| (c + u * x + v * y).to_array())
}
