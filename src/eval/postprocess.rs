//! The post-processing experiment (issue "Post-processing"): expert primitives with the noise
//! of a model's output, placed in venues where they are free, post-processed hierarchically
//! and in a single stage, then flown in simulation — and the same noisy frames flown directly.
//!
//! Noise: each position gets N(0, σ_p²) per axis and each attitude a rotation by a vector with
//! N(0, σ_a²) per axis. Placement ([`place_all`]): per venue and maneuver, sources in a seeded
//! random order, each tried at random turns about z and offsets until its frames (and the
//! swept sphere between them) clear the drone radius plus the safety margin; sources that fit
//! nowhere are counted and skipped.

use std::time::Instant;

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::base::stats;
use crate::corridor::CorridorBuilder;
use crate::flight::Quadrotor;
use crate::plan::postprocess::{LabeledFrames, PostProcessor, PostSettings};
use crate::sim::{SimSettings, fly_frames, fly_trajectory};
use crate::world::World;

/// A clean primitive: frames 0.1 s apart with their attitudes, and its maneuver.
#[derive(Debug, Clone)]
pub struct Source {
    /// Maneuver name.
    pub maneuver: String,
    /// Positions (m).
    pub pos: Vec<Vector3<f64>>,
    /// Attitudes.
    pub rot: Vec<Matrix3<f64>>,
}

/// Experiment settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExperimentSettings {
    /// Position noise σ per axis (m).
    pub sigma_pos: f64,
    /// Attitude noise σ per axis (deg).
    pub sigma_att_deg: f64,
    /// Frame spacing (s).
    pub dt: f64,
    /// Seed.
    pub seed: u64,
    /// Also solve in a single stage and fly the raw frames.
    pub compare: bool,
    /// The simulated flights.
    pub sim: SimSettings,
}

impl Default for ExperimentSettings {
    fn default() -> Self {
        ExperimentSettings {
            sigma_pos: 0.05,
            sigma_att_deg: 3.0,
            dt: 0.1,
            seed: 0,
            compare: true,
            sim: SimSettings::default(),
        }
    }
}

/// Tracking errors of one simulated flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    /// Largest position error (m).
    pub pos: f64,
    /// Largest thrust-axis (tilt) error (deg).
    pub tilt_deg: f64,
    /// Largest full attitude error, heading included (deg).
    pub att_deg: f64,
}

/// How closely a trajectory follows the frames it was made from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fidelity {
    /// Largest position deviation (m).
    pub max_pos: f64,
    /// Median position deviation (m).
    pub median_pos: f64,
    /// Largest angle between the trajectory's thrust axis and a frame's body z (deg).
    pub max_att_deg: f64,
    /// Median of that angle (deg).
    pub median_att_deg: f64,
}

/// The trajectory against frames: frame `k` between waypoint frames `cuts[i] ≤ k ≤ cuts[i+1]`
/// maps linearly into piece `i`'s optimized duration.
pub fn fidelity(
    traj: &crate::minco::Trajectory,
    cuts: &[usize],
    pos: &[Vector3<f64>],
    rot: &[Matrix3<f64>],
    gravity: f64,
) -> Fidelity {
    let starts = traj.piece_starts();
    let mut times = vec![0.0; pos.len()];
    for i in 0..cuts.len() - 1 {
        let (a, b) = (cuts[i], cuts[i + 1]);
        for k in a..=b {
            times[k] = starts[i] + traj.pieces[i].duration * (k - a) as f64 / (b - a) as f64;
        }
    }
    fidelity_at(traj, &times, pos, rot, gravity)
}

