//! Cost guidance of the sampler (paper Sec. III-E, following Motion Planning Diffusion; see
//! `docs/reference/algorithms.md` §4.2): after each late denoising step the posterior mean `μ` is moved down
//! the gradient of a cost on the frames' world positions, `μ ← μ − η·clip(Σ_c w_c ∇c)`, a few
//! times, before the step's noise is added.
//!
//! **Where the gradient lives.** The costs are functions of the frames' *world* positions
//! (metres): `p_world = origin + p`, with `p = x·σ + m` the de-normalized position channels of
//! the model's frame `x` (the dataset's convention: relative to the sample's last history
//! frame, world axes). A guide step is a displacement in metres, `Δp = −η·clip(g)` per frame;
//! in the model's normalized space that is `Δx = Δp / σ` channel by channel (the Jacobian of
//! the de-normalization). MPD adds its unnormalized gradient to the normalized sample as is,
//! which makes the step size depend on the data's scale; here `η` and the clip are in metres,
//! whatever the normalizer.
//!
//! **Costs.** [`Cost`] is one term: its value and gradient w.r.t. the frames. [`Collision`] is
//! the paper's `g_c = d − c(p)` where the clearance `c(p) = sdf(p) − r` is below the margin
//! `d` (0 elsewhere), summed over the frames; `r` is the drone radius, the SDF the venue's
//! grid (which includes the venue's bounds, so leaving the flyable box costs the same way).
//! [`SmoothPush`] is optional: `½ Σ ‖δ_{i+1} − 2δ_i + δ_{i−1}‖²` of the displacement `δ`
//! from where the frames were before this step's guidance, so a push on a few frames spreads
//! to their neighbours instead of kinking the path (it does not penalize the maneuver's own
//! curvature, as a plain second-difference prior would). [`TargetPull`] (on by default) treats
//! the primitive's target as a soft goal, as MPD re-imposes its goal waypoint while sampling:
//! the model's own target conditioning leaves its end ~0.4 m off in the venues (shipped
//! weights), the pull brings it to ~0.06 m with the collision success unchanged
//! (`reports/guidance_sweep.md`: 0.41 m without the pull, 0.06 m with it).
//! [`Continuity`] (on by default) does the same for the junction with the history: the model
//! starts ~0.3 m off where the history's velocity leads, which shows as a seam between chained
//! primitives; the term pulls the first frame there and fades out over the next frames.
//!
//! **Schedule** ([`GuidanceConfig`]): guidance runs in the last `⌈start_fraction·T⌉` denoising
//! steps (the early steps are nearly pure noise and a push there is forgotten), `steps`
//! times per denoising step, then `extra_steps` more noise-free predictions at `k = 0`, each
//! guided, then a final pass of up to `final_steps` guide steps on the output, of the collision
//! term (at the frames and each segment's closest approach, with the smaller `final_margin`)
//! and the smooth-push term only, moving each frame only across the path, that ends for a
//! sample once its collision cost is 0 (no network pass follows it to pull the frames back).
//! The defaults are the result of the sweep in `reports/guidance_sweep.md`.

use std::sync::Arc;

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::train::Normalizer;
use crate::base::DistanceField;
use crate::base::{DT, FRAME_DIM};
use crate::dataset::{HISTORY, HORIZON};

