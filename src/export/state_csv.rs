//! Full-state CSV: one row per sample, the RPG/agilicious column names (`docs/reference/formats.md` §2.5) plus
//! collective thrust, the heading (`yaw`, `yaw_rate`: of the row's own attitude) and the piece
//! index; the sidecar `<stem>.meta.json` gives the frames, units, rate, vehicle and how it ends.

use std::fmt::Write;

use nalgebra::Vector3;

use super::Summary;
use crate::flight::rotation::heading;
use crate::minco::AttitudeTrack;
use crate::optim::TrajectoryFile;

/// The header line (column names; read by name, not position).
pub const HEADER: &str = "t,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,w_x,w_y,w_z,a_lin_x,a_lin_y,a_lin_z,a_rot_x,a_rot_y,a_rot_z,u_1,u_2,u_3,u_4,jerk_x,jerk_y,jerk_z,snap_x,snap_y,snap_z,thrust,yaw,yaw_rate,segment";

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
    let mut rows = 0;
    let mut prev_q: Option<nalgebra::Quaternion<f64>> = None;
    let pieces = traj.pieces.len().saturating_sub(1);
    let (mut u_min, mut u_max) = (f64::INFINITY, f64::NEG_INFINITY);
    for k in 0..=last {
        let t = k as f64 / rate_hz;
        // At and past the end of a hover: the end's position and attitude, at rest.
        let held = hover && t >= total - 1e-9;
        let te = t.min(total);
        let mut s = traj.state(te);
        let (piece, _) = if held { (pieces, 0.0) } else { traj.locate(te) };
        let Some(o) = track.flat_output(te) else { continue };
        // Keep the quaternion on one hemisphere from row to row.
        let mut quat = o.quat;
        if let Some(p) = prev_q
            && p.coords.dot(&quat.coords) < 0.0
        {
            quat = -quat;
        }
        prev_q = Some(quat);
        let mut alpha = track.angular_acceleration(te, &o);
        let mut w = o.omega;
        let mut thrust = o.thrust;
        if held {
            (s.vel, s.acc, s.jerk, s.snap) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
            (w, alpha) = (Vector3::zeros(), Vector3::zeros());
            thrust = q.gravity;
        }
        // The heading of the row's own attitude (one source: the flown attitude).
        let (yaw, yaw_rate) = heading(&o.rotation, &w);
        let f = q.mass * thrust;
        let u = q.rotor_thrusts_for(thrust, &w, &alpha);
        u_min = u_min.min(u.min());
        u_max = u_max.max(u.max());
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
    if u_min < -1e-9 || u_max > q.rotor_thrust_max * (1.0 + 1e-9) {
        notes.push(format!(
            "rotor thrusts from {u_min:.2} to {u_max:.2} N: outside the rotors' 0 to {:.2} N (the flight asks more than the vehicle gives)",
            q.rotor_thrust_max
        ));
    }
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
        "yaw": "the heading of the row's quaternion: its intrinsic Z-Y-X Euler yaw, atan2(R10, R00); yaw_rate its time derivative (undefined where the body x-axis is vertical)",
        "a_rot": "d/dt of w (body frame), exact for roll and pitch (from snap)",
        "u": "rotor thrusts from Euler's equation tau = J a_rot + w x J w and the X frame's allocation",
        "vehicle": {
            "mass_kg": q.mass,
            "rotors": "X frame, rotors 1-4 at 45/135/225/315 deg from body x, spinning CCW/CW/CCW/CW",
            "arm_length_m": q.arm_length,
            "inertia_kg_m2": q.inertia,
            "torque_ratio_m": q.torque_ratio,
            "rotor_thrust_max_n": q.rotor_thrust_max,
        },
        "rotor_thrust_range_n": [u_min, u_max],
        "columns": HEADER.split(',').collect::<Vec<_>>(),
    });
    let meta = serde_json::to_string_pretty(&meta).unwrap_or_default().into_bytes();
    (out.into_bytes(), meta, Summary { items: rows, max_error: 0.0, notes })
}
