//! Benchmarks behind `aerodm bench …`: MINCO cost per piece, full optimization of the example
//! problems, and the single-stage vs hierarchical comparison on random keyframe problems.
//! Each prints JSON so results can be recorded in BENCHMARKS.md as they are.

use std::time::Instant;

use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::minco::Minco;
use crate::optim::{Problem, solve};

pub mod corridor;
pub mod edit;
pub mod model;
pub mod sampling;
pub mod show;

/// The example problems shipped in `assets/problems/`, embedded so the binary runs anywhere.
pub const EXAMPLE_PROBLEMS: [(&str, &str); 3] = [
    ("power_loop", include_str!("../../assets/problems/power_loop.json")),
    ("barrel_roll", include_str!("../../assets/problems/barrel_roll.json")),
    ("split_s", include_str!("../../assets/problems/split_s.json")),
];

/// Parses one embedded example problem.
pub fn example_problem(name: &str) -> Option<Problem> {
    EXAMPLE_PROBLEMS.iter().find(|(n, _)| *n == name).and_then(|(_, text)| serde_json::from_str(text).ok())
}

/// MINCO timing at one size.
#[derive(Debug, Clone, Serialize)]
pub struct MincoTiming {
    /// Order s.
    pub s: usize,
    /// Pieces.
    pub pieces: usize,
    /// µs per piece of `set_parameters` (build, factorize, solve).
    pub solve_us_per_piece: f64,
    /// µs per piece of solve + energy + energy gradient + adjoint propagation.
    pub solve_grad_us_per_piece: f64,
}

/// Seconds per call: calibrates a repetition count that runs `min_seconds / 5`, then takes the
/// fastest of five such rounds (the minimum is the estimator least disturbed by other load on
/// a shared machine).
fn time_per_call(mut f: impl FnMut(), min_seconds: f64) -> f64 {
    f();
    let round = min_seconds / 5.0;
    let mut reps = 1usize;
    let mut best = loop {
        let start = Instant::now();
        for _ in 0..reps {
            f();
        }
        let el = start.elapsed().as_secs_f64();
        if el >= round {
            break el / reps as f64;
        }
        reps *= 2;
    };
    for _ in 0..4 {
        let start = Instant::now();
        for _ in 0..reps {
            f();
        }
        best = best.min(start.elapsed().as_secs_f64() / reps as f64);
    }
    best
}

/// Times MINCO solve and solve + gradient for s = 3, 4 at the given sizes.
pub fn minco_timings(sizes: &[usize], min_seconds: f64) -> Vec<MincoTiming> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::new();
    for s in [3usize, 4] {
        for &n in sizes {
            let Ok(mut m) = Minco::new(s, n) else { continue };
            let bc: Vec<Vector3<f64>> =
                (0..s).map(|_| Vector3::new(rng.random(), rng.random(), rng.random())).collect();
            let _ = m.set_conditions(&bc, &bc);
            let q: Vec<Vector3<f64>> = (0..n - 1).map(|i| Vector3::new(i as f64, rng.random(), rng.random())).collect();
            let t: Vec<f64> = (0..n).map(|_| rng.random_range(0.5..1.5)).collect();
            let solve = time_per_call(
                || {
                    let _ = m.set_parameters(&q, &t);
                },
                min_seconds,
            );
            let mut gc = vec![Vector3::zeros(); 2 * s * n];
            let mut gt = vec![0.0; n];
            let mut sink = 0.0;
            let grad = time_per_call(
                || {
                    let _ = m.set_parameters(&q, &t);
                    gc.iter_mut().for_each(|v| *v = Vector3::zeros());
                    gt.iter_mut().for_each(|v| *v = 0.0);
                    sink += m.energy();
                    m.add_energy_grad(1.0, &mut gc, &mut gt);
                    let (gq, gtt) = m.propagate_grad(&mut gc, &gt);
                    sink += gq.first().map_or(0.0, |v| v.x) + gtt[0];
                },
                min_seconds,
            );
            std::hint::black_box(sink);
            out.push(MincoTiming {
                s,
                pieces: n,
                solve_us_per_piece: solve * 1e6 / n as f64,
                solve_grad_us_per_piece: grad * 1e6 / n as f64,
            });
        }
    }
    out
}

/// Optimization timing of one example problem.
#[derive(Debug, Clone, Serialize)]
pub struct OptimizeTiming {
    /// Example name.
    pub problem: String,
    /// Pieces.
    pub pieces: usize,
    /// Median wall time of the whole solve (s).
    pub median_seconds: f64,
    /// Fastest and slowest run (s).
    pub min_seconds: f64,
    /// Slowest run (s).
    pub max_seconds: f64,
    /// L-BFGS iterations per stage (of the median run).
    pub iterations: Vec<usize>,
    /// Cost evaluations in all stages.
    pub evaluations: usize,
    /// µs per cost evaluation.
    pub us_per_evaluation: f64,
    /// Whether it passed the post-check.
    pub passed: bool,
}

