//! Axis-aligned boxes: a venue's bounds, the volume a trajectory must stay in.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::Polytope;

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aabb {
    /// Lower corner (m).
    pub min: [f64; 3],
    /// Upper corner (m).
    pub max: [f64; 3],
}

impl Aabb {
    /// Lower corner.
    pub fn lo(&self) -> Vector3<f64> {
        Vector3::from(self.min)
    }
    /// Upper corner.
    pub fn hi(&self) -> Vector3<f64> {
        Vector3::from(self.max)
    }
    /// Whether `p` lies inside (boundary included).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }
    /// Volume (m³).
    pub fn volume(&self) -> f64 {
        (0..3).map(|k| self.max[k] - self.min[k]).product()
    }
    /// The box as a polytope.
    pub fn polytope(&self) -> Polytope {
        Polytope {
            a: vec![
                [1.0, 0.0, 0.0],
                [-1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.0, 0.0, -1.0],
            ],
            b: vec![self.max[0], -self.min[0], self.max[1], -self.min[1], self.max[2], -self.min[2]],
        }
    }
}
