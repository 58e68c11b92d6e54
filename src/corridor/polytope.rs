//! Operations on H-polytopes (the optimizer's [`Polytope`] type): containment, the deepest
//! interior point (Chebyshev center, an LP), intersection tests, vertex enumeration, and
//! uniform samples inside (for independent collision checks).

use nalgebra::{Matrix3, Vector3};
use rand::Rng;

use super::lp::{LpResult, maximize};
use crate::base::Polytope;

impl Polytope {
    /// A polytope from unit-normal faces `(n, d)`: `n·p ≤ d`.
    pub fn from_faces(faces: &[(Vector3<f64>, f64)]) -> Polytope {
        Polytope { a: faces.iter().map(|(n, _)| [n.x, n.y, n.z]).collect(), b: faces.iter().map(|(_, d)| *d).collect() }
    }

    /// The axis-aligned box `[lo, hi]`.
    pub fn from_box(lo: &Vector3<f64>, hi: &Vector3<f64>) -> Polytope {
        crate::base::Aabb { min: (*lo).into(), max: (*hi).into() }.polytope()
    }

    /// Whether `p` is inside, up to `tol` metres outside a face.
    pub fn contains(&self, p: &Vector3<f64>, tol: f64) -> bool {
        self.violation(p) <= tol
    }

    /// The center and radius of the largest ball inside (`None` if empty). `half_width` bounds
    /// the search box around `near` (the LP needs a bounded domain).
    pub fn chebyshev(&self, near: &Vector3<f64>, half_width: f64) -> Option<(Vector3<f64>, f64)> {
        chebyshev_of(&self.unit_faces(), near, half_width)
    }

    /// The largest ball inside both `self` and `other` (`None` if they do not intersect).
    pub fn intersection_ball(
        &self,
        other: &Polytope,
        near: &Vector3<f64>,
        half_width: f64,
    ) -> Option<(Vector3<f64>, f64)> {
        let mut f = self.unit_faces();
        f.extend(other.unit_faces());
        chebyshev_of(&f, near, half_width)
    }

    /// The vertices (each the intersection of three faces inside all the others), deduplicated
    /// to 1e-7 m. Brute force over face triples: polytopes here have tens of faces.
    pub fn vertices(&self) -> Vec<Vector3<f64>> {
        let f = self.unit_faces();
        let m = f.len();
        let mut out: Vec<Vector3<f64>> = Vec::new();
        for i in 0..m {
            for j in i + 1..m {
                for k in j + 1..m {
                    let a = Matrix3::from_rows(&[f[i].0.transpose(), f[j].0.transpose(), f[k].0.transpose()]);
                    if a.determinant().abs() < 1e-12 {
                        continue;
                    }
                    let Some(v) = a.lu().solve(&Vector3::new(f[i].1, f[j].1, f[k].1)) else { continue };
                    if f.iter().all(|(n, d)| n.dot(&v) <= d + 1e-9) && !out.iter().any(|w| (w - v).norm() < 1e-7) {
                        out.push(v);
                    }
                }
            }
        }
        out
    }

    /// `count` points drawn uniformly inside (rejection sampling in the vertices' bounding box).
    pub fn sample_inside(&self, count: usize, rng: &mut impl Rng) -> Vec<Vector3<f64>> {
        let v = self.vertices();
        if v.is_empty() {
            return Vec::new();
        }
        let lo = v.iter().fold(v[0], |m, p| m.inf(p));
        let hi = v.iter().fold(v[0], |m, p| m.sup(p));
        let mut out = Vec::with_capacity(count);
        let mut tries = 0;
        while out.len() < count && tries < 1000 * count {
            tries += 1;
            let p = Vector3::from_fn(|k, _| if hi[k] > lo[k] { rng.random_range(lo[k]..hi[k]) } else { lo[k] });
            if self.contains(&p, 0.0) {
                out.push(p);
            }
        }
        out
    }
}

/// Chebyshev center of unit-normal faces: max t s.t. n·x + t ≤ d.
pub(crate) fn chebyshev_of(
    faces: &[(Vector3<f64>, f64)],
    near: &Vector3<f64>,
    half_width: f64,
) -> Option<(Vector3<f64>, f64)> {
    let a: Vec<Vec<f64>> = faces.iter().map(|(n, _)| vec![n.x, n.y, n.z, 1.0]).collect();
    let b: Vec<f64> = faces.iter().map(|(_, d)| *d).collect();
    let lo = [near.x - half_width, near.y - half_width, near.z - half_width, -half_width];
    let hi = [near.x + half_width, near.y + half_width, near.z + half_width, half_width];
    match maximize(&[0.0, 0.0, 0.0, 1.0], &a, &b, &lo, &hi) {
        LpResult::Optimal(x) if x[3] >= 0.0 => Some((Vector3::new(x[0], x[1], x[2]), x[3])),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_center_vertices_and_intersections() {
        let p = Polytope::from_box(&Vector3::new(0.0, 0.0, 0.0), &Vector3::new(4.0, 2.0, 1.0));
        let (c, r) = p.chebyshev(&Vector3::zeros(), 10.0).unwrap();
        assert!(
            (r - 0.5).abs() < 1e-9 && (c.z - 0.5).abs() < 1e-9 && c.x >= 0.5 - 1e-9 && c.x <= 3.5 + 1e-9,
            "{c} {r}"
        );
        let v = p.vertices();
        assert_eq!(v.len(), 8);
        assert!(v.iter().any(|w| (w - Vector3::new(4.0, 2.0, 1.0)).norm() < 1e-12));
        let q = Polytope::from_box(&Vector3::new(3.0, 1.0, 0.5), &Vector3::new(5.0, 3.0, 3.0));
        let (c, r) = p.intersection_ball(&q, &Vector3::zeros(), 10.0).unwrap();
        assert!((r - 0.25).abs() < 1e-9 && p.contains(&c, 1e-9) && q.contains(&c, 1e-9));
        let far = Polytope::from_box(&Vector3::new(5.0, 0.0, 0.0), &Vector3::new(6.0, 1.0, 1.0));
        assert!(p.intersection_ball(&far, &Vector3::zeros(), 10.0).is_none());
        // A cut corner: 7 vertices of the cube survive plus 3 new ones.
        let mut cut = Polytope::from_box(&Vector3::zeros(), &Vector3::new(1.0, 1.0, 1.0));
        cut.a.push([1.0, 1.0, 1.0]);
        cut.b.push(2.5);
        assert_eq!(cut.vertices().len(), 10);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        let s = cut.sample_inside(500, &mut rng);
        assert_eq!(s.len(), 500);
        assert!(s.iter().all(|x| x.sum() <= 2.5 + 1e-12));
    }
}
