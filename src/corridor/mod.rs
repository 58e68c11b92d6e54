//! Safe flight corridors: convex polytopes of free space covering a path, from FIRI.
//!
//! - [`lp`]: Seidel's LP for the small programs (Chebyshev centers, intersections).
//! - [`polytope`]: H-polytope operations on the shared [`crate::base::Polytope`] type.
//! - [`cloud`]: the venue's obstacle surfaces as samples with a proven cover distance.
//! - [`mod@firi`]: one polytope around a seed segment, and the MVIE.
//!
//! [`CorridorBuilder::along`] walks a path (the frames of a primitive) as Aerobatic-Planner does
//! (`docs/reference/algorithms.md` §3.4): the first polytope is seeded at the first segment; when a frame
//! leaves the current polytope, the next is seeded at the segment from the last frame inside
//! to that frame, so consecutive polytopes share a frame and always intersect. A polytope is
//! dropped as redundant when the next one holds every frame it covers. Each polytope is the
//! local box around its seed (±`range`) clipped to the venue bounds shrunk by the drone radius
//! and the margin, and keeps `drone_radius + cover + margin` from every obstacle sample, hence
//! at least the drone radius plus the margin from the exact geometry — unless a frame itself is
//! closer, where faces stop at the frame.

pub mod cloud;
pub mod firi;
pub mod lp;
pub mod polytope;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use cloud::ObstacleCloud;
pub use firi::{Ellipsoid, FiriError, FiriSettings, firi};

use crate::base::Polytope;
use crate::world::World;

/// Corridor settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorridorSettings {
    /// Spacing of the obstacle surface samples (m).
    pub spacing: f64,
    /// FIRI rounds per polytope.
    pub iterations: usize,
    /// Half-width added around each seed segment for its local box (m; GCOPTER: 3).
    pub range: f64,
    /// Clearance each polytope keeps beyond the drone radius and the sampling cover, from the
    /// obstacles and from the venue bounds (m). It should be at least the optimizer's
    /// `corridor_tolerance`, which a trajectory may use beyond its polytope.
    pub margin: f64,
}

impl Default for CorridorSettings {
    fn default() -> Self {
        CorridorSettings { spacing: 0.1, iterations: 4, range: 3.0, margin: 0.05 }
    }
}

/// Polytopes along a path and the frames each covers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Corridor {
    /// The polytopes, in path order.
    pub polytopes: Vec<Polytope>,
    /// `(first, last)` frame index each polytope holds; consecutive spans share their boundary
    /// frame (`spans[j].1 == spans[j + 1].0`).
    pub spans: Vec<(usize, usize)>,
}

/// Builds corridors in one venue.
pub struct CorridorBuilder<'w> {
    /// The venue.
    pub world: &'w World,
    /// Its obstacle samples.
    pub cloud: ObstacleCloud,
    /// The settings.
    pub settings: CorridorSettings,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

/// Why a corridor could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CorridorError {
    /// Fewer than two frames.
    #[error("a corridor needs at least 2 frames, got {0}")]
    TooShort(usize),
    /// A frame is not finite.
    #[error("frame {0} is not finite")]
    NotFinite(usize),
    /// FIRI failed at a frame.
    #[error("frame {frame}: {source}")]
    Firi {
        /// The frame.
        frame: usize,
        /// Why.
        source: FiriError,
    },
}

impl<'w> CorridorBuilder<'w> {
    /// Samples the venue's obstacles (a one-off cost per venue).
    pub fn new(world: &'w World, settings: CorridorSettings) -> CorridorBuilder<'w> {
        let r = world.scene.drone_radius + settings.margin;
        let (lo, hi) = (world.scene.bounds.lo().add_scalar(r), world.scene.bounds.hi().add_scalar(-r));
        CorridorBuilder { world, cloud: ObstacleCloud::from_world(world, settings.spacing), settings, lo, hi }
    }

    /// What each face keeps from the obstacle samples (m).
    pub fn inflate(&self) -> f64 {
        self.world.scene.drone_radius + self.cloud.cover + self.settings.margin
    }

    /// The box polytopes are clipped to: the bounds shrunk by the drone radius and the margin.
    pub fn flyable(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.lo, self.hi)
    }

    /// One polytope around the segment `a–b`. Its box is the local box clipped to the venue's
    /// (shrunk) box, but always holds the seed: a frame nearer a wall than the margin keeps
    /// the polytope's face at the frame.
    pub fn polytope(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Result<Polytope, FiriError> {
        let r = self.settings.range;
        let lo = a.inf(b).add_scalar(-r).sup(&self.lo).inf(&a.inf(b));
        let hi = a.sup(b).add_scalar(r).inf(&self.hi).sup(&a.sup(b));
        let pts = self.cloud.in_box(&lo.add_scalar(-self.inflate()), &hi.add_scalar(self.inflate()));
        firi(&lo, &hi, &pts, a, b, &FiriSettings { iterations: self.settings.iterations, inflate: self.inflate() })
            .map(|(p, _)| p)
    }

    /// Polytopes covering the polyline through `path`.
    pub fn along(&self, path: &[Vector3<f64>]) -> Result<Corridor, CorridorError> {
        let n = path.len();
        if n < 2 {
            return Err(CorridorError::TooShort(n));
        }
        if let Some(k) = path.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(CorridorError::NotFinite(k));
        }
        let tol = 1e-7;
        let mut polytopes =
            vec![self.polytope(&path[0], &path[1]).map_err(|source| CorridorError::Firi { frame: 0, source })?];
        let mut spans = Vec::new();
        let mut first = 0;
        let mut k = 1;
        loop {
            let cur = polytopes.last().expect("one polytope at least");
            while k < n && cur.contains(&path[k], tol) {
                k += 1;
            }
            if k == n {
                spans.push((first, n - 1));
                break;
            }
            spans.push((first, k - 1));
            polytopes.push(
                self.polytope(&path[k - 1], &path[k]).map_err(|source| CorridorError::Firi { frame: k - 1, source })?,
            );
            first = k - 1;
            k += 1;
        }
        // Drop a polytope whose frames the next one holds (the boundary frame it shares with the
        // previous one included), so the previous and the next still share a frame.
        let mut j = 0;
        while j + 1 < polytopes.len() {
            let (s, e) = spans[j];
            if (s..=e).all(|f| polytopes[j + 1].contains(&path[f], tol)) {
                polytopes.remove(j);
                spans.remove(j);
                spans[j].0 = s;
            } else {
                j += 1;
            }
        }
        Ok(Corridor { polytopes, spans })
    }
}
