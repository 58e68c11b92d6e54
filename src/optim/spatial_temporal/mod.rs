//! The spatial-temporal optimizer (paper Sec. IV, eq. for `J = L_s + L_T + L_att` with `G_v`,
//! `G_ft`, `G_ω` and `G_safe`), in the MINCO formulation of GCOPTER.
//!
//! Decision variables: the durations through the time map `T = forward_t(τ)` and the inner
//! waypoints. The cost is
//!
//! * `L_s`: MINCO control energy, `L_T = ρ Σ T_i`;
//! * `L_att = w Σ_k (1 − cos ∠(f_t(T_s(k)), z_ref_k))` at every waypoint with a key body-z, plus
//!   a smoothed-L1 penalty where that angle exceeds a funnel (so the optimum really meets the
//!   keyframe, not only leans toward it);
//! * integrated smoothed-L1 penalties (trapezoid rule per piece) on speed, thrust range,
//!   roll/pitch rate, yaw rate (only in the last stage of the hierarchical solve) and corridor
//!   faces; a penalty on waypoints leaving their radius;
//! * optionally (`solve_with` a [`Clearance`]) an integrated smoothed-L1 penalty where a venue's
//!   signed distance field says the position is closer than a distance to an obstacle, for
//!   flights planned without a corridor (the editor's preview of a designer's primitive).
//!
//! Every gradient flows through the flatness map's reverse mode and MINCO's adjoint.

use std::time::Instant;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::constraints;
use super::lbfgs::{self, LbfgsParams, LbfgsStatus};
use super::penalty::{backward_t, forward_t, forward_t_grad};
use super::problem::{Problem, ProblemError, Settings};
use super::report::{Report, post_check};
use crate::base::DistanceField;
use crate::flight::{FlatnessMap, Quadrotor};
use crate::minco::{Minco, Trajectory, smoothstep};

/// What a stage optimizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    /// Energy, time, corridor and the thrust-vector pull towards the keys (no dynamic limits):
    /// an initial guess.
    Seed,
    /// Every term, with the yaw-rate limit removed or loosened (stage 1 of the paper's
    /// hierarchy; see [`Settings::relaxed_omega_z_factor`]).
    Relaxed,
    /// Every term (stage 2, or the only stage of a single-stage solve).
    Full,
}

/// One stage of a solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// What the stage does.
    pub name: String,
    /// L-BFGS iterations.
    pub iterations: usize,
    /// Cost evaluations.
    pub evaluations: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// Final cost.
    pub cost: f64,
    /// Why L-BFGS stopped.
    pub status: String,
}

/// An optimized trajectory and the post-check of it.
#[derive(Debug, Clone)]
pub struct Solution {
    /// The trajectory (check `report.passed` before flying it).
    pub trajectory: Trajectory,
    /// What the solve did and how the result fares against every limit.
    pub report: Report,
}

/// Keep-away from obstacles through a signed distance field (a venue's, whose field treats its
/// bounds as walls): positions closer than `distance` to an obstacle are penalized with weight
/// `weight`, and the post-check fails them as `clearance`.
#[derive(Debug, Clone)]
pub struct Clearance {
    /// The field.
    pub field: std::sync::Arc<dyn DistanceField>,
    /// Least distance (m) from the flight to an obstacle surface.
    pub distance: f64,
    /// Penalty weight (raised tenfold on each retry that still fails it).
    pub weight: f64,
}

impl Clearance {
    /// A field with a distance and the corridor's default weight.
    pub fn new(field: std::sync::Arc<dyn DistanceField>, distance: f64) -> Self {
        Clearance { field, distance, weight: Settings::default().chi_corridor }
    }

    /// The first instant (s) along `traj`, sampled every `dt`, where the field is closer than
    /// the distance, with the distance there.
    pub fn first_violation(&self, traj: &Trajectory, dt: f64, tolerance: f64) -> Option<(f64, f64, [f64; 3])> {
        crate::minco::sample_times(traj.duration(), dt).find_map(|t| {
            let p = traj.eval(t, 0);
            let d = self.field.value(&p);
            (d < self.distance - tolerance).then_some((t, d, p.into()))
        })
    }
}

