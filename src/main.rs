//! The `aerodm` command line: every stage of the pipeline, headless, JSON in and JSON out.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};

use aerodm::flight::Quadrotor;
use aerodm::io::{read_json, write_json};
use aerodm::optim::{Problem, TrajectoryFile, solve};

mod cli_dataset;
#[cfg(feature = "editor")]
mod cli_editor;
mod cli_generate;
mod cli_plan;
mod cli_train;

#[derive(Parser)]
#[command(
    name = "aerodm",
    version,
    about = "Aerobatic quadrotor routines: diffusion-proposed maneuvers made flyable by trajectory optimization"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Optimize a problem file into a flyable trajectory (spatial-temporal MINCO, hierarchical).
    Optimize(OptimizeArgs),
    /// Venues: generate, import, inspect, plot, check a trajectory against one.
    Scene {
        #[command(subcommand)]
        what: SceneCommand,
    },
    /// Export a trajectory file for another tool: full-state CSV, Crazyflie polynomial CSV,
    /// Skybrush `.skyc`, or aerodm JSON.
    Export(ExportArgs),
    /// The expert dataset: generate, summarize, plot.
    Dataset {
        #[command(subcommand)]
        what: cli_dataset::DatasetCommand,
    },
    /// Train (or resume) the denoiser on a dataset.
    Train(cli_train::TrainArgs),
    /// Write a model directory (EMA weights + config.json) from a training run.
    ExportModel(cli_train::ExportModelArgs),
    /// Write a deeper or twice as wide copy of a model (the same function: new blocks start as
    /// identities, widened units as twins) to warm-start a larger network with `aerodm train --init`.
    GrowModel(cli_train::GrowModelArgs),
    /// Sample primitives from a trained model.
    Sample(cli_train::SampleArgs),
    /// Measure a trained model's quality bars on the held-out data.
    EvalModel(cli_train::EvalModelArgs),
    /// Generate a routine's primitives with the model: batched, guided, collision-checked
    /// sampling, chained by their histories, into frames for `aerodm postprocess`.
    Generate(cli_generate::GenerateArgs),
    /// Post-process frames (key frames, FIRI corridor, hierarchical MINCO) into a checked,
    /// flyable trajectory and a feasibility report.
    Postprocess(cli_plan::PostprocessArgs),
    /// Fly a trajectory in simulation (rigid body, SE(3) controller): tracking errors, thrust
    /// and body rates over time.
    Simulate(cli_plan::SimulateArgs),
    /// Open the editor (the default with no command): a routine file, or a new routine in a venue.
    #[cfg(feature = "editor")]
    Edit(cli_editor::EditArgs),
    /// Render the editor for a routine offscreen into a PNG (viewport and panels), with no
    /// window: for snapshot tests and documentation.
    #[cfg(feature = "editor")]
    Render(cli_editor::RenderArgs),
    /// Plan a routine without the model: each primitive laid out from its target and maneuver
    /// and optimized, the chained frames post-processed into one checked trajectory.
    Plan(cli_plan::PlanArgs),
    /// The experiments: reports in Markdown.
    Eval {
        #[command(subcommand)]
        what: cli_plan::EvalCommand,
    },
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