/// Solves each example `runs` times.
pub fn optimize_timings(runs: usize) -> Vec<OptimizeTiming> {
    let mut out = Vec::new();
    for (name, _) in EXAMPLE_PROBLEMS {
        let Some(problem) = example_problem(name) else { continue };
        let mut results = Vec::new();
        for _ in 0..runs.max(1) {
            let Ok(sol) = solve(&problem) else { break };
            results.push(sol.report);
        }
        if results.is_empty() {
            continue;
        }
        results.sort_by(|a, b| a.total_seconds.total_cmp(&b.total_seconds));
        let med = &results[results.len() / 2];
        let evaluations: usize = med.stages.iter().map(|s| s.evaluations).sum();
        let stage_seconds: f64 = med.stages.iter().map(|s| s.seconds).sum();
        out.push(OptimizeTiming {
            problem: name.to_string(),
            pieces: med.pieces,
            median_seconds: med.total_seconds,
            min_seconds: results[0].total_seconds,
            max_seconds: results[results.len() - 1].total_seconds,
            iterations: med.stages.iter().map(|s| s.iterations).collect(),
            evaluations,
            us_per_evaluation: stage_seconds * 1e6 / evaluations.max(1) as f64,
            passed: med.passed,
        });
    }
    out
}

/// A random keyframe problem: one of the example maneuvers, scaled, rotated about z, with its
/// waypoints and key attitudes jittered.
pub fn random_keyframe_problem(rng: &mut ChaCha8Rng) -> Option<Problem> {
    let (name, _) = EXAMPLE_PROBLEMS[rng.random_range(0..EXAMPLE_PROBLEMS.len())];
    let mut p = example_problem(name)?;
    let scale = rng.random_range(0.8..1.4);
    let yaw = rng.random_range(0.0..std::f64::consts::TAU);
    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    let origin = Vector3::from(p.waypoints[0].pos);
    let last = p.waypoints.len() - 1;
    for (i, w) in p.waypoints.iter_mut().enumerate() {
        let mut d = (Vector3::from(w.pos) - origin) * scale;
        if i != 0 && i != last {
            d += Vector3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3));
        }
        let mut pos = origin + rot * d;
        pos.z = pos.z.max(1.0);
        w.pos = pos.into();
        if let Some(z) = w.body_z {
            let jitter = Vector3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.15..0.15),
            );
            w.body_z = Some((rot * (Vector3::from(z).normalize() + jitter)).into());
        }
    }
    if p.bounds.is_some() {
        // The venue box around the rotated maneuver: 2 m of room around it horizontally, the
        // example's floor, and 1.5 m above its highest waypoint.
        let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
        for w in &p.waypoints {
            lo = lo.inf(&Vector3::from(w.pos));
            hi = hi.sup(&Vector3::from(w.pos));
        }
        p.bounds =
            Some(crate::base::Aabb { min: [lo.x - 2.0, lo.y - 2.0, 0.5], max: [hi.x + 2.0, hi.y + 2.0, hi.z + 1.5] });
    }
    p.description = Some(format!("random {name}: scale {scale:.2}, heading {:.0}°", yaw.to_degrees()));
    Some(p)
}

/// Outcome of one mode on the random problems.
#[derive(Debug, Clone, Serialize)]
pub struct HierarchyRow {
    /// `single-stage` or `hierarchical`.
    pub mode: String,
    /// Problems.
    pub problems: usize,
    /// Problems whose result passed the post-check.
    pub passed: usize,
    /// passed / problems.
    pub success_rate: f64,
    /// Worst |ω_z| over all problems (rad/s).
    pub worst_omega_z: f64,
    /// Worst |ω_z| over the problems that passed (rad/s).
    pub worst_omega_z_passed: f64,
    /// 95th percentile of the per-problem maximum |ω_z| (rad/s).
    pub p95_omega_z: f64,
    /// Median |ω_z| maximum per problem (rad/s).
    pub median_omega_z: f64,
    /// Total wall time (s).
    pub seconds: f64,
}

