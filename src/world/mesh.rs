//! Triangle meshes: loading glTF 2.0 (`.glb`, `.gltf`) and OBJ files, and writing binary glTF
//! (the venue render meshes the editor draws).
//!
//! aerodm is z-up; glTF is y-up (its spec), so loading maps glTF `(x, y, z)` to `(x, −z, y)` and
//! writing does the inverse. OBJ has no convention; it is read as z-up unless told otherwise.

use std::path::Path;

use nalgebra::Vector3;

use crate::base::axes::z_up_to_y_up;

/// Triangles: vertices and index triples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions (m, z-up).
    pub vertices: Vec<Vector3<f64>>,
    /// Triangles as vertex index triples (counter-clockwise seen from outside).
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Appends another mesh.
    pub fn append(&mut self, other: &TriangleMesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    /// The mesh with every vertex within `tol` (m) of an earlier kept one merged into it, and
    /// the triangles that collapse (two corners merged) dropped. Meshes exported face by face
    /// repeat each corner, often with rounding differences (an OBJ's printed digits, glTF's
    /// `f32`), and are closed only once welded. `tol = 0` merges identical positions only.
    pub fn welded(&self, tol: f64) -> TriangleMesh {
        use std::collections::HashMap;
        let tol = if tol.is_finite() { tol.max(0.0) } else { 0.0 };
        let cell = |v: &Vector3<f64>| -> [i64; 3] {
            if tol == 0.0 {
                [v.x.to_bits() as i64, v.y.to_bits() as i64, v.z.to_bits() as i64]
            } else {
                [(v.x / tol).floor() as i64, (v.y / tol).floor() as i64, (v.z / tol).floor() as i64]
            }
        };
        let reach: i64 = if tol == 0.0 { 0 } else { 1 };
        let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        let mut vertices: Vec<Vector3<f64>> = Vec::new();
        let remap: Vec<u32> = self
            .vertices
            .iter()
            .map(|v| {
                let c = cell(v);
                for dx in -reach..=reach {
                    for dy in -reach..=reach {
                        for dz in -reach..=reach {
                            let near = [c[0].wrapping_add(dx), c[1].wrapping_add(dy), c[2].wrapping_add(dz)];
                            if let Some(k) = grid.get(&near).and_then(|list| {
                                list.iter().copied().find(|&k| (vertices[k as usize] - v).norm() <= tol)
                            }) {
                                return k;
                            }
                        }
                    }
                }
                let k = vertices.len() as u32;
                vertices.push(*v);
                grid.entry(c).or_default().push(k);
                k
            })
            .collect();
        let triangles = self
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        TriangleMesh { vertices, triangles }
    }

    /// The connected parts: the triangles of each, by index (triangles sharing a vertex are
    /// connected).
    pub fn components(&self) -> Vec<Vec<usize>> {
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn root(parent: &mut [u32], mut i: u32) -> u32 {
            while parent[i as usize] != i {
                parent[i as usize] = parent[parent[i as usize] as usize];
                i = parent[i as usize];
            }
            i
        }
        for t in &self.triangles {
            let a = root(&mut parent, t[0]);
            for &v in &t[1..] {
                let b = root(&mut parent, v);
                parent[b as usize] = a;
            }
        }
        let mut parts: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
        for (k, t) in self.triangles.iter().enumerate() {
            parts.entry(root(&mut parent, t[0])).or_default().push(k);
        }
        parts.into_values().collect()
    }

    /// The mesh of the triangles `tris` (their vertices renumbered).
    pub fn subset(&self, tris: &[usize]) -> TriangleMesh {
        let mut index = std::collections::HashMap::new();
        let mut out = TriangleMesh::default();
        for &k in tris {
            let t = self.triangles[k].map(|i| {
                *index.entry(i).or_insert_with(|| {
                    out.vertices.push(self.vertices[i as usize]);
                    out.vertices.len() as u32 - 1
                })
            });
            out.triangles.push(t);
        }
        out
    }

    /// Whether every edge is shared by exactly two triangles in opposite directions (a closed,
    /// consistently oriented 2-manifold), after merging vertices at identical positions.
    pub fn is_closed_manifold(&self) -> bool {
        use std::collections::HashMap;
        let mut id: HashMap<[u64; 3], u32> = HashMap::new();
        let canon: Vec<u32> = self
            .vertices
            .iter()
            .map(|v| {
                let key = [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
                let n = id.len() as u32;
                *id.entry(key).or_insert(n)
            })
            .collect();
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &self.triangles {
            let c = [canon[t[0] as usize], canon[t[1] as usize], canon[t[2] as usize]];
            if c[0] == c[1] || c[1] == c[2] || c[0] == c[2] {
                return false;
            }
            for k in 0..3 {
                let (a, b) = (c[k], c[(k + 1) % 3]);
                *edges.entry((a, b)).or_insert(0) += 1;
            }
        }
        !edges.is_empty() && edges.iter().all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
    }
}

/// Why a mesh file could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// Unknown extension.
    #[error("unsupported mesh format (expected .glb, .gltf or .obj)")]
    Format,
    /// The file is missing or unreadable or corrupt.
    #[error("{0}")]
    Read(String),
    /// No triangles.
    #[error("the mesh has no triangles")]
    Empty,
}

