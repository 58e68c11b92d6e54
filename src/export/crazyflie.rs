//! Crazyflie / `uav_trajectories` polynomial CSV (`docs/reference/formats.md` §2.4, §2.9): a header line, then
//! one row per piece — `Duration`, then 8 ascending-power coefficients each for x, y, z and yaw
//! in local piece time. Pieces of degree ≤ 7 (MINCO s = 3 and 4 give 5 and 7) are written
//! exactly; a higher-degree piece is refitted by least squares on 64 Chebyshev nodes and the
//! error reported. The yaw row is the flown heading in the Crazyflie's convention, a degree-7
//! fit per row, C¹ across rows (see [`write`]).

use std::fmt::Write;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::Summary;
use crate::flight::FlatOutput;
use crate::flight::rotation::{crazyflie_yaw, rotation_angle, unwrap_near, wrap_angle};
use crate::minco::{AttitudeTrack, Piece, Trajectory};
use crate::optim::TrajectoryFile;

/// Uncompressed pieces the firmware's trajectory memory holds (4 KB / 132 B).
pub const FIRMWARE_PIECES: usize = 31;

/// The header the readers skip.
pub fn header() -> String {
    let mut h = String::from("Duration");
    for axis in ["x", "y", "z", "yaw"] {
        for k in 0..8 {
            let _ = write!(h, ",{axis}^{k}");
        }
    }
    h
}

/// Eight coefficients per axis for a piece: exact when its degree is ≤ 7, else a
/// least-squares fit; returns them and the fit's max position error.
fn eight(piece: &Piece) -> ([[f64; 8]; 3], f64) {
    let mut out = [[0.0; 8]; 3];
    if piece.coeffs.len() <= 8 {
        for (k, c) in piece.coeffs.iter().enumerate() {
            for a in 0..3 {
                out[a][k] = c[a];
            }
        }
        return (out, 0.0);
    }
    let nodes: Vec<f64> = (0..64)
        .map(|i| 0.5 * piece.duration * (1.0 - (std::f64::consts::PI * (i as f64 + 0.5) / 64.0).cos()))
        .collect();
    let a = DMatrix::from_fn(nodes.len(), 8, |r, k| nodes[r].powi(k as i32));
    let svd = a.clone().svd(true, true);
    let mut err = 0.0_f64;
    for axis in 0..3 {
        let b = DVector::from_iterator(nodes.len(), nodes.iter().map(|&t| piece.eval(t, 0)[axis]));
        if let Ok(x) = svd.solve(&b, 1e-12) {
            for k in 0..8 {
                out[axis][k] = x[k];
            }
            err = err.max((a.clone() * x - b).amax());
        }
    }
    (out, err)
}

/// Where the Crazyflie's yaw convention carries the heading well enough to be held to it: the
/// thrust axis at least this far (`|z₂|`, the sine of its elevation) from horizontal.
pub const YAW_REGULAR: f64 = 0.25;

/// Largest attitude error (deg) of the frame the Crazyflie builds from the written yaw, where
/// the convention is regular; a row whose fit misses it is split in two (exactly in time).
pub const YAW_TOLERANCE_DEG: f64 = 0.5;

/// Largest body yaw-rate error (rad/s, beyond 5 % of the rate) of the Crazyflie's frame where
/// the convention is regular; a row that misses it is split too.
pub const YAW_RATE_TOLERANCE: f64 = 0.03;

/// Shortest row a split makes (s): short enough for a heading that turns most of a turn
/// within 40 ms beside an inversion (a flight the model planned: rows of 20 ms missed the
/// rate there by 6 rad/s); the format takes any positive duration.
const MIN_ROW: f64 = 0.005;

/// Nodes per row at which the heading is fitted and checked.
const NODES: usize = 40;

/// One node of a row's yaw fit: the flown attitude in the Crazyflie's convention.
struct Node {
    /// Local time in the row (s).
    tl: f64,
    /// Yaw ψ (rad, unwrapped along the row) and its rate.
    psi: f64,
    dpsi: f64,
    /// `|z₂|`: how well the convention carries the heading.
    weight: f64,
    /// The flown attitude and body yaw rate.
    rot: Matrix3<f64>,
    wz: f64,
}

