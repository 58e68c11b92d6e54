//! The trajectory file written by `aerodm optimize` and read by later stages (export, editor).

use serde::{Deserialize, Serialize};

use super::report::Report;
use crate::flight::Quadrotor;
use crate::minco::Trajectory;

/// Format tag of [`TrajectoryFile`].
pub const TRAJECTORY_FORMAT: &str = "aerodm.trajectory";

/// An optimized trajectory with the vehicle it was made for and its post-check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryFile {
    /// Always [`TRAJECTORY_FORMAT`].
    pub format: String,
    /// Version of this layout.
    pub version: u32,
    /// aerodm version that wrote it.
    pub aerodm: String,
    /// The vehicle and limits.
    pub vehicle: Quadrotor,
    /// The trajectory: pieces with durations and ascending-power coefficients (x, y, z).
    pub trajectory: Trajectory,
    /// The post-check.
    pub report: Report,
    /// The problem it was optimized from (with its settings), to reproduce it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub problem: Option<super::Problem>,
    /// The seed of the randomness that produced it. The optimizer itself is deterministic
    /// (`null`); routines sampled by the diffusion model record their sampler seed here.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl TrajectoryFile {
    /// Wraps a solved trajectory.
    pub fn new(vehicle: Quadrotor, trajectory: Trajectory, report: Report) -> Self {
        TrajectoryFile {
            format: TRAJECTORY_FORMAT.to_string(),
            version: 1,
            aerodm: env!("CARGO_PKG_VERSION").to_string(),
            vehicle,
            trajectory,
            report,
            problem: None,
            seed: None,
        }
    }

    /// Records the problem the trajectory came from.
    pub fn with_problem(mut self, problem: super::Problem) -> Self {
        self.problem = Some(problem);
        self
    }
}
