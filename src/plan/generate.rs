//! Long-horizon generation (paper Sec. III-A and III-E): a routine's primitives are sampled one
//! after the other, each conditioned on the last [`HISTORY`] frames flown so far, its target
//! and (optionally) its maneuver, with a batch of samples per primitive, cost guidance in the
//! venue's SDF, and a coarse collision check.
//!
//! **Tracks.** A [`FrameChain`] is a flight grown primitive by primitive (world positions and
//! attitudes). One generation step ([`step`]) samples one primitive for each of several tracks,
//! each from its own history; a sample *collides* when the coarse check (the paper's
//! `sdf(τ) < 0` on the SDF grid, at its frames and at points between them) finds a point
//! inside an obstacle.
//!
//! **A routine** ([`generate`]) grows one track: the batch is `B` samples from the same
//! history, and the sample kept is chosen by this rule:
//! 1. collision-free first — the coarse check, then the precise check (exact geometry,
//!    every frame and the swept sphere between frames) on the candidates in score order;
//! 2. among those, the lowest score `e_target + 1 m·[maneuver ≠ requested] + 1 m·[side ≠
//!    requested] + 2·j + θ`, where `e_target` is the distance (m) of the last real frame from the
//!    target, the maneuver is the dataset's classifier on history + frames (only when one is
//!    requested), the side whether the sample flies the maneuver's mirror image
//!    ([`crate::maneuver::design::flies_mirrored`], only when the primitive asks for one),
//!    `j` the first frame's jump (m) beyond where the history's velocity puts it (a seam),
//!    and, with `+ 1 m/rad·θ`, `θ` its turn (rad) beyond where the history's last turn puts
//!    it (the attitude's seam: [`crate::base::departure`]).
//!
//! When no sample is free, the primitive is sampled again with a new seed and twice the batch,
//! up to `retries` times; then generation fails naming the primitive, its target, how many
//! samples were tried and what they hit. With the check off (the UnCheck ablation) the best
//! score wins whatever it hits.
//!
//! **The paper's experiment** (`aerodm eval collision`, in the `eval` module) grows `B` tracks side by side: the
//! coarse check replaces each colliding track with a copy of a random collision-free one.

use std::ops::ControlFlow;
use std::sync::Arc;

use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::base::{DT, Frame, FramesFile, Hold, departure, frame_pos, make_frame};
use crate::dataset::HISTORY;
use crate::diffusion::guidance::{GuidanceConfig, Guide, Placement, Traffic};
use crate::diffusion::sampler::{Conditions, MAX_BATCH, Model, SampleError, truncate};
use crate::flight::Quadrotor;
use crate::flight::rotation::r6_to_matrix;
use crate::maneuver::Library;
use crate::maneuver::classify::Classifier;
use crate::routine::{ANY, IssueKind, Reach, Routine};
use crate::world::{SdfGrid, World};
use candle_core::Tensor;

/// How a routine is generated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateSettings {
    /// Samples per primitive (`B`).
    pub batch: usize,
    /// Cost guidance (`None`: the UnGuided ablation).
    pub guidance: Option<GuidanceConfig>,
    /// The coarse collision check (false: the UnCheck ablation).
    pub check: bool,
    /// Condition on the routine's maneuvers (false: target only, the model chooses).
    pub action: bool,
    /// New tries (each with a new seed and twice the batch) when no sample is free.
    pub retries: usize,
}

/// The most retries a generation may ask for.
pub const MAX_RETRIES: usize = 8;

impl Default for GenerateSettings {
    fn default() -> Self {
        GenerateSettings { batch: 64, guidance: Some(GuidanceConfig::default()), check: true, action: true, retries: 2 }
    }
}

/// A flight grown primitive by primitive (world frame, 0.1 s apart). The first [`HISTORY`]
/// frames are the start's hover; primitive `i` begins at frame `starts[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameChain {
    /// Positions (m).
    pub pos: Vec<Vector3<f64>>,
    /// Attitudes, as 6-D rotations.
    pub r6: Vec<[f64; 6]>,
    /// First frame of each primitive.
    pub starts: Vec<usize>,
    /// Whether each primitive ends at rest (it holds: [`Self::rest`] braked it).
    pub rested: Vec<bool>,
}

