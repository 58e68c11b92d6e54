//! Skybrush compiled show `.skyc` (`docs/reference/formats.md` §2.1, §2.9): a ZIP (deflated entries) with
//! `show.json` and `drones/drone_01/trajectory.json`, laid out as Skybrush's test fixture
//! `packages/show-format/test/fixtures/test-show-with-assets.skyc`. Fields written:
//!
//! * `show.json`: `version: 1`; `settings.cues {version, items}`; `settings.validation`
//!   (`maxAltitude`, `maxVelocityXY`, `maxVelocityZ`, `maxVelocityZUp`, `minDistance` from
//!   `viewer:src/features/show/types.ts`, and `maxAccelerationXY/Z/ZUp`, `maxYawRate` from
//!   `viewer:src/features/validation/types.ts`); `meta.title`; `environment.type`;
//!   `swarm.drones[] = {type: "generic", settings: {name, home, trajectory: {$ref:
//!   "./drones/drone_01/trajectory.json#"}}}`.
//! * the trajectory: `version: 1`, `points: [[t, [x, y, z], controlPoints], …]` (always three
//!   elements; the first point has none; each later point ends a segment with 2 control
//!   points, a cubic), `takeoffTime`, `landingTime`; times in s relative to `takeoffTime`.
//!
//! The loader takes segments of degree ≤ 3, so each polynomial piece is split in time until a
//! cubic Hermite Bézier (end points and end velocities matched) is within the tolerance.

use std::io::Write;

use nalgebra::Vector3;

use super::{ExportError, Summary};
use crate::minco::Piece;
use crate::optim::TrajectoryFile;

/// A cubic Bézier segment over `[t0, t1]` (global time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bezier {
    /// Start time (s).
    pub t0: f64,
    /// End time (s).
    pub t1: f64,
    /// Control points P0..P3.
    pub p: [Vector3<f64>; 4],
}

impl Bezier {
    /// Position at global time `t` (de Casteljau).
    pub fn eval(&self, t: f64) -> Vector3<f64> {
        let u = ((t - self.t0) / (self.t1 - self.t0)).clamp(0.0, 1.0);
        let lerp = |a: Vector3<f64>, b: Vector3<f64>| a + (b - a) * u;
        let (a, b, c) = (lerp(self.p[0], self.p[1]), lerp(self.p[1], self.p[2]), lerp(self.p[2], self.p[3]));
        let (d, e) = (lerp(a, b), lerp(b, c));
        lerp(d, e)
    }
}

/// Cubic Hermite Bézier of a piece over its local interval `[a, b]`, starting at global `t0`.
fn hermite(piece: &Piece, a: f64, b: f64, t0: f64) -> Bezier {
    let h = b - a;
    let (p0, v0, p3, v3) = (piece.eval(a, 0), piece.eval(a, 1), piece.eval(b, 0), piece.eval(b, 1));
    Bezier { t0: t0 + a, t1: t0 + b, p: [p0, p0 + v0 * (h / 3.0), p3 - v3 * (h / 3.0), p3] }
}

/// Max distance between a segment and the piece, on 33 samples.
fn error(piece: &Piece, seg: &Bezier, t0: f64) -> f64 {
    (0..=32)
        .map(|k| {
            let t = seg.t0 + (seg.t1 - seg.t0) * k as f64 / 32.0;
            (seg.eval(t) - piece.eval(t - t0, 0)).norm()
        })
        .fold(0.0, f64::max)
}

/// Bézier segments of a whole trajectory within `tol`, and the largest error.
pub fn fit(file: &TrajectoryFile, tol: f64) -> (Vec<Bezier>, f64) {
    let mut segs = Vec::new();
    let mut worst = 0.0_f64;
    let mut t0 = 0.0;
    for piece in &file.trajectory.pieces {
        let mut stack = vec![(0.0, piece.duration, 0usize)];
        let mut local = Vec::new();
        while let Some((a, b, depth)) = stack.pop() {
            let seg = hermite(piece, a, b, t0);
            let e = error(piece, &seg, t0);
            if e > tol && depth < 24 && (b - a) > 1e-4 {
                let m = 0.5 * (a + b);
                stack.push((m, b, depth + 1));
                stack.push((a, m, depth + 1));
            } else {
                worst = worst.max(e);
                local.push(seg);
            }
        }
        segs.extend(local);
        t0 += piece.duration;
    }
    (segs, worst)
}

fn r3(v: &Vector3<f64>) -> serde_json::Value {
    serde_json::json!([v.x, v.y, v.z])
}

/// Writes the archive.
pub fn write(file: &TrajectoryFile, tol: f64) -> Result<(Vec<u8>, Summary), ExportError> {
    let (segs, worst) = fit(file, tol);
    let traj = &file.trajectory;
    let start = traj.eval(0.0, 0);
    let mut points = vec![serde_json::json!([0.0, r3(&start), []])];
    for s in &segs {
        points.push(serde_json::json!([s.t1, r3(&s.p[3]), [r3(&s.p[1]), r3(&s.p[2])]]));
    }
    let duration = traj.duration();
    let trajectory = serde_json::json!({ "version": 1, "points": points, "takeoffTime": 0.0, "landingTime": duration });
    let samples = traj.sample(0.01);
    let max_alt = samples.iter().map(|s| s.pos.z).fold(f64::NEG_INFINITY, f64::max);
    let q = &file.vehicle;
    let show = serde_json::json!({
        "version": 1,
        "settings": {
            "cues": { "version": 1, "items": [] },
            "validation": {
                "maxAltitude": (max_alt + 0.5).ceil(),
                "maxVelocityXY": q.v_max,
                "maxVelocityZ": q.v_max,
                "maxVelocityZUp": q.v_max,
                "maxAccelerationXY": q.thrust_max,
                "maxAccelerationZ": q.thrust_max,
                "maxAccelerationZUp": q.thrust_max - q.gravity,
                "maxYawRate": q.omega_z_max.to_degrees(),
                "minDistance": 1.0
            }
        },
        "meta": { "title": format!("aerodm {} routine", env!("CARGO_PKG_VERSION")) },
        "environment": { "type": "indoor" },
        "swarm": { "drones": [ {
            "type": "generic",
            "settings": {
                "name": "aerodm 1",
                "home": [start.x, start.y, 0.0],
                "trajectory": { "$ref": "./drones/drone_01/trajectory.json#" }
            }
        } ] }
    });
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    let arc = |e: zip::result::ZipError| ExportError::Archive(e.to_string());
    for (name, value) in [("show.json", &show), ("drones/drone_01/trajectory.json", &trajectory)] {
        zip.start_file(name, opts).map_err(arc)?;
        let text = serde_json::to_vec_pretty(value).map_err(|e| ExportError::Archive(e.to_string()))?;
        zip.write_all(&text).map_err(|e| ExportError::Archive(e.to_string()))?;
    }
    let bytes = zip.finish().map_err(arc)?.into_inner();
    let notes = vec![format!(
        "{} cubic Bézier segments for {} pieces, max position error {:.2e} m (tolerance {tol} m)",
        segs.len(),
        traj.pieces.len(),
        worst
    )];
    Ok((bytes, Summary { items: segs.len(), max_error: worst, notes }))
}
