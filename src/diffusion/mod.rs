//! The AeroDM denoiser (paper Sec. III-C/D): a pre-LayerNorm transformer over the 5 history
//! frames and the 60 noisy frames (self-attention between them) with the conditions — step,
//! target, action — as three tokens for cross-attention; it predicts the clean primitive.
//! The architecture is specified in DESIGN.md ("The denoiser") and mirrored by
//! `bench/torch_reference.py`; parameter names are the same in both.

pub mod fast;
pub mod kernels;
pub mod eval;
pub mod model;
pub mod sampler;
pub mod schedule;
pub mod train;

pub use model::{Batch, BlockWeights, Config, Denoiser, Path};
