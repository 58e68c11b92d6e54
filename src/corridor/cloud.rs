//! The venue's obstacle surfaces as a point cloud for FIRI, with a bound on how far any
//! surface point is from its nearest sample, so a polytope kept `inflate` away from every
//! sample is provably `inflate − cover` away from the exact geometry.
//!
//! Every obstacle's surface is triangulated (primitive shapes by [`crate::world::tessellate`], meshes as they
//! are) and each triangle is sampled in rows parallel to its longest edge at most `spacing`
//! apart, with samples at most `spacing` apart along each row (so thin, tall triangles such as
//! a trunk's sides cost what their area needs). `cover` adds the tessellation's sagitta: how
//! far the true curved surface bulges beyond its triangles.

use std::collections::HashMap;

use nalgebra::Vector3;

use crate::world::World;
use crate::world::mesh::TriangleMesh;
use crate::world::scene::Shape;
use crate::world::tessellate::{SEGMENTS, SPHERE_STEPS};

/// Obstacle surface samples with a spatial hash.
pub struct ObstacleCloud {
    /// All samples (m).
    pub points: Vec<Vector3<f64>>,
    /// Sample spacing (m).
    pub spacing: f64,
    /// Largest distance from any obstacle surface point to its nearest sample (m).
    pub cover: f64,
    cell: f64,
    cells: HashMap<[i32; 3], Vec<u32>>,
}

fn sample_triangle(a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>, h: f64, out: &mut Vec<Vector3<f64>>) {
    // Base = the longest edge (p0 → p1), apex p2.
    let e = [(b - a).norm(), (c - b).norm(), (a - c).norm()];
    let (p0, p1, p2) = if e[0] >= e[1] && e[0] >= e[2] {
        (a, b, c)
    } else if e[1] >= e[2] {
        (b, c, a)
    } else {
        (c, a, b)
    };
    let base = p1 - p0;
    let blen = base.norm();
    if blen < 1e-12 {
        out.push(p0);
        return;
    }
    let u = base / blen;
    let height = (p2 - p0 - u * u.dot(&(p2 - p0))).norm();
    let rows = (height / h).ceil().max(1.0) as usize;
    for r in 0..=rows {
        let s = r as f64 / rows as f64;
        // The row at fraction s of the way to the apex runs from p0 + s(p2 − p0) to p1 + s(p2 − p1).
        let (q0, q1) = (p0 + (p2 - p0) * s, p1 + (p2 - p1) * s);
        let len = (q1 - q0).norm();
        let n = (len / h).ceil().max(1.0) as usize;
        for k in 0..=n {
            out.push(q0 + (q1 - q0) * (k as f64 / n as f64));
        }
        if r == rows {
            break;
        }
    }
}

/// How far a shape's true surface lies outside its tessellation (m).
fn sagitta(shape: &Shape) -> f64 {
    use std::f64::consts::PI;
    match shape {
        Shape::Box { .. } | Shape::Mesh { .. } => 0.0,
        Shape::Cylinder { radius, .. } => radius * (1.0 - (PI / SEGMENTS as f64).cos()),
        // A facet of the latitude-longitude grid spans at most one ring step and one segment;
        // its circumradius subtends less than the larger step, which bounds the bulge.
        Shape::Sphere { radius, .. } | Shape::Capsule { radius, .. } => {
            let step = (PI / SPHERE_STEPS as f64).max(2.0 * PI / SEGMENTS as f64);
            radius * (1.0 - step.cos())
        }
    }
}

impl ObstacleCloud {
    /// Samples every obstacle of `world` at `spacing` metres.
    pub fn from_world(world: &World, spacing: f64) -> ObstacleCloud {
        let h = spacing.max(1e-3);
        let mut points = Vec::new();
        let mut bulge: f64 = 0.0;
        for (i, o) in world.scene.obstacles.iter().enumerate() {
            let Some(TriangleMesh { vertices: verts, triangles: tris }) = world.surface(i) else { continue };
            bulge = bulge.max(sagitta(&o.shape));
            for t in &tris {
                sample_triangle(verts[t[0] as usize], verts[t[1] as usize], verts[t[2] as usize], h, &mut points);
            }
        }
        // Within a row samples are ≤ h apart and rows are ≤ h apart, so every surface point is
        // within h·√2/2·… of a sample; h itself is a safe round bound (checked in the tests).
        let cell = 0.5;
        let mut cells: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell)).or_default().push(i as u32);
        }
        ObstacleCloud { points, spacing: h, cover: h + bulge, cell, cells }
    }

    fn key(p: &Vector3<f64>, cell: f64) -> [i32; 3] {
        [(p.x / cell).floor() as i32, (p.y / cell).floor() as i32, (p.z / cell).floor() as i32]
    }

    /// The samples inside the box `[lo, hi]`.
    pub fn in_box(&self, lo: &Vector3<f64>, hi: &Vector3<f64>) -> Vec<Vector3<f64>> {
        let (a, b) = (Self::key(lo, self.cell), Self::key(hi, self.cell));
        let mut out = Vec::new();
        let span = |k: usize| (b[k] - a[k]).max(0) as usize + 1;
        if span(0) * span(1) * span(2) > 4 * self.cells.len() {
            // A box larger than the venue: scan everything.
            out.extend(self.points.iter().filter(|p| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])));
            return out;
        }
        for x in a[0]..=b[0] {
            for y in a[1]..=b[1] {
                for z in a[2]..=b[2] {
                    if let Some(ids) = self.cells.get(&[x, y, z]) {
                        out.extend(
                            ids.iter()
                                .map(|&i| self.points[i as usize])
                                .filter(|p| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])),
                        );
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_surface_point_is_within_cover_of_a_sample() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let h = 0.1;
        for _ in 0..40 {
            // Random triangles, from equilateral to needle-thin.
            let a = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let b = a + Vector3::from_fn(|_, _| rng.random_range(-3.0..3.0));
            let c = a
                + (b - a) * rng.random_range(0.0..1.0)
                + Vector3::from_fn(|_, _| rng.random_range(-0.3..0.3)) * rng.random_range(0.01..3.0);
            let mut s = Vec::new();
            sample_triangle(a, b, c, h, &mut s);
            for _ in 0..300 {
                let (mut u, mut v) = (rng.random_range(0.0..1.0), rng.random_range(0.0..1.0));
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                let q = a + (b - a) * u + (c - a) * v;
                let d = s.iter().map(|p| (p - q).norm()).fold(f64::INFINITY, f64::min);
                assert!(d <= h, "surface point {d} m from the nearest sample");
            }
        }
    }
}
