//! The post-check of an optimized trajectory: every limit on a dense sampling, the corridor,
//! the keyframe attitudes, and the verdict with what failed and where.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::problem::Problem;
use super::spatial_temporal::StageReport;
use crate::minco::{AttitudeTrack, Trajectory};

/// The worst violation of one constraint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// Which constraint: `speed`, `thrust`, `rotor thrust`, `omega_xy`, `omega_z`, `corridor`, `bounds`,
    /// `waypoint radius`, `keyframe attitude`, `singular attitude`, `attitude jump` or (with a
    /// venue field) `clearance`.
    pub constraint: String,
    /// The worst value found.
    pub value: f64,
    /// The limit it was checked against (tolerance included).
    pub limit: f64,
    /// Where (s from the start).
    pub t: f64,
    /// In which piece.
    pub piece: usize,
}

/// What an optimization did and how its trajectory fares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Whether the trajectory passed every check.
    pub passed: bool,
    /// Duration (s).
    pub duration: f64,
    /// Number of pieces.
    pub pieces: usize,
    /// The stages run, in order.
    pub stages: Vec<StageReport>,
    /// Retries after failed post-checks.
    pub retries: usize,
    /// Total optimization wall time (s).
    pub total_seconds: f64,
    /// Maximum speed (m/s).
    pub max_speed: f64,
    /// Minimum mass-normalized thrust (m/s²).
    pub thrust_min: f64,
    /// Maximum mass-normalized thrust (m/s²).
    pub thrust_max: f64,
    /// Maximum |(ω_x, ω_y)| (rad/s).
    pub max_omega_xy: f64,
    /// Maximum |ω_z| (rad/s).
    pub max_omega_z: f64,
    /// Worst distance outside a corridor polytope (m); ≤ 0 means inside everywhere, `None`
    /// without a corridor.
    pub corridor_violation: Option<f64>,
    /// Worst distance outside `bounds` (m); `None` without bounds.
    pub bounds_violation: Option<f64>,
    /// Largest distance (m) of a waypoint beyond its `radius` (≤ 0: all within).
    pub waypoint_excess: f64,
    /// Angle (deg) between thrust and key body-z at each waypoint that has one:
    /// `(waypoint index, angle)`.
    pub keyframe_errors_deg: Vec<(usize, f64)>,
    /// Minimum over time of body-z · e3 (below −0.95 means the trajectory really flies
    /// inverted).
    pub min_body_z: f64,
    /// Samples where the attitude was singular.
    pub singular_samples: usize,
    /// Largest attitude change between consecutive samples (rad).
    pub max_attitude_step: f64,
    /// Smallest single-rotor thrust (N) the flight asks for (Euler's equation with the body
    /// rates and angular acceleration of the flown attitude, the X frame's allocation).
    #[serde(default)]
    pub rotor_thrust_min: f64,
    /// Largest single-rotor thrust (N).
    #[serde(default)]
    pub rotor_thrust_max: f64,
    /// Largest yaw acceleration as a share of what the rotors' drag torque gives at that
    /// thrust (`κ f m / J_z`); checked against `yaw_acc_share` only when `chi_yaw_acc > 0`.
    #[serde(default)]
    pub max_yaw_acc_share: f64,
    /// The worst violation of each failed constraint.
    pub violations: Vec<Violation>,
}

/// The constraint name of the rotors' check.
pub const ROTOR_THRUST: &str = "rotor thrust";

impl Report {
    /// Whether every check but the rotors' passed: how proposals are judged (the optimizer's
    /// layouts, the expert demonstrations), whose thrust axes alone reach post-processing,
    /// which keeps the rotors.
    pub fn passed_but_rotors(&self) -> bool {
        self.violations.iter().all(|v| v.constraint == ROTOR_THRUST)
    }
}

/// Keeps, per constraint, the violation farthest from its limit (either side: thrust has a
/// lower and an upper limit).
fn keep_worst(vs: &mut Vec<Violation>, v: Violation) {
    if let Some(old) = vs.iter_mut().find(|o| o.constraint == v.constraint) {
        if (v.value - v.limit).abs() > (old.value - old.limit).abs() {
            *old = v;
        }
    } else {
        vs.push(v);
    }
}

