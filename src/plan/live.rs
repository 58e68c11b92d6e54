//! Live planning behind the editor (and `aerodm bench edit`): one long-lived worker thread takes
//! jobs — a document revision to plan — and reports on a channel what it makes as it makes it:
//! each denoising step's estimate of every sample, each primitive's fast preview and then its
//! full-quality result, the post-processed flight. A newer job supersedes the one under way
//! within one denoising step (or one optimized primitive); what a superseded job still sends
//! carries its revision, so the receiver drops it.
//!
//! **What is recomputed.** The engine keeps the routines it generated lately
//! ([`CACHED_GENERATIONS`]; of a job stopped before its end, the primitives it finished), each
//! with everything that determined it: the routine (start,
//! seed, every primitive's target, maneuver, side and own seed), the venue's and the model's
//! identity and the generation settings. Primitive k's samples depend on exactly those of
//! primitives 0..=k (its history is the flight before it, its seeds come from
//! [`crate::plan::generate::primitive_rng`]), so a job resumes from the cached generation that
//! shares the most leading primitives: those are kept bit-identical, the first that differs
//! and all after it are sampled again. A routine seen before (undo, redo) is served whole,
//! with its post-processed flight when the vehicle and settings are the same.
//!
//! **Progressive quality.** When [`Job::preview_batch`] is smaller than the generation batch,
//! the primitives to regenerate are first sampled with that small batch (no retries) and
//! reported as previews, then sampled again at full quality, each replacing its preview as it
//! lands; post-processing follows.
//!
//! **The window's share.** The worker thread and the rayon pool it computes on run at a lower
//! scheduling priority (nice 10 on Unix), so on two cores the render loop still gets its frames.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;

use super::generate::{Event, FrameChain, GenerateError, GenerateSettings, Generated, Venue, generate_from};
use super::postprocess::{LabeledFrames, PostProcessor, PostResult, Segment};
use super::preview::{self, PreviewSettings, PrimitivePlan};
use crate::corridor::CorridorBuilder;
use crate::diffusion::sampler::Model;
use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::maneuver::classify::Classifier;
use crate::routine::Routine;
use crate::world::World;

/// What proposes each primitive's flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Proposer {
    /// The maneuver layouts, optimized one by one (no model; quick, deterministic).
    #[default]
    Optimizer,
    /// The AeroDM model: batched, guided, collision-checked sampling chained by histories.
    Model,
}

/// One instant of the flown trajectory (a [`crate::minco::Sample`] with its clearance), sampled
/// once when it is made (playback and plots read these instead of integrating the heading every
/// frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlownSample {
    /// Time (s).
    pub t: f64,
    /// Position (m).
    pub pos: Vector3<f64>,
    /// Speed (m/s).
    pub speed: f64,
    /// Attitude (body to world).
    pub rot: nalgebra::Matrix3<f64>,
    /// Mass-normalized collective thrust (m/s²).
    pub thrust: f64,
    /// Body rates (rad/s).
    pub omega: Vector3<f64>,
    /// Signed distance (m) to the nearest obstacle.
    pub clearance: f64,
}

/// Period (s) of [`FlownSample`]s.
pub const FLOWN_DT: f64 = 0.01;

/// Samples the flown attitude and the clearance of a post-processed routine every
/// [`FLOWN_DT`] (on the planning thread, so drawing never queries the venue).
pub fn sample_flown(post: &PostResult, world: &World) -> Vec<FlownSample> {
    let traj = &post.trajectory;
    let mut track = crate::minco::AttitudeTrack::new(traj, &post.vehicle);
    track
        .samples(FLOWN_DT)
        .filter_map(|s| {
            let o = s.flat?;
            Some(FlownSample {
                t: s.state.t,
                pos: s.state.pos,
                speed: s.state.vel.norm(),
                rot: o.rotation,
                thrust: o.thrust,
                omega: o.omega,
                clearance: world.signed_distance(&s.state.pos),
            })
        })
        .collect()
}

/// A post-processed routine with its flown samples.
#[derive(Debug, Clone)]
pub struct Flight {
    /// The checked trajectory and its report.
    pub post: PostResult,
    /// Its attitude, thrust, rates and clearance every [`FLOWN_DT`].
    pub flown: Vec<FlownSample>,
    /// Made from the preview samples (the full-quality flight follows).
    pub preview: bool,
}

/// Samples per primitive of the editor's fast preview pass (see `BENCHMARKS.md`, "Editing
/// through the model").
pub const PREVIEW_BATCH: usize = 4;