/// The optimizer for one problem, with its buffers; [`solve`] drives it.
pub struct SpatialTemporal {
    quad: Quadrotor,
    settings: Settings,
    minco: Minco,
    n: usize,
    faces: Vec<Vec<(Vector3<f64>, f64)>>,
    /// Unit key body-z per waypoint.
    keyframes: Vec<Option<Vector3<f64>>>,
    /// Anchor and radius of each inner waypoint.
    anchors: Vec<(Vector3<f64>, Option<f64>)>,
    /// Yaw reference knots, one per waypoint (unwrapped).
    yaw: Vec<f64>,
    /// Knots the problem fixes (its own `yaw`s); the others follow the trajectory.
    yaw_fixed: Vec<bool>,
    stage: StageKind,
    /// Head and tail `[p, v, a(, j)]` as given; the soft ones' derivatives are variables.
    head0: Vec<Vector3<f64>>,
    tail0: Vec<Vector3<f64>>,
    soft: [Option<super::problem::SoftEnd>; 2],
    head: Vec<Vector3<f64>>,
    tail: Vec<Vector3<f64>>,
    quad_k: Vec<usize>,
    flat: FlatnessMap,
    gc: Vec<Vector3<f64>>,
    gt: Vec<f64>,
    q: Vec<Vector3<f64>>,
    t: Vec<f64>,
    ff: [[f64; 8]; 6],
    /// Per-node yaw-acceleration gradients `[∂/∂ω_z, ∂/∂f]` of the current piece (reused).
    yaw_grad: Vec<[f64; 2]>,
    /// Keep-away from obstacles, if any.
    clearance: Option<Clearance>,
}

/// Time derivatives 0..=4 of a piece with coefficients `c` at local time `t`.
fn derivs(c: &[Vector3<f64>], ff: &[[f64; 8]; 6], t: f64) -> [Vector3<f64>; 6] {
    let m = c.len();
    let mut tp = [1.0; 8];
    for k in 1..m {
        tp[k] = tp[k - 1] * t;
    }
    let mut out = [Vector3::zeros(); 6];
    for (d, o) in out.iter_mut().enumerate() {
        for k in d..m {
            *o += c[k] * (ff[d][k] * tp[k - d]);
        }
    }
    out
}

/// Adds `scale · Σ_d g_d β_d(t)` to the coefficient gradient of one piece.
fn add_basis(gc: &mut [Vector3<f64>], ff: &[[f64; 8]; 6], t: f64, g: &[Vector3<f64>; 5], scale: f64) {
    let m = gc.len();
    let mut tp = [1.0; 8];
    for k in 1..m {
        tp[k] = tp[k - 1] * t;
    }
    for k in 0..m {
        let mut acc = g[0] * tp[k];
        for d in 1..5.min(k + 1) {
            acc += g[d] * (ff[d][k] * tp[k - d]);
        }
        gc[k] += acc * scale;
    }
}

/// The yaw reference at each waypoint. A constant `yaw` of the problem wins; otherwise the
/// anchors are the waypoints with their own `yaw` and the two ends, whose reference is the
/// horizontal direction of travel there (the boundary velocity if moving, else towards the
/// neighbouring waypoint). Between anchors the knots turn linearly in path length, the shorter
/// way round. The nose then follows the velocity through a maneuver (the velocity dominates
/// the heading vector), while the reference turns slowly from the entry heading to the exit
/// heading, so a loop keeps a constant reference (no yaw rate) and a split-S turns it once.
pub fn yaw_knots(problem: &Problem) -> Vec<f64> {
    let wp = &problem.waypoints;
    let n = wp.len();
    if let Some(y) = problem.yaw {
        return vec![y; n];
    }
    let pos = |k: usize| Vector3::from(wp[k].pos);
    let heading = |d: Vector3<f64>| if d.xy().norm() > 1e-3 { Some(d.y.atan2(d.x)) } else { None };
    let along = |from: usize, step: isize| {
        let mut k = from as isize + step;
        while k >= 0 && (k as usize) < n {
            let d = (pos(k as usize) - pos(from)) * step as f64;
            if let Some(h) = heading(d) {
                return Some(h);
            }
            k += step;
        }
        None
    };
    let mut anchors: Vec<Option<f64>> = wp.iter().map(|w| w.yaw).collect();
    if anchors[0].is_none() {
        anchors[0] = Some(heading(Vector3::from(problem.start.vel)).or_else(|| along(0, 1)).unwrap_or(0.0));
    }
    if anchors[n - 1].is_none() {
        anchors[n - 1] = Some(
            heading(Vector3::from(problem.end.vel)).or_else(|| along(n - 1, -1)).unwrap_or(anchors[0].unwrap_or(0.0)),
        );
    }
    let mut arc = vec![0.0; n];
    for k in 1..n {
        arc[k] = arc[k - 1] + (pos(k) - pos(k - 1)).norm();
    }
    let tau = std::f64::consts::TAU;
    let mut out = vec![0.0; n];
    let mut last = 0;
    out[0] = anchors[0].unwrap_or(0.0);
    for k in 1..n {
        let Some(raw) = anchors[k] else { continue };
        let y = raw + tau * ((out[last] - raw) / tau).round();
        let span = (arc[k] - arc[last]).max(1e-12);
        for m in last + 1..=k {
            out[m] = out[last] + (y - out[last]) * (arc[m] - arc[last]) / span;
        }
        last = k;
    }
    out
}

