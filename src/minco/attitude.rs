//! The attitude a vehicle flies along a [`Trajectory`]: thrust, rotation and body rates at any
//! instant, for every [`Heading`].
//!
//! For the instantaneous headings ([`Heading::Velocity`], [`Heading::Yaw`]) this is the
//! flatness map at the instant. For [`Heading::Transported`] the body y-axis is integrated
//! along the whole path from the start: with `R = [x y z]` and body rates `ω`,
//!
//! `ẏ = −ω_z x + ω_x z`, `ω_x = −ż·y`, `ω̇_z = a · tanh((ω* − ω_z) / (τ a))` with
//! `ω* = follow_rate · tanh(sin e / θ₀) · |v|² / (|v|² + v₀²)`,
//!
//! where `e` is the signed angle about `z` from `x` to the velocity frame's x-axis,
//! `θ₀ = 0.5 rad`, `v₀ = 0.5 m/s`, `τ = 0.1 s` and `a` a fifth of the yaw acceleration the
//! rotors' drag torque gives at the instant's thrust (`κ f m / J_z`: the yaw is the weakest
//! axis, least at low thrust; the rest of each rotor's room is roll's and pitch's)
//! (`sin e`, not `e`, so that the rate is continuous where the
//! error passes ±π, the nose straight backwards): the nose turns towards the travel only while the vehicle
//! travels, so a flight that starts or ends at rest starts and ends with `ω_z = 0` (and a hover
//! held after it continues its rates). With `follow_rate = 0` this is parallel transport: `y`
//! only tilts with the thrust axis and never turns about it. The state and its rate are stored every [`STEP`]
//! seconds (classical Runge–Kutta, re-orthogonalized each step); an instant in between is the cubic
//! Hermite interpolant of the two stored states around it, whose derivative gives the rates, so
//! evaluation is O(1) and the reported rates are exactly those of the reported attitude.

use nalgebra::Vector3;

use super::{State, Trajectory, sample_times};
use crate::flight::{FlatOutput, FlatnessMap, Heading, Quadrotor};

/// One instant of a trajectory's dense sampling ([`AttitudeTrack::samples`]): what every check
/// of a flight (the optimizer's post-check, the post-processor's figures, the editor's plots)
/// reads at it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Index of the piece the instant lies in (a junction belongs to the piece it ends).
    pub piece: usize,
    /// Time within that piece (s).
    pub local: f64,
    /// Position and derivatives (its `t` is the instant's time from the start).
    pub state: State,
    /// Thrust, attitude and body rates, `None` where the attitude is singular.
    pub flat: Option<FlatOutput>,
}

/// Integration step (s) of the transported heading.
pub const STEP: f64 = 0.002;

/// Heading error (rad, through its sine) at which the follow rate is `tanh(1) ≈ 76 %` of its limit.
const FOLLOW_ANGLE: f64 = 0.5;

/// Speed (m/s) at which the nose turns at half its follow rate (it holds still at rest).
const FOLLOW_SPEED: f64 = 0.5;

/// Time constant (s) with which the yaw rate approaches what the follow law wants.
const FOLLOW_TIME: f64 = 0.1;

/// Share of the rotors' yaw authority (`κ f m / J_z`) the heading's yaw acceleration may use:
/// the rest of each rotor's room goes to roll and pitch (`optim::Settings::rotor_share`, 0.8).
pub const YAW_SHARE: f64 = 0.2;

/// Thrust, attitude and body rates along one trajectory (see the module docs).
#[derive(Debug, Clone)]
pub struct AttitudeTrack<'a> {
    traj: &'a Trajectory,
    map: FlatnessMap,
    transport: Option<Transport>,
    /// `κ m / J_z`: yaw acceleration per unit mass-normalized thrust with all rotor drag torque.
    yaw_authority: f64,
}