/// L-BFGS iterations per stage when post-processing the previews (the final flight has the
/// settings' own, 3,000 by default). Nearly every stage of a segment runs to its cap; at 1,000
/// the segments of the shipped 10-primitive routines solve 1.5–3× faster and pass as often
/// (each cap fails a different segment: the outcome is chaotic in the cap, not better with
/// more), see `BENCHMARKS.md`.
pub const PREVIEW_ITERATIONS: usize = 1000;

/// A document revision to plan.
#[derive(Clone)]
pub struct Job {
    /// The revision; every update about this job carries it.
    pub revision: u64,
    /// The routine.
    pub routine: Routine,
    /// Its venue.
    pub world: Arc<World>,
    /// The maneuvers.
    pub library: Arc<Library>,
    /// The vehicle.
    pub quad: Quadrotor,
    /// Layout and post-processing settings.
    pub preview: PreviewSettings,
    /// How the model generates (its full quality).
    pub generate: GenerateSettings,
    /// The model, when it proposes (else the optimizer's layouts do).
    pub model: Option<Arc<Model>>,
    /// Samples per primitive of the fast preview pass (0, or not below `generate.batch`: no
    /// preview pass).
    pub preview_batch: usize,
    /// With the layouts: the plans of the leading primitives this revision did not change.
    pub keep: Vec<PrimitivePlan>,
}

/// Where a primitive is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Waiting for the primitives before it.
    Waiting,
    /// Its preview samples are denoising.
    Previewing,
    /// Previewed; its full-quality samples are to come.
    Previewed,
    /// Its full-quality samples are denoising (or, with the layouts, it is being optimized).
    Sampling,
    /// Its frames are final; the flight is to be post-processed.
    Sampled,
    /// Part of a post-processed flight.
    Flyable,
    /// Generation failed here.
    Failed,
}

/// One denoising step as drawn: every sample's current estimate x̂⁰.
#[derive(Debug, Clone, PartialEq)]
pub struct StepView {
    /// Primitive (0-based).
    pub primitive: usize,
    /// Denoising step (counting down to 0).
    pub k: usize,
    /// Steps of the chain.
    pub steps: usize,
    /// Whether this is the preview pass.
    pub preview: bool,
    /// Each sample's estimated frames (world positions, from the primitive's start).
    pub samples: Vec<Vec<Vector3<f64>>>,
    /// Whether the coarse check rejects each sample's estimate.
    pub rejected: Vec<bool>,
}

/// What the worker reports about a job.
#[derive(Debug, Clone)]
pub enum News {
    /// The job started; `kept` leading primitives were served from the cache (their frames
    /// follow in [`News::Kept`]).
    Started {
        /// Primitives kept.
        kept: usize,
    },
    /// The kept primitives' frames (world positions, each from the frame it starts at).
    Kept(Vec<Vec<Vector3<f64>>>),
    /// Primitive `index` is at `stage`.
    Stage(usize, Stage),
    /// A denoising step.
    Step(Box<StepView>),
    /// Primitive `index`'s frames (world positions from the frame it starts at): a preview or
    /// its final frames.
    Frames {
        /// Primitive.
        index: usize,
        /// Positions.
        pos: Vec<Vector3<f64>>,
        /// Whether a preview (a final result replaces it).
        preview: bool,
    },
    /// With the layouts: primitive `index` optimized.
    Planned(usize, Box<PrimitivePlan>),
    /// The whole routine is being post-processed.
    PostProcessing,
    /// Primitive `index`'s post-processed segment (positions every [`SEGMENT_DT`]), before
    /// the whole flight is assembled and checked.
    Segment {
        /// Primitive.
        index: usize,
        /// Positions.
        pos: Vec<Vector3<f64>>,
        /// Whether the segment passed its own check.
        passed: bool,
    },
    /// A post-processed flight: of the previews (the job goes on), or the final one (the job
    /// is done).
    Flight(Arc<Flight>),
    /// The job failed (at a primitive, when generation failed there).
    Failed {
        /// The primitive.
        primitive: Option<usize>,
        /// Why.
        reason: String,
    },
}

/// An update of the worker.
#[derive(Debug, Clone)]
pub struct Update {
    /// The job's revision.
    pub revision: u64,
    /// What happened.
    pub news: News,
}

/// Generations kept for undo, redo and states seen before.
pub const CACHED_GENERATIONS: usize = 16;

