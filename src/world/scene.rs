//! Scene files: the venue as data (JSON, versioned). See the README's "Scene file" section.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::base::Aabb;
use crate::io::{FileError, read_json};

/// Format tag of scene files.
pub const SCENE_FORMAT: &str = "aerodm.scene";
/// Current scene file version.
pub const SCENE_VERSION: u32 = 1;

/// A suggested start pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartPose {
    /// Position (m).
    pub pos: [f64; 3],
    /// Heading (rad).
    #[serde(default)]
    pub yaw: f64,
}

/// The geometry of one obstacle. Cylinders are vertical; boxes may turn about z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// A box with its center, half extents and a turn about z (rad).
    Box {
        /// Center (m).
        center: [f64; 3],
        /// Half extents along its own axes (m).
        half_extents: [f64; 3],
        /// Turn about the world z-axis (rad).
        #[serde(default)]
        yaw: f64,
    },
    /// A vertical cylinder standing on `base` (the center of its bottom face).
    Cylinder {
        /// Center of the bottom face (m).
        base: [f64; 3],
        /// Radius (m).
        radius: f64,
        /// Height (m).
        height: f64,
    },
    /// A sphere.
    Sphere {
        /// Center (m).
        center: [f64; 3],
        /// Radius (m).
        radius: f64,
    },
    /// A capsule: all points within `radius` of the segment `a`–`b`.
    Capsule {
        /// One end of the axis (m).
        a: [f64; 3],
        /// The other end (m).
        b: [f64; 3],
        /// Radius (m).
        radius: f64,
    },
    /// A triangle mesh from a glTF 2.0 (`.glb`, `.gltf`) or OBJ file, path relative to the scene
    /// file, placed by `scale` then `offset`. A closed mesh is solid (signed distance); an open
    /// or non-manifold one is a thin surface (unsigned distance).
    Mesh {
        /// The mesh file, relative to the scene file.
        path: String,
        /// Uniform scale.
        #[serde(default = "one")]
        scale: f64,
        /// Translation after scaling (m).
        #[serde(default)]
        offset: [f64; 3],
        /// Whether the mesh file is z-up already (`true`) or glTF's y-up (`false`, the glTF
        /// convention; OBJ files are taken as they are unless this is `false`).
        #[serde(default)]
        z_up: Option<bool>,
        /// Vertices closer than this (m, after scaling) are merged before the mesh is judged
        /// closed: a mesh exported face by face repeats every corner, with rounding.
        #[serde(default = "default_weld", skip_serializing_if = "is_default_weld")]
        weld: f64,
        /// What the inside of an open part is (see [`MeshInside`]).
        #[serde(default, skip_serializing_if = "MeshInside::is_auto")]
        inside: MeshInside,
    },
}

/// What the inside of a mesh obstacle is. A closed part (after welding) is always solid.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum MeshInside {
    /// Solid if the whole mesh is closed, else a thin surface, with a warning on loading that
    /// names the open parts (a point inside one is not inside anything).
    #[default]
    Auto,
    /// Each open part is made solid as its convex hull (exact for blocks, boxes, pillars).
    Hull,
    /// A thin surface (unsigned distance, no inside), with no warning: sheets, nets, walls
    /// modelled as single faces.
    Surface,
}

impl MeshInside {
    fn is_auto(&self) -> bool {
        *self == MeshInside::Auto
    }
}

/// The default [`Shape::Mesh`] weld tolerance: 0.1 mm.
pub const DEFAULT_WELD: f64 = 1e-4;

fn default_weld() -> f64 {
    DEFAULT_WELD
}

fn is_default_weld(w: &f64) -> bool {
    *w == DEFAULT_WELD
}

fn one() -> f64 {
    1.0
}

/// One obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// A name for reports ("tree 12 trunk"); the index if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The geometry.
    pub shape: Shape,
}

/// A venue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Always [`SCENE_FORMAT`].
    pub format: String,
    /// Layout version ([`SCENE_VERSION`]).
    pub version: u32,
    /// Short name.
    pub name: String,
    /// Free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The flyable volume; its faces count as obstacles (the floor is `bounds.min.z`).
    pub bounds: Aabb,
    /// Drone radius (m): the collision checks inflate the drone to a sphere of this radius.
    pub drone_radius: f64,
    /// Extra clearance (m) the sampler's guidance keeps beyond the drone radius.
    pub safety_margin: f64,
    /// Suggested start pose.
    pub start: StartPose,
    /// Where routine targets may be placed.
    pub target_region: Aabb,
    /// The obstacles.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// A render-ready mesh of the venue for the editor (glTF binary), relative to the scene file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_mesh: Option<String>,
    /// The generator and seed that made this scene, if generated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<String>,
}

