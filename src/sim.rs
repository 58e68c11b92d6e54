//! Simulated flight: a rigid-body quadrotor with a body-rate inner loop and first-order motor
//! lag, flown by a geometric SE(3) tracking controller (Lee, Leok and McClamroch, CDC 2010)
//! that follows a trajectory's flat outputs with feed-forward thrust and body rates. It is how
//! aerodm checks a routine before it is exported: the tracking errors say whether a real
//! vehicle could follow the references.
//!
//! Model (mass-normalized): `ṗ = v`, `v̇ = f R e₃ − g e₃`, `Ṙ = R [ω]×`,
//! `J ω̇ = τ − ω × J ω`. The inner loop turns a body-rate command into a torque
//! `τ = J K_ω (ω_c − ω) + ω × J ω`, limited by what the rotors can give (X layout: roll/pitch
//! torque ≤ arm · thrust margin, yaw ≤ κ · thrust); thrust and torque reach the body through a
//! first-order lag (time constant `motor_tau`). Commanded thrust is clamped to the airframe's
//! range (the planning range widened by `thrust_headroom`) and commanded rates to the planning
//! body-rate limits times `rate_limit_factor`. Fixed-step integration (semi-implicit
//! Euler with the exponential map for the attitude).

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::flight::Quadrotor;
use crate::flight::rotation::{angle_between, rotation_angle};
use crate::minco::Trajectory;

/// Controller and simulation settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSettings {
    /// Integration step (s).
    pub dt: f64,
    /// Position gain (1/s²).
    pub k_p: f64,
    /// Velocity gain (1/s).
    pub k_v: f64,
    /// Attitude gain (1/s): rate command per radian of attitude error.
    pub k_r: f64,
    /// Inner rate-loop gain (1/s).
    pub k_omega: f64,
    /// Motor (thrust and torque) time constant (s).
    pub motor_tau: f64,
    /// Body-rate command limit as a multiple of the vehicle's planning limits (the planner
    /// keeps a margin below what the airframe can turn; its references sit at the planning
    /// limits, so a follower needs some rate beyond them to correct errors).
    pub rate_limit_factor: f64,
    /// The airframe's thrust range as a multiple of the planning range: it can give
    /// `thrust_max × this` and go down to `thrust_min / this`. A planner keeps headroom below
    /// what the rotors give so that feedback has thrust left to correct with and, at the top of
    /// the range, differential thrust left to turn (at the physical maximum no rotor can push
    /// harder, so there is no roll or pitch torque at all).
    pub thrust_headroom: f64,
    /// Record a sample every this many steps.
    pub record_every: usize,
    /// Weight of the heading (yaw) correction relative to the tilt correction. `None` is Lee
    /// et al.'s full SO(3) error; a weight applies the tilt-prioritized error of PX4 and
    /// Brescianini & D'Andrea (2018): the thrust axis is corrected first, the heading with
    /// this fraction of the gain, so a heading the rotors cannot follow (weak yaw authority at
    /// low thrust) does not tilt the thrust away from where the position loop needs it.
    pub yaw_weight: Option<f64>,
    /// Feed the reference's angular acceleration forward into the torque, as Lee et al.'s
    /// controller does (`J (Rᵀ R_d Ω̇_d − Ω × Rᵀ R_d Ω_d)`; Ω̇_d by differencing the reference
    /// rates over one step). Without it the rate loop lags every change of rate, which at
    /// 8 rad/s roll rates costs several degrees of tilt.
    pub angular_acc_feedforward: bool,
    /// Take that feed-forward from the reference `motor_tau` ahead, so the rotors' first-order
    /// lag delivers the torque when the reference needs it (lead compensation of a known
    /// actuator lag; the feedback terms are not advanced). Without it every flip's onset
    /// costs about `motor_tau · Δω` of attitude (8 rad/s × 20 ms ≈ 9°).
    pub feedforward_lead: bool,
}

impl Default for SimSettings {
    fn default() -> Self {
        SimSettings::DEFAULT
    }
}

