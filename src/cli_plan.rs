//! `aerodm postprocess`, `aerodm simulate` and `aerodm eval postprocess`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use aerodm::corridor::CorridorBuilder;
use aerodm::flight::Quadrotor;
use aerodm::io::{read_json, write_json};
use aerodm::optim::TrajectoryFile;
use aerodm::plan::{Frames, PostProcessor, PostSettings};
use aerodm::sim::{SimResult, SimSettings, fly_trajectory};
use aerodm::world::{FramesFile, World};

use crate::VehicleArgs;

#[derive(Args)]
pub struct PostprocessArgs {
    /// Frames file (`aerodm.frames` with `r6` attitudes), e.g. from `aerodm generate`.
    frames: PathBuf,
    /// The venue.
    #[arg(long)]
    scene: PathBuf,
    /// Output trajectory file (written only if every check passes, unless --keep-failed).
    #[arg(short, long)]
    output: PathBuf,
    /// Feasibility report (JSON), written in every case.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Post-processing settings (JSON, fields of `PostSettings`); flags below win.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Key-frame threshold α (deg).
    #[arg(long)]
    alpha: Option<f64>,
    /// Solve in one stage instead of hierarchically.
    #[arg(long)]
    single_stage: bool,
    /// Write the trajectory even if a check failed (the report says what).
    #[arg(long)]
    keep_failed: bool,
    /// Replace existing output files.
    #[arg(long)]
    overwrite: bool,
    #[command(flatten)]
    vehicle: VehicleArgs,
}

fn settings_from(path: &Option<PathBuf>, alpha: Option<f64>, single_stage: bool) -> Result<PostSettings> {
    let mut s: PostSettings = match path {
        Some(p) => read_json(p)?,
        None => PostSettings::default(),
    };
    if let Some(a) = alpha {
        if !(a.is_finite() && a > 0.0 && a < 180.0) {
            bail!("--alpha: expected an angle in (0, 180) degrees, got {a}");
        }
        s.alpha_deg = a;
    }
    if single_stage {
        s.optim.hierarchical = false;
    }
    if let Some(p) = path {
        s.validate().map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    }
    Ok(s)
}

pub fn postprocess(a: &PostprocessArgs) -> Result<ExitCode> {
    let world = World::load(&a.scene)?;
    let file: FramesFile = read_json(&a.frames)?;
    let frames =
        Frames::from_file(&file, &world.scene.name).map_err(|e| anyhow::anyhow!("{}: {e}", a.frames.display()))?;
    let quad = a.vehicle.apply(Quadrotor::default())?;
    let settings = settings_from(&a.settings, a.alpha, a.single_stage)?;
    let corridors = CorridorBuilder::new(&world, settings.corridor);
    let res = PostProcessor::new(&corridors, quad, settings)
        .run(&frames)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.frames.display()))?;
    if let Some(p) = &a.report {
        write_json(p, &res.report, a.overwrite)?;
    }
    print_post(&res, frames.pos.len());
    write_post(&res, &a.output, file.seed, a.keep_failed, a.overwrite)
}

/// What a post-processing run did, on stderr.
fn print_post(res: &aerodm::plan::PostResult, n_frames: usize) {
    let r = &res.report;
    eprintln!(
        "{} frames, {} key frames, {} polytopes, {} pieces; {:.2} s flight; corridor {:.2} s, optimization {:.2} s",
        n_frames,
        r.attempts.last().map_or(0, |x| x.keyframes),
        res.corridor.polytopes.len(),
        res.problem.pieces(),
        res.trajectory.duration(),
        r.corridor_seconds,
        r.optimize_seconds
    );
    eprintln!(
        "speed {:.2}/{:.2} m/s, thrust {:.2}–{:.2}/{:.1}–{:.1} m/s², |ω_xy| {:.2}/{:.2}, |ω_z| {:.2}/{:.2} rad/s, clearance {:.3}/{:.3} m, key attitude ≤ {:.1}/{:.0}°",
        r.whole.max_speed,
        r.limits.v_max,
        r.whole.thrust[0],
        r.whole.thrust[1],
        r.limits.thrust[0],
        r.limits.thrust[1],
        r.whole.max_omega_xy,
        r.limits.omega_xy,
        r.whole.max_omega_z,
        r.limits.omega_z,
        r.whole.min_clearance,
        r.limits.clearance,
        r.whole.max_key_error_deg,
        r.limits.key_attitude_deg
    );
    for f in &r.failures {
        eprintln!(
            "FAILED {}: {:.3} against {:.3} at t = {:.2} s (primitive {}, at {:.2}, {:.2}, {:.2})",
            f.constraint, f.value, f.limit, f.t, f.primitive, f.point[0], f.point[1], f.point[2]
        );
    }
}