/// A finished generation and everything that determined it.
#[derive(Clone)]
struct Cached {
    routine: Routine,
    world: Arc<World>,
    model: Arc<Model>,
    settings: GenerateSettings,
    generated: Arc<Generated>,
    /// Its post-processed flight and per-primitive segments, with the vehicle and preview
    /// settings they were made with.
    flight: Option<(Quadrotor, PreviewSettings, Arc<Flight>, Arc<Vec<Segment>>)>,
}

impl Cached {
    /// How many leading primitives of `routine` this generation made exactly as a fresh one
    /// would: all the primitives they share in order ([`crate::routine::Primitive::same_flight`]),
    /// when the venue, the model, the settings, the start's place and the routine's seed are the
    /// same (else 0).
    fn shared(&self, routine: &Routine, world: &Arc<World>, model: &Arc<Model>, settings: &GenerateSettings) -> usize {
        let same = Arc::ptr_eq(&self.world, world)
            && Arc::ptr_eq(&self.model, model)
            && self.settings == *settings
            && self.routine.start.same_place(&routine.start)
            && self.routine.seed == routine.seed;
        if !same {
            return 0;
        }
        // A stopped job's generation holds only the primitives it finished.
        let made = self.generated.outcomes.len();
        // A hold's length (and the start's delay) only moves what follows in time: the frames
        // are the same.
        self.routine.primitives.iter().zip(&routine.primitives).take_while(|(a, b)| a.same_flight(b)).count().min(made)
    }
}

/// The frames of each primitive of a chain (world positions, from the frame it starts at).
pub fn per_primitive(track: &FrameChain) -> Vec<Vec<Vector3<f64>>> {
    (0..track.primitives()).map(|i| primitive_frames(track, i)).collect()
}

fn primitive_frames(track: &FrameChain, i: usize) -> Vec<Vector3<f64>> {
    track.pos[track.starts[i] - 1..track.starts.get(i + 1).copied().unwrap_or(track.pos.len())].to_vec()
}

/// What plans, with its cache. The worker thread owns one; a blocking caller runs jobs on it
/// directly.
#[derive(Default)]
pub struct Engine {
    cache: Vec<Cached>,
}

impl Engine {
    /// Plans `job`, sending what it makes; stops (sending nothing more) as soon as `alive`
    /// says the job is superseded.
    pub fn run(&mut self, job: &Job, alive: &(dyn Fn() -> bool + Sync), send: &mut dyn FnMut(News)) {
        if job.routine.primitives.is_empty() {
            return;
        }
        match &job.model {
            Some(m) => self.generate(job, m, alive, send),
            None => plan_layouts(job, alive, send),
        }
    }

