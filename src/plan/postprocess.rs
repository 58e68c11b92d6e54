//! Post-processing (Sec. IV of the paper): dense frames → key frames → FIRI corridor → initial
//! times from the frames → hierarchical spatial-temporal optimization → a [`Trajectory`] and a
//! feasibility report checked against every limit and the exact geometry.
//!
//! - **Key frames**: the first frame, then every frame whose body z-axis has turned more than
//!   `alpha_deg` from the previous key frame, then the last frame. Their positions are
//!   waypoints (allowed to move `key_radius`) and their body-z the references of `L_att`.
//! - **Pieces**: the key frames plus every frame where the corridor passes from one polytope
//!   to the next split the frames into pieces; each piece's frames lie in one polytope, which
//!   becomes that piece's corridor, and its initial duration is its frames' time.
//! - **Ends**: the first and last frames are fixed; their velocity and acceleration come from
//!   the frames file (held exactly) or a least-squares cubic through the first (last) six
//!   frames, with the acceleration put on the frame's thrust axis and the thrust and speed
//!   clamped to the limits — an estimate the optimizer may depart from at a cost (soft ends).
//! - **Fallbacks**: when the result fails a check, retry with 30 % more time, then with key
//!   frames at half the threshold (denser references), then both, then the time factor
//!   squared; the best attempt is returned
//!   with `passed: false` and what failed, never as if it passed.
//! - **Holds** ([`LabeledFrames::holds`]): a hover within the flight is not left to the
//!   time-optimal solve (which would shrink it to nothing): the frames are cut at each hold into
//!   rest-to-rest flights, each post-processed alone, joined by exact constant pieces of the
//!   hold's length.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::base::{BoundaryState, FRAMES_FORMAT, FramesFile, Hold};
use crate::corridor::{Corridor, CorridorBuilder, CorridorError};
use crate::flight::rotation::r6_to_matrix;
use crate::flight::{Heading, Quadrotor};
use crate::minco::Piece;
use crate::minco::Trajectory;
use crate::optim::problem::{Problem, Settings, SoftEnd, Waypoint};
use crate::optim::report::{Report, Violation};
use crate::optim::spatial_temporal::{Solution, solve_until};
use crate::world::World;

/// Post-processing settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PostSettings {
    /// Key-frame threshold α (deg): a frame whose body z has turned more than this from the
    /// previous key frame becomes one.
    pub alpha_deg: f64,
    /// How far (m) a key frame's position may move.
    pub key_radius: f64,
    /// Period (s) of the precise clearance check of the result.
    pub clearance_dt: f64,
    /// Time factor of the "looser time" fallback.
    pub time_factor: f64,
    /// Whether to try the fallbacks.
    pub fallbacks: bool,
    /// The corridor (used where the caller builds the venue's [`CorridorBuilder`]).
    pub corridor: crate::corridor::CorridorSettings,
    /// The optimizer (its `attitude_tolerance_deg` is the key-attitude check).
    pub optim: Settings,
    /// Heading of the result (replaces the vehicle's): the frames' own headings are not used,
    /// only their thrust axes. Default [`Heading::FLOWN`], a transported nose that needs almost
    /// no yaw torque, which is what the airframe can track through aerobatics (see
    /// `reports/postprocess.md`).
    pub heading: Heading,
    /// Least collective thrust (m/s²) the result plans with, where it is above the vehicle's
    /// `thrust_min`: near zero thrust every correction of the position loop tilts the drone
    /// far (0.3 m/s² of correction is 8° at 2 m/s²) and the rotors have little differential
    /// thrust to turn with, so the tops of loops and split-S planned at the vehicle's minimum
    /// were the worst-tracked instants (`reports/postprocess.md`). The report still checks the
    /// vehicle's own limits.
    pub thrust_floor: f64,
}

impl Default for PostSettings {
    fn default() -> Self {
        PostSettings {
            alpha_deg: 15.0,
            key_radius: 0.5,
            clearance_dt: 0.01,
            time_factor: 1.3,
            fallbacks: true,
            corridor: Default::default(),
            optim: Settings { attitude_tolerance_deg: 20.0, ..Settings::default() },
            heading: Heading::FLOWN,
            thrust_floor: 4.0,
        }
    }
}

impl PostSettings {
    /// Checks the numbers a settings file can get wrong; the error names the field.
    pub fn validate(&self) -> Result<(), PostError> {
        let bad = |field: &str, expected: &str, got: f64| {
            Err(PostError::Input {
                field: format!("settings.{field}"),
                message: format!("expected {expected}, got {got}"),
            })
        };
        if !(self.alpha_deg.is_finite() && self.alpha_deg > 0.0 && self.alpha_deg < 180.0) {
            return bad("alpha_deg", "an angle in (0, 180) degrees", self.alpha_deg);
        }
        if !(self.key_radius.is_finite() && self.key_radius >= 0.0) {
            return bad("key_radius", "a distance >= 0 m", self.key_radius);
        }
        if !(self.clearance_dt.is_finite() && self.clearance_dt > 0.0) {
            return bad("clearance_dt", "a period > 0 s", self.clearance_dt);
        }
        if !(self.time_factor.is_finite() && self.time_factor >= 1.0) {
            return bad("time_factor", "a factor >= 1", self.time_factor);
        }
        if !(self.thrust_floor.is_finite() && self.thrust_floor >= 0.0) {
            return bad("thrust_floor", "a thrust >= 0 m/s²", self.thrust_floor);
        }
        Ok(())
    }
}

/// Frames ready for post-processing (world coordinates).
#[derive(Debug, Clone, PartialEq)]
pub struct LabeledFrames {
    /// Time between frames (s).
    pub dt: f64,
    /// Positions (m).
    pub pos: Vec<Vector3<f64>>,
    /// Attitudes.
    pub rot: Vec<Matrix3<f64>>,
    /// Primitive index of each frame.
    pub primitive: Vec<u32>,
    /// Boundary derivatives, if known.
    pub start: Option<BoundaryState>,
    /// Boundary derivatives, if known.
    pub end: Option<BoundaryState>,
    /// End in a hover: braking frames to rest are added after the last one
    /// ([`PostProcessor::braked`]) before anything else.
    pub hover: bool,
    /// Hovers within the flight ([`FramesFile::holds`]): at frame 0 (a start delay) or at a
    /// primitive's last frame, in frame order.
    pub holds: Vec<Hold>,
}

/// Why post-processing could not run at all (a failed check is a report, not an error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PostError {
    /// The frames are malformed.
    #[error("{field}: {message}")]
    Input {
        /// The offending field.
        field: String,
        /// What was expected and found.
        message: String,
    },
    /// A frame is inside an obstacle or closer to it than the drone radius.
    #[error("frame {frame} (primitive {primitive}, t = {t:.2} s) at ({:.2}, {:.2}, {:.2}) is {clearance:.3} m from {obstacle}, closer than the drone radius {radius} m: the frames are not collision-free", .point[0], .point[1], .point[2])]
    FrameInObstacle {
        /// Frame index.
        frame: usize,
        /// Its primitive.
        primitive: u32,
        /// Its time.
        t: f64,
        /// Its position.
        point: [f64; 3],
        /// Signed distance to the nearest surface.
        clearance: f64,
        /// What is nearest.
        obstacle: String,
        /// The drone radius.
        radius: f64,
    },
    /// The corridor could not be built.
    #[error("corridor: {0}")]
    Corridor(#[from] CorridorError),
    /// The optimization problem was invalid (a bug if it happens: the frames were validated).
    #[error("optimization problem: {0}")]
    Problem(String),
    /// [`PostProcessor::stop`] asked to stop (the frames being post-processed are no longer
    /// wanted).
    #[error("stopped: the frames are no longer wanted")]
    Stopped,
}

