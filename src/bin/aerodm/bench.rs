//! `aerodm bench …`: speed measurements, printed as JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

use aerodm::io::write_json;

use crate::sampler::{SamplerFlags, load_model, model_dir};

#[derive(Subcommand)]
pub enum BenchCommand {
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
    /// Live editing through the model: the editor's planning worker without a window, on the
    /// shipped routines — a cold generation, then moves, maneuver changes, rerolls and undos of
    /// the first, middle and last primitive, each timed to its first streamed step, previews,
    /// final frames and flyable flight.
    Edit {
        /// Model directory (default: the shipped `weights/`).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Routines (default: `assets/routines/` factory and forest, 5 and 10 primitives).
        #[arg(long, value_delimiter = ',')]
        routines: Vec<PathBuf>,
        /// Samples per primitive at full quality.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Samples per primitive of the preview pass (0: none).
        #[arg(long, default_value_t = aerodm::plan::live::PREVIEW_BATCH)]
        preview_batch: usize,
        /// Edits to time, in order, at each of the three places.
        #[arg(long, value_delimiter = ',', default_value = "move,maneuver,reroll,undo,interrupt")]
        edits: Vec<String>,
        /// Longest wait (s) for one revision's flight.
        #[arg(long, default_value_t = 300.0)]
        timeout: f64,
        /// Where the JSON also goes.
        #[arg(short, long, default_value = "reports/bench_edit.json")]
        output: PathBuf,
    },
    /// A show of N drones (a leader and N − 1 offset copies on a lattice 4 m across and 5 m up):
    /// every drone planned in its own place and the separation of every pair checked, at each N.
    Show {
        /// The leader's routine.
        #[arg(long, default_value = "assets/routines/field5.json")]
        routine: PathBuf,
        /// Show sizes.
        #[arg(long, value_delimiter = ',', default_value = "2,5,10,25")]
        drones: Vec<usize>,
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

pub fn run(what: BenchCommand) -> Result<ExitCode> {
    let json = match what {
        BenchCommand::Generate { model, scene, batches } => {
            let dir = model_dir(&model, false);
            let m = load_model(&dir, false, &SamplerFlags::default())?;
            let world = crate::load_world(&aerodm::routine::resolve_scene(&scene, Path::new(".")))?;
            aerodm::bench::sampling::run(&m, &dir, &scene, &world, &batches)?
        }
        BenchCommand::Edit { model, routines, batch, preview_batch, edits, timeout, output } => {
            if batch == 0 {
                bail!("--batch: expected at least 1");
            }
            if !(timeout.is_finite() && timeout > 0.0) {
                bail!("--timeout: expected a number of seconds > 0, got {timeout}");
            }
            let dir = model_dir(&model, false);
            let m = std::sync::Arc::new(load_model(&dir, false, &SamplerFlags::default())?);
            let routines = if routines.is_empty() {
                aerodm::bench::edit::ROUTINES.iter().map(|r| aerodm::io::shipped(r)).collect()
            } else {
                routines
            };
            let o = aerodm::bench::edit::EditBenchOptions {
                routines,
                generate: aerodm::plan::generate::GenerateSettings { batch, ..Default::default() },
                preview_batch,
                edits,
                timeout: std::time::Duration::from_secs_f64(timeout),
            };
            let rows = aerodm::bench::edit::run(m, &o)?;
            let budgets = aerodm::bench::edit::budgets(&rows);
            for (what, median, budget, n) in &budgets {
                eprintln!(
                    "{what}: median {} (budget {budget} s, {n} runs)",
                    median.map_or("—".into(), |m| format!("{m:.3} s"))
                );
            }
            let json = serde_json::json!({
                "model": dir,
                "batch": batch,
                "preview_batch": preview_batch,
                "cpu": aerodm::bench::edit::cpu_name(),
                "budgets": budgets.iter().map(|(w, m, b, n)| serde_json::json!({"what": w, "median_s": m, "budget_s": b, "runs": n})).collect::<Vec<_>>(),
                "rows": rows,
            });
            write_json(&output, &json, true)?;
            json
        }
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
        BenchCommand::Show { routine, drones } => {
            if drones.is_empty() || drones.iter().any(|&n| n == 0 || n > aerodm::show::MAX_DRONES) {
                bail!("--drones: expected show sizes from 1 to {}, got {drones:?}", aerodm::show::MAX_DRONES);
            }
            let library = aerodm::maneuver::Library::builtin()?;
            let leader = aerodm::routine::Routine::load(&routine, &library)?;
            let dir = routine.parent().unwrap_or(Path::new("."));
            let world = crate::load_world(&leader.scene_path(dir))?;
            let r = aerodm::bench::show::bench_show(&leader, &world, &drones);
            for t in &r {
                eprintln!(
                    "{:>3} drones: plan {:7.1} s ({:.2} s/drone, {} passed), separation {:8.4} s ({} pairs × {} steps, {:.1e} pair-steps/s), closest {:.2} m, {} violations, tracks {:.1} MB, peak RSS {:.0} MB",
                    t.drones,
                    t.plan_seconds,
                    t.plan_seconds_per_drone,
                    t.passed,
                    t.separation_seconds,
                    t.pairs,
                    t.steps,
                    t.pair_steps_per_second,
                    t.closest,
                    t.violations,
                    t.track_mb,
                    t.peak_rss_mb
                );
            }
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
            let (rows, cases) = aerodm::bench::hierarchy_comparison(problems, seed, stage1_omega_z_factor, omega_z_max);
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