impl SpatialTemporal {
    /// Sets up the optimizer for a validated problem.
    pub fn new(problem: &Problem) -> Result<Self, ProblemError> {
        problem.validate()?;
        let settings = problem.settings;
        let s = settings.order;
        let n = problem.pieces();
        let mut minco = Minco::new(s, n).map_err(|e| ProblemError {
            field: "settings.order".into(),
            expected: "3 or 4".into(),
            got: e.to_string(),
        })?;
        let wp = &problem.waypoints;
        let p0 = Vector3::from(wp[0].pos);
        let pn = Vector3::from(wp[n].pos);
        let b = |st: &crate::base::BoundaryState, p: Vector3<f64>| {
            let mut v = vec![p, Vector3::from(st.vel), Vector3::from(st.acc), Vector3::from(st.jerk)];
            v.truncate(s);
            v
        };
        let (head0, tail0) = (b(&problem.start, p0), b(&problem.end, pn));
        minco.set_conditions(&head0, &tail0).map_err(|e| ProblemError {
            field: "start".into(),
            expected: "boundary states".into(),
            got: e.to_string(),
        })?;
        let yaw = yaw_knots(problem);
        let mut ff = [[0.0; 8]; 6];
        for (d, row) in ff.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = crate::minco::falling_factorial(k, d);
            }
        }
        Ok(SpatialTemporal {
            quad: problem.vehicle,
            settings,
            minco,
            n,
            faces: (0..n)
                .map(|i| {
                    let mut f = problem.polytopes.get(i).map(|p| p.unit_faces()).unwrap_or_default();
                    if let Some(b) = &problem.bounds {
                        f.extend(b.polytope().unit_faces());
                    }
                    f
                })
                .collect(),
            keyframes: wp.iter().map(|w| w.body_z.map(|z| Vector3::from(z).normalize())).collect(),
            anchors: wp[1..n].iter().map(|w| (Vector3::from(w.pos), w.radius)).collect(),
            yaw_fixed: (0..=n).map(|k| problem.yaw.is_some() || wp[k].yaw.is_some()).collect(),
            yaw,
            stage: StageKind::Full,
            head: head0.clone(),
            tail: tail0.clone(),
            head0,
            tail0,
            soft: [problem.soft_start, problem.soft_end],
            quad_k: vec![settings.min_quadrature; n],
            flat: FlatnessMap::new(&problem.vehicle),
            gc: vec![Vector3::zeros(); 2 * s * n],
            gt: vec![0.0; n],
            q: vec![Vector3::zeros(); n.saturating_sub(1)],
            t: vec![1.0; n],
            ff,
            yaw_grad: Vec::new(),
            clearance: None,
        })
    }

    /// Re-aims the free yaw knots at the trajectory of `x`: at each waypoint the reference's
    /// lateral axis `ℓ(ψ)` is set along the horizontal part of `z × v` there (the body y-axis
    /// of a drone flying along its velocity, upright or inverted), so the heading construction
    /// is far from its singular set (`z × v = −k ℓ`) where the drone is slow. Ends at rest use
    /// the first (last) moment the drone moves. Knots with no horizontal lateral axis keep
    /// their value. Consecutive knots are unwrapped to differ by at most π.
    pub fn refresh_yaw(&mut self, x: &[f64]) {
        let Some(traj) = self.trajectory(x) else { return };
        let g = self.quad.gravity;
        let lateral = |t: f64| {
            let s = traj.state(t);
            let tau = s.acc + Vector3::new(0.0, 0.0, g);
            let w = tau.normalize().cross(&s.vel);
            (w.xy().norm() >= 0.3).then(|| (-w.x).atan2(w.y))
        };
        let starts = traj.piece_starts();
        let total = traj.duration();
        let tau = std::f64::consts::TAU;
        for k in 0..=self.n {
            if self.yaw_fixed[k] {
                continue;
            }
            let t = if k == self.n { total } else { starts[k] };
            let found = lateral(t).or_else(|| {
                // At rest: the nearest moment it moves, within the adjacent piece.
                let (from, to) = if k == self.n { (t, starts[k - 1]) } else { (t, t + traj.pieces[k].duration) };
                (1..=50).find_map(|i| lateral(from + (to - from) * i as f64 / 50.0))
            });
            // Unwrapped against the knot before (the old value for the first).
            let y = found.unwrap_or(self.yaw[k]);
            let prev = if k == 0 { self.yaw[0] } else { self.yaw[k - 1] };
            self.yaw[k] = y + tau * ((prev - y) / tau).round();
        }
    }

    /// Number of decision variables.
    pub fn dim(&self) -> usize {
        self.n + 3 * (self.n - 1) + self.soft_dims()
    }

    /// Variables of the soft ends: 3 per derivative order above position, per soft end.
    fn soft_dims(&self) -> usize {
        self.soft.iter().filter(|s| s.is_some()).count() * 3 * (self.settings.order - 1)
    }

    /// Offset of the soft-end variables in the decision vector.
    fn soft_offset(&self) -> usize {
        self.n + 3 * (self.n - 1)
    }

    /// The initial decision vector: the problem's waypoints and times. A missing time is
    /// estimated as the longer of the distance at half the top speed and the key-attitude
    /// change at half the roll/pitch rate limit (the thrust axis cannot turn faster).
    pub fn initial(&self, problem: &Problem) -> Vec<f64> {
        let wp = &problem.waypoints;
        let up = Vector3::z();
        // The thrust direction known at each waypoint: the key, or level flight at the ends.
        let key = |i: usize| self.keyframes[i].or(if i == 0 || i == self.n { Some(up) } else { None });
        let mut x = Vec::with_capacity(self.dim());
        for i in 0..self.n {
            let t = wp[i + 1].time.unwrap_or_else(|| {
                let d = (Vector3::from(wp[i + 1].pos) - Vector3::from(wp[i].pos)).norm();
                let by_distance = d / (0.5 * self.quad.v_max);
                let by_attitude = match (key(i), key(i + 1)) {
                    (Some(a), Some(b)) => {
                        crate::flight::rotation::angle_between(&a, &b) / (0.5 * self.quad.omega_xy_max)
                    }
                    _ => 0.0,
                };
                by_distance.max(by_attitude).max(2.0 * self.settings.min_piece_time)
            });
            x.push(backward_t(t));
        }
        for w in &wp[1..self.n] {
            x.extend_from_slice(&w.pos);
        }
        for (end, given) in [(0, &self.head0), (1, &self.tail0)] {
            if self.soft[end].is_some() {
                for d in given.iter().skip(1) {
                    x.extend_from_slice(d.as_slice());
                }
            }
        }
        x
    }

    /// Selects the terms of the cost (see [`StageKind`]).
    pub fn set_stage(&mut self, stage: StageKind) {
        self.stage = stage;
    }

    /// Current weights and tolerances.
    pub fn settings_mut(&mut self) -> &mut Settings {
        &mut self.settings
    }

    /// Recomputes the quadrature counts from the durations in `x`.
    pub fn update_quadrature(&mut self, x: &[f64]) {
        for i in 0..self.n {
            let t = forward_t(x[i]);
            self.quad_k[i] =
                ((t / self.settings.quadrature_dt).ceil() as usize).clamp(self.settings.min_quadrature, 512);
        }
    }

    fn unpack(&mut self, x: &[f64]) {
        for i in 0..self.n {
            self.t[i] = forward_t(x[i]);
        }
        for i in 0..self.n - 1 {
            self.q[i] = Vector3::new(x[self.n + 3 * i], x[self.n + 3 * i + 1], x[self.n + 3 * i + 2]);
        }
        if self.soft_dims() > 0 {
            let mut k = self.soft_offset();
            for end in 0..2 {
                if self.soft[end].is_none() {
                    continue;
                }
                let target = if end == 0 { &mut self.head } else { &mut self.tail };
                for d in target.iter_mut().skip(1) {
                    *d = Vector3::new(x[k], x[k + 1], x[k + 2]);
                    k += 3;
                }
            }
            // Lengths match by construction.
            let _ = self.minco.set_conditions(&self.head, &self.tail);
        }
    }

    /// The trajectory of a decision vector.
    pub fn trajectory(&mut self, x: &[f64]) -> Option<Trajectory> {
        self.unpack(x);
        self.minco.set_parameters(&self.q, &self.t).ok()?;
        let mut traj = self.minco.trajectory();
        traj.yaw = self.yaw.clone();
        Some(traj)
    }

    /// The cost and its gradient at `x`; infinite where MINCO cannot be solved.
    pub fn cost(&mut self, x: &[f64], grad: &mut [f64]) -> f64 {
        self.unpack(x);
        if self.t.iter().any(|&t| t < self.settings.min_piece_time)
            || self.minco.set_parameters(&self.q, &self.t).is_err()
        {
            return f64::INFINITY;
        }
        let st = self.settings;
        let m = 2 * st.order;
        self.gc.iter_mut().for_each(|v| *v = Vector3::zeros());
        self.gt.iter_mut().for_each(|v| *v = 0.0);
        let mut cost = st.weight_energy * self.minco.energy();
        self.minco.add_energy_grad(st.weight_energy, &mut self.gc, &mut self.gt);
        cost += st.weight_time * self.t.iter().sum::<f64>();
        self.gt.iter_mut().for_each(|v| *v += st.weight_time);

        let g = self.quad.gravity;
        let mu = st.smoothing;
        let (vmax, wxy_max, wz_max) = (self.quad.v_max, self.quad.omega_xy_max, self.quad.omega_z_max);
        let f_mean = 0.5 * (self.quad.thrust_max + self.quad.thrust_min);
        let f_rad = 0.5 * (self.quad.thrust_max - self.quad.thrust_min);
        let coeffs = self.minco.coeffs();
        let limits_on = self.stage != StageKind::Seed;
        // A transported heading needs no yaw rate beyond its follow rate (by construction; the
        // post-check measures it on the integrated attitude), so ω_z is not penalized.
        let omega_z_on = !self.quad.heading.is_transported()
            && (self.stage == StageKind::Full
                || (self.stage == StageKind::Relaxed && st.relaxed_omega_z_factor.is_finite()));
        let wz_max = if self.stage == StageKind::Relaxed { wz_max * st.relaxed_omega_z_factor } else { wz_max };
        // Yaw acceleration: ∫ χ L1(|Δω_z/h| − share·κ·f̄·m/J_z) over node pairs, in the stages
        // that limit the yaw rate. Needs both nodes of a pair, so a first pass collects ω_z and
        // thrust; its gradients enter the node loop below as extra densities.
        let yaw_acc_on = omega_z_on && st.chi_yaw_acc > 0.0;
        // Rotor thrust difference per unit roll/pitch angular acceleration, worst body direction:
        // √2 J_xy / (4 l/√2) (`constraints::rotor_authority`).
        let rotor_c = std::f64::consts::SQRT_2 * self.quad.inertia[0].max(self.quad.inertia[1])
            / (4.0 * self.quad.arm_length * std::f64::consts::FRAC_1_SQRT_2);
        let yaw_gain = st.yaw_acc_share * self.quad.torque_ratio * self.quad.mass / self.quad.inertia[2];
        let mut yaw_g = std::mem::take(&mut self.yaw_grad);
        for i in 0..self.n {
            let c = &coeffs[m * i..m * (i + 1)];
            let ti = self.t[i];
            let k = self.quad_k[i];
            let step = ti / k as f64;
            let mut g_t = 0.0;
            if yaw_acc_on {
                yaw_g.clear();
                yaw_g.resize(k + 1, [0.0; 2]);
                let dyaw = self.yaw[i + 1] - self.yaw[i];
                let nodes: Vec<Option<(f64, f64)>> = (0..=k)
                    .map(|j| {
                        let alpha = j as f64 / k as f64;
                        let [_, v, a, jr, _, _] = derivs(c, &self.ff, alpha * ti);
                        let (sm, dsm) = smoothstep(alpha);
                        self.flat
                            .forward_rates(&v, &a, &jr, self.yaw[i] + dyaw * sm, dyaw * dsm / ti)
                            .map(|(f, _, om)| (om.z, f))
                    })
                    .collect();
                for j in 0..k {
                    let (Some((w0, f0)), Some((w1, f1))) = (nodes[j], nodes[j + 1]) else { continue };
                    if let Some(y) = constraints::yaw_acc(w0, f0, w1, f1, step, yaw_gain, mu, st.chi_yaw_acc) {
                        cost += y.cost;
                        yaw_g[j + 1][0] += y.d_omega;
                        yaw_g[j][0] -= y.d_omega;
                        yaw_g[j][1] += y.d_thrust;
                        yaw_g[j + 1][1] += y.d_thrust;
                        // h = T_i/k.
                        g_t += y.d_h / k as f64;
                    }
                }
            }
            for j in 0..=k {
                let alpha = j as f64 / k as f64;
                let tl = alpha * ti;
                let w = if j == 0 || j == k { 0.5 } else { 1.0 };
                let [p, v, a, jr, sn, cr] = derivs(c, &self.ff, tl);
                let (mut pen, mut gp) = constraints::corridor(&self.faces[i], &p, mu, st.chi_corridor);
                let mut gv = Vector3::zeros();
                if let Some(c) = &self.clearance {
                    let (d, grad_d) = c.field.value_grad(&p);
                    let (f, g) = constraints::clearance(d, &grad_d, c.distance, mu, c.weight);
                    pen += f;
                    gp += g;
                }
                // Limits are penalized on the excess itself (m/s, m/s², rad/s), not on a
                // difference of squares: the gradient stays bounded far from feasibility (a
                // near-singular heading can reach hundreds of rad/s in stage 1, which a squared
                // penalty would turn into a cost that swamps every other term in stage 2).
                if limits_on {
                    let (f, g) = constraints::speed(&v, vmax, mu, st.chi_speed);
                    pen += f;
                    gv += g;
                }
                let (mut ga, mut gj, mut gs) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
                if limits_on
                    && st.chi_rotor > 0.0
                    && let Some((f, [g_tau, g_j, g_s])) = constraints::rotor_authority(
                        &(a + Vector3::new(0.0, 0.0, g)),
                        &jr,
                        &sn,
                        rotor_c,
                        self.quad.mass,
                        self.quad.rotor_thrust_max,
                        st.rotor_share,
                        mu,
                        st.chi_rotor,
                    )
                {
                    pen += f;
                    ga += g_tau;
                    gj += g_j;
                    gs += g_s;
                }
                let (sm, dsm) = smoothstep(alpha);
                let dyaw = self.yaw[i + 1] - self.yaw[i];
                let (psi, dpsi) = (self.yaw[i] + dyaw * sm, dyaw * dsm / ti);
                let mut g_dpsi = 0.0;
                let extra = yaw_acc_on && yaw_g[j] != [0.0; 2];
                let flat = if limits_on { self.flat.forward_rates(&v, &a, &jr, psi, dpsi) } else { None };
                if let Some((thrust, _, om)) = flat {
                    let (f, mut g_thr) = constraints::thrust(thrust, f_mean, f_rad, mu, st.chi_thrust);
                    pen += f;
                    let (f, mut g_om) = constraints::omega_xy(&om, wxy_max, mu, st.chi_omega_xy);
                    pen += f;
                    if omega_z_on {
                        let (f, g) = constraints::omega_z(om.z, wz_max, mu, st.chi_omega_z);
                        pen += f;
                        g_om.z = g;
                    }
                    let ws = w * step;
                    if extra {
                        // Absolute gradients of the pair terms, as densities of this node's weight.
                        g_om.z += yaw_g[j][0] / ws;
                        g_thr += yaw_g[j][1] / ws;
                    }
                    if g_thr != 0.0 || g_om != Vector3::zeros() {
                        let fg = self.flat.backward(g_thr, &nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0), &g_om);
                        gv += fg.vel;
                        ga += fg.acc;
                        gj += fg.jerk;
                        g_dpsi = fg.yaw_rate;
                    }
                }
                if pen > 0.0 || extra {
                    let ws = w * step;
                    cost += ws * pen;
                    add_basis(&mut self.gc[m * i..m * (i + 1)], &self.ff, tl, &[gp, gv, ga, gj, gs], ws);
                    // ψ̇ = Δψ·S′(α)/T_i at a fixed node α, so ∂ψ̇/∂T_i = −ψ̇/T_i.
                    g_t += (gp.dot(&v) + gv.dot(&a) + ga.dot(&jr) + gj.dot(&sn) + gs.dot(&cr)) * alpha * ws
                        + w * pen / k as f64
                        - g_dpsi * dpsi / ti * ws;
                }
            }
            self.gt[i] += g_t;
        }
        self.yaw_grad = yaw_g;

        // Attitude alignment at the inner waypoints (the ends are fixed by the boundary).
        let cos_funnel = st.attitude_funnel_deg.to_radians().cos();
        for kf in 1..self.n {
            let Some(zr) = self.keyframes[kf] else { continue };
            let i = kf - 1;
            let c = &coeffs[m * i..m * (i + 1)];
            let ti = self.t[i];
            let [_, _, a, jr, _, _] = derivs(c, &self.ff, ti);
            let tau = a + Vector3::new(0.0, 0.0, g);
            if tau.norm() < 1e-9 {
                continue;
            }
            let ga = if limits_on {
                let Some((f, ga)) =
                    constraints::keyframe_attitude(&tau, &zr, cos_funnel, st.weight_attitude, mu, st.chi_attitude)
                else {
                    continue;
                };
                cost += f[0];
                cost += f[1];
                ga
            } else {
                let f_ref = 0.5 * (self.quad.thrust_min + self.quad.thrust_max);
                let (f, ga) = constraints::keyframe_seed(&tau, &zr, f_ref, st.weight_seed);
                cost += f;
                ga
            };
            add_basis(
                &mut self.gc[m * i..m * (i + 1)],
                &self.ff,
                ti,
                &[Vector3::zeros(), Vector3::zeros(), ga, Vector3::zeros(), Vector3::zeros()],
                1.0,
            );
            self.gt[i] += ga.dot(&jr);
        }

        let (mut gq, gtt, ghead, gtail) = self.minco.propagate_grad_full(&mut self.gc, &self.gt);
        for (i, (anchor, radius)) in self.anchors.iter().enumerate() {
            if let Some(r) = radius {
                let (f, g) = constraints::waypoint_radius(&(self.q[i] - anchor), *r, mu, st.chi_waypoint);
                cost += f;
                gq[i] += g;
            }
        }
        for i in 0..self.n {
            grad[i] = gtt[i] * forward_t_grad(x[i]);
        }
        for i in 0..self.n - 1 {
            for c in 0..3 {
                grad[self.n + 3 * i + c] = gq[i][c];
            }
        }
        // Soft ends: MINCO's gradient to the boundary derivatives plus the tie to the given ones.
        let mut k = self.soft_offset();
        for (end, g) in [(0, &ghead), (1, &gtail)] {
            let Some(w) = self.soft[end] else { continue };
            let (now, given) = if end == 0 { (&self.head, &self.head0) } else { (&self.tail, &self.tail0) };
            for d in 1..st.order {
                let wd = [0.0, w.vel, w.acc, w.jerk][d];
                let dev = now[d] - given[d];
                cost += wd * dev.norm_squared();
                let gd = g[d] + dev * (2.0 * wd);
                grad[k..k + 3].copy_from_slice(gd.as_slice());
                k += 3;
            }
        }
        cost
    }

    /// Runs one L-BFGS stage of the given kind from `x` (updated in place).
    pub fn run_stage(&mut self, kind: StageKind, name: &str, x: &mut [f64], stop: &dyn Fn() -> bool) -> StageReport {
        self.stage = kind;
        self.update_quadrature(x);
        let max_iterations =
            if kind == StageKind::Seed { self.settings.seed_iterations } else { self.settings.max_iterations };
        let params = LbfgsParams {
            mem_size: 32,
            g_epsilon: 1e-6,
            past: 3,
            delta: self.settings.rel_cost_tol,
            max_iterations,
            max_linesearch: 256,
            min_step: 1e-32,
            ..LbfgsParams::default()
        };
        let start = Instant::now();
        let r = lbfgs::minimize_until(x, |x, g| self.cost(x, g), &params, stop);
        StageReport {
            name: name.to_string(),
            iterations: r.iterations,
            evaluations: r.evaluations,
            seconds: start.elapsed().as_secs_f64(),
            cost: r.cost,
            status: status_name(r.status).to_string(),
        }
    }
}