impl FrameChain {
    /// Hovering at `pos` with heading `yaw`, level.
    pub fn hover(pos: Vector3<f64>, yaw: f64) -> FrameChain {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).into_inner();
        let r6 = crate::flight::rotation::matrix_to_r6(&r);
        FrameChain { pos: vec![pos; HISTORY], r6: vec![r6; HISTORY], starts: Vec::new(), rested: Vec::new() }
    }

    /// Whether the flight so far ends at rest: at the start, or after a primitive that holds.
    fn at_rest(&self) -> bool {
        self.rested.last().is_none_or(|&r| r)
    }

    /// Where the next primitive starts.
    pub fn origin(&self) -> Vector3<f64> {
        *self.pos.last().expect("a track has its history")
    }

    /// The frame the `i`-th of the last [`HISTORY`] is: after a hold, the drone has hovered
    /// there long enough that all of them are the last one (as at the start).
    fn history_index(&self, i: usize) -> usize {
        let n = self.pos.len();
        if self.at_rest() { n - 1 } else { n - HISTORY + i }
    }

    /// The last [`HISTORY`] frames in the model's convention (relative to the last one).
    pub fn history(&self) -> [Frame; HISTORY] {
        let o = self.origin();
        std::array::from_fn(|i| {
            let j = self.history_index(i);
            make_frame(false, &(self.pos[j] - o), &r6_to_matrix(&self.r6[j]))
        })
    }

    /// The world positions of the last [`HISTORY`] frames.
    pub fn history_world(&self) -> [Vector3<f64>; HISTORY] {
        std::array::from_fn(|i| self.pos[self.history_index(i)])
    }

    /// Brings the last primitive to rest ([`crate::plan::postprocess::brake`]: straight on, a
    /// short stop where `world` has room for it, or from up to 1 s before its end), for the hold
    /// that follows it.
    pub fn rest(&mut self, world: &World, vehicle: &Quadrotor) -> Result<(), crate::plan::PostError> {
        let Some(&start) = self.starts.last() else { return Ok(()) };
        let from = start - 1;
        let i = self.starts.len() - 1;
        let frames = crate::plan::LabeledFrames {
            dt: DT,
            pos: self.pos[from..].to_vec(),
            rot: self.r6[from..].iter().map(r6_to_matrix).collect(),
            primitive: vec![i as u32; self.pos.len() - from],
            start: None,
            end: None,
            hover: true,
            holds: Vec::new(),
        };
        let braked = crate::plan::postprocess::brake(&frames, world, vehicle, &crate::plan::postprocess::BRAKE_SHORT)?;
        self.pos.truncate(from);
        self.r6.truncate(from);
        self.pos.extend(braked.pos);
        self.r6.extend(braked.rot.iter().map(crate::flight::rotation::matrix_to_r6));
        if let Some(r) = self.rested.last_mut() {
            *r = true;
        }
        Ok(())
    }

    /// The holds of `routine` in this chain's frames file ([`Self::frames_file`]): its start
    /// delay at frame 0, and the hold of each primitive that rests at that primitive's last
    /// frame.
    pub fn holds(&self, routine: &Routine) -> Vec<Hold> {
        let from = HISTORY - 1;
        let mut holds = Vec::new();
        if routine.start.delay > 0.0 {
            holds.push(Hold { frame: 0, seconds: routine.start.delay });
        }
        for (i, p) in routine.primitives.iter().enumerate().take(self.starts.len()) {
            if p.rests() && self.rested[i] {
                let last = self.starts.get(i + 1).map_or(self.pos.len(), |&s| s) - 1;
                holds.push(Hold { frame: last - from, seconds: p.hold });
            }
        }
        holds
    }

    /// Appends a sampled primitive's real frames (relative to this track's origin).
    pub fn push(&mut self, frames: &[Frame]) {
        let o = self.origin();
        self.starts.push(self.pos.len());
        self.rested.push(false);
        for f in frames {
            self.pos.push(o + frame_pos(f));
            self.r6.push(std::array::from_fn(|k| f[4 + k] as f64));
        }
    }

    /// Primitives so far.
    pub fn primitives(&self) -> usize {
        self.starts.len()
    }

    /// The chain of its first `k` primitives (all of it when it has no more).
    pub fn first(&self, k: usize) -> FrameChain {
        let Some(&end) = self.starts.get(k) else { return self.clone() };
        FrameChain {
            pos: self.pos[..end].to_vec(),
            r6: self.r6[..end].to_vec(),
            starts: self.starts[..k].to_vec(),
            rested: self.rested[..k].to_vec(),
        }
    }

    /// The time (s) at which the next primitive departs from [`Self::origin`] in `routine`'s
    /// flight as the frames time it: 0.1 s per frame from the start frame on, and the start's
    /// delay and the holds of the primitives so far (a hold at the origin included).
    pub fn departure(&self, routine: &Routine) -> f64 {
        let k = self.pos.len() - HISTORY;
        k as f64 * DT + self.holds(routine).iter().filter(|h| h.frame <= k).map(|h| h.seconds).sum::<f64>()
    }

    /// The flight from the start frame on as timed points on the clock of [`Self::departure`]:
    /// each frame at its time, and at a hold the same place again at the hold's end.
    pub fn timeline(&self, routine: &Routine) -> Vec<(f64, Vector3<f64>)> {
        let holds = self.holds(routine);
        let mut t = 0.0;
        let mut out = Vec::with_capacity(self.pos.len() + holds.len());
        for (k, p) in self.pos[HISTORY - 1..].iter().enumerate() {
            if k > 0 {
                t += DT;
            }
            out.push((t, *p));
            let held: f64 = holds.iter().filter(|h| h.frame == k).map(|h| h.seconds).sum();
            if held > 0.0 {
                t += held;
                out.push((t, *p));
            }
        }
        out
    }

    /// Frames `from..` with their times (the start frame, `HISTORY − 1`, at t = 0).
    pub fn timed(&self, from: usize) -> Vec<(f64, Vector3<f64>)> {
        (from..self.pos.len()).map(|i| ((i as f64 - (HISTORY - 1) as f64) * DT, self.pos[i])).collect()
    }

    /// The flight as a frames file (from the start frame on).
    pub fn frames_file(&self, scene: &str, maneuvers: Vec<String>, seed: u64) -> FramesFile {
        let from = HISTORY - 1;
        let mut f = FramesFile::new(DT, self.pos[from..].iter().map(|p| [p.x, p.y, p.z]).collect());
        f.r6 = Some(self.r6[from..].to_vec());
        f.primitive = Some(
            (from..self.pos.len()).map(|i| self.starts.iter().rposition(|&s| s <= i).unwrap_or(0) as u32).collect(),
        );
        f.maneuvers = Some(maneuvers);
        f.scene = Some(scene.to_string());
        f.seed = Some(seed);
        f
    }
}

