//! The integration tests, one binary (each file of this folder a module): built and linked once
//! instead of once per file, and sharing what is costly to make — the tiny model of
//! [`common::trained_model`] is trained once per run.

mod bad_files;
mod bad_input;
mod classifier;
mod cli;
mod common;
mod dataset;
mod examples;
mod exports;
mod full_disk;
mod fuzz_corpus;
mod generate;
mod kill;
// The editor's planner systems: only with the editor built in.
#[cfg(feature = "editor")]
mod live;
mod postprocess;
mod routine;
mod scene_cli;
mod show;
mod snapshots;
mod training;
mod world;
