//! The optimization problem as a file: start and end states, waypoints with optional key
//! body-z attitudes, initial times and position tolerances, optional corridor polytopes, the
//! vehicle and the optimizer settings. Validation names the offending field.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::base::{Aabb, BoundaryState, Polytope};
use crate::flight::Quadrotor;

/// Makes an end's derivatives decision variables tied to their given values by
/// `w_vel |v − v̂|² + w_acc |a − â|² + w_jerk |j − ĵ|²`: for ends known only roughly (estimated
/// from noisy frames), where holding them exactly can make the problem infeasible.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SoftEnd {
    /// Weight on the velocity's departure (per (m/s)²).
    pub vel: f64,
    /// Weight on the acceleration's departure (per (m/s²)²).
    pub acc: f64,
    /// Weight on the jerk's departure (per (m/s³)²; order 4 only).
    pub jerk: f64,
}

/// A point the trajectory passes through at a piece boundary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Position (m). Inner waypoints are optimization variables initialized here.
    pub pos: [f64; 3],
    /// Key body-z (thrust) direction at this waypoint's time: the reference of the paper's
    /// attitude-alignment cost `L_att`. Need not be normalized.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_z: Option<[f64; 3]>,
    /// Initial duration (s) of the piece that ends here; estimated from distance if absent.
    /// Not allowed on the first waypoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    /// If set, the optimized waypoint must stay within this distance (m) of `pos`; otherwise it
    /// moves freely (within its corridor, if any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Yaw reference (rad) at this waypoint; the direction of travel there if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<f64>,
}

