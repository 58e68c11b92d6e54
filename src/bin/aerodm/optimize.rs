//! `aerodm optimize`: a problem file into a flyable trajectory.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

use aerodm::io::{read_json, write_json};
use aerodm::optim::{Problem, TrajectoryFile, solve};

use crate::vehicle::VehicleArgs;

#[derive(Args)]
pub struct OptimizeArgs {
    /// Problem file (JSON): waypoints with optional key body-z, times, radius; start/end
    /// states; optional polytopes; vehicle; settings.
    problem: PathBuf,
    /// Where to write the trajectory (JSON).
    #[arg(short, long)]
    output: PathBuf,
    /// Where to write the report (JSON).
    #[arg(long)]
    report: Option<PathBuf>,
    #[command(flatten)]
    vehicle: VehicleArgs,
    /// Solve in one stage with every limit (the ablation of the hierarchical solve).
    #[arg(long)]
    single_stage: bool,
    /// Write the trajectory even if it fails the post-check (for inspection).
    #[arg(long)]
    keep_failed: bool,
    /// Replace existing output files.
    #[arg(long)]
    overwrite: bool,
}

pub fn run(args: &OptimizeArgs) -> Result<ExitCode> {
    aerodm::io::distinct_outputs(&[("--output", Some(&args.output)), ("--report", args.report.as_deref())])
        .map_err(anyhow::Error::msg)?;
    let mut problem: Problem = read_json(&args.problem)?;
    problem.vehicle = args.vehicle.apply(problem.vehicle)?;
    if args.single_stage {
        problem.settings.hierarchical = false;
    }
    let solution = solve(&problem).map_err(|e| anyhow::anyhow!("{}: {e}", args.problem.display()))?;
    let report = &solution.report;
    if let Some(path) = &args.report {
        write_json(path, report, args.overwrite)?;
    }
    if report.passed || args.keep_failed {
        let file = TrajectoryFile::new(problem.vehicle, solution.trajectory.clone(), report.clone())
            .with_problem(problem.clone());
        write_json(&args.output, &file, args.overwrite)?;
    }
    eprintln!(
        "{}: {} pieces, {:.2} s flight, max speed {:.2} m/s, thrust {:.2}..{:.2} m/s², rotors {:.2}..{:.2} N, |ω_xy| {:.2}, |ω_z| {:.2} rad/s, solved in {:.3} s",
        args.problem.display(),
        report.pieces,
        report.duration,
        report.max_speed,
        report.thrust_min,
        report.thrust_max,
        report.rotor_thrust_min,
        report.rotor_thrust_max,
        report.max_omega_xy,
        report.max_omega_z,
        report.total_seconds
    );
    if report.passed {
        return Ok(ExitCode::SUCCESS);
    }
    for v in &report.violations {
        eprintln!(
            "post-check failed: {} = {:.4} beyond {:.4} at t = {:.2} s (piece {})",
            v.constraint, v.value, v.limit, v.t, v.piece
        );
    }
    if !args.keep_failed {
        eprintln!("{} not written (pass --keep-failed to write it anyway)", args.output.display());
    }
    Ok(ExitCode::from(2))
}