/// When and how strongly the sampler is guided.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuidanceConfig {
    /// Guidance runs in the last `⌈start_fraction · T⌉` denoising steps (MPD: 0.25).
    pub start_fraction: f64,
    /// Guide steps per denoising step (MPD: 5).
    pub steps: usize,
    /// Noise-free predictions at `k = 0` after the chain, each followed by guide steps (MPD: 5).
    pub extra_steps: usize,
    /// Guide steps of the final pass on the output, after the last network prediction (0:
    /// none): up to this many, of the collision and smooth-push terms only, each frame moved
    /// only across the path ([`Guide::finish`] says why), ending early for a sample once its
    /// collision cost is 0. The last prediction pulls frames back towards the model's
    /// open-space habits, and `steps` guide steps of at most `step_size` each do not always
    /// push a long frame step past a corner again; this pass does, with no network pass after
    /// it to undo it.
    pub final_steps: usize,
    /// The final pass's margin (m): it pushes a frame, or a segment's closest approach, whose
    /// clearance (SDF − drone radius) is below this, and ends once none is. Smaller than
    /// `margin`: the pass clears the drone's body, and the full margin cannot be had in the
    /// 0.85 m between the workshop's partitions and its ceiling, where the frames' pushes off
    /// the ceiling held a segment's middle on the partition's top.
    pub final_margin: f64,
    /// Step size `η` (m per unit of clipped gradient): the most a frame moves in one guide step.
    pub step_size: f64,
    /// Per-frame clip of the weighted gradient's norm (MPD: 1).
    pub clip: f64,
    /// The margin `d` (m): frames whose clearance (SDF − drone radius) is below it are pushed.
    pub margin: f64,
    /// Weight of the collision term.
    pub collision_weight: f64,
    /// Weight of [`SmoothPush`] (0: off).
    pub smooth_weight: f64,
    /// Points between consecutive frames (and between the last history frame and the first
    /// frame) where the collision cost is also evaluated, so a thin wall between two frames
    /// is felt (MPD interpolates to 1.5 H points for the same reason).
    pub interpolate: usize,
    /// Weight of [`TargetPull`] (0: off): the target as a soft goal, as MPD imposes its goal
    /// waypoint during sampling.
    pub target_weight: f64,
    /// Weight of [`Continuity`] (0: off): the first frame where the history's velocity puts
    /// it, so primitives chain without a seam.
    pub continuity_weight: f64,
    /// Frames over which [`Continuity`]'s correction fades out (≥ 1).
    pub continuity_frames: usize,
    /// Weight of [`OtherDrones`] (0: off) where a show's other drones are given
    /// ([`Guide::with_traffic`]); its margin beyond their distance limit is `margin`. Left out
    /// of the serialized settings at its default, so the protocol of runs with no other drones
    /// (`eval collision`'s kept runs) reads as before the term existed.
    #[serde(skip_serializing_if = "is_default_traffic_weight")]
    pub traffic_weight: f64,
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        GuidanceConfig {
            start_fraction: 0.5,
            steps: 10,
            extra_steps: 5,
            final_steps: 50,
            final_margin: 0.1,
            step_size: 0.1,
            clip: 1.0,
            margin: 0.5,
            collision_weight: 1.0,
            smooth_weight: 0.5,
            interpolate: 2,
            target_weight: 1.0,
            continuity_weight: 1.0,
            continuity_frames: 10,
            traffic_weight: 1.0,
        }
    }
}

fn is_default_traffic_weight(w: &f64) -> bool {
    *w == GuidanceConfig::default().traffic_weight
}

impl GuidanceConfig {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |f: &str, want: &str, got: String| Err(format!("guidance.{f}: expected {want}, got {got}"));
        if !(self.start_fraction.is_finite() && (0.0..=1.0).contains(&self.start_fraction)) {
            return bad("start_fraction", "a number in [0, 1]", self.start_fraction.to_string());
        }
        for (f, v) in [
            ("step_size", self.step_size),
            ("clip", self.clip),
            ("margin", self.margin),
            ("final_margin", self.final_margin),
            ("collision_weight", self.collision_weight),
            ("smooth_weight", self.smooth_weight),
            ("target_weight", self.target_weight),
            ("continuity_weight", self.continuity_weight),
            ("traffic_weight", self.traffic_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, "a finite number >= 0", v.to_string());
            }
        }
        if !(1..=HORIZON).contains(&self.continuity_frames) {
            return bad(
                "continuity_frames",
                &format!("a number of frames in 1..={HORIZON}"),
                self.continuity_frames.to_string(),
            );
        }
        if self.interpolate > 20 {
            return bad("interpolate", "at most 20 points between frames", self.interpolate.to_string());
        }
        if self.steps > 100 || self.extra_steps > 100 {
            return bad(
                "steps",
                "at most 100 guide steps and 100 extra steps",
                format!("{} and {}", self.steps, self.extra_steps),
            );
        }
        if self.final_steps > 1000 {
            return bad("final_steps", "at most 1000 guide steps", self.final_steps.to_string());
        }
        Ok(())
    }

    /// Whether denoising step `k` (of `steps`, counting down to 0) is guided.
    pub fn guides(&self, k: usize, steps: usize) -> bool {
        k < (self.start_fraction * steps as f64).ceil() as usize
    }
}

/// The frames one cost sees: world positions.
#[derive(Debug, Clone, Copy)]
pub struct GuideFrames<'a> {
    /// The history (fixed), oldest first.
    pub history: &'a [Vector3<f64>],
    /// The frames before this denoising step's guide steps.
    pub reference: &'a [Vector3<f64>],
    /// The frames now.
    pub frames: &'a [Vector3<f64>],
    /// The sample's target (world), if it has one.
    pub target: Option<Vector3<f64>>,
    /// Index of its last real frame (by the flag channel now).
    pub end: usize,
    /// The time (s) of its last history frame, where it departs: frame `i` is at
    /// `time + (i + 1)·DT` (the clock of [`Traffic`]).
    pub time: f64,
}