    fn generate(
        &mut self,
        job: &Job,
        model: &Arc<Model>,
        alive: &(dyn Fn() -> bool + Sync),
        send: &mut dyn FnMut(News),
    ) {
        let (routine, world, n) = (&job.routine, &job.world, job.routine.primitives.len());
        let best = self
            .cache
            .iter()
            .map(|c| (c, c.shared(routine, world, model, &job.generate)))
            .max_by_key(|(_, k)| *k)
            .map(|(c, k)| (c.clone(), k));
        let (earlier, keep) = best.map_or((None, 0), |(c, k)| (Some(c), k));
        // The same routine again: served whole, with its flight when it was made for this
        // vehicle and these settings.
        let same_post = |c: &&Cached| c.flight.as_ref().is_some_and(|(q, s, ..)| *q == job.quad && *s == job.preview);
        if let Some(c) = earlier.as_ref().filter(|c| keep == n && c.routine == *routine)
            && let Some((_, _, flight, _)) = c.flight.as_ref().filter(|_| same_post(&c))
        {
            send(News::Started { kept: n });
            send(News::Kept(per_primitive(&c.generated.track)));
            (0..n).for_each(|i| send(News::Stage(i, Stage::Flyable)));
            send(News::Flight(flight.clone()));
            return;
        }
        send(News::Started { kept: keep });
        let resume = earlier.as_ref().filter(|_| keep > 0).map(|c| (&*c.generated, keep));
        if let Some((g, k)) = resume {
            send(News::Kept(per_primitive(&g.track.first(k))));
        } else {
            send(News::Kept(Vec::new()));
        }
        (0..keep.min(n)).for_each(|i| send(News::Stage(i, Stage::Sampled)));
        (keep..n).for_each(|i| send(News::Stage(i, Stage::Waiting)));
        // The post-processed segments that still hold (for the same vehicle and settings): of
        // the kept primitives but the last, whose seam state reads the first frames of the
        // primitive after it.
        let kept_segments: Vec<Segment> = earlier
            .as_ref()
            .filter(same_post)
            .and_then(|c| c.flight.as_ref())
            .map(|(.., segs)| segs.iter().take(keep.saturating_sub(1)).cloned().collect())
            .unwrap_or_default();
        let classifier = Classifier::new(&job.library);
        let venue = Venue::new(world).ok();
        let steps = model.schedule.steps();
        let library = &*job.library;
        // The fast preview pass over what is to be regenerated (its failures only mean no
        // preview: the full pass below has the retries and says why).
        if keep < n && job.preview_batch > 0 && job.preview_batch < job.generate.batch {
            let fast = GenerateSettings { batch: job.preview_batch, retries: 0, ..job.generate };
            let mut on = |e: Event<'_>| {
                if !alive() {
                    return ControlFlow::Break(());
                }
                report(e, true, steps, model, venue.as_ref(), send);
                ControlFlow::Continue(())
            };
            let r = generate_from(model, world, routine, &fast, library, &classifier, resume, None, &mut on);
            if matches!(r, Err(GenerateError::Cancelled)) || !alive() {
                return;
            }
            // The previewed routine post-processed: a flyable flight within seconds, shown
            // until the full-quality one replaces it.
            if let Ok(p) = r {
                send(News::PostProcessing);
                match post_segments(job, &p, &kept_segments, true, alive, send) {
                    Some(Ok((_, flight))) => send(News::Flight(Arc::new(flight))),
                    Some(Err(_)) => {}
                    None => return,
                }
            }
        }
        // The primitives finished so far: kept in the cache if the job stops before the end, so
        // the next job resumes after them.
        let mut partial: Option<(FrameChain, Vec<super::generate::PrimitiveOutcome>)> = None;
        let mut on = |e: Event<'_>| {
            if !alive() {
                return ControlFlow::Break(());
            }
            if let Event::Primitive { track, outcomes, .. } = &e {
                partial = Some(((*track).clone(), outcomes.to_vec()));
            }
            report(e, false, steps, model, venue.as_ref(), send);
            ControlFlow::Continue(())
        };
        let result = generate_from(model, world, routine, &job.generate, library, &classifier, resume, None, &mut on);
        if result.is_err()
            && let Some((track, outcomes)) = partial.filter(|(_, o)| o.len() > keep)
        {
            let g = Generated::new(track, outcomes, &world.scene.name, routine.seed);
            self.remember(job, model, Arc::new(g));
        }
        let g = match result {
            Ok(g) => Arc::new(g),
            Err(GenerateError::Cancelled) => return,
            Err(e) => {
                let primitive = match &e {
                    GenerateError::NoFreeSample { primitive, .. } | GenerateError::Hold { primitive, .. } => {
                        Some(primitive - 1)
                    }
                    _ => None,
                };
                if let Some(i) = primitive {
                    send(News::Stage(i, Stage::Failed));
                }
                send(News::Failed { primitive, reason: e.to_string() });
                return;
            }
        };
        self.remember(job, model, g.clone());
        if !alive() {
            return;
        }
        send(News::PostProcessing);
        match post_segments(job, &g, &kept_segments, false, alive, send) {
            Some(Ok((segments, flight))) => {
                let flight = Arc::new(flight);
                if let Some(c) = self.cache.iter_mut().find(|c| Arc::ptr_eq(&c.generated, &g)) {
                    c.flight = Some((job.quad, job.preview, flight.clone(), Arc::new(segments)));
                }
                (0..n).for_each(|i| send(News::Stage(i, Stage::Flyable)));
                send(News::Flight(flight));
            }
            Some(Err(e)) => send(News::Failed { primitive: None, reason: e.to_string() }),
            None => {}
        }
    }
}

impl Engine {
    /// Caches a generation (whole, or the primitives a stopped job finished) of `job`'s routine,
    /// in place of an earlier one of the same routine.
    fn remember(&mut self, job: &Job, model: &Arc<Model>, generated: Arc<Generated>) {
        self.cache.retain(|c| c.routine != job.routine);
        self.cache.insert(
            0,
            Cached {
                routine: job.routine.clone(),
                world: job.world.clone(),
                model: model.clone(),
                settings: job.generate,
                generated,
                flight: None,
            },
        );
        self.cache.truncate(CACHED_GENERATIONS);
    }
}