impl SimSettings {
    /// The default settings (a `const`, for settings made from them at compile time).
    pub const DEFAULT: SimSettings = SimSettings {
        dt: 5e-4,
        k_p: 16.0,
        k_v: 8.0,
        k_r: 12.0,
        k_omega: 60.0,
        motor_tau: 0.02,
        rate_limit_factor: 2.0,
        thrust_headroom: 1.25,
        record_every: 20,
        yaw_weight: Some(0.4),
        angular_acc_feedforward: true,
        feedforward_lead: true,
    };

    /// Checks the numbers a settings file can get wrong: the first invalid field, by name, with
    /// what was expected.
    pub fn validate(&self) -> Result<(), crate::optim::file::FieldError> {
        let bad = |field: &str, expected: &str, got: String| {
            Err(crate::optim::file::FieldError { field: field.into(), expected: expected.into(), got })
        };
        if !(self.dt.is_finite() && (1e-5..=0.01).contains(&self.dt)) {
            return bad("dt", "a step in [1e-5, 0.01] s", self.dt.to_string());
        }
        for (field, v) in [("k_p", self.k_p), ("k_v", self.k_v), ("k_r", self.k_r), ("k_omega", self.k_omega)] {
            if !(v.is_finite() && v > 0.0 && v <= 1e4) {
                return bad(field, "a gain in (0, 1e4]", v.to_string());
            }
        }
        if !(self.motor_tau.is_finite() && (0.0..=1.0).contains(&self.motor_tau)) {
            return bad("motor_tau", "a time constant in [0, 1] s", self.motor_tau.to_string());
        }
        for (field, v) in [("rate_limit_factor", self.rate_limit_factor), ("thrust_headroom", self.thrust_headroom)] {
            if !(v.is_finite() && (1.0..=100.0).contains(&v)) {
                return bad(field, "a factor in [1, 100]", v.to_string());
            }
        }
        if self.record_every == 0 {
            return bad("record_every", "a number of steps >= 1", "0".into());
        }
        if let Some(w) = self.yaw_weight
            && !(w.is_finite() && (0.0..=1.0).contains(&w))
        {
            return bad("yaw_weight", "null or a weight in [0, 1]", w.to_string());
        }
        Ok(())
    }
}

/// One recorded instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimSample {
    /// Time (s).
    pub t: f64,
    /// Position (m).
    pub pos: [f64; 3],
    /// Position error (m).
    pub pos_error: f64,
    /// Attitude error: angle between the flown and the reference attitude (deg).
    pub att_error_deg: f64,
    /// Tilt error: angle between the flown and the reference thrust direction (deg).
    pub tilt_error_deg: f64,
    /// Thrust reaching the body (m/s²).
    pub thrust: f64,
    /// Body rates (rad/s).
    pub omega: [f64; 3],
}

/// A simulated flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimResult {
    /// Largest position error (m).
    pub max_pos_error: f64,
    /// Largest attitude error (deg).
    pub max_att_error_deg: f64,
    /// Largest tilt (thrust-direction) error (deg).
    pub max_tilt_error_deg: f64,
    /// RMS position error (m).
    pub rms_pos_error: f64,
    /// Samples over time.
    pub samples: Vec<SimSample>,
}

/// The largest recorded tracking errors over a time span, each with when it occurs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// Largest attitude error (deg) and its time (s).
    pub attitude: (f64, f64),
    /// Largest position error (m) and its time (s).
    pub position: (f64, f64),
}

impl SimResult {
    /// The largest attitude and position errors among the samples recorded within `[t0, t1]`
    /// (`None` if none was).
    pub fn tracking_between(&self, t0: f64, t1: f64) -> Option<Tracking> {
        let mut out: Option<Tracking> = None;
        for s in self.samples.iter().filter(|s| s.t >= t0 - 1e-9 && s.t <= t1 + 1e-9) {
            let o = out.get_or_insert(Tracking { attitude: (s.att_error_deg, s.t), position: (s.pos_error, s.t) });
            if s.att_error_deg > o.attitude.0 {
                o.attitude = (s.att_error_deg, s.t);
            }
            if s.pos_error > o.position.0 {
                o.position = (s.pos_error, s.t);
            }
        }
        out
    }
}

fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// The rotation vector (body frame) that takes `rot` to `r_des`, tilt first: the shortest
/// turn of the body z-axis onto the desired one, plus `yaw_weight` times the remaining turn
/// about z.
fn tilt_first_correction(rot: &Matrix3<f64>, r_des: &Matrix3<f64>, yaw_weight: f64) -> Vector3<f64> {
    let zd = rot.transpose() * r_des.column(2);
    let axis = Vector3::z().cross(&zd);
    let angle = angle_between(&Vector3::z(), &zd);
    let tilt = if axis.norm() > 1e-9 {
        axis.normalize() * angle
    } else if zd.z < 0.0 {
        // Exactly upside down: any horizontal axis.
        Vector3::x() * std::f64::consts::PI
    } else {
        Vector3::zeros()
    };
    let reduced = rot * Rotation3::new(tilt).into_inner();
    let rel = reduced.transpose() * r_des;
    let yaw = rel[(1, 0)].atan2(rel[(0, 0)]);
    tilt + Vector3::z() * (yaw_weight * yaw)
}

/// A reference the controller follows at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Position, velocity, acceleration (m, m/s, m/s²).
    pub pos: Vector3<f64>,
    /// Velocity.
    pub vel: Vector3<f64>,
    /// Acceleration.
    pub acc: Vector3<f64>,
    /// Reference attitude (its x axis sets the heading).
    pub rot: Matrix3<f64>,
    /// Feed-forward body rates (rad/s).
    pub omega: Vector3<f64>,
}