/// One cost term on a sample's frames.
pub trait Cost: Send + Sync {
    /// Its name (reports).
    fn name(&self) -> &'static str;
    /// Adds `∂cost/∂frames[i]` to `grad[i]` and returns the cost.
    fn add_gradient(&self, f: &GuideFrames<'_>, grad: &mut [Vector3<f64>]) -> f64;
    /// Whether the term is a constraint (the final pass runs until every constraint's cost
    /// is 0) rather than a preference.
    fn constraint(&self) -> bool {
        false
    }
}

/// The paper's collision cost: `Σ_q max(0, d − (sdf(q) − r))` over the frames and points on
/// each segment between consecutive frames (from the last history frame on); a point
/// `q = (1−s) p_i + s p_{i+1}` passes its gradient to both ends.
///
/// The segment's points are either `interpolate` fixed ones (`closest` off: the sampler's
/// guide) or, with `closest`, the one point of the segment nearest an obstacle: the least
/// field value among `interpolate` probes, refined by a golden-section search between the
/// probes beside it. At that point the field's slope along the segment is 0, so its gradient
/// is across the segment (the envelope theorem makes it the gradient of the segment's least
/// clearance) and pushes the whole segment sideways, off a door jamb or a trunk it passes
/// between two frames; and a cost of 0 means the whole segment is clear of the margin, where
/// fixed points can all be clear with the segment between them not (the final pass ends on
/// that cost).
#[derive(Debug, Clone)]
pub struct Collision {
    /// The venue's field.
    pub field: Arc<dyn DistanceField>,
    /// Drone radius `r` (m).
    pub radius: f64,
    /// Margin `d` (m).
    pub margin: f64,
    /// Points per segment between frames (fixed points, or the probes of the closest one).
    pub interpolate: usize,
    /// Whether a segment's point is its closest approach rather than fixed points.
    pub closest: bool,
}

/// Golden-section iterations refining the closest point of a segment (each shrinks the
/// bracket by 0.618; 10 take two probe spacings to under 1 % of one).
const CLOSEST_REFINE: usize = 10;

impl Collision {
    /// The hinge at one point: its cost and the gradient there.
    fn at(&self, q: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
        let (v, dv) = self.field.value_grad(q);
        let gap = self.margin - (v - self.radius);
        (gap > 0.0).then_some((gap, -dv))
    }

    /// The position `s ∈ (0, 1)` of the closest approach on the segment `a → b`: the least
    /// field value among the `interpolate` probes, refined between the probes beside it; `None`
    /// when the least is at an end (the frames' own hinge covers it) or there are no probes.
    fn closest_on(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Option<f64> {
        let n = self.interpolate;
        let at = |s: f64| self.field.value(&(a * (1.0 - s) + b * s));
        let (m, _) = (0..=n + 1).map(|m| (m, at(m as f64 / (n + 1) as f64))).min_by(|x, y| x.1.total_cmp(&y.1))?;
        if m == 0 || m == n + 1 {
            return None;
        }
        let h = 1.0 / (n + 1) as f64;
        let (mut lo, mut hi) = ((m as f64 - 1.0) * h, (m as f64 + 1.0) * h);
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        let (mut x1, mut x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
        let (mut f1, mut f2) = (at(x1), at(x2));
        for _ in 0..CLOSEST_REFINE {
            if f1 <= f2 {
                (hi, x2, f2) = (x2, x1, f1);
                x1 = hi - phi * (hi - lo);
                f1 = at(x1);
            } else {
                (lo, x1, f1) = (x1, x2, f2);
                x2 = lo + phi * (hi - lo);
                f2 = at(x2);
            }
        }
        Some(if f1 <= f2 { x1 } else { x2 })
    }
}

impl Cost for Collision {
    fn name(&self) -> &'static str {
        "collision"
    }
    fn constraint(&self) -> bool {
        true
    }
    fn add_gradient(&self, f: &GuideFrames<'_>, grad: &mut [Vector3<f64>]) -> f64 {
        let mut cost = 0.0;
        for (i, p) in f.frames.iter().enumerate() {
            if let Some((c, g)) = self.at(p) {
                cost += c;
                grad[i] += g;
            }
            // The segment ending at this frame.
            let prev = if i == 0 { f.history.last().copied() } else { Some(f.frames[i - 1]) };
            let Some(a) = prev else { continue };
            let fixed = (!self.closest)
                .then_some(1..=self.interpolate)
                .into_iter()
                .flatten()
                .map(|m| m as f64 / (self.interpolate + 1) as f64);
            let nearest = if self.closest { self.closest_on(&a, p) } else { None };
            for s in fixed.chain(nearest) {
                if let Some((c, g)) = self.at(&(a * (1.0 - s) + p * s)) {
                    cost += c;
                    grad[i] += s * g;
                    if i > 0 {
                        grad[i - 1] += (1.0 - s) * g;
                    }
                }
            }
        }
        cost
    }
}

/// `½ Σ ‖δ_{i+1} − 2δ_i + δ_{i−1}‖²` of the displacement `δ = frames − reference` (the
/// history's displacement is 0).
#[derive(Debug, Clone, Copy, Default)]
pub struct SmoothPush;

impl Cost for SmoothPush {
    fn name(&self) -> &'static str {
        "smooth_push"
    }
    fn add_gradient(&self, f: &GuideFrames<'_>, grad: &mut [Vector3<f64>]) -> f64 {
        let n = f.frames.len();
        // δ over [last history frame (0), frames…]; index j ↔ frame j − 1.
        let d = |j: usize| if j == 0 { Vector3::zeros() } else { f.frames[j - 1] - f.reference[j - 1] };
        let mut cost = 0.0;
        for j in 1..n {
            let s = d(j + 1) - 2.0 * d(j) + d(j - 1);
            cost += 0.5 * s.norm_squared();
            for (jj, c) in [(j + 1, 1.0), (j, -2.0), (j - 1, 1.0)] {
                if jj >= 1 {
                    grad[jj - 1] += c * s;
                }
            }
        }
        cost
    }
}

/// The target as a soft goal: `½ ‖p_end − target‖²` of the last real frame, with a
/// shape-keeping preconditioner: frame `i ≤ end` gets `(i+1)/(end+1)` of the end's gradient
/// (the correction ramps in from the start, which stays where the history put it), padding
/// frames after the end the end's own (they repeat it). Not the plain gradient (that would move
/// the last frame alone and kink the path); the step is that gradient's image under the ramp
/// reparametrization `p_i + (i+1)/(end+1)·δ`. The end's error is clipped to norm 1 here, for
/// the whole ramp at once, so the guide's per-frame clip (1 by default) does not bend the ramp
/// while the weight is ≤ the clip.
#[derive(Debug, Clone, Copy, Default)]
pub struct TargetPull;

impl Cost for TargetPull {
    fn name(&self) -> &'static str {
        "target"
    }
    fn add_gradient(&self, f: &GuideFrames<'_>, grad: &mut [Vector3<f64>]) -> f64 {
        let Some(t) = f.target else { return 0.0 };
        let end = f.end.min(f.frames.len().saturating_sub(1));
        let e = f.frames[end] - t;
        let n = e.norm();
        let ec = if n > 1.0 { e / n } else { e };
        for (i, g) in grad.iter_mut().enumerate() {
            *g += ec * ((i.min(end) + 1) as f64 / (end + 1) as f64);
        }
        0.5 * n * n
    }
}

