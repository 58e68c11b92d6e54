//! The plain data every stage shares, below all of them: frames and their files
//! ([`frames`]), a trajectory end's state ([`boundary`]), boxes ([`aabb`]) and convex polytopes
//! ([`polytope`]), the z-up ↔ y-up axes map ([`axes`]), the distance field the optimizer and the guidance see ([`field`]) and the one
//! distribution summary of the reports ([`mod@stats`]). It depends on [`crate::flight`] and
//! [`crate::minco`] only (to sample a trajectory into frames).

pub mod aabb;
pub mod axes;
pub mod boundary;
pub mod field;
pub mod frames;
pub mod polytope;
pub mod stats;

pub use aabb::Aabb;
pub use boundary::BoundaryState;
pub use field::DistanceField;
pub use frames::{
    DT, FRAME_DIM, FRAMES_FORMAT, Frame, Frames, FramesFile, Hold, departure, frame_body_z, frame_pos, frame_rot,
    make_frame,
};
pub use polytope::Polytope;
pub use stats::{ErrorStats, stats};
