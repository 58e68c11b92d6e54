//! The paper's experiments and the checks of each stage, as library functions the CLI drives
//! and reports render. [`postprocess`]: noisy expert primitives through post-processing and
//! simulated flight.

pub mod postprocess;