/// The first sampled frame's jump (m) beyond where the history's last velocity puts it.
pub fn seam_jump(history: &[Frame; HISTORY], frames: &[Frame]) -> f64 {
    seam(history, frames).0
}

/// The first sampled frame's departure from the history's last step: position (m), attitude
/// (rad).
pub fn seam(history: &[Frame; HISTORY], frames: &[Frame]) -> (f64, f64) {
    frames.first().map_or((0.0, 0.0), |f| departure(&history[HISTORY - 2], &history[HISTORY - 1], f))
}

/// What one primitive of a step is asked for.
#[derive(Debug, Clone, Copy)]
pub struct Ask {
    /// Target (world).
    pub target: Vector3<f64>,
    /// Action id, if conditioned.
    pub action: Option<u32>,
    /// When the samples depart (s), on the clock of [`Venue::traffic`] (0 without one).
    pub time: f64,
}

/// What [`step`] needs from the venue.
#[derive(Clone)]
pub struct Venue<'a> {
    /// The venue.
    pub world: &'a World,
    /// Its field (guidance and the coarse check).
    pub field: Arc<SdfGrid>,
    /// Drone radius (m): the precise check's sphere.
    pub radius: f64,
    /// The coarse check's threshold on the field (m): the paper's `sdf(τ) < 0`, so 0 — the
    /// frame's centre inside an obstacle. The precise check then asks for the drone radius
    /// along the whole path; guidance's margin is what keeps samples that far away.
    pub coarse_threshold: f64,
    /// Points between consecutive frames (from the origin on) the coarse check also looks
    /// at ([`COARSE_INTERPOLATE`]).
    pub coarse_interpolate: usize,
    /// A show's other drones, as moving obstacles of guidance and of the choice of a sample
    /// (none: [`Venue::new`]).
    pub traffic: Option<Arc<Traffic>>,
}

