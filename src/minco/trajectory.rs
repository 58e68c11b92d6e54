//! The one trajectory type of aerodm: a sequence of polynomial pieces in time.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::flight::{FlatOutput, FlatnessMap, Quadrotor};

/// `k! / (k − d)!`, the factor of `t^(k−d)` in the d-th derivative of `t^k` (0 when `d > k`).
#[inline]
pub fn falling_factorial(k: usize, d: usize) -> f64 {
    if d > k {
        return 0.0;
    }
    ((k - d + 1)..=k).map(|x| x as f64).product()
}

/// One polynomial piece `p(t) = Σ_k c_k t^k`, `t ∈ [0, duration]`, coefficients in ascending
/// powers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Piece {
    /// Duration in seconds.
    pub duration: f64,
    /// Coefficients `c_0, c_1, …` (ascending powers), each an (x, y, z) vector.
    pub coeffs: Vec<Vector3<f64>>,
}

impl Piece {
    /// Holding still at `pos` for `duration` s: a constant, as a piece of `len` coefficients
    /// (the degree of the pieces beside it).
    pub fn hover(pos: Vector3<f64>, duration: f64, len: usize) -> Piece {
        let mut coeffs = vec![Vector3::zeros(); len.max(1)];
        coeffs[0] = pos;
        Piece { duration, coeffs }
    }

    /// Polynomial degree.
    pub fn degree(&self) -> usize {
        self.coeffs.len().saturating_sub(1)
    }

    /// The piece re-expanded about local time `tau` (an exact Taylor shift): coefficients of
    /// `q(s) = p(tau + s)`, with the remaining duration.
    pub fn shifted(&self, tau: f64) -> Piece {
        let n = self.coeffs.len();
        let coeffs = (0..n).map(|k| self.eval(tau, k) / (1..=k).map(|x| x as f64).product::<f64>()).collect();
        Piece { duration: self.duration - tau, coeffs }
    }

    /// Splits the piece at local time `tau` into two exact pieces.
    pub fn split_at(&self, tau: f64) -> (Piece, Piece) {
        let first = Piece { duration: tau, coeffs: self.coeffs.clone() };
        (first, self.shifted(tau))
    }

    /// The `d`-th time derivative at local time `t` (Horner's rule).
    pub fn eval(&self, t: f64, d: usize) -> Vector3<f64> {
        let n = self.coeffs.len();
        let mut acc = Vector3::zeros();
        for k in (d..n).rev() {
            acc = acc * t + self.coeffs[k] * falling_factorial(k, d);
        }
        acc
    }
}

/// Kinematic state at one instant: position and its first four derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Time from the start of the trajectory (s).
    pub t: f64,
    /// Position (m).
    pub pos: Vector3<f64>,
    /// Velocity (m/s).
    pub vel: Vector3<f64>,
    /// Acceleration (m/s²).
    pub acc: Vector3<f64>,
    /// Jerk (m/s³).
    pub jerk: Vector3<f64>,
    /// Snap (m/s⁴).
    pub snap: Vector3<f64>,
}

/// The instants of a dense sampling every `dt` over `[0, duration]`: `0, dt, 2 dt, …` and the end
/// unless the last of those is within 1 ns of it (only `0` when `duration` is not positive).
/// Every check of a flight samples it at these.
pub fn sample_times(duration: f64, dt: f64) -> impl Iterator<Item = f64> {
    let n = if dt > 0.0 && duration > 0.0 { (duration / dt).floor() as usize } else { 0 };
    let end = (duration > 0.0 && duration - n as f64 * dt.max(0.0) > 1e-9).then_some(duration);
    (0..=n).map(move |k| (k as f64 * dt).min(duration).max(0.0)).chain(end)
}

/// Smoothstep `3s² − 2s³` and its derivative: the yaw reference's shape within a piece.
#[inline]
pub fn smoothstep(s: f64) -> (f64, f64) {
    (s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s))
}

/// A piecewise-polynomial trajectory with the yaw reference of its attitude.
///
/// The yaw reference ψ(t) (see [`crate::flight::Heading`]) passes through one knot per piece
/// boundary and follows a smoothstep within each piece, so ψ̇ is continuous (zero at the knots)
/// and each piece's yaw is a cubic polynomial in time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// The pieces, in time order.
    pub pieces: Vec<Piece>,
    /// Yaw reference knots ψ_k (rad, unwrapped), one per piece boundary (pieces + 1); empty
    /// means ψ = 0 throughout.
    #[serde(default)]
    pub yaw: Vec<f64>,
}

