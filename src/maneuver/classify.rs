//! The maneuver classifier: names the maneuver a sequence of frames flies from its attitude
//! signature alone (never a label), or [`NONE`]. It is the judge of action accuracy for the
//! model, so it reads only what a generated primitive has: positions and 6-D rotations.
//!
//! Features, from the body z-axis (thrust direction) `z_b` and finite-difference velocity:
//! - the *core*: the frames tilted more than 50° from upright, first to last;
//! - *largest tilt* from upright, and *inverted*: `z_b · e₃ < −0.8` somewhere, with the *apex* the most inverted frame;
//! - *bank hold*: the longest run of frames with `z_b` within 25° of horizontal, across a
//!   direction of travel that is itself within 30° of horizontal (a bank, not the climbing side
//!   of a loop), in seconds;
//! - *anchors*: for an inverted maneuver the last upright (tilt below 50°) frame before the
//!   apex and the first after it — the bottom of a loop, the top and the bottom of a Split-S
//!   — otherwise the frames just outside the core;
//! - *heading change*: the angle between the horizontal projections of the body y-axis (the
//!   "wing") at the two anchors — kept through a loop or a full roll, reversed by a half roll;
//! - *altitude change* to the second anchor from the apex (inverted maneuvers: an Immelmann
//!   leaves upright near the altitude of its inverted top, a Split-S or a loop far below it)
//!   or from the first anchor (others);
//! - *roll share* from the first anchor to the second: how much of `z_b`'s turning is about
//!   the direction of travel (a roll) rather than about the lateral axis `v × z_b` (a loop's
//!   pitch).
//!
//! Each maneuver file's [`Signature`] gives the ranges these must lie in; the first maneuver
//! (by id) whose signature holds is the answer.

use nalgebra::Vector3;
use serde::Serialize;

use super::{Library, Signature};
use crate::base::{DT, Frame, frame_body_z, frame_pos, frame_rot};

/// The classifier's answer when no maneuver's signature holds.
pub const NONE: &str = "none";

/// Tilt (deg) beyond which a frame belongs to a maneuver's aerobatic core (the default of
/// [`Thresholds::core_tilt_deg`]; the dataset's windows are cut around the same core).
pub const CORE_TILT_DEG: f64 = 50.0;

/// Thresholds of the features (defaults chosen on the expert data; see the dataset notes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Thresholds {
    /// Tilt (deg) beyond which a frame belongs to the core.
    pub core_tilt_deg: f64,
    /// `z_b · e₃` below which a frame is inverted.
    pub inverted_dot: f64,
    /// `|z_b · e₃|` below which a frame is banked near 90°.
    pub bank_dot: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds { core_tilt_deg: CORE_TILT_DEG, inverted_dot: -0.8, bank_dot: 0.42 }
    }
}

/// What the classifier measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Features {
    /// First and last frame of the core, if any frame is tilted enough.
    pub core: Option<(usize, usize)>,
    /// Minimum of `z_b · e₃`.
    pub min_up: f64,
    /// Most inverted frame, if inverted.
    pub apex: Option<usize>,
    /// Longest hold near 90° bank (s).
    pub bank_hold_s: f64,
    /// Heading change over the core (deg), if the travel before and after is horizontal
    /// enough to have a heading.
    pub heading_change_deg: Option<f64>,
    /// Altitude change over the core (m).
    pub altitude_change: f64,
    /// Roll share of the thrust direction's turning from the first anchor to the second.
    pub roll_share: f64,
}

/// The classifier: the library's signatures and the thresholds.
#[derive(Debug, Clone)]
pub struct Classifier {
    signatures: Vec<(String, Signature)>,
    /// Thresholds in use.
    pub thresholds: Thresholds,
}

/// Roll share of `z_b`'s turning over frames `a..b`.
fn roll_share(pos: &[Vector3<f64>], z: &[Vector3<f64>], a: usize, b: usize) -> f64 {
    let (mut roll, mut pitch) = (0.0, 0.0);
    for k in a..b.min(z.len() - 1) {
        let w = z[k].cross(&z[k + 1]);
        let lo = k.saturating_sub(1);
        let hi = (k + 2).min(pos.len() - 1);
        let Some(v) = (pos[hi] - pos[lo]).try_normalize(1e-6) else { continue };
        let Some(l) = v.cross(&z[k]).try_normalize(1e-6) else { continue };
        roll += w.dot(&v).abs();
        pitch += w.dot(&l).abs();
    }
    if roll + pitch > 1e-9 { roll / (roll + pitch) } else { 0.0 }
}

impl Classifier {
    /// The classifier of a library with the default thresholds.
    pub fn new(library: &Library) -> Self {
        Classifier {
            signatures: library.maneuvers.iter().filter_map(|m| m.signature.map(|s| (m.name.clone(), s))).collect(),
            thresholds: Thresholds::default(),
        }
    }