/// Why a scene is unusable.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read or parsed.
    #[error(transparent)]
    File(#[from] FileError),
    /// A field has an invalid value.
    #[error("{path}: `{field}`: expected {expected}, got {got}")]
    Field {
        /// The scene file (or "scene" when built in memory).
        path: String,
        /// Field path, e.g. `obstacles[3].shape.radius`.
        field: String,
        /// What was expected.
        expected: String,
        /// What was found.
        got: String,
    },
    /// A mesh could not be loaded.
    #[error("{scene}: `{field}`: {mesh}: {message}")]
    Mesh {
        /// The scene file (or the command) that names the mesh.
        scene: String,
        /// Field of the scene that names it.
        field: String,
        /// The mesh file.
        mesh: String,
        /// What went wrong.
        message: String,
    },
}

impl Scene {
    /// Reads and validates a scene file.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let scene: Scene = read_json(path)?;
        scene.validate(&path.display().to_string())?;
        Ok(scene)
    }

    /// Folder that relative paths in the scene are resolved against.
    pub fn base_dir(path: &Path) -> PathBuf {
        path.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."))
    }

    /// Checks every field; `origin` names the file in errors.
    pub fn validate(&self, origin: &str) -> Result<(), SceneError> {
        let bad = |field: String, expected: &str, got: String| SceneError::Field {
            path: origin.to_string(),
            field,
            expected: expected.to_string(),
            got,
        };
        if self.format != SCENE_FORMAT {
            return Err(bad("format".into(), &format!("\"{SCENE_FORMAT}\""), format!("{:?}", self.format)));
        }
        if self.version != SCENE_VERSION {
            return Err(bad("version".into(), &format!("{SCENE_VERSION}"), self.version.to_string()));
        }
        let finite3 = |field: String, v: &[f64; 3]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(bad(field, "three finite numbers", format!("{v:?}")))
            }
        };
        let positive = |field: String, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(bad(field, "a finite number > 0", v.to_string())) }
        };
        for (name, b) in [("bounds", &self.bounds), ("target_region", &self.target_region)] {
            finite3(format!("{name}.min"), &b.min)?;
            finite3(format!("{name}.max"), &b.max)?;
            for k in 0..3 {
                if b.min[k] >= b.max[k] {
                    return Err(bad(
                        format!("{name}.min[{k}]"),
                        "less than max",
                        format!("{} >= {}", b.min[k], b.max[k]),
                    ));
                }
            }
        }
        for k in 0..3 {
            if self.target_region.min[k] < self.bounds.min[k] || self.target_region.max[k] > self.bounds.max[k] {
                return Err(bad("target_region".into(), "a box inside `bounds`", format!("{:?}", self.target_region)));
            }
        }
        positive("drone_radius".into(), self.drone_radius)?;
        if !(self.safety_margin.is_finite() && self.safety_margin >= 0.0) {
            return Err(bad("safety_margin".into(), "a finite number >= 0", self.safety_margin.to_string()));
        }
        finite3("start.pos".into(), &self.start.pos)?;
        if !self.bounds.contains(&Vector3::from(self.start.pos)) {
            return Err(bad("start.pos".into(), "a position inside `bounds`", format!("{:?}", self.start.pos)));
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            let f = |s: &str| format!("obstacles[{i}].shape.{s}");
            match &o.shape {
                Shape::Box { center, half_extents, yaw } => {
                    finite3(f("center"), center)?;
                    for (k, h) in half_extents.iter().enumerate() {
                        positive(f(&format!("half_extents[{k}]")), *h)?;
                    }
                    if !yaw.is_finite() {
                        return Err(bad(f("yaw"), "a finite angle", yaw.to_string()));
                    }
                }
                Shape::Cylinder { base, radius, height } => {
                    finite3(f("base"), base)?;
                    positive(f("radius"), *radius)?;
                    positive(f("height"), *height)?;
                }
                Shape::Sphere { center, radius } => {
                    finite3(f("center"), center)?;
                    positive(f("radius"), *radius)?;
                }
                Shape::Capsule { a, b, radius } => {
                    finite3(f("a"), a)?;
                    finite3(f("b"), b)?;
                    positive(f("radius"), *radius)?;
                }
                Shape::Mesh { path, scale, offset, weld, .. } => {
                    if path.is_empty() {
                        return Err(bad(f("path"), "a mesh file", "an empty path".into()));
                    }
                    positive(f("scale"), *scale)?;
                    finite3(f("offset"), offset)?;
                    if !(weld.is_finite() && (0.0..=0.1).contains(weld)) {
                        return Err(bad(f("weld"), "a distance in [0, 0.1] m", weld.to_string()));
                    }
                }
            }
        }
        Ok(())
    }
}