/// The shortest time step between frames a frames file may have (s).
pub const MIN_FRAME_DT: f64 = 1e-3;
/// The longest (s).
pub const MAX_FRAME_DT: f64 = 10.0;
/// The largest coordinate of a frame (m): far beyond any venue, and small enough that
/// differences and squares of positions stay finite.
pub const MAX_COORDINATE: f64 = 1e6;

impl LabeledFrames {
    /// Frames from a frames file, validated: `dt`, the counts of `r6` and `primitive`, finite
    /// values, and the scene name if the file gives one.
    pub fn from_file(f: &FramesFile, scene_name: &str) -> Result<LabeledFrames, PostError> {
        let input = |field: &str, message: String| PostError::Input { field: field.into(), message };
        if f.format != FRAMES_FORMAT {
            return Err(input("format", format!("expected {FRAMES_FORMAT:?}, found {:?}", f.format)));
        }
        if !(f.dt.is_finite() && (MIN_FRAME_DT..=MAX_FRAME_DT).contains(&f.dt)) {
            return Err(input(
                "dt",
                format!(
                    "expected a time step from {MIN_FRAME_DT} to {MAX_FRAME_DT} s (the model's is 0.1 s), found {}",
                    f.dt
                ),
            ));
        }
        let n = f.positions.len();
        if n < 2 {
            return Err(input("positions", format!("expected at least 2 frames, found {n}")));
        }
        if let Some(k) = f.positions.iter().position(|p| !p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE))
        {
            return Err(input(
                &format!("positions[{k}]"),
                format!("expected finite numbers within ±{MAX_COORDINATE} m, found {:?}", f.positions[k]),
            ));
        }
        if let Some(s) = &f.scene
            && s != scene_name
        {
            return Err(input(
                "scene",
                format!("the frames were made for the venue {s:?}, but the scene given is {scene_name:?}"),
            ));
        }
        let r6 = f.r6.as_ref().ok_or_else(|| {
            input(
                "r6",
                "expected the frames' attitudes (6-D rotations); post-processing needs their body z-axes".into(),
            )
        })?;
        if r6.len() != n {
            return Err(input("r6", format!("expected one attitude per frame ({n}), found {}", r6.len())));
        }
        let mut rot = Vec::with_capacity(n);
        for (k, r) in r6.iter().enumerate() {
            let (a, b) = (Vector3::new(r[0], r[1], r[2]), Vector3::new(r[3], r[4], r[5]));
            if !r.iter().all(|v| v.is_finite())
                || a.norm() < 1e-6
                || a.cross(&b).norm() < 1e-6 * a.norm() * b.norm().max(1e-12)
            {
                return Err(input(
                    &format!("r6[{k}]"),
                    format!("expected two finite, non-parallel, non-zero columns, found {r:?}"),
                ));
            }
            rot.push(r6_to_matrix(r));
        }
        let primitive = match &f.primitive {
            Some(p) if p.len() != n => {
                return Err(input("primitive", format!("expected one index per frame ({n}), found {}", p.len())));
            }
            Some(p) => {
                if let Some(k) = p.windows(2).position(|w| w[1] < w[0]) {
                    return Err(input(
                        &format!("primitive[{}]", k + 1),
                        "expected non-decreasing primitive indices".into(),
                    ));
                }
                p.clone()
            }
            None => vec![0; n],
        };
        let mut last_hold: Option<usize> = None;
        for (j, h) in f.holds.iter().enumerate() {
            let field = format!("holds[{j}]");
            if !(h.seconds.is_finite() && h.seconds > 0.0 && h.seconds <= crate::routine::MAX_HOLD) {
                return Err(input(
                    &format!("{field}.seconds"),
                    format!("expected a time > 0 and up to {} s, found {}", crate::routine::MAX_HOLD, h.seconds),
                ));
            }
            let at_seam = h.frame == 0 || h.frame + 1 == n || primitive.get(h.frame + 1) > primitive.get(h.frame);
            if h.frame >= n || !at_seam {
                return Err(input(
                    &format!("{field}.frame"),
                    format!("expected frame 0 or the last frame of a primitive (of {n} frames), found {}", h.frame),
                ));
            }
            if last_hold.is_some_and(|l| h.frame <= l) {
                return Err(input(&format!("{field}.frame"), "expected holds in increasing frame order".into()));
            }
            last_hold = Some(h.frame);
        }
        for (name, b) in [("start", &f.start), ("end", &f.end)] {
            if let Some(b) = b
                && !b.vel.iter().chain(&b.acc).chain(&b.jerk).all(|v| v.is_finite())
            {
                return Err(input(name, "expected finite velocity, acceleration and jerk".into()));
            }
        }
        Ok(LabeledFrames {
            dt: f.dt,
            pos: f.positions.iter().map(|p| Vector3::from(*p)).collect(),
            rot,
            primitive,
            start: f.start,
            end: f.end,
            hover: f.hover,
            holds: f.holds.clone(),
        })
    }

    /// Time of frame `k` in the flight (s): its frames' time and the holds before it.
    pub fn time(&self, k: usize) -> f64 {
        k as f64 * self.dt + self.holds.iter().filter(|h| h.frame < k).map(|h| h.seconds).sum::<f64>()
    }

    /// The hold at frame `k`, if there is one.
    pub fn hold_at(&self, k: usize) -> Option<&Hold> {
        self.holds.iter().find(|h| h.frame == k)
    }

    fn body_z(&self, k: usize) -> Vector3<f64> {
        self.rot[k].column(2).into_owned()
    }
}

/// One primitive's piece of a routine's post-processed flight ([`PostProcessor::run_segment`]).
#[derive(Debug, Clone)]
pub struct Segment {
    /// The primitive (0-based).
    pub primitive: usize,
    /// Index in the routine's frames of the segment's first frame (the seam it starts at).
    pub first_frame: usize,
    /// Its flight, corridor, problem and report (waypoint frames relative to `first_frame`).
    pub result: PostResult,
}

