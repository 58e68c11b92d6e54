//! A routine planned without the model: each primitive is laid out from the designer's target
//! and maneuver ([`crate::maneuver::design::between`]), optimized from where the previous one
//! ended, and the chained flight is sampled into frames that go through the same
//! post-processing the generator's frames go through. This is what the editor shows until (and
//! besides) generation; an edit to primitive `i` re-plans `i..` only.

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::postprocess::{LabeledFrames, PostError, PostProcessor, PostResult, PostSettings};
use crate::base::{Aabb, BoundaryState, DT, Frames, FramesFile, Hold};
use crate::corridor::CorridorBuilder;
use crate::flight::Quadrotor;
use crate::flight::rotation::matrix_to_r6;
use crate::maneuver::Library;
use crate::maneuver::design::{Between, between};
use crate::minco::Trajectory;
use crate::optim::problem::Problem;
use crate::optim::report::Report;
use crate::routine::{ANY, Routine};
use crate::world::World;

/// How a routine is previewed.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreviewSettings {
    /// Layout of each primitive.
    pub layout: Between,
    /// Post-processing of the chained frames.
    pub post: PostSettings,
}

/// One primitive, optimized.
#[derive(Debug, Clone)]
pub struct PrimitivePlan {
    /// The problem it was laid out as.
    pub problem: Problem,
    /// The optimized flight (also when it failed its check: the editor shows it, flagged).
    pub trajectory: Trajectory,
    /// The optimizer's check.
    pub report: Report,
    /// Where it ends: position, and the velocity, acceleration and jerk the next starts with.
    pub end_pos: Vector3<f64>,
    /// End derivatives.
    pub end: BoundaryState,
}

/// Why a primitive could not be planned.
#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    /// The layout was refused by the optimizer.
    #[error("primitive {primitive}: {message}")]
    Problem {
        /// 1-based primitive number.
        primitive: usize,
        /// The optimizer's reason.
        message: String,
    },
    /// Cancelled by a newer edit.
    #[error("cancelled")]
    Cancelled,
    /// Post-processing failed outright.
    #[error(transparent)]
    Post(#[from] PostError),
}

/// The venue's flyable box for the optimizer (bounds shrunk by the drone radius and margin).
pub fn flyable_bounds(world: &World) -> Aabb {
    let c = world.scene.drone_radius + world.scene.safety_margin;
    let b = &world.scene.bounds;
    Aabb { min: [b.min[0] + c, b.min[1] + c, b.min[2] + c], max: [b.max[0] - c, b.max[1] - c, b.max[2] - c] }
}