#[derive(Debug, Clone)]
struct Transport {
    follow_rate: f64,
    /// Body y-axis at `k · STEP`.
    y: Vec<Vector3<f64>>,
    /// Its rate there.
    ydot: Vec<Vector3<f64>>,
}

impl<'a> AttitudeTrack<'a> {
    /// The track of `traj` flown by `quad` (integrates the heading when it is transported).
    pub fn new(traj: &'a Trajectory, quad: &Quadrotor) -> Self {
        let yaw_authority = quad.torque_ratio * quad.mass / quad.inertia[2];
        let mut track = AttitudeTrack { traj, map: FlatnessMap::new(quad), transport: None, yaw_authority };
        if let Heading::Transported { follow_rate } = quad.heading {
            track.transport = Some(Transport { follow_rate, y: Vec::new(), ydot: Vec::new() });
            track.integrate();
        }
        track
    }

    /// The trajectory.
    pub fn trajectory(&self) -> &'a Trajectory {
        self.traj
    }

    /// Thrust, attitude and body rates at time `t` (clamped to the trajectory), or `None` where
    /// the vehicle's attitude is undefined (zero thrust; for the instantaneous headings also a
    /// lateral reference parallel to the thrust).
    pub fn flat_output(&mut self, t: f64) -> Option<FlatOutput> {
        let t = t.clamp(0.0, self.traj.duration());
        let Some(tr) = &self.transport else {
            return self.traj.flat_output_with(&mut self.map, t);
        };
        let last = tr.y.len().saturating_sub(1);
        let k = ((t / STEP).floor() as usize).min(last.saturating_sub(1));
        let (y0, y1) = (*tr.y.get(k)?, *tr.y.get((k + 1).min(last))?);
        let (d0, d1) = (tr.ydot[k], tr.ydot[(k + 1).min(last)]);
        // Cubic Hermite between the stored states; `m` and `ṁ` are the interpolant and its
        // derivative, so the rates reported are exactly those of the attitude reported.
        let s = ((t - k as f64 * STEP) / STEP).clamp(0.0, 1.0);
        let (s2, s3) = (s * s, s * s * s);
        let m = y0 * (2.0 * s3 - 3.0 * s2 + 1.0)
            + d0 * (STEP * (s3 - 2.0 * s2 + s))
            + y1 * (-2.0 * s3 + 3.0 * s2)
            + d1 * (STEP * (s3 - s2));
        let md = (y0 * (6.0 * s2 - 6.0 * s)
            + d0 * (STEP * (3.0 * s2 - 4.0 * s + 1.0))
            + y1 * (-6.0 * s2 + 6.0 * s)
            + d1 * (STEP * (3.0 * s2 - 2.0 * s)))
            / STEP;
        let st = self.traj.state(t);
        self.map.forward_lateral(&st.acc, &st.jerk, &m, &md)
    }

    /// Body angular acceleration (rad/s², body frame) at `t`, where `out` is
    /// [`flat_output`](Self::flat_output) at `t`. Roll and pitch are exact, from the thrust
    /// axis' second derivative (the trajectory's snap): with `ω_x = −ż·y`, `ω_y = ż·x` and
    /// `ẏ = −ω_z x + ω_x z`, `α_x = −z̈·y + ω_z ω_y`, `α_y = z̈·x − ω_z ω_x`, where
    /// `z̈ = (P s − z (ż·j)) / f − 2 ż (z·j) / f` (`P = I − z zᵀ`). Yaw is the central difference
    /// of `ω_z` over ±0.1 ms (one-sided at the ends).
    pub fn angular_acceleration(&mut self, t: f64, out: &FlatOutput) -> Vector3<f64> {
        let total = self.traj.duration();
        let t = t.clamp(0.0, total);
        let st = self.traj.state(t);
        let tau = st.acc + Vector3::new(0.0, 0.0, self.map.gravity());
        let f = tau.norm();
        let z = tau / f;
        let zj = z.dot(&st.jerk);
        let zd = (st.jerk - z * zj) / f;
        let ps = st.snap - z * z.dot(&st.snap);
        let zdd = (ps - z * zd.dot(&st.jerk)) / f - zd * (2.0 * zj / f);
        let (x, y) = (out.rotation.column(0).into_owned(), out.rotation.column(1).into_owned());
        let w = out.omega;
        let h = 1e-4;
        let (ta, tb) = ((t - h).max(0.0), (t + h).min(total));
        let az = match (self.flat_output(ta), self.flat_output(tb)) {
            (Some(a), Some(b)) if tb > ta => (b.omega.z - a.omega.z) / (tb - ta),
            _ => 0.0,
        };
        Vector3::new(-zdd.dot(&y) + w.z * w.y, zdd.dot(&x) - w.z * w.x, az)
    }

    /// The trajectory sampled every `dt` from its start to its end (see [`sample_times`]).
    pub fn samples(&mut self, dt: f64) -> impl Iterator<Item = Sample> + '_ {
        let traj = self.traj;
        sample_times(traj.duration(), dt).map(move |t| {
            let (piece, local) = traj.locate(t);
            Sample { piece, local, state: traj.state_in_piece(piece, local, t), flat: self.flat_output(t) }
        })
    }

    /// `ẏ` and `ω̇_z` at `t` for body y-axis `y` and yaw rate `w`, or `None` at zero thrust.
    fn rate(&mut self, follow: f64, t: f64, y: &Vector3<f64>, w: f64) -> Option<(Vector3<f64>, f64)> {
        let s = self.traj.state(t);
        let (psi, dpsi) = self.traj.yaw_at(t);
        let target = self.map.forward(&s.vel, &s.acc, &s.jerk, psi, dpsi);
        let tau = s.acc + Vector3::new(0.0, 0.0, self.map.gravity());
        let f = tau.norm();
        if f.is_nan() || f <= 1e-9 {
            return None;
        }
        let z = tau / f;
        let zd = (s.jerk - z * z.dot(&s.jerk)) / f;
        let y = reorthogonalize(y, &z);
        let x = y.cross(&z);
        let wx = -zd.dot(&y);
        let want = match target {
            Some(o) if follow > 0.0 => {
                let xv: Vector3<f64> = o.rotation.column(0).into_owned();
                let e = x.cross(&xv).dot(&z).atan2(x.dot(&xv));
                let v2 = s.vel.norm_squared();
                follow * (e.sin() / FOLLOW_ANGLE).tanh() * v2 / (v2 + FOLLOW_SPEED * FOLLOW_SPEED)
            }
            _ => 0.0,
        };
        // The yaw rate approaches what the follow law wants with time constant FOLLOW_TIME, its
        // acceleration smoothly saturated at a share of the rotors' drag-torque authority at
        // this thrust (`κ f m / J_z`).
        let a_max = (YAW_SHARE * self.yaw_authority * f).max(1e-9);
        let wd = a_max * ((want - w) / (FOLLOW_TIME * a_max)).tanh();
        Some((-x * w + z * wx, wd))
    }

    /// One classical Runge–Kutta step of length `h` from `(y, w)` at `t` (fourth order, so the
    /// Hermite interpolant's derivative matches the ODE's rate to ~h⁴).
    fn step(&mut self, follow: f64, t: f64, y: &Vector3<f64>, w: f64, h: f64) -> (Vector3<f64>, f64) {
        let mut k = [(Vector3::zeros(), 0.0); 4];
        for (i, c) in [0.0, 0.5, 0.5, 1.0].into_iter().enumerate() {
            let (yi, wi) = if i == 0 { (*y, w) } else { (y + k[i - 1].0 * (c * h), w + k[i - 1].1 * (c * h)) };
            match self.rate(follow, t + c * h, &yi, wi) {
                Some(d) => k[i] = d,
                None => return (*y, w),
            }
        }
        let next = y + (k[0].0 + k[1].0 * 2.0 + k[2].0 * 2.0 + k[3].0) * (h / 6.0);
        let wn = w + (k[0].1 + k[1].1 * 2.0 + k[2].1 * 2.0 + k[3].1) * (h / 6.0);
        let tau = self.traj.eval(t + h, 2) + Vector3::new(0.0, 0.0, self.map.gravity());
        (if tau.norm() > 1e-9 { reorthogonalize(&next, &(tau / tau.norm())) } else { next / next.norm() }, wn)
    }

    fn integrate(&mut self) {
        let Some(follow) = self.transport.as_ref().map(|t| t.follow_rate) else { return };
        let total = self.traj.duration();
        let n = (total / STEP).ceil() as usize + 1;
        // The start: the velocity frame's y at the first instant it is defined (else world y
        // tilted onto the thrust axis), not turning.
        let mut y = (0..n)
            .find_map(|k| {
                self.traj.flat_output_with(&mut self.map, k as f64 * STEP).map(|o| o.rotation.column(1).into_owned())
            })
            .unwrap_or_else(Vector3::y);
        let tau0 = self.traj.eval(0.0, 2) + Vector3::new(0.0, 0.0, self.map.gravity());
        if tau0.norm() > 1e-9 {
            y = reorthogonalize(&y, &(tau0 / tau0.norm()));
        }
        let mut w = 0.0;
        let (mut ys, mut ds) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for k in 0..n {
            let t = k as f64 * STEP;
            ys.push(y);
            ds.push(self.rate(follow, t, &y, w).map(|(d, _)| d).unwrap_or_else(Vector3::zeros));
            (y, w) = self.step(follow, t, &y, w, STEP);
        }
        if let Some(tr) = &mut self.transport {
            tr.y = ys;
            tr.ydot = ds;
        }
    }
}

