//! Optimization: L-BFGS, penalties, and the spatial-temporal trajectory optimizer of the
//! paper's post-processing (Sec. IV): minimize `L_s + L_T + L_att` over MINCO waypoints and
//! durations subject to speed, thrust, body-rate and corridor constraints (as integrated
//! smoothed-L1 penalties), solved hierarchically — first without the z body-rate limit, then
//! warm-started with every constraint — and checked afterwards on a dense sampling.

pub mod constraints;
pub mod file;
pub mod lbfgs;
pub mod penalty;
pub mod problem;
pub mod report;
pub mod spatial_temporal;

pub use file::{TRAJECTORY_FORMAT, TrajectoryFile};
pub use lbfgs::{LbfgsParams, LbfgsResult, LbfgsStatus};
pub use problem::{Problem, ProblemError, Settings, Waypoint};
pub use report::{Report, Violation};
pub use spatial_temporal::{
    Clearance, Solution, SpatialTemporal, StageKind, StageReport, solve, solve_until, solve_with,
};