impl Trajectory {
    /// The trajectory turned by `heading` (rad) about the vertical and then moved by
    /// `offset`: the same flight placed elsewhere (the yaw reference turns with it).
    pub fn placed(&self, heading: f64, offset: &Vector3<f64>) -> Trajectory {
        let rot = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), heading);
        let pieces = self
            .pieces
            .iter()
            .map(|p| Piece {
                duration: p.duration,
                coeffs: p
                    .coeffs
                    .iter()
                    .enumerate()
                    .map(|(k, c)| rot * c + if k == 0 { *offset } else { Vector3::zeros() })
                    .collect(),
            })
            .collect();
        let yaw = if self.yaw.is_empty() { Vec::new() } else { self.yaw.iter().map(|y| y + heading).collect() };
        Trajectory { pieces, yaw }
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        self.pieces.iter().map(|p| p.duration).sum()
    }

    /// Start time of each piece.
    pub fn piece_starts(&self) -> Vec<f64> {
        let mut t = 0.0;
        self.pieces
            .iter()
            .map(|p| {
                let s = t;
                t += p.duration;
                s
            })
            .collect()
    }

    /// The piece index and local time at global time `t` (clamped to the trajectory).
    pub fn locate(&self, t: f64) -> (usize, f64) {
        let mut rest = t.max(0.0);
        let last = self.pieces.len().saturating_sub(1);
        for (i, p) in self.pieces.iter().enumerate() {
            if rest <= p.duration || i == last {
                return (i, rest.min(p.duration));
            }
            rest -= p.duration;
        }
        (0, 0.0)
    }

    /// The `d`-th derivative of position at global time `t`.
    pub fn eval(&self, t: f64, d: usize) -> Vector3<f64> {
        if self.pieces.is_empty() {
            return Vector3::zeros();
        }
        let (i, tl) = self.locate(t);
        self.pieces[i].eval(tl, d)
    }

    /// Position and derivatives at global time `t`.
    pub fn state(&self, t: f64) -> State {
        if self.pieces.is_empty() {
            let z = Vector3::zeros();
            return State { t, pos: z, vel: z, acc: z, jerk: z, snap: z };
        }
        let (i, tl) = self.locate(t);
        self.state_in_piece(i, tl, t)
    }

    /// The state at local time `tl` of piece `i` (at global time `t`): [`Trajectory::state`]
    /// for a caller that has located the piece already.
    pub fn state_in_piece(&self, i: usize, tl: f64, t: f64) -> State {
        let p = &self.pieces[i];
        State {
            t,
            pos: p.eval(tl, 0),
            vel: p.eval(tl, 1),
            acc: p.eval(tl, 2),
            jerk: p.eval(tl, 3),
            snap: p.eval(tl, 4),
        }
    }

    /// States at `0, dt, 2 dt, …` and at the very end ([`sample_times`]).
    pub fn sample(&self, dt: f64) -> Vec<State> {
        sample_times(self.duration(), dt).map(|t| self.state(t)).collect()
    }

    /// Yaw reference and its rate `(ψ, ψ̇)` at local time `tl` of piece `i`.
    pub fn yaw_in_piece(&self, i: usize, tl: f64) -> (f64, f64) {
        match (self.yaw.get(i), self.yaw.get(i + 1), self.pieces.get(i)) {
            (Some(&a), Some(&b), Some(p)) if p.duration > 0.0 => {
                let (s, ds) = smoothstep((tl / p.duration).clamp(0.0, 1.0));
                (a + (b - a) * s, (b - a) * ds / p.duration)
            }
            (Some(&a), _, _) => (a, 0.0),
            _ => (0.0, 0.0),
        }
    }

    /// Yaw reference and its rate `(ψ, ψ̇)` at global time `t`.
    pub fn yaw_at(&self, t: f64) -> (f64, f64) {
        let (i, tl) = self.locate(t);
        self.yaw_in_piece(i, tl)
    }

    /// Thrust, attitude and body rates at global time `t` through the flatness map, or `None`
    /// where the map is singular.
    pub fn flat_output(&self, quad: &Quadrotor, t: f64) -> Option<FlatOutput> {
        self.flat_output_with(&mut FlatnessMap::new(quad), t)
    }

    /// As [`flat_output`](Self::flat_output) with a caller's map (no per-call set-up).
    pub fn flat_output_with(&self, map: &mut FlatnessMap, t: f64) -> Option<FlatOutput> {
        let s = self.state(t);
        let (psi, dpsi) = self.yaw_at(t);
        map.forward(&s.vel, &s.acc, &s.jerk, psi, dpsi)
    }

    /// The junction positions: start, each inner waypoint, end.
    pub fn waypoints(&self) -> Vec<Vector3<f64>> {
        let mut out = Vec::with_capacity(self.pieces.len() + 1);
        if let Some(first) = self.pieces.first() {
            out.push(first.eval(0.0, 0));
        }
        for p in &self.pieces {
            out.push(p.eval(p.duration, 0));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_pieces_are_exact() {
        let p = Piece {
            duration: 2.0,
            coeffs: (0..8).map(|k| Vector3::new(k as f64, -0.5 * k as f64, 0.1 * (k * k) as f64)).collect(),
        };
        let (a, b) = p.split_at(0.7);
        assert!((a.duration - 0.7).abs() < 1e-15 && (b.duration - 1.3).abs() < 1e-15);
        for k in 0..=20 {
            let t = 2.0 * k as f64 / 20.0;
            for d in 0..4 {
                let q = if t <= 0.7 { a.eval(t, d) } else { b.eval(t - 0.7, d) };
                assert!((q - p.eval(t, d)).norm() < 1e-9 * (1.0 + p.eval(t, d).norm()), "t={t} d={d}");
            }
        }
    }
    #[test]
    fn sample_times_cover_the_whole_duration_once() {
        let t: Vec<f64> = sample_times(1.0, 0.3).collect();
        assert_eq!(t.len(), 5);
        assert!((t[3] - 0.9).abs() < 1e-12 && t[4] == 1.0);
        // An end on the grid (up to rounding) is not repeated.
        let t: Vec<f64> = sample_times(0.1 * 3.0, 0.1).collect();
        assert_eq!(t.len(), 4, "{t:?}");
        assert!(t.windows(2).all(|w| w[1] - w[0] > 0.099));
        assert_eq!(sample_times(0.0, 0.1).collect::<Vec<_>>(), [0.0]);
        assert_eq!(sample_times(1.0, 0.0).collect::<Vec<_>>(), [0.0, 1.0]);
    }
}