/// Checks a trajectory against the problem's limits (with the settings' tolerances), its
/// corridor and its keyframes, sampled every `settings.check_dt`.
pub fn post_check(problem: &Problem, traj: &Trajectory) -> Report {
    let q = &problem.vehicle;
    let st = &problem.settings;
    let tol = 1.0 + st.limit_tolerance;
    let mut track = AttitudeTrack::new(traj, q);
    let bounds = problem.bounds.map(|b| b.polytope());
    let duration = traj.duration();
    let mut r = Report {
        passed: false,
        duration,
        pieces: traj.pieces.len(),
        stages: Vec::new(),
        retries: 0,
        total_seconds: 0.0,
        max_speed: 0.0,
        thrust_min: f64::INFINITY,
        thrust_max: 0.0,
        max_omega_xy: 0.0,
        max_omega_z: 0.0,
        corridor_violation: None,
        bounds_violation: None,
        waypoint_excess: f64::NEG_INFINITY,
        keyframe_errors_deg: Vec::new(),
        min_body_z: 1.0,
        singular_samples: 0,
        max_attitude_step: 0.0,
        max_yaw_acc_share: 0.0,
        rotor_thrust_min: f64::INFINITY,
        rotor_thrust_max: f64::NEG_INFINITY,
        violations: Vec::new(),
    };
    // Rotors: within [0, max], with no tolerance (a rotor cannot pull, and at low collective
    // thrust the whole range of a rotor is a fraction of a newton); the optimizer keeps a
    // margin (`Settings::rotor_share`).
    let (rotor_lo, rotor_hi) = (0.0, q.rotor_thrust_max);
    let yaw_authority = q.torque_ratio * q.mass / q.inertia[2];
    let mut prev_wz: Option<(f64, f64)> = None;
    let mut vs = Vec::new();
    let mut prev_att: Option<(nalgebra::Matrix3<f64>, f64)> = None;
    let samples: Vec<_> = track.samples(st.check_dt).collect();
    for sample in samples {
        let (t, piece, tl) = (sample.state.t, sample.piece, sample.local);
        let p = &traj.pieces[piece];
        let (pos, vel) = (sample.state.pos, sample.state.vel);
        let speed = vel.norm();
        r.max_speed = r.max_speed.max(speed);
        if speed > q.v_max * tol {
            keep_worst(&mut vs, Violation { constraint: "speed".into(), value: speed, limit: q.v_max * tol, t, piece });
        }
        if let Some(poly) = problem.polytopes.get(piece) {
            // A sample exactly on a junction belongs to both pieces: take the better polytope.
            let mut viol = poly.violation(&pos);
            if (tl - p.duration).abs() < 1e-12
                && let Some(next) = problem.polytopes.get(piece + 1)
            {
                viol = viol.min(next.violation(&pos));
            }
            r.corridor_violation = Some(r.corridor_violation.map_or(viol, |c: f64| c.max(viol)));
            if viol > st.corridor_tolerance {
                keep_worst(
                    &mut vs,
                    Violation { constraint: "corridor".into(), value: viol, limit: st.corridor_tolerance, t, piece },
                );
            }
        }
        if let Some(b) = &bounds {
            let viol = b.violation(&pos);
            r.bounds_violation = Some(r.bounds_violation.map_or(viol, |c: f64| c.max(viol)));
            if viol > st.corridor_tolerance {
                keep_worst(
                    &mut vs,
                    Violation { constraint: "bounds".into(), value: viol, limit: st.corridor_tolerance, t, piece },
                );
            }
        }
        let Some(out) = sample.flat else {
            r.singular_samples += 1;
            keep_worst(&mut vs, Violation { constraint: "singular attitude".into(), value: 1.0, limit: 0.0, t, piece });
            continue;
        };
        r.thrust_min = r.thrust_min.min(out.thrust);
        r.thrust_max = r.thrust_max.max(out.thrust);
        if out.thrust > q.thrust_max * tol {
            keep_worst(
                &mut vs,
                Violation { constraint: "thrust".into(), value: out.thrust, limit: q.thrust_max * tol, t, piece },
            );
        }
        let low = q.thrust_min * (1.0 - st.limit_tolerance);
        if out.thrust < low {
            keep_worst(&mut vs, Violation { constraint: "thrust".into(), value: out.thrust, limit: low, t, piece });
        }
        let wxy = out.omega.xy().norm();
        let wz = out.omega.z.abs();
        r.max_omega_xy = r.max_omega_xy.max(wxy);
        r.max_omega_z = r.max_omega_z.max(wz);
        if wxy > q.omega_xy_max * tol {
            keep_worst(
                &mut vs,
                Violation { constraint: "omega_xy".into(), value: wxy, limit: q.omega_xy_max * tol, t, piece },
            );
        }
        if wz > q.omega_z_max * tol {
            keep_worst(
                &mut vs,
                Violation { constraint: "omega_z".into(), value: wz, limit: q.omega_z_max * tol, t, piece },
            );
        }
        let alpha = track.angular_acceleration(t, &out);
        let u = q.rotor_thrusts_for(out.thrust, &out.omega, &alpha);
        let (u_lo, u_hi) = (u.min(), u.max());
        r.rotor_thrust_min = r.rotor_thrust_min.min(u_lo);
        r.rotor_thrust_max = r.rotor_thrust_max.max(u_hi);
        if u_lo < rotor_lo {
            keep_worst(&mut vs, Violation { constraint: ROTOR_THRUST.into(), value: u_lo, limit: rotor_lo, t, piece });
        }
        if u_hi > rotor_hi {
            keep_worst(&mut vs, Violation { constraint: ROTOR_THRUST.into(), value: u_hi, limit: rotor_hi, t, piece });
        }
        r.min_body_z = r.min_body_z.min(out.body_z().z);
        if let Some((w0, f0)) = prev_wz {
            let share = ((out.omega.z - w0) / st.check_dt).abs() / (yaw_authority * 0.5 * (f0 + out.thrust)).max(1e-9);
            r.max_yaw_acc_share = r.max_yaw_acc_share.max(share);
            if st.chi_yaw_acc > 0.0 && share > st.yaw_acc_share * tol {
                keep_worst(
                    &mut vs,
                    Violation {
                        constraint: "yaw acceleration".into(),
                        value: share,
                        limit: st.yaw_acc_share * tol,
                        t,
                        piece,
                    },
                );
            }
        }
        prev_wz = Some((out.omega.z, out.thrust));
        // Attitude continuity: between samples the attitude may turn no more than the body
        // rates allow. A heading that flips where the rates do not show it (the heading
        // construction's singular set, crossed in exactly planar motion) fails here.
        if let Some((pr, pw)) = prev_att {
            let angle = crate::flight::rotation::rotation_angle(&pr, &out.rotation);
            let allowed = out.omega.norm().max(pw) * st.check_dt * (1.0 + st.limit_tolerance) * 1.5 + 0.02;
            r.max_attitude_step = r.max_attitude_step.max(angle);
            if angle > allowed {
                keep_worst(
                    &mut vs,
                    Violation { constraint: "attitude jump".into(), value: angle, limit: allowed, t, piece },
                );
            }
        }
        prev_att = Some((out.rotation, out.omega.norm()));
    }
    // Waypoint radii and keyframes at the waypoint times.
    let mut t_acc = 0.0;
    for (i, w) in problem.waypoints.iter().enumerate() {
        if i > 0 {
            t_acc += traj.pieces.get(i - 1).map_or(0.0, |p| p.duration);
        }
        if let Some(radius) = w.radius {
            let d = (traj.eval(t_acc, 0) - Vector3::from(w.pos)).norm();
            r.waypoint_excess = r.waypoint_excess.max(d - radius);
            if d > radius + st.corridor_tolerance {
                keep_worst(
                    &mut vs,
                    Violation {
                        constraint: "waypoint radius".into(),
                        value: d,
                        limit: radius + st.corridor_tolerance,
                        t: t_acc,
                        piece: i.saturating_sub(1),
                    },
                );
            }
        }
        let Some(z) = w.body_z else { continue };
        let zr = Vector3::from(z).normalize();
        let tau = traj.eval(t_acc, 2) + Vector3::new(0.0, 0.0, q.gravity);
        let ang = crate::flight::rotation::angle_between(&tau.normalize(), &zr).to_degrees();
        r.keyframe_errors_deg.push((i, ang));
        if ang > st.attitude_tolerance_deg {
            keep_worst(
                &mut vs,
                Violation {
                    constraint: "keyframe attitude".into(),
                    value: ang,
                    limit: st.attitude_tolerance_deg,
                    t: t_acc,
                    piece: i.saturating_sub(1),
                },
            );
        }
    }
    if !r.waypoint_excess.is_finite() {
        r.waypoint_excess = 0.0;
    }
    if !r.thrust_min.is_finite() {
        r.thrust_min = 0.0;
    }
    if !r.rotor_thrust_min.is_finite() {
        (r.rotor_thrust_min, r.rotor_thrust_max) = (0.0, 0.0);
    }
    r.passed = vs.is_empty();
    r.violations = vs;
    r
}