/// The seam at the junction with the history: `½ ‖p_0 − (2 h_4 − h_3)‖²`, the first frame
/// against where the history's last velocity puts it (the transition measure of the model's
/// evaluation). Preconditioned like [`TargetPull`], the other way round: frame `i` gets
/// `max(0, 1 − i/L)` of the first frame's (clipped) error, `L` = `frames`, so the start bends
/// into the history and the correction fades out over `L` frames, leaving the rest of the
/// maneuver as it is.
#[derive(Debug, Clone, Copy)]
pub struct Continuity {
    /// The fade-out length `L` (frames, ≥ 1).
    pub frames: usize,
}

impl Cost for Continuity {
    fn name(&self) -> &'static str {
        "continuity"
    }
    fn add_gradient(&self, f: &GuideFrames<'_>, grad: &mut [Vector3<f64>]) -> f64 {
        let (Some(h4), Some(h3)) = (f.history.last(), f.history.len().checked_sub(2).map(|i| f.history[i])) else {
            return 0.0;
        };
        let Some(p0) = f.frames.first() else { return 0.0 };
        let e = p0 - (2.0 * h4 - h3);
        let n = e.norm();
        let ec = if n > 1.0 { e / n } else { e };
        let l = self.frames.max(1) as f64;
        for (i, g) in grad.iter_mut().enumerate().take(self.frames.max(1)) {
            *g += ec * (1.0 - i as f64 / l);
        }
        0.5 * n * n
    }
}

/// The other drones of a show as moving obstacles: each one's position every `dt` from t = 0,
/// on the clock of the frames being guided ([`GuideFrames::time`]), holding its first position
/// before it and its last after its end; and the least centre-to-centre distance to keep.
#[derive(Debug, Clone, PartialEq)]
pub struct Traffic {
    /// Period (s) of the tracks.
    pub dt: f64,
    /// Each other drone's positions (world), one per `dt` from t = 0 (none empty).
    pub tracks: Vec<Vec<Vector3<f64>>>,
    /// The least centre-to-centre distance (m) the flights must keep.
    pub limit: f64,
}

impl Traffic {
    /// Other drones from timed points (each track's times non-decreasing; a hover is two points
    /// at one place; a track with no points is left out), resampled every `dt` (linear between
    /// points) up to the last point of the longest.
    pub fn from_timed(tracks: &[Vec<(f64, Vector3<f64>)>], dt: f64, limit: f64) -> Traffic {
        let end = tracks.iter().filter_map(|t| t.last()).map(|p| p.0).fold(0.0, f64::max);
        let n = (end / dt).ceil() as usize + 1;
        let tracks = tracks
            .iter()
            .filter(|t| !t.is_empty())
            .map(|track| {
                let mut j = 0;
                (0..n)
                    .map(|k| {
                        let t = k as f64 * dt;
                        while j + 1 < track.len() && track[j + 1].0 <= t {
                            j += 1;
                        }
                        let (t0, p0) = track[j];
                        match track.get(j + 1) {
                            Some(&(t1, p1)) if t > t0 && t1 > t0 => p0 + (p1 - p0) * ((t - t0) / (t1 - t0)).min(1.0),
                            _ => p0,
                        }
                    })
                    .collect()
            })
            .collect();
        Traffic { dt, tracks, limit }
    }

