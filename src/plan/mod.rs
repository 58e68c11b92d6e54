//! A routine end to end. [`postprocess`]: dense frames → key frames → corridor → hierarchical
//! optimization → a checked trajectory.

pub mod generate;
pub mod live;
pub mod postprocess;
pub mod preview;

pub use postprocess::{
    FeasibilityReport, LabeledFrames, PostError, PostProcessor, PostResult, PostSettings, Segment, keyframes,
};
