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
//! * `lights` (a show's drones): `{version: 1, data}`, `data` the base64 of a ledctrl program
//!   (`libskybrush:src/lights/commands.h`, `executor.cpp`) that sets the drone's colour for
//!   the whole show.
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

/// One drone of a show archive ([`write_show`]).
#[derive(Debug, Clone, Copy)]
pub struct ShowDrone<'a> {
    /// Its name in the show.
    pub name: &'a str,
    /// Its flight, from the show's start.
    pub file: &'a TrajectoryFile,
    /// Its light colour (RGB), lit for the whole show; `None`: no light program.
    pub colour: Option<[u8; 3]>,
}

/// Writes the archive of one flight.
pub fn write(file: &TrajectoryFile, tol: f64) -> Result<(Vec<u8>, Summary), ExportError> {
    let title = format!("aerodm {} routine", env!("CARGO_PKG_VERSION"));
    write_show(&[ShowDrone { name: "aerodm 1", file, colour: None }], tol, 1.0, &title)
}

/// The unit of a light program's durations (s): Skybrush's ledctrl counts 20 ms.
pub const LIGHT_TICK: f64 = 0.02;

/// A light program (ledctrl bytecode, as libskybrush's player reads it): `SET_COLOR r g b`
/// held for `seconds` (its duration a varint of [`LIGHT_TICK`]s), then `END`.
pub fn light_program(colour: [u8; 3], seconds: f64) -> Vec<u8> {
    const SET_COLOR: u8 = 0x04;
    const END: u8 = 0x00;
    let mut out = vec![SET_COLOR, colour[0], colour[1], colour[2]];
    let mut ticks = (seconds / LIGHT_TICK).ceil().max(0.0) as u64;
    loop {
        let byte = (ticks & 0x7f) as u8;
        ticks >>= 7;
        if ticks == 0 {
            out.push(byte);
            break;
        }
        out.push(byte | 0x80);
    }
    out.push(END);
    out
}

/// Standard base64 with padding (RFC 4648 §4), as the light program's `data` is written.
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(A[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Writes the archive of a show: every drone's trajectory (each from the show's start at
/// `takeoffTime` 0) and light program, `min_distance` (m, centre to centre) in its validation
/// settings, the limits the largest of the drones' vehicles.
pub fn write_show(
    drones: &[ShowDrone<'_>],
    tol: f64,
    min_distance: f64,
    title: &str,
) -> Result<(Vec<u8>, Summary), ExportError> {
    let mut files: Vec<(String, serde_json::Value)> = Vec::new();
    let mut swarm = Vec::new();
    let (mut max_alt, mut worst, mut segments, mut pieces) = (f64::NEG_INFINITY, 0.0_f64, 0, 0);
    let duration = drones.iter().map(|d| d.file.trajectory.duration()).fold(0.0, f64::max);
    for (k, d) in drones.iter().enumerate() {
        let (segs, err) = fit(d.file, tol);
        worst = worst.max(err);
        segments += segs.len();
        let traj = &d.file.trajectory;
        pieces += traj.pieces.len();
        let start = traj.eval(0.0, 0);
        let mut points = vec![serde_json::json!([0.0, r3(&start), []])];
        for s in &segs {
            points.push(serde_json::json!([s.t1, r3(&s.p[3]), [r3(&s.p[1]), r3(&s.p[2])]]));
        }
        let trajectory =
            serde_json::json!({ "version": 1, "points": points, "takeoffTime": 0.0, "landingTime": traj.duration() });
        max_alt = traj.sample(0.01).iter().map(|s| s.pos.z).fold(max_alt, f64::max);
        let dir = format!("drones/drone_{:02}", k + 1);
        let mut settings = serde_json::json!({
            "name": d.name,
            "home": [start.x, start.y, 0.0],
            "trajectory": { "$ref": format!("./{dir}/trajectory.json#") }
        });
        files.push((format!("{dir}/trajectory.json"), trajectory));
        if let Some(c) = d.colour {
            let lights = serde_json::json!({ "version": 1, "data": base64(&light_program(c, duration + 1.0)) });
            settings["lights"] = serde_json::json!({ "$ref": format!("./{dir}/lights.json#") });
            files.push((format!("{dir}/lights.json"), lights));
        }
        swarm.push(serde_json::json!({ "type": "generic", "settings": settings }));
    }
    let most = |f: fn(&crate::flight::Quadrotor) -> f64| drones.iter().map(|d| f(&d.file.vehicle)).fold(0.0, f64::max);
    let show = serde_json::json!({
        "version": 1,
        "settings": {
            "cues": { "version": 1, "items": [] },
            "validation": {
                "maxAltitude": (max_alt + 0.5).ceil(),
                "maxVelocityXY": most(|q| q.v_max),
                "maxVelocityZ": most(|q| q.v_max),
                "maxVelocityZUp": most(|q| q.v_max),
                "maxAccelerationXY": most(|q| q.thrust_max),
                "maxAccelerationZ": most(|q| q.thrust_max),
                "maxAccelerationZUp": most(|q| q.thrust_max - q.gravity),
                "maxYawRate": most(|q| q.omega_z_max.to_degrees()),
                "minDistance": min_distance
            }
        },
        "meta": { "title": title },
        "environment": { "type": "indoor" },
        "swarm": { "drones": swarm }
    });
    files.insert(0, ("show.json".into(), show));
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    let arc = |e: zip::result::ZipError| ExportError::Archive(e.to_string());
    for (name, value) in &files {
        zip.start_file(name.as_str(), opts).map_err(arc)?;
        let text = serde_json::to_vec_pretty(value).map_err(|e| ExportError::Archive(e.to_string()))?;
        zip.write_all(&text).map_err(|e| ExportError::Archive(e.to_string()))?;
    }
    let bytes = zip.finish().map_err(arc)?.into_inner();
    let notes = vec![format!(
        "{segments} cubic Bézier segments for {pieces} pieces{}, max position error {worst:.2e} m (tolerance {tol} m)",
        if drones.len() > 1 { format!(" of {} drones", drones.len()) } else { String::new() }
    )];
    Ok((bytes, Summary { items: segments, max_error: worst, notes }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_and_the_light_program_are_what_their_readers_decode() {
        // RFC 4648 §10's test vectors.
        for (plain, coded) in [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foobar", "Zm9vYmFy")] {
            assert_eq!(base64(plain.as_bytes()), coded);
        }
        // 300 s = 15000 ticks = 0x3a98: LEB128 0x98 0x75.
        assert_eq!(light_program([1, 2, 3], 300.0), vec![0x04, 1, 2, 3, 0x98, 0x75, 0x00]);
        assert_eq!(light_program([9, 8, 7], 0.02), vec![0x04, 9, 8, 7, 0x01, 0x00]);
    }
}