/// Flies `reference(t)` for `duration` seconds from the reference's initial state.
pub fn fly(
    quad: &Quadrotor,
    s: &SimSettings,
    duration: f64,
    mut reference: impl FnMut(f64) -> Option<Reference>,
) -> Option<SimResult> {
    let g = Vector3::new(0.0, 0.0, quad.gravity);
    let j = Matrix3::from_diagonal(&Vector3::from(quad.inertia));
    let r0 = reference(0.0)?;
    let (mut p, mut v, mut rot, mut w) = (r0.pos, r0.vel, r0.rot, r0.omega);
    let headroom = s.thrust_headroom.max(1.0);
    let (f_lo, f_hi) = (quad.thrust_min / headroom, quad.thrust_max * headroom);
    let mut thrust = (r0.acc + g).norm().clamp(f_lo, f_hi);
    let mut torque = Vector3::zeros();
    let steps = (duration / s.dt).ceil() as usize;
    let mut samples = Vec::with_capacity(steps / s.record_every.max(1) + 2);
    let (mut max_p, mut max_a, mut max_t, mut sum_p2, mut n) = (0f64, 0f64, 0f64, 0f64, 0usize);
    let lag = (s.dt / s.motor_tau.max(s.dt)).min(1.0);
    let mut prev_ref_omega: Option<Vector3<f64>> = None;
    for k in 0..=steps {
        let t = (k as f64 * s.dt).min(duration);
        let r = reference(t)?;
        // Outer loop: desired force (mass-normalized) and attitude.
        let ep = p - r.pos;
        let ev = v - r.vel;
        let f_des = r.acc + g - s.k_p * ep - s.k_v * ev;
        let b3 = f_des.try_normalize(1e-9).unwrap_or_else(|| r.rot.column(2).into_owned());
        let b1c = r.rot.column(0).into_owned();
        let b2 = b3.cross(&b1c).try_normalize(1e-9).unwrap_or_else(|| r.rot.column(1).into_owned());
        let r_des = Matrix3::from_columns(&[b2.cross(&b3), b2, b3]);
        let thrust_cmd = f_des.dot(&rot.column(2).into_owned()).clamp(f_lo, f_hi);
        // A state or reference gone non-finite: the flight has diverged.
        if !thrust_cmd.is_finite() {
            return None;
        }
        // Feed-forward rates of the reference, seen from the flown attitude.
        let ff = rot.transpose() * r.rot * r.omega;
        let mut w_cmd = match s.yaw_weight {
            None => ff - s.k_r * 0.5 * vee(&(r_des.transpose() * rot - rot.transpose() * r_des)),
            Some(yw) => ff + s.k_r * tilt_first_correction(&rot, &r_des, yw),
        };
        let (wxy_max, wz_max) = (quad.omega_xy_max * s.rate_limit_factor, quad.omega_z_max * s.rate_limit_factor);
        let xy = w_cmd.xy().norm();
        if xy > wxy_max {
            let k = wxy_max / xy;
            w_cmd.x *= k;
            w_cmd.y *= k;
        }
        w_cmd.z = w_cmd.z.clamp(-wz_max, wz_max);
        // Inner loop (with the reference's angular acceleration fed forward) and rotor limits.
        let lead = if s.angular_acc_feedforward && s.feedforward_lead && s.motor_tau > 0.0 {
            Some(reference((t + s.motor_tau).min(duration))?)
        } else {
            None
        };
        let (ff_rot, ff_omega) = lead.as_ref().map_or((r.rot, r.omega), |l| (l.rot, l.omega));
        let alpha_ff = match prev_ref_omega {
            Some(prev) if s.angular_acc_feedforward && k > 0 => {
                rot.transpose() * ff_rot * ((ff_omega - prev) / s.dt) - w.cross(&(rot.transpose() * ff_rot * ff_omega))
            }
            _ => Vector3::zeros(),
        };
        prev_ref_omega = Some(ff_omega);
        let mut tau_cmd = j * (s.k_omega * (w_cmd - w) + alpha_ff) + w.cross(&(j * w));
        let margin = thrust_cmd.min(f_hi - thrust_cmd).max(0.0) * quad.mass;
        let lim_xy = quad.arm_length * margin * std::f64::consts::SQRT_2;
        let xy = tau_cmd.xy().norm();
        if xy > lim_xy {
            let k = lim_xy / xy;
            tau_cmd.x *= k;
            tau_cmd.y *= k;
        }
        let lim_z = quad.torque_ratio * thrust_cmd * quad.mass;
        tau_cmd.z = tau_cmd.z.clamp(-lim_z, lim_z);
        thrust += lag * (thrust_cmd - thrust);
        torque += lag * (tau_cmd - torque);
        // Record.
        let pe = ep.norm();
        let ae = rotation_angle(&rot, &r.rot).to_degrees();
        let te = angle_between(&rot.column(2).into_owned(), &r.rot.column(2).into_owned()).to_degrees();
        max_p = max_p.max(pe);
        max_a = max_a.max(ae);
        max_t = max_t.max(te);
        sum_p2 += pe * pe;
        n += 1;
        if k % s.record_every.max(1) == 0 || k == steps {
            samples.push(SimSample {
                t,
                pos: p.into(),
                pos_error: pe,
                att_error_deg: ae,
                tilt_error_deg: te,
                thrust,
                omega: w.into(),
            });
        }
        if k == steps {
            break;
        }
        // Integrate.
        let wdot = j.try_inverse()? * (torque - w.cross(&(j * w)));
        w += wdot * s.dt;
        let a = thrust * rot.column(2).into_owned() - g;
        v += a * s.dt;
        p += v * s.dt;
        rot *= Rotation3::new(w * s.dt).into_inner();
        // Re-orthonormalize against drift (Gram–Schmidt on z, then x).
        let z = rot.column(2).normalize();
        let x = (rot.column(0) - z * z.dot(&rot.column(0))).normalize();
        rot = Matrix3::from_columns(&[x, z.cross(&x), z]);
        if !(p.iter().chain(v.iter()).chain(w.iter()).all(|x| x.is_finite())) {
            return None;
        }
    }
    Some(SimResult {
        max_pos_error: max_p,
        max_att_error_deg: max_a,
        max_tilt_error_deg: max_t,
        rms_pos_error: (sum_p2 / n.max(1) as f64).sqrt(),
        samples,
    })
}

/// Flies a trajectory: its flat outputs are the references. `None` if the flatness map is
/// singular somewhere along it or the flight diverges.
pub fn fly_trajectory(quad: &Quadrotor, traj: &Trajectory, s: &SimSettings) -> Option<SimResult> {
    let mut track = crate::minco::AttitudeTrack::new(traj, quad);
    fly(quad, s, traj.duration(), |t| {
        let st = traj.state(t);
        let fo = track.flat_output(t)?;
        Some(Reference { pos: st.pos, vel: st.vel, acc: st.acc, rot: fo.rotation, omega: fo.omega })
    })
}

