//! The distance between every pair of drones over the whole show.
//!
//! Each flight is sampled every `dt` from the show's start (its own start delay is part of its
//! trajectory) to the show's end; a drone whose flight has ended holds its last position, as
//! Skybrush's player and a hovering drone do. Between two samples each drone's position is
//! within `A dt² / 8` of the chord between them, `A` bounding its acceleration there (a
//! C² curve's distance from its linear interpolant), so the closest approach of a pair over a
//! step is at least the closest approach of the two chords — moving together, a closed form —
//! less both drones' bounds: the swept spheres between samples. The distances reported are
//! these lower bounds, so a show that passes cannot come closer than it says.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::minco::Trajectory;

/// Step (s) of the separation check.
pub const SEPARATION_DT: f64 = 0.01;

/// A flight sampled for the check.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Step (s).
    pub dt: f64,
    /// Position at `k dt`, `k = 0..`: the show's whole duration.
    pub pos: Vec<Vector3<f64>>,
    /// How far (m) the flight can stray from the chord of each step `[k dt, (k+1) dt]`.
    pub chord: Vec<f64>,
    /// When the flight ends (s); it holds its last position after.
    pub end: f64,
}

/// A bound on a piece's acceleration over local times `[tau, tau + len]`: its Taylor series at
/// `tau` (finite: a polynomial), each term by its magnitude.
fn acceleration_bound(p: &crate::minco::Piece, tau: f64, len: f64) -> f64 {
    let mut bound = 0.0;
    let mut scale = 1.0;
    for m in 2..p.coeffs.len() {
        bound += p.eval(tau, m).norm() * scale;
        scale *= len / (m - 1) as f64;
    }
    bound
}

impl Track {
    /// `traj` sampled every `dt` for `duration` s (at least its own), with each step's bound
    /// on the distance from its chord, `A dt² / 8` for `A` a bound on the acceleration over the
    /// step ([`acceleration_bound`] of every piece it touches) — valid where the flight's
    /// velocity is continuous, as every planned flight's is.
    pub fn new(traj: &Trajectory, dt: f64, duration: f64) -> Track {
        let end = traj.duration();
        let n = (duration.max(end) / dt).ceil() as usize + 1;
        let starts = traj.piece_starts();
        let mut pos = Vec::with_capacity(n);
        let mut chord = Vec::with_capacity(n.saturating_sub(1));
        // Walk the pieces in order (`Trajectory::eval` would search them at every sample).
        let mut piece = 0;
        for k in 0..n {
            let t = (k as f64 * dt).min(end);
            while piece + 1 < traj.pieces.len() && t > starts[piece] + traj.pieces[piece].duration {
                piece += 1;
            }
            let Some(p) = traj.pieces.get(piece) else {
                pos.push(Vector3::zeros());
                continue;
            };
            let tl = (t - starts[piece]).clamp(0.0, p.duration);
            pos.push(p.eval(tl, 0));
            if k + 1 == n {
                break;
            }
            // The step [t, t + dt] within the flight: this piece from `tl`, then the ones after.
            let stop = ((k + 1) as f64 * dt).min(end);
            let mut a = acceleration_bound(p, tl, (stop - t).min(p.duration - tl).max(0.0));
            let mut q = piece + 1;
            while q < traj.pieces.len() && starts[q] < stop {
                a = a.max(acceleration_bound(&traj.pieces[q], 0.0, (stop - starts[q]).min(traj.pieces[q].duration)));
                q += 1;
            }
            chord.push(if stop > t { a * dt * dt / 8.0 } else { 0.0 });
        }
        Track { dt, pos, chord, end }
    }
}

/// The closest approach of two drones.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Closest {
    /// The drones (indices into the show, `a < b`).
    pub a: usize,
    /// The other drone.
    pub b: usize,
    /// Their smallest centre-to-centre distance (m; a lower bound, see the module's note).
    pub distance: f64,
    /// When (s from the show's start).
    pub t: f64,
    /// Where: midway between the two (m).
    pub place: [f64; 3],
}

/// A time two drones are closer than the limit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Violation {
    /// From (s).
    pub from: f64,
    /// To (s).
    pub to: f64,
    /// The closest moment within.
    pub closest: Closest,
}

/// The separation of a show.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Separation {
    /// The least centre-to-centre distance allowed (m): the show's separation plus two radii.
    pub limit: f64,
    /// Step (s).
    pub dt: f64,
    /// The show's duration (s): its longest flight.
    pub duration: f64,
    /// Each pair's closest approach, pairs in order (0,1), (0,2), …, (1,2), ….
    pub pairs: Vec<Closest>,
    /// Every time a pair is closer than the limit, by pair, then time.
    pub violations: Vec<Violation>,
    /// The closest pair's distance over each step `[k dt, (k+1) dt]` (m), for the plot.
    #[serde(skip)]
    pub closest_over_time: Vec<f32>,
}

