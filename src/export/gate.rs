//! The export gate: what must hold before a trajectory goes to a drone, checked afresh on the
//! trajectory itself (not on the report stored beside it, which a file may carry stale or
//! edited) — every limit of the vehicle the file names (speed, collective thrust, body rates,
//! each rotor's thrust, attitude continuity; with the problem the file came from, its corridor,
//! waypoint radii and key attitudes too), and the simulated flight
//! ([`crate::sim::fly_trajectory`]: the SE(3) controller, rate loop and motor lag) tracking
//! within [`TRACK_ATTITUDE_DEG`] and [`TRACK_POSITION_M`]. Callers that know the venue add its
//! clearance failures ([`Gate::push`]).

use serde::Serialize;

use crate::optim::report::{Report, post_check};
use crate::optim::{Problem, Settings, TrajectoryFile};
use crate::sim::{SimResult, SimSettings, fly_trajectory};

/// Largest attitude error (deg) of the simulated flight the gate lets through.
pub const TRACK_ATTITUDE_DEG: f64 = 10.0;
/// Largest position error (m) of the simulated flight the gate lets through.
pub const TRACK_POSITION_M: f64 = 0.10;

/// One thing that fails, where.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateFailure {
    /// What fails (a constraint of the report, `simulated attitude error`, `simulated position
    /// error`, `simulated flight diverged`, or the caller's, e.g. a collision).
    pub what: String,
    /// The worst value found.
    pub value: f64,
    /// The limit it was checked against.
    pub limit: f64,
    /// Where (s from the start).
    pub t: f64,
    /// In which primitive of the routine (0-based), where the caller knows the primitives.
    pub primitive: Option<u32>,
}

/// The gate's verdict on one trajectory.
#[derive(Debug, Clone, Serialize)]
pub struct Gate {
    /// The limits re-checked on the trajectory.
    pub report: Report,
    /// Whether the file's own problem (corridor, waypoints, key attitudes) was checked too, or
    /// only the vehicle's limits (a file without one, or with one that does not fit).
    pub with_problem: bool,
    /// The simulated flight (`None`: it diverged, or the attitude is singular somewhere).
    #[serde(skip)]
    pub flight: Option<SimResult>,
    /// Everything that fails, in time order.
    pub failures: Vec<GateFailure>,
}

impl Gate {
    /// Whether nothing fails.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }

    /// Adds a failure the caller found (the venue's clearance), keeping time order.
    pub fn push(&mut self, f: GateFailure) {
        let at = self.failures.partition_point(|g| g.t <= f.t);
        self.failures.insert(at, f);
    }

    /// One line per failure, for a message or a confirmation question.
    pub fn describe(&self) -> String {
        self.failures
            .iter()
            .map(|f| {
                let place = f.primitive.map_or(String::new(), |p| format!(" (primitive {})", p + 1));
                format!("{}: {:.3} against {:.3} at t = {:.2} s{place}", f.what, f.value, f.limit, f.t)
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// The problem the file's trajectory is checked against: its own, judged with the file's
/// vehicle (the problem's may carry the planner's raised thrust floor), when it fits the
/// trajectory piece for piece; otherwise the vehicle's limits alone.
fn problem_of(file: &TrajectoryFile) -> (Problem, bool) {
    let pieces = file.trajectory.pieces.len();
    match &file.problem {
        Some(p) if p.pieces() == pieces && (p.polytopes.is_empty() || p.polytopes.len() == pieces) => {
            (Problem { vehicle: file.vehicle, ..p.clone() }, true)
        }
        _ => (
            Problem {
                description: None,
                vehicle: file.vehicle,
                start: Default::default(),
                end: Default::default(),
                soft_start: None,
                soft_end: None,
                waypoints: Vec::new(),
                polytopes: Vec::new(),
                bounds: None,
                yaw: None,
                settings: Settings::default(),
            },
            false,
        ),
    }
}

/// Checks `file` for export: its limits re-checked and its simulated flight (`sim`).
pub fn check(file: &TrajectoryFile, sim: &SimSettings) -> Gate {
    let (problem, with_problem) = problem_of(file);
    let report = post_check(&problem, &file.trajectory);
    let mut failures: Vec<GateFailure> = report
        .violations
        .iter()
        .map(|v| GateFailure { what: v.constraint.clone(), value: v.value, limit: v.limit, t: v.t, primitive: None })
        .collect();
    let flight = fly_trajectory(&file.vehicle, &file.trajectory, sim);
    match &flight {
        None => failures.push(GateFailure {
            what: "simulated flight diverged".into(),
            value: f64::INFINITY,
            limit: TRACK_POSITION_M,
            t: 0.0,
            primitive: None,
        }),
        Some(r) => {
            // When: the worst recorded sample (the maxima are over every step).
            let worst = r.tracking_between(f64::NEG_INFINITY, f64::INFINITY);
            let (att, t_att) = worst.map_or((f64::NEG_INFINITY, 0.0), |w| w.attitude);
            if r.max_att_error_deg > TRACK_ATTITUDE_DEG {
                failures.push(GateFailure {
                    what: "simulated attitude error (deg)".into(),
                    value: r.max_att_error_deg.max(att),
                    limit: TRACK_ATTITUDE_DEG,
                    t: t_att,
                    primitive: None,
                });
            }
            let (pos, t_pos) = worst.map_or((f64::NEG_INFINITY, 0.0), |w| w.position);
            if r.max_pos_error > TRACK_POSITION_M {
                failures.push(GateFailure {
                    what: "simulated position error (m)".into(),
                    value: r.max_pos_error.max(pos),
                    limit: TRACK_POSITION_M,
                    t: t_pos,
                    primitive: None,
                });
            }
        }
    }
    failures.sort_by(|a, b| a.t.total_cmp(&b.t));
    Gate { report, with_problem, flight, failures }
}