/// Weights, tolerances and stopping rules of the optimizer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Settings {
    /// MINCO order: 3 (minimum jerk) or 4 (minimum snap).
    pub order: usize,
    /// Weight of the control energy `L_s`.
    pub weight_energy: f64,
    /// Weight ρ of the total time `L_T = ρ Σ T`.
    pub weight_time: f64,
    /// Weight of the paper's attitude-alignment cost `L_att = Σ (1 − cos ∠(f_t, z_ref))`.
    pub weight_attitude: f64,
    /// Penalty weight on keyframe attitude errors beyond `attitude_funnel_deg`.
    pub chi_attitude: f64,
    /// Keyframe attitude error (deg) beyond which the penalty acts.
    pub attitude_funnel_deg: f64,
    /// Penalty weight of corridor violation.
    pub chi_corridor: f64,
    /// Penalty weight of speed violation.
    pub chi_speed: f64,
    /// Penalty weight of thrust violation.
    pub chi_thrust: f64,
    /// Penalty weight of roll/pitch rate violation.
    pub chi_omega_xy: f64,
    /// Penalty weight of yaw rate violation.
    pub chi_omega_z: f64,
    /// Penalty weight of waypoints leaving their radius.
    pub chi_waypoint: f64,
    /// Penalty weight of yaw acceleration beyond what the rotors' drag torque gives
    /// (`yaw_acc_share · κ · thrust · mass / J_z`); 0 (the default) leaves it unconstrained
    /// and unchecked. A heading that follows the velocity can ask for more yaw acceleration
    /// than drag torque allows, most at the low thrust of inverted flight; then the airframe
    /// tracks the thrust axis but not the heading.
    pub chi_yaw_acc: f64,
    /// Share of the yaw torque authority the plan may use (the rest is left to feedback).
    pub yaw_acc_share: f64,
    /// Penalty weight of roll/pitch torque beyond what the rotors leave
    /// (`constraints::rotor_authority`; the post-check checks every rotor within `[0, max]`).
    pub chi_rotor: f64,
    /// Share of the rotors' room (`min(m f/4, u_max − m f/4)` per rotor) the roll/pitch torque
    /// may use; the rest is left to the yaw and gyroscopic torques and to feedback.
    pub rotor_share: f64,
    /// Smoothing width μ of the smoothed-L1 penalties.
    pub smoothing: f64,
    /// Target spacing (s) of quadrature nodes; each piece gets at least `min_quadrature`.
    pub quadrature_dt: f64,
    /// Minimum quadrature intervals per piece.
    pub min_quadrature: usize,
    /// Shortest piece duration (s); shorter ones are a barrier (infinite cost), so a piece
    /// cannot collapse to cheat the time-integrated penalties.
    pub min_piece_time: f64,
    /// Iterations of the seeding stage, which pulls the thrust *vector* at each keyframe towards
    /// `(thrust_min + thrust_max)/2 · z_ref` with energy and time only (0 skips it). Unlike the
    /// angle, this has a gradient when the thrust points opposite to the key (a straight
    /// initial path under an inverted key), where `L_att` is stationary.
    pub seed_iterations: usize,
    /// Weight of the seeding stage's thrust-vector term.
    pub weight_seed: f64,
    /// Solve hierarchically (stage 1 with the yaw-rate limit relaxed, stage 2 with all).
    pub hierarchical: bool,
    /// How stage 1 relaxes the yaw-rate limit: `null` (the default, infinite) removes it as the
    /// paper does; a number ≥ 1 instead loosens it to that multiple of `omega_z_max`. Every
    /// heading construction has a singular set (hairy-ball theorem); with no yaw-rate term,
    /// stage 1 may cross it, where the heading flips by π, and stage 2 cannot undo a flip by
    /// small moves. With this crate's heading the maneuvers avoid that set and removal does best
    /// (BENCHMARKS.md); a loosened limit is the safer choice for a heading that does not.
    #[serde(with = "finite_or_null")]
    pub relaxed_omega_z_factor: f64,
    /// Retries after a failed post-check (each raises the weights of what failed ×10).
    pub max_retries: usize,
    /// Post-check sampling period (s).
    pub check_dt: f64,
    /// Relative tolerance on speed, thrust and body-rate limits in the post-check.
    pub limit_tolerance: f64,
    /// Allowed corridor violation (m) in the post-check.
    pub corridor_tolerance: f64,
    /// Allowed keyframe attitude error (deg) in the post-check.
    pub attitude_tolerance_deg: f64,
    /// L-BFGS iteration limit per stage.
    pub max_iterations: usize,
    /// L-BFGS relative cost decrease to stop.
    pub rel_cost_tol: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            order: 4,
            weight_energy: 1.0,
            weight_time: 500.0,
            weight_attitude: 1e3,
            chi_attitude: 1e5,
            attitude_funnel_deg: 8.0,
            chi_corridor: 1e5,
            chi_speed: 1e4,
            chi_thrust: 1e4,
            chi_omega_xy: 1e4,
            chi_omega_z: 1e4,
            chi_waypoint: 1e5,
            chi_yaw_acc: 0.0,
            yaw_acc_share: 0.5,
            chi_rotor: 1e4,
            rotor_share: 0.8,
            smoothing: 1e-2,
            quadrature_dt: 0.02,
            min_quadrature: 8,
            min_piece_time: 0.05,
            seed_iterations: 200,
            weight_seed: 100.0,
            hierarchical: true,
            relaxed_omega_z_factor: f64::INFINITY,
            max_retries: 3,
            check_dt: 0.01,
            limit_tolerance: 0.05,
            corridor_tolerance: 0.05,
            attitude_tolerance_deg: 15.0,
            max_iterations: 3000,
            rel_cost_tol: 1e-7,
        }
    }
}

/// Serde for a factor where `null` means infinity (JSON has no infinite numbers).
mod finite_or_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() { s.serialize_f64(*v) } else { s.serialize_none() }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

/// A spatial-temporal optimization problem.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Problem {
    /// Free text for people reading the file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// Vehicle and limits (defaults if absent).
    #[serde(default)]
    pub vehicle: Quadrotor,
    /// Derivatives at the start (rest if absent).
    #[serde(default)]
    pub start: BoundaryState,
    /// Derivatives at the end (rest if absent).
    #[serde(default)]
    pub end: BoundaryState,
    /// If set, the start's derivatives may move from `start` at this cost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soft_start: Option<SoftEnd>,
    /// If set, the end's derivatives may move from `end` at this cost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soft_end: Option<SoftEnd>,
    /// At least two: the first is the start position, the last the end position.
    pub waypoints: Vec<Waypoint>,
    /// Either empty (open space) or one polytope per piece (`waypoints.len() − 1`).
    #[serde(default)]
    pub polytopes: Vec<Polytope>,
    /// A box the whole trajectory must stay in, in addition to the per-piece polytopes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<Aabb>,
    /// A constant yaw reference ψ (rad) for the whole trajectory; if absent, the reference at
    /// each waypoint is its own `yaw` or else the direction of travel there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<f64>,
    /// Optimizer settings (defaults if absent).
    #[serde(default)]
    pub settings: Settings,
}

