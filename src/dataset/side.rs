//! The side of a mirrored maneuver: a wall ride along a wall on the right or on the left of
//! the flight, a barrel roll to the left or to the right (`mirror` in the maneuver files).
//!
//! The expert data flies each side half of the time, and nothing the model is given (the
//! history, the target) says which: the two sides are mirror images in the vertical plane
//! through the start and the target. A model that learns such a maneuver draws a side, and
//! a sample that has not settled on one when the noise is high tilts towards neither: a
//! shallow bank (issue 6 measured it on the wall rides). A model may instead learn such a
//! maneuver on one side only, its *canonical* side: every training primitive flown on the
//! other side is replaced by its mirror image ([`canonicalize`]), and the sampler mirrors the
//! conditions in and the sample out for the other side ([`Primitive::mirrored`]). The two
//! sides stay equally likely; the user may pick one.
//!
//! **The plane.** Its normal is [`plane_normal`]: horizontal, to the left of the target's
//! horizontal direction (or, with no target or one straight above, of the history's last
//! velocity), so the mirror keeps the target where it is. The *side* of a flight is the
//! sign of its thrust axis along that normal at its deepest tilt ([`bank_side`]); the
//! canonical side is `+`: thrust to the left, which is the unmirrored designs' (the wall
//! ride's wall on the right, its bank towards the left).

use nalgebra::Vector3;

use super::store::Records;
use super::{Frame, HISTORY, Primitive, frame_body_z, frame_pos};

/// Which side a mirrored maneuver is flown on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// Thrust towards the left of the direction of travel at the deepest tilt (the wall on
    /// the right): the canonical side.
    Left,
    /// Thrust towards the right (the wall on the left).
    Right,
}

impl std::str::FromStr for Side {
    type Err = String;
    fn from_str(s: &str) -> Result<Side, String> {
        match s {
            "left" => Ok(Side::Left),
            "right" => Ok(Side::Right),
            _ => Err(format!("expected left or right, got {s:?}")),
        }
    }
}

/// Below this horizontal distance (m) the target gives no direction.
const MIN_TARGET_RUN: f64 = 0.3;
/// Below this speed (m/s) the history gives no direction.
const MIN_SPEED: f64 = 0.3;
/// A flight that never tilts further than this from upright (°) has no side.
const MIN_TILT_DEG: f64 = 20.0;

/// The normal of the mirror plane: horizontal, unit, to the left of the direction to the
/// target (`e_z × t`), or of the history's last velocity when the target is missing or less
/// than 0.3 m away horizontally; `None` when neither gives a direction.
pub fn plane_normal(target: Option<[f32; 3]>, history: &[Frame; HISTORY]) -> Option<Vector3<f64>> {
    let left = |d: Vector3<f64>, min: f64| {
        let n = Vector3::new(-d.y, d.x, 0.0);
        (n.norm() >= min).then(|| n.normalize())
    };
    let from_target =
        target.and_then(|t| left(Vector3::new(t[0] as f64, t[1] as f64, 0.0), MIN_TARGET_RUN));
    from_target.or_else(|| {
        let v = (frame_pos(&history[HISTORY - 1]) - frame_pos(&history[HISTORY - 2])) / super::DT;
        left(v, MIN_SPEED)
    })
}

/// The side `frames` are flown on with respect to the plane of normal `n`: the sign of the
/// thrust axis along `n` at the frame tilted furthest from upright; `None` if no frame
/// tilts more than 20°.
pub fn bank_side(frames: &[Frame], n: &Vector3<f64>) -> Option<Side> {
    let deepest = frames
        .iter()
        .map(frame_body_z)
        .min_by(|a, b| a.z.total_cmp(&b.z))?;
    if deepest.z > MIN_TILT_DEG.to_radians().cos() {
        return None;
    }
    Some(if deepest.dot(n) >= 0.0 {
        Side::Left
    } else {
        Side::Right
    })
}

/// The primitive on the canonical side: itself, or its mirror image if its real frames are
/// flown on the right. Those without a plane or a side are kept.
pub fn to_canonical(p: &Primitive) -> Option<Primitive> {
    let n = plane_normal(Some(p.target), &p.history)?;
    (bank_side(p.real_frames(), &n)? == Side::Right).then(|| p.mirrored(&n))
}

/// Replaces every primitive of the given actions that is flown on the right by its mirror
/// image; returns how many were mirrored.
pub fn canonicalize(r: &mut Records, actions: &[u32]) -> usize {
    let mut mirrored = 0;
    for i in 0..r.len() {
        if !actions.contains(&r.action[i]) {
            continue;
        }
        if let Some(m) = to_canonical(&r.get(i)) {
            r.set(i, &m);
            mirrored += 1;
        }
    }
    mirrored
}
