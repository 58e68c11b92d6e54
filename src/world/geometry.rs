//! The scene as exact geometry (parry3d, f64): signed distance, and the precise collision check
//! of frames and of the swept sphere between consecutive frames.

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::query::{ShapeCastOptions, cast_shapes};
use parry3d_f64::shape::{Ball, Capsule, Cuboid, Cylinder, SharedShape, TriMesh, TriMeshFlags};
use serde::Serialize;

use super::mesh::{TriangleMesh, load_mesh};
use super::scene::{Scene, SceneError, Shape};

/// One obstacle as a parry shape.
pub struct Body {
    /// Name for reports.
    pub name: String,
    /// The shape in its local frame.
    pub shape: SharedShape,
    /// Pose of the shape.
    pub iso: Isometry3<f64>,
    /// World-space bounding box (lower, upper).
    pub aabb: (Vector3<f64>, Vector3<f64>),
    /// Whether the distance is signed (a solid); `false` for open meshes (thin surfaces).
    pub solid: bool,
}

/// A loaded venue: the scene and its obstacles as exact shapes.
pub struct World {
    /// The scene file's content.
    pub scene: Scene,
    /// The obstacles.
    pub bodies: Vec<Body>,
    /// Warnings collected while loading (e.g. an open mesh treated as a thin surface).
    pub warnings: Vec<String>,
    /// Its signed distance field, built on first use ([`World::field`]).
    field: std::sync::OnceLock<Option<std::sync::Arc<super::sdf::SdfGrid>>>,
}

/// Resolution (m) of [`World::field`].
pub const FIELD_RESOLUTION: f64 = 0.1;
/// Padding (m) of [`World::field`] beyond the bounds.
pub const FIELD_PADDING: f64 = 0.5;

/// Where a path first collides.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Collision {
    /// Time (s) of the first contact.
    pub t: f64,
    /// Drone center at that time (m).
    pub point: [f64; 3],
    /// What it hits: an obstacle's name, or `bounds`.
    pub obstacle: String,
    /// `frame` (a frame itself is in collision) or `segment` (the swept sphere between two
    /// free frames hits).
    pub kind: String,
}

/// Result of a precise check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// Frames checked.
    pub frames: usize,
    /// Smallest distance from a frame's center to any surface (m; negative inside).
    pub min_clearance: f64,
    /// The first collision, if any.
    pub collision: Option<Collision>,
}

fn pt(v: &Vector3<f64>) -> Point3<f64> {
    Point3::from(*v)
}

impl World {
    /// Builds the exact geometry of a validated scene; mesh paths are relative to `base_dir`;
    /// `origin` names the scene file in errors.
    pub fn new(scene: Scene, base_dir: &Path, origin: &str) -> Result<World, SceneError> {
        Self::build(scene, base_dir, origin, false)
    }

    /// Like [`World::load`], but an obstacle whose mesh cannot be loaded is left out with a
    /// warning instead of failing the venue (the editor opens a routine whatever its venue's
    /// meshes; planning and checks then do not see that obstacle, which the warning says).
    pub fn load_lenient(path: &Path) -> Result<World, SceneError> {
        Self::read(path, true)
    }

    fn read(path: &Path, lenient: bool) -> Result<World, SceneError> {
        // `build` validates, so read without `Scene::load`'s own validation pass.
        let scene: Scene = crate::io::read_json(path)?;
        Self::build(scene, &Scene::base_dir(path), &path.display().to_string(), lenient)
    }