    /// Where drone `j` is at `t` (linear between its samples).
    pub fn at(&self, j: usize, t: f64) -> Vector3<f64> {
        let track = &self.tracks[j];
        let u = (t / self.dt).clamp(0.0, (track.len() - 1) as f64);
        let k = (u.floor() as usize).min(track.len() - 1);
        match track.get(k + 1) {
            Some(next) => track[k] + (next - track[k]) * (u - k as f64),
            None => track[k],
        }
    }

    /// The least distance (m) from `p` at time `t` to any of the drones (infinite if none).
    pub fn nearest(&self, p: &Vector3<f64>, t: f64) -> f64 {
        (0..self.tracks.len()).map(|j| (p - self.at(j, t)).norm()).fold(f64::INFINITY, f64::min)
    }

    /// The least distance (m) to any of the drones of a path departing `from` at `time`, one
    /// point every [`crate::base::DT`] (`points`), looked at there and at `between` points
    /// between consecutive ones (the drones moving meanwhile).
    pub fn closest(&self, from: &Vector3<f64>, time: f64, points: &[Vector3<f64>], between: usize) -> f64 {
        let mut prev = *from;
        let mut least = f64::INFINITY;
        for (i, p) in points.iter().enumerate() {
            for m in 1..=between + 1 {
                let s = m as f64 / (between + 1) as f64;
                let q = prev * (1.0 - s) + p * s;
                least = least.min(self.nearest(&q, time + (i as f64 + s) * DT));
            }
            prev = *p;
        }
        least
    }
}

/// The other drones of a show as moving obstacles: `Σ max(0, limit + d − ‖q − o_j(t)‖)` over
/// the frames up to the last real one, `interpolate` points between consecutive frames (from
/// the last history frame on) and every other drone `j`, each point `q` at its own time on the
/// traffic's clock (frame `i` at [`GuideFrames::time`] `+ (i + 1)·DT`); a point between two
/// frames passes its gradient to both, as in [`Collision`]. Padding frames after the last real
/// one are not looked at: the drone is on to its next primitive by then.
#[derive(Debug, Clone)]
pub struct OtherDrones {
    /// Where the other drones are.
    pub traffic: Arc<Traffic>,
    /// Margin `d` (m) beyond the traffic's limit.
    pub margin: f64,
    /// Points between consecutive frames.
    pub interpolate: usize,
}

impl Cost for OtherDrones {
    fn name(&self) -> &'static str {
        "other_drones"
    }
    fn add_gradient(&self, f: &GuideFrames<'_>, grad: &mut [Vector3<f64>]) -> f64 {
        let reach = self.traffic.limit + self.margin;
        let mut cost = 0.0;
        let last = f.end.min(f.frames.len().saturating_sub(1));
        for i in 0..=last {
            let b = f.frames[i];
            let a = if i == 0 { f.history.last().copied().unwrap_or(b) } else { f.frames[i - 1] };
            for m in 1..=self.interpolate + 1 {
                let s = m as f64 / (self.interpolate + 1) as f64;
                let q = a * (1.0 - s) + b * s;
                let t = f.time + (i as f64 + s) * DT;
                for j in 0..self.traffic.tracks.len() {
                    let v = q - self.traffic.at(j, t);
                    let d = v.norm();
                    if d < reach && d > 1e-9 {
                        cost += reach - d;
                        let g = -v / d;
                        grad[i] += s * g;
                        if i > 0 {
                            grad[i - 1] += (1.0 - s) * g;
                        }
                    }
                }
            }
        }
        cost
    }
}

/// Probes per segment of the final pass's closest-point search: ≤ 0.1 m apart on the longest
/// frame steps guidance leaves (1.6 m), finer than the 0.2 m partitions and posts.
pub const FINAL_PROBES: usize = 15;

/// The guide: weighted costs under a schedule.
pub struct Guide {
    /// Schedule and step sizes.
    pub config: GuidanceConfig,
    /// Weighted terms.
    pub costs: Vec<(f64, Box<dyn Cost>)>,
    /// The terms of the final pass ([`Guide::finish`]).
    pub final_costs: Vec<(f64, Box<dyn Cost>)>,
}

impl std::fmt::Debug for Guide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Guide")
            .field("config", &self.config)
            .field("costs", &self.costs.iter().map(|(w, c)| (w, c.name())).collect::<Vec<_>>())
            .field("final_costs", &self.final_costs.iter().map(|(w, c)| (w, c.name())).collect::<Vec<_>>())
            .finish()
    }
}