/// The state (velocity, acceleration, jerk) at the seam after primitive `i` (its last frame
/// `k`), held exactly by both segments it joins: a cubic fitted to the frames `k − 3 ..= k + 3`
/// (centred, so the derivatives are two-sided: the end estimate of one side alone flew the
/// room3 routine 20.8 s against 17.0 s, factory10 68.3 s against 58.4 s), its velocity within
/// the speed limit, its acceleration as fitted with the thrust magnitude brought into the
/// vehicle's range, and no jerk (a fitted jerk, ±20 m/s³ from 5 cm frame noise, flew no better).
/// Because it reads three frames of primitive `i + 1`, a change of primitive `i + 1` re-solves
/// segment `i` too.
fn seam_state(frames: &LabeledFrames, i: usize, quad: &Quadrotor) -> Result<BoundaryState, PostError> {
    let (_, k) = segment_range(frames, i).ok_or_else(|| PostError::Input {
        field: "primitive".into(),
        message: format!("no frames of primitive {i}"),
    })?;
    if frames.hold_at(k).is_some() {
        // The flight holds still here: both segments meet at rest.
        return Ok(BoundaryState::default());
    }
    let n = frames.pos.len();
    let (lo, hi) = (k.saturating_sub(SEAM_FIT), (k + SEAM_FIT).min(n - 1));
    let cols = 4;
    let mut ata = nalgebra::DMatrix::<f64>::zeros(cols, cols);
    let mut atb = nalgebra::DMatrix::<f64>::zeros(cols, 3);
    for j in lo..=hi {
        let t = j as f64 - k as f64;
        let pw: Vec<f64> = (0..cols).map(|e| t.powi(e as i32)).collect();
        for r in 0..cols {
            for c in 0..cols {
                ata[(r, c)] += pw[r] * pw[c];
            }
            for ax in 0..3 {
                atb[(r, ax)] += pw[r] * (frames.pos[j][ax] - frames.pos[k][ax]);
            }
        }
    }
    let coef = ata.lu().solve(&atb).unwrap_or_else(|| nalgebra::DMatrix::zeros(cols, 3));
    let dt = frames.dt;
    let mut vel = Vector3::from_fn(|ax, _| coef[(1, ax)] / dt);
    if vel.norm() > quad.v_max {
        vel *= quad.v_max / vel.norm();
    }
    let g = Vector3::new(0.0, 0.0, quad.gravity);
    let tau = Vector3::from_fn(|ax, _| 2.0 * coef[(2, ax)] / (dt * dt)) + g;
    let inset = 0.01 * (quad.thrust_max - quad.thrust_min);
    let f = tau.norm().clamp(quad.thrust_min + inset, quad.thrust_max - inset);
    let acc = tau.try_normalize(1e-9).unwrap_or_else(|| frames.body_z(k)) * f - g;
    Ok(BoundaryState { vel: vel.into(), acc: acc.into(), jerk: [0.0; 3] })
}

/// Constant decelerations (m/s²) the braking to a routine's final hover tries, in order: the
/// gentlest with room.
pub const BRAKE_GENTLE: [f64; 6] = [3.0, 5.0, 8.0, 12.0, 16.0, 20.0];

/// Those the braking before a hold tries, in order: a short stop (4 m/s stops in 1 m), so the
/// hold is near its target, gentler or harder only where that has no room.
pub const BRAKE_SHORT: [f64; 6] = [8.0, 12.0, 5.0, 16.0, 3.0, 20.0];

/// `frames` with braking frames to rest added after the last frame (of its primitive) and the
/// end held at rest (`hover` off, `end` at rest): what a flight that ends in a hover, or holds
/// still after a primitive, flies after its last target. The braking runs straight on along
/// the last velocity at the first constant deceleration of `decelerations` (m/s²,
/// [`BRAKE_GENTLE`] or [`BRAKE_SHORT`]) whose path stays in the venue and clear of its
/// obstacles by the drone radius and the safety margin, then holds level for 0.3 s; where none
/// fits after the last frame (a last primitive that runs at a wall), from one of the 10 frames
/// before it, the later ones dropped (the hover is then at the target, not beyond it). The
/// optimizer plans it like any piece (its frames are references, the rest is exact).
pub fn brake(
    frames: &LabeledFrames,
    world: &World,
    vehicle: &Quadrotor,
    decelerations: &[f64],
) -> Result<LabeledFrames, PostError> {
    let Some(&p0) = frames.pos.last() else {
        return Err(PostError::Input { field: "positions".into(), message: "expected frames to brake after".into() });
    };
    if let Some(out) = brake_after(frames, world, vehicle, decelerations) {
        return Ok(out);
    }
    // No room beyond the last frame (a last primitive that runs at a wall): brake from up
    // to 1 s before it instead, stopping at the target rather than beyond it.
    let prim = *frames.primitive.last().expect("as many labels as frames");
    let own = frames.primitive.iter().rev().take_while(|&&p| p == prim).count();
    let n = frames.pos.len();
    for back in 1..=10.min(own.saturating_sub(SEAM_FIT + 2)) {
        let cut = LabeledFrames {
            pos: frames.pos[..n - back].to_vec(),
            rot: frames.rot[..n - back].to_vec(),
            primitive: frames.primitive[..n - back].to_vec(),
            end: None,
            ..frames.clone()
        };
        if let Some(out) = brake_after(&cut, world, vehicle, decelerations) {
            return Ok(out);
        }
    }
    let end = frames.end.unwrap_or_else(|| estimate_end(frames, vehicle, true));
    let v = Vector3::from(end.vel);
    let speed = v.norm();
    let u = v / speed.max(1e-9);
    Err(PostError::Input {
        field: "end".into(),
        message: format!(
            "expected room to brake to a hover after the last frame ({:.1} m/s towards ({:.2}, {:.2}, {:.2}) at ({:.2}, {:.2}, {:.2})): the straight braking at up to 20 m/s², from the last frame or up to 1 s before it, leaves the venue or meets an obstacle; move the last target or let the routine end moving",
            speed, u.x, u.y, u.z, p0.x, p0.y, p0.z
        ),
    })
}

/// Braking frames after the last of `frames` (see [`Self::braked`]), `None` when no
/// deceleration finds room.
fn brake_after(
    frames: &LabeledFrames,
    world: &World,
    vehicle: &Quadrotor,
    decelerations: &[f64],
) -> Option<LabeledFrames> {
    let &p0 = frames.pos.last()?;
    let end = frames.end.unwrap_or_else(|| estimate_end(frames, vehicle, true));
    let v = Vector3::from(end.vel);
    let speed = v.norm();
    let need = world.scene.drone_radius + world.scene.safety_margin;
    let g = Vector3::new(0.0, 0.0, vehicle.gravity);
    let last = *frames.rot.last().expect("as many attitudes as frames");
    let prim = *frames.primitive.last().expect("as many labels as frames");
    // An attitude with body z along `z` and the last frame's nose as near as it goes.
    let attitude = |z: Vector3<f64>| {
        let x0 = last.column(0).into_owned();
        let x = (x0 - z * z.dot(&x0)).try_normalize(1e-6).unwrap_or_else(|| z.cross(&Vector3::y()).normalize());
        Matrix3::from_columns(&[x, z.cross(&x), z])
    };
    let mut out = frames.clone();
    out.hover = false;
    out.end = Some(BoundaryState::default());
    let dt = frames.dt;
    let hold = |out: &mut LabeledFrames, p: Vector3<f64>| {
        for _ in 0..3 {
            out.pos.push(p);
            out.rot.push(attitude(Vector3::z()));
            out.primitive.push(prim);
        }
    };
    if speed < 0.1 {
        hold(&mut out, p0);
        return Some(out);
    }
    let u = v / speed;
    for &decel in decelerations {
        let acc = -u * decel;
        let f = (acc + g).norm();
        if f > 0.8 * vehicle.thrust_max || f < vehicle.thrust_min {
            continue;
        }
        let stop = speed / decel;
        let steps = ((stop / dt).ceil() as usize).max(1);
        let path: Vec<Vector3<f64>> = (1..=steps)
            .map(|k| {
                let t = (k as f64 * dt).min(stop);
                p0 + v * t + acc * (0.5 * t * t)
            })
            .collect();
        let clear = path
            .iter()
            .zip(std::iter::once(&p0).chain(path.iter()))
            .all(|(b, a)| world.signed_distance(b) >= need && world.sweep(a, b, need).is_none());
        if !clear {
            continue;
        }
        let z = (acc + g) / f;
        for p in &path {
            out.pos.push(*p);
            out.rot.push(attitude(z));
            out.primitive.push(prim);
        }
        hold(&mut out, *path.last().expect("at least one step"));
        return Some(out);
    }
    None
}