    /// An empty venue of a name around some points (3 m beyond them, from the floor up): where
    /// the editor shows a routine whose venue cannot be loaded.
    pub fn empty_around(name: &str, points: &[[f64; 3]]) -> World {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if lo[0] > hi[0] {
            (lo, hi) = ([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]);
        }
        let min = [lo[0] - 3.0, lo[1] - 3.0, lo[2].min(0.0)];
        let max = [hi[0] + 3.0, hi[1] + 3.0, hi[2] + 3.0];
        let start = points.first().copied().filter(|p| p.iter().all(|v| v.is_finite())).unwrap_or([0.0, 0.0, 1.0]);
        let scene = Scene {
            format: super::scene::SCENE_FORMAT.into(),
            version: super::scene::SCENE_VERSION,
            name: name.into(),
            description: Some("empty stand-in for a venue that could not be loaded".into()),
            bounds: crate::base::Aabb { min, max },
            drone_radius: 0.25,
            safety_margin: 0.15,
            start: super::scene::StartPose { pos: start, yaw: 0.0 },
            target_region: crate::base::Aabb { min, max },
            obstacles: Vec::new(),
            render_mesh: None,
            generator: None,
        };
        World { scene, bodies: Vec::new(), warnings: Vec::new(), field: std::sync::OnceLock::new() }
    }