#[derive(Args)]
struct ExportArgs {
    /// A trajectory file from `aerodm optimize`.
    trajectory: PathBuf,
    /// csv, crazyflie, skyc or json.
    #[arg(long)]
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

fn export(args: &ExportArgs) -> Result<ExitCode> {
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

#[derive(Subcommand)]
enum SceneCommand {
    /// Generate a venue (seeded, reproducible): its scene file and render mesh.
    Generate {
        /// forest, factory, workshop or room.
        venue: String,
        /// Seed of the generator.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file to write (default scenes/VENUE.json).
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Render mesh to write (default assets/venues/VENUE.glb).
        #[arg(long)]
        mesh: Option<PathBuf>,
        /// Replace existing files.
        #[arg(long)]
        overwrite: bool,
    },
    /// Make a scene from a user's mesh (glTF or OBJ), bounds from the mesh.
    Import {
        /// The mesh file.
        mesh: PathBuf,
        /// Scene file to write.
        #[arg(short, long)]
        output: PathBuf,
        /// Uniform scale applied to the mesh.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// The file is z-up already (glTF is y-up by its spec; OBJ is read as z-up by default).
        #[arg(long)]
        z_up: Option<bool>,
        /// Replace an existing file.
        #[arg(long)]
        overwrite: bool,
    },
    /// Bounds, obstacle counts, free-volume fraction, SDF build time (JSON).
    Info {
        /// The scene file.
        scene: PathBuf,
        /// SDF resolution (m).
        #[arg(long, default_value_t = 0.1)]
        resolution: f64,
    },
    /// Precise collision check of a trajectory file or a frames file against a scene (JSON;
    /// exit 3 on a collision).
    Check {
        /// The scene file.
        scene: PathBuf,
        /// A trajectory (`aerodm optimize` output) or frames file.
        path: PathBuf,
        /// Sampling period of a trajectory (s).
        #[arg(long, default_value_t = 0.01)]
        dt: f64,
    },
    /// PNG of the SDF: top view at start height, top view of the minimum over flying heights,
    /// side view through the start.
    Plot {
        /// The scene file.
        scene: PathBuf,
        /// PNG to write.
        #[arg(short, long)]
        output: PathBuf,
        /// SDF resolution (m).
        #[arg(long, default_value_t = 0.1)]
        resolution: f64,
        /// Pixels per metre.
        #[arg(long, default_value_t = 25.0)]
        scale: f64,
        /// Replace an existing file.
        #[arg(long)]
        overwrite: bool,
    },
}

fn scene_command(what: SceneCommand) -> Result<ExitCode> {
    use aerodm::world::{SdfGrid, World, generate, mesh, sdf};
    match what {
        SceneCommand::Generate { venue, seed, output, mesh: mesh_path, overwrite } => {
            let scene = generate::generate(&venue, seed).with_context(|| {
                format!("unknown venue `{venue}` (expected one of {})", generate::VENUES.join(", "))
            })?;
            let out = output.unwrap_or_else(|| PathBuf::from(format!("scenes/{venue}.json")));
            let mesh_out = mesh_path.unwrap_or_else(|| PathBuf::from(format!("assets/venues/{venue}.glb")));
            let mut scene = scene;
            // The render mesh path is stored relative to the scene file.
            scene.render_mesh =
                Some(aerodm::io::relative_path(&mesh_out, out.parent().unwrap_or(std::path::Path::new("."))));
            for p in [&out, &mesh_out] {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
                }
            }
            write_json(&out, &scene, overwrite)?;
            aerodm::io::write_atomic(&mesh_out, &mesh::write_glb(&generate::render_parts(&scene)), overwrite)?;
            eprintln!("{}: {} obstacles; render mesh {}", out.display(), scene.obstacles.len(), mesh_out.display());
            Ok(ExitCode::SUCCESS)
        }
        SceneCommand::Import { mesh: mesh_path, output, scale, z_up, overwrite } => {
            let scene = aerodm::world::import::scene_from_mesh(&mesh_path, &output, scale, z_up)?;
            write_json(&output, &scene.0, overwrite)?;
            for w in &scene.1 {
                eprintln!("warning: {w}");
            }
            eprintln!("{}: bounds {:?} .. {:?}", output.display(), scene.0.bounds.min, scene.0.bounds.max);
            Ok(ExitCode::SUCCESS)
        }
        SceneCommand::Info { scene, resolution } => {
            let world = World::load(&scene)?;
            let start = std::time::Instant::now();
            let (grid, cached) =
                sdf::load_or_build(&scene, &world, resolution, aerodm::world::geometry::FIELD_PADDING)?;
            let seconds = start.elapsed().as_secs_f64();
            let info = aerodm::world::info::scene_info(&world, &grid, seconds, cached);
            println!("{}", serde_json::to_string_pretty(&info)?);
            Ok(ExitCode::SUCCESS)
        }
        SceneCommand::Check { scene, path, dt } => {
            if !(dt.is_finite() && dt > 0.0) {
                bail!("--dt: expected a finite number > 0, got {dt}");
            }
            let world = World::load(&scene)?;
            let text = std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
            let radius = world.scene.drone_radius;
            let report = if let Ok(traj) = aerodm::io::parse_json::<TrajectoryFile>(&path, &text) {
                world.check_trajectory(&traj.trajectory, dt, radius)
            } else {
                let frames: aerodm::world::FramesFile = aerodm::io::parse_json(&path, &text)
                    .map_err(|e| anyhow::anyhow!("{e} (expected an aerodm trajectory or frames file)"))?;
                if frames.format != "aerodm.frames" || !(frames.dt.is_finite() && frames.dt > 0.0) {
                    bail!("{}: `format` must be \"aerodm.frames\" and `dt` a finite number > 0", path.display());
                }
                let timed: Vec<_> = frames
                    .positions
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (k as f64 * frames.dt, nalgebra::Vector3::from(*p)))
                    .collect();
                world.check_frames(&timed, radius)
            };
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(if report.collision.is_some() { ExitCode::from(3) } else { ExitCode::SUCCESS })
        }
        SceneCommand::Plot { scene, output, resolution, scale, overwrite } => {
            if !(scale.is_finite() && scale > 0.0 && scale <= 400.0) {
                bail!("--scale: expected pixels per metre in (0, 400], got {scale}");
            }
            let world = World::load(&scene)?;
            let (lo, hi) = (world.scene.bounds.lo(), world.scene.bounds.hi());
            let pixels = (hi.x - lo.x) * scale * (2.0 * (hi.y - lo.y) + (hi.z - lo.z)) * scale;
            if pixels > 40e6 {
                bail!(
                    "--scale: {scale} px/m makes a {:.0} Mpixel image of this venue; use a smaller scale",
                    pixels / 1e6
                );
            }
            let (grid, _): (SdfGrid, bool) =
                sdf::load_or_build(&scene, &world, resolution, aerodm::world::geometry::FIELD_PADDING)?;
            let img = aerodm::world::plot::plot(&world.scene, &grid, scale);
            let mut png = std::io::Cursor::new(Vec::new());
            img.write_to(&mut png, image::ImageFormat::Png).context("encoding the PNG")?;
            aerodm::io::write_atomic(&output, png.get_ref(), overwrite)?;
            eprintln!("{}: {}×{} px", output.display(), img.width(), img.height());
            Ok(ExitCode::SUCCESS)
        }
    }
}

