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

/// Loads every triangle of a mesh file (all meshes of all nodes of a glTF scene, with their
/// node transforms), in z-up coordinates. `z_up` overrides the file convention.
pub fn load_mesh(path: &Path, z_up: Option<bool>) -> Result<TriangleMesh, MeshError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let mut mesh = match ext.as_deref() {
        Some("glb") | Some("gltf") => load_gltf(path, z_up.unwrap_or(false))?,
        Some("obj") => load_obj(path, z_up.unwrap_or(true))?,
        _ => return Err(MeshError::Format),
    };
    mesh.triangles.retain(|t| t.iter().all(|&i| (i as usize) < mesh.vertices.len()));
    if mesh.triangles.is_empty() {
        return Err(MeshError::Empty);
    }
    if mesh.vertices.iter().any(|v| !v.iter().all(|c| c.is_finite())) {
        return Err(MeshError::Read("a vertex position is not finite".into()));
    }
    Ok(mesh)
}

fn y_up_to_z_up(p: [f32; 3]) -> Vector3<f64> {
    crate::base::axes::y_up_to_z_up(&Vector3::from(p).cast())
}

fn load_gltf(path: &Path, z_up: bool) -> Result<TriangleMesh, MeshError> {
    let (doc, buffers, _) = gltf::import(path).map_err(|e| MeshError::Read(e.to_string()))?;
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
    while let Some((node, parent)) = stack.pop() {
        let local = node.transform().matrix();
        let m = nalgebra::Matrix4::from_fn(|r, c| local[c][r] as f64);
        let world = parent * m;
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let Some(pos) = reader.read_positions() else { continue };
                let base = out.vertices.len() as u32;
                for p in pos {
                    let q = world * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    let v = [q.x as f32, q.y as f32, q.z as f32];
                    out.vertices.push(if z_up { Vector3::new(q.x, q.y, q.z) } else { y_up_to_z_up(v) });
                }
                let n = out.vertices.len() as u32 - base;
                match reader.read_indices() {
                    Some(idx) => {
                        let idx: Vec<u32> = idx.into_u32().collect();
                        for t in idx.chunks_exact(3) {
                            out.triangles.push([t[0] + base, t[1] + base, t[2] + base]);
                        }
                    }
                    None => {
                        for k in (0..n).step_by(3) {
                            if k + 2 < n {
                                out.triangles.push([base + k, base + k + 1, base + k + 2]);
                            }
                        }
                    }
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
    let (models, _) =
        tobj::load_obj(path, &tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() })
            .map_err(|e| MeshError::Read(e.to_string()))?;
    let mut out = TriangleMesh::default();
    for m in models {
        let base = out.vertices.len() as u32;
        for p in m.mesh.positions.chunks_exact(3) {
            let v = [p[0], p[1], p[2]];
            out.vertices.push(if z_up { Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) } else { y_up_to_z_up(v) });
        }
        for t in m.mesh.indices.chunks_exact(3) {
            out.triangles.push([t[0] + base, t[1] + base, t[2] + base]);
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
