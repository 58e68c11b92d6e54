//! The expert dataset of aerobatic primitives (paper Sec. III-B, V-A).
//!
//! **Frames.** A frame is `x = [s, p, r] ∈ R¹⁰` every [`crate::base::DT`] = 0.1 s: the padding flag `s`
//! (0 real, 1 padding), the position `p` and the continuous 6-D rotation `r` (the first two
//! columns of `R_wb`, [`crate::flight::rotation::matrix_to_r6`]).
//!
//! **Frame of reference.** Positions are relative to the *last history frame* (the
//! primitive's start), with the world's axes; rotations are the world attitude. Translation
//! is an exact symmetry of flight, so removing it costs nothing and makes every primitive
//! start at the origin; rotations about the vertical are a symmetry too, but the model sees
//! them in the world's axes (as the paper does, which is why it augments by z-rotations):
//! the obstacle guidance of the sampler differentiates a world-frame signed distance field,
//! so a world-axis output needs no rotation in the gradient path, and gravity stays `−z`.
//!
//! **Primitive.** [`HISTORY`] = 5 frames ending at the start (the conditioning history),
//! [`HORIZON`] = 60 frames after it (`length` of them real, the rest padding that repeats
//! the last real state with `s = 1`), the target = position of the last real frame, and the
//! action = the maneuver's id.

pub mod expert;
pub mod figures;
pub mod manifest;
pub mod store;

use nalgebra::{Rotation3, Vector3};

use crate::base::{Frame, Frames};

/// History frames (the last one is the primitive's start).
pub const HISTORY: usize = 5;
/// Frames of a primitive (`N_a`).
pub const HORIZON: usize = 60;
/// One training example.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    /// The [`HISTORY`] frames ending at the start (relative to the last one).
    pub history: [Frame; HISTORY],
    /// The [`HORIZON`] frames after the start.
    pub frames: [Frame; HORIZON],
    /// Position of the last real frame (m, relative to the start).
    pub target: [f32; 3],
    /// Maneuver id (or [`NO_ACTION`]).
    pub action: u32,
    /// Real frames (1..=HORIZON).
    pub length: u32,
}

/// Action id of a plain transit (the classifier's "none").
pub const NO_ACTION: u32 = u32::MAX;

impl Primitive {
    /// The primitive of `sampled` that starts at frame `start` (the last history frame) and
    /// ends at frame `end` (its last real frame). Needs `start ≥ HISTORY − 1` and
    /// `1 ≤ end − start ≤ HORIZON`.
    pub fn slice(sampled: &Frames, start: usize, end: usize, action: u32) -> Option<Primitive> {
        let length = end.checked_sub(start)?;
        if start + 1 < HISTORY || length == 0 || length > HORIZON || end >= sampled.len() {
            return None;
        }
        let origin = sampled.pos[start];
        let history = std::array::from_fn(|k| sampled.frame(start + 1 + k - HISTORY, &origin, false));
        let frames = std::array::from_fn(|k| {
            if k < length { sampled.frame(start + 1 + k, &origin, false) } else { sampled.frame(end, &origin, true) }
        });
        let t = sampled.pos[end] - origin;
        Some(Primitive { history, frames, target: [t.x as f32, t.y as f32, t.z as f32], action, length: length as u32 })
    }

    /// The primitive turned by `quarter_turns · 90°` about the vertical (positions, target
    /// and attitudes), exactly: a quarter turn permutes and negates coordinates.
    pub fn rotated(&self, quarter_turns: u32) -> Primitive {
        let turn = |x: f32, y: f32| -> (f32, f32) {
            match quarter_turns % 4 {
                0 => (x, y),
                1 => (-y, x),
                2 => (-x, -y),
                _ => (y, -x),
            }
        };
        let frame = |f: &Frame| -> Frame {
            let mut g = *f;
            for base in [1, 4, 7] {
                let (x, y) = turn(f[base], f[base + 1]);
                g[base] = x;
                g[base + 1] = y;
            }
            g
        };
        let (tx, ty) = turn(self.target[0], self.target[1]);
        Primitive {
            history: std::array::from_fn(|k| frame(&self.history[k])),
            frames: std::array::from_fn(|k| frame(&self.frames[k])),
            target: [tx, ty, self.target[2]],
            action: self.action,
            length: self.length,
        }
    }

    /// The real frames (history excluded).
    pub fn real_frames(&self) -> &[Frame] {
        &self.frames[..self.length as usize]
    }

    /// The history followed by the real frames: the flight the primitive shows.
    pub fn flown_frames(&self) -> Vec<Frame> {
        let mut frames = self.history.to_vec();
        frames.extend_from_slice(self.real_frames());
        frames
    }
}

/// The rotation of a quarter turn, for tests and callers that rotate world data to match.
pub fn quarter_turn(quarter_turns: u32) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), quarter_turns as f64 * std::f64::consts::FRAC_PI_2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::{frame_pos, frame_rot};

    fn fake_sampled(n: usize) -> Frames {
        let pos = (0..n).map(|k| Vector3::new(k as f64 * 0.3, (k as f64 * 0.2).sin(), 2.0 + 0.01 * k as f64)).collect();
        let rot = (0..n)
            .map(|k| *Rotation3::from_euler_angles(0.1 * k as f64, 0.05 * k as f64, 0.2 * k as f64).matrix())
            .collect();
        Frames { pos, rot }
    }

    #[test]
    fn slicing_pads_with_the_last_real_state_and_flags_it() {
        let s = fake_sampled(40);
        let p = Primitive::slice(&s, 6, 30, 2).unwrap();
        assert_eq!(p.length, 24);
        assert_eq!(p.history[HISTORY - 1][1..4], [0.0, 0.0, 0.0]);
        let last = p.frames[23];
        assert_eq!(last[0], 0.0);
        for f in &p.frames[24..] {
            assert_eq!(f[0], 1.0);
            assert_eq!(f[1..], last[1..]);
        }
        let t = s.pos[30] - s.pos[6];
        assert!((frame_pos(&last) - t).norm() < 1e-5 && (Vector3::from(p.target.map(|x| x as f64)) - t).norm() < 1e-5);
        assert!(Primitive::slice(&s, 3, 10, 0).is_none(), "needs five history frames");
        assert!(Primitive::slice(&s, 6, 6 + HORIZON + 1, 0).is_none(), "longer than the horizon");
    }

    #[test]
    fn quarter_turns_rotate_positions_and_attitudes() {
        let s = fake_sampled(40);
        let p = Primitive::slice(&s, 5, 25, 1).unwrap();
        for k in 1..4 {
            let q = p.rotated(k);
            let r = quarter_turn(k);
            for (a, b) in p.frames.iter().zip(&q.frames) {
                assert!((r * frame_pos(a) - frame_pos(b)).norm() < 1e-5);
                assert!((r.matrix() * frame_rot(a) - frame_rot(b)).norm() < 1e-5);
            }
            assert_eq!(q.rotated(4 - k), p);
        }
    }
}