/// Where each sample of a batch is: what the guide needs besides the frames.
#[derive(Debug, Clone)]
pub struct Placement {
    /// World position of each sample's last history frame (its origin).
    pub origins: Vec<Vector3<f64>>,
    /// World positions of each sample's history frames.
    pub histories: Vec<[Vector3<f64>; HISTORY]>,
    /// Each sample's target (world), if it has one.
    pub targets: Vec<Option<Vector3<f64>>>,
    /// Each sample's departure time (s) on [`Traffic`]'s clock (missing: 0).
    pub times: Vec<f64>,
}

impl Guide {
    /// The paper's guide in a venue: the collision term, and the smoothing, target and
    /// continuity terms whose weights are above 0. Its final pass has the collision and the
    /// smoothing terms.
    pub fn collision(config: GuidanceConfig, field: Arc<dyn DistanceField>, radius: f64) -> Guide {
        let hinge = |margin, interpolate, closest| {
            Box::new(Collision { field: field.clone(), radius, margin, interpolate, closest })
        };
        let mut costs: Vec<(f64, Box<dyn Cost>)> =
            vec![(config.collision_weight, hinge(config.margin, config.interpolate, false))];
        let mut final_costs: Vec<(f64, Box<dyn Cost>)> =
            vec![(config.collision_weight, hinge(config.final_margin, FINAL_PROBES, true))];
        if config.smooth_weight > 0.0 {
            costs.push((config.smooth_weight, Box::new(SmoothPush)));
            final_costs.push((config.smooth_weight, Box::new(SmoothPush)));
        }
        if config.target_weight > 0.0 {
            costs.push((config.target_weight, Box::new(TargetPull)));
        }
        if config.continuity_weight > 0.0 {
            costs.push((config.continuity_weight, Box::new(Continuity { frames: config.continuity_frames })));
        }
        Guide { config, costs, final_costs }
    }

    /// This guide with a show's other drones as moving obstacles ([`OtherDrones`], weight
    /// `traffic_weight`, margin `margin` beyond the traffic's limit); unchanged when there are
    /// none or the weight is 0.
    pub fn with_traffic(mut self, traffic: Option<Arc<Traffic>>) -> Guide {
        if let Some(traffic) = traffic.filter(|t| !t.tracks.is_empty() && self.config.traffic_weight > 0.0) {
            let term = OtherDrones { traffic, margin: self.config.margin, interpolate: self.config.interpolate };
            self.costs.push((self.config.traffic_weight, Box::new(term)));
        }
        self
    }

    /// Runs `config.steps` guide steps on the normalized frames `x` (`[b][HORIZON][FRAME_DIM]`
    /// flattened) in place, all samples in parallel. Returns the total cost before the steps.
    pub fn apply(&self, x: &mut [f32], norm: &Normalizer, at: &Placement) -> f64 {
        self.run(&self.costs, x, norm, at, self.config.steps, false)
    }

    /// The final pass ([`GuidanceConfig::final_steps`]): up to `final_steps` guide steps of
    /// `final_costs`, each sample's ending once its constraint costs (the collision term) are 0.
    /// Returns their total cost before the steps. Each frame moves only across the path (the
    /// step's component along the tangent from the frame before to the frame after is
    /// dropped), so the pass shifts a near-miss sideways and keeps the frames' spacing (the
    /// timing): the plain gradient pushes the two ends of a segment that passes a thin trunk or
    /// partition apart, stretching it (to 1.5–3.5 m where frames are 0.8 m apart), until the
    /// drone sphere clips the obstacle between the points or the centre steps through a wall
    /// unseen by the coarse check (a pass with 0.1 m between points, meant to see the whole
    /// sweep, stretched them the most). The target and continuity pulls are left
    /// out: over so many steps with no network prediction between them they drag the path back
    /// against the obstacle until the two balance at its surface. The pass's collision term
    /// looks at each segment's closest approach ([`Collision::closest`]), so "clear" means the
    /// whole segment by the field, and uses `final_margin`, not `margin`: with the full margin
    /// a segment over a partition under a low ceiling stays on the partition's top, its frames
    /// pushed down off the ceiling harder than its middle is pushed up.
    pub fn finish(&self, x: &mut [f32], norm: &Normalizer, at: &Placement) -> f64 {
        self.run(&self.final_costs, x, norm, at, self.config.final_steps, true)
    }