/// The coarse check's points between consecutive frames: frames 0.1 s apart are up to 1 m
/// apart at full speed (guidance stretches some segments to 1.5 m), enough to step through a
/// 0.2 m partition or post with both frames clear; 15 points put ≤ 0.1 m between looks, so a
/// centre crossing any obstacle of the venues is seen. (3 points missed crossings of the
/// workshop's partitions: Ours 59–81 % after 10 primitives there at B = 100, against 87–92 %
/// with 15.)
pub const COARSE_INTERPOLATE: usize = 15;

/// Points between consecutive frames at which the choice of a sample looks at the other drones
/// ([`Venue::separation`]): the drones close at up to ~16 m/s, 1.6 m per frame; two points put
/// ≤ 0.55 m between looks, well inside the 1.5 m a show keeps.
pub const TRAFFIC_BETWEEN: usize = 2;

/// What a sample's score pays per metre it comes closer to another drone than the show's limit
/// ([`Traffic::limit`]): a good sample scores under 1 (its target error, seam and turn), so
/// 0.1 m too close costs as much as all of that, and a sample clear of the others is taken over
/// any that is not.
pub const TRAFFIC_PENALTY: f64 = 10.0;

impl<'a> Venue<'a> {
    /// The venue of `world`, or an error if it has no field.
    pub fn new(world: &'a World) -> Result<Venue<'a>, GenerateError> {
        let field = world.field().ok_or_else(|| GenerateError::Invalid {
            field: "scene".into(),
            message: format!(
                "scene {:?}: its signed distance field cannot be built (too large for this machine's memory at {} m)",
                world.scene.name,
                crate::world::geometry::FIELD_RESOLUTION
            ),
        })?;
        Ok(Venue {
            world,
            field,
            radius: world.scene.drone_radius,
            coarse_threshold: 0.0,
            coarse_interpolate: COARSE_INTERPOLATE,
            traffic: None,
        })
    }

    /// The coarse check of one sampled primitive placed at `origin`: whether the field is
    /// below [`Venue::coarse_threshold`] at a frame or at one of the
    /// [`Venue::coarse_interpolate`] points between consecutive frames.
    pub fn coarse_collides(&self, origin: &Vector3<f64>, frames: &[Frame]) -> bool {
        let mut prev = *origin;
        let n = self.coarse_interpolate + 1;
        let mut pts = Vec::with_capacity(frames.len() * n);
        for f in frames {
            let p = origin + frame_pos(f);
            pts.extend((1..=n).map(|m| prev + (p - prev) * (m as f64 / n as f64)));
            prev = p;
        }
        self.field.coarse_check(&pts, self.coarse_threshold).is_some()
    }

    /// The least distance (m) of a sampled primitive placed at `origin` and departing at `time`
    /// to the other drones of [`Venue::traffic`] (looked at at each frame and two points
    /// between), `None` without them.
    pub fn separation(&self, origin: &Vector3<f64>, time: f64, frames: &[Frame]) -> Option<f64> {
        let traffic = self.traffic.as_ref().filter(|t| !t.tracks.is_empty())?;
        let pts: Vec<Vector3<f64>> = frames.iter().map(|f| origin + frame_pos(f)).collect();
        Some(traffic.closest(origin, time, &pts, TRAFFIC_BETWEEN))
    }

    /// The least clearance beyond the drone radius (m) of a sampled primitive's frames by the
    /// field (negative: some frame is closer than the radius).
    pub fn field_clearance(&self, origin: &Vector3<f64>, frames: &[Frame]) -> f64 {
        frames.iter().map(|f| self.field.value(&(origin + frame_pos(f))) - self.radius).fold(f64::INFINITY, f64::min)
    }
}

/// Samples one primitive for each track (each from its own history) in one batch; the
/// result is each sample's real frames (truncated by the flag), relative to its track's
/// origin. `on_step(k, x̂⁰)` runs after every denoising step ([`Model::frames_of`] reads the
/// estimate).
pub fn step(
    model: &Model,
    venue: &Venue<'_>,
    tracks: &[&FrameChain],
    ask: Ask,
    guidance: Option<&GuidanceConfig>,
    seed: u64,
    mut on_step: impl FnMut(usize, &Tensor) -> ControlFlow<()>,
) -> Result<Vec<Vec<Frame>>, SampleError> {
    let conds: Vec<Conditions> = tracks
        .iter()
        .map(|t| {
            let d = ask.target - t.origin();
            Conditions { history: t.history(), target: Some([d.x as f32, d.y as f32, d.z as f32]), action: ask.action }
        })
        .collect();
    let guide =
        guidance.map(|g| Guide::collision(*g, venue.field.clone(), venue.radius).with_traffic(venue.traffic.clone()));
    let at = Placement {
        origins: tracks.iter().map(|t| t.origin()).collect(),
        histories: tracks.iter().map(|t| t.history_world()).collect(),
        targets: vec![Some(ask.target); tracks.len()],
        times: vec![ask.time; tracks.len()],
    };
    let out = model.sample_guided(&conds, seed, guide.as_ref().map(|g| (g, &at)), |k, x0| on_step(k, x0))?;
    Ok(out.iter().map(|s| truncate(s).to_vec()).collect())
}

/// What happened to one primitive of a routine.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PrimitiveOutcome {
    /// The maneuver asked for ([`ANY`] if none).
    pub requested: String,
    /// What the classifier calls the kept sample.
    pub classified: String,
    /// Distance of its last frame from the target (m).
    pub target_error: f64,
    /// Its first frame's seam jump (m).
    pub seam_jump: f64,
    /// Frames.
    pub frames: usize,
    /// Samples drawn (all tries).
    pub samples: usize,
    /// Of those, how many passed the coarse check.
    pub coarse_free: usize,
    /// Tries (1 = the first batch sufficed).
    pub tries: usize,
    /// Least exact clearance of its frames (m).
    pub min_clearance: f64,
    /// Least distance (m) of its frames to a show's other drones, as the frames time them
    /// (only when generated among them).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub separation: Option<f64>,
}

