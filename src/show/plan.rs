//! A show planned drone by drone — each drone's routine (a copy's resolved in its own place)
//! laid out, optimized and post-processed as `aerodm plan` does one routine — and then checked
//! as a whole: each flight's venue issues and feasibility, and the separation of every pair.

use std::sync::atomic::AtomicBool;

use rayon::prelude::*;

use super::Show;
use super::separation::{SEPARATION_DT, Separation, Track, separation};
use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::minco::Trajectory;
use crate::plan::PostResult;
use crate::plan::preview::{self, PreviewSettings};
use crate::routine::{Issue, IssueKind, Reach, Routine};
use crate::world::World;

/// One drone's planned flight.
#[derive(Debug, Clone)]
pub struct DronePlan {
    /// The drone's name.
    pub name: String,
    /// Its routine (a copy's as resolved).
    pub routine: Routine,
    /// Its start or targets the flight cannot reach: outside the venue, or closer to an
    /// obstacle than the drone's radius (inside one) — the post-processing keeps the flight
    /// clear of it, so it ends elsewhere.
    pub unreachable: Vec<Issue>,
    /// What else is wrong with its start and targets (warnings: near an obstacle but within
    /// reach, out of a primitive's usual reach).
    pub issues: Vec<Issue>,
    /// Its post-processed flight, or why there is none.
    pub result: Result<PostResult, String>,
}

impl DronePlan {
    /// Its trajectory, if it was planned.
    pub fn trajectory(&self) -> Option<&Trajectory> {
        self.result.as_ref().ok().map(|r| &r.trajectory)
    }

    /// Whether it is flyable as planned and flies where it was asked: planned, every check of
    /// its post-processing passed, every target reachable.
    pub fn passed(&self) -> bool {
        self.unreachable.is_empty() && self.result.as_ref().is_ok_and(|r| r.report.passed)
    }

    /// What fails, one line each (empty when it passed).
    pub fn problems(&self) -> Vec<String> {
        let mut out: Vec<String> =
            self.unreachable.iter().map(|i| format!("{i}: the flight cannot reach it")).collect();
        match &self.result {
            Err(e) => out.push(format!("not planned: {e}")),
            Ok(r) => out.extend(r.report.failures.iter().map(|f| {
                format!(
                    "{}: {:.3} against {:.3} at t = {:.2} s (primitive {}, at {:.2}, {:.2}, {:.2})",
                    f.constraint,
                    f.value,
                    f.limit,
                    f.t,
                    f.primitive + 1,
                    f.point[0],
                    f.point[1],
                    f.point[2]
                )
            })),
        }
        out
    }
}

/// A whole show planned and checked.
#[derive(Debug, Clone)]
pub struct ShowPlan {
    /// Each drone, in the show's order.
    pub drones: Vec<DronePlan>,
    /// The separation of the drones that were planned (their indices are the show's).
    pub separation: Separation,
}

impl ShowPlan {
    /// Whether every drone passed and no pair comes too close.
    pub fn passed(&self) -> bool {
        self.drones.iter().all(DronePlan::passed) && self.separation.passed()
    }
}

/// The least centre-to-centre distance of a show in `world`: its separation plus two radii.
pub fn separation_limit(show: &Show, world: &World) -> f64 {
    show.separation + 2.0 * world.scene.drone_radius
}

/// Checks the separation of planned flights (`None`: not planned, left out), every `dt`;
/// the pairs' indices are those of `flights`.
pub fn check_separation(flights: &[Option<&Trajectory>], limit: f64, dt: f64) -> Separation {
    let duration = flights.iter().flatten().map(|t| t.duration()).fold(0.0, f64::max);
    let planned: Vec<usize> = (0..flights.len()).filter(|&i| flights[i].is_some()).collect();
    let tracks: Vec<Track> = planned.par_iter().map(|&i| Track::new(flights[i].unwrap(), dt, duration)).collect();
    let mut sep = separation(&tracks, limit);
    for c in sep.pairs.iter_mut().chain(sep.violations.iter_mut().map(|v| &mut v.closest)) {
        (c.a, c.b) = (planned[c.a], planned[c.b]);
    }
    sep
}

/// Plans every drone of `show` in `world` with the maneuvers' layouts (in parallel), then
/// checks the separation every [`SEPARATION_DT`]. `done(i)` is called as drone `i` is planned;
/// `cancel` stops the drones not yet done (they come back unplanned).
pub fn plan_show(
    show: &Show,
    library: &Library,
    world: &World,
    quad: &Quadrotor,
    settings: &PreviewSettings,
    cancel: &AtomicBool,
    done: &(dyn Fn(usize, &DronePlan) + Sync),
) -> ShowPlan {
    let routines = show.routines();
    let drones: Vec<DronePlan> = routines
        .into_par_iter()
        .enumerate()
        .map(|(i, routine)| {
            let plan = plan_drone(&show.drones[i].name, routine, library, world, quad, settings, cancel);
            done(i, &plan);
            plan
        })
        .collect();
    let flights: Vec<Option<&Trajectory>> = drones.iter().map(DronePlan::trajectory).collect();
    let separation = check_separation(&flights, separation_limit(show, world), SEPARATION_DT);
    ShowPlan { drones, separation }
}

/// One drone's routine planned and post-processed in `world`.
pub fn plan_drone(
    name: &str,
    routine: Routine,
    library: &Library,
    world: &World,
    quad: &Quadrotor,
    settings: &PreviewSettings,
    cancel: &AtomicBool,
) -> DronePlan {
    let (unreachable, issues) = routine.issues(world, &Reach::default()).into_iter().partition(|i| match i.kind {
        IssueKind::OutOfBounds => true,
        IssueKind::InObstacle { clearance, .. } => clearance < world.scene.drone_radius,
        IssueKind::OutOfReach { .. } => false,
    });
    let result = if routine.primitives.is_empty() {
        Err("no primitives".to_string())
    } else {
        preview::plan_primitives(&routine, Vec::new(), library, world, quad, settings, cancel, &mut |_, _| {})
            .and_then(|plans| preview::post_process(&plans, world, quad, settings, &routine))
            .map_err(|e| e.to_string())
    };
    DronePlan { name: name.to_string(), routine, unreachable, issues, result }
}