    /// `steps` guide steps of `costs`; with `until_clear` (the final pass), each frame moves
    /// only across the path and a sample stops as soon as its constraint costs are 0.
    fn run(
        &self,
        costs: &[(f64, Box<dyn Cost>)],
        x: &mut [f32],
        norm: &Normalizer,
        at: &Placement,
        steps: usize,
        until_clear: bool,
    ) -> f64 {
        let per = HORIZON * FRAME_DIM;
        let (mean, std) = (norm.frame_mean, norm.frame_std);
        x.par_chunks_mut(per)
            .enumerate()
            .map(|(b, s)| {
                let world = |s: &[f32]| -> Vec<Vector3<f64>> {
                    s.chunks(FRAME_DIM)
                        .map(|f| {
                            at.origins[b]
                                + Vector3::from_fn(|k, _| f[1 + k] as f64 * std[1 + k] as f64 + mean[1 + k] as f64)
                        })
                        .collect()
                };
                let reference = world(s);
                // The last real frame: before the first padding flag (de-normalized s > 0.5).
                let end = s
                    .chunks(FRAME_DIM)
                    .position(|f| f[0] as f64 * std[0] as f64 + mean[0] as f64 > 0.5)
                    .unwrap_or(HORIZON)
                    .max(1)
                    - 1;
                let target = at.targets.get(b).copied().flatten();
                let time = at.times.get(b).copied().unwrap_or(0.0);
                let mut frames = reference.clone();
                let mut grad = vec![Vector3::zeros(); HORIZON];
                // One cost's gradient before its weight (one buffer for all steps and costs).
                let mut g = vec![Vector3::zeros(); HORIZON];
                let mut first = 0.0;
                for step in 0..steps {
                    grad.iter_mut().for_each(|g| *g = Vector3::zeros());
                    let gf = GuideFrames {
                        history: &at.histories[b],
                        reference: &reference,
                        frames: &frames,
                        target,
                        end,
                        time,
                    };
                    let (mut cost, mut violation) = (0.0, 0.0);
                    for (w, c) in costs {
                        g.iter_mut().for_each(|g| *g = Vector3::zeros());
                        let v = c.add_gradient(&gf, &mut g);
                        cost += w * v;
                        if c.constraint() {
                            violation += v;
                        }
                        grad.iter_mut().zip(&g).for_each(|(a, b)| *a += *w * b);
                    }
                    if step == 0 {
                        first = cost;
                    }
                    if grad.iter().all(|g| g.norm_squared() == 0.0) || (until_clear && violation == 0.0) {
                        break;
                    }
                    if until_clear {
                        // Across the path only: the component along the local tangent (from
                        // the frame before to the frame after) is dropped.
                        let last = frames.len() - 1;
                        for (i, g) in grad.iter_mut().enumerate() {
                            let prev = if i == 0 { at.histories[b][HISTORY - 1] } else { frames[i - 1] };
                            let t = frames[(i + 1).min(last)] - prev;
                            let n = t.norm();
                            if n > 1e-9 {
                                let t = t / n;
                                *g -= t * g.dot(&t);
                            }
                        }
                    }
                    for (p, g) in frames.iter_mut().zip(&grad) {
                        let n = g.norm();
                        let g = if n > self.config.clip && n > 0.0 { g * (self.config.clip / n) } else { *g };
                        *p -= self.config.step_size * g;
                    }
                }
                for (f, (p, r)) in s.chunks_mut(FRAME_DIM).zip(frames.iter().zip(&reference)) {
                    for k in 0..3 {
                        f[1 + k] += ((p[k] - r[k]) / std[1 + k] as f64) as f32;
                    }
                }
                first
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize) -> Vec<Vector3<f64>> {
        (0..n).map(|i| Vector3::new(i as f64 * 0.3, (i as f64 * 0.7).sin(), 0.1 * i as f64)).collect()
    }

    /// Finite differences of a cost against its gradient.
    fn check(cost: &dyn Cost, f: &[Vector3<f64>], reference: &[Vector3<f64>]) {
        let hist = [Vector3::zeros(); HISTORY];
        let mut g = vec![Vector3::zeros(); f.len()];
        cost.add_gradient(
            &GuideFrames { history: &hist, reference, frames: f, target: None, end: f.len() - 1, time: 0.0 },
            &mut g,
        );
        let h = 1e-6;
        for i in 0..f.len() {
            for k in 0..3 {
                let mut a = f.to_vec();
                a[i][k] += h;
                let mut b = f.to_vec();
                b[i][k] -= h;
                let mut sink = vec![Vector3::zeros(); f.len()];
                let ca = cost.add_gradient(
                    &GuideFrames { history: &hist, reference, frames: &a, target: None, end: f.len() - 1, time: 0.0 },
                    &mut sink,
                );
                let cb = cost.add_gradient(
                    &GuideFrames { history: &hist, reference, frames: &b, target: None, end: f.len() - 1, time: 0.0 },
                    &mut sink,
                );
                let fd = (ca - cb) / (2.0 * h);
                assert!(
                    (fd - g[i][k]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{} frame {i} axis {k}: fd {fd} vs {}",
                    cost.name(),
                    g[i][k]
                );
            }
        }
    }

    #[test]
    fn smooth_push_gradient_matches_finite_differences() {
        let f = frames(12);
        let r: Vec<_> = f
            .iter()
            .enumerate()
            .map(|(i, p)| p + Vector3::new(0.1 * (i as f64).cos(), 0.05 * i as f64, -0.02))
            .collect();
        check(&SmoothPush, &f, &r);
    }

    /// Two drones near the frames: one crossing them, one hovering beside them.
    fn traffic() -> Traffic {
        let crossing: Vec<(f64, Vector3<f64>)> =
            (0..=30).map(|k| (k as f64 * 0.1, Vector3::new(1.5, -1.0 + 0.15 * k as f64, 0.3))).collect();
        let hover = vec![(0.0, Vector3::new(2.4, 0.2, 1.0)), (5.0, Vector3::new(2.4, 0.2, 1.0))];
        Traffic::from_timed(&[crossing, hover], 0.05, 1.2)
    }

    #[test]
    fn other_drones_gradient_matches_finite_differences() {
        let f = frames(12);
        let traffic = Arc::new(traffic());
        let term = OtherDrones { traffic: traffic.clone(), margin: 0.5, interpolate: 2 };
        // The frames are within reach of both drones somewhere (else the test tests nothing).
        let hist = [Vector3::zeros(); HISTORY];
        let mut g = vec![Vector3::zeros(); f.len()];
        let gf = GuideFrames { history: &hist, reference: &f, frames: &f, target: None, end: f.len() - 1, time: 0.0 };
        assert!(term.add_gradient(&gf, &mut g) > 0.0);
        for j in 0..2 {
            let near = (0..f.len()).any(|i| (f[i] - traffic.at(j, (i + 1) as f64 * DT)).norm() < 1.7);
            assert!(near, "drone {j} is out of reach of every frame");
        }
        check(&term, &f, &f);
    }

    #[test]
    fn traffic_is_where_each_drone_is_at_that_time_holds_included() {
        let (a, b, c) = (Vector3::new(0.0, 0.0, 1.0), Vector3::new(2.0, 0.0, 1.0), Vector3::new(2.0, 4.0, 1.0));
        // To b in 1 s, a hold of 2 s there, on to c in 1 s; the other drone only hovers 1 s.
        let t =
            Traffic::from_timed(&[vec![(0.0, a), (1.0, b), (3.0, b), (4.0, c)], vec![(0.0, c), (1.0, c)]], 0.1, 1.0);
        assert_eq!(t.tracks[0].len(), 41);
        assert_eq!(t.tracks[1].len(), 41, "every track spans the longest");
        let close = |p: Vector3<f64>, q: Vector3<f64>| (p - q).norm() < 1e-9;
        assert!(close(t.at(0, 0.5), Vector3::new(1.0, 0.0, 1.0)));
        assert!(close(t.at(0, 2.05), b), "held: {:?}", t.at(0, 2.05));
        assert!(close(t.at(0, 3.5), Vector3::new(2.0, 2.0, 1.0)));
        assert!(close(t.at(0, 9.0), c) && close(t.at(0, -1.0), a), "before and after: its ends");
        assert!(close(t.at(1, 3.0), c), "a finished drone stays where it ended");
        assert!((t.nearest(&Vector3::new(2.0, 3.0, 1.0), 2.0) - 1.0).abs() < 1e-9, "the hovering one, 1 m");
        assert!((t.nearest(&Vector3::new(2.0, 3.0, 1.0), 3.5) - 1.0).abs() < 1e-9, "the moving one, 1 m");
    }

    #[test]
    fn a_path_closest_to_traffic_is_no_farther_than_a_dense_look_and_close_to_it() {
        let t = traffic();
        let from = Vector3::zeros();
        let pts = frames(12);
        let fast = t.closest(&from, 0.0, &pts, 2);
        let mut dense = f64::INFINITY;
        let mut prev = from;
        for (i, p) in pts.iter().enumerate() {
            for m in 1..=200 {
                let s = m as f64 / 200.0;
                dense = dense.min(t.nearest(&(prev * (1.0 - s) + p * s), (i as f64 + s) * DT));
            }
            prev = *p;
        }
        assert!(fast >= dense - 1e-12 && fast - dense < 0.05, "closest {fast:.4} against a dense look {dense:.4}");
    }

    #[test]
    fn config_is_validated() {
        assert!(GuidanceConfig::default().validate().is_ok());
        let e = GuidanceConfig { start_fraction: 1.5, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("guidance.start_fraction"), "{e}");
        let e = GuidanceConfig { continuity_frames: 0, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("guidance.continuity_frames"), "{e}");
        let e = GuidanceConfig { step_size: f64::NAN, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("guidance.step_size"), "{e}");
        let e = GuidanceConfig { final_steps: 5000, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("guidance.final_steps"), "{e}");
        // A schedule written before the final pass existed reads with its default.
        let old: GuidanceConfig = serde_json::from_str(r#"{"steps": 8}"#).unwrap();
        assert_eq!((old.steps, old.final_steps), (8, GuidanceConfig::default().final_steps));
        let c = GuidanceConfig { start_fraction: 0.25, ..Default::default() };
        assert!(c.guides(7, 30) && !c.guides(8, 30) && c.guides(0, 30));
        let d = GuidanceConfig::default();
        assert!(d.guides(14, 30) && !d.guides(15, 30));
    }
}