/// Runs `count` seeded random keyframe problems single-stage and hierarchically; `relax`
/// overrides stage 1's yaw-rate factor (infinite: no limit in stage 1, as the paper words it).
pub fn hierarchy_comparison(
    count: usize,
    seed: u64,
    relax: Option<f64>,
    omega_z_max: Option<f64>,
) -> (Vec<HierarchyRow>, Vec<HierarchyCase>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let problems: Vec<Problem> = (0..count).filter_map(|_| random_keyframe_problem(&mut rng)).collect();
    let mut rows = Vec::new();
    let mut cases: Vec<HierarchyCase> = problems
        .iter()
        .enumerate()
        .map(|(index, p)| HierarchyCase { index, problem: p.clone(), single_stage: None, hierarchical: None })
        .collect();
    for hierarchical in [false, true] {
        let start = Instant::now();
        let mut passed = 0;
        let mut wz = Vec::new();
        let mut wz_passed = 0.0_f64;
        for (case, p) in cases.iter_mut().zip(&problems) {
            let mut p = p.clone();
            p.settings.hierarchical = hierarchical;
            if let Some(r) = relax {
                p.settings.relaxed_omega_z_factor = r;
            }
            if let Some(w) = omega_z_max {
                p.vehicle.omega_z_max = w;
            }
            if let Ok(sol) = solve(&p) {
                passed += usize::from(sol.report.passed);
                wz.push(sol.report.max_omega_z);
                if sol.report.passed {
                    wz_passed = wz_passed.max(sol.report.max_omega_z);
                }
                let outcome = Some((sol.report.passed, sol.report.max_omega_z));
                if hierarchical { case.hierarchical = outcome } else { case.single_stage = outcome }
            } else {
                wz.push(f64::INFINITY);
            }
        }
        let mut sorted = wz.clone();
        sorted.sort_by(f64::total_cmp);
        rows.push(HierarchyRow {
            mode: if hierarchical { "hierarchical" } else { "single-stage" }.to_string(),
            problems: problems.len(),
            passed,
            success_rate: passed as f64 / problems.len().max(1) as f64,
            worst_omega_z: sorted.last().copied().unwrap_or(0.0),
            worst_omega_z_passed: wz_passed,
            p95_omega_z: sorted
                .get((sorted.len() * 95 / 100).min(sorted.len().saturating_sub(1)))
                .copied()
                .unwrap_or(0.0),
            median_omega_z: sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
            seconds: start.elapsed().as_secs_f64(),
        });
    }
    (rows, cases)
}

/// One random problem of [`hierarchy_comparison`] and how each mode fared on it.
#[derive(Debug, Clone, Serialize)]
pub struct HierarchyCase {
    /// Index in the seeded sequence.
    pub index: usize,
    /// The problem (loadable by `aerodm optimize`).
    pub problem: Problem,
    /// Single-stage `(passed, max |ω_z|)`.
    pub single_stage: Option<(bool, f64)>,
    /// Hierarchical `(passed, max |ω_z|)`.
    pub hierarchical: Option<(bool, f64)>,
}

/// Speed of one venue's field.
#[derive(Debug, Clone, Serialize)]
pub struct WorldTiming {
    /// Venue.
    pub venue: String,
    /// Obstacles.
    pub obstacles: usize,
    /// Grid nodes.
    pub nodes: usize,
    /// SDF build (s) on all cores.
    pub build_seconds: f64,
    /// SDF build (s) on one core.
    pub build_seconds_one_core: f64,
    /// Interpolated value + gradient queries per second, one core.
    pub query_per_s_one_core: f64,
    /// The same on all cores.
    pub query_per_s_all_cores: f64,
    /// Exact signed-distance queries (parry) per second, one core.
    pub exact_per_s_one_core: f64,
}

/// Times the SDF build and batch queries for each generated venue at `resolution`.
pub fn world_timings(resolution: f64, queries: usize) -> Vec<WorldTiming> {
    use crate::world::{SdfGrid, World, venues};
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().ok();
    let mut out = Vec::new();
    for venue in venues::VENUES {
        let Some(scene) = venues::generate(venue, 1) else { continue };
        let Ok(world) = World::new(scene, std::path::Path::new("."), venue) else { continue };
        let start = Instant::now();
        let Ok(grid) = SdfGrid::build(&world, resolution, 0.5) else { continue };
        let build = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let build_one = one.as_ref().map_or(f64::NAN, |pool| {
            pool.install(|| {
                let _ = SdfGrid::build(&world, resolution, 0.5);
            });
            start.elapsed().as_secs_f64()
        });
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (lo, hi) = (world.scene.bounds.lo(), world.scene.bounds.hi());
        let pts: Vec<Vector3<f64>> =
            (0..queries).map(|_| Vector3::from_fn(|k, _| rng.random_range(lo[k]..hi[k]))).collect();
        let mut res = vec![(0.0, Vector3::zeros()); queries];
        let all = time_per_call(|| grid.value_grads_at(&pts, &mut res), 0.5);
        let single = one
            .as_ref()
            .map_or(f64::NAN, |pool| pool.install(|| time_per_call(|| grid.value_grads_at(&pts, &mut res), 0.5)));
        let exact_n = queries.min(20_000);
        let mut sink = 0.0;
        let exact = time_per_call(
            || {
                for p in &pts[..exact_n] {
                    sink += world.signed_distance(p);
                }
            },
            0.5,
        );
        std::hint::black_box(sink);
        out.push(WorldTiming {
            venue: venue.to_string(),
            obstacles: world.bodies.len(),
            nodes: grid.values.len(),
            build_seconds: build,
            build_seconds_one_core: build_one,
            query_per_s_one_core: queries as f64 / single,
            query_per_s_all_cores: queries as f64 / all,
            exact_per_s_one_core: exact_n as f64 / exact,
        });
    }
    out
}