/// Writes the trajectory if it passed (or `keep_failed`); exit code 2 if it did not pass.
fn write_post(
    res: &aerodm::plan::PostResult,
    output: &Path,
    seed: Option<u64>,
    keep_failed: bool,
    overwrite: bool,
) -> Result<ExitCode> {
    let r = &res.report;
    if r.passed || keep_failed {
        let mut tf = TrajectoryFile::new(res.vehicle, res.trajectory.clone(), r.optimizer.clone())
            .with_problem(res.problem.clone());
        tf.seed = seed;
        write_json(output, &tf, overwrite)?;
    }
    if r.passed {
        eprintln!("passed every check; wrote {}", output.display());
        Ok(ExitCode::SUCCESS)
    } else {
        if !keep_failed {
            eprintln!("{} not written (pass --keep-failed to write it anyway)", output.display());
        }
        Ok(ExitCode::from(2))
    }
}

#[derive(Args)]
pub struct PlanArgs {
    /// Routine file (`aerodm.routine`): start, targets, maneuvers.
    routine: PathBuf,
    /// Output trajectory file (written only if every check passes, unless --keep-failed).
    #[arg(short, long)]
    output: PathBuf,
    /// Feasibility report of the post-processing (JSON).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Also write the chained frames (`aerodm.frames`, what post-processing read).
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Write the trajectory even if a check failed.
    #[arg(long)]
    keep_failed: bool,
    /// Replace existing output files.
    #[arg(long)]
    overwrite: bool,
    #[command(flatten)]
    vehicle: VehicleArgs,
}

/// `aerodm plan`: a routine previewed without the model (each primitive laid out from its
/// target and maneuver and optimized, the chain post-processed).
pub fn plan(a: &PlanArgs) -> Result<ExitCode> {
    use aerodm::plan::preview;
    let library = aerodm::maneuver::Library::builtin()?;
    let routine = aerodm::routine::Routine::load(&a.routine, &library)?;
    let dir = a.routine.parent().unwrap_or(Path::new("."));
    let scene = routine.scene_path(dir);
    let world = World::load(&scene).with_context(|| format!("{}: `scene`", a.routine.display()))?;
    let quad = a.vehicle.apply(Quadrotor::default())?;
    for issue in routine.issues(&world, &Default::default()) {
        eprintln!("warning: {issue}");
    }
    let settings = preview::PreviewSettings::default();
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let plans =
        preview::plan_primitives(&routine, Vec::new(), &library, &world, &quad, &settings, &cancel, &mut |i, p| {
            eprintln!(
                "primitive {} ({}): {:.2} s, {}",
                i + 1,
                routine.primitives[i].maneuver,
                p.trajectory.duration(),
                if p.report.passed {
                    "optimized".to_string()
                } else {
                    format!(
                        "optimizer check failed: {:?}",
                        p.report.violations.iter().map(|v| v.constraint.as_str()).collect::<Vec<_>>()
                    )
                }
            )
        })
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.routine.display()))?;
    if plans.is_empty() {
        bail!("{}: `primitives`: expected at least one primitive, got none", a.routine.display());
    }
    let file = preview::frames(&plans, &quad, &routine.scene).context("singular attitude in the chained flight")?;
    if let Some(p) = &a.frames {
        write_json(p, &file, a.overwrite)?;
    }
    let res = preview::post_process_frames(&file, &world, &quad, &settings, &routine.scene)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.routine.display()))?;
    if let Some(p) = &a.report {
        write_json(p, &res.report, a.overwrite)?;
    }
    print_post(&res, file.positions.len());
    write_post(&res, &a.output, Some(routine.seed), a.keep_failed, a.overwrite)
}

#[derive(Args)]
pub struct SimulateArgs {
    /// Trajectory file.
    trajectory: PathBuf,
    /// Output: tracking errors, thrust and rates over time (JSON).
    #[arg(short, long)]
    output: PathBuf,
    /// Also plot errors, thrust and body rates against the limits.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Simulation settings (JSON, fields of `SimSettings`).
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Replace existing output files.
    #[arg(long)]
    overwrite: bool,
}

