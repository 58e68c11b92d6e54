//! The venue: scene files, exact geometry, the signed distance field, collision checks, venue
//! generators and meshes.
//!
//! The paper's sampler needs a signed distance field with gradients (its guidance cost
//! `g_c = d − sdf(τ)` where `sdf ≤ d`, Sec. III-E) and a coarse check `sdf(τ_i) < 0` on frames;
//! its success rate needs a precise check on every frame and on the interpolated path between
//! frames. [`World`] holds the exact geometry (parry3d), [`SdfGrid`] the sampled field.

pub mod geometry;
pub mod import;
pub mod info;
pub mod mesh;
pub mod scene;
pub mod sdf;
pub mod sdf_figure;
pub mod tessellate;
pub mod venues;

pub use geometry::{Body, CheckReport, Collision, World};
pub use scene::{Obstacle, Scene, SceneError, Shape, StartPose};
pub use sdf::{SdfError, SdfGrid};