/// Plans primitive `i` of `routine` from `start_pos` flying with `start` derivatives.
pub fn plan_primitive(
    routine: &Routine,
    i: usize,
    start_pos: Vector3<f64>,
    start: BoundaryState,
    library: &Library,
    world: &World,
    quad: &Quadrotor,
    settings: &PreviewSettings,
) -> Result<PrimitivePlan, PreviewError> {
    let p = &routine.primitives[i];
    let maneuver = if p.maneuver == ANY {
        None
    } else {
        Some(library.get(&p.maneuver).map_err(|e| PreviewError::Problem { primitive: i + 1, message: e.to_string() })?)
    };
    let start = within_limits(start, quad);
    // The layout as set, then smaller with a longer run-up: the first that passes its check,
    // else the one with the fewest failed checks.
    let layouts = [
        settings.layout,
        Between { size: settings.layout.size * 0.5, lead: settings.layout.lead + 1.0, ..settings.layout },
        Between { size: 0.0, lead: settings.layout.lead + 2.0, ..settings.layout },
    ];
    let mut best: Option<PrimitivePlan> = None;
    // The flight keeps the drone radius and the safety margin from the venue's obstacles (the
    // frames' own check asks for the radius; post-processing then has room to move).
    let clearance =
        world.field().map(|f| crate::optim::Clearance::new(f, world.scene.drone_radius + world.scene.safety_margin));
    for layout in &layouts {
        let mut problem = between(
            maneuver,
            start_pos,
            Vector3::from(start.vel),
            Vector3::from(p.target),
            layout,
            Some(flyable_bounds(world)),
            p.mirrored == Some(true),
        );
        problem.bounds =
            Some(layout_box(&problem, maneuver.and_then(|m| m.vertical_room).unwrap_or(1.0), flyable_bounds(world)));
        problem.start = start;
        if p.rests() {
            // A hold follows: the primitive stops at its target.
            (problem.end, problem.soft_end) = (BoundaryState::default(), None);
        }
        // Only the thrust axes of these flights reach post-processing, so they are solved with
        // the flown (transported) heading, which has no yaw-rate limit to fail.
        problem.vehicle = Quadrotor { heading: crate::flight::Heading::FLOWN, ..*quad };
        // For the same reason the rotors are post-processing's to keep (as they are for the
        // model's frames): a layout is judged on everything else.
        problem.settings.chi_rotor = 0.0;
        let sol = crate::optim::solve_with(&problem, clearance.as_ref())
            .map_err(|e| PreviewError::Problem { primitive: i + 1, message: e.to_string() })?;
        let judged =
            |r: &Report| r.violations.iter().filter(|v| v.constraint != crate::optim::report::ROTOR_THRUST).count();
        let t = sol.trajectory.duration();
        let end_pos = sol.trajectory.eval(t, 0);
        let end = BoundaryState {
            vel: sol.trajectory.eval(t, 1).into(),
            acc: sol.trajectory.eval(t, 2).into(),
            jerk: sol.trajectory.eval(t, 3).into(),
        };
        let plan = PrimitivePlan { problem, trajectory: sol.trajectory, report: sol.report, end_pos, end };
        if judged(&plan.report) == 0 {
            return Ok(plan);
        }
        if best.as_ref().is_none_or(|b| judged(&plan.report) < judged(&b.report)) {
            best = Some(plan);
        }
    }
    Ok(best.expect("at least one layout is tried"))
}

/// The box the optimizer keeps a designer's primitive in: its waypoints' box grown by
/// `vertical` metres up and down and 1.5 m sideways, within the venue (as the expert designs
/// keep their flights near their keys; without it, time-optimal flights swing wide into
/// obstacles the per-primitive optimization does not see).
fn layout_box(problem: &Problem, vertical: f64, venue: Aabb) -> Aabb {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for w in &problem.waypoints {
        for k in 0..3 {
            lo[k] = lo[k].min(w.pos[k]);
            hi[k] = hi[k].max(w.pos[k]);
        }
    }
    let grow = [1.5, 1.5, vertical];
    let mut b = venue;
    for k in 0..3 {
        b.min[k] = (lo[k] - grow[k]).max(venue.min[k]).min(lo[k]);
        b.max[k] = (hi[k] + grow[k]).min(venue.max[k]).max(hi[k]);
    }
    b
}

/// A previous primitive's end state brought inside `quad`'s limits (its check allows a few
/// per cent over them, a new problem's start does not): speed to 99 % of the limit, thrust into
/// its range. The chained frames stay continuous to within that, and post-processing
/// re-optimizes the whole flight anyway.
fn within_limits(mut s: BoundaryState, quad: &Quadrotor) -> BoundaryState {
    let v = Vector3::from(s.vel);
    if v.norm() > 0.99 * quad.v_max {
        s.vel = (v * (0.99 * quad.v_max / v.norm())).into();
    }
    let g = Vector3::new(0.0, 0.0, quad.gravity);
    let tau = Vector3::from(s.acc) + g;
    let f = tau.norm();
    let (lo, hi) = (quad.thrust_min * 1.01, quad.thrust_max * 0.99);
    if f > hi || f < lo {
        let dir = tau.try_normalize(1e-9).unwrap_or_else(Vector3::z);
        s.acc = (dir * f.clamp(lo, hi) - g).into();
    }
    s
}

/// Plans primitives `from..` of `routine`, continuing from `done` (the plans of `..from`,
/// kept), calling `progress(i)` after each; stops at `cancel`.
pub fn plan_primitives(
    routine: &Routine,
    done: Vec<PrimitivePlan>,
    library: &Library,
    world: &World,
    quad: &Quadrotor,
    settings: &PreviewSettings,
    cancel: &AtomicBool,
    progress: &mut dyn FnMut(usize, &PrimitivePlan),
) -> Result<Vec<PrimitivePlan>, PreviewError> {
    let mut plans = done;
    plans.truncate(routine.primitives.len());
    for i in plans.len()..routine.primitives.len() {
        if cancel.load(Ordering::Relaxed) {
            return Err(PreviewError::Cancelled);
        }
        let (pos, state) = match plans.last() {
            Some(p) => (p.end_pos, p.end),
            None => (Vector3::from(routine.start.pos), BoundaryState::default()),
        };
        let plan = plan_primitive(routine, i, pos, state, library, world, quad, settings)?;
        progress(i, &plan);
        plans.push(plan);
    }
    Ok(plans)
}