/// Flies dense frames directly, without post-processing: positions interpolated by a cubic
/// Hermite (Catmull–Rom) spline whose derivatives give the velocity and acceleration, the
/// attitude interpolated between frames (geodesic), and the feed-forward body rates from
/// consecutive frames' relative rotation. This is what a drone would get if the model's
/// output were sent to it as is.
pub fn fly_frames(
    quad: &Quadrotor,
    s: &SimSettings,
    dt: f64,
    pos: &[Vector3<f64>],
    rot: &[Matrix3<f64>],
) -> Option<SimResult> {
    let n = pos.len().min(rot.len());
    if n < 2 || dt.is_nan() || dt <= 0.0 {
        return None;
    }
    // Central differences inside, second-order one-sided ones at the ends.
    let tangent = |k: usize| {
        if n < 3 {
            (pos[1] - pos[0]) / dt
        } else if k == 0 {
            (pos[1] * 4.0 - pos[0] * 3.0 - pos[2]) / (2.0 * dt)
        } else if k == n - 1 {
            (pos[n - 1] * 3.0 - pos[n - 2] * 4.0 + pos[n - 3]) / (2.0 * dt)
        } else {
            (pos[k + 1] - pos[k - 1]) / (2.0 * dt)
        }
    };
    let rel_rates: Vec<Vector3<f64>> = (0..n - 1)
        .map(|k| Rotation3::from_matrix_unchecked(rot[k].transpose() * rot[k + 1]).scaled_axis() / dt)
        .collect();
    fly(quad, s, (n - 1) as f64 * dt, |t| {
        let k = ((t / dt).floor() as usize).min(n - 2);
        let u = (t / dt - k as f64).clamp(0.0, 1.0);
        let (p0, p1, m0, m1) = (pos[k], pos[k + 1], tangent(k) * dt, tangent(k + 1) * dt);
        // Cubic Hermite basis and its derivatives in u; d/dt = d/du / dt.
        let (u2, u3) = (u * u, u * u * u);
        let p =
            p0 * (2.0 * u3 - 3.0 * u2 + 1.0) + m0 * (u3 - 2.0 * u2 + u) + p1 * (-2.0 * u3 + 3.0 * u2) + m1 * (u3 - u2);
        let v = (p0 * (6.0 * u2 - 6.0 * u)
            + m0 * (3.0 * u2 - 4.0 * u + 1.0)
            + p1 * (-6.0 * u2 + 6.0 * u)
            + m1 * (3.0 * u2 - 2.0 * u))
            / dt;
        let a =
            (p0 * (12.0 * u - 6.0) + m0 * (6.0 * u - 4.0) + p1 * (-12.0 * u + 6.0) + m1 * (6.0 * u - 2.0)) / (dt * dt);
        let w = rel_rates[k];
        let r = rot[k] * Rotation3::new(w * (u * dt)).into_inner();
        Some(Reference { pos: p, vel: v, acc: a, rot: r, omega: w })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_is_tracked_exactly_and_a_step_is_recovered() {
        let quad = Quadrotor::default();
        let s = SimSettings::default();
        let hover = |_: f64| {
            Some(Reference {
                pos: Vector3::zeros(),
                vel: Vector3::zeros(),
                acc: Vector3::zeros(),
                rot: Matrix3::identity(),
                omega: Vector3::zeros(),
            })
        };
        let r = fly(&quad, &s, 2.0, hover).unwrap();
        assert!(r.max_pos_error < 1e-9 && r.max_att_error_deg < 1e-6, "{} {}", r.max_pos_error, r.max_att_error_deg);
        // Reference 0.5 m to the side from t = 0.01 s: the error decays.
        let step = |t: f64| {
            Some(Reference {
                pos: Vector3::new(if t > 0.01 { 0.5 } else { 0.0 }, 0.0, 0.0),
                vel: Vector3::zeros(),
                acc: Vector3::zeros(),
                rot: Matrix3::identity(),
                omega: Vector3::zeros(),
            })
        };
        let r = fly(&quad, &s, 4.0, step).unwrap();
        assert!(r.max_pos_error > 0.49);
        assert!(r.samples.last().unwrap().pos_error < 0.01, "{:?}", r.samples.last());
    }

    #[test]
    fn frames_of_a_smooth_flight_are_tracked_when_flown_directly() {
        // A slow horizontal circle (radius 2 m, 4 s per turn) sampled at 0.1 s with the attitude
        // that flies it: the frame reference must be close to the truth.
        let quad = Quadrotor::default();
        let (r, w) = (2.0, std::f64::consts::TAU / 4.0);
        let g = Vector3::new(0.0, 0.0, quad.gravity);
        let (mut pos, mut rot) = (Vec::new(), Vec::new());
        for k in 0..81 {
            let t = k as f64 * 0.1;
            pos.push(Vector3::new(r * (w * t).cos(), r * (w * t).sin(), 1.0));
            let acc = -Vector3::new(r * (w * t).cos(), r * (w * t).sin(), 0.0) * w * w;
            let z = (acc + g).normalize();
            let xc = Vector3::new(-(w * t).sin(), (w * t).cos(), 0.0);
            let y = z.cross(&xc).normalize();
            rot.push(Matrix3::from_columns(&[y.cross(&z), y, z]));
        }
        let res = fly_frames(&quad, &SimSettings::default(), 0.1, &pos, &rot).unwrap();
        assert!(
            res.max_pos_error < 0.05 && res.max_att_error_deg < 5.0,
            "{} m, {}°",
            res.max_pos_error,
            res.max_att_error_deg
        );
    }

    #[test]
    fn the_feedforward_lead_removes_the_motor_lag_at_a_loops_onset() {
        // The optimized power loop of the examples, flown with the lead and without: the lead
        // must cut the attitude error (measured: 8.1° → 7.4°; on the post-processing
        // experiment's 76 cases the median 4.0° → 3.6°), and both must stay on the path.
        let problem: crate::optim::Problem = crate::io::read_json(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/problems/power_loop.json"),
        )
        .unwrap();
        let traj = crate::optim::solve(&problem).unwrap().trajectory;
        let with = fly_trajectory(&problem.vehicle, &traj, &SimSettings::default()).unwrap();
        let without =
            fly_trajectory(&problem.vehicle, &traj, &SimSettings { feedforward_lead: false, ..SimSettings::default() })
                .unwrap();
        assert!(
            with.max_att_error_deg < 0.95 * without.max_att_error_deg,
            "with {}°, without {}°",
            with.max_att_error_deg,
            without.max_att_error_deg
        );
        assert!(
            with.max_pos_error < 0.1 && without.max_pos_error < 0.1,
            "{} {}",
            with.max_pos_error,
            without.max_pos_error
        );
    }

    #[test]
    fn tilt_first_error_turns_the_thrust_axis_fully_and_the_heading_by_its_weight() {
        let rot = Rotation3::from_euler_angles(0.3, -0.2, 1.0).into_inner();
        let roll = rot * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.1).into_inner();
        let c = tilt_first_correction(&rot, &roll, 0.4);
        assert!((c - Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-9, "{c}");
        let yaw = rot * Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3).into_inner();
        let c = tilt_first_correction(&rot, &yaw, 0.4);
        assert!((c - Vector3::new(0.0, 0.0, 0.12)).norm() < 1e-9, "{c}");
        // Both: applying the tilt part and then the full yaw part reaches the target.
        let both = rot
            * Rotation3::from_axis_angle(&Vector3::y_axis(), 0.7).into_inner()
            * Rotation3::from_axis_angle(&Vector3::z_axis(), -0.5).into_inner();
        let c = tilt_first_correction(&rot, &both, 1.0);
        let tilt = Vector3::new(c.x, c.y, 0.0);
        let reached =
            rot * Rotation3::new(tilt).into_inner() * Rotation3::from_axis_angle(&Vector3::z_axis(), c.z).into_inner();
        assert!((reached - both).norm() < 1e-9);
    }
}