/// The largest mesh file (or glTF buffer file) read: 1 GiB.
pub const MAX_MESH_BYTES: u64 = 1 << 30;
/// The most vertices (and the most triangles) a mesh may have: 16 M, about 1 GiB once welded
/// and built into a collision mesh.
pub const MAX_MESH_ELEMENTS: usize = 1 << 24;

/// Loads every triangle of a mesh file (all meshes of all nodes of a glTF scene, with their
/// node transforms), in z-up coordinates. `z_up` overrides the file convention. Sizes are
/// bounded before they are allocated ([`MAX_MESH_BYTES`], [`MAX_MESH_ELEMENTS`]), and a
/// triangle that names a vertex the mesh does not have is an error, not dropped.
pub fn load_mesh(path: &Path, z_up: Option<bool>) -> Result<TriangleMesh, MeshError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let mesh = match ext.as_deref() {
        Some("glb") | Some("gltf") => load_gltf(path, z_up.unwrap_or(false))?,
        Some("obj") => load_obj(path, z_up.unwrap_or(true))?,
        _ => return Err(MeshError::Format),
    };
    let n = mesh.vertices.len();
    if let Some((k, t)) = mesh.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&i| i as usize >= n)) {
        return Err(MeshError::Read(format!(
            "triangle {k} names vertex {}, but the mesh has {n} vertices",
            t.iter().max().unwrap_or(&0)
        )));
    }
    if mesh.triangles.is_empty() {
        return Err(MeshError::Empty);
    }
    if mesh.vertices.iter().any(|v| !v.iter().all(|c| c.is_finite())) {
        return Err(MeshError::Read("a vertex position is not finite".into()));
    }
    Ok(mesh)
}

/// The bytes of a regular file of at most [`MAX_MESH_BYTES`] (1 GiB).
fn read_bounded(path: &Path) -> Result<Vec<u8>, MeshError> {
    crate::io::read_bounded(path, MAX_MESH_BYTES, "a mesh").map_err(|e| MeshError::Read(e.to_string()))
}

fn too_many(what: &str, n: usize) -> MeshError {
    MeshError::Read(format!("{n} {what}; the most a mesh may have is {MAX_MESH_ELEMENTS}"))
}

fn y_up_to_z_up(p: [f32; 3]) -> Vector3<f64> {
    crate::base::axes::y_up_to_z_up(&Vector3::from(p).cast())
}

/// Refuses a primitive whose `POSITION` names an accessor the file does not have: gltf-json
/// 1.4's validation indexes the accessors with it unchecked (and panics) before its own index
/// check runs. Anything else is left to gltf's parser.
fn check_position_accessors(bytes: &[u8]) -> Result<(), MeshError> {
    let json: &[u8] = if bytes.starts_with(b"glTF") {
        match gltf::binary::Glb::from_slice(bytes) {
            Ok(glb) => return check_position_json(&glb.json),
            Err(_) => return Ok(()),
        }
    } else {
        bytes
    };
    check_position_json(json)
}