/// The chained flight of `plans` as one trajectory (pieces in order; continuous, since each
/// primitive starts with the previous one's end derivatives) and each primitive's start time.
pub fn chain(plans: &[PrimitivePlan]) -> (Trajectory, Vec<f64>) {
    let mut pieces = Vec::new();
    let mut starts = Vec::with_capacity(plans.len());
    let mut t = 0.0;
    for p in plans {
        starts.push(t);
        t += p.trajectory.duration();
        pieces.extend(p.trajectory.pieces.iter().cloned());
    }
    (Trajectory { pieces, yaw: Vec::new() }, starts)
}

/// The chained flight sampled into frames every [`DT`] (attitudes of `quad`'s dataset heading,
/// as the model's frames carry: [`Frames::from_trajectory`]), tagged with their primitive, with
/// the routine's holds: its start delay at frame 0, and each hold at the frame nearest where its
/// primitive comes to rest (that primitive's last). The file names the venue by `venue`, the
/// scene's own name (what post-processing checks it against), whether the routine refers to
/// it by name or by path.
pub fn frames(plans: &[PrimitivePlan], quad: &Quadrotor, routine: &Routine, venue: &str) -> Option<FramesFile> {
    let (traj, starts) = chain(plans);
    let sampled = Frames::from_trajectory(&traj, quad)?;
    let n = sampled.len();
    let mut prim: Vec<u32> =
        (0..n).map(|k| starts.iter().rposition(|&s| s <= k as f64 * DT + 1e-9).unwrap_or(0) as u32).collect();
    let mut holds = Vec::new();
    if routine.start.delay > 0.0 {
        holds.push(Hold { frame: 0, seconds: routine.start.delay });
    }
    for (i, p) in plans.iter().enumerate() {
        let Some(rp) = routine.primitives.get(i).filter(|rp| rp.rests()) else { continue };
        let k = (((starts[i] + p.trajectory.duration()) / DT).round() as usize).min(n - 1);
        if holds.last().is_some_and(|h: &Hold| h.frame >= k) {
            continue;
        }
        prim[k] = i as u32;
        holds.push(Hold { frame: k, seconds: rp.hold });
    }
    let mut f = FramesFile::new(DT, sampled.pos.iter().map(|&p| p.into()).collect());
    f.r6 = Some(sampled.rot.iter().map(matrix_to_r6).collect());
    f.primitive = Some(prim);
    f.scene = Some(venue.to_string());
    f.start = Some(BoundaryState::default());
    f.holds = holds;
    Some(f)
}

/// Post-processes the chained frames of `plans` in `world`.
pub fn post_process(
    plans: &[PrimitivePlan],
    world: &World,
    quad: &Quadrotor,
    settings: &PreviewSettings,
    routine: &Routine,
) -> Result<PostResult, PreviewError> {
    let mut file = frames(plans, quad, routine, &world.scene.name).ok_or(PreviewError::Problem {
        primitive: plans.len(),
        message: "singular attitude in the chained flight".into(),
    })?;
    file.hover = routine.end == crate::routine::End::Hover;
    post_process_frames(&file, world, quad, settings)
}

/// Post-processes a frames file of the chained flight (what [`post_process`] does after
/// [`frames`]; the command line writes the file in between).
pub fn post_process_frames(
    file: &FramesFile,
    world: &World,
    quad: &Quadrotor,
    settings: &PreviewSettings,
) -> Result<PostResult, PreviewError> {
    let frames = LabeledFrames::from_file(file, &world.scene.name)?;
    let corridors = CorridorBuilder::new(world, settings.post.corridor);
    Ok(PostProcessor::new(&corridors, *quad, settings.post).run(&frames)?)
}
