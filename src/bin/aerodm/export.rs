//! `aerodm export`: a trajectory file for another tool.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

use aerodm::io::read_json;
use aerodm::optim::TrajectoryFile;

#[derive(Args)]
pub struct ExportArgs {
    /// A trajectory file from `aerodm optimize`.
    trajectory: PathBuf,
    /// The format to write.
    #[arg(long, value_enum)]
    format: aerodm::export::Format,
    /// The file to write.
    #[arg(short, long)]
    output: PathBuf,
    /// Full-state CSV sample rate (Hz).
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Skybrush Bézier fit tolerance (m).
    #[arg(long, default_value_t = 0.001)]
    tolerance: f64,
    /// Crazyflie: split pieces longer than this (s).
    #[arg(long, default_value_t = 60.0)]
    max_piece_duration: f64,
    /// Replace an existing file.
    #[arg(long)]
    overwrite: bool,
}

pub fn run(args: &ExportArgs) -> Result<ExitCode> {
    let file: TrajectoryFile = read_json(&args.trajectory)?;
    let options = aerodm::export::Options {
        rate_hz: args.rate,
        tolerance: args.tolerance,
        max_piece_duration: args.max_piece_duration,
    };
    let summary = aerodm::export::export(
        &file,
        &args.trajectory.display().to_string(),
        args.format,
        &args.output,
        &options,
        args.overwrite,
    )?;
    eprintln!("{}: {} items, max position error {:.2e} m", args.output.display(), summary.items, summary.max_error);
    for n in &summary.notes {
        eprintln!("note: {n}");
    }
    Ok(ExitCode::SUCCESS)
}