fn check_position_json(json: &[u8]) -> Result<(), MeshError> {
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(json) else { return Ok(()) };
    let accessors = v.get("accessors").and_then(|a| a.as_array()).map_or(0, Vec::len);
    let meshes = v.get("meshes").and_then(|m| m.as_array()).map(Vec::as_slice).unwrap_or_default();
    for (m, mesh) in meshes.iter().enumerate() {
        let prims = mesh.get("primitives").and_then(|p| p.as_array()).map(Vec::as_slice).unwrap_or_default();
        for (k, prim) in prims.iter().enumerate() {
            if let Some(i) = prim.get("attributes").and_then(|a| a.get("POSITION"))
                && i.as_u64().is_none_or(|i| i as usize >= accessors)
            {
                return Err(MeshError::Read(format!(
                    "meshes[{m}].primitives[{k}].attributes.POSITION: expected the index of one of the {accessors} accessors, found {i}"
                )));
            }
        }
    }
    Ok(())
}

fn load_gltf(path: &Path, z_up: bool) -> Result<TriangleMesh, MeshError> {
    let bytes = read_bounded(path)?;
    check_position_accessors(&bytes)?;
    let gltf = gltf::Gltf::from_slice(&bytes).map_err(|e| MeshError::Read(e.to_string()))?;
    // The buffers, each within the byte limit: the embedded one, data URIs, and files beside
    // this one (regular files only).
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut total = 0u64;
    for b in gltf.buffers() {
        total += b.length() as u64;
        if total > MAX_MESH_BYTES {
            return Err(MeshError::Read(format!(
                "buffer {} brings the buffers to {total} bytes; the most a mesh may have is {MAX_MESH_BYTES} (1 GiB)",
                b.index()
            )));
        }
        if let gltf::buffer::Source::Uri(uri) = b.source()
            && !uri.starts_with("data:")
        {
            let file = dir.join(uri);
            let meta = std::fs::metadata(&file)
                .map_err(|e| MeshError::Read(format!("buffer {}: {}: {e}", b.index(), file.display())))?;
            if !meta.is_file() || meta.len() > MAX_MESH_BYTES {
                return Err(MeshError::Read(format!(
                    "buffer {}: {}: expected a regular file of at most {MAX_MESH_BYTES} bytes",
                    b.index(),
                    file.display()
                )));
            }
        }
    }
    let buffers = gltf::import_buffers(&gltf.document, Some(dir), gltf.blob.clone())
        .map_err(|e| MeshError::Read(e.to_string()))?;
    let doc = gltf.document;
    let mut out = TriangleMesh::default();
    let scenes: Vec<gltf::Scene> = doc.scenes().collect();
    let mut stack: Vec<(gltf::Node, nalgebra::Matrix4<f64>)> = Vec::new();
    if scenes.is_empty() {
        for node in doc.nodes() {
            stack.push((node, nalgebra::Matrix4::identity()));
        }
    } else {
        for s in &scenes {
            for node in s.nodes() {
                stack.push((node, nalgebra::Matrix4::identity()));
            }
        }
    }
    // glTF's nodes form a forest: a node reached twice is a cycle (which would never end) or a
    // child of two parents, both invalid.
    let mut seen = vec![0u32; doc.nodes().len()];
    while let Some((node, parent)) = stack.pop() {
        let visits = &mut seen[node.index()];
        *visits += 1;
        if *visits > scenes.len().max(1) as u32 {
            return Err(MeshError::Read(format!(
                "node {} is reached more than once: the node hierarchy is not a tree (a cycle or a child of two parents)",
                node.index()
            )));
        }
        let local = node.transform().matrix();
        let m = nalgebra::Matrix4::from_fn(|r, c| local[c][r] as f64);
        let world = parent * m;
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let Some(declared) = prim.get(&gltf::Semantic::Positions).map(|a| a.count()) else { continue };
                let unreadable = |what: &str| {
                    MeshError::Read(format!(
                        "mesh {}: its {what} cannot be read (the accessor reaches past its buffer, or has no buffer)",
                        mesh.index()
                    ))
                };
                let pos = reader.read_positions().ok_or_else(|| unreadable("positions"))?;
                if out.vertices.len() + declared > MAX_MESH_ELEMENTS {
                    return Err(too_many("vertices", out.vertices.len() + declared));
                }
                let base = out.vertices.len() as u32;
                for p in pos {
                    let q = world * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    let v = [q.x as f32, q.y as f32, q.z as f32];
                    out.vertices.push(if z_up { Vector3::new(q.x, q.y, q.z) } else { y_up_to_z_up(v) });
                }
                let n = out.vertices.len() as u32 - base;
                if n as usize != declared {
                    return Err(MeshError::Read(format!(
                        "mesh {} declares {declared} positions, its buffer holds {n}",
                        mesh.index()
                    )));
                }
                match (reader.read_indices(), prim.indices()) {
                    (None, Some(_)) => return Err(unreadable("indices")),
                    (Some(idx), Some(acc)) => {
                        if out.triangles.len() + acc.count() / 3 > MAX_MESH_ELEMENTS {
                            return Err(too_many("triangles", out.triangles.len() + acc.count() / 3));
                        }
                        let idx: Vec<u32> = idx.into_u32().collect();
                        if idx.len() != acc.count() {
                            return Err(MeshError::Read(format!(
                                "mesh {} declares {} indices, its buffer holds {}",
                                mesh.index(),
                                acc.count(),
                                idx.len()
                            )));
                        }
                        for t in idx.chunks_exact(3) {
                            if let Some(&i) = t.iter().find(|&&i| i >= n) {
                                return Err(MeshError::Read(format!(
                                    "mesh {} names vertex {i}, but it has {n} vertices",
                                    mesh.index()
                                )));
                            }
                            out.triangles.push([t[0] + base, t[1] + base, t[2] + base]);
                        }
                    }
                    _ => {
                        for k in (0..n).step_by(3) {
                            if k + 2 < n {
                                out.triangles.push([base + k, base + k + 1, base + k + 2]);
                            }
                        }
                    }
                }
                if out.triangles.len() > MAX_MESH_ELEMENTS {
                    return Err(too_many("triangles", out.triangles.len()));
                }
            }
        }
        for child in node.children() {
            stack.push((child, world));
        }
    }
    Ok(out)
}

