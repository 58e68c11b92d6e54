//! Full-state CSV: one row per sample, the RPG/agilicious column names (`docs/reference/formats.md` §2.5) plus
//! collective thrust, yaw reference and the piece index.

use std::fmt::Write;

use nalgebra::{Matrix4, Vector3, Vector4};

use super::Summary;
use crate::flight::Quadrotor;
use crate::minco::AttitudeTrack;
use crate::optim::TrajectoryFile;

/// The header line (column names; read by name, not position).
pub const HEADER: &str = "t,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,w_x,w_y,w_z,a_lin_x,a_lin_y,a_lin_z,a_rot_x,a_rot_y,a_rot_z,u_1,u_2,u_3,u_4,jerk_x,jerk_y,jerk_z,snap_x,snap_y,snap_z,thrust,yaw,yaw_rate,segment";

/// Single-rotor thrusts (N) of an X quadrotor for collective thrust `f` (N) and body torque
/// `tau` (N m). Rotors 1–4 at 45°, 135°, 225°, 315° from body x, spinning CCW, CW, CCW, CW.
pub fn rotor_thrusts(q: &Quadrotor, f: f64, tau: &Vector3<f64>) -> Vector4<f64> {
    let l = q.arm_length * std::f64::consts::FRAC_1_SQRT_2;
    let k = q.torque_ratio;
    // [f, τx, τy, τz] = M u, with τ = Σ r_i × (0, 0, u_i) + Σ s_i κ u_i e_z.
    let m = Matrix4::new(
        1.0, 1.0, 1.0, 1.0, //
        l, l, -l, -l, //
        -l, l, l, -l, //
        k, -k, k, -k,
    );
    m.try_inverse().map_or(Vector4::repeat(f64::NAN), |mi| mi * Vector4::new(f, tau.x, tau.y, tau.z))
}

/// Writes the CSV at `rate_hz`.
pub fn write(file: &TrajectoryFile, rate_hz: f64) -> (Vec<u8>, Summary) {
    let traj = &file.trajectory;
    let q = &file.vehicle;
    let mut track = AttitudeTrack::new(traj, q);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# aerodm {} full-state trajectory at {rate_hz} Hz. World frame ENU (z up), body FLU; quaternion q_w,q_x,q_y,q_z (Hamilton, body to world). units: s, m, m/s, m/s^2, m/s^3, m/s^4, rad, rad/s, rad/s^2; thrust and u_1..u_4 in N (mass {} kg; X frame, rotors 1-4 at 45/135/225/315 deg, CCW/CW/CCW/CW); yaw = heading reference; segment = piece index",
        env!("CARGO_PKG_VERSION"),
        q.mass
    );
    let _ = writeln!(out, "{HEADER}");
    let total = traj.duration();
    let j = Vector3::from(q.inertia);
    let mut rows = 0;
    let omega_at = |track: &mut AttitudeTrack, t: f64| track.flat_output(t.clamp(0.0, total)).map(|o| o.omega);
    let mut prev_q: Option<nalgebra::Quaternion<f64>> = None;
    for s in traj.sample(1.0 / rate_hz) {
        let t = s.t;
        let (piece, _) = traj.locate(t);
        let (yaw, yaw_rate) = traj.yaw_at(t);
        let Some(o) = track.flat_output(t) else { continue };
        // Keep the quaternion on one hemisphere from row to row.
        let mut quat = o.quat;
        if let Some(p) = prev_q
            && p.coords.dot(&quat.coords) < 0.0
        {
            quat = -quat;
        }
        prev_q = Some(quat);
        // Angular acceleration: central difference of the body rates over ±0.1 ms.
        let h = 1e-4;
        let (ta, tb) = ((t - h).max(0.0), (t + h).min(total));
        let alpha = match (omega_at(&mut track, ta), omega_at(&mut track, tb)) {
            (Some(a), Some(b)) if tb > ta => (b - a) / (tb - ta),
            _ => Vector3::zeros(),
        };
        let w = o.omega;
        let tau = j.component_mul(&alpha) + w.cross(&j.component_mul(&w));
        let f = q.mass * o.thrust;
        let u = rotor_thrusts(q, f, &tau);
        let vals = [
            t, s.pos.x, s.pos.y, s.pos.z, quat.w, quat.i, quat.j, quat.k, s.vel.x, s.vel.y, s.vel.z, w.x, w.y, w.z,
            s.acc.x, s.acc.y, s.acc.z, alpha.x, alpha.y, alpha.z, u[0], u[1], u[2], u[3], s.jerk.x, s.jerk.y, s.jerk.z,
            s.snap.x, s.snap.y, s.snap.z, f, yaw, yaw_rate,
        ];
        let line: Vec<String> = vals.iter().map(|v| format!("{v:.9}")).collect();
        let _ = writeln!(out, "{},{piece}", line.join(","));
        rows += 1;
    }
    (out.into_bytes(), Summary { items: rows, max_error: 0.0, notes: vec![] })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotor_thrusts_reproduce_force_and_torques() {
        let q = Quadrotor::default();
        let u = rotor_thrusts(&q, 12.0, &Vector3::new(0.1, -0.05, 0.02));
        let l = q.arm_length * std::f64::consts::FRAC_1_SQRT_2;
        let pos = [(l, l), (-l, l), (-l, -l), (l, -l)];
        let spin = [1.0, -1.0, 1.0, -1.0];
        let f: f64 = u.iter().sum();
        let tx: f64 = (0..4).map(|i| pos[i].1 * u[i]).sum();
        let ty: f64 = (0..4).map(|i| -pos[i].0 * u[i]).sum();
        let tz: f64 = (0..4).map(|i| spin[i] * q.torque_ratio * u[i]).sum();
        assert!(
            (f - 12.0).abs() < 1e-12
                && (tx - 0.1).abs() < 1e-12
                && (ty + 0.05).abs() < 1e-12
                && (tz - 0.02).abs() < 1e-12
        );
    }
}