/// A problem field with an invalid value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: expected {expected}, got {got}")]
pub struct ProblemError {
    /// Path of the field, e.g. `waypoints[2].time`.
    pub field: String,
    /// What was expected.
    pub expected: String,
    /// What was found.
    pub got: String,
}

fn err(field: impl Into<String>, expected: impl Into<String>, got: impl std::fmt::Display) -> ProblemError {
    ProblemError { field: field.into(), expected: expected.into(), got: got.to_string() }
}

fn finite3(field: String, v: &[f64; 3]) -> Result<(), ProblemError> {
    if v.iter().all(|x| x.is_finite()) { Ok(()) } else { Err(err(field, "three finite numbers", format!("{v:?}"))) }
}

/// The most quadrature nodes (and post-check samples) a problem's first flight may ask for:
/// the shipped problems use about a thousand; an hour's flight at the defaults 180,000 nodes and
/// 360,000 samples.
pub const MAX_QUADRATURE_NODES: usize = 1 << 22;

impl Problem {
    /// Number of pieces (`waypoints − 1`).
    pub fn pieces(&self) -> usize {
        self.waypoints.len().saturating_sub(1)
    }

    /// Checks every field and the consistency between them; the first problem is reported by
    /// field path.
    pub fn validate(&self) -> Result<(), ProblemError> {
        self.vehicle.validate().map_err(|e| err(format!("vehicle.{}", e.field), e.expected, e.value))?;
        let st = &self.settings;
        if st.order != 3 && st.order != 4 {
            return Err(err("settings.order", "3 or 4", st.order));
        }
        let positive: [(&str, f64); 15] = [
            ("weight_energy", st.weight_energy),
            ("weight_time", st.weight_time),
            ("chi_attitude", st.chi_attitude),
            ("chi_corridor", st.chi_corridor),
            ("chi_speed", st.chi_speed),
            ("chi_thrust", st.chi_thrust),
            ("chi_omega_xy", st.chi_omega_xy),
            ("chi_omega_z", st.chi_omega_z),
            ("chi_waypoint", st.chi_waypoint),
            ("smoothing", st.smoothing),
            ("quadrature_dt", st.quadrature_dt),
            ("check_dt", st.check_dt),
            ("rel_cost_tol", st.rel_cost_tol),
            ("min_piece_time", st.min_piece_time),
            ("weight_seed", st.weight_seed),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(format!("settings.{name}"), "a finite number > 0", v));
            }
        }
        if !(st.chi_yaw_acc.is_finite() && st.chi_yaw_acc >= 0.0) {
            return Err(err("settings.chi_yaw_acc", "a finite number >= 0", st.chi_yaw_acc));
        }
        if !(st.chi_rotor.is_finite() && st.chi_rotor >= 0.0) {
            return Err(err("settings.chi_rotor", "a finite number >= 0", st.chi_rotor));
        }
        if !(st.rotor_share.is_finite() && st.rotor_share > 0.0 && st.rotor_share <= 1.0) {
            return Err(err("settings.rotor_share", "a number in (0, 1]", st.rotor_share));
        }
        if !(st.yaw_acc_share.is_finite() && st.yaw_acc_share > 0.0) {
            return Err(err("settings.yaw_acc_share", "a finite number > 0", st.yaw_acc_share));
        }
        let non_negative: [(&str, f64); 5] = [
            ("weight_attitude", st.weight_attitude),
            ("attitude_funnel_deg", st.attitude_funnel_deg),
            ("limit_tolerance", st.limit_tolerance),
            ("corridor_tolerance", st.corridor_tolerance),
            ("attitude_tolerance_deg", st.attitude_tolerance_deg),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(err(format!("settings.{name}"), "a finite number >= 0", v));
            }
        }
        for (name, soft) in [("soft_start", &self.soft_start), ("soft_end", &self.soft_end)] {
            if let Some(w) = soft {
                for (f, v) in [("vel", w.vel), ("acc", w.acc), ("jerk", w.jerk)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(err(format!("{name}.{f}"), "a finite weight > 0", v));
                    }
                }
            }
        }
        if st.relaxed_omega_z_factor.is_nan() || st.relaxed_omega_z_factor < 1.0 {
            return Err(err(
                "settings.relaxed_omega_z_factor",
                "a number >= 1, or null (no limit in stage 1)",
                st.relaxed_omega_z_factor,
            ));
        }
        if st.min_quadrature == 0 {
            return Err(err("settings.min_quadrature", "an integer >= 1", 0));
        }
        if self.waypoints.len() < 2 {
            return Err(err(
                "waypoints",
                "at least two waypoints (the first is the start, the last the end)",
                format!("{} waypoint(s)", self.waypoints.len()),
            ));
        }
        if let Some(y) = self.yaw
            && !y.is_finite()
        {
            return Err(err("yaw", "a finite angle in radians", y));
        }
        for (name, s) in [("start", &self.start), ("end", &self.end)] {
            finite3(format!("{name}.vel"), &s.vel)?;
            finite3(format!("{name}.acc"), &s.acc)?;
            finite3(format!("{name}.jerk"), &s.jerk)?;
            let v = Vector3::from(s.vel).norm();
            if v > self.vehicle.v_max {
                return Err(err(
                    format!("{name}.vel"),
                    format!("a speed within v_max = {} m/s", self.vehicle.v_max),
                    format!("{v:.3} m/s"),
                ));
            }
            let f = (Vector3::from(s.acc) + Vector3::new(0.0, 0.0, self.vehicle.gravity)).norm();
            if f > self.vehicle.thrust_max || f < self.vehicle.thrust_min {
                return Err(err(
                    format!("{name}.acc"),
                    format!(
                        "an acceleration whose thrust lies in [{}, {}] m/s²",
                        self.vehicle.thrust_min, self.vehicle.thrust_max
                    ),
                    format!("thrust {f:.3} m/s²"),
                ));
            }
        }
        let last = self.waypoints.len() - 1;
        for (i, w) in self.waypoints.iter().enumerate() {
            finite3(format!("waypoints[{i}].pos"), &w.pos)?;
            if let Some(z) = &w.body_z {
                finite3(format!("waypoints[{i}].body_z"), z)?;
                let n = Vector3::from(*z).norm();
                if n <= 1e-9 {
                    return Err(err(format!("waypoints[{i}].body_z"), "a nonzero direction", format!("{z:?}")));
                }
                // At the ends the thrust direction is fixed by the boundary acceleration.
                if i == 0 || i == last {
                    let b = if i == 0 { &self.start } else { &self.end };
                    let tau = Vector3::from(b.acc) + Vector3::new(0.0, 0.0, self.vehicle.gravity);
                    let ang =
                        crate::flight::rotation::angle_between(&tau.normalize(), &(Vector3::from(*z) / n)).to_degrees();
                    if ang > st.attitude_tolerance_deg {
                        let which = if i == 0 { "start.acc" } else { "end.acc" };
                        return Err(err(
                            format!("waypoints[{i}].body_z"),
                            format!(
                                "a direction within {}° of the thrust fixed by `{which}`",
                                st.attitude_tolerance_deg
                            ),
                            format!("{ang:.1}° away"),
                        ));
                    }
                }
            }
            match (i, w.time) {
                (0, Some(t)) => {
                    return Err(err(
                        "waypoints[0].time",
                        "no time on the first waypoint (times are per piece, on the waypoint that ends it)",
                        t,
                    ));
                }
                (_, Some(t)) if !(t.is_finite() && t > 0.0) => {
                    return Err(err(format!("waypoints[{i}].time"), "a finite duration > 0 s", t));
                }
                (_, Some(t)) if t < st.min_piece_time => {
                    return Err(err(
                        format!("waypoints[{i}].time"),
                        format!("a duration >= settings.min_piece_time = {} s", st.min_piece_time),
                        t,
                    ));
                }
                _ => {}
            }
            if let Some(y) = w.yaw
                && !y.is_finite()
            {
                return Err(err(format!("waypoints[{i}].yaw"), "a finite angle in radians", y));
            }
            if let Some(r) = w.radius
                && !(r.is_finite() && r >= 0.0)
            {
                return Err(err(format!("waypoints[{i}].radius"), "a finite distance >= 0 m", r));
            }
            if i > 0 {
                let d = (Vector3::from(w.pos) - Vector3::from(self.waypoints[i - 1].pos)).norm();
                if d < 1e-6 && w.time.is_none() {
                    return Err(err(
                        format!("waypoints[{i}]"),
                        "a position apart from the previous waypoint, or an explicit `time`",
                        "the same position",
                    ));
                }
            }
        }
        // The work a problem asks for is bounded before any is done: its first flight (the
        // given times, or the distance at half the top speed) at most an hour, and the cost's
        // quadrature and the post-check's samples over it within a few million.
        let first_flight: f64 = (1..self.waypoints.len())
            .map(|i| {
                let w = &self.waypoints[i];
                let d = (Vector3::from(w.pos) - Vector3::from(self.waypoints[i - 1].pos)).norm();
                w.time.unwrap_or(d / (0.5 * self.vehicle.v_max)).max(2.0 * st.min_piece_time)
            })
            .sum();
        if !first_flight.is_finite() || first_flight > super::file::MAX_DURATION {
            return Err(err(
                "waypoints",
                format!(
                    "a flight of at most {} s (its times, or its distances at half of v_max; split a longer one)",
                    super::file::MAX_DURATION
                ),
                format!("{first_flight:.0} s"),
            ));
        }
        let nodes = first_flight / st.quadrature_dt + (self.pieces() as f64) * st.min_quadrature as f64;
        if !nodes.is_finite() || nodes > MAX_QUADRATURE_NODES as f64 {
            return Err(err(
                "settings.quadrature_dt",
                format!(
                    "a spacing that gives at most {MAX_QUADRATURE_NODES} quadrature nodes over the flight (with min_quadrature per piece)"
                ),
                format!("{nodes:.3e} nodes"),
            ));
        }
        if first_flight / st.check_dt > MAX_QUADRATURE_NODES as f64 {
            return Err(err(
                "settings.check_dt",
                format!("a step that gives at most {MAX_QUADRATURE_NODES} post-check samples over the flight"),
                format!("{:.3e} samples", first_flight / st.check_dt),
            ));
        }
        if let Some(b) = &self.bounds {
            finite3("bounds.min".into(), &b.min)?;
            finite3("bounds.max".into(), &b.max)?;
            for k in 0..3 {
                if b.min[k] >= b.max[k] {
                    return Err(err(
                        format!("bounds.min[{k}]"),
                        "less than bounds.max",
                        format!("{} >= {}", b.min[k], b.max[k]),
                    ));
                }
            }
            let poly = b.polytope();
            for (i, w) in self.waypoints.iter().enumerate() {
                let v = poly.violation(&Vector3::from(w.pos));
                if v > st.corridor_tolerance {
                    return Err(err(
                        format!("waypoints[{i}].pos"),
                        "a position inside `bounds`",
                        format!("{v:.3} m outside"),
                    ));
                }
            }
        }
        if !self.polytopes.is_empty() {
            if self.polytopes.len() != self.pieces() {
                return Err(err(
                    "polytopes",
                    format!("none, or one per piece ({})", self.pieces()),
                    format!("{} polytopes", self.polytopes.len()),
                ));
            }
            for (k, poly) in self.polytopes.iter().enumerate() {
                if poly.a.is_empty() {
                    return Err(err(format!("polytopes[{k}].a"), "at least one face", "none"));
                }
                if poly.a.len() != poly.b.len() {
                    return Err(err(
                        format!("polytopes[{k}].b"),
                        format!("one offset per face ({})", poly.a.len()),
                        format!("{} offsets", poly.b.len()),
                    ));
                }
                for (f, a) in poly.a.iter().enumerate() {
                    finite3(format!("polytopes[{k}].a[{f}]"), a)?;
                    if Vector3::from(*a).norm() < 1e-12 {
                        return Err(err(format!("polytopes[{k}].a[{f}]"), "a nonzero face normal", format!("{a:?}")));
                    }
                    if !poly.b[f].is_finite() {
                        return Err(err(format!("polytopes[{k}].b[{f}]"), "a finite number", poly.b[f]));
                    }
                }
                // The piece's two waypoints must lie in its polytope (consecutive polytopes then
                // overlap at the shared waypoint, so the corridor is connected).
                for (end, wi) in [("start", k), ("end", k + 1)] {
                    let v = poly.violation(&Vector3::from(self.waypoints[wi].pos));
                    if v > st.corridor_tolerance {
                        return Err(err(
                            format!("polytopes[{k}]"),
                            format!("a polytope containing its piece's {end} waypoints[{wi}]"),
                            format!("that waypoint {v:.3} m outside"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}