fn load_obj(path: &Path, z_up: bool) -> Result<TriangleMesh, MeshError> {
    let bytes = read_bounded(path)?;
    // Materials are not used: their files are not opened (an `mtllib` may name anything).
    let (models, _) = tobj::load_obj_buf(
        &mut std::io::Cursor::new(bytes),
        &tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() },
        |_| Ok(Default::default()),
    )
    .map_err(|e| MeshError::Read(e.to_string()))?;
    let mut out = TriangleMesh::default();
    for m in models {
        let base = out.vertices.len() as u32;
        if out.vertices.len() + m.mesh.positions.len() / 3 > MAX_MESH_ELEMENTS {
            return Err(too_many("vertices", out.vertices.len() + m.mesh.positions.len() / 3));
        }
        for p in m.mesh.positions.chunks_exact(3) {
            let v = [p[0], p[1], p[2]];
            out.vertices.push(if z_up { Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) } else { y_up_to_z_up(v) });
        }
        for t in m.mesh.indices.chunks_exact(3) {
            out.triangles.push([t[0] + base, t[1] + base, t[2] + base]);
        }
        if out.triangles.len() > MAX_MESH_ELEMENTS {
            return Err(too_many("triangles", out.triangles.len()));
        }
    }
    Ok(out)
}

/// A coloured part of a render mesh.
#[derive(Debug, Clone)]
pub struct RenderPart {
    /// Material name.
    pub name: String,
    /// Base colour, linear RGBA.
    pub color: [f32; 4],
    /// The triangles (z-up).
    pub mesh: TriangleMesh,
}