/// The trajectory at `times[k]` against frame `k`.
pub fn fidelity_at(
    traj: &crate::minco::Trajectory,
    times: &[f64],
    pos: &[Vector3<f64>],
    rot: &[Matrix3<f64>],
    gravity: f64,
) -> Fidelity {
    let (dp, da): (Vec<f64>, Vec<f64>) = times
        .iter()
        .zip(pos.iter().zip(rot))
        .map(|(&t, (p, r))| {
            let thrust = traj.eval(t, 2) + Vector3::new(0.0, 0.0, gravity);
            (
                (traj.eval(t, 0) - p).norm(),
                crate::flight::rotation::angle_between(&thrust.normalize(), &r.column(2).into_owned()).to_degrees(),
            )
        })
        .unzip();
    Fidelity {
        max_pos: dp.iter().copied().fold(0.0, f64::max),
        max_att_deg: da.iter().copied().fold(0.0, f64::max),
        median_pos: crate::base::stats(dp).median,
        median_att_deg: crate::base::stats(da).median,
    }
}

/// One solve's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Whether every check passed.
    pub passed: bool,
    /// What failed.
    pub failed: Vec<String>,
    /// Each failure with its value, limit and time in the trajectory.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub details: Vec<String>,
    /// Worst body-rate excess over its limit, as a ratio (|ω_xy|/limit or |ω_z|/limit, ≤ 1 is
    /// within).
    pub worst_rate_ratio: f64,
    /// Wall time (s).
    pub seconds: f64,
}

/// One case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseResult {
    /// Maneuver.
    pub maneuver: String,
    /// Venue.
    pub venue: String,
    /// Frames.
    pub frames: usize,
    /// Post-processing with its fallbacks (the product's path).
    pub post: Outcome,
    /// Attempts it took.
    pub attempts: usize,
    /// Largest key attitude error (deg).
    pub max_key_error_deg: f64,
    /// Smallest clearance (m).
    pub min_clearance: f64,
    /// Smallest and largest single-rotor thrust (N) the flight asks for.
    #[serde(default)]
    pub rotor_thrust: [f64; 2],
    /// Fidelity to the clean frames: the trajectory at each frame's time (mapped through the
    /// optimized piece times) against the frame — largest and median position deviation (m)
    /// and thrust-axis deviation (deg).
    pub fidelity: Option<Fidelity>,
    /// Key frames, polytopes, pieces of the result.
    pub keyframes: usize,
    /// Polytopes.
    pub polytopes: usize,
    /// Corridor time (s).
    pub corridor_seconds: f64,
    /// The first attempt alone, hierarchical.
    pub hierarchical: Option<Outcome>,
    /// The first attempt alone, single stage.
    pub single_stage: Option<Outcome>,
    /// Simulated tracking of the result.
    pub tracking: Option<Tracking>,
    /// Simulated tracking of the noisy frames fed directly.
    pub raw_tracking: Option<Tracking>,
    /// Simulated tracking of the clean frames (before the noise) fed directly.
    pub clean_tracking: Option<Tracking>,
    /// Why the case could not run (no free placement, an error).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Frames with the noise of a model's output: each position plus N(0, σ_p²) per axis, each
/// attitude turned by a vector with N(0, σ_a²) per axis (positions drawn first).
pub fn noisy_frames(
    pos: &[Vector3<f64>],
    rot: &[Matrix3<f64>],
    ex: &ExperimentSettings,
    rng: &mut impl Rng,
) -> LabeledFrames {
    let np = Normal::new(0.0, ex.sigma_pos).expect("finite σ");
    let na = Normal::new(0.0, ex.sigma_att_deg.to_radians()).expect("finite σ");
    let pos_n: Vec<Vector3<f64>> = pos.iter().map(|p| p + Vector3::from_fn(|_, _| np.sample(rng))).collect();
    let rot_n = rot.iter().map(|r| r * Rotation3::new(Vector3::from_fn(|_, _| na.sample(rng))).into_inner()).collect();
    LabeledFrames {
        dt: ex.dt,
        pos: pos_n,
        rot: rot_n,
        primitive: vec![0; pos.len()],
        start: None,
        end: None,
        hover: false,
        holds: Vec::new(),
    }
}

