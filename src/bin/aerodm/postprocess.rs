//! `aerodm postprocess`: frames into a checked, flyable trajectory.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Args;

use aerodm::base::FramesFile;
use aerodm::corridor::CorridorBuilder;
use aerodm::flight::Quadrotor;
use aerodm::io::{read_json, write_json};
use aerodm::plan::{LabeledFrames, PostProcessor, PostSettings};
use aerodm::world::World;

use crate::vehicle::VehicleArgs;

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
    /// Solve primitive by primitive, seams held at the frames' own state, then check the whole
    /// flight (what the editor does while editing) instead of one problem over the routine.
    #[arg(long)]
    per_primitive: bool,
    /// Write the trajectory even if a check failed (the report says what).
    #[arg(long)]
    keep_failed: bool,
    /// Replace existing output files.
    #[arg(long)]
    overwrite: bool,
    #[command(flatten)]
    vehicle: VehicleArgs,
}

pub fn settings_from(path: &Option<PathBuf>, alpha: Option<f64>, single_stage: bool) -> Result<PostSettings> {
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

/// Post-processes generated frames in their venue as `aerodm postprocess` does by default
/// (hierarchically, over the whole routine); `origin` names the input in errors.
pub fn post_process(
    file: &FramesFile,
    world: &World,
    vehicle: &VehicleArgs,
    origin: &Path,
) -> Result<aerodm::plan::PostResult> {
    let frames =
        LabeledFrames::from_file(file, &world.scene.name).map_err(|e| anyhow::anyhow!("{}: {e}", origin.display()))?;
    let quad = vehicle.apply(Quadrotor::default())?;
    let settings = PostSettings::default();
    let corridors = CorridorBuilder::new(world, settings.corridor);
    PostProcessor::new(&corridors, quad, settings)
        .run(&frames)
        .map_err(|e| anyhow::anyhow!("{}: {e}", origin.display()))
}

pub fn run(a: &PostprocessArgs) -> Result<ExitCode> {
    aerodm::io::distinct_outputs(&[("--output", Some(&a.output)), ("--report", a.report.as_deref())])
        .map_err(anyhow::Error::msg)?;
    // The flags first: a mistyped limit is told before any file is read.
    let quad = a.vehicle.apply(Quadrotor::default())?;
    let world = crate::load_world(&a.scene)?;
    let file: FramesFile = read_json(&a.frames)?;
    let frames = LabeledFrames::from_file(&file, &world.scene.name)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.frames.display()))?;
    let settings = settings_from(&a.settings, a.alpha, a.single_stage)?;
    let corridors = CorridorBuilder::new(&world, settings.corridor);
    let pp = PostProcessor::new(&corridors, quad, settings);
    let res = if a.per_primitive {
        pp.run_incremental(&frames, &[], &mut |_| true).map(|r| r.map(|(_, post)| post))
    } else {
        pp.run(&frames).map(Some)
    }
    .map_err(|e| anyhow::anyhow!("{}: {e}", a.frames.display()))?
    .ok_or_else(|| anyhow::anyhow!("post-processing stopped"))?;
    if let Some(p) = &a.report {
        write_json(p, &res.report, a.overwrite)?;
    }
    print_post(&res, frames.pos.len());
    write_post(&res, &a.output, file.seed, a.keep_failed, a.overwrite)
}

/// What a post-processing run did, on stderr.
pub fn print_post(res: &aerodm::plan::PostResult, n_frames: usize) {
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
        "speed {:.2}/{:.2} m/s, thrust {:.2}–{:.2}/{:.1}–{:.1} m/s², rotors {:.2}–{:.2}/{:.0}–{:.1} N, |ω_xy| {:.2}/{:.2}, |ω_z| {:.2}/{:.2} rad/s, clearance {:.3}/{:.3} m, key attitude ≤ {:.1}/{:.0}°",
        r.whole.max_speed,
        r.limits.v_max,
        r.whole.thrust[0],
        r.whole.thrust[1],
        r.limits.thrust[0],
        r.limits.thrust[1],
        r.whole.rotor_thrust[0],
        r.whole.rotor_thrust[1],
        r.limits.rotor_thrust[0],
        r.limits.rotor_thrust[1],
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
pub fn write_post(
    res: &aerodm::plan::PostResult,
    output: &Path,
    seed: Option<u64>,
    keep_failed: bool,
    overwrite: bool,
) -> Result<ExitCode> {
    let r = &res.report;
    if r.passed || keep_failed {
        write_json(output, &res.trajectory_file(seed), overwrite)?;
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