    fn build(mut scene: Scene, base_dir: &Path, origin: &str, lenient: bool) -> Result<World, SceneError> {
        scene.validate(origin)?;
        let mut bodies = Vec::with_capacity(scene.obstacles.len());
        let mut warnings = Vec::new();
        let mut skipped = Vec::new();
        for (i, o) in scene.obstacles.iter().enumerate() {
            let name = o.name.clone().unwrap_or_else(|| format!("obstacle {i}"));
            let (shape, iso, solid) = match &o.shape {
                Shape::Box { center, half_extents, yaw } => (
                    SharedShape::new(Cuboid::new(Vector3::from(*half_extents))),
                    Isometry3::from_parts(
                        Translation3::from(Vector3::from(*center)),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), *yaw),
                    ),
                    true,
                ),
                Shape::Cylinder { base, radius, height } => (
                    // parry's cylinder is along y: turn it upright.
                    SharedShape::new(Cylinder::new(0.5 * height, *radius)),
                    Isometry3::from_parts(
                        Translation3::from(Vector3::from(*base) + Vector3::new(0.0, 0.0, 0.5 * height)),
                        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
                    ),
                    true,
                ),
                Shape::Sphere { center, radius } => (
                    SharedShape::new(Ball::new(*radius)),
                    Isometry3::translation(center[0], center[1], center[2]),
                    true,
                ),
                Shape::Capsule { a, b, radius } => (
                    SharedShape::new(Capsule::new(Point3::from(*a), Point3::from(*b), *radius)),
                    Isometry3::identity(),
                    true,
                ),
                Shape::Mesh { path, scale, offset, z_up, weld, inside } => {
                    let field = format!("obstacles[{i}].shape.path");
                    let file = base_dir.join(path);
                    let mesh_err = |message: String| SceneError::Mesh {
                        scene: origin.to_string(),
                        field: field.clone(),
                        mesh: file.display().to_string(),
                        message,
                    };
                    let built = load_mesh(&file, *z_up).map_err(|e| mesh_err(e.to_string())).and_then(|m| {
                        mesh_shape(&m, *scale, Vector3::from(*offset), *weld, *inside).map_err(&mesh_err)
                    });
                    let (shape, solid, note) = match built {
                        Ok(b) => b,
                        Err(e) if lenient => {
                            warnings.push(format!("{e}; obstacle {name:?} is left out of this venue"));
                            skipped.push(i);
                            continue;
                        }
                        Err(e) => return Err(e),
                    };
                    if let Some(note) = note {
                        warnings.push(format!("{}: {note}", file.display()));
                    }
                    (shape, Isometry3::identity(), solid)
                }
            };
            let aabb = shape.compute_aabb(&iso);
            bodies.push(Body { name, shape, iso, aabb: (aabb.mins.coords, aabb.maxs.coords), solid });
        }
        // Bodies and obstacles stay index-aligned.
        for i in skipped.into_iter().rev() {
            scene.obstacles.remove(i);
        }
        Ok(World { scene, bodies, warnings, field: std::sync::OnceLock::new() })
    }

    /// The venue's signed distance field at [`FIELD_RESOLUTION`], built on the first call
    /// (0.2 s for the forest) and kept; `None` if the grid would not fit in memory.
    pub fn field(&self) -> Option<std::sync::Arc<super::sdf::SdfGrid>> {
        self.field
            .get_or_init(|| {
                super::sdf::SdfGrid::build(self, FIELD_RESOLUTION, FIELD_PADDING).ok().map(std::sync::Arc::new)
            })
            .clone()
    }

    /// Loads a scene file and its meshes.
    pub fn load(path: &Path) -> Result<World, SceneError> {
        Self::read(path, false)
    }

    /// Signed distance from `p` to the bounds' faces: positive inside the flyable box.
    pub fn bounds_distance(&self, p: &Vector3<f64>) -> f64 {
        let (lo, hi) = (self.scene.bounds.lo(), self.scene.bounds.hi());
        let inside = (0..3).map(|k| (p[k] - lo[k]).min(hi[k] - p[k])).fold(f64::INFINITY, f64::min);
        if inside >= 0.0 {
            inside
        } else {
            let out = Vector3::from_fn(|k, _| (lo[k] - p[k]).max(0.0) + (p[k] - hi[k]).max(0.0));
            -out.norm()
        }
    }

    /// Signed distance from `p` to body `i` (negative inside a solid).
    pub fn body_distance(&self, i: usize, p: &Vector3<f64>) -> f64 {
        let b = &self.bodies[i];
        let proj = b.shape.project_point(&b.iso, &pt(p), false);
        let d = (proj.point.coords - p).norm();
        let inside = if b.solid {
            if b.shape.as_trimesh().is_some() { b.shape.contains_point(&b.iso, &pt(p)) } else { proj.is_inside }
        } else {
            false
        };
        if inside { -d } else { d }
    }

    /// Distance from `p` to body `i`'s bounding box (0 inside it): a lower bound on the body's
    /// distance when `p` is outside the box.
    pub fn aabb_distance(&self, i: usize, p: &Vector3<f64>) -> f64 {
        let (lo, hi) = &self.bodies[i].aabb;
        Vector3::from_fn(|k, _| (lo[k] - p[k]).max(0.0) + (p[k] - hi[k]).max(0.0)).norm()
    }

    /// The scene's signed distance at `p` and what is nearest (`None`: the bounds).
    pub fn nearest(&self, p: &Vector3<f64>) -> (f64, Option<usize>) {
        let mut best = (self.bounds_distance(p), None);
        for i in 0..self.bodies.len() {
            // A box that does not contain `p` bounds the body's distance from below; one that
            // does bounds nothing (the signed distance inside may be negative).
            let ad = self.aabb_distance(i, p);
            if ad > 0.0 && ad >= best.0 {
                continue;
            }
            let d = self.body_distance(i, p);
            if d < best.0 {
                best = (d, Some(i));
            }
        }
        best
    }

    /// The first obstacle surface along a ray from `origin` in direction `dir` (any length), up
    /// to `max` metres: the distance and the obstacle's index.
    pub fn ray_cast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max: f64) -> Option<(f64, usize)> {
        let d = dir.try_normalize(1e-12)?;
        let ray = parry3d_f64::query::Ray::new(pt(origin), d);
        self.bodies
            .iter()
            .enumerate()
            .filter_map(|(i, b)| b.shape.cast_ray(&b.iso, &ray, max, b.solid).map(|t| (t, i)))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// The surface of obstacle `i` as world-space triangles: primitive shapes tessellated,
    /// meshes as loaded (what renders and what the corridor samples).
    pub fn surface(&self, i: usize) -> Option<TriangleMesh> {
        let (o, body) = (self.scene.obstacles.get(i)?, self.bodies.get(i)?);
        super::tessellate::tessellate(&o.shape).or_else(|| {
            body.shape.as_trimesh().map(|t| TriangleMesh {
                vertices: t.vertices().iter().map(|p| (body.iso * p).coords).collect(),
                triangles: t.indices().to_vec(),
            })
        })
    }

    /// The scene's exact signed distance at `p` (positive in free space).
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        self.nearest(p).0
    }

    fn name_of(&self, i: Option<usize>) -> String {
        i.map_or_else(|| "bounds".to_string(), |i| self.bodies[i].name.clone())
    }

    /// First time in `[0, 1]` at which a sphere of `radius` moving from `a` to `b` touches
    /// something, and what.
    pub fn sweep(&self, a: &Vector3<f64>, b: &Vector3<f64>, radius: f64) -> Option<(f64, Option<usize>)> {
        let mut best: Option<(f64, Option<usize>)> = None;
        // Bounds: the center must stay inside the box shrunk by the radius.
        let (lo, hi) = (self.scene.bounds.lo().add_scalar(radius), self.scene.bounds.hi().add_scalar(-radius));
        let d = b - a;
        for k in 0..3 {
            for (wall, outward) in [(lo[k], -1.0), (hi[k], 1.0)] {
                let gap = outward * (wall - a[k]);
                let rate = outward * d[k];
                let t = if gap < 0.0 {
                    0.0
                } else if rate > 0.0 {
                    gap / rate
                } else {
                    f64::INFINITY
                };
                if t <= 1.0 && best.is_none_or(|(bt, _)| t < bt) {
                    best = Some((t, None));
                }
            }
        }
        let seg_lo = a.inf(b).add_scalar(-radius);
        let seg_hi = a.sup(b).add_scalar(radius);
        let ball = Ball::new(radius);
        let start = Isometry3::translation(a.x, a.y, a.z);
        for (i, body) in self.bodies.iter().enumerate() {
            let (blo, bhi) = &body.aabb;
            if (0..3).any(|k| blo[k] > seg_hi[k] || bhi[k] < seg_lo[k]) {
                continue;
            }
            let opts =
                ShapeCastOptions { max_time_of_impact: 1.0, stop_at_penetration: true, ..ShapeCastOptions::default() };
            let hit =
                cast_shapes(&start, &d, &ball, &body.iso, &Vector3::zeros(), body.shape.as_ref(), opts).ok().flatten();
            let t = match hit {
                Some(h) => Some(h.time_of_impact),
                // A sphere starting inside a solid is a hit at once even if the cast reports none.
                None if body.solid && self.body_distance(i, a) < radius => Some(0.0),
                None => None,
            };
            if let Some(t) = t
                && t <= 1.0
                && best.is_none_or(|(bt, _)| t < bt)
            {
                best = Some((t, Some(i)));
            }
        }
        best
    }

    /// The precise check of timed frames `(t, p)` with a sphere of `radius`: every frame against
    /// the exact geometry, then the swept sphere between consecutive frames.
    pub fn check_frames(&self, frames: &[(f64, Vector3<f64>)], radius: f64) -> CheckReport {
        let mut min_clearance = f64::INFINITY;
        let mut collision = None;
        for (k, (t, p)) in frames.iter().enumerate() {
            let (d, what) = self.nearest(p);
            min_clearance = min_clearance.min(d);
            if collision.is_none() && d < radius {
                collision =
                    Some(Collision { t: *t, point: (*p).into(), obstacle: self.name_of(what), kind: "frame".into() });
            }
            if collision.is_none()
                && let Some((t1, p1)) = frames.get(k + 1)
                && let Some((s, what)) = self.sweep(p, p1, radius)
            {
                let at = p + (p1 - p) * s;
                collision = Some(Collision {
                    t: t + (t1 - t) * s,
                    point: at.into(),
                    obstacle: self.name_of(what),
                    kind: "segment".into(),
                });
            }
        }
        CheckReport { frames: frames.len(), min_clearance, collision }
    }
}