/// Post-processes a generation primitive by primitive ([`PostProcessor::run_incremental`]):
/// `kept` segments are reused, the others solved (each one streamed), the whole flight checked.
/// `None` when the job was superseded meanwhile.
fn post_segments(
    job: &Job,
    g: &Generated,
    kept: &[Segment],
    preview: bool,
    alive: &(dyn Fn() -> bool + Sync),
    send: &mut dyn FnMut(News),
) -> Option<Result<(Vec<Segment>, Flight), crate::plan::PostError>> {
    let world = &*job.world;
    // The holds as this revision has them (a generation served for another length of a hold
    // has the same frames).
    let mut file = g.frames.clone();
    file.holds = g.track.holds(&job.routine);
    let result = LabeledFrames::from_file(&file, &world.scene.name).and_then(|frames| {
        let mut settings = job.preview.post;
        if preview {
            settings.optim.max_iterations = settings.optim.max_iterations.min(PREVIEW_ITERATIONS);
        }
        let corridors = CorridorBuilder::new(world, settings.corridor);
        let stop = || !alive();
        let pp = PostProcessor::new(&corridors, job.quad, settings).with_stop(&stop);
        pp.run_incremental(&frames, kept, &mut |seg| {
            if !alive() {
                return false;
            }
            send(News::Segment { index: seg.primitive, pos: segment_points(seg), passed: seg.result.report.passed });
            if !preview {
                send(News::Stage(seg.primitive, Stage::Flyable));
            }
            true
        })
    });
    match result {
        Ok(Some((segments, post))) => Some(Ok((segments, Flight { flown: sample_flown(&post, world), post, preview }))),
        Ok(None) => None,
        Err(e) => Some(Err(e)),
    }
}

/// Period (s) of the positions of a [`News::Segment`].
pub const SEGMENT_DT: f64 = 0.05;

fn segment_points(seg: &Segment) -> Vec<Vector3<f64>> {
    seg.result.trajectory.sample(SEGMENT_DT).iter().map(|s| s.pos).collect()
}

/// Reports one generation event: a step's estimates (world positions, with the coarse check's
/// verdict on each) and each finished primitive's frames and stage.
fn report(
    e: Event<'_>,
    preview: bool,
    steps: usize,
    model: &Model,
    venue: Option<&Venue<'_>>,
    send: &mut dyn FnMut(News),
) {
    match e {
        Event::Step { primitive, attempt, k, x0, origin } => {
            if k + 1 == steps && attempt == 0 {
                send(News::Stage(primitive, if preview { Stage::Previewing } else { Stage::Sampling }));
            }
            let Ok(frames) = model.frames_of(x0) else { return };
            let rejected = frames.iter().map(|f| venue.is_some_and(|v| v.coarse_collides(&origin, f))).collect();
            let samples = frames
                .iter()
                .map(|f| std::iter::once(origin).chain(f.iter().map(|f| origin + crate::base::frame_pos(f))).collect())
                .collect();
            send(News::Step(Box::new(StepView { primitive, k, steps, preview, samples, rejected })));
        }
        Event::Primitive { primitive, track, .. } => {
            send(News::Frames { index: primitive, pos: primitive_frames(track, primitive), preview });
            send(News::Stage(primitive, if preview { Stage::Previewed } else { Stage::Sampled }));
        }
    }
}

/// The layouts' path: primitives from `job.keep.len()` on optimized one after the other, then
/// the chained flight post-processed.
fn plan_layouts(job: &Job, alive: &(dyn Fn() -> bool + Sync), send: &mut dyn FnMut(News)) {
    let (routine, world, n) = (&job.routine, &*job.world, job.routine.primitives.len());
    let kept = job.keep.len().min(n);
    send(News::Started { kept });
    (0..kept).for_each(|i| send(News::Stage(i, Stage::Sampled)));
    (kept..n).for_each(|i| send(News::Stage(i, Stage::Waiting)));
    if kept < n {
        send(News::Stage(kept, Stage::Sampling));
    }
    // plan_primitives looks at its flag before each primitive; the progress callback raises it
    // once the job is superseded.
    let stop = AtomicBool::new(false);
    let plans = preview::plan_primitives(
        routine,
        job.keep.clone(),
        &job.library,
        world,
        &job.quad,
        &job.preview,
        &stop,
        &mut |i, p| {
            if !alive() {
                stop.store(true, Ordering::Relaxed);
                return;
            }
            send(News::Planned(i, Box::new(p.clone())));
            send(News::Stage(i, Stage::Sampled));
            if i + 1 < n {
                send(News::Stage(i + 1, Stage::Sampling));
            }
        },
    );
    let plans = match plans {
        Ok(p) => p,
        Err(preview::PreviewError::Cancelled) => return,
        Err(e) => {
            send(News::Failed { primitive: None, reason: e.to_string() });
            return;
        }
    };
    if !alive() {
        return;
    }
    send(News::PostProcessing);
    match preview::post_process(&plans, world, &job.quad, &job.preview, routine) {
        Ok(post) => {
            let flown = sample_flown(&post, world);
            (0..n).for_each(|i| send(News::Stage(i, Stage::Flyable)));
            send(News::Flight(Arc::new(Flight { post, flown, preview: false })));
        }
        Err(e) => send(News::Failed { primitive: None, reason: e.to_string() }),
    }
}

