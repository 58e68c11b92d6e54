//! MINCO, the minimum-control trajectory class of Wang et al. (T-RO 2022) that the paper's
//! post-processing and our expert dataset use (paper Sec. IV: "the MINCO class is used as the
//! trajectory representation"), and the [`Trajectory`] type it produces.
//!
//! For `s = 3` (minimum jerk, quintic pieces) and `s = 4` (minimum snap, 7th-order pieces) the
//! coefficients follow from the inner waypoints and piece durations by one banded linear
//! solve; [`Minco::propagate_grad`] turns gradients with respect to the coefficients and
//! durations into gradients with respect to the waypoints and durations by one adjoint solve.
//! Both cost O(N) in the number of pieces.

pub mod attitude;
pub mod band;
pub mod solver;
pub mod trajectory;

pub use attitude::{AttitudeTrack, Sample};
pub use solver::{Minco, MincoError};
pub use trajectory::{Piece, State, Trajectory, falling_factorial, sample_times, smoothstep};