impl Separation {
    /// The closest approach of any pair (`None` for one drone).
    pub fn closest(&self) -> Option<&Closest> {
        self.pairs.iter().min_by(|x, y| x.distance.total_cmp(&y.distance))
    }

    /// Whether no pair comes closer than the limit.
    pub fn passed(&self) -> bool {
        self.violations.is_empty()
    }
}

/// The closest approach over one step of two points moving on chords: `d0` and `d1` their
/// offsets at its ends; `(distance, fraction of the step)`.
fn chord_closest(d0: &Vector3<f64>, d1: &Vector3<f64>) -> (f64, f64) {
    let e = d1 - d0;
    let ee = e.norm_squared();
    let s = if ee > 0.0 { (-d0.dot(&e) / ee).clamp(0.0, 1.0) } else { 0.0 };
    ((d0 + e * s).norm(), s)
}

/// Checks every pair of `tracks` (sampled with one step over one duration) against `limit`.
pub fn separation(tracks: &[Track], limit: f64) -> Separation {
    let dt = tracks.first().map_or(SEPARATION_DT, |t| t.dt);
    let steps = tracks.iter().map(|t| t.pos.len()).min().unwrap_or(0).saturating_sub(1);
    let pairs: Vec<(usize, usize)> =
        (0..tracks.len()).flat_map(|a| (a + 1..tracks.len()).map(move |b| (a, b))).collect();
    let per_pair: Vec<(Closest, Vec<Violation>, Vec<f32>)> = pairs
        .par_iter()
        .map(|&(a, b)| {
            let (pa, pb) = (&tracks[a].pos, &tracks[b].pos);
            let mut over_time = Vec::with_capacity(steps);
            let at = |k: usize, s: f64, distance: f64| {
                let mid = (pa[k] + pb[k]) * (0.5 * (1.0 - s)) + (pa[k + 1] + pb[k + 1]) * (0.5 * s);
                Closest { a, b, distance, t: (k as f64 + s) * dt, place: mid.into() }
            };
            let mut best = Closest { a, b, distance: f64::INFINITY, t: 0.0, place: [0.0; 3] };
            let mut violations: Vec<Violation> = Vec::new();
            let mut open: Option<Violation> = None;
            for k in 0..steps {
                let (m, s) = chord_closest(&(pa[k] - pb[k]), &(pa[k + 1] - pb[k + 1]));
                let d = (m - tracks[a].chord[k] - tracks[b].chord[k]).max(0.0);
                over_time.push(d as f32);
                if d < best.distance {
                    best = at(k, s, d);
                }
                if d < limit {
                    let here = at(k, s, d);
                    match &mut open {
                        Some(v) => {
                            v.to = (k + 1) as f64 * dt;
                            if d < v.closest.distance {
                                v.closest = here;
                            }
                        }
                        None => open = Some(Violation { from: k as f64 * dt, to: (k + 1) as f64 * dt, closest: here }),
                    }
                } else if let Some(v) = open.take() {
                    violations.push(v);
                }
            }
            violations.extend(open);
            (best, violations, over_time)
        })
        .collect();
    let mut closest_over_time = vec![f32::INFINITY; if tracks.len() > 1 { steps } else { 0 }];
    let mut out = Separation {
        limit,
        dt,
        duration: steps as f64 * dt,
        pairs: Vec::with_capacity(per_pair.len()),
        violations: Vec::new(),
        closest_over_time: Vec::new(),
    };
    for (best, violations, over_time) in per_pair {
        for (c, d) in closest_over_time.iter_mut().zip(over_time) {
            *c = c.min(d);
        }
        out.pairs.push(best);
        out.violations.extend(violations);
    }
    out.closest_over_time = closest_over_time;
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::minco::Piece;
    use rand::{Rng, SeedableRng};

    /// A random smooth flight: pieces of random quintics joined with continuous position,
    /// velocity and acceleration (as planned flights are joined).
    fn random_trajectory(rng: &mut impl Rng, pieces: usize) -> Trajectory {
        let at = Vector3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), 2.0);
        let mut out: Vec<Piece> = Vec::new();
        for _ in 0..pieces {
            let duration = rng.random_range(0.3..1.5);
            let mut coeffs = match out.last() {
                Some(p) => vec![p.eval(p.duration, 0), p.eval(p.duration, 1), p.eval(p.duration, 2) / 2.0],
                None => vec![at, Vector3::zeros(), Vector3::zeros()],
            };
            for c in 3..6 {
                let r = |rng: &mut _| -> f64 { Rng::random_range(rng, -2.0..2.0) / f64::powi(duration, c) };
                coeffs.push(Vector3::new(r(rng), r(rng), r(rng)));
            }
            out.push(Piece { duration, coeffs });
        }
        Trajectory { pieces: out, yaw: Vec::new() }
    }

    /// The brute-force distance of two flights at `t` (each held at its end).
    fn distance_at(a: &Trajectory, b: &Trajectory, t: f64) -> f64 {
        (a.eval(t.min(a.duration()), 0) - b.eval(t.min(b.duration()), 0)).norm()
    }

    #[test]
    fn separation_is_a_tight_lower_bound_of_a_brute_force_check_on_random_flights() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for round in 0..20 {
            let n = rng.random_range(2..6);
            let trajs: Vec<Trajectory> = (0..n)
                .map(|_| {
                    let pieces = rng.random_range(2..6);
                    random_trajectory(&mut rng, pieces)
                })
                .collect();
            let duration = trajs.iter().map(|t| t.duration()).fold(0.0, f64::max);
            let dt = [0.01, 0.05, 0.1][round % 3];
            let tracks: Vec<Track> = trajs.iter().map(|t| Track::new(t, dt, duration)).collect();
            let limit = 1.5;
            let sep = separation(&tracks, limit);
            assert_eq!(sep.pairs.len(), n * (n - 1) / 2);
            for c in &sep.pairs {
                // Brute force: every millisecond.
                let steps = (duration / 1e-3).ceil() as usize;
                let (mut min, mut t_min) = (f64::INFINITY, 0.0);
                let mut below = Vec::new();
                for k in 0..=steps {
                    let t = k as f64 * 1e-3;
                    let d = distance_at(&trajs[c.a], &trajs[c.b], t);
                    if d < min {
                        (min, t_min) = (d, t);
                    }
                    if d < limit {
                        below.push(t);
                    }
                }
                assert!(c.distance <= min + 1e-9, "the check says {} m, brute force finds {min} m", c.distance);
                let slack = tracks[c.a].chord.iter().chain(&tracks[c.b].chord).fold(0.0, |m: f64, &e| m.max(e)) * 2.0;
                assert!(c.distance >= min - 2.0 * slack - 1e-3 * 10.0, "pair {c:?}: {} vs {min}", c.distance);
                if min < limit - 1e-6 {
                    // The brute-force minimum lies in one of the pair's reported violations.
                    let v: Vec<_> =
                        sep.violations.iter().filter(|v| (v.closest.a, v.closest.b) == (c.a, c.b)).collect();
                    assert!(v.iter().any(|v| v.from - 1e-9 <= t_min && t_min <= v.to + 1e-9), "{t_min} in {v:?}");
                    // Every brute-force instant below the limit is in a reported violation.
                    assert!(below.iter().all(|&t| v.iter().any(|v| v.from - 1e-9 <= t && t <= v.to + 1e-9)));
                } else if c.distance >= limit {
                    assert!(!sep.violations.iter().any(|v| (v.closest.a, v.closest.b) == (c.a, c.b)));
                }
                let d_at = distance_at(&trajs[c.a], &trajs[c.b], c.t);
                assert!(d_at >= c.distance - 1e-9 && d_at <= c.distance + 2.0 * slack + 0.05, "{d_at} at {}", c.t);
            }
            let closest = sep.closest().unwrap();
            let over = sep.closest_over_time.iter().fold(f32::INFINITY, |a, &b| a.min(b));
            assert!((over as f64 - closest.distance).abs() < 1e-5);
        }
    }

    #[test]
    fn two_drones_crossing_are_caught_between_samples() {
        // Two straight flights that cross at t = 0.5 s at 20 m/s: with a 0.1 s step the samples
        // are 2 m apart, the crossing falls between two of them.
        let line = |from: [f64; 3], to: [f64; 3]| {
            let c = vec![Vector3::from(from), Vector3::from(to) - Vector3::from(from)];
            Trajectory { pieces: vec![Piece { duration: 1.0, coeffs: c }], yaw: Vec::new() }
        };
        let a = line([-10.0, 0.05, 2.0], [10.0, 0.05, 2.0]);
        let b = line([0.05, -10.0, 2.0], [0.05, 10.0, 2.0]);
        let tracks = [Track::new(&a, 0.1, 1.0), Track::new(&b, 0.1, 1.0)];
        let sep = separation(&tracks, 1.0);
        let c = sep.closest().unwrap();
        assert!(c.distance < 0.01, "{c:?}");
        assert!((c.t - 0.5).abs() < 0.01);
        assert_eq!(sep.violations.len(), 1);
        let v = sep.violations[0];
        assert!(v.from <= 0.47 && v.to >= 0.53, "{v:?}");
    }
}