fn status_name(s: LbfgsStatus) -> &'static str {
    match s {
        LbfgsStatus::Converged => "converged",
        LbfgsStatus::Stalled => "relative decrease below tolerance",
        LbfgsStatus::MaxIterations => "iteration limit",
        LbfgsStatus::LineSearchFailed => "line search ended at a kink",
        LbfgsStatus::NotDescent => "not a descent direction",
        LbfgsStatus::InvalidStart => "invalid start (non-finite cost)",
        LbfgsStatus::Stopped => "stopped by the caller",
    }
}

/// Optimizes a problem: validation, the hierarchical (or single-stage) solve, the post-check
/// and retries with raised weights for whatever failed. The returned report says whether the
/// trajectory passed; a failed one is returned for inspection, never as if it passed.
pub fn solve(problem: &Problem) -> Result<Solution, ProblemError> {
    solve_with(problem, None)
}

/// Period (s) of the clearance post-check along the trajectory.
const CLEARANCE_CHECK_DT: f64 = 0.02;

/// [`solve`] with a keep-away from obstacles: penalized in every stage, post-checked every
/// 20 ms on the field (within 1 cm), and raised on a retry like any failed limit.
pub fn solve_with(problem: &Problem, clearance: Option<&Clearance>) -> Result<Solution, ProblemError> {
    Ok(solve_until(problem, clearance, &|| false)?.expect("never asked to stop"))
}