/// A generated routine.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The flight.
    pub track: FrameChain,
    /// Per primitive.
    pub outcomes: Vec<PrimitiveOutcome>,
    /// The frames file.
    pub frames: FramesFile,
}

/// The seed generator of primitive `index`: one ChaCha8 stream per primitive, from the
/// routine's seed, the primitive's place and its own seed ([`crate::routine::Primitive::seed`],
/// what *Reroll* changes). A primitive's samples so depend only on what comes before it and on
/// itself: editing or rerolling primitive k leaves the draws of 0..k−1 as they were.
pub fn primitive_rng(routine_seed: u64, index: usize, own: u64) -> ChaCha8Rng {
    // SplitMix64's finalizer mixes each input in, so near seeds give unrelated streams.
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    ChaCha8Rng::seed_from_u64(mix(mix(mix(routine_seed) ^ index as u64) ^ own))
}

/// Progress of a generation.
#[derive(Debug, Clone)]
pub enum Event<'a> {
    /// Denoising step `k` (counting down) of primitive `primitive` (0-based), try `attempt`.
    Step {
        /// Primitive.
        primitive: usize,
        /// Try (0-based).
        attempt: usize,
        /// Denoising step.
        k: usize,
        /// The batch's estimate x̂⁰ after this step ([`Model::frames_of`] reads it).
        x0: &'a Tensor,
        /// Where the samples start (world): the frames of [`Model::frames_of`] are relative to it.
        origin: Vector3<f64>,
    },
    /// Primitive `primitive` is done: the flight so far.
    Primitive {
        /// Primitive.
        primitive: usize,
        /// The track with it.
        track: &'a FrameChain,
        /// The outcome of each primitive so far.
        outcomes: &'a [PrimitiveOutcome],
    },
}

/// Why a routine could not be generated.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// The routine or the settings are unusable (found before any sampling).
    #[error("`{field}`: {message}")]
    Invalid {
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// No sample of any try was collision-free.
    #[error("primitive {primitive} (target ({:.2}, {:.2}, {:.2}), {maneuver}): none of {samples} samples in {tries} tries was collision-free; the closest came {clearance:.2} m from {obstacle} (drone radius {radius} m)", .target[0], .target[1], .target[2])]
    NoFreeSample {
        /// 1-based primitive.
        primitive: usize,
        /// Its target.
        target: [f64; 3],
        /// Its maneuver.
        maneuver: String,
        /// Samples tried.
        samples: usize,
        /// Tries.
        tries: usize,
        /// The best sample's least clearance.
        clearance: f64,
        /// What it came closest to.
        obstacle: String,
        /// The drone radius.
        radius: f64,
    },
    /// A primitive followed by a hold has no room to stop after its target.
    #[error("primitive {primitive} (target ({:.2}, {:.2}, {:.2})) holds, but cannot come to rest: {reason}", .target[0], .target[1], .target[2])]
    Hold {
        /// 1-based primitive.
        primitive: usize,
        /// Its target.
        target: [f64; 3],
        /// Why (the braking's reason).
        reason: String,
    },
    /// Cancelled by the caller.
    #[error("cancelled")]
    Cancelled,
    /// The sampler failed.
    #[error(transparent)]
    Sample(SampleError),
}