/// `y` made unit and perpendicular to the unit `z` (falls back to any perpendicular if `y ∥ z`).
fn reorthogonalize(y: &Vector3<f64>, z: &Vector3<f64>) -> Vector3<f64> {
    let u = y - z * z.dot(y);
    let n = u.norm();
    if n > 1e-9 {
        u / n
    } else {
        let a = if z.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        z.cross(&a).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::minco::Piece;

    /// A barrel-roll-like corkscrew: forward at 4 m/s, circling the axis at radius 0.8 m.
    fn corkscrew() -> Trajectory {
        // Fit a degree-7 polynomial per 0.25 s piece to the analytic path by its Taylor terms at
        // each piece start (exact derivatives of the helix, truncated): smooth enough for a rate
        // check, and a real `Trajectory`.
        let (r, w, v) = (0.8, 2.0 * std::f64::consts::PI / 1.6, 4.0);
        let deriv = |t: f64, d: usize| -> Vector3<f64> {
            let (s, c) = (w * t).sin_cos();
            let wd = w.powi(d as i32);
            let (ys, zs) = match d % 4 {
                0 => (s, c),
                1 => (c, -s),
                2 => (-s, -c),
                _ => (-c, s),
            };
            let lin = match d {
                0 => v * t,
                1 => v,
                _ => 0.0,
            };
            Vector3::new(lin, -r * wd * ys, -r * wd * zs + if d == 0 { 5.0 + r } else { 0.0 })
        };
        let h = 0.02;
        let pieces = (0..160)
            .map(|i| {
                let t0 = i as f64 * h;
                let coeffs = (0..8).map(|k| deriv(t0, k) / (1..=k).map(|x| x as f64).product::<f64>()).collect();
                Piece { duration: h, coeffs }
            })
            .collect();
        Trajectory { pieces, yaw: Vec::new() }
    }

    #[test]
    fn transported_heading_has_no_yaw_rate_and_the_same_thrust_axis_and_roll_pitch_rates() {
        let traj = corkscrew();
        let vel = Quadrotor::default();
        let still = Quadrotor { heading: Heading::Transported { follow_rate: 0.0 }, ..Quadrotor::default() };
        let follow = Quadrotor { heading: Heading::Transported { follow_rate: 0.5 }, ..Quadrotor::default() };
        let mut a = AttitudeTrack::new(&traj, &vel);
        let mut b = AttitudeTrack::new(&traj, &still);
        let mut c = AttitudeTrack::new(&traj, &follow);
        let mut wz_vel: f64 = 0.0;
        for k in 0..=300 {
            let t = 0.0101 * k as f64;
            let (oa, ob, oc) = (a.flat_output(t).unwrap(), b.flat_output(t).unwrap(), c.flat_output(t).unwrap());
            assert!((oa.body_z() - ob.body_z()).norm() < 1e-9 && (oa.thrust - ob.thrust).abs() < 1e-9);
            let xy = |o: &FlatOutput| o.omega.xy().norm();
            assert!((xy(&oa) - xy(&ob)).abs() < 1e-6, "t = {t}: |ω_xy| {} vs {}", xy(&oa), xy(&ob));
            assert!(ob.omega.z.abs() < 1e-4, "t = {t}: ω_z = {}", ob.omega.z);
            assert!(oc.omega.z.abs() <= 0.5 + 1e-4);
            // The rotation is orthonormal.
            assert!((ob.rotation.transpose() * ob.rotation - nalgebra::Matrix3::identity()).norm() < 1e-9);
            wz_vel = wz_vel.max(oa.omega.z.abs());
        }
        assert!(wz_vel > 1.0, "the velocity heading should need a real yaw rate here ({wz_vel})");
    }

    #[test]
    fn angular_acceleration_is_the_derivative_of_the_body_rates() {
        // Against the central difference of ω, for an instantaneous heading and the transported
        // one, at instants off the integration knots.
        let traj = corkscrew();
        for heading in [Heading::Velocity { blend_speed: 1.0 }, Heading::FLOWN] {
            let q = Quadrotor { heading, ..Quadrotor::default() };
            let mut tr = AttitudeTrack::new(&traj, &q);
            let mut worst: f64 = 0.0;
            for k in 1..120 {
                let t = 0.025 * k as f64 + 0.0007;
                let h = 2e-4;
                let (w0, w1) = (tr.flat_output(t - h).unwrap().omega, tr.flat_output(t + h).unwrap().omega);
                let o = tr.flat_output(t).unwrap();
                let fd = (w1 - w0) / (2.0 * h);
                let a = tr.angular_acceleration(t, &o);
                worst = worst.max(a.norm());
                assert!((fd - a).norm() < 1e-2 * (1.0 + fd.norm()), "{heading:?} t = {t}: fd {fd:?} vs {a:?}");
            }
            assert!(worst > 1.0, "a real angular acceleration ({worst})");
        }
    }

    #[test]
    fn transported_rates_are_the_derivative_of_the_attitude() {
        // The reported ω must be what the rotation actually does: R(t+h) ≈ R(t) exp([ω]× h).
        let traj = corkscrew();
        let q = Quadrotor { heading: Heading::Transported { follow_rate: 0.5 }, ..Quadrotor::default() };
        let mut tr = AttitudeTrack::new(&traj, &q);
        for k in 1..60 {
            let t = 0.05 * k as f64 + 0.0007;
            let h = 1e-4;
            let (r0, r1) = (tr.flat_output(t - h).unwrap().rotation, tr.flat_output(t + h).unwrap().rotation);
            let o = tr.flat_output(t).unwrap();
            let d = o.rotation.transpose() * (r1 - r0) / (2.0 * h);
            let fd = Vector3::new(d[(2, 1)], d[(0, 2)], d[(1, 0)]);
            assert!((fd - o.omega).norm() < 2e-3 * (1.0 + o.omega.norm()), "t = {t}: fd {fd:?} vs {:?}", o.omega);
        }
    }
}
