//! `aerodm bench show`: a show of N drones — a leader and N − 1 offset copies of it on a
//! lattice beside and above it — planned (every drone in its own place, in parallel) and its
//! separation checked, at each N: time and memory.

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::Serialize;

use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::routine::Routine;
use crate::show::plan::{Proposer, check_separation, plan_show, separation_limit};
use crate::show::separation::SEPARATION_DT;
use crate::show::{Colour, Copy, Drone, Show};
use crate::world::World;

/// One show size.
#[derive(Debug, Clone, Serialize)]
pub struct ShowTiming {
    /// Drones.
    pub drones: usize,
    /// Primitives per drone.
    pub primitives: usize,
    /// The show's length (s): its longest flight.
    pub show_seconds: f64,
    /// Planning every drone (s, wall clock, all cores).
    pub plan_seconds: f64,
    /// Planning per drone (s).
    pub plan_seconds_per_drone: f64,
    /// Drones planned and passing every check.
    pub passed: usize,
    /// The separation check alone (s), the best of three.
    pub separation_seconds: f64,
    /// Pairs checked.
    pub pairs: usize,
    /// Steps per pair.
    pub steps: usize,
    /// Pairs × steps per second of the separation check.
    pub pair_steps_per_second: f64,
    /// Closest approach of any pair (m).
    pub closest: f64,
    /// Violations found.
    pub violations: usize,
    /// The sampled flights the check holds (MB).
    pub track_mb: f64,
    /// The process's peak resident memory so far (MB).
    pub peak_rss_mb: f64,
}

/// The process's peak resident set (MB), from `/proc/self/status` (NaN elsewhere).
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("VmHWM:"))?.to_string();
            line.split_whitespace().nth(1)?.parse::<f64>().ok()
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// The spacing (m) of [`formation`]'s lattice: across, and up.
pub const SPACING: [f64; 2] = [4.0, 5.0];

/// The show of `n` drones flying together: `leader` and `n − 1` offset copies on a lattice of
/// [`SPACING`] (13 places across, 2 levels), nearest first — for a venue with room for them
/// (the shipped `field`; the shipped routines of the other venues thread between obstacles
/// with no room beside them, so their offset copies are re-planned around obstacles or
/// flagged, which a benchmark of scale should not mix in).
pub fn formation(leader: &Routine, n: usize) -> Show {
    let mut spots: Vec<[f64; 3]> = (-6..=6)
        .flat_map(|j| (0..2).map(move |k| [0.0, SPACING[0] * j as f64, SPACING[1] * k as f64]))
        .filter(|o| *o != [0.0; 3])
        .collect();
    let norm = |o: &[f64; 3]| nalgebra::Vector3::from(*o).norm();
    spots.sort_by(|a, b| norm(a).total_cmp(&norm(b)).then(a[1].total_cmp(&b[1])));
    let mut show = Show::from_routine(leader.clone());
    show.drones[0].name = "d01".into();
    for k in 1..n {
        // Past the lattice's 25 places, the next round flies 10 s later.
        let (offset, round) = (spots[(k - 1) % spots.len()], (k - 1) / spots.len());
        show.drones.push(Drone {
            name: format!("d{:02}", k + 1),
            colour: Colour::palette(k),
            routine: None,
            copy: Some(Copy { of: "d01".into(), offset, mirror: None, delay: 10.0 * round as f64 }),
        });
    }
    show
}

/// Plans and checks a formation of each size in `counts` (in the order given).
pub fn bench_show(leader: &Routine, world: &World, counts: &[usize]) -> Vec<ShowTiming> {
    let library = Library::builtin().expect("the built-in maneuvers");
    let quad = Quadrotor::default();
    let cancel = AtomicBool::new(false);
    let mut out = Vec::new();
    for &n in counts {
        let show = formation(leader, n);
        let t = Instant::now();
        let plan =
            plan_show(&show, &library, world, &quad, &Default::default(), Proposer::Layouts, &cancel, &|_, _| {});
        let plan_seconds = t.elapsed().as_secs_f64();
        let flights: Vec<_> = plan.drones.iter().map(|d| d.trajectory()).collect();
        let limit = separation_limit(&show, world);
        let mut best = f64::INFINITY;
        let mut sep = plan.separation.clone();
        for _ in 0..3 {
            let t = Instant::now();
            sep = check_separation(&flights, limit, SEPARATION_DT);
            best = best.min(t.elapsed().as_secs_f64());
        }
        let steps = (sep.duration / sep.dt).round() as usize;
        let planned = flights.iter().flatten().count();
        let pairs = sep.pairs.len();
        out.push(ShowTiming {
            drones: n,
            primitives: leader.primitives.len(),
            show_seconds: sep.duration,
            plan_seconds,
            plan_seconds_per_drone: plan_seconds / n as f64,
            passed: plan.drones.iter().filter(|d| d.passed()).count(),
            separation_seconds: best,
            pairs,
            steps,
            pair_steps_per_second: (pairs * steps) as f64 / best,
            closest: sep.closest().map_or(f64::INFINITY, |c| c.distance),
            violations: sep.violations.len(),
            // Positions (24 B) and chord bounds (8 B) per step per planned drone.
            track_mb: (planned * (steps + 1) * 32) as f64 / 1e6,
            peak_rss_mb: peak_rss_mb(),
        });
    }
    out
}