/// [`solve_with`] that asks `stop` before every L-BFGS iteration and gives up (`Ok(None)`) as
/// soon as it says so: for a caller whose input has changed meanwhile (the editor's worker).
/// `stop` is expected to keep saying so once it has.
pub fn solve_until(
    problem: &Problem,
    clearance: Option<&Clearance>,
    stop: &dyn Fn() -> bool,
) -> Result<Option<Solution>, ProblemError> {
    let start = Instant::now();
    let mut opt = SpatialTemporal::new(problem)?;
    opt.clearance = clearance.cloned();
    let check = |opt: &SpatialTemporal, traj: &Trajectory| {
        let mut r = post_check(problem, traj);
        if let Some(c) = &opt.clearance
            && let Some((t, d, _)) = c.first_violation(traj, CLEARANCE_CHECK_DT, 0.01)
        {
            r.passed = false;
            let piece = traj.locate(t).0;
            r.violations.push(super::report::Violation {
                constraint: "clearance".into(),
                value: d,
                limit: c.distance,
                t,
                piece,
            });
        }
        r
    };
    let mut x = opt.initial(problem);
    let mut stages = Vec::new();
    let mut plan: Vec<(StageKind, &str)> = Vec::new();
    if problem.settings.seed_iterations > 0 && opt.keyframes.iter().any(Option::is_some) {
        plan.push((StageKind::Seed, "seed: thrust vectors towards the keys"));
    }
    if problem.settings.hierarchical {
        plan.push((StageKind::Relaxed, "stage 1: all limits but the yaw rate"));
        plan.push((StageKind::Full, "stage 2: every limit"));
    } else {
        plan.push((StageKind::Full, "single stage: every limit"));
    }
    for (j, &(kind, name)) in plan.iter().enumerate() {
        stages.push(opt.run_stage(kind, name, &mut x, stop));
        if stop() {
            return Ok(None);
        }
        if j + 1 < plan.len() {
            opt.refresh_yaw(&x);
        }
    }
    let invalid = || ProblemError {
        field: "waypoints".into(),
        expected: "a problem MINCO can solve".into(),
        got: "a singular system".into(),
    };
    let mut traj = opt.trajectory(&x).ok_or_else(invalid)?;
    let mut report = check(&opt, &traj);
    let mut retries = 0;
    while !report.passed && retries < problem.settings.max_retries {
        retries += 1;
        let s = opt.settings_mut();
        for v in &report.violations {
            match v.constraint.as_str() {
                "speed" => s.chi_speed *= 10.0,
                "thrust" => s.chi_thrust *= 10.0,
                "omega_xy" => s.chi_omega_xy *= 10.0,
                "omega_z" => s.chi_omega_z *= 10.0,
                "corridor" | "bounds" => s.chi_corridor *= 10.0,
                "keyframe attitude" => s.chi_attitude *= 10.0,
                "attitude jump" | "singular attitude" => {}
                "waypoint radius" => s.chi_waypoint *= 10.0,
                "yaw acceleration" => s.chi_yaw_acc *= 10.0,
                "rotor thrust" => s.chi_rotor *= 10.0,
                _ => {}
            }
        }
        if report.violations.iter().any(|v| v.constraint == "clearance")
            && let Some(c) = opt.clearance.as_mut()
        {
            c.weight *= 10.0;
        }
        if report.violations.iter().any(|v| v.constraint == "attitude jump" || v.constraint == "singular attitude") {
            opt.refresh_yaw(&x);
        }
        stages.push(opt.run_stage(
            StageKind::Full,
            &format!("retry {retries}: raised weights of what failed"),
            &mut x,
            stop,
        ));
        if stop() {
            return Ok(None);
        }
        traj = opt.trajectory(&x).ok_or_else(invalid)?;
        report = check(&opt, &traj);
    }
    report.stages = stages;
    report.retries = retries;
    report.total_seconds = start.elapsed().as_secs_f64();
    Ok(Some(Solution { trajectory: traj, report }))
}

#[cfg(test)]
mod tests;