pub fn simulate(a: &SimulateArgs) -> Result<ExitCode> {
    let tf: TrajectoryFile = read_json(&a.trajectory)?;
    let s: SimSettings = match &a.settings {
        Some(p) => read_json(p)?,
        None => SimSettings::default(),
    };
    if !(s.dt.is_finite() && s.dt > 0.0 && s.dt <= 0.01) {
        bail!("settings: dt: expected a step in (0, 0.01] s, got {}", s.dt);
    }
    let quad = tf.vehicle;
    let r = fly_trajectory(&quad, &tf.trajectory, &s).with_context(|| {
        format!("{}: the flight diverged or the trajectory's attitude is singular somewhere", a.trajectory.display())
    })?;
    write_json(
        &a.output,
        &serde_json::json!({ "format": "aerodm.sim", "version": 1, "settings": s, "vehicle": quad, "result": r }),
        a.overwrite,
    )?;
    eprintln!(
        "{:.2} s flown: max position error {:.3} m (RMS {:.3}), max tilt error {:.1}°, max attitude error {:.1}°",
        tf.trajectory.duration(),
        r.max_pos_error,
        r.rms_pos_error,
        r.max_tilt_error_deg,
        r.max_att_error_deg
    );
    if let Some(p) = &a.plot {
        plot_sim(&r, &quad, p)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Three charts (rects are x, y, w, h): errors, thrust with its limits, body rates with their
/// limits. The bitmap font has ASCII only.
fn plot_sim(r: &SimResult, q: &Quadrotor, path: &Path) -> Result<()> {
    use aerodm::plot::{Canvas, Series, colors::SERIES, line_chart};
    let col = |f: &dyn Fn(&aerodm::sim::SimSample) -> f64| -> Vec<(f64, f64)> {
        r.samples.iter().map(|s| (s.t, f(s))).collect()
    };
    let t1 = r.samples.last().map_or(1.0, |s| s.t);
    let flat = |v: f64| vec![(0.0, v), (t1, v)];
    let mut cv = Canvas::new(900, 1050);
    let pos = col(&|s| s.pos_error * 100.0);
    let tilt = col(&|s| s.tilt_error_deg);
    let att = col(&|s| s.att_error_deg);
    line_chart(
        &mut cv,
        (0, 0, 900, 350),
        "tracking error",
        "t (s)",
        &[
            Series { label: "position (cm)", points: &pos, color: SERIES[0] },
            Series { label: "tilt (deg)", points: &tilt, color: SERIES[1] },
            Series { label: "attitude (deg)", points: &att, color: SERIES[2] },
        ],
        false,
    );
    let thrust = col(&|s| s.thrust);
    let (lo, hi) = (flat(q.thrust_min), flat(q.thrust_max));
    line_chart(
        &mut cv,
        (0, 350, 900, 350),
        "collective thrust (m/s/s)",
        "t (s)",
        &[
            Series { label: "thrust", points: &thrust, color: SERIES[0] },
            Series { label: "min", points: &lo, color: SERIES[3] },
            Series { label: "max", points: &hi, color: SERIES[3] },
        ],
        false,
    );
    let wxy = col(&|s| (s.omega[0] * s.omega[0] + s.omega[1] * s.omega[1]).sqrt());
    let wz = col(&|s| s.omega[2].abs());
    let (lxy, lz) = (flat(q.omega_xy_max), flat(q.omega_z_max));
    line_chart(
        &mut cv,
        (0, 700, 900, 350),
        "body rates (rad/s)",
        "t (s)",
        &[
            Series { label: "w_xy", points: &wxy, color: SERIES[0] },
            Series { label: "w_z (abs)", points: &wz, color: SERIES[1] },
            Series { label: "w_xy limit", points: &lxy, color: SERIES[3] },
            Series { label: "w_z limit", points: &lz, color: SERIES[4] },
        ],
        false,
    );
    cv.save(path)?;
    Ok(())
}

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Noisy expert primitives through post-processing and simulated flight, in venues.
    Postprocess(EvalPostArgs),
    /// The paper's Table I: success rate of guided, checked generation and its ablations in
    /// cluttered venues as the number of primitives grows.
    Collision(crate::cli_generate::EvalCollisionArgs),
    /// The sweep behind the guidance defaults (each knob alone, no coarse check).
    Guidance(crate::cli_generate::EvalGuidanceArgs),
}

#[derive(Args)]
pub struct EvalPostArgs {
    /// Dataset whose validation primitives are the sources.
    #[arg(long)]
    data: PathBuf,
    /// Primitives per maneuver and venue.
    #[arg(long, default_value_t = 14)]
    per: usize,
    /// Venues.
    #[arg(long, value_delimiter = ',', default_value = "scenes/forest.json,scenes/factory.json,scenes/workshop.json")]
    scenes: Vec<PathBuf>,
    /// Seed of the placement and the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Key-frame threshold α (deg).
    #[arg(long)]
    alpha: Option<f64>,
    /// Skip the single-stage and raw-frames comparisons.
    #[arg(long)]
    no_compare: bool,
    /// Simulation settings for the tracking checks (JSON, fields of `SimSettings`).
    #[arg(long)]
    sim_settings: Option<PathBuf>,
    /// Post-processing settings (JSON, fields of `PostSettings`); `--alpha` wins.
    #[arg(long)]
    settings: Option<PathBuf>,
    #[command(flatten)]
    vehicle: VehicleArgs,
    /// Markdown report.
    #[arg(short, long)]
    output: PathBuf,
    /// Also every case as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn eval(c: &EvalCommand) -> Result<ExitCode> {
    match c {
        EvalCommand::Postprocess(a) => eval_post(a),
        EvalCommand::Collision(a) => crate::cli_generate::eval_collision(a),
        EvalCommand::Guidance(a) => crate::cli_generate::eval_guidance(a),
    }
}

fn sources(dir: &Path, pool: usize) -> Result<Vec<aerodm::eval::postprocess::Source>> {
    use aerodm::dataset::{frame_pos, frame_rot};
    use aerodm::eval::postprocess::Source;
    let ds = aerodm::dataset::stats::Dataset::open(dir)
        .with_context(|| format!("{}: cannot open the dataset", dir.display()))?;
    let names = ds.manifest.actions.clone();
    let prims = aerodm::diffusion::eval::held_out(&ds.records, names.len(), pool);
    Ok(prims
        .iter()
        .map(|p| {
            let f = p.real_frames();
            Source {
                maneuver: names[p.action as usize].clone(),
                pos: f.iter().map(frame_pos).collect(),
                rot: f.iter().map(frame_rot).collect(),
            }
        })
        .collect())
}

fn eval_post(a: &EvalPostArgs) -> Result<ExitCode> {
    use aerodm::eval::postprocess::{ExperimentSettings, place_all, render, run};
    let t = std::time::Instant::now();
    // A pool of 20 per case wanted: long maneuvers often fit nowhere in a cluttered venue.
    let src = sources(&a.data, 20 * a.per)?;
    let settings = settings_from(&a.settings, a.alpha, false)?;
    let worlds: Vec<(String, World)> =
        a.scenes.iter().map(|p| World::load(p).map(|w| (w.scene.name.clone(), w))).collect::<Result<_, _>>()?;
    let venues: Vec<(String, CorridorBuilder)> =
        worlds.iter().map(|(n, w)| (n.clone(), CorridorBuilder::new(w, settings.corridor))).collect();
    let sim = match &a.sim_settings {
        Some(p) => read_json(p)?,
        None => SimSettings::default(),
    };
    let ex = ExperimentSettings { seed: a.seed, compare: !a.no_compare, sim, ..ExperimentSettings::default() };
    let quad = a.vehicle.apply(Quadrotor::default())?;
    let (placed, skipped) = place_all(&worlds.iter().map(|(_, w)| w).collect::<Vec<_>>(), &src, a.per, a.seed);
    let bar = std::sync::Mutex::new(aerodm::progress::Progress::new("post-processing cases", placed.len() as u64, 0));
    let cases = run(&venues, &quad, &src, &placed, &settings, &ex, &|_, _| {
        if let Ok(mut b) = bar.lock() {
            b.advance(1, "");
        }
    });
    let skipped: Vec<(String, String, usize)> =
        skipped.into_iter().map(|(v, m, k)| (worlds[v].0.clone(), m, k)).collect();
    let md = render(&cases, &skipped, &settings, &ex, t.elapsed().as_secs_f64());
    aerodm::io::write_atomic(&a.output, md.as_bytes(), true)?;
    if let Some(j) = &a.json {
        write_json(j, &cases, true)?;
    }
    println!("{md}");
    Ok(ExitCode::SUCCESS)
}