    /// Measures the features of a frame sequence (padding frames, `s = 1`, are ignored).
    pub fn features(&self, frames: &[Frame]) -> Features {
        let th = &self.thresholds;
        let real: Vec<&Frame> = frames.iter().filter(|f| f[0] < 0.5).collect();
        let pos: Vec<Vector3<f64>> = real.iter().map(|f| frame_pos(f)).collect();
        let z: Vec<Vector3<f64>> = real.iter().map(|f| frame_body_z(f)).collect();
        let n = pos.len();
        let mut f = Features {
            core: None,
            min_up: z.iter().map(|z| z.z).fold(f64::INFINITY, f64::min),
            apex: None,
            bank_hold_s: 0.0,
            heading_change_deg: None,
            altitude_change: 0.0,
            roll_share: 0.0,
        };
        if n < 2 {
            return f;
        }
        let cos_core = th.core_tilt_deg.to_radians().cos();
        let tilted: Vec<usize> = (0..n).filter(|&k| z[k].z < cos_core).collect();
        let (Some(&c0), Some(&c1)) = (tilted.first(), tilted.last()) else { return f };
        f.core = Some((c0, c1));
        let (mut run, mut best) = (0usize, 0usize);
        for k in 0..n {
            // Banked in level-ish flight: the thrust near horizontal, across a travel that is
            // itself near horizontal (the climbing side of a loop also has horizontal thrust
            // across the travel, but the travel is vertical).
            let v = pos[(k + 1).min(n - 1)] - pos[k.saturating_sub(1)];
            let across = v.try_normalize(1e-6).is_none_or(|v| z[k].dot(&v).abs() < 0.5 && v.z.abs() < 0.5);
            run = if z[k].z.abs() < th.bank_dot && across { run + 1 } else { 0 };
            best = best.max(run);
        }
        f.bank_hold_s = best as f64 * DT;
        let apex = (c0..=c1).min_by(|&a, &b| z[a].z.total_cmp(&z[b].z)).unwrap_or(c0);
        if z[apex].z < th.inverted_dot {
            f.apex = Some(apex);
        }
        // Anchors: for an inverted maneuver, the last upright frame before the apex and the
        // first after it (the bottom of a loop, the top of an Immelmann, …); otherwise the
        // frames just outside the core.
        let (b, a) = match f.apex {
            Some(ap) => (
                (0..ap).rev().find(|&k| z[k].z >= cos_core).unwrap_or(0),
                (ap..n).find(|&k| z[k].z >= cos_core).unwrap_or(n - 1),
            ),
            None => (c0.saturating_sub(1), (c1 + 1).min(n - 1)),
        };
        // Heading change: the body y-axis (the "wing") at the two upright anchors, projected on
        // the horizontal. It keeps its direction through a loop (a pitch about it) and comes
        // back to it after a full roll; a half roll (Immelmann, Split-S) reverses it. Unlike
        // the direction of travel it is defined when the drone climbs or dives vertically.
        let wing = |k: usize| {
            let y = frame_rot(real[k]).column(1).into_owned();
            Vector3::new(y.x, y.y, 0.0)
        };
        let (wb, wa) = (wing(b), wing(a));
        if wb.norm() > 0.3 && wa.norm() > 0.3 {
            f.heading_change_deg = Some(wb.angle(&wa).to_degrees());
        }
        f.altitude_change = pos[a].z - f.apex.map_or(pos[b].z, |ap| pos[ap].z);
        f.roll_share = roll_share(&pos, &z, b, a);
        f
    }