impl From<SampleError> for GenerateError {
    fn from(e: SampleError) -> Self {
        match e {
            SampleError::Cancelled => GenerateError::Cancelled,
            e => GenerateError::Sample(e),
        }
    }
}

/// Checks a routine against the venue and the model before any sampling: at least one
/// primitive, every target inside the venue and clear of obstacles by the drone radius and
/// the safety margin, within a primitive's reach, every maneuver one the model knows.
pub fn validate(
    routine: &Routine,
    world: &World,
    model: &Model,
    settings: &GenerateSettings,
) -> Result<(), GenerateError> {
    let bad = |field: String, message: String| Err(GenerateError::Invalid { field, message });
    if routine.primitives.is_empty() {
        return bad("primitives".into(), "the routine has no primitives: add at least one target".into());
    }
    if settings.batch == 0 || settings.batch > MAX_BATCH {
        return bad("batch".into(), format!("expected 1 to {MAX_BATCH} samples per primitive, got {}", settings.batch));
    }
    if settings.retries > MAX_RETRIES {
        return bad(
            "retries".into(),
            format!(
                "expected at most {MAX_RETRIES} retries (each doubles the batch, up to {MAX_BATCH}), got {}",
                settings.retries
            ),
        );
    }
    if let Some(g) = &settings.guidance
        && let Err(e) = g.validate()
    {
        return bad("guidance".into(), e);
    }
    for (i, p) in routine.primitives.iter().enumerate() {
        if p.maneuver != ANY && model.action_id(&p.maneuver).is_none() {
            return bad(
                format!("primitives[{i}].maneuver"),
                format!("unknown maneuver {:?}; the model knows {}, {ANY}", p.maneuver, model.file.actions.join(", ")),
            );
        }
    }
    if let Some(issue) = routine.issues(world, &Reach::default()).into_iter().next() {
        let field = issue.primitive.map_or("start.pos".to_string(), |i| format!("primitives[{i}].target"));
        let message = match issue.kind {
            IssueKind::InObstacle { clearance, needed } => format!(
                "{clearance:.2} m from the nearest obstacle in {:?}, needs at least {needed:.2} m (drone radius + safety margin)",
                world.scene.name
            ),
            IssueKind::OutOfBounds => format!(
                "outside the flyable box of {:?} (its bounds shrunk by the drone radius and safety margin)",
                world.scene.name
            ),
            kind => format!("{}", crate::routine::Issue { primitive: issue.primitive, kind }),
        };
        return bad(field, message);
    }
    Ok(())
}