/// Writes parts as one binary glTF 2.0 file (y-up, flat-shaded: vertices are not shared between
/// triangles, so each face gets its own normal).
pub fn write_glb(parts: &[RenderPart]) -> Vec<u8> {
    use gltf::json::accessor::{ComponentType, GenericComponentType, Type};
    use gltf::json::validation::Checked::Valid;
    use gltf::json::validation::USize64;
    use gltf::json::{self, Index};

    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(concat!("aerodm ", env!("CARGO_PKG_VERSION")).into()),
            ..Default::default()
        },
        ..Default::default()
    };
    let buffer = Index::new(0);
    let mut bin: Vec<u8> = Vec::new();
    let mut primitives = Vec::new();
    for part in parts {
        let mut pos: Vec<[f32; 3]> = Vec::new();
        let mut nrm: Vec<[f32; 3]> = Vec::new();
        for t in &part.mesh.triangles {
            let v: Vec<Vector3<f64>> = t.iter().map(|&i| part.mesh.vertices[i as usize]).collect();
            let n = (v[1] - v[0]).cross(&(v[2] - v[0])).try_normalize(1e-15).unwrap_or_else(Vector3::z);
            for p in &v {
                pos.push(z_up_to_y_up(p).cast::<f32>().into());
                nrm.push(z_up_to_y_up(&n).cast::<f32>().into());
            }
        }
        if pos.is_empty() {
            continue;
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in &pos {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        // One tightly packed VEC3 f32 view and accessor per attribute.
        let mut vec3 = |root: &mut json::Root, data: &[[f32; 3]], bounds: Option<([f32; 3], [f32; 3])>| {
            let offset = bin.len();
            bin.extend(data.iter().flatten().flat_map(|c| c.to_le_bytes()));
            let view = root.push(json::buffer::View {
                buffer,
                byte_length: USize64::from(data.len() * 12),
                byte_offset: Some(USize64::from(offset)),
                byte_stride: None,
                extensions: None,
                extras: Default::default(),
                name: None,
                target: Some(Valid(json::buffer::Target::ArrayBuffer)),
            });
            root.push(json::Accessor {
                buffer_view: Some(view),
                byte_offset: None,
                count: USize64::from(data.len()),
                component_type: Valid(GenericComponentType(ComponentType::F32)),
                extensions: None,
                extras: Default::default(),
                type_: Valid(Type::Vec3),
                min: bounds.map(|b| json::Value::from(b.0.to_vec())),
                max: bounds.map(|b| json::Value::from(b.1.to_vec())),
                name: None,
                normalized: false,
                sparse: None,
            })
        };
        let positions = vec3(&mut root, &pos, Some((lo, hi)));
        let normals = vec3(&mut root, &nrm, None);
        let material = root.push(json::Material {
            name: Some(part.name.clone()),
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                base_color_factor: json::material::PbrBaseColorFactor(part.color),
                metallic_factor: json::material::StrengthFactor(0.0),
                roughness_factor: json::material::StrengthFactor(0.85),
                ..Default::default()
            },
            ..Default::default()
        });
        primitives.push(json::mesh::Primitive {
            attributes: [
                (Valid(json::mesh::Semantic::Positions), positions),
                (Valid(json::mesh::Semantic::Normals), normals),
            ]
            .into_iter()
            .collect(),
            extensions: None,
            extras: Default::default(),
            indices: None,
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        });
    }
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some("venue".into()),
        primitives,
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(mesh), name: Some("venue".into()), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes: vec![node] });
    root.scene = Some(scene);
    root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let json = json::serialize::to_vec(&root).expect("a glTF document serializes");
    let glb = gltf::binary::Glb {
        // `to_vec` writes the header itself, with the padded length.
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: json.into(),
        bin: Some(bin.into()),
    };
    glb.to_vec().expect("writing to memory cannot fail")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A binary glTF of one triangle whose position and index accessors declare `positions`
    /// and `indices` elements, indices `idx`, and node children `children` (node 0 holds
    /// the mesh).
    fn glb(positions: u64, indices: u64, idx: [u32; 3], children: &[&[u32]]) -> Vec<u8> {
        let mut bin: Vec<u8> = [0f32, 0., 0., 1., 0., 0., 0., 1., 0.].iter().flat_map(|v| v.to_le_bytes()).collect();
        bin.extend(idx.iter().flat_map(|i| i.to_le_bytes()));
        let nodes: Vec<serde_json::Value> = children
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let mut n = serde_json::json!({ "children": c });
                if k == 0 {
                    n["mesh"] = 0.into();
                }
                n
            })
            .collect();
        let doc = serde_json::json!({
            "asset": { "version": "2.0" },
            "buffers": [ { "byteLength": 48 } ],
            "bufferViews": [
                { "buffer": 0, "byteOffset": 0, "byteLength": 36 },
                { "buffer": 0, "byteOffset": 36, "byteLength": 12 }
            ],
            "accessors": [
                { "bufferView": 0, "componentType": 5126, "count": positions, "type": "VEC3",
                  "min": [0, 0, 0], "max": [1, 1, 0] },
                { "bufferView": 1, "componentType": 5125, "count": indices, "type": "SCALAR" }
            ],
            "meshes": [ { "primitives": [ { "attributes": { "POSITION": 0 }, "indices": 1 } ] } ],
            "nodes": nodes,
            "scenes": [ { "nodes": [0] } ],
            "scene": 0
        });
        let g = gltf::binary::Glb {
            header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
            json: serde_json::to_vec(&doc).unwrap().into(),
            bin: Some(bin.into()),
        };
        g.to_vec().unwrap()
    }

    fn load(bytes: &[u8], name: &str) -> Result<TriangleMesh, MeshError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        load_mesh(&p, Some(true))
    }

    #[test]
    fn a_well_formed_glb_loads() {
        let m = load(&glb(3, 3, [0, 1, 2], &[&[]]), "ok.glb").unwrap();
        assert_eq!((m.vertices.len(), m.triangles.len()), (3, 1));
    }

    #[test]
    fn declared_sizes_beyond_the_buffers_are_refused_not_truncated() {
        for (positions, indices, what) in [(1_000_000_000, 3, "positions"), (3, 1_000_000_000, "indices")] {
            let e = load(&glb(positions, indices, [0, 1, 2], &[&[]]), "big.glb").unwrap_err().to_string();
            assert!(e.contains(what) && e.contains("cannot be read"), "{e}");
        }
    }

    #[test]
    fn a_triangle_naming_a_missing_vertex_is_an_error() {
        let e = load(&glb(3, 3, [0, 1, 7], &[&[]]), "bad.glb").unwrap_err().to_string();
        assert!(e.contains("vertex 7") && e.contains("3 vertices"), "{e}");
        let e = load(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 1000000000\n", "bad.obj").unwrap_err().to_string();
        assert!(e.contains("out of bounds"), "{e}");
    }

    #[test]
    fn a_node_cycle_ends_with_an_error() {
        let r = load(&glb(3, 3, [0, 1, 2], &[&[1], &[0]]), "cycle.glb");
        assert!(r.is_err(), "{r:?}");
    }

    #[test]
    fn material_files_are_not_opened() {
        // `/dev/zero` never ends: reading it as a material library would never return.
        let m = load(b"mtllib /dev/zero\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "m.obj").unwrap();
        assert_eq!(m.triangles.len(), 1);
    }

    #[test]
    fn welding_merges_near_corners_and_drops_collapsed_triangles() {
        let m = TriangleMesh {
            vertices: vec![
                Vector3::new(0.0, 0.0, 0.0),
                Vector3::new(1.0, 0.0, 0.0),
                Vector3::new(0.0, 1.0, 0.0),
                Vector3::new(1.0 + 4e-5, 0.0, 0.0),
                Vector3::new(0.0, 0.0, 1.0),
            ],
            triangles: vec![[0, 1, 2], [3, 4, 0], [1, 3, 2]],
        };
        let w = m.welded(1e-4);
        assert_eq!(w.vertices.len(), 4);
        assert_eq!(w.triangles, vec![[0, 1, 2], [1, 3, 0]]);
        assert_eq!(m.welded(0.0).vertices.len(), 5);
        assert_eq!(w.components().len(), 1);
    }
}