    /// The checks of signature `s` that features `f` fail, by the signature's field names
    /// (`core` alone when no frame is tilted enough to have one); empty when `s` holds.
    fn failed(s: &Signature, f: &Features) -> Vec<&'static str> {
        if f.core.is_none() {
            return vec!["core"];
        }
        // An unmeasurable feature (no horizontal travel to take a heading from, as in a loop
        // entered straight up) does not rule a maneuver out; the others decide.
        let within = |r: Option<[f64; 2]>, v: Option<f64>| match (r, v) {
            (Some([lo, hi]), Some(v)) => lo <= v && v <= hi,
            _ => true,
        };
        let tilt = f.min_up.clamp(-1.0, 1.0).acos().to_degrees();
        let checks = [
            ("inverted", s.inverted == f.apex.is_some()),
            ("bank_hold_s", s.bank_hold_s.is_none_or(|h| f.bank_hold_s + 1e-9 >= h)),
            ("max_tilt_deg", within(s.max_tilt_deg, Some(tilt))),
            ("heading_change_deg", within(s.heading_change_deg, f.heading_change_deg)),
            ("altitude_change_m", within(s.altitude_change_m, Some(f.altitude_change))),
            ("roll_share", within(s.roll_share, Some(f.roll_share))),
        ];
        checks.iter().filter(|(_, ok)| !ok).map(|(name, _)| *name).collect()
    }

    /// The checks of maneuver `name`'s signature that `f` fails (see [`Classifier::name`]
    /// for how a name is chosen), or `None` when the library has no signature of that name:
    /// why a flight was not named what it was asked to be.
    pub fn misses(&self, name: &str, f: &Features) -> Option<Vec<&'static str>> {
        self.signatures.iter().find(|(n, _)| n == name).map(|(_, s)| Self::failed(s, f))
    }

    /// Names the maneuver flown by `frames`, or [`NONE`].
    pub fn classify(&self, frames: &[Frame]) -> &str {
        self.name(&self.features(frames))
    }

    /// Names the maneuver whose signature the measured features match first, or [`NONE`].
    pub fn name(&self, f: &Features) -> &str {
        self.signatures.iter().find(|(_, s)| Self::failed(s, f).is_empty()).map_or(NONE, |(n, _)| n.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::make_frame;
    use nalgebra::Matrix3;

    /// Frames of a parametric flight: position, and thrust direction; body x along the
    /// velocity made orthogonal to the thrust.
    fn frames(n: usize, pos: impl Fn(f64) -> Vector3<f64>, thrust: impl Fn(f64) -> Vector3<f64>) -> Vec<Frame> {
        (0..n)
            .map(|k| {
                let t = k as f64 * DT;
                let z = thrust(t).normalize();
                let v = pos(t + 1e-4) - pos(t - 1e-4);
                let x = (v - z * z.dot(&v)).try_normalize(1e-9).unwrap_or_else(|| z.cross(&Vector3::y()).normalize());
                let r = Matrix3::from_columns(&[x, z.cross(&x), z]);
                make_frame(false, &pos(t), &r)
            })
            .collect()
    }

    #[test]
    fn ideal_loop_is_a_power_loop_and_plain_flight_is_none() {
        let c = Classifier::new(&Library::builtin().unwrap());
        // A loop of radius 2 m at 1 rad/s in the x-z plane between straight legs along +x.
        let lp = |t: f64| {
            let (a, b) = (2.0, 2.0 + 2.0 * std::f64::consts::PI);
            if t < a {
                Vector3::new(2.0 * (t - a), 0.0, 0.0)
            } else if t < b {
                let th = t - a;
                Vector3::new(2.0 * th.sin(), 0.0, 2.0 - 2.0 * th.cos())
            } else {
                Vector3::new(2.0 * (t - b), 0.0, 0.0)
            }
        };
        let centre = |t: f64| {
            let p = lp(t);
            let (a, b) = (2.0, 2.0 + 2.0 * std::f64::consts::PI);
            if t < a || t >= b { Vector3::z() } else { Vector3::new(0.0, 0.0, 2.0) - p }
        };
        assert_eq!(c.classify(&frames(110, lp, centre)), "power_loop");
        // Why it is no other maneuver: a wall ride is never inverted; an unknown name has no
        // signature; hover has no core.
        let f = c.features(&frames(110, lp, centre));
        assert_eq!(c.misses("power_loop", &f), Some(vec![]));
        assert!(c.misses("wall_ride", &f).unwrap().contains(&"inverted"));
        assert_eq!(c.misses("no_such_maneuver", &f), None);
        assert_eq!(
            c.misses("power_loop", &c.features(&frames(60, |_| Vector3::zeros(), |_| Vector3::z()))),
            Some(vec!["core"])
        );
        // Hover, straight flight, and a 45° banked level turn are no maneuver.
        assert_eq!(c.classify(&frames(60, |_| Vector3::zeros(), |_| Vector3::z())), NONE);
        assert_eq!(c.classify(&frames(60, |t| Vector3::new(5.0 * t, 0.0, 0.0), |_| Vector3::new(0.3, 0.0, 1.0))), NONE);
        let turn = |t: f64| Vector3::new(3.0 * (t / 1.5).sin(), 3.0 - 3.0 * (t / 1.5).cos(), 0.0);
        let bank = |t: f64| {
            (Vector3::new(0.0, 3.0, 0.0) - Vector3::new(turn(t).x, turn(t).y - 0.0, 0.0)).normalize() + Vector3::z()
        };
        assert_eq!(c.classify(&frames(60, turn, bank)), NONE);
        // A pull-up into a vertical climb (thrust horizontal, across a vertical travel) is no
        // wall ride, and a 60° banked level turn at full thrust is no maneuver either.
        let climb = |t: f64| {
            if t < 2.0 {
                Vector3::new(4.0 * t, 0.0, 0.0)
            } else {
                Vector3::new(8.0 + 1.0 * (t - 2.0), 0.0, 4.0 * (t - 2.0))
            }
        };
        let pitch = |t: f64| if t < 2.0 { Vector3::z() } else { Vector3::new(-1.0, 0.0, 0.35) };
        assert_eq!(c.classify(&frames(50, climb, pitch)), NONE);
        let hard = |t: f64| Vector3::new(4.0 * (t / 1.0).sin(), 4.0 - 4.0 * (t / 1.0).cos(), 0.0);
        let hard_bank = |t: f64| {
            (Vector3::new(0.0, 4.0, 0.0) - hard(t)).normalize() * 16.0_f64.sqrt() * 1.0 + Vector3::z() * 9.81 / 4.0
        };
        assert_eq!(c.classify(&frames(60, hard, hard_bank)), NONE);
    }
}
