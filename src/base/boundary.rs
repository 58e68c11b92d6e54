//! The state at a trajectory's end: what the optimizer holds fixed there, what a frames file
//! carries at its first and last frame, what chains one primitive to the next.

use serde::{Deserialize, Serialize};

/// Derivatives of the trajectory at its start or end (position comes from the waypoints).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoundaryState {
    /// Velocity (m/s).
    pub vel: [f64; 3],
    /// Acceleration (m/s²).
    pub acc: [f64; 3],
    /// Jerk (m/s³), used when the order is 4.
    pub jerk: [f64; 3],
}
