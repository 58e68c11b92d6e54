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

/// Speed (m/s) below which the end of a trajectory counts as a hover.
pub const AT_REST: f64 = 1e-6;

/// Where the sidecar of a CSV at `out` goes: the same folder and stem, `.meta.json`
/// (`show.csv` → `show.meta.json`).
pub fn sidecar_path(out: &std::path::Path) -> std::path::PathBuf {
    out.with_extension("meta.json")
}

/// Writes the CSV at `rate_hz`, and its sidecar (frames, units, rate, how it ends: JSON). The CSV
/// starts with its header row, and its rows lie on the grid `k / rate_hz` from 0: when the
/// trajectory ends in a hover the last row is the first grid time at or after its end, the
/// hover held there; when it ends moving, the last grid time at or before its end (the sidecar
/// says so, with the end's speed).
pub fn write(file: &TrajectoryFile, rate_hz: f64) -> (Vec<u8>, Vec<u8>, Summary) {
    let traj = &file.trajectory;
    let q = &file.vehicle;
    let mut track = AttitudeTrack::new(traj, q);
    let mut out = String::new();
    let _ = writeln!(out, "{HEADER}");
    let total = traj.duration();
    let end = traj.state(total);
    let end_speed = end.vel.norm();
    let hover = end_speed < AT_REST;
    let steps = total * rate_hz;
    let last = if hover { (steps - 1e-9).ceil().max(0.0) } else { (steps + 1e-9).floor() } as usize;
    let j = Vector3::from(q.inertia);
    let mut rows = 0;
    let omega_at = |track: &mut AttitudeTrack, t: f64| track.flat_output(t.clamp(0.0, total)).map(|o| o.omega);
    let mut prev_q: Option<nalgebra::Quaternion<f64>> = None;
    let pieces = traj.pieces.len().saturating_sub(1);
    for k in 0..=last {
        let t = k as f64 / rate_hz;
        // At and past the end of a hover: the end's position and attitude, at rest.
        let held = hover && t >= total - 1e-9;
        let te = t.min(total);
        let mut s = traj.state(te);
        let (piece, _) = if held { (pieces, 0.0) } else { traj.locate(te) };
        let (yaw, mut yaw_rate) = traj.yaw_at(te);
        let Some(o) = track.flat_output(te) else { continue };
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
        let (ta, tb) = ((te - h).max(0.0), (te + h).min(total));
        let mut alpha = match (omega_at(&mut track, ta), omega_at(&mut track, tb)) {
            (Some(a), Some(b)) if tb > ta => (b - a) / (tb - ta),
            _ => Vector3::zeros(),
        };
        let mut w = o.omega;
        let mut f = q.mass * o.thrust;
        if held {
            (s.vel, s.acc, s.jerk, s.snap) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
            (w, alpha, yaw_rate) = (Vector3::zeros(), Vector3::zeros(), 0.0);
            f = q.mass * q.gravity;
        }
        let tau = j.component_mul(&alpha) + w.cross(&j.component_mul(&w));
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
    let mut notes = Vec::new();
    if !hover {
        notes.push(format!(
            "the trajectory ends moving at {end_speed:.2} m/s: a drone flying the file must be stopped by other means; the rows stop at the last grid time before its end"
        ));
    }
    let meta = serde_json::json!({
        "format": "aerodm.state_csv",
        "version": 1,
        "aerodm": env!("CARGO_PKG_VERSION"),
        "rate_hz": rate_hz,
        "dt": 1.0 / rate_hz,
        "rows": rows,
        "duration": total,
        "ends": if hover { serde_json::json!("hover") } else { serde_json::json!({ "moving": end_speed }) },
        "frames": "world ENU (z up), body FLU",
        "quaternion": "q_w, q_x, q_y, q_z: Hamilton, body to world",
        "units": {
            "t": "s", "p": "m", "v": "m/s", "a_lin": "m/s^2", "jerk": "m/s^3", "snap": "m/s^4",
            "q": "unit quaternion", "w": "rad/s (body)", "a_rot": "rad/s^2 (body)",
            "thrust": "N", "u": "N", "yaw": "rad", "yaw_rate": "rad/s", "segment": "piece index",
        },
        "vehicle": {
            "mass_kg": q.mass,
            "rotors": "X frame, rotors 1-4 at 45/135/225/315 deg from body x, spinning CCW/CW/CCW/CW",
        },
        "columns": HEADER.split(',').collect::<Vec<_>>(),
    });
    let meta = serde_json::to_string_pretty(&meta).unwrap_or_default().into_bytes();
    (out.into_bytes(), meta, Summary { items: rows, max_error: 0.0, notes })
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