/// Frames each side of a seam its state is fitted to ([`seam_state`]).
pub const SEAM_FIT: usize = 3;

/// Frames `(first, last)` of primitive `i`'s segment: from the last frame of primitive `i − 1`
/// (the first frame for primitive 0) to its own last.
fn segment_range(frames: &LabeledFrames, i: usize) -> Option<(usize, usize)> {
    let a = frames.primitive.iter().position(|&p| p as usize == i)?;
    let b = frames.primitive.iter().rposition(|&p| p as usize == i)?;
    Some((if i == 0 { 0 } else { a.saturating_sub(1) }, b))
}

/// Key frames: the first, every frame whose body z has turned more than `alpha_deg` from the
/// previous key, and the last.
pub fn keyframes(frames: &LabeledFrames, alpha_deg: f64) -> Vec<usize> {
    let n = frames.pos.len();
    let cos_a = alpha_deg.to_radians().cos();
    let mut keys = vec![0];
    for k in 1..n - 1 {
        let last = *keys.last().expect("non-empty");
        if frames.body_z(k).dot(&frames.body_z(last)) < cos_a {
            keys.push(k);
        }
    }
    keys.push(n - 1);
    keys
}

/// Velocity and acceleration at one end, from a least-squares cubic through up to six frames
/// (`from_end`: the last ones, time reversed and the velocity negated back), the acceleration
/// put on the frame's thrust axis with the thrust clamped to the vehicle's range.
fn estimate_end(frames: &LabeledFrames, quad: &Quadrotor, from_end: bool) -> BoundaryState {
    let n = frames.pos.len();
    let m = n.min(6);
    let idx: Vec<usize> = if from_end { (0..m).map(|i| n - 1 - i).collect() } else { (0..m).collect() };
    let deg = (m - 1).min(3);
    // Normal equations of the polynomial fit per axis (t in units of dt for conditioning).
    let cols = deg + 1;
    let mut ata = nalgebra::DMatrix::<f64>::zeros(cols, cols);
    let mut atb = nalgebra::DMatrix::<f64>::zeros(cols, 3);
    for (i, &k) in idx.iter().enumerate() {
        let t = i as f64;
        let pw: Vec<f64> = (0..cols).map(|e| t.powi(e as i32)).collect();
        for r in 0..cols {
            for c in 0..cols {
                ata[(r, c)] += pw[r] * pw[c];
            }
            for ax in 0..3 {
                atb[(r, ax)] += pw[r] * (frames.pos[k][ax] - frames.pos[idx[0]][ax]);
            }
        }
    }
    let coef = ata.lu().solve(&atb).unwrap_or_else(|| nalgebra::DMatrix::zeros(cols, 3));
    let dt = frames.dt;
    let sign = if from_end { -1.0 } else { 1.0 };
    let mut vel = Vector3::from_fn(|ax, _| if cols > 1 { coef[(1, ax)] / dt * sign } else { 0.0 });
    let acc_fit = Vector3::from_fn(|ax, _| if cols > 2 { 2.0 * coef[(2, ax)] / (dt * dt) } else { 0.0 });
    let speed = vel.norm();
    if speed > quad.v_max {
        vel *= quad.v_max / speed;
    }
    let g = Vector3::new(0.0, 0.0, quad.gravity);
    let z = frames.body_z(idx[0]);
    let inset = 0.01 * (quad.thrust_max - quad.thrust_min);
    let thrust = (acc_fit + g).dot(&z).clamp(quad.thrust_min + inset, quad.thrust_max - inset);
    let acc = z * thrust - g;
    BoundaryState { vel: vel.into(), acc: acc.into(), jerk: [0.0; 3] }
}

/// One primitive's (or the whole routine's) figures against the limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Primitive index (`None`: the whole trajectory).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub primitive: Option<u32>,
    /// Time span in the trajectory (s).
    pub t: [f64; 2],
    /// Highest speed (m/s).
    pub max_speed: f64,
    /// Thrust range (m/s²).
    pub thrust: [f64; 2],
    /// Highest |ω_xy| (rad/s).
    pub max_omega_xy: f64,
    /// Highest |ω_z| (rad/s).
    pub max_omega_z: f64,
    /// Single-rotor thrust range (N).
    #[serde(default)]
    pub rotor_thrust: [f64; 2],
    /// Smallest distance from the drone's center to any surface (m).
    pub min_clearance: f64,
    /// Largest corridor violation (m; ≤ 0 inside).
    pub corridor_violation: f64,
    /// Largest key-attitude error (deg).
    pub max_key_error_deg: f64,
}

/// The limits a report checks against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Speed (m/s).
    pub v_max: f64,
    /// Thrust range (m/s²).
    pub thrust: [f64; 2],
    /// |ω_xy| (rad/s).
    pub omega_xy: f64,
    /// |ω_z| (rad/s).
    pub omega_z: f64,
    /// Single-rotor thrust range (N): 0 to the vehicle's `rotor_thrust_max`, no tolerance.
    #[serde(default)]
    pub rotor_thrust: [f64; 2],
    /// Relative tolerance on the four above (the rotors' range has none).
    pub tolerance: f64,
    /// Least clearance: the drone radius (m).
    pub clearance: f64,
    /// Allowed corridor violation (m).
    pub corridor: f64,
    /// Allowed key-attitude error (deg).
    pub key_attitude_deg: f64,
}

/// What one attempt did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// What was tried.
    pub what: String,
    /// Whether it passed every check.
    pub passed: bool,
    /// What failed.
    pub failed: Vec<String>,
    /// Key frames, polytopes and pieces.
    pub keyframes: usize,
    /// Polytopes.
    pub polytopes: usize,
    /// Pieces.
    pub pieces: usize,
    /// Highest |ω_xy| and |ω_z| of this attempt's trajectory (rad/s).
    pub max_omega: [f64; 2],
    /// Wall time (s), the corridor (shared by all attempts) excluded.
    pub seconds: f64,
}

/// A failed check: which constraint, by how much, where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// `speed`, `thrust`, `omega_xy`, `omega_z`, `corridor`, `keyframe attitude`, `collision`, …
    pub constraint: String,
    /// The worst value.
    pub value: f64,
    /// Its limit.
    pub limit: f64,
    /// When (s, trajectory time).
    pub t: f64,
    /// Which primitive.
    pub primitive: u32,
    /// Where (m).
    pub point: [f64; 3],
}

/// The feasibility report of a post-processed trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeasibilityReport {
    /// Whether every check passed.
    pub passed: bool,
    /// The limits.
    pub limits: Limits,
    /// The whole trajectory.
    pub whole: Summary,
    /// Each primitive.
    pub primitives: Vec<Summary>,
    /// Every failed check (empty when passed).
    pub failures: Vec<Failure>,
    /// The attempts, in order; the last one is the result.
    pub attempts: Vec<Attempt>,
    /// The optimizer's own report of the chosen attempt (stages, iterations, every figure).
    pub optimizer: Report,
    /// Time spent building corridors (s).
    pub corridor_seconds: f64,
    /// Time spent optimizing (s).
    pub optimize_seconds: f64,
}