/// Puts a source in the venue: a turn about z and an offset of its first frame anywhere in
/// the flyable box, accepted when the frames and the swept sphere between them keep
/// `clearance` from everything (up to `tries` tries).
pub fn place(
    world: &World,
    src: &Source,
    clearance: f64,
    tries: usize,
    rng: &mut impl Rng,
) -> Option<(Vec<Vector3<f64>>, Vec<Matrix3<f64>>)> {
    let b = &world.scene.bounds;
    for _ in 0..tries {
        let yaw = rng.random_range(0.0..std::f64::consts::TAU);
        let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let rel: Vec<Vector3<f64>> = src.pos.iter().map(|p| turn * (p - src.pos[0])).collect();
        let lo = rel.iter().fold(Vector3::repeat(f64::INFINITY), |m, p| m.inf(p));
        let hi = rel.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |m, p| m.sup(p));
        // Offsets of the first frame that keep every frame inside the shrunk bounds.
        let (from, to) =
            (Vector3::from(b.min).add_scalar(clearance) - lo, Vector3::from(b.max).add_scalar(-clearance) - hi);
        if (0..3).any(|k| from[k] > to[k]) {
            continue;
        }
        let at = Vector3::from_fn(|k, _| rng.random_range(from[k]..=to[k]));
        let pos: Vec<Vector3<f64>> = rel.iter().map(|p| at + p).collect();
        // Cheap rejection first, then the precise check with the swept sphere.
        if !pos.iter().all(|p| world.signed_distance(p) >= clearance) {
            continue;
        }
        let timed: Vec<(f64, Vector3<f64>)> = pos.iter().enumerate().map(|(k, p)| (k as f64, *p)).collect();
        if world.check_frames(&timed, clearance).collision.is_none() {
            let rot = src.rot.iter().map(|r| turn.matrix() * r).collect();
            return Some((pos, rot));
        }
    }
    None
}

/// A source placed in a venue, ready to run.
#[derive(Debug, Clone)]
pub struct Placed {
    /// Venue index.
    pub venue: usize,
    /// Source index.
    pub source: usize,
    /// Frames in the venue (clean).
    pub pos: Vec<Vector3<f64>>,
    /// Attitudes in the venue (clean).
    pub rot: Vec<Matrix3<f64>>,
}

/// For each venue and maneuver, the first `per` sources of that maneuver (in a seeded
/// shuffled order) that fit somewhere free; also how many sources were tried and did not fit.
pub fn place_all(
    venues: &[&World],
    sources: &[Source],
    per: usize,
    seed: u64,
) -> (Vec<Placed>, Vec<(usize, String, usize)>) {
    let mut maneuvers: Vec<String> = Vec::new();
    for s in sources {
        if !maneuvers.contains(&s.maneuver) {
            maneuvers.push(s.maneuver.clone());
        }
    }
    let mut placed = Vec::new();
    let mut skipped = Vec::new();
    for (v, world) in venues.iter().enumerate() {
        let clearance = world.scene.drone_radius + world.scene.safety_margin;
        for m in &maneuvers {
            let mut rng = ChaCha8Rng::seed_from_u64(
                seed ^ (v as u64 * 7919 + maneuvers.iter().position(|x| x == m).unwrap_or(0) as u64 * 104_729),
            );
            let mut idx: Vec<usize> = (0..sources.len()).filter(|&i| &sources[i].maneuver == m).collect();
            for i in (1..idx.len()).rev() {
                idx.swap(i, rng.random_range(0..=i));
            }
            let (mut got, mut miss) = (0, 0);
            for &i in &idx {
                if got == per {
                    break;
                }
                match place(world, &sources[i], clearance, 3000, &mut rng) {
                    Some((pos, rot)) => {
                        placed.push(Placed { venue: v, source: i, pos, rot });
                        got += 1;
                    }
                    None => miss += 1,
                }
            }
            skipped.push((v, m.clone(), miss));
        }
    }
    (placed, skipped)
}

/// The larger of `|ω_xy|/limit` and `|ω_z|/limit` for maxima `[|ω_xy|, |ω_z|]`.
fn worst_rate_ratio(quad: &Quadrotor, max_omega: [f64; 2]) -> f64 {
    (max_omega[0] / quad.omega_xy_max).max(max_omega[1] / quad.omega_z_max)
}

