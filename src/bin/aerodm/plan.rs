//! `aerodm plan`: a routine planned without the model into one checked trajectory.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::flight::Quadrotor;
use aerodm::io::write_json;
use aerodm::world::World;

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
    let mut file = preview::frames(&plans, &quad, &routine.scene).context("singular attitude in the chained flight")?;
    file.hover = routine.end == aerodm::routine::End::Hover;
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
