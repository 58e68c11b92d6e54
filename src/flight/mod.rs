//! Quadrotor model: parameters and kinodynamic limits, rotations, and the differential-flatness
//! map with its reverse-mode gradient.
//!
//! The flatness map turns the flat outputs of a polynomial trajectory (velocity, acceleration,
//! jerk, yaw and yaw rate) into what the vehicle must do: collective thrust, attitude and body
//! rates (paper Sec. IV, "net thrust … calculated based on differential flatness"). Its heading
//! construction stays regular through inverted flight, which aerobatics must cross; see
//! [`flatness`] for the construction and its one (avoidable) singular set.

pub mod flatness;
pub mod params;
pub mod rotation;

pub use flatness::{FlatGrad, FlatOutput, FlatnessMap};
pub use params::{Heading, Quadrotor};