/// Central-difference step (s) of the yaw rates.
const H: f64 = 1e-5;

/// The flown heading in the Crazyflie's convention at `t`, its rate (central difference over
/// ±`H`) and the flown attitude there.
fn flown_yaw(track: &mut AttitudeTrack, t: f64) -> Option<(f64, f64, FlatOutput)> {
    let (a, b) = (track.flat_output(t - H)?, track.flat_output(t + H)?);
    let o = track.flat_output(t)?;
    let rate = wrap_angle(crazyflie_yaw(&b.rotation).0 - crazyflie_yaw(&a.rotation).0) / (2.0 * H);
    Some((crazyflie_yaw(&o.rotation).0, rate, o))
}

/// The flown heading in the Crazyflie's convention at the `NODES` Chebyshev nodes of `[t0, t0 +
/// h]` (global time), unwrapped from `start`.
fn heading_nodes(track: &mut AttitudeTrack, t0: f64, h: f64, start: f64) -> Vec<Node> {
    let mut prev = start;
    (0..=NODES)
        .filter_map(|i| {
            let s = 0.5 * (1.0 - (std::f64::consts::PI * i as f64 / NODES as f64).cos());
            let (psi, dpsi, o) = flown_yaw(track, t0 + s * h)?;
            let psi = unwrap_near(psi, prev);
            prev = psi;
            let weight = o.body_z().z.abs();
            Some(Node { tl: s * h, psi, dpsi, weight, rot: o.rotation, wz: o.omega.z })
        })
        .collect()
}

/// The frame `uav_trajectory.py` builds from thrust axis `z` and yaw `psi`.
fn crazyflie_frame(z: &Vector3<f64>, psi: f64) -> Option<Matrix3<f64>> {
    let y = z.cross(&Vector3::new(psi.cos(), psi.sin(), 0.0)).try_normalize(1e-12)?;
    Some(Matrix3::from_columns(&[y.cross(z), y, *z]))
}

/// The flown heading in the Crazyflie's convention and its rate at `t`, approached from `side`
/// (±1) by 0.1 ms and extrapolated back (at a time where the thrust passes horizontal the
/// convention jumps, and each row takes its own side's limit; elsewhere `side = 0`).
fn endpoint(track: &mut AttitudeTrack, t: f64, side: f64) -> Option<(f64, f64)> {
    let d = side * 1e-4;
    let (psi, rate, _) = flown_yaw(track, t + d)?;
    Some((psi - rate * d, rate))
}

