//! The sweep behind [`GuidanceConfig`]'s defaults (`aerodm eval guidance`): each knob varied
//! alone around the defaults, measured without the coarse check (so the success is guidance's
//! own).

use std::ops::ControlFlow;
use std::path::Path;

use super::collision::{TargetRule, median_spread, run_with, targets};
use crate::diffusion::guidance::GuidanceConfig;
use crate::diffusion::sampler::{Model, SampleError};
use crate::plan::generate::Venue;
use crate::progress::Progress;
use crate::world::World;

/// What a sweep runs.
#[derive(Debug, Clone, Copy)]
pub struct Sweep {
    /// Seeds 0..N per venue.
    pub seeds: u64,
    /// Primitives per run.
    pub n_aero: usize,
    /// Tracks per run.
    pub batch: usize,
}

/// The configurations of the sweep: no guidance, the defaults, and each knob set to a value
/// below and above its default.
pub fn configs() -> Vec<(String, Option<GuidanceConfig>)> {
    let d = GuidanceConfig::default();
    let mut configs: Vec<(String, Option<GuidanceConfig>)> =
        vec![("no guidance".into(), None), ("defaults".into(), Some(d))];
    let vary: Vec<(String, GuidanceConfig)> = vec![
        ("start_fraction 0.25".into(), GuidanceConfig { start_fraction: 0.25, ..d }),
        ("start_fraction 1.0".into(), GuidanceConfig { start_fraction: 1.0, ..d }),
        ("steps 5".into(), GuidanceConfig { steps: 5, ..d }),
        ("steps 20".into(), GuidanceConfig { steps: 20, ..d }),
        ("extra_steps 2".into(), GuidanceConfig { extra_steps: 2, ..d }),
        ("extra_steps 10".into(), GuidanceConfig { extra_steps: 10, ..d }),
        ("final_steps 0".into(), GuidanceConfig { final_steps: 0, ..d }),
        ("final_steps 200".into(), GuidanceConfig { final_steps: 200, ..d }),
        ("final_margin 0.02".into(), GuidanceConfig { final_margin: 0.02, ..d }),
        ("final_margin 0.5".into(), GuidanceConfig { final_margin: 0.5, ..d }),
        ("step_size 0.05".into(), GuidanceConfig { step_size: 0.05, ..d }),
        ("step_size 0.2".into(), GuidanceConfig { step_size: 0.2, ..d }),
        ("margin 0.3".into(), GuidanceConfig { margin: 0.3, ..d }),
        ("margin 0.8".into(), GuidanceConfig { margin: 0.8, ..d }),
        ("smooth_weight 0".into(), GuidanceConfig { smooth_weight: 0.0, ..d }),
        ("smooth_weight 2".into(), GuidanceConfig { smooth_weight: 2.0, ..d }),
        ("interpolate 0".into(), GuidanceConfig { interpolate: 0, ..d }),
        ("interpolate 5".into(), GuidanceConfig { interpolate: 5, ..d }),
        ("target_weight 0".into(), GuidanceConfig { target_weight: 0.0, ..d }),
        ("target_weight 2".into(), GuidanceConfig { target_weight: 2.0, ..d }),
        ("continuity_weight 0".into(), GuidanceConfig { continuity_weight: 0.0, ..d }),
        ("continuity_weight 2".into(), GuidanceConfig { continuity_weight: 2.0, ..d }),
        ("continuity_frames 5".into(), GuidanceConfig { continuity_frames: 5, ..d }),
        ("continuity_frames 20".into(), GuidanceConfig { continuity_frames: 20, ..d }),
    ];
    configs.extend(vary.into_iter().map(|(n, c)| (n, Some(c))));
    configs
}

/// Runs the sweep in `worlds` with `model` (from `dir`, named in the report) and returns the
/// report (Markdown); `on_row` gets the report so far after each configuration (to write it as
/// it grows).
pub fn sweep(
    model: &Model,
    dir: &Path,
    worlds: &[World],
    a: Sweep,
    mut on_row: impl FnMut(&str) -> std::io::Result<()>,
) -> Result<String, SweepError> {
    let venues: Vec<Venue<'_>> = worlds.iter().map(Venue::new).collect::<Result<_, _>>()?;
    let d = GuidanceConfig::default();
    let configs = configs();
    let mut p = Progress::new("runs", (configs.len() * worlds.len()) as u64 * a.seeds, 0);
    let mut s = format!(
        "# Guidance sweep\n\n`aerodm eval guidance --batch {} --n-aero {} --seeds {}` with `{}` (d {}): each knob of `GuidanceConfig` varied alone around the defaults ({}). Runs as Table I's protocol with the coarse check off (UnCheck), so the success rate is guidance's own: share of tracks passing the precise check after {} primitives, median over seeds; target error = median distance of the last frame from the target; seams = share of junctions no larger than the largest step inside.\n\n| config | {} | target error (m) | seams within (%) | s per run |\n| --- | {} ---: | ---: | ---: |\n",
        a.batch,
        a.n_aero,
        a.seeds,
        dir.display(),
        model.file.model.d_model,
        serde_json::to_string(&d).unwrap_or_default(),
        a.n_aero,
        worlds.iter().map(|w| format!("success {} (%)", w.scene.name)).collect::<Vec<_>>().join(" | "),
        worlds.iter().map(|_| "---: |").collect::<String>()
    );
    for (name, c) in &configs {
        let mut cells = Vec::new();
        let (mut errs, mut within, mut junctions, mut secs, mut n) = (Vec::new(), 0, 0, 0.0, 0);
        for (w, venue) in worlds.iter().zip(&venues) {
            let mut succ = Vec::new();
            for seed in 0..a.seeds {
                let start = &w.scene.start;
                let tg = targets(w, start.pos.into(), start.yaw, a.n_aero, &TargetRule::default(), seed);
                let r =
                    run_with(model, venue, &tg, c.as_ref(), false, a.batch, seed, |_, _| ControlFlow::Continue(()))?;
                succ.push(100.0 * r.success.last().copied().unwrap_or(0.0));
                errs.extend(r.target_error.iter().copied());
                within += r.seams.position_within.min(r.seams.attitude_within);
                junctions += r.seams.junctions;
                secs += r.seconds;
                n += 1;
                p.advance(1, &format!("{name} in {}", w.scene.name));
            }
            cells.push(format!("{:.1}", median_spread(&succ).0));
        }
        s.push_str(&format!(
            "| {name} | {} | {:.2} | {:.1} | {:.0} |\n",
            cells.join(" | "),
            crate::base::stats(errs).median,
            100.0 * within as f64 / junctions.max(1) as f64,
            secs / n.max(1) as f64
        ));
        on_row(&s)?;
    }
    Ok(s)
}

/// Why a sweep stopped.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// Sampling failed.
    #[error(transparent)]
    Sample(#[from] SampleError),
    /// A venue could not be prepared.
    #[error(transparent)]
    Venue(#[from] crate::plan::generate::GenerateError),
    /// The report could not be written.
    #[error("writing the report: {0}")]
    Write(#[from] std::io::Error),
}