/// The revision [`Worker::cancel`] asks for: no job is wanted.
const NONE_WANTED: u64 = u64::MAX;

/// The long-lived planning worker: [`Worker::submit`] a job, [`Worker::drain`] its updates once
/// per frame. The thread starts with the first job that does not run [`Worker::blocking`].
pub struct Worker {
    engine: Arc<Mutex<Engine>>,
    jobs: Option<Sender<Job>>,
    tx: Sender<Update>,
    rx: Mutex<Receiver<Update>>,
    wanted: Arc<AtomicU64>,
    /// Run jobs on the calling thread (headless rendering and tests: deterministic).
    pub blocking: bool,
    /// Primitives sampled at full quality so far (counted as their frames are sent).
    pub sampled: Arc<AtomicUsize>,
}

impl Default for Worker {
    fn default() -> Self {
        let (tx, rx) = channel();
        Worker {
            engine: Arc::default(),
            jobs: None,
            tx,
            rx: Mutex::new(rx),
            wanted: Arc::new(AtomicU64::new(NONE_WANTED)),
            blocking: false,
            sampled: Arc::default(),
        }
    }
}

impl Worker {
    /// A second worker planning on `other`'s engine, so that each serves what the other made
    /// (frames, flights). Their jobs take turns on it: one waits while the other's runs (a
    /// cancelled job lets go within one denoising step).
    pub fn sharing(other: &Worker) -> Worker {
        Worker { engine: other.engine.clone(), ..Worker::default() }
    }

    /// Plans `job`, superseding whatever job runs.
    pub fn submit(&mut self, job: Job) {
        self.wanted.store(job.revision, Ordering::Relaxed);
        if self.blocking {
            let (tx, wanted, sampled) = (self.tx.clone(), self.wanted.clone(), self.sampled.clone());
            if let Ok(mut e) = self.engine.lock() {
                run_job(&mut e, &job, &wanted, &tx, &sampled);
            }
            return;
        }
        if self.jobs.is_none() {
            self.jobs = self.spawn();
        }
        if let Some(jobs) = &self.jobs
            && jobs.send(job).is_err()
        {
            self.jobs = None;
            let _ = self.tx.send(Update {
                revision: self.wanted.load(Ordering::Relaxed),
                news: News::Failed { primitive: None, reason: "the planning thread stopped".into() },
            });
        }
    }

    /// Stops the job under way (within one denoising step); what it still sends is for a
    /// revision no one waits for.
    pub fn cancel(&self) {
        self.wanted.store(NONE_WANTED, Ordering::Relaxed);
    }

    /// Whether the worker is to work on `revision` (false once it is superseded or cancelled).
    pub fn wanted(&self, revision: u64) -> bool {
        self.wanted.load(Ordering::Relaxed) == revision
    }

    /// The updates sent since the last call (never blocks).
    pub fn drain(&self) -> Vec<Update> {
        self.rx.lock().map(|rx| rx.try_iter().collect()).unwrap_or_default()
    }

    /// Waits up to `timeout` for the next update.
    pub fn recv_timeout(&self, timeout: std::time::Duration) -> Option<Update> {
        self.rx.lock().ok()?.recv_timeout(timeout).ok()
    }

    fn spawn(&self) -> Option<Sender<Job>> {
        let (jobs, queue) = channel::<Job>();
        let (engine, tx, wanted, sampled) =
            (self.engine.clone(), self.tx.clone(), self.wanted.clone(), self.sampled.clone());
        let thread = in_background("aerodm-planner", move |pool| {
            while let Ok(mut job) = queue.recv() {
                // Only the newest job matters.
                while let Ok(newer) = queue.try_recv() {
                    job = newer;
                }
                if wanted.load(Ordering::Relaxed) != job.revision {
                    continue;
                }
                let work = || {
                    if let Ok(mut e) = engine.lock() {
                        run_job(&mut e, &job, &wanted, &tx, &sampled);
                    }
                };
                match pool {
                    Some(p) => p.install(work),
                    None => work(),
                }
            }
        });
        thread.ok().map(|_| jobs)
    }
}