impl World {
    /// The precise check of a polynomial trajectory, sampled every `dt` (with the swept sphere
    /// between samples, so nothing between them is missed by more than the chord error).
    pub fn check_trajectory(&self, traj: &crate::minco::Trajectory, dt: f64, radius: f64) -> CheckReport {
        let frames: Vec<(f64, Vector3<f64>)> = traj.sample(dt).iter().map(|s| (s.t, s.pos)).collect();
        self.check_frames(&frames, radius)
    }
}

/// A parry trimesh for a mesh placed by `scale` and `offset`, its vertices welded within `weld`
/// m: solid if it is then a closed oriented manifold; else, by `inside`, a thin surface (with a
/// note naming the open parts unless `Surface` was asked) or solid with each open part replaced
/// by its convex hull (a note says so). Returns the shape, whether it is solid, and the note.
fn mesh_shape(
    mesh: &TriangleMesh,
    scale: f64,
    offset: Vector3<f64>,
    weld: f64,
    inside: super::scene::MeshInside,
) -> Result<(SharedShape, bool, Option<String>), String> {
    use super::scene::MeshInside;
    let placed = TriangleMesh {
        vertices: mesh.vertices.iter().map(|v| v * scale + offset).collect(),
        triangles: mesh.triangles.clone(),
    };
    let mut welded = placed.welded(weld);
    if welded.triangles.is_empty() {
        return Err("no triangles left after welding (every triangle is degenerate)".into());
    }
    let mut note = None;
    if !welded.is_closed_manifold() {
        let parts = welded.components();
        let open: Vec<&Vec<usize>> = parts.iter().filter(|p| !welded.subset(p).is_closed_manifold()).collect();
        match inside {
            MeshInside::Hull => {
                let mut solid = TriangleMesh::default();
                let mut flat = 0;
                for p in &parts {
                    let part = welded.subset(p);
                    if part.is_closed_manifold() {
                        solid.append(&part);
                        continue;
                    }
                    let points: Vec<Point3<f64>> = part.vertices.iter().map(|v| Point3::from(*v)).collect();
                    match parry3d_f64::transformation::try_convex_hull(&points) {
                        Ok((v, t)) if t.len() >= 4 => {
                            solid.append(&TriangleMesh { vertices: v.iter().map(|p| p.coords).collect(), triangles: t })
                        }
                        // A flat part (a sheet) has no volume to fill: it stays a surface.
                        _ => flat += 1,
                    }
                }
                if flat == 0 {
                    note = Some(format!(
                        "{} of {} parts of the mesh are open; each is made solid as its convex hull (`inside: hull`)",
                        open.len(),
                        parts.len()
                    ));
                    welded = solid.welded(0.0);
                } else {
                    note = Some(format!(
                        "{flat} open parts of the mesh are flat (no volume for a hull); the mesh is a thin surface (unsigned distance, no inside)"
                    ));
                }
            }
            MeshInside::Auto => {
                note = Some(format!(
                    "{} of {} parts of the mesh are open or not consistently oriented (after welding vertices within {weld} m), so the mesh is a thin surface: unsigned distance, no inside — a point inside an open part is not inside anything. Close the mesh, raise the obstacle's `weld` if its faces only miss by rounding, or set `\"inside\": \"hull\"` to make each open part solid as its convex hull (`\"surface\"` keeps it a surface without this warning)",
                    open.len(),
                    parts.len()
                ));
            }
            MeshInside::Surface => {}
        }
    }
    let verts: Vec<Point3<f64>> = welded.vertices.iter().map(|v| Point3::from(*v)).collect();
    if welded.is_closed_manifold() {
        let flags = TriMeshFlags::ORIENTED | TriMeshFlags::MERGE_DUPLICATE_VERTICES | TriMeshFlags::HALF_EDGE_TOPOLOGY;
        if let Ok(t) = TriMesh::with_flags(verts.clone(), welded.triangles.clone(), flags) {
            return Ok((SharedShape::new(t), true, note));
        }
    }
    let t = TriMesh::with_flags(verts, welded.triangles, TriMeshFlags::MERGE_DUPLICATE_VERTICES)
        .map_err(|e| e.to_string())?;
    Ok((SharedShape::new(t), false, note))
}