/// A degree-7 yaw for a row of length `h` from `(v0, d0)` to `(v1, d1)` (value and rate at its
/// ends, the flown heading's: so consecutive rows join C¹ and no row's miss carries into the
/// next), between them following the flown heading and its rate by weighted least squares:
/// `p(s) = Hermite(v0, d0, v1, d1) + s²(1 − s)² (c₀ + c₁ s + c₂ s² + c₃ s³)`, `s = t/h`. The
/// weights are the attitude's sensitivity to ψ (about `1/|z₂|`) where the convention is regular,
/// fading to 0 at `|z₂| = 0.1`, residuals in units of their tolerances; a small ridge keeps a row
/// with little regular heading tame. Returns the coefficients (ascending, local time) and, where
/// regular, the largest attitude error (deg) and body yaw-rate error (rad/s, beyond 5 % of the
/// rate) of the frame the Crazyflie builds.
#[allow(clippy::too_many_arguments)]
fn fit_yaw(
    traj: &Trajectory,
    gravity: f64,
    t0: f64,
    nodes: &[Node],
    h: f64,
    (v0, d0): (f64, f64),
    (v1, d1): (f64, f64),
) -> ([f64; 8], f64, f64) {
    // Monomial coefficients in s of the Hermite part and of the free basis.
    let mut herm = [0.0; 8];
    let (m0, m1) = (d0 * h, d1 * h);
    herm[0] = v0;
    herm[1] = m0;
    herm[2] = -3.0 * v0 - 2.0 * m0 + 3.0 * v1 - m1;
    herm[3] = 2.0 * v0 + m0 - 2.0 * v1 + m1;
    let basis = |k: usize| {
        let mut c = [0.0; 8];
        c[2 + k] = 1.0;
        c[3 + k] = -2.0;
        c[4 + k] = 1.0;
        c
    };
    let eval = |c: &[f64; 8], s: f64| value_slope(c, s);
    let free = 4;
    let rate_scale = 0.3;
    let mut a = DMatrix::zeros(2 * nodes.len() + free, free);
    let mut b = DVector::zeros(2 * nodes.len() + free);
    for (r, n) in nodes.iter().enumerate() {
        let w = ((n.weight - 0.1) / (YAW_REGULAR - 0.1)).clamp(0.0, 1.0) / n.weight.max(0.1);
        let s = n.tl / h;
        for k in 0..free {
            let (v, d) = eval(&basis(k), s);
            a[(2 * r, k)] = w * v;
            a[(2 * r + 1, k)] = w * rate_scale * d / h;
        }
        let (hv, hd) = eval(&herm, s);
        b[2 * r] = w * (n.psi - hv);
        b[2 * r + 1] = w * rate_scale * (n.dpsi - hd / h);
    }
    for k in 0..free {
        a[(2 * nodes.len() + k, k)] = 1e-3;
    }
    let x = a.svd(true, true).solve(&b, 1e-14).unwrap_or_else(|_| DVector::zeros(free));
    let mut cs = herm;
    for k in 0..free {
        let bk = basis(k);
        for i in 0..8 {
            cs[i] += x[k] * bk[i];
        }
    }
    let mut c = [0.0; 8];
    for i in 0..8 {
        c[i] = cs[i] / h.powi(i as i32);
    }
    let frame_at = |tl: f64| {
        let tau = traj.eval(t0 + tl, 2) + Vector3::new(0.0, 0.0, gravity);
        crazyflie_frame(&(tau / tau.norm()), value_slope(&c, tl).0)
    };
    let (mut att, mut rate) = (0.0_f64, 0.0_f64);
    for n in nodes {
        if n.weight < YAW_REGULAR {
            continue;
        }
        let z: Vector3<f64> = n.rot.column(2).into_owned();
        let err =
            crazyflie_frame(&z, value_slope(&c, n.tl).0).map_or(180.0, |f| rotation_angle(&f, &n.rot).to_degrees());
        att = att.max(err);
        // ω_z = y · ẋ of the Crazyflie's frame.
        if let (Some(f0), Some(fa), Some(fb)) = (frame_at(n.tl), frame_at(n.tl - H), frame_at(n.tl + H)) {
            let xd = (fb.column(0) - fa.column(0)) / (2.0 * H);
            let wz = f0.column(1).dot(&xd);
            rate = rate.max((wz - n.wz).abs() - 0.05 * n.wz.abs());
        }
    }
    (c, att, rate)
}

/// The first time in `(tau, tau + len)` (local to piece `p`) where its thrust passes
/// horizontal (`a_z + g` changes sign), to 1e-9 s; `None` if it does not inside.
fn thrust_crossing(p: &Piece, tau: f64, len: f64, gravity: f64) -> Option<f64> {
    let up = |t: f64| p.eval(t, 2).z + gravity;
    let n = 64;
    let mut prev = (tau, up(tau));
    for i in 1..=n {
        let t = tau + len * i as f64 / n as f64;
        let v = up(t);
        if prev.1 != 0.0 && v != 0.0 && (prev.1 < 0.0) != (v < 0.0) {
            let (mut a, mut b) = (prev.0, t);
            while b - a > 1e-9 {
                let m = 0.5 * (a + b);
                if (up(m) < 0.0) == (prev.1 < 0.0) { a = m } else { b = m }
            }
            let tc = 0.5 * (a + b);
            return (tc > tau + 1e-6 && tc < tau + len - 1e-6).then_some(tc);
        }
        prev = (t, v);
    }
    None
}

