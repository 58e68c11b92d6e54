//! The `aerodm` command line: every stage of the pipeline, headless, JSON in and JSON out.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};

use aerodm::flight::Quadrotor;
use aerodm::io::{read_json, write_json};
use aerodm::optim::{Problem, TrajectoryFile, solve};

#[derive(Parser)]
#[command(name = "aerodm", version, about = "Aerobatic quadrotor routines: diffusion-proposed maneuvers made flyable by trajectory optimization")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Optimize a problem file into a flyable trajectory (spatial-temporal MINCO, hierarchical).
    Optimize(OptimizeArgs),
    /// Measure speed; prints JSON.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

/// Vehicle limits from a file and/or flags (flags win over the file, the file over the
/// problem's own `vehicle`).
#[derive(Args, Default)]
struct VehicleArgs {
    /// JSON file with vehicle parameters (fields of `vehicle` in a problem file).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Maximum speed (m/s).
    #[arg(long)]
    v_max: Option<f64>,
    /// Minimum mass-normalized thrust (m/s²).
    #[arg(long)]
    thrust_min: Option<f64>,
    /// Maximum mass-normalized thrust (m/s²).
    #[arg(long)]
    thrust_max: Option<f64>,
    /// Maximum roll/pitch rate (rad/s).
    #[arg(long)]
    omega_xy_max: Option<f64>,
    /// Maximum yaw rate (rad/s).
    #[arg(long)]
    omega_z_max: Option<f64>,
}

impl VehicleArgs {
    fn apply(&self, base: Quadrotor) -> Result<Quadrotor> {
        let mut q = match &self.vehicle {
            Some(path) => {
                let q = read_json::<Quadrotor>(path)?;
                q.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                q
            }
            None => base,
        };
        for (flag, field) in [
            (self.v_max, &mut q.v_max),
            (self.thrust_min, &mut q.thrust_min),
            (self.thrust_max, &mut q.thrust_max),
            (self.omega_xy_max, &mut q.omega_xy_max),
            (self.omega_z_max, &mut q.omega_z_max),
        ] {
            if let Some(v) = flag {
                *field = v;
            }
        }
        // The merged result is validated with the problem, which names `vehicle.<field>`.
        Ok(q)
    }
}

#[derive(Args)]
struct OptimizeArgs {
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

#[derive(Subcommand)]
enum BenchCommand {
    /// MINCO per-piece cost at 10..10,000 pieces and full optimization of the example problems.
    Optimize {
        /// Fewer repetitions (a smoke run).
        #[arg(long)]
        quick: bool,
    },
    /// Single-stage vs hierarchical solve on seeded random keyframe problems.
    Hierarchy {
        /// Number of problems.
        #[arg(long, default_value_t = 50)]
        problems: usize,
        /// Seed of the problem generator.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Stage 1's yaw-rate limit as a multiple of the limit (`inf`: none, the paper's wording).
        #[arg(long)]
        stage1_omega_z_factor: Option<f64>,
        /// Write each problem that failed in either mode to this folder (as `case_N.json`, an
        /// `aerodm optimize` problem) to reproduce it.
        #[arg(long, value_name = "DIR")]
        save_failures: Option<PathBuf>,
    },
}

fn optimize(args: &OptimizeArgs) -> Result<ExitCode> {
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
        let file = TrajectoryFile::new(problem.vehicle, solution.trajectory.clone(), report.clone());
        write_json(&args.output, &file, args.overwrite)?;
    }
    eprintln!(
        "{}: {} pieces, {:.2} s flight, max speed {:.2} m/s, thrust {:.2}..{:.2} m/s², |ω_xy| {:.2}, |ω_z| {:.2} rad/s, solved in {:.3} s",
        args.problem.display(),
        report.pieces,
        report.duration,
        report.max_speed,
        report.thrust_min,
        report.thrust_max,
        report.max_omega_xy,
        report.max_omega_z,
        report.total_seconds
    );
    if report.passed {
        return Ok(ExitCode::SUCCESS);
    }
    for v in &report.violations {
        eprintln!("post-check failed: {} = {:.4} beyond {:.4} at t = {:.2} s (piece {})", v.constraint, v.value, v.limit, v.t, v.piece);
    }
    if !args.keep_failed {
        eprintln!("{} not written (pass --keep-failed to write it anyway)", args.output.display());
    }
    Ok(ExitCode::from(2))
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Optimize(args) => optimize(&args),
        Command::Bench { what } => {
            let json = match what {
                BenchCommand::Optimize { quick } => {
                    let (sizes, secs, runs): (&[usize], f64, usize) =
                        if quick { (&[10, 100], 0.01, 1) } else { (&[10, 100, 1000, 10_000], 0.5, 5) };
                    serde_json::json!({
                        "minco": aerodm::bench::minco_timings(sizes, secs),
                        "examples": aerodm::bench::optimize_timings(runs),
                    })
                }
                BenchCommand::Hierarchy { problems, seed, stage1_omega_z_factor, save_failures } => {
                    if problems == 0 {
                        bail!("--problems: expected at least 1");
                    }
                    if let Some(f) = stage1_omega_z_factor
                        && (f.is_nan() || f < 1.0)
                    {
                        bail!("--stage1-omega-z-factor: expected a number >= 1 or inf, got {f}");
                    }
                    let (rows, cases) = aerodm::bench::hierarchy_comparison(problems, seed, stage1_omega_z_factor);
                    let failed: Vec<_> = cases
                        .iter()
                        .filter(|c| !matches!((c.single_stage, c.hierarchical), (Some((true, _)), Some((true, _)))))
                        .collect();
                    if let Some(dir) = &save_failures {
                        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
                        for c in &failed {
                            write_json(&dir.join(format!("case_{}.json", c.index)), &c.problem, true)?;
                        }
                    }
                    let summary: Vec<_> = failed
                        .iter()
                        .map(|c| serde_json::json!({ "index": c.index, "description": c.problem.description, "single_stage": c.single_stage, "hierarchical": c.hierarchical }))
                        .collect();
                    serde_json::json!({ "seed": seed, "stage1_omega_z_factor": stage1_omega_z_factor.map(|f| f.to_string()), "rows": rows, "failed": summary })
                }
            };
            println!("{}", serde_json::to_string_pretty(&json).context("serializing the benchmark")?);
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
