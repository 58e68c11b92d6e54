//! The paper's experiments and the checks of each stage, as library functions the CLI drives
//! and reports render. [`collision`]: the paper's Table I (guided, checked generation and its
//! ablations in cluttered venues) and its report. [`guidance`]: the sweep behind the guidance
//! defaults. [`postprocess`]: noisy expert primitives through post-processing and simulated
//! flight. [`crate::base::stats()`]: the one distribution summary the reports and benchmarks use.

pub mod collision;
pub mod guidance;
pub mod paper;
pub mod postprocess;