/// Runs `work` on a thread of its own named `name`, at the lower priority of the module's note,
/// given a rayon pool of as many threads, as low, to compute on (`None` if it could not be made:
/// then the global pool).
pub fn in_background(
    name: &str,
    work: impl FnOnce(Option<&rayon::ThreadPool>) + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    let pool_name = name.to_string();
    std::thread::Builder::new().name(name.into()).spawn(move || {
        lower_priority();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(std::thread::available_parallelism().map_or(2, |n| n.get()))
            .thread_name(move |i| format!("{pool_name}-{i}"))
            .start_handler(|_| lower_priority())
            .build()
            .ok();
        work(pool.as_ref());
    })
}

fn run_job(e: &mut Engine, job: &Job, wanted: &AtomicU64, tx: &Sender<Update>, sampled: &AtomicUsize) {
    let revision = job.revision;
    let alive = || wanted.load(Ordering::Relaxed) == revision;
    e.run(job, &alive, &mut |news| {
        // Counted as it happens, so a reader sees what this job has recomputed so far.
        if matches!(news, News::Frames { preview: false, .. }) {
            sampled.fetch_add(1, Ordering::Relaxed);
        }
        let _ = tx.send(Update { revision, news });
    });
}

/// Lowers the calling thread's scheduling priority (nice 10), so the window's threads win the
/// cores when both want them.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    #[allow(unsafe_code)]
    // SAFETY: setpriority with `who = 0` changes only the calling thread's nice value (Linux
    // threads have their own); no memory is passed.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 10);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::routine::{Edit, Primitive};

    /// The shipped model, the factory and the maneuvers.
    fn shipped() -> (Arc<Model>, Arc<World>, Arc<Library>) {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let model = Arc::new(Model::load(&root.join("weights")).unwrap());
        let world = Arc::new(World::load(&root.join("scenes/factory.json")).unwrap());
        (model, world, Arc::new(Library::builtin().unwrap()))
    }

    fn job(revision: u64, model: &Arc<Model>, world: &Arc<World>, library: &Arc<Library>) -> Job {
        let mut routine = Routine::new("factory", world);
        routine.start.pos = [2.0, 6.5, 1.5];
        routine.primitives = vec![Primitive::new([7.0, 6.5, 1.5], "any"), Primitive::new([12.0, 6.5, 2.0], "any")];
        routine.primitives[1].seed = revision;
        Job {
            revision,
            routine,
            world: world.clone(),
            library: library.clone(),
            quad: Quadrotor::default(),
            preview: PreviewSettings::default(),
            generate: GenerateSettings { batch: 4, ..Default::default() },
            model: Some(model.clone()),
            preview_batch: 2,
            keep: Vec::new(),
        }
    }

    /// The primitives a superseded job finished are kept: the same routine submitted again
    /// resumes after them.
    #[test]
    fn a_superseded_jobs_finished_primitives_are_kept() {
        let (model, world, library) = shipped();
        let mut worker = Worker::default();
        let mut first = job(1, &model, &world, &library);
        first.preview_batch = 0;
        first.routine.primitives.push(Primitive::new([16.0, 6.5, 2.0], "any"));
        let wait = std::time::Duration::from_secs(120);
        worker.submit(first.clone());
        // Stop it once its first primitive is final.
        loop {
            let u = worker.recv_timeout(wait).expect("the first job reports");
            if matches!(u.news, News::Frames { index: 0, preview: false, .. }) {
                break;
            }
        }
        worker.cancel();
        let again = Job { revision: 2, ..first };
        worker.submit(again);
        loop {
            let u = worker.recv_timeout(wait).expect("the second job reports");
            if u.revision == 2
                && let News::Started { kept } = u.news
            {
                assert!(kept >= 1, "the finished primitive was not kept");
                break;
            }
        }
    }

    /// A job submitted while another runs supersedes it: once anything of the new revision has
    /// arrived, nothing of the old one does (the worker stopped it within a step), and the new
    /// one runs to its flight.
    #[test]
    fn a_newer_job_supersedes_the_one_under_way() {
        let (model, world, library) = shipped();
        let mut worker = Worker::default();
        worker.submit(job(1, &model, &world, &library));
        // Wait for the first job's third denoising step, then supersede it.
        let wait = std::time::Duration::from_secs(120);
        let mut steps = 0;
        while steps < 3 {
            let u = worker.recv_timeout(wait).expect("the first job reports");
            steps += usize::from(matches!(u.news, News::Step(_)));
        }
        worker.submit(job(2, &model, &world, &library));
        let mut seen_new = false;
        loop {
            let u = worker.recv_timeout(wait).expect("the second job reports");
            if u.revision == 2 {
                seen_new = true;
                match &u.news {
                    News::Flight(f) if !f.preview => break,
                    News::Failed { .. } => break,
                    _ => {}
                }
            } else {
                assert!(!seen_new, "an update of the superseded job after the new one's: {:?}", u.news);
            }
        }
    }
    /// The acceptance walk on the shipped five-maneuver factory routine, through the
    /// worker: dragging the third target keeps primitives 1–2 bit-identical and samples 3–5;
    /// rerolling the fourth samples only 4–5; undo serves the earlier flight from the cache
    /// with nothing sampled.
    #[test]
    fn drag_the_third_reroll_the_fourth_undo() {
        let (model, world, library) = shipped();
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let routine = Routine::load(&root.join("assets/routines/factory5.json"), &library).unwrap();
        let mut worker = Worker::default();
        struct Seen {
            kept: usize,
            frames: Vec<Option<Vec<Vector3<f64>>>>,
            sampled: Vec<usize>,
            flight: Arc<Flight>,
        }
        let mut run = |revision: u64, routine: &Routine| -> Seen {
            let mut job = job(revision, &model, &world, &library);
            job.routine = routine.clone();
            job.preview_batch = 0;
            worker.submit(job);
            let n = routine.primitives.len();
            let (mut kept, mut frames, mut sampled) = (None, vec![None; n], Vec::new());
            loop {
                let u = worker.recv_timeout(std::time::Duration::from_secs(300)).expect("the job reports");
                assert_eq!(u.revision, revision, "only the current revision reports here");
                match u.news {
                    News::Started { kept: k } => kept = Some(k),
                    News::Kept(f) => f.into_iter().enumerate().for_each(|(i, p)| frames[i] = Some(p)),
                    News::Step(v) if !sampled.contains(&v.primitive) => sampled.push(v.primitive),
                    News::Frames { index, pos, preview: false } => frames[index] = Some(pos),
                    News::Flight(flight) if !flight.preview => {
                        return Seen { kept: kept.expect("Started comes first"), frames, sampled, flight };
                    }
                    News::Failed { reason, .. } => panic!("revision {revision} failed: {reason}"),
                    _ => {}
                }
            }
        };
        let a = run(1, &routine);
        assert_eq!((a.kept, a.sampled.clone()), (0, vec![0, 1, 2, 3, 4]));
        let mut history = crate::routine::History::default();
        let mut doc = routine.clone();
        let t = doc.primitives[2].target;
        let to = [t[0], t[1] + 1.0, t[2]];
        history.apply(&mut doc, Edit::SetTarget { index: 2, from: t, to }, None).unwrap();
        let dragged = run(2, &doc);
        assert_eq!((dragged.kept, dragged.sampled.clone()), (2, vec![2, 3, 4]));
        assert_eq!(dragged.frames[..2], a.frames[..2], "primitives 1–2 bit-identical");
        for i in 2..5 {
            assert_ne!(dragged.frames[i], a.frames[i], "primitive {} regenerated", i + 1);
        }
        let seed = doc.primitives[3].seed;
        history.apply(&mut doc, Edit::SetSeed { index: 3, from: seed, to: seed + 1 }, None).unwrap();
        let rerolled = run(3, &doc);
        assert_eq!((rerolled.kept, rerolled.sampled.clone()), (3, vec![3, 4]));
        assert_eq!(rerolled.frames[..3], dragged.frames[..3], "primitives 1–3 bit-identical");
        assert_ne!(rerolled.frames[3], dragged.frames[3], "primitive 4 rerolled");
        history.undo(&mut doc).unwrap();
        let undone = run(4, &doc);
        assert_eq!((undone.kept, undone.sampled.clone()), (5, vec![]), "undo samples nothing");
        assert!(Arc::ptr_eq(&undone.flight, &dragged.flight), "undo shows the dragged routine's flight itself");
        assert_eq!(undone.frames, dragged.frames);
    }
}
