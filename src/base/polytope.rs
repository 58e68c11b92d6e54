//! Convex polytopes in H-representation: the corridor FIRI grows, the optimizer keeps each
//! piece in. (Building and querying them — Chebyshev centres, vertices — is in
//! [`crate::corridor`].)

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A convex polytope `{p : A p ≤ b}` in H-representation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Polytope {
    /// Face normals (rows of A); need not be unit length.
    pub a: Vec<[f64; 3]>,
    /// Offsets.
    pub b: Vec<f64>,
}

impl Polytope {
    /// Faces normalized to unit normals: `(n, d)` with `n·p ≤ d` inside.
    pub fn unit_faces(&self) -> Vec<(Vector3<f64>, f64)> {
        self.a
            .iter()
            .zip(&self.b)
            .map(|(a, &b)| {
                let n = Vector3::from(*a);
                let len = n.norm();
                (n / len, b / len)
            })
            .collect()
    }

    /// Largest signed distance of `p` outside any face (≤ 0 inside).
    pub fn violation(&self, p: &Vector3<f64>) -> f64 {
        self.unit_faces().iter().fold(f64::NEG_INFINITY, |m, (n, d)| m.max(n.dot(p) - d))
    }
}