/// Generates a routine: [`validate`], then per primitive a batch of samples, the kept one by
/// the module's rule, its last frames the next one's history. `on_event` sees every denoising
/// step and every finished primitive and may cancel (the run then returns within one step).
pub fn generate(
    model: &Model,
    world: &World,
    routine: &Routine,
    settings: &GenerateSettings,
    library: &Library,
    classifier: &Classifier,
    on_event: impl FnMut(Event<'_>) -> ControlFlow<()>,
) -> Result<Generated, GenerateError> {
    generate_from(model, world, routine, settings, library, classifier, None, None, on_event)
}

/// [`generate`], resuming from the first `k` primitives of an earlier generation `(earlier, k)`:
/// they are kept as they are (their frames and outcomes) and primitives `k..` are generated
/// (each from its own seed stream, [`primitive_rng`]). The result is bit-identical to a fresh [`generate`] of
/// `routine` when the earlier generation was made by the same model, venue and settings from a
/// routine whose start, seed and first `k` primitives are those of `routine` — the caller's
/// promise (the editor's planner compares all of them before it resumes). A `k` beyond what the earlier
/// generation holds resumes from all of it.
///
/// `traffic`: a show's other drones, on the clock of [`FrameChain::departure`] (their frames'
/// time, holds included). Guidance then keeps the samples away from them ([`Guide::with_traffic`])
/// and the choice of a sample pays [`TRAFFIC_PENALTY`] per metre one comes closer than their
/// limit — a preference, not a check: the show's separation check on the flights says whether it
/// held. A resumed generation must have been made among the same traffic.
#[allow(clippy::too_many_arguments)]
pub fn generate_from(
    model: &Model,
    world: &World,
    routine: &Routine,
    settings: &GenerateSettings,
    library: &Library,
    classifier: &Classifier,
    resume: Option<(&Generated, usize)>,
    traffic: Option<Arc<Traffic>>,
    mut on_event: impl FnMut(Event<'_>) -> ControlFlow<()>,
) -> Result<Generated, GenerateError> {
    validate(routine, world, model, settings)?;
    let venue = Venue { traffic, ..Venue::new(world)? };
    let limit = venue.traffic.as_ref().map_or(0.0, |t| t.limit);
    let mut track = FrameChain::hover(Vector3::from(routine.start.pos), routine.start.yaw);
    let mut outcomes = Vec::new();
    let mut from = 0;
    if let Some((g, k)) = resume {
        let k = k.min(g.outcomes.len()).min(routine.primitives.len());
        if k > 0 {
            track = g.track.first(k);
            outcomes = g.outcomes[..k].to_vec();
            from = k;
        }
    }
    for (i, p) in routine.primitives.iter().enumerate().skip(from) {
        let mut rng = primitive_rng(routine.seed, i, p.seed);
        let action = if settings.action && p.maneuver != ANY { model.action_id(&p.maneuver) } else { None };
        let ask = Ask { target: Vector3::from(p.target), action, time: track.departure(routine) };
        // The side asked of a mirrored maneuver, and the maneuver's local y axis in the world
        // as the optimizer's layouts would turn it from here.
        let side = match (action, p.mirrored, library.get(&p.maneuver)) {
            (Some(_), Some(mirrored), Ok(m)) if m.mirror => {
                let psi = crate::maneuver::design::layout_heading(m, track.origin(), ask.target);
                Some((mirrored, Vector3::new(-psi.sin(), psi.cos(), 0.0)))
            }
            _ => None,
        };
        let (mut samples, mut coarse_free) = (0, 0);
        let mut closest: Option<(f64, String)> = None;
        let mut kept = None;
        let mut tries = 0;
        for attempt in 0..=settings.retries {
            tries = attempt + 1;
            let b = (settings.batch << attempt).min(MAX_BATCH.max(settings.batch));
            let seed = rng.random::<u64>();
            let copies = vec![&track; b];
            let origin = track.origin();
            let out = step(model, &venue, &copies, ask, settings.guidance.as_ref(), seed, |k, x0| {
                on_event(Event::Step { primitive: i, attempt, k, x0, origin })
            })?;
            samples += b;
            let history = track.history();
            let o = track.origin();
            // (score, index, fails the coarse check, clear of the drone radius by the field)
            let mut scored: Vec<(f64, usize, bool, bool)> = out
                .par_iter()
                .enumerate()
                .map(|(j, f)| {
                    let e = (o + frame_pos(f.last().expect("truncate keeps a frame")) - ask.target).norm();
                    let (jump, turn) = seam(&history, f);
                    let mut score = e + 2.0 * jump + turn;
                    if let Some(a) = action {
                        let mut flown = history.to_vec();
                        flown.extend_from_slice(f);
                        if classifier.classify(&flown) != model.file.actions[a as usize] {
                            score += 1.0;
                        }
                    }
                    if let Some((mirrored, local_y)) = &side
                        && crate::maneuver::design::flies_mirrored(f, local_y) != Some(*mirrored)
                    {
                        score += 1.0;
                    }
                    if let Some(d) = venue.separation(&o, ask.time, f) {
                        score += TRAFFIC_PENALTY * (limit - d).max(0.0);
                    }
                    (score, j, venue.coarse_collides(&o, f), venue.field_clearance(&o, f) >= 0.0)
                })
                .collect();
            coarse_free += scored.iter().filter(|s| !s.2).count();
            // The precise check (exact geometry, swept) is costly: candidates the field already
            // finds clear of the drone radius go first, each group in score order.
            scored.sort_by(|a, b| b.3.cmp(&a.3).then(a.0.total_cmp(&b.0)));
            for &(_, j, coarse, _) in &scored {
                if settings.check && coarse {
                    continue;
                }
                let mut t = track.clone();
                t.push(&out[j]);
                let report = world.check_frames(&t.timed(track.pos.len() - 1), venue.radius);
                if report.collision.is_none() || !settings.check {
                    kept = Some((t, report.min_clearance, out[j].clone()));
                    break;
                }
                let c = report.collision.as_ref().map_or(String::new(), |c| c.obstacle.clone());
                if closest.as_ref().is_none_or(|(d, _)| report.min_clearance > *d) {
                    closest = Some((report.min_clearance, c));
                }
            }
            if kept.is_some() {
                break;
            }
            if closest.is_none() {
                // Every sample failed the coarse check: name what the best-scored one hit.
                let mut t = track.clone();
                t.push(&out[scored[0].1]);
                let r = world.check_frames(&t.timed(track.pos.len() - 1), venue.radius);
                closest =
                    Some((r.min_clearance, r.collision.map_or("an obstacle (by the field)".into(), |c| c.obstacle)));
            }
            if attempt == settings.retries {
                let (clearance, obstacle) = closest.clone().unwrap_or((f64::NAN, String::new()));
                return Err(GenerateError::NoFreeSample {
                    primitive: i + 1,
                    target: p.target,
                    maneuver: p.maneuver.clone(),
                    samples,
                    tries,
                    clearance,
                    obstacle,
                    radius: venue.radius,
                });
            }
        }
        let (t, min_clearance, f) = kept.expect("a kept sample or an error above");
        let history = track.history();
        let f = &f;
        let mut flown = history.to_vec();
        flown.extend_from_slice(f);
        outcomes.push(PrimitiveOutcome {
            requested: p.maneuver.clone(),
            classified: classifier.classify(&flown).to_string(),
            target_error: (t.origin() - ask.target).norm(),
            seam_jump: seam_jump(&history, f),
            frames: f.len(),
            samples,
            coarse_free,
            tries,
            min_clearance,
            separation: venue.separation(&track.origin(), ask.time, f),
        });
        track = t;
        if p.rests() {
            // A hold follows: brake to rest after the target (with the vehicle the model
            // learned from), and the next primitive starts from that hover.
            track.rest(world, &Quadrotor::default()).map_err(|e| GenerateError::Hold {
                primitive: i + 1,
                target: p.target,
                reason: e.to_string(),
            })?;
        }
        if on_event(Event::Primitive { primitive: i, track: &track, outcomes: &outcomes }).is_break() {
            return Err(GenerateError::Cancelled);
        }
    }
    let mut g = Generated::new(track, outcomes, &world.scene.name, routine.seed);
    // A routine starts from hover (the history's frames are at rest) and, by default, ends in
    // one: post-processing holds the start at rest and adds the braking after the last target.
    g.frames.start = Some(crate::base::BoundaryState::default());
    g.frames.hover = routine.end == crate::routine::End::Hover;
    g.frames.holds = g.track.holds(routine);
    Ok(g)
}

impl Generated {
    /// A generation of the primitives `track` holds (each with its outcome): its frames file
    /// names each primitive's maneuver (as asked, or as classified where "any" was asked).
    pub fn new(track: FrameChain, outcomes: Vec<PrimitiveOutcome>, scene: &str, seed: u64) -> Generated {
        let names = outcomes
            .iter()
            .map(|o| if o.requested == ANY { o.classified.clone() } else { o.requested.clone() })
            .collect();
        let frames = track.frames_file(scene, names, seed);
        Generated { track, outcomes, frames }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each primitive draws from its own stream: another own seed (a reroll) or another routine
    /// seed changes its draws, and never those of another place.
    #[test]
    fn each_primitive_has_its_own_seed_stream() {
        let draw = |seed: u64, i: usize, own: u64| primitive_rng(seed, i, own).random::<u64>();
        assert_eq!(draw(0, 3, 0), draw(0, 3, 0));
        assert_ne!(draw(0, 3, 0), draw(0, 3, 1), "a reroll changes the primitive's draws");
        assert_ne!(draw(0, 3, 0), draw(1, 3, 0), "the routine's seed too");
        let firsts: std::collections::HashSet<u64> = (0..100).map(|i| draw(0, i, 0)).collect();
        assert_eq!(firsts.len(), 100, "every place its own stream");
    }
}
