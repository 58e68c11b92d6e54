//! Triangle meshes of the primitive shapes (for render meshes and for mesh round-trip tests).

use std::f64::consts::{PI, TAU};

use nalgebra::{Rotation3, Vector3};

use super::mesh::TriangleMesh;
use super::scene::Shape;

/// Segments around a circle.
pub const SEGMENTS: usize = 24;
/// Ring steps from pole to pole of a sphere (a capsule's caps use half as many each).
pub const SPHERE_STEPS: usize = 12;

fn box_mesh(center: Vector3<f64>, half: Vector3<f64>, yaw: f64) -> TriangleMesh {
    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    let vertices = (0..8)
        .map(|i| {
            let s = Vector3::new(
                if i & 1 == 0 { -1.0 } else { 1.0 },
                if i & 2 == 0 { -1.0 } else { 1.0 },
                if i & 4 == 0 { -1.0 } else { 1.0 },
            );
            center + rot * half.component_mul(&s)
        })
        .collect();
    // Outward, counter-clockwise faces.
    let triangles = vec![
        [0, 2, 1],
        [1, 2, 3], // -z
        [4, 5, 6],
        [5, 7, 6], // +z
        [0, 1, 4],
        [1, 5, 4], // -y
        [2, 6, 3],
        [3, 6, 7], // +y
        [0, 4, 2],
        [2, 4, 6], // -x
        [1, 3, 5],
        [3, 7, 5], // +x
    ];
    TriangleMesh { vertices, triangles }
}

/// A closed surface of revolution about z from a profile of `(radius, z)` points, bottom to top;
/// the first and last points must have radius 0 (poles).
fn revolve(center: Vector3<f64>, profile: &[(f64, f64)]) -> TriangleMesh {
    let mut vertices = vec![center + Vector3::new(0.0, 0.0, profile[0].1)];
    let rings = &profile[1..profile.len() - 1];
    for &(r, z) in rings {
        for s in 0..SEGMENTS {
            let a = TAU * s as f64 / SEGMENTS as f64;
            vertices.push(center + Vector3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    let top = vertices.len() as u32;
    vertices.push(center + Vector3::new(0.0, 0.0, profile[profile.len() - 1].1));
    let n = SEGMENTS as u32;
    let ring = |k: u32, s: u32| 1 + k * n + (s % n);
    let mut triangles = Vec::new();
    for s in 0..n {
        triangles.push([0, ring(0, s + 1), ring(0, s)]);
    }
    for k in 0..rings.len() as u32 - 1 {
        for s in 0..n {
            triangles.push([ring(k, s), ring(k, s + 1), ring(k + 1, s)]);
            triangles.push([ring(k, s + 1), ring(k + 1, s + 1), ring(k + 1, s)]);
        }
    }
    let last = rings.len() as u32 - 1;
    for s in 0..n {
        triangles.push([top, ring(last, s), ring(last, s + 1)]);
    }
    TriangleMesh { vertices, triangles }
}

fn sphere_profile(radius: f64, z0: f64, from: f64, to: f64, steps: usize) -> Vec<(f64, f64)> {
    (0..=steps)
        .map(|i| {
            let a = from + (to - from) * i as f64 / steps as f64;
            (radius * a.sin(), z0 - radius * a.cos())
        })
        .collect()
}

/// A closed, outward-oriented triangle mesh of a primitive shape (`None` for meshes).
pub fn tessellate(shape: &Shape) -> Option<TriangleMesh> {
    Some(match shape {
        Shape::Box { center, half_extents, yaw } => {
            box_mesh(Vector3::from(*center), Vector3::from(*half_extents), *yaw)
        }
        Shape::Cylinder { base, radius, height } => {
            revolve(Vector3::from(*base), &[(0.0, 0.0), (*radius, 0.0), (*radius, *height), (0.0, *height)])
        }
        Shape::Sphere { center, radius } => {
            revolve(Vector3::from(*center), &sphere_profile(*radius, 0.0, 0.0, PI, SPHERE_STEPS))
        }
        Shape::Capsule { a, b, radius } => {
            let (a, b) = (Vector3::from(*a), Vector3::from(*b));
            let axis = b - a;
            let len = axis.norm();
            let mut profile = sphere_profile(*radius, 0.0, 0.0, PI / 2.0, SPHERE_STEPS / 2);
            profile.extend(sphere_profile(*radius, len, PI / 2.0, PI, SPHERE_STEPS / 2));
            let mut m = revolve(Vector3::zeros(), &profile);
            let rot = Rotation3::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
                if axis.z < 0.0 { Rotation3::from_axis_angle(&Vector3::x_axis(), PI) } else { Rotation3::identity() }
            });
            for v in &mut m.vertices {
                *v = a + rot * *v;
            }
            m
        }
        Shape::Mesh { .. } => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_tessellate_to_closed_outward_meshes() {
        let shapes = [
            Shape::Box { center: [1.0, 2.0, 3.0], half_extents: [0.5, 1.0, 2.0], yaw: 0.4 },
            Shape::Cylinder { base: [0.0, 0.0, 0.0], radius: 0.3, height: 2.0 },
            Shape::Sphere { center: [0.0, 1.0, 2.0], radius: 1.5 },
            Shape::Capsule { a: [0.0, 0.0, 1.0], b: [3.0, 1.0, 2.0], radius: 0.4 },
        ];
        for s in &shapes {
            let m = tessellate(s).unwrap();
            assert!(m.is_closed_manifold(), "{s:?}");
            // Outward: positive signed volume.
            let vol: f64 = m
                .triangles
                .iter()
                .map(|t| {
                    let (a, b, c) = (m.vertices[t[0] as usize], m.vertices[t[1] as usize], m.vertices[t[2] as usize]);
                    a.dot(&b.cross(&c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "{s:?}: volume {vol}");
        }
    }
}
