//! `aerodm plan`: a routine planned without the model into one checked trajectory.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::flight::Quadrotor;
use aerodm::io::write_json;

use crate::postprocess::{print_post, write_post};
use crate::vehicle::VehicleArgs;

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
pub fn run(a: &PlanArgs) -> Result<ExitCode> {
    aerodm::io::distinct_outputs(&[
        ("--output", Some(&a.output)),
        ("--report", a.report.as_deref()),
        ("--frames", a.frames.as_deref()),
    ])
    .map_err(anyhow::Error::msg)?;
    // The frames are written before post-processing, so that they are there to look at if it fails.
    let p = plan_routine(&a.routine, &a.vehicle, |frames| match &a.frames {
        Some(path) => Ok(write_json(path, frames, a.overwrite)?),
        None => Ok(()),
    })?;
    if let Some(path) = &a.report {
        write_json(path, &p.result.report, a.overwrite)?;
    }
    print_post(&p.result, p.frames.positions.len());
    write_post(&p.result, &a.output, Some(p.routine.seed), a.keep_failed, a.overwrite)
}

/// A routine planned and post-processed: the routine, the chained frames and the result.
pub struct Planned {
    pub routine: aerodm::routine::Routine,
    pub frames: aerodm::base::FramesFile,
    pub result: aerodm::plan::PostResult,
}

/// Plans the routine in `path` without the model (what `aerodm plan` writes), each primitive's
/// outcome on stderr; `chained` sees the chained frames before they are post-processed.
pub fn plan_routine(
    path: &Path,
    vehicle: &VehicleArgs,
    chained: impl FnOnce(&aerodm::base::FramesFile) -> Result<()>,
) -> Result<Planned> {
    use aerodm::plan::preview;
    let quad = vehicle.apply(Quadrotor::default())?;
    let library = aerodm::maneuver::Library::builtin()?;
    let routine = aerodm::routine::Routine::load(path, &library)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let scene = routine.scene_path(dir);
    let world = crate::load_world(&scene).with_context(|| format!("{}: `scene`", path.display()))?;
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
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if plans.is_empty() {
        bail!("{}: `primitives`: expected at least one primitive, got none", path.display());
    }
    let mut frames = preview::frames(&plans, &quad, &routine, &world.scene.name)
        .context("singular attitude in the chained flight")?;
    frames.hover = routine.end == aerodm::routine::End::Hover;
    chained(&frames)?;
    let result = preview::post_process_frames(&frames, &world, &quad, &settings)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(Planned { routine, frames, result })
}