/// The result: the trajectory (check `report.passed`), its corridor and report.
#[derive(Debug, Clone)]
pub struct PostResult {
    /// The trajectory.
    pub trajectory: Trajectory,
    /// The polytopes, one per piece.
    pub corridor: Corridor,
    /// The optimization problem that was solved.
    pub problem: Problem,
    /// Frame index of each waypoint.
    pub waypoint_frames: Vec<usize>,
    /// Its report.
    pub report: FeasibilityReport,
    /// The vehicle the report checks and the trajectory is flown by (the problem's may plan
    /// with a raised thrust floor, [`PostSettings::thrust_floor`]).
    pub vehicle: Quadrotor,
}

impl PostResult {
    /// The trajectory file of the result (what `aerodm postprocess` and `aerodm plan` write): its
    /// trajectory, the vehicle it was judged for, the optimizer's report, the problem and `seed`.
    pub fn trajectory_file(&self, seed: Option<u64>) -> crate::optim::TrajectoryFile {
        let mut tf =
            crate::optim::TrajectoryFile::new(self.vehicle, self.trajectory.clone(), self.report.optimizer.clone())
                .with_problem(self.problem.clone());
        tf.seed = seed;
        tf
    }

    /// Its trajectory file ([`Self::trajectory_file`]) and the export gate's verdict on it
    /// ([`crate::export::gate::check`]: the limits re-checked, the flight simulated with `sim`),
    /// with what the gate cannot see alone (the clearance to the venue's exact geometry) from
    /// this report, and each failure's primitive.
    pub fn gate(
        &self,
        seed: Option<u64>,
        sim: &crate::sim::SimSettings,
    ) -> (crate::optim::TrajectoryFile, crate::export::gate::Gate) {
        use crate::export::gate::GateFailure;
        let file = self.trajectory_file(seed);
        let mut g = crate::export::gate::check(&file, sim);
        for f in &self.report.failures {
            if !g.failures.iter().any(|h| h.what == f.constraint) {
                g.push(GateFailure {
                    what: f.constraint.clone(),
                    value: f.value,
                    limit: f.limit,
                    t: f.t,
                    primitive: None,
                });
            }
        }
        // The primitive of a time: the last whose span starts at or before it.
        let spans = &self.report.primitives;
        for f in &mut g.failures {
            f.primitive = spans.iter().rev().find(|s| s.t[0] <= f.t + 1e-9).or(spans.first()).and_then(|s| s.primitive);
        }
        (file, g)
    }
}

/// Post-processing in one venue. The corridor builder holds the venue's obstacle samples
/// (built once per venue with [`CorridorBuilder::new`] and `settings.corridor`).
pub struct PostProcessor<'a, 'w> {
    /// The venue and its corridor builder.
    pub corridors: &'a CorridorBuilder<'w>,
    /// The vehicle.
    pub quad: Quadrotor,
    /// The settings.
    pub settings: PostSettings,
    /// Asked before every optimizer iteration; once it says stop, the run ends with
    /// [`PostError::Stopped`] ([`Self::run_incremental`]: `Ok(None)`). The editor's worker
    /// passes "is this revision still wanted", so an edit never waits for a solve of frames it
    /// replaced.
    pub stop: Option<&'a (dyn Fn() -> bool + Sync)>,
}

impl<'a, 'w> PostProcessor<'a, 'w> {
    /// Sets up post-processing with a venue's corridor builder.
    pub fn new(corridors: &'a CorridorBuilder<'w>, quad: Quadrotor, settings: PostSettings) -> PostProcessor<'a, 'w> {
        PostProcessor { corridors, quad: Quadrotor { heading: settings.heading, ..quad }, settings, stop: None }
    }

    /// The same, stopping when `stop` says so ([`Self::stop`]).
    pub fn with_stop(self, stop: &'a (dyn Fn() -> bool + Sync)) -> PostProcessor<'a, 'w> {
        PostProcessor { stop: Some(stop), ..self }
    }

    fn stopped(&self) -> bool {
        self.stop.is_some_and(|s| s())
    }

    fn world(&self) -> &World {
        self.corridors.world
    }

    /// The vehicle the trajectory is planned for: [`Self::quad`] with its thrust floor raised
    /// to `settings.thrust_floor` (never above the middle of its thrust range).
    pub fn planning_vehicle(&self) -> Quadrotor {
        let q = self.quad;
        let floor = self.settings.thrust_floor.min(0.5 * (q.thrust_min + q.thrust_max));
        Quadrotor { thrust_min: q.thrust_min.max(floor), ..q }
    }

    /// Checks that every frame is inside the flyable box and clear of obstacles by the drone
    /// radius.
    pub fn check_frames(&self, frames: &LabeledFrames) -> Result<(), PostError> {
        let world = self.world();
        let radius = world.scene.drone_radius;
        for (k, p) in frames.pos.iter().enumerate() {
            let (d, what) = world.nearest(p);
            if d < radius {
                return Err(PostError::FrameInObstacle {
                    frame: k,
                    primitive: frames.primitive[k],
                    t: frames.time(k),
                    point: (*p).into(),
                    clearance: d,
                    obstacle: what.map_or_else(
                        || "the venue bounds".to_string(),
                        |i| format!("obstacle {:?}", world.bodies[i].name),
                    ),
                    radius,
                });
            }
        }
        Ok(())
    }