fn tracking(r: &crate::sim::SimResult) -> Tracking {
    Tracking { pos: r.max_pos_error, tilt_deg: r.max_tilt_error_deg, att_deg: r.max_att_error_deg }
}

/// Runs one source in one venue.
pub fn run_case(
    corridors: &CorridorBuilder,
    venue: &str,
    quad: &Quadrotor,
    src: &Source,
    placed: &Placed,
    settings: &PostSettings,
    ex: &ExperimentSettings,
    seed: u64,
) -> CaseResult {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = CaseResult {
        maneuver: src.maneuver.clone(),
        venue: venue.to_string(),
        frames: src.pos.len(),
        post: Outcome { passed: false, failed: Vec::new(), details: Vec::new(), worst_rate_ratio: 0.0, seconds: 0.0 },
        attempts: 0,
        max_key_error_deg: 0.0,
        min_clearance: 0.0,
        rotor_thrust: [0.0, 0.0],
        fidelity: None,
        keyframes: 0,
        polytopes: 0,
        corridor_seconds: 0.0,
        hierarchical: None,
        single_stage: None,
        tracking: None,
        raw_tracking: None,
        clean_tracking: None,
        error: None,
    };
    let (pos, rot) = (placed.pos.clone(), placed.rot.clone());
    let frames = noisy_frames(&pos, &rot, ex, &mut rng);
    let pp = PostProcessor::new(corridors, *quad, *settings);
    let t = Instant::now();
    match pp.run(&frames) {
        Ok(res) => {
            let r = &res.report;
            out.post = Outcome {
                passed: r.passed,
                failed: r.failures.iter().map(|f| f.constraint.clone()).collect(),
                details: r
                    .failures
                    .iter()
                    .map(|f| {
                        format!(
                            "{} {:.3} vs {:.3} at t = {:.2} of {:.2} s",
                            f.constraint, f.value, f.limit, f.t, r.whole.t[1]
                        )
                    })
                    .collect(),
                worst_rate_ratio: worst_rate_ratio(quad, [r.optimizer.max_omega_xy, r.optimizer.max_omega_z]),
                seconds: t.elapsed().as_secs_f64(),
            };
            out.attempts = r.attempts.len();
            out.max_key_error_deg = r.whole.max_key_error_deg;
            out.min_clearance = r.whole.min_clearance;
            out.rotor_thrust = r.whole.rotor_thrust;
            out.keyframes = r.attempts.last().map_or(0, |a| a.keyframes);
            out.polytopes = res.corridor.polytopes.len();
            out.fidelity = Some(fidelity(&res.trajectory, &res.waypoint_frames, &pos, &rot, quad.gravity));
            out.corridor_seconds = r.corridor_seconds;
            out.tracking = fly_trajectory(&res.vehicle, &res.trajectory, &ex.sim).map(|s| tracking(&s));
            if ex.compare {
                // The run above began with exactly the first attempt of its own mode: take that
                // one from its report and solve only the other mode.
                let first = &r.attempts[0];
                let own = Outcome {
                    passed: first.passed,
                    failed: first.failed.clone(),
                    details: Vec::new(),
                    worst_rate_ratio: worst_rate_ratio(quad, first.max_omega),
                    seconds: r.corridor_seconds + first.seconds,
                };
                let mut s = *settings;
                s.fallbacks = false;
                s.optim.hierarchical = !settings.optim.hierarchical;
                let t = Instant::now();
                let other = PostProcessor::new(corridors, *quad, s).run(&frames).ok().map(|r| Outcome {
                    passed: r.report.passed,
                    failed: r.report.failures.iter().map(|f| f.constraint.clone()).collect(),
                    details: Vec::new(),
                    worst_rate_ratio: worst_rate_ratio(
                        quad,
                        [r.report.optimizer.max_omega_xy, r.report.optimizer.max_omega_z],
                    ),
                    seconds: t.elapsed().as_secs_f64(),
                });
                if settings.optim.hierarchical {
                    (out.hierarchical, out.single_stage) = (Some(own), other);
                } else {
                    (out.hierarchical, out.single_stage) = (other, Some(own));
                }
                out.raw_tracking = fly_frames(quad, &ex.sim, ex.dt, &frames.pos, &frames.rot).map(|s| tracking(&s));
                out.clean_tracking = fly_frames(quad, &ex.sim, ex.dt, &pos, &rot).map(|s| tracking(&s));
            }
        }
        Err(e) => out.error = Some(e.to_string()),
    }
    out
}

