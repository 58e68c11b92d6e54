//! `aerodm scene import`: a scene around a user's mesh.

use std::path::Path;

use nalgebra::Vector3;

use super::geometry::World;
use super::mesh::load_mesh;
use super::scene::{Obstacle, SCENE_FORMAT, SCENE_VERSION, Scene, SceneError, Shape, StartPose};
use crate::base::Aabb;

/// A scene whose bounds are the mesh's bounding box (extended to at least 3 m tall above its
/// floor), with the start at the freest point 1.5 m above the floor and the target region the
/// bounds less a 0.5 m margin. The mesh path is stored relative to the scene file. Returns the
/// scene and the loader's warnings (e.g. an open mesh treated as a thin surface).
pub fn scene_from_mesh(
    mesh_path: &Path,
    scene_path: &Path,
    scale: f64,
    z_up: Option<bool>,
    inside: super::scene::MeshInside,
) -> Result<(Scene, Vec<String>), SceneError> {
    let mesh_err = |message: String| SceneError::Mesh {
        scene: "scene import".to_string(),
        field: "MESH".to_string(),
        mesh: mesh_path.display().to_string(),
        message,
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(mesh_err(format!("--scale must be a finite number > 0, got {scale}")));
    }
    let mesh = load_mesh(mesh_path, z_up).map_err(|e| mesh_err(e.to_string()))?;
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for v in &mesh.vertices {
        lo = lo.inf(&(v * scale));
        hi = hi.sup(&(v * scale));
    }
    // A flat mesh (a floor plan) still gets a flying volume.
    hi.z = hi.z.max(lo.z + 3.0);
    for k in 0..2 {
        if hi[k] - lo[k] < 1.0 {
            lo[k] -= 0.5;
            hi[k] += 0.5;
        }
    }
    let base = mesh_path.canonicalize().unwrap_or_else(|_| mesh_path.to_path_buf());
    let dir = scene_path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let rel = crate::io::relative_path(&base, &dir);
    let bounds = Aabb { min: lo.into(), max: hi.into() };
    let margin = 0.5f64.min(0.25 * (hi - lo).min());
    let target = Aabb { min: (lo.add_scalar(margin)).into(), max: (hi.add_scalar(-margin)).into() };
    let name = mesh_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "imported".into());
    let mut scene = Scene {
        format: SCENE_FORMAT.to_string(),
        version: SCENE_VERSION,
        name: name.clone(),
        description: Some(format!("Imported from {}", mesh_path.display())),
        bounds,
        drone_radius: 0.25,
        safety_margin: 0.15,
        start: StartPose { pos: ((lo + hi) * 0.5).into(), yaw: 0.0 },
        target_region: target,
        obstacles: vec![Obstacle {
            name: Some(name),
            shape: Shape::Mesh { path: rel, scale, offset: [0.0; 3], z_up, weld: super::scene::DEFAULT_WELD, inside },
        }],
        render_mesh: None,
        generator: None,
    };
    // Resolve the mesh relative to where the scene will be written, as loading it later will.
    let world = World::new(scene.clone(), &dir, &scene_path.display().to_string())?;
    // Start: the freest point of a coarse grid at 1.5 m above the floor.
    let z = (lo.z + 1.5).min(hi.z - 0.3);
    let mut best = (f64::NEG_INFINITY, scene.start.pos);
    let steps = 40;
    for i in 0..=steps {
        for j in 0..=steps {
            let p = Vector3::new(
                lo.x + (hi.x - lo.x) * (0.05 + 0.9 * i as f64 / steps as f64),
                lo.y + (hi.y - lo.y) * (0.05 + 0.9 * j as f64 / steps as f64),
                z,
            );
            let d = world.signed_distance(&p);
            if d > best.0 {
                best = (d, p.into());
            }
        }
    }
    scene.start.pos = best.1;
    Ok((scene, world.warnings))
}