#[derive(Subcommand)]
enum BenchCommand {
    /// One guided primitive at B = 1, 64, 500 (and per denoising step), and a 10-primitive
    /// routine.
    Generate {
        /// Model directory (default: the shipped `weights/`).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Venue.
        #[arg(long, default_value = "factory")]
        scene: String,
        /// Batch sizes.
        #[arg(long, value_delimiter = ',', default_value = "1,64,500")]
        batches: Vec<usize>,
    },
    /// FIRI per polytope (random points as GCOPTER measures it, and in each venue) and the
    /// corridor of each example maneuver placed in each venue.
    Corridor {
        /// Venues.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "scenes/forest.json,scenes/factory.json,scenes/workshop.json"
        )]
        scenes: Vec<PathBuf>,
        /// Polytopes per venue.
        #[arg(long, default_value_t = 200)]
        polytopes: usize,
    },
    /// MINCO per-piece cost at 10..10,000 pieces and full optimization of the example problems.
    Optimize {
        /// Fewer repetitions (a smoke run).
        #[arg(long)]
        quick: bool,
    },
    /// The denoiser: forward at B = 1, 64, 500, input gradient at B = 500, training step at
    /// B = 256, for the paper's size and a smaller one, with the PyTorch reference side by side.
    Model {
        /// Small batches and the small size only (a smoke run).
        #[arg(long)]
        quick: bool,
        /// Also time the plain candle path.
        #[arg(long)]
        plain: bool,
        /// The PyTorch reference's interpreter (default: ~/.cache/aerodm-torch/bin/python if it
        /// exists; `bench/setup_torch.sh` makes it).
        #[arg(long, value_name = "PYTHON")]
        torch: Option<PathBuf>,
        /// Do not run the PyTorch reference.
        #[arg(long)]
        no_torch: bool,
        /// Instead of timing, write random weights, inputs and outputs here for
        /// `bench/torch_reference.py check DIR`.
        #[arg(long, value_name = "DIR")]
        export_check: Option<PathBuf>,
    },
    /// SDF build time per venue and batch query throughput on one and on all cores.
    World {
        /// SDF resolution (m).
        #[arg(long, default_value_t = 0.1)]
        resolution: f64,
        /// Points per batch query (the sampler asks 500 × 60 per step).
        #[arg(long, default_value_t = 30_000)]
        queries: usize,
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
        /// Yaw-rate limit of the vehicle (rad/s) instead of the default.
        #[arg(long)]
        omega_z_max: Option<f64>,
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
        let file = TrajectoryFile::new(problem.vehicle, solution.trajectory.clone(), report.clone())
            .with_problem(problem.clone());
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

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    let Some(command) = cli.command else {
        #[cfg(feature = "editor")]
        return cli_editor::edit(&cli_editor::EditArgs::default());
        #[cfg(not(feature = "editor"))]
        bail!("this build has no editor (built without the `editor` feature); see `aerodm --help` for the commands");
    };
    match command {
        #[cfg(feature = "editor")]
        Command::Edit(args) => cli_editor::edit(&args),
        #[cfg(feature = "editor")]
        Command::Render(args) => cli_editor::render(&args),
        Command::Optimize(args) => optimize(&args),
        Command::Scene { what } => scene_command(what),
        Command::Export(args) => export(&args),
        Command::Dataset { what } => cli_dataset::run(what),
        Command::Train(args) => cli_train::run(&args).map(|_| ExitCode::SUCCESS),
        Command::ExportModel(args) => cli_train::export_model(&args).map(|_| ExitCode::SUCCESS),
        Command::GrowModel(args) => cli_train::grow_model(&args).map(|_| ExitCode::SUCCESS),
        Command::Sample(args) => cli_train::sample(&args).map(|_| ExitCode::SUCCESS),
        Command::EvalModel(args) => cli_train::eval_model(&args).map(|_| ExitCode::SUCCESS),
        Command::Generate(args) => cli_generate::generate(&args),
        Command::Postprocess(args) => cli_plan::postprocess(&args),
        Command::Simulate(args) => cli_plan::simulate(&args),
        Command::Plan(args) => cli_plan::plan(&args),
        Command::Eval { what } => cli_plan::eval(&what),
        Command::Bench { what } => {
            let json = match what {
                BenchCommand::Generate { model, scene, batches } => cli_generate::bench(&model, &scene, &batches)?,
                BenchCommand::Optimize { quick } => {
                    let (sizes, secs, runs): (&[usize], f64, usize) =
                        if quick { (&[10, 100], 0.01, 1) } else { (&[10, 100, 1000, 10_000], 0.5, 5) };
                    serde_json::json!({
                        "minco": aerodm::bench::minco_timings(sizes, secs),
                        "examples": aerodm::bench::optimize_timings(runs),
                    })
                }
                BenchCommand::Model { export_check: Some(dir), .. } => {
                    aerodm::bench::model::export_check(aerodm::diffusion::Config::default(), 16, &dir)?;
                    serde_json::json!({ "exported": dir })
                }
                BenchCommand::Model { quick, plain, torch, no_torch, export_check: None } => {
                    let mut o = if quick {
                        aerodm::bench::model::ModelBenchOptions::quick()
                    } else {
                        aerodm::bench::model::ModelBenchOptions::full()
                    };
                    o.plain = plain;
                    o.torch_python = if no_torch {
                        None
                    } else {
                        torch.or_else(|| {
                            let p = PathBuf::from(std::env::var_os("HOME")?).join(".cache/aerodm-torch/bin/python");
                            p.exists().then_some(p)
                        })
                    };
                    let r = aerodm::bench::model::run(&o)?;
                    eprintln!("{}", aerodm::bench::model::table(&r));
                    serde_json::to_value(&r)?
                }
                BenchCommand::Corridor { scenes, polytopes } => {
                    let names = ["power_loop", "barrel_roll", "split_s", "immelmann", "wall_ride"];
                    let (sources, errors) =
                        aerodm::eval::postprocess::example_sources(std::path::Path::new("assets/problems"), &names);
                    for e in errors {
                        eprintln!("skipped: {e}");
                    }
                    let r = aerodm::bench::corridor::run(&scenes, &sources, polytopes)?;
                    eprintln!("{}", aerodm::bench::corridor::table(&r));
                    serde_json::to_value(&r)?
                }
                BenchCommand::World { resolution, queries } => {
                    if !(resolution.is_finite() && resolution > 0.0) || queries == 0 {
                        bail!("--resolution must be > 0 and --queries >= 1");
                    }
                    serde_json::json!({ "resolution": resolution, "queries": queries, "venues": aerodm::bench::world_timings(resolution, queries) })
                }
                BenchCommand::Hierarchy { problems, seed, stage1_omega_z_factor, omega_z_max, save_failures } => {
                    if problems == 0 {
                        bail!("--problems: expected at least 1");
                    }
                    if let Some(f) = stage1_omega_z_factor
                        && (f.is_nan() || f < 1.0)
                    {
                        bail!("--stage1-omega-z-factor: expected a number >= 1 or inf, got {f}");
                    }
                    if let Some(w) = omega_z_max
                        && !(w.is_finite() && w > 0.0)
                    {
                        bail!("--omega-z-max: expected a finite number > 0, got {w}");
                    }
                    let (rows, cases) =
                        aerodm::bench::hierarchy_comparison(problems, seed, stage1_omega_z_factor, omega_z_max);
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