    /// `frames` as post-processed: when they end in a hover ([`LabeledFrames::hover`]) and not
    /// already at rest in a hold, with [`brake`]'s frames to rest added after the last; else as
    /// given.
    pub fn braked<'f>(&self, frames: &'f LabeledFrames) -> Result<std::borrow::Cow<'f, LabeledFrames>, PostError> {
        use std::borrow::Cow;
        let n = frames.pos.len();
        if !frames.hover || n == 0 || frames.hold_at(n - 1).is_some() {
            return Ok(Cow::Borrowed(frames));
        }
        Ok(Cow::Owned(brake(frames, self.world(), &self.planning_vehicle(), &BRAKE_GENTLE)?))
    }

    /// The optimization problem for frames with the given key frames and corridor.
    pub fn problem(
        &self,
        frames: &LabeledFrames,
        keys: &[usize],
        corridor: &Corridor,
        time_factor: f64,
    ) -> (Problem, Vec<usize>) {
        let n = frames.pos.len();
        let mut cuts: Vec<usize> = keys.to_vec();
        cuts.extend(corridor.spans.iter().map(|s| s.0));
        cuts.push(0);
        cuts.push(n - 1);
        cuts.sort_unstable();
        cuts.dedup();
        let is_key: Vec<bool> = (0..n).map(|k| keys.binary_search(&k).is_ok()).collect();
        let waypoints: Vec<Waypoint> = cuts
            .iter()
            .enumerate()
            .map(|(i, &k)| {
                let inner = i > 0 && i + 1 < cuts.len();
                Waypoint {
                    pos: frames.pos[k].into(),
                    body_z: (inner && is_key[k]).then(|| frames.body_z(k).into()),
                    time: (i > 0).then(|| (k - cuts[i - 1]) as f64 * frames.dt * time_factor),
                    radius: (inner && is_key[k]).then_some(self.settings.key_radius),
                    yaw: None,
                }
            })
            .collect();
        // Each piece's frames lie in one polytope: the last whose span holds both ends.
        let polytopes = cuts
            .windows(2)
            .map(|w| {
                let j = corridor
                    .spans
                    .iter()
                    .rposition(|&(s, e)| s <= w[0] && w[1] <= e)
                    .expect("pieces are cut at every span boundary");
                corridor.polytopes[j].clone()
            })
            .collect();
        let vehicle = self.planning_vehicle();
        let start = frames.start.unwrap_or_else(|| estimate_end(frames, &vehicle, false));
        let end = frames.end.unwrap_or_else(|| estimate_end(frames, &vehicle, true));
        // An estimated end is soft: each derivative may move at a cost of 100 per standard
        // deviation² of its estimate from 5 cm frame noise (about 0.3 m/s, 2 m/s², 20 m/s³), as
        // much as 0.2 s of flight time costs.
        let soft = SoftEnd { vel: 100.0 / 0.09, acc: 100.0 / 4.0, jerk: 100.0 / 400.0 };
        let problem = Problem {
            description: Some("post-processed frames".into()),
            vehicle,
            start,
            end,
            soft_start: frames.start.is_none().then_some(soft),
            soft_end: frames.end.is_none().then_some(soft),
            waypoints,
            polytopes,
            bounds: None,
            yaw: None,
            settings: self.settings.optim,
        };
        (problem, cuts)
    }

    /// Post-processes frames into a checked trajectory.
    pub fn run(&self, frames: &LabeledFrames) -> Result<PostResult, PostError> {
        let frames = &*self.braked(frames)?;
        self.check_frames(frames)?;
        if !frames.holds.is_empty() {
            return self.run_held(frames);
        }
        let t0 = Instant::now();
        let corridor = self.corridors.along(&frames.pos)?;
        let corridor_seconds = t0.elapsed().as_secs_f64();
        let alpha = self.settings.alpha_deg;
        let mut plans = vec![("as given".to_string(), alpha, 1.0)];
        if self.settings.fallbacks {
            let f = self.settings.time_factor;
            plans.push((format!("{:.0} % more time", (f - 1.0) * 100.0), alpha, f));
            plans.push((format!("key frames at α = {:.1}°", alpha / 2.0), alpha / 2.0, 1.0));
            plans.push((
                format!("key frames at α = {:.1}° and {:.0} % more time", alpha / 2.0, (f - 1.0) * 100.0),
                alpha / 2.0,
                f,
            ));
            plans.push((format!("{:.0} % more time", (f * f - 1.0) * 100.0), alpha, f * f));
        }
        let mut attempts = Vec::new();
        let mut best: Option<(usize, PostResult)> = None;
        let mut optimize_seconds = 0.0;
        for (what, alpha, factor) in plans {
            let ta = Instant::now();
            let keys = keyframes(frames, alpha);
            let (problem, cuts) = self.problem(frames, &keys, &corridor, factor);
            let solved =
                solve_until(&problem, None, &|| self.stopped()).map_err(|e| PostError::Problem(e.to_string()))?;
            let Some(Solution { trajectory, report }) = solved else {
                return Err(PostError::Stopped);
            };
            let pieces = problem.pieces();
            let max_omega = [report.max_omega_xy, report.max_omega_z];
            let result = self.checked(
                frames,
                trajectory,
                corridor.clone(),
                problem,
                cuts,
                report,
                Vec::new(),
                corridor_seconds,
                0.0,
            );
            let seconds = ta.elapsed().as_secs_f64();
            optimize_seconds += seconds;
            let passed = result.report.passed;
            let mut failed: Vec<String> = result.report.failures.iter().map(|f| f.constraint.clone()).collect();
            failed.dedup();
            attempts.push(Attempt {
                what,
                passed,
                failed,
                keyframes: keys.len(),
                polytopes: corridor.polytopes.len(),
                pieces,
                max_omega,
                seconds,
            });
            let score = result.report.failures.len();
            if best.as_ref().is_none_or(|(s, _)| score < *s) {
                best = Some((score, result));
            }
            if passed {
                break;
            }
        }
        let (_, mut result) = best.expect("at least one attempt");
        result.report.attempts = attempts;
        result.report.optimize_seconds = optimize_seconds;
        Ok(result)
    }

    /// Post-processes primitive `i` of `frames` alone: its frames from the seam frame it starts
    /// at (the last of primitive `i − 1`; the first frame for primitive 0) to its last. Each
    /// seam between two primitives is held exactly at the state the frames give there
    /// ([`seam_state`], fitted to [`SEAM_FIT`] frames either side), so segment `i` depends on
    /// the frames of primitive `i` and those within [`SEAM_FIT`] of its seams only, and the
    /// segments of a routine can be solved in any order; the routine's own start and end are as
    /// [`Self::run`] has them.
    pub fn run_segment(&self, frames: &LabeledFrames, i: usize) -> Result<Segment, PostError> {
        let frames = &*self.braked(frames)?;
        let (first, last) = segment_range(frames, i).ok_or_else(|| PostError::Input {
            field: "primitive".into(),
            message: format!("no frames of primitive {i}"),
        })?;
        let is_last = last + 1 == frames.pos.len();
        let vehicle = self.planning_vehicle();
        let rest = Some(BoundaryState::default());
        let start = match first {
            0 if frames.hold_at(0).is_some() => rest,
            0 => frames.start,
            _ => Some(seam_state(frames, i - 1, &vehicle)?),
        };
        let end = match is_last {
            true if frames.hold_at(last).is_some() => rest,
            true => frames.end,
            false => Some(seam_state(frames, i, &vehicle)?),
        };
        let sub = LabeledFrames {
            dt: frames.dt,
            pos: frames.pos[first..=last].to_vec(),
            rot: frames.rot[first..=last].to_vec(),
            primitive: vec![i as u32; last + 1 - first],
            start,
            end,
            hover: false,
            holds: Vec::new(),
        };
        let result = self.run(&sub)?;
        Ok(Segment { primitive: i, first_frame: first, result })
    }

    /// The routine's flight from its primitives' segments, in order (segment `i` starting where
    /// segment `i − 1` ends, as [`Self::run_segment`] makes them), with the holds between them:
    /// pieces, waypoints, corridor and key attitudes joined ([`Self::join`]), and every check of
    /// [`Self::run`] made again over the whole flight (every limit, the corridor, the key
    /// attitudes, the clearance along all of it).
    pub fn assemble(&self, frames: &LabeledFrames, segments: &[Segment]) -> Result<PostResult, PostError> {
        let frames = &*self.braked(frames)?;
        let parts: Vec<(usize, String, &PostResult)> =
            segments.iter().map(|s| (s.first_frame, format!("primitive {}", s.primitive + 1), &s.result)).collect();
        self.join(frames, &parts, "post-processed frames, primitive by primitive")
    }

    /// Frames with holds ([`LabeledFrames::holds`]; braked already): cut at each hold into
    /// flights from rest to rest, each post-processed alone ([`Self::run`]), joined with the
    /// holds' exact hovers between them.
    fn run_held(&self, frames: &LabeledFrames) -> Result<PostResult, PostError> {
        let n = frames.pos.len();
        let mut bounds = vec![0];
        bounds.extend(frames.holds.iter().map(|h| h.frame).filter(|&k| k > 0 && k + 1 < n));
        bounds.push(n - 1);
        let rest = Some(BoundaryState::default());
        let mut parts = Vec::new();
        for w in bounds.windows(2) {
            let (a, b) = (w[0], w[1]);
            let sub = LabeledFrames {
                dt: frames.dt,
                pos: frames.pos[a..=b].to_vec(),
                rot: frames.rot[a..=b].to_vec(),
                primitive: frames.primitive[a..=b].to_vec(),
                start: if frames.hold_at(a).is_some() { rest } else { frames.start },
                end: if frames.hold_at(b).is_some() { rest } else { frames.end },
                hover: false,
                holds: Vec::new(),
            };
            let label = format!("frames {a}–{b}");
            parts.push((a, label, self.run(&sub)?));
        }
        let parts: Vec<(usize, String, &PostResult)> = parts.iter().map(|(a, l, r)| (*a, l.clone(), r)).collect();
        self.join(frames, &parts, "post-processed frames, rest to rest between the holds")
    }

    /// One flight from consecutive parts (each `(first frame, label, result)`, its waypoint
    /// frames relative to its first frame, each starting where the one before ends) and the
    /// holds of `frames` at their ends (and at frame 0): the pieces in order, each hold an exact
    /// constant piece of its length; waypoints, polytopes, corridor, yaw knots and the
    /// optimizer's stages and attempts (named by the part's label) joined; then every check
    /// made on the whole.
    fn join(
        &self,
        frames: &LabeledFrames,
        parts: &[(usize, String, &PostResult)],
        description: &str,
    ) -> Result<PostResult, PostError> {
        let Some(&(_, _, head)) = parts.first() else {
            return Err(PostError::Input { field: "segments".into(), message: "expected at least one".into() });
        };
        let mut traj = Trajectory { pieces: Vec::new(), yaw: Vec::new() };
        let mut problem = head.problem.clone();
        problem.waypoints.clear();
        problem.polytopes.clear();
        problem.description = Some(description.into());
        let mut corridor = Corridor { polytopes: Vec::new(), spans: Vec::new() };
        let mut cuts: Vec<usize> = Vec::new();
        let mut attempts = Vec::new();
        let (mut corridor_seconds, mut optimize_seconds) = (0.0, 0.0);
        let coeffs = head.trajectory.pieces.first().map_or(8, |p| p.coeffs.len());
        // A hold at frame `k`: the drone still where the flight so far ends, for its length.
        let hover = |traj: &mut Trajectory, problem: &mut Problem, cuts: &mut Vec<usize>, k: usize, next: &Problem| {
            let Some(h) = frames.hold_at(k) else { return };
            let pos = if traj.pieces.is_empty() { frames.pos[k] } else { traj.eval(traj.duration(), 0) };
            let still = Waypoint { pos: pos.into(), body_z: None, time: None, radius: None, yaw: None };
            if cuts.is_empty() {
                problem.waypoints.push(still.clone());
                cuts.push(k);
                traj.yaw.extend(head.trajectory.yaw.first().copied());
            }
            let polytope = problem.polytopes.last().or(next.polytopes.first()).cloned();
            problem.polytopes.extend(polytope);
            problem.waypoints.push(Waypoint { time: Some(h.seconds), ..still });
            cuts.push(k);
            traj.pieces.push(Piece::hover(pos, h.seconds, coeffs));
            if let Some(&y) = traj.yaw.last() {
                traj.yaw.push(y);
            }
        };
        hover(&mut traj, &mut problem, &mut cuts, 0, &head.problem);
        for &(first, ref label, r) in parts {
            let skip = usize::from(!cuts.is_empty());
            traj.pieces.extend(r.trajectory.pieces.iter().cloned());
            // Yaw knots (one per piece boundary) shifted to meet the previous part's last.
            if !r.trajectory.yaw.is_empty() {
                let shift = traj.yaw.last().map_or(0.0, |y| y - r.trajectory.yaw[0]);
                traj.yaw.extend(r.trajectory.yaw.iter().skip(skip).map(|y| y + shift));
            }
            problem.waypoints.extend(r.problem.waypoints.iter().skip(skip).cloned());
            problem.polytopes.extend(r.problem.polytopes.iter().cloned());
            cuts.extend(r.waypoint_frames.iter().skip(skip).map(|k| k + first));
            corridor.polytopes.extend(r.corridor.polytopes.iter().cloned());
            corridor.spans.extend(r.corridor.spans.iter().map(|(a, b)| (a + first, b + first)));
            attempts.extend(r.report.attempts.iter().cloned().map(|mut a| {
                a.what = format!("{label}: {}", a.what);
                a
            }));
            corridor_seconds += r.report.corridor_seconds;
            optimize_seconds += r.report.optimize_seconds;
            let last = first + r.waypoint_frames.last().copied().unwrap_or(0);
            if last > 0 {
                hover(&mut traj, &mut problem, &mut cuts, last, &r.problem);
            }
        }
        let tail = &parts[parts.len() - 1].2.problem;
        (problem.end, problem.soft_end) = (tail.end, tail.soft_end);
        if traj.yaw.len() != traj.pieces.len() + 1 {
            traj.yaw.clear();
        }
        let mut report = crate::optim::report::post_check(&problem, &traj);
        // The optimizer's stages of every part (of the attempt each kept), named by its label.
        for (_, label, r) in parts {
            let r = &r.report.optimizer;
            report.stages.extend(r.stages.iter().cloned().map(|mut s| {
                s.name = format!("{label}: {}", s.name);
                s
            }));
            report.retries += r.retries;
            report.total_seconds += r.total_seconds;
        }
        Ok(self.checked(frames, traj, corridor, problem, cuts, report, attempts, corridor_seconds, optimize_seconds))
    }

    /// A trajectory with every check of [`Self::check`] made on it, as a result.
    #[allow(clippy::too_many_arguments)]
    fn checked(
        &self,
        frames: &LabeledFrames,
        trajectory: Trajectory,
        corridor: Corridor,
        problem: Problem,
        cuts: Vec<usize>,
        report: Report,
        attempts: Vec<Attempt>,
        corridor_seconds: f64,
        optimize_seconds: f64,
    ) -> PostResult {
        // The optimizer's own check judges the planning vehicle (its thrust floor raised, a
        // margin of the plan); the report judges what the vehicle can do.
        let vehicle = crate::optim::report::post_check(&Problem { vehicle: self.quad, ..problem.clone() }, &trajectory);
        let (failures, whole, primitives) = self.check(frames, &problem, &cuts, &trajectory, &vehicle);
        PostResult {
            trajectory,
            corridor,
            problem,
            waypoint_frames: cuts,
            vehicle: self.quad,
            report: FeasibilityReport {
                passed: failures.is_empty(),
                limits: self.limits(),
                whole,
                primitives,
                failures,
                attempts,
                optimizer: report,
                corridor_seconds,
                optimize_seconds,
            },
        }
    }

    /// Post-processes `frames` primitive by primitive, keeping the segments of `kept` (those of
    /// its leading primitives, made from frames that agree with these up to [`SEAM_FIT`] frames
    /// past the last kept segment's end: after an edit of primitive k, segments 0..k−1 at most)
    /// and making the rest;
    /// `on_segment` sees each new one and may stop the run (`false`: `Ok(None)`). Returns the
    /// segments and the assembled, whole-checked flight.
    pub fn run_incremental(
        &self,
        frames: &LabeledFrames,
        kept: &[Segment],
        on_segment: &mut dyn FnMut(&Segment) -> bool,
    ) -> Result<Option<(Vec<Segment>, PostResult)>, PostError> {
        let frames = &*self.braked(frames)?;
        let n = frames.primitive.last().map_or(0, |&p| p as usize + 1);
        let mut segments: Vec<Segment> = kept.iter().take(n).cloned().collect();
        // The segments are independent: each core takes the next one as it becomes free (their
        // costs differ by 5×, so pairs solved in lockstep would idle a core), and this thread
        // reports them in order as they come, solving too while none has come.
        let next = AtomicUsize::new(segments.len());
        let halt = AtomicBool::new(false);
        let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<Segment, PostError>)>();
        let mut outcome: Result<(), Option<PostError>> = Ok(());
        rayon::in_place_scope(|scope| {
            for _ in segments.len()..n {
                let (tx, next, halt) = (tx.clone(), &next, &halt);
                scope.spawn(move |_| {
                    if !halt.load(Ordering::Relaxed) {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let _ = tx.send((i, self.run_segment(frames, i)));
                    }
                });
            }
            drop(tx);
            let mut ready = std::collections::BTreeMap::new();
            while segments.len() < n {
                let got = match rx.try_recv() {
                    Ok(m) => Some(m),
                    Err(TryRecvError::Disconnected) => break,
                    Err(TryRecvError::Empty) => match rayon::yield_now() {
                        Some(rayon::Yield::Executed) => None,
                        _ => match rx.recv_timeout(Duration::from_millis(5)) {
                            Ok(m) => Some(m),
                            Err(RecvTimeoutError::Timeout) => None,
                            Err(RecvTimeoutError::Disconnected) => break,
                        },
                    },
                };
                if let Some((i, r)) = got {
                    ready.insert(i, r);
                }
                while let Some(r) = ready.remove(&segments.len()) {
                    let done = match r {
                        Ok(seg) if on_segment(&seg) => {
                            segments.push(seg);
                            continue;
                        }
                        Ok(_) | Err(PostError::Stopped) => Err(None),
                        Err(e) => Err(Some(e)),
                    };
                    outcome = done;
                    halt.store(true, Ordering::Relaxed);
                    return;
                }
            }
        });
        match outcome {
            Err(None) => return Ok(None),
            Err(Some(e)) => return Err(e),
            Ok(()) if segments.len() < n => return Ok(None),
            Ok(()) => {}
        }
        let post = self.assemble(frames, &segments)?;
        Ok(Some((segments, post)))
    }

    fn limits(&self) -> Limits {
        let q = &self.quad;
        let s = &self.settings.optim;
        Limits {
            v_max: q.v_max,
            thrust: [q.thrust_min, q.thrust_max],
            omega_xy: q.omega_xy_max,
            omega_z: q.omega_z_max,
            rotor_thrust: [0.0, q.rotor_thrust_max],
            tolerance: s.limit_tolerance,
            clearance: self.world().scene.drone_radius,
            corridor: s.corridor_tolerance,
            key_attitude_deg: s.attitude_tolerance_deg,
        }
    }

    /// Every check of a result: the optimizer's post-check (limits, corridor, key attitudes,
    /// attitude continuity) and the precise collision check against the exact geometry; the
    /// figures per primitive and whole.
    fn check(
        &self,
        frames: &LabeledFrames,
        problem: &Problem,
        cuts: &[usize],
        traj: &Trajectory,
        report: &Report,
    ) -> (Vec<Failure>, Summary, Vec<Summary>) {
        let world = self.world();
        let radius = world.scene.drone_radius;
        // Primitive of a trajectory time: that of the piece's last frame (a piece from a seam —
        // the last frame of the primitive before — flies the next primitive; a hold's hover is
        // the held primitive's).
        let primitive_at = |t: f64| {
            let (piece, _) = traj.locate(t);
            frames.primitive[cuts[(piece + 1).min(cuts.len() - 1)]]
        };
        let mut failures: Vec<Failure> = report
            .violations
            .iter()
            .map(|v: &Violation| Failure {
                constraint: v.constraint.clone(),
                value: v.value,
                limit: v.limit,
                t: v.t,
                primitive: primitive_at(v.t),
                point: traj.eval(v.t, 0).into(),
            })
            .collect();
        let check = world.check_trajectory(traj, self.settings.clearance_dt, radius);
        if let Some(c) = &check.collision {
            failures.push(Failure {
                constraint: format!("collision with {} ({})", c.obstacle, c.kind),
                value: check.min_clearance,
                limit: radius,
                t: c.t,
                primitive: primitive_at(c.t),
                point: c.point,
            });
        }
        // Per-primitive figures over the pieces that start in each primitive.
        let mut track = crate::minco::AttitudeTrack::new(traj, &self.quad);
        let n_prim = frames.primitive.last().map_or(1, |&p| p as usize + 1);
        let mut sums: Vec<Option<Summary>> = vec![None; n_prim];
        let blank = |p: Option<u32>, t: f64| Summary {
            primitive: p,
            t: [t, t],
            max_speed: 0.0,
            thrust: [f64::INFINITY, 0.0],
            max_omega_xy: 0.0,
            max_omega_z: 0.0,
            rotor_thrust: [f64::INFINITY, f64::NEG_INFINITY],
            min_clearance: f64::INFINITY,
            corridor_violation: f64::NEG_INFINITY,
            max_key_error_deg: 0.0,
        };
        let mut whole = blank(None, 0.0);
        let samples: Vec<_> = track.samples(problem.settings.check_dt).collect();
        for sample in samples {
            let (s, fo) = (sample.state, sample.flat);
            let rotors = fo.as_ref().map(|o| {
                let u = self.quad.rotor_thrusts_for(o.thrust, &o.omega, &track.angular_acceleration(s.t, o));
                (u.min(), u.max())
            });
            let t = s.t;
            let prim = primitive_at(t);
            let clearance = world.signed_distance(&s.pos);
            let corr = problem.polytopes[sample.piece].violation(&s.pos);
            for sum in [sums[prim as usize].get_or_insert_with(|| blank(Some(prim), t)), &mut whole] {
                sum.t[1] = t;
                sum.max_speed = sum.max_speed.max(s.vel.norm());
                sum.min_clearance = sum.min_clearance.min(clearance);
                sum.corridor_violation = sum.corridor_violation.max(corr);
                if let Some(fo) = &fo {
                    sum.thrust = [sum.thrust[0].min(fo.thrust), sum.thrust[1].max(fo.thrust)];
                    sum.max_omega_xy = sum.max_omega_xy.max(fo.omega.xy().norm());
                    sum.max_omega_z = sum.max_omega_z.max(fo.omega.z.abs());
                }
                if let Some((lo, hi)) = rotors {
                    sum.rotor_thrust = [sum.rotor_thrust[0].min(lo), sum.rotor_thrust[1].max(hi)];
                }
            }
        }
        for &(i, err) in &report.keyframe_errors_deg {
            let prim = frames.primitive[cuts[i]];
            if let Some(s) = sums[prim as usize].as_mut() {
                s.max_key_error_deg = s.max_key_error_deg.max(err);
            }
            whole.max_key_error_deg = whole.max_key_error_deg.max(err);
        }
        whole.min_clearance = whole.min_clearance.min(check.min_clearance);
        let primitives = sums.into_iter().flatten().collect();
        (failures, whole, primitives)
    }
}