/// Runs every placed case (in parallel).
pub fn run(
    venues: &[(String, CorridorBuilder)],
    quad: &Quadrotor,
    sources: &[Source],
    placed: &[Placed],
    settings: &PostSettings,
    ex: &ExperimentSettings,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<CaseResult> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    placed
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let seed = ex.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
            let r = run_case(&venues[p.venue].1, &venues[p.venue].0, quad, &sources[p.source], p, settings, ex, seed);
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1, placed.len());
            r
        })
        .collect()
}

fn pct(k: usize, n: usize) -> String {
    if n == 0 { "–".into() } else { format!("{:.1} %", 100.0 * k as f64 / n as f64) }
}

/// The experiment as a Markdown report.
pub fn render(
    cases: &[CaseResult],
    skipped: &[(String, String, usize)],
    settings: &PostSettings,
    ex: &ExperimentSettings,
    quad: &Quadrotor,
    seconds: f64,
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let ran: Vec<&CaseResult> = cases.iter().filter(|c| c.error.is_none()).collect();
    let passed = ran.iter().filter(|c| c.post.passed).count();
    let _ = writeln!(s, "# Post-processing of noisy expert primitives\n");
    let _ = writeln!(
        s,
        "Generated by `aerodm eval postprocess` (seed {}): validation primitives of the expert dataset, 0.1 s frames, Gaussian noise σ = {} m per axis on positions and {}° per axis on attitudes, each placed in a venue where every frame clears the drone radius plus the safety margin. Post-processing: α = {}°, key radius {} m, key-attitude check {}°, limits +{:.0} %, planned with thrust ≥ {} m/s² (the vehicle's own floor checked). {} cases in {:.0} s of wall time on this 2-core machine.\n",
        ex.seed,
        ex.sigma_pos,
        ex.sigma_att_deg,
        settings.alpha_deg,
        settings.key_radius,
        settings.optim.attitude_tolerance_deg,
        settings.optim.limit_tolerance * 100.0,
        settings.thrust_floor,
        cases.len(),
        seconds
    );
    let _ = writeln!(
        s,
        "Checked on every case, at every check sample of the flight and against the vehicle's own limits: speed ≤ {} m/s, collective thrust {}–{} m/s², |ω_xy| ≤ {} and |ω_z| ≤ {} rad/s (each +{:.0} %), every single-rotor thrust within [0, {}] N (no tolerance: Euler's equation with the flown attitude's rates and angular acceleration, the X frame's allocation, arm {} m), the clearance to the exact geometry ≥ the drone radius, the corridor, the key attitudes and the attitude's continuity.\n",
        quad.v_max,
        quad.thrust_min,
        quad.thrust_max,
        quad.omega_xy_max,
        quad.omega_z_max,
        settings.optim.limit_tolerance * 100.0,
        quad.rotor_thrust_max,
        quad.arm_length,
    );
    let errors: Vec<&CaseResult> = cases.iter().filter(|c| c.error.is_some()).collect();
    let _ = writeln!(
        s,
        "**{passed} of {} post-processed cases pass every check ({})**; {} could not run.\n",
        ran.len(),
        pct(passed, ran.len()),
        errors.len()
    );
    let skip: Vec<String> = skipped.iter().filter(|x| x.2 > 0).map(|(v, m, k)| format!("{m} in {v}: {k}")).collect();
    if !skip.is_empty() {
        let _ = writeln!(
            s,
            "Sources tried and skipped because they fit nowhere free in the venue (3,000 random placements each): {}.\n",
            skip.join(", ")
        );
    }
    let mut venues: Vec<String> = cases.iter().map(|c| c.venue.clone()).collect();
    venues.dedup();
    venues.sort();
    venues.dedup();
    let mut maneuvers: Vec<String> = Vec::new();
    for c in cases {
        if !maneuvers.contains(&c.maneuver) {
            maneuvers.push(c.maneuver.clone());
        }
    }
    let _ = writeln!(s, "## Success rate per maneuver and venue (with fallbacks)\n");
    let _ = writeln!(s, "| maneuver | {} | all |", venues.join(" | "));
    let _ = writeln!(s, "| --- |{} ---: |", " ---: |".repeat(venues.len()));
    for m in maneuvers.iter().map(Some).chain([None]) {
        let mut row = format!("| {} |", m.map_or("**all**", |m| m.as_str()));
        for v in venues.iter().map(Some).chain([None]) {
            let sel: Vec<&&CaseResult> =
                ran.iter().filter(|c| m.is_none_or(|m| &c.maneuver == m) && v.is_none_or(|v| &c.venue == v)).collect();
            let _ = write!(row, " {} ({}) |", pct(sel.iter().filter(|c| c.post.passed).count(), sel.len()), sel.len());
        }
        let _ = writeln!(s, "{row}");
    }
    let t_all: Vec<f64> = ran.iter().map(|c| c.post.seconds).collect();
    let t_cor: Vec<f64> = ran.iter().map(|c| c.corridor_seconds).collect();
    let first_try = ran.iter().filter(|c| c.post.passed && c.attempts == 1).count();
    let _ = writeln!(
        s,
        "\nTime per primitive (corridor + optimization + checks, all attempts): median {:.2} s, 90th percentile {:.2} s, max {:.2} s; corridor alone median {:.3} s. Passed at the first attempt: {}; after a fallback: {}.\n",
        stats(t_all.clone()).median,
        stats(t_all).p90,
        ran.iter().map(|c| c.post.seconds).fold(0.0, f64::max),
        stats(t_cor).median,
        first_try,
        passed - first_try
    );
    let keys: Vec<f64> = ran.iter().filter(|c| c.post.passed).map(|c| c.max_key_error_deg).collect();
    let clear: Vec<f64> = ran.iter().filter(|c| c.post.passed).map(|c| c.min_clearance).collect();
    let _ = writeln!(
        s,
        "Passed cases: largest key-attitude error median {:.1}°, max {:.1}°; smallest clearance to the exact geometry median {:.3} m, min {:.3} m.\n",
        stats(keys.clone()).median,
        keys.iter().copied().fold(0.0, f64::max),
        stats(clear.clone()).median,
        clear.iter().copied().fold(f64::INFINITY, f64::min),
    );
    // The rotors, over every case that ran (passed or not).
    let rotor_max = quad.rotor_thrust_max;
    let in_range = ran.iter().filter(|c| c.rotor_thrust[0] >= 0.0 && c.rotor_thrust[1] <= rotor_max).count();
    let rotor_failed =
        ran.iter().filter(|c| c.post.failed.iter().any(|f| f == crate::optim::report::ROTOR_THRUST)).count();
    let _ = writeln!(
        s,
        "Rotors: every single-rotor thrust within [0, {rotor_max}] N at every check sample in {in_range} of {} cases ({}); over all cases the rotors ran {:.2}–{:.2} N; {rotor_failed} case{} failed on the rotors.\n",
        ran.len(),
        pct(in_range, ran.len()),
        ran.iter().map(|c| c.rotor_thrust[0]).fold(f64::INFINITY, f64::min),
        ran.iter().map(|c| c.rotor_thrust[1]).fold(f64::NEG_INFINITY, f64::max),
        if rotor_failed == 1 { "" } else { "s" },
    );
    let fp: Vec<f64> = ran.iter().filter(|c| c.post.passed).filter_map(|c| c.fidelity.map(|f| f.max_pos)).collect();
    let fa: Vec<f64> = ran.iter().filter(|c| c.post.passed).filter_map(|c| c.fidelity.map(|f| f.max_att_deg)).collect();
    let fam: Vec<f64> =
        ran.iter().filter(|c| c.post.passed).filter_map(|c| c.fidelity.map(|f| f.median_att_deg)).collect();
    let _ = writeln!(
        s,
        "Fidelity to the clean frames (the trajectory at each frame's time): largest position deviation per case median {:.3} m, max {:.3} m; largest thrust-axis deviation per case median {:.1}°, max {:.1}°; per-case median thrust-axis deviation median {:.1}°.\n",
        stats(fp.clone()).median,
        fp.iter().copied().fold(0.0, f64::max),
        stats(fa.clone()).median,
        fa.iter().copied().fold(0.0, f64::max),
        stats(fam).median
    );
    let mut failed: std::collections::BTreeMap<String, usize> = Default::default();
    for c in ran.iter().filter(|c| !c.post.passed) {
        let mut f = c.post.failed.clone();
        f.sort();
        f.dedup();
        for x in f {
            *failed.entry(x).or_default() += 1;
        }
    }
    if !failed.is_empty() {
        let _ = writeln!(
            s,
            "Failed checks (cases): {}.\n",
            failed.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
        );
    }
    for c in &errors {
        let _ = writeln!(s, "- not run: {} in {}: {}", c.maneuver, c.venue, c.error.as_deref().unwrap_or(""));
    }
    if ran.iter().any(|c| c.hierarchical.is_some()) {
        let _ = writeln!(s, "## Hierarchical vs single stage (first attempt only, no fallbacks, same inputs)\n");
        let _ = writeln!(s, "| solve | passed | worst body rate / limit: median | 90th pct | max | median time |");
        let _ = writeln!(s, "| --- | ---: | ---: | ---: | ---: | ---: |");
        for (name, get) in [("hierarchical", 0), ("single stage", 1)] {
            let o: Vec<&Outcome> = ran
                .iter()
                .filter_map(|c| if get == 0 { c.hierarchical.as_ref() } else { c.single_stage.as_ref() })
                .collect();
            let r: Vec<f64> = o.iter().map(|o| o.worst_rate_ratio).collect();
            let t: Vec<f64> = o.iter().map(|o| o.seconds).collect();
            let _ = writeln!(
                s,
                "| {name} | {} ({}/{}) | {:.3} | {:.3} | {:.3} | {:.2} s |",
                pct(o.iter().filter(|o| o.passed).count(), o.len()),
                o.iter().filter(|o| o.passed).count(),
                o.len(),
                stats(r.clone()).median,
                stats(r.clone()).p90,
                r.iter().copied().fold(0.0, f64::max),
                stats(t).median
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s, "## Simulated tracking (SE(3) controller, rate loop, motor lag)\n");
    let _ = writeln!(
        s,
        "| reference | flights | attitude < 10° and position < 0.10 m | attitude error median / p90 / max | tilt error median / max | position error median / p90 / max |"
    );
    let _ = writeln!(s, "| --- | ---: | ---: | ---: | ---: | ---: |");
    let flown_directly = if ex.compare { 3 } else { 1 };
    for (name, which) in [
        ("post-processed trajectory (passed cases)", 0),
        ("noisy frames flown directly (same cases)", 1),
        ("clean frames flown directly (same cases)", 2),
    ]
    .into_iter()
    .take(flown_directly)
    {
        let tr: Vec<Option<&Tracking>> = ran
            .iter()
            .filter(|c| c.post.passed)
            .map(|c| [c.tracking.as_ref(), c.raw_tracking.as_ref(), c.clean_tracking.as_ref()][which])
            .collect();
        let flown: Vec<&Tracking> = tr.iter().flatten().copied().collect();
        let ok = flown.iter().filter(|t| t.att_deg < 10.0 && t.pos < 0.10).count();
        let tilt: Vec<f64> = flown.iter().map(|t| t.tilt_deg).collect();
        let att: Vec<f64> = flown.iter().map(|t| t.att_deg).collect();
        let pos: Vec<f64> = flown.iter().map(|t| t.pos).collect();
        let _ = writeln!(
            s,
            "| {name} | {} | {} (diverged {}) | {:.1}° / {:.1}° / {:.1}° | {:.1}° / {:.1}° | {:.3} / {:.3} / {:.3} m |",
            tr.len(),
            pct(ok, tr.len()),
            tr.len() - flown.len(),
            stats(att.clone()).median,
            stats(att.clone()).p90,
            att.iter().copied().fold(0.0, f64::max),
            stats(tilt.clone()).median,
            tilt.iter().copied().fold(0.0, f64::max),
            stats(pos.clone()).median,
            stats(pos.clone()).p90,
            pos.iter().copied().fold(0.0, f64::max)
        );
    }
    s
}

/// The maneuvers' optimized example problems (`assets/problems/NAME.json`), solved and
/// sampled at 0.1 s: sources when no dataset is at hand. Problems that do not parse, solve or
/// pass are skipped with their error.
pub fn example_sources(dir: &std::path::Path, names: &[&str]) -> (Vec<Source>, Vec<String>) {
    let (mut out, mut errors) = (Vec::new(), Vec::new());
    for name in names {
        let path = dir.join(format!("{name}.json"));
        let problem: crate::optim::Problem = match crate::io::read_json(&path) {
            Ok(p) => p,
            Err(e) => {
                errors.push(e.to_string());
                continue;
            }
        };
        match crate::optim::solve(&problem) {
            Ok(sol) if sol.report.passed => {
                match crate::base::Frames::from_trajectory(&sol.trajectory, &problem.vehicle) {
                    Some(s) => out.push(Source { maneuver: name.to_string(), pos: s.pos, rot: s.rot }),
                    None => errors.push(format!("{}: singular attitude when sampled", path.display())),
                }
            }
            Ok(_) => errors.push(format!("{}: the optimized example fails its post-check", path.display())),
            Err(e) => errors.push(format!("{}: {e}", path.display())),
        }
    }
    (out, errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fidelity_of_a_trajectory_to_its_own_samples_is_zero_and_sees_a_shift() {
        let (sources, errors) =
            example_sources(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/problems"), &["power_loop"]);
        assert!(errors.is_empty(), "{errors:?}");
        let s = &sources[0];
        let problem: crate::optim::Problem = crate::io::read_json(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/problems/power_loop.json"),
        )
        .unwrap();
        let traj = crate::optim::solve(&problem).unwrap().trajectory;
        // The example sampled at 0.1 s (what `example_sources` gives) against the trajectory at
        // those times: zero; shifted frames: the shift.
        let n = s.pos.len();
        let dur = (n - 1) as f64 * 0.1;
        let f = fidelity_at(
            &traj,
            &(0..n).map(|k| k as f64 * 0.1).collect::<Vec<_>>(),
            &s.pos,
            &s.rot,
            problem.vehicle.gravity,
        );
        assert!(f.max_pos < 1e-9 && f.max_att_deg < 1e-4, "{f:?}"); // acos near 1 resolves ~1e-6°
        let shifted: Vec<Vector3<f64>> = s.pos.iter().map(|p| p + Vector3::new(0.0, 0.3, 0.0)).collect();
        let f = fidelity_at(
            &traj,
            &(0..n).map(|k| k as f64 * 0.1).collect::<Vec<_>>(),
            &shifted,
            &s.rot,
            problem.vehicle.gravity,
        );
        assert!((f.max_pos - 0.3).abs() < 1e-9 && (f.median_pos - 0.3).abs() < 1e-9);
        assert!(dur <= traj.duration() + 1e-9);
    }
}
