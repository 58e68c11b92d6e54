//! `aerodm scene info`: what a venue holds and how much of it is free.

use std::collections::BTreeMap;

use nalgebra::Vector3;
use serde::Serialize;

use super::geometry::World;
use super::scene::Shape;
use super::sdf::SdfGrid;

/// Figures about a venue.
#[derive(Debug, Clone, Serialize)]
pub struct SceneInfo {
    /// Scene name.
    pub name: String,
    /// Flyable box.
    pub bounds: crate::base::Aabb,
    /// Its volume (m³).
    pub volume_m3: f64,
    /// Obstacles by shape type.
    pub obstacles: BTreeMap<String, usize>,
    /// Total obstacles.
    pub obstacle_count: usize,
    /// Share of the bounds' volume outside every obstacle (SDF > 0 at the grid nodes).
    pub free_fraction: f64,
    /// Share where the drone fits (SDF > drone radius).
    pub free_fraction_drone: f64,
    /// Share of the target region where the drone fits.
    pub target_free_fraction_drone: f64,
    /// SDF resolution (m).
    pub sdf_resolution: f64,
    /// Grid nodes along x, y, z.
    pub sdf_dims: [usize; 3],
    /// Seconds to build (or load) the field.
    pub sdf_seconds: f64,
    /// Whether it came from the cache.
    pub sdf_cached: bool,
    /// Loader warnings.
    pub warnings: Vec<String>,
}

/// Collects the figures.
pub fn scene_info(world: &World, grid: &SdfGrid, sdf_seconds: f64, sdf_cached: bool) -> SceneInfo {
    let mut obstacles = BTreeMap::new();
    for o in &world.scene.obstacles {
        let kind = match o.shape {
            Shape::Box { .. } => "box",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Sphere { .. } => "sphere",
            Shape::Capsule { .. } => "capsule",
            Shape::Mesh { .. } => "mesh",
        };
        *obstacles.entry(kind.to_string()).or_insert(0) += 1;
    }
    let (mut n, mut free, mut fit, mut tn, mut tfit) = (0usize, 0usize, 0usize, 0usize, 0usize);
    let r = world.scene.drone_radius;
    let [nx, ny, nz] = grid.dims;
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let p = grid.origin + Vector3::new(x as f64, y as f64, z as f64) * grid.resolution;
                if !world.scene.bounds.contains(&p) {
                    continue;
                }
                let d = grid.values[x + nx * (y + ny * z)] as f64;
                n += 1;
                free += usize::from(d > 0.0);
                fit += usize::from(d > r);
                if world.scene.target_region.contains(&p) {
                    tn += 1;
                    tfit += usize::from(d > r);
                }
            }
        }
    }
    let frac = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    SceneInfo {
        name: world.scene.name.clone(),
        bounds: world.scene.bounds,
        volume_m3: world.scene.bounds.volume(),
        obstacle_count: world.scene.obstacles.len(),
        obstacles,
        free_fraction: frac(free, n),
        free_fraction_drone: frac(fit, n),
        target_free_fraction_drone: frac(tfit, tn),
        sdf_resolution: grid.resolution,
        sdf_dims: grid.dims,
        sdf_seconds,
        sdf_cached,
        warnings: world.warnings.clone(),
    }
}