/// Value and slope of an ascending polynomial at `t`.
fn value_slope(c: &[f64; 8], t: f64) -> (f64, f64) {
    let v = c.iter().rev().fold(0.0, |acc, &x| acc * t + x);
    let d = c.iter().enumerate().skip(1).rev().fold(0.0, |acc, (k, &x)| acc * t + k as f64 * x);
    (v, d)
}

/// Writes the CSV, splitting pieces longer than `max_piece` (and a lone piece, which one
/// reader cannot load) exactly in time. The yaw row of each piece is the flown heading (the
/// attitude post-processing gives the vehicle, [`AttitudeTrack`]) in the Crazyflie's own
/// convention ([`crazyflie_yaw`]), fitted per row; a row whose fit misses
/// [`YAW_TOLERANCE_DEG`] is split in two until it fits or is [`MIN_ROW`] long.
pub fn write(file: &TrajectoryFile, max_piece: f64) -> (Vec<u8>, Summary) {
    let traj = &file.trajectory;
    let mut track = AttitudeTrack::new(traj, &file.vehicle);
    let mut notes = Vec::new();
    // (piece, yaw coefficients in its local time)
    let mut rows: Vec<(Piece, Vec<f64>)> = Vec::new();
    let single = traj.pieces.len() == 1;
    let mut t_start = 0.0;
    // The yaw and rate at the start of the next row (the end of the last one written).
    let mut start = endpoint(&mut track, 0.0, 0.0).unwrap_or((0.0, 0.0));
    let (mut worst_yaw, mut worst_rate, mut yaw_splits, mut irregular) = (0.0_f64, 0.0_f64, 0usize, 0.0_f64);
    let gravity = file.vehicle.gravity;
    let mut jumps = 0usize;
    for (i, p) in traj.pieces.iter().enumerate() {
        let t = p.duration;
        let parts = ((t / max_piece).ceil() as usize).max(if single { 2 } else { 1 });
        if parts > 1 {
            notes.push(format!("piece {i} ({t:.3} s) split into {parts} exact parts"));
        }
        let h = t / parts as f64;
        // Intervals of the piece still to write, in order: (local start, length, whether the
        // thrust passes horizontal at its start, and so at its end).
        let mut todo: Vec<(f64, f64, bool, bool)> = (0..parts).rev().map(|k| (k as f64 * h, h, false, false)).collect();
        while let Some((tau, len, cross_start, cross_end)) = todo.pop() {
            if let Some(tc) = thrust_crossing(p, tau, len, gravity) {
                todo.push((tc, tau + len - tc, true, cross_end));
                todo.push((tau, tc - tau, cross_start, true));
                continue;
            }
            let (t0, t1) = (t_start + tau, t_start + tau + len);
            if cross_start {
                // The convention's yaw jumps where the thrust passes horizontal (y_b keeps its
                // direction while sign(z₂) flips): start again from the flown heading past it.
                if let Some((v, d)) = endpoint(&mut track, t0, 1.0) {
                    start = (unwrap_near(v, start.0), d);
                    jumps += 1;
                }
            }
            let nodes = heading_nodes(&mut track, t0, len, start.0);
            let last = nodes.last().map_or(start.0, |n| n.psi);
            let end = endpoint(&mut track, t1, if cross_end { -1.0 } else { 0.0 })
                .map_or((last, start.1), |(v, d)| (unwrap_near(v, last), d));
            let (c, err, rate_err) = fit_yaw(traj, gravity, t0, &nodes, len, start, end);
            if (err > YAW_TOLERANCE_DEG || rate_err > YAW_RATE_TOLERANCE) && len >= 2.0 * MIN_ROW {
                todo.push((tau + 0.5 * len, 0.5 * len, false, cross_end));
                todo.push((tau, 0.5 * len, cross_start, false));
                yaw_splits += 1;
                continue;
            }
            worst_yaw = worst_yaw.max(err);
            worst_rate = worst_rate.max(rate_err);
            let regular = nodes.iter().filter(|n| n.weight >= YAW_REGULAR).count();
            irregular += len * (1.0 - regular as f64 / nodes.len().max(1) as f64);
            start = value_slope(&c, len);
            let mut q = p.shifted(tau);
            q.duration = len;
            rows.push((q, c.to_vec()));
        }
        t_start += t;
    }
    if jumps > 0 {
        notes.push(format!(
            "the yaw jumps at {jumps} piece joints where the thrust passes horizontal (the Crazyflie's convention flips by π there; the flown attitude does not)"
        ));
    }
    if yaw_splits > 0 {
        notes.push(format!(
            "{yaw_splits} splits so the yaw follows the flown heading within {YAW_TOLERANCE_DEG}° and its rate within {YAW_RATE_TOLERANCE} rad/s (+5 %)"
        ));
    }
    notes.push(format!(
        "yaw: the flown heading in the Crazyflie's convention (y_b = z_b × (cos ψ, sin ψ, 0)), within {worst_yaw:.2}° of the attitude and {:.3} rad/s (+5 %) of its yaw rate where the thrust is at least 14.5° from horizontal; about {irregular:.2} s of {:.2} s fly with the thrust nearer horizontal, where that convention cannot carry the heading",
        worst_rate.max(0.0),
        traj.duration()
    ));
    let mut out = header();
    out.push('\n');
    let mut max_fit = 0.0_f64;
    let mut max_err = 0.0_f64;
    let mut t0 = 0.0;
    for (piece, yaw) in &rows {
        let (c, fit) = eight(piece);
        max_fit = max_fit.max(fit);
        let mut line = format!("{}", piece.duration);
        for axis in c.iter() {
            for v in axis {
                let _ = write!(line, ",{v}");
            }
        }
        for k in 0..8 {
            let _ = write!(line, ",{}", yaw.get(k).copied().unwrap_or(0.0));
        }
        out.push_str(&line);
        out.push('\n');
        // Evaluate what was written against the trajectory.
        for s in 0..=50 {
            let tl = piece.duration * s as f64 / 50.0;
            let w = Vector3::from_fn(|a, _| c[a].iter().rev().fold(0.0, |acc, &x| acc * tl + x));
            max_err = max_err.max((w - traj.eval(t0 + tl, 0)).norm());
        }
        t0 += piece.duration;
    }
    if max_fit > 0.0 {
        notes.push(format!("pieces of degree > 7 refitted by least squares, max error {max_fit:.2e} m"));
    }
    (out.into_bytes(), Summary { items: rows.len(), max_error: max_err, notes })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn low_degree_is_exact_and_high_degree_is_refitted_with_its_error() {
        let exact = Piece { duration: 1.5, coeffs: (0..8).map(|k| Vector3::new(0.1 * k as f64, 1.0, -0.2)).collect() };
        let (c, err) = eight(&exact);
        assert_eq!(err, 0.0);
        assert_eq!(c[0][7], exact.coeffs[7].x, "copied, not refitted");
        // Degree 9: cannot be written exactly; the refit's error is measured, small for a
        // smooth piece, and what is reported matches an independent evaluation.
        let high = Piece {
            duration: 1.0,
            coeffs: (0..10).map(|k| Vector3::new(1.0 / (k + 1) as f64, 0.0, if k == 9 { 0.5 } else { 0.0 })).collect(),
        };
        let (c, err) = eight(&high);
        assert!(err > 0.0 && err < 1e-2, "{err}");
        let mut worst = 0.0_f64;
        for s in 0..=200 {
            let t = s as f64 / 200.0;
            let w = Vector3::from_fn(|a, _| c[a].iter().rev().fold(0.0, |acc, &x| acc * t + x));
            worst = worst.max((w - high.eval(t, 0)).amax());
        }
        assert!(worst <= 2.0 * err + 1e-12, "{worst} vs reported {err}");
    }
}
