//! Flights sampled into frames: the model's frame (`x = [s, p, r] ∈ R¹⁰` every [`DT`] = 0.1 s:
//! the padding flag `s` — 0 real, 1 padding —, the position `p` and the continuous 6-D rotation
//! `r`, the first two columns of `R_wb`, [`crate::flight::rotation::matrix_to_r6`]), a
//! trajectory sampled at the frames' times ([`Frames`]) and the frames file every stage reads
//! and writes ([`FramesFile`]).
//!
//! The family of sampled flights, by what they are for:
//!
//! | type | what |
//! | --- | --- |
//! | [`Frame`] | one frame as the model sees it (`f32`, 6-D rotation) |
//! | [`Frames`] | positions and attitudes every [`DT`] (a trajectory at the frames' times) |
//! | [`FramesFile`] | frames on disk, with primitive labels and boundary states |
//! | `plan::LabeledFrames` | frames checked and ready for post-processing, each labelled with its primitive |
//! | `plan::generate::FrameChain` | the frames of a routine as the model grows it, primitive by primitive |
//! | [`crate::minco::Sample`] | a trajectory's dense sampling for checks (every 10 ms: state, thrust, attitude, rates) |

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::BoundaryState;
use crate::flight::Quadrotor;
use crate::flight::rotation::{matrix_to_r6, r6_to_matrix};
use crate::minco::Trajectory;

/// Format tag of frames files.
pub const FRAMES_FORMAT: &str = "aerodm.frames";

/// Time between frames (s).
pub const DT: f64 = 0.1;
/// Values per frame.
pub const FRAME_DIM: usize = 10;

/// One frame as stored.
pub type Frame = [f32; FRAME_DIM];

/// A trajectory sampled every [`DT`]: positions and attitudes.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    /// Positions (m, world).
    pub pos: Vec<Vector3<f64>>,
    /// Attitudes `R_wb`.
    pub rot: Vec<Matrix3<f64>>,
}

impl Frames {
    /// Samples `traj` flown by `quad` at `0, DT, 2 DT, …` up to its duration, or `None` if
    /// the attitude is singular at a sample.
    pub fn from_trajectory(traj: &Trajectory, quad: &Quadrotor) -> Option<Frames> {
        let mut track = crate::minco::AttitudeTrack::new(traj, quad);
        let n = (traj.duration() / DT + 1e-9).floor() as usize + 1;
        let mut pos = Vec::with_capacity(n);
        let mut rot = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 * DT;
            pos.push(traj.eval(t, 0));
            rot.push(track.flat_output(t)?.rotation);
        }
        Some(Frames { pos, rot })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// The frame at index `i` with positions relative to `origin`.
    pub(crate) fn frame(&self, i: usize, origin: &Vector3<f64>, pad: bool) -> Frame {
        make_frame(pad, &(self.pos[i] - origin), &self.rot[i])
    }
}

/// A frame from its parts.
pub fn make_frame(pad: bool, p: &Vector3<f64>, r: &Matrix3<f64>) -> Frame {
    let r6 = matrix_to_r6(r);
    let mut f = [0.0f32; FRAME_DIM];
    f[0] = if pad { 1.0 } else { 0.0 };
    for k in 0..3 {
        f[1 + k] = p[k] as f32;
    }
    for k in 0..6 {
        f[4 + k] = r6[k] as f32;
    }
    f
}

/// Position of a frame.
pub fn frame_pos(f: &Frame) -> Vector3<f64> {
    Vector3::new(f[1] as f64, f[2] as f64, f[3] as f64)
}

/// Attitude of a frame (Gram–Schmidt of its 6-D rotation: a proper rotation for any input).
pub fn frame_rot(f: &Frame) -> Matrix3<f64> {
    let mut r6 = [0.0; 6];
    for k in 0..6 {
        r6[k] = f[4 + k] as f64;
    }
    r6_to_matrix(&r6)
}

/// How far frame `c` departs from where the two frames before it, `a` and `b`, put it going on
/// as they went: the position's second difference `|c − 2b + a|` (m) and the angle (rad) between
/// `c`'s attitude and `b`'s turned once more by the turn from `a` to `b`. A seam at a junction
/// is a large departure; steady flight, even a fast roll, departs little.
pub fn departure(a: &Frame, b: &Frame, c: &Frame) -> (f64, f64) {
    let (pa, pb, pc) = (frame_pos(a), frame_pos(b), frame_pos(c));
    let (ra, rb) = (frame_rot(a), frame_rot(b));
    let predicted = rb * ra.transpose() * rb;
    ((pc - 2.0 * pb + pa).norm(), crate::flight::rotation::rotation_angle(&predicted, &frame_rot(c)))
}

/// Body z-axis of a frame.
pub fn frame_body_z(f: &Frame) -> Vector3<f64> {
    frame_rot(f).column(2).into_owned()
}

/// Timed frames, as a file: what the sampler and the generator write and what post-processing
/// reads (`aerodm scene check` accepts these as well as trajectories). Only `dt` and the
/// positions are required; the attitudes carry the key body-z for post-processing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesFile {
    /// Always [`FRAMES_FORMAT`].
    pub format: String,
    /// Time between frames (s).
    pub dt: f64,
    /// Frame positions in the world (m).
    pub positions: Vec<[f64; 3]>,
    /// Attitudes as the 6-D rotation: the first two columns of R_wb, `[x_b, y_b]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r6: Option<Vec<[f64; 6]>>,
    /// The primitive each frame belongs to (0, 1, …), for per-primitive reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub primitive: Option<Vec<u32>>,
    /// The maneuver of each primitive, by name (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub maneuvers: Option<Vec<String>>,
    /// The venue the frames were made for (its scene `name`); checked against the scene given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// Velocity and acceleration at the first frame; estimated from the frames if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<BoundaryState>,
    /// Velocity and acceleration at the last frame; estimated from the frames if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<BoundaryState>,
    /// The seed that made them, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The flight ends in a hover: post-processing adds the braking after the last frame, to
    /// rest (a routine's default; frames of one primitive end moving).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hover: bool,
    /// Where the flight holds still: at each of these frames the drone is at rest and hovers
    /// there for `seconds` before going on (a routine's start delay at frame 0, a primitive's
    /// hold at its last frame). The hover's time is not in the frames; post-processing flies
    /// it exactly.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub holds: Vec<Hold>,
}

/// A hover within a flight ([`FramesFile::holds`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hold {
    /// The frame (index into the positions) the drone is at rest at.
    pub frame: usize,
    /// How long it stays (s).
    pub seconds: f64,
}

impl FramesFile {
    /// Frames with positions only.
    pub fn new(dt: f64, positions: Vec<[f64; 3]>) -> FramesFile {
        FramesFile {
            format: FRAMES_FORMAT.into(),
            dt,
            positions,
            r6: None,
            primitive: None,
            maneuvers: None,
            scene: None,
            start: None,
            end: None,
            seed: None,
            hover: false,
            holds: Vec::new(),
        }
    }
}
