//! The editor's state as resources: the document with its history, the plans made from it in
//! the background, the selection, playback and view options. Systems read these; only
//! [`Doc::edit`], [`Doc::undo`] and [`Doc::redo`] change the routine.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use bevy::prelude::*;

use crate::diffusion::sampler::Model;
use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::plan::PostResult;
use crate::plan::generate::{Event, GenerateSettings};
use crate::plan::preview::{self, PreviewSettings, PrimitivePlan};
use crate::routine::{Edit, History, Issue, Reach, Routine};
use crate::world::World;

/// The open document.
#[derive(Resource)]
pub struct Doc {
    /// The routine.
    pub routine: Routine,
    /// Its undo/redo stack.
    pub history: History,
    /// Where it is saved (`None`: never saved).
    pub path: Option<PathBuf>,
    /// The venue.
    pub world: Arc<World>,
    /// The maneuvers.
    pub library: Arc<Library>,
    /// The vehicle.
    pub quad: Quadrotor,
    /// What is wrong with the targets, recomputed on every change.
    pub issues: Vec<Issue>,
    /// Bumped by every change (plans are tagged with the revision they were made for).
    pub revision: u64,
    /// The first primitive whose plan the changes since the last plan request invalidate.
    pub dirty_from: Option<usize>,
    /// The last error to show the user (a file that would not open, an edit that did not fit).
    pub message: Option<String>,
}

impl Doc {
    /// A document over `routine` in `world`.
    pub fn new(
        routine: Routine,
        path: Option<PathBuf>,
        world: Arc<World>,
        library: Arc<Library>,
        quad: Quadrotor,
    ) -> Self {
        let mut d = Doc {
            routine,
            history: History::default(),
            path,
            world,
            library,
            quad,
            issues: Vec::new(),
            revision: 0,
            dirty_from: Some(0),
            message: None,
        };
        d.refresh();
        d
    }

    fn refresh(&mut self) {
        self.issues = self.routine.issues(&self.world, &Reach::default());
        self.revision += 1;
    }

    fn invalidate(&mut self, from: usize) {
        if from == usize::MAX {
            return;
        }
        self.dirty_from = Some(self.dirty_from.map_or(from, |d| d.min(from)));
    }

    /// Applies an edit through the history (`merge`: the drag it belongs to).
    pub fn edit(&mut self, edit: Edit, merge: Option<u64>) {
        let from = edit.first_affected();
        match self.history.apply(&mut self.routine, edit, merge) {
            Ok(()) => {
                self.invalidate(from);
                self.refresh();
            }
            Err(e) => self.message = Some(e.to_string()),
        }
    }

    /// Undoes the last step.
    pub fn undo(&mut self) {
        if let Some(e) = self.history.undo(&mut self.routine) {
            self.invalidate(e.first_affected());
            self.refresh();
        }
    }

    /// Redoes the last undone step.
    pub fn redo(&mut self) {
        if let Some(e) = self.history.redo(&mut self.routine) {
            self.invalidate(e.first_affected());
            self.refresh();
        }
    }

    /// Plans the whole routine again (the planner's settings changed, not the routine).
    pub fn replan(&mut self) {
        self.invalidate(0);
        self.revision += 1;
    }

    /// Replaces the whole document (new / open).
    pub fn replace(&mut self, routine: Routine, path: Option<PathBuf>, world: Arc<World>) {
        self.routine = routine;
        self.path = path;
        self.world = world;
        self.history.clear();
        self.invalidate(0);
        self.refresh();
    }

    /// The title for the window and the status bar.
    pub fn title(&self) -> String {
        let name = self
            .path
            .as_ref()
            .and_then(|p| p.file_name())
            .map_or("untitled".to_string(), |n| n.to_string_lossy().into_owned());
        format!("{}{} — aerodm", name, if self.history.dirty() { " •" } else { "" })
    }
}

/// One instant of the flown trajectory (a [`crate::minco::Sample`] with its clearance), sampled
/// once when it arrives (playback and plots read these instead of integrating the heading every
/// frame).
#[derive(Debug, Clone, Copy)]
pub struct FlownSample {
    /// Time (s).
    pub t: f64,
    /// Position (m).
    pub pos: nalgebra::Vector3<f64>,
    /// Speed (m/s).
    pub speed: f64,
    /// Attitude (body to world).
    pub rot: nalgebra::Matrix3<f64>,
    /// Mass-normalized collective thrust (m/s²).
    pub thrust: f64,
    /// Body rates (rad/s).
    pub omega: nalgebra::Vector3<f64>,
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

/// What the background planner has made for the document.
#[derive(Resource, Default)]
pub struct Plans {
    /// Per primitive, its optimized flight (in order; shorter than the routine while planning).
    pub primitives: Vec<PrimitivePlan>,
    /// The post-processed routine, when planning has finished.
    pub post: Option<PostResult>,
    /// Its flown attitude, thrust and rates every [`FLOWN_DT`].
    pub flown: Vec<FlownSample>,
    /// The model's frames so far (world positions), per generated primitive.
    pub generated: Vec<Vec<nalgebra::Vector3<f64>>>,
    /// The revision the plans belong to.
    pub revision: u64,
    /// Planning status for the status bar.
    pub status: PlanStatus,
}

/// Where planning is.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum PlanStatus {
    /// Nothing to plan.
    #[default]
    Idle,
    /// Optimizing a primitive (0-based), or post-processing (`None`).
    Running {
        /// The primitive being optimized.
        primitive: Option<usize>,
        /// Since when.
        since: f64,
        /// The denoising step (counting down), when the model samples it.
        step: Option<usize>,
    },
    /// Finished.
    Done {
        /// Seconds it took.
        seconds: f64,
    },
    /// Failed, with the reason.
    Failed(String),
    /// Cancelled by the user; the next edit (or "Plan again") plans anew.
    Cancelled,
}

/// A message from the planning thread.
enum PlanMsg {
    Primitive(u64, usize, Box<PrimitivePlan>),
    Post(u64, Box<PostResult>, Vec<FlownSample>),
    Failed(u64, String),
    Started(u64, Option<usize>),
    Step(u64, usize, usize),
    Generated(u64, Vec<Vec<nalgebra::Vector3<f64>>>),
}

/// What proposes each primitive's flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Proposer {
    /// The maneuver layouts, optimized one by one (no model; quick, deterministic).
    #[default]
    Optimizer,
    /// The AeroDM model: batched, guided, collision-checked sampling chained by histories.
    Model,
}

/// What the panels ask of the planner; [`apply_planner_commands`] carries it out (and re-plans
/// the routine when it changes anything) before the plans are requested.
#[derive(Message, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannerCommand {
    /// Propose the flights with this.
    Proposer(Proposer),
    /// Samples per primitive of the model.
    Batch(usize),
    /// Stop the planning under way (within one denoising step or optimizer stage).
    Cancel,
    /// Plan the whole routine again.
    Replan,
}

/// Applies the panels' [`PlannerCommand`]s: the whole routine is planned again after any that
/// changes the planner.
pub fn apply_planner_commands(
    mut doc: ResMut<Doc>,
    mut planner: ResMut<Planner>,
    mut plans: ResMut<Plans>,
    mut commands: MessageReader<PlannerCommand>,
) {
    for c in commands.read() {
        let changed = match *c {
            PlannerCommand::Cancel => {
                if let Some(flag) = planner.cancel.take() {
                    flag.store(true, Ordering::Relaxed);
                }
                if matches!(plans.status, PlanStatus::Running { .. }) {
                    plans.status = PlanStatus::Cancelled;
                    // What the stopped worker had sent, or still sends, is for no revision shown.
                    plans.revision = u64::MAX;
                }
                false
            }
            PlannerCommand::Replan => true,
            PlannerCommand::Proposer(p) if p != planner.proposer => {
                planner.proposer = p;
                true
            }
            PlannerCommand::Batch(b) if b != planner.generate.batch && b > 0 => {
                planner.generate.batch = b;
                true
            }
            _ => false,
        };
        if changed {
            doc.replan();
        }
    }
}

/// The background planner: one thread per request, superseded (cancelled) by the next.
#[derive(Resource)]
pub struct Planner {
    tx: Sender<PlanMsg>,
    rx: Mutex<Receiver<PlanMsg>>,
    cancel: Option<Arc<AtomicBool>>,
    started: Option<Instant>,
    /// Run planning on the calling thread (headless rendering: deterministic, no frame skew).
    pub blocking: bool,
    /// Preview settings.
    pub settings: PreviewSettings,
    /// What proposes the flights.
    pub proposer: Proposer,
    /// The model, if one loaded (else why not).
    pub model: Result<Arc<Model>, String>,
    /// How the model generates.
    pub generate: GenerateSettings,
    /// The routines the model generated lately, with what they were made from and their
    /// post-processed flights; shared with the workers that fill it.
    cache: Arc<Mutex<Vec<LastGeneration>>>,
    /// Primitives the model has sampled since the planner was made (each kept or resumed one is
    /// not counted): what an edit recomputed.
    pub sampled_primitives: Arc<std::sync::atomic::AtomicUsize>,
}

/// Generations kept for undo, redo and states seen before.
const CACHED_GENERATIONS: usize = 16;

/// A finished generation and everything that determined it: a later request resumes from the
/// primitives it still shares with the document ([`LastGeneration::shared`]).
#[derive(Clone)]
struct LastGeneration {
    routine: Routine,
    world: Arc<World>,
    model: Arc<Model>,
    settings: GenerateSettings,
    generated: Arc<crate::plan::generate::Generated>,
    /// Its post-processed flight, with the vehicle and preview settings it was made with.
    post: Option<(Quadrotor, PreviewSettings, Arc<(PostResult, Vec<FlownSample>)>)>,
}

impl LastGeneration {
    /// How many leading primitives of `routine` this generation made exactly as a fresh one
    /// would: all the primitives they share in order, when the venue, the model, the settings,
    /// the start and the seed are the same (else 0).
    fn shared(&self, routine: &Routine, world: &Arc<World>, model: &Arc<Model>, settings: &GenerateSettings) -> usize {
        let same = Arc::ptr_eq(&self.world, world)
            && Arc::ptr_eq(&self.model, model)
            && self.settings == *settings
            && self.routine.start == routine.start
            && self.routine.seed == routine.seed;
        if !same {
            return 0;
        }
        self.routine.primitives.iter().zip(&routine.primitives).take_while(|(a, b)| a == b).count()
    }
}

/// The frames of each primitive of a chain (world positions, from the frame it starts at).
fn per_primitive(track: &crate::plan::generate::FrameChain) -> Vec<Vec<nalgebra::Vector3<f64>>> {
    (0..track.primitives())
        .map(|i| track.pos[track.starts[i] - 1..track.starts.get(i + 1).copied().unwrap_or(track.pos.len())].to_vec())
        .collect()
}

impl Default for Planner {
    fn default() -> Self {
        let (tx, rx) = channel();
        Planner {
            tx,
            rx: Mutex::new(rx),
            cancel: None,
            started: None,
            blocking: false,
            settings: PreviewSettings::default(),
            proposer: Proposer::Optimizer,
            model: Err("no model loaded".into()),
            generate: GenerateSettings::default(),
            cache: Arc::new(Mutex::new(Vec::new())),
            sampled_primitives: Arc::new(std::sync::atomic::AtomicUsize::new(0)),
        }
    }
}

impl Planner {
    /// A planner with the shipped model (`weights/`) loaded and proposing the flights, or the
    /// optimizer's layouts proposing with the reason the model did not load.
    pub fn with_shipped_model() -> Planner {
        let dir = crate::io::shipped("weights");
        let model = Model::load(&dir).map(Arc::new).map_err(|e| e.to_string());
        let proposer = if model.is_ok() { Proposer::Model } else { Proposer::Optimizer };
        Planner { model, proposer, ..Planner::default() }
    }
}

/// Generates the routine with the model, then post-processes its frames.
#[allow(clippy::too_many_arguments)]
fn run_generate(
    tx: &Sender<PlanMsg>,
    revision: u64,
    routine: &Routine,
    world: &Arc<World>,
    library: &Library,
    quad: &Quadrotor,
    model: &Arc<Model>,
    settings: &PreviewSettings,
    generate: &GenerateSettings,
    cancel: &AtomicBool,
    cache: &Mutex<Vec<LastGeneration>>,
    sampled: &std::sync::atomic::AtomicUsize,
) {
    if routine.primitives.is_empty() {
        return;
    }
    // Resume from the cached generation that shares the most primitives with this routine:
    // those are kept bit-identical and drawn at once; the first one that differs and all after
    // it regenerate. The same routine again (undo, redo, a state seen before) is served whole,
    // its post-processed flight too when the vehicle and settings are the same.
    let (earlier, keep) = cache
        .lock()
        .ok()
        .and_then(|c| {
            let (l, k) = c.iter().map(|l| (l, l.shared(routine, world, model, generate))).max_by_key(|(_, k)| *k)?;
            Some((l.clone(), k))
        })
        .map_or((None, 0), |(l, k)| (Some(l), k));
    if let Some(l) = earlier.as_ref().filter(|l| keep == routine.primitives.len() && l.routine == *routine)
        && let Some((_, _, post)) = l.post.as_ref().filter(|(q, s, _)| q == quad && s == settings)
    {
        let _ = tx.send(PlanMsg::Generated(revision, per_primitive(&l.generated.track)));
        let _ = tx.send(PlanMsg::Post(revision, Box::new(post.0.clone()), post.1.clone()));
        return;
    }
    let resume = earlier.as_ref().filter(|_| keep > 0).map(|l| (&*l.generated, keep));
    if let Some((g, k)) = resume {
        let _ = tx.send(PlanMsg::Generated(revision, per_primitive(&g.track.first(k))));
    }
    let _ = tx.send(PlanMsg::Started(revision, (keep < routine.primitives.len()).then_some(keep)));
    let classifier = crate::maneuver::classify::Classifier::new(library);
    let result =
        crate::plan::generate::generate_from(model, world, routine, generate, library, &classifier, resume, |e| {
            if cancel.load(Ordering::Relaxed) {
                return std::ops::ControlFlow::Break(());
            }
            match e {
                Event::Step { primitive, k, .. } => {
                    let _ = tx.send(PlanMsg::Step(revision, primitive, k));
                }
                Event::Primitive { primitive, track } => {
                    sampled.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.send(PlanMsg::Generated(revision, per_primitive(track)));
                    let _ = tx.send(PlanMsg::Started(
                        revision,
                        (primitive + 1 < routine.primitives.len()).then_some(primitive + 1),
                    ));
                }
            }
            std::ops::ControlFlow::Continue(())
        });
    let g = match result {
        Ok(g) => {
            let g = Arc::new(g);
            if let Ok(mut c) = cache.lock() {
                c.retain(|l| l.routine != *routine);
                c.insert(
                    0,
                    LastGeneration {
                        routine: routine.clone(),
                        world: world.clone(),
                        model: model.clone(),
                        settings: *generate,
                        generated: g.clone(),
                        post: None,
                    },
                );
                c.truncate(CACHED_GENERATIONS);
            }
            g
        }
        Err(crate::plan::generate::GenerateError::Cancelled) => return,
        Err(e) => {
            let _ = tx.send(PlanMsg::Failed(revision, e.to_string()));
            return;
        }
    };
    let _ = tx.send(PlanMsg::Started(revision, None));
    match preview::post_process_frames(&g.frames, world, quad, settings, &routine.scene) {
        Ok(post) => {
            let flown = sample_flown(&post, world);
            if let Ok(mut c) = cache.lock()
                && let Some(l) = c.iter_mut().find(|l| Arc::ptr_eq(&l.generated, &g))
            {
                l.post = Some((*quad, *settings, Arc::new((post.clone(), flown.clone()))));
            }
            let _ = tx.send(PlanMsg::Post(revision, Box::new(post), flown));
        }
        Err(e) => {
            let _ = tx.send(PlanMsg::Failed(revision, e.to_string()));
        }
    }
}

fn run_plan(
    tx: &Sender<PlanMsg>,
    revision: u64,
    routine: &Routine,
    keep: Vec<PrimitivePlan>,
    world: &World,
    library: &Library,
    quad: &Quadrotor,
    settings: &PreviewSettings,
    cancel: &AtomicBool,
) {
    if routine.primitives.is_empty() {
        return;
    }
    let _ = tx.send(PlanMsg::Started(revision, Some(keep.len())));
    let plans = preview::plan_primitives(routine, keep, library, world, quad, settings, cancel, &mut |i, p| {
        let _ = tx.send(PlanMsg::Primitive(revision, i, Box::new(p.clone())));
        let _ = tx.send(PlanMsg::Started(revision, (i + 1 < routine.primitives.len()).then_some(i + 1)));
    });
    let plans = match plans {
        Ok(p) => p,
        Err(preview::PreviewError::Cancelled) => return,
        Err(e) => {
            let _ = tx.send(PlanMsg::Failed(revision, e.to_string()));
            return;
        }
    };
    if cancel.load(Ordering::Relaxed) {
        return;
    }
    let _ = tx.send(PlanMsg::Started(revision, None));
    match preview::post_process(&plans, world, quad, settings, &routine.scene) {
        Ok(post) => {
            let flown = sample_flown(&post, world);
            let _ = tx.send(PlanMsg::Post(revision, Box::new(post), flown));
        }
        Err(e) => {
            let _ = tx.send(PlanMsg::Failed(revision, e.to_string()));
        }
    }
}

/// Starts planning when the document changed: primitives before the first changed one keep
/// their plans, the rest are re-planned on a background thread that a newer change cancels.
pub fn request_plans(mut doc: ResMut<Doc>, mut plans: ResMut<Plans>, mut planner: ResMut<Planner>, time: Res<Time>) {
    let Some(from) = doc.dirty_from.take() else { return };
    if let Some(c) = planner.cancel.take() {
        c.store(true, Ordering::Relaxed);
    }
    // The model resumes from the cached generation that shares the most with the document
    // (run_generate); its frames are not per-primitive plans, so none are kept here.
    let model = match (planner.proposer, &planner.model) {
        (Proposer::Model, Ok(m)) => Some(m.clone()),
        _ => None,
    };
    let keep_n = if model.is_some() { 0 } else { from.min(doc.routine.primitives.len()) };
    let keep: Vec<PrimitivePlan> = plans.primitives.iter().take(keep_n).cloned().collect();
    plans.primitives.truncate(keep.len());
    plans.post = None;
    plans.flown.clear();
    plans.generated.clear();
    plans.revision = doc.revision;
    if doc.routine.primitives.is_empty() {
        plans.status = PlanStatus::Idle;
        return;
    }
    plans.status = PlanStatus::Running { primitive: Some(keep.len()), since: time.elapsed_secs_f64(), step: None };
    let cancel = Arc::new(AtomicBool::new(false));
    planner.cancel = Some(cancel.clone());
    planner.started = Some(Instant::now());
    let (tx, routine, world, library, quad, settings, revision) = (
        planner.tx.clone(),
        doc.routine.clone(),
        doc.world.clone(),
        doc.library.clone(),
        doc.quad,
        planner.settings,
        doc.revision,
    );
    if let Some(m) = model {
        let (generate, cache, sampled) = (planner.generate, planner.cache.clone(), planner.sampled_primitives.clone());
        let run = move || {
            run_generate(
                &tx, revision, &routine, &world, &library, &quad, &m, &settings, &generate, &cancel, &cache, &sampled,
            )
        };
        if planner.blocking {
            run();
        } else {
            std::thread::Builder::new().name("aerodm-generate".into()).spawn(run).expect("spawn the generation thread");
        }
        return;
    }
    if planner.blocking {
        run_plan(&tx, revision, &routine, keep, &world, &library, &quad, &settings, &cancel);
    } else {
        std::thread::Builder::new()
            .name("aerodm-plan".into())
            .spawn(move || run_plan(&tx, revision, &routine, keep, &world, &library, &quad, &settings, &cancel))
            .expect("spawn the planning thread");
    }
}

/// Takes what the planner has sent (never blocks); drops results of superseded revisions.
pub fn receive_plans(mut plans: ResMut<Plans>, planner: Res<Planner>, time: Res<Time>) {
    let Ok(rx) = planner.rx.lock() else { return };
    while let Ok(msg) = rx.try_recv() {
        match msg {
            PlanMsg::Started(r, primitive) if r == plans.revision => {
                plans.status = PlanStatus::Running { primitive, since: time.elapsed_secs_f64(), step: None }
            }
            PlanMsg::Step(r, primitive, k) if r == plans.revision => {
                let since =
                    if let PlanStatus::Running { since, .. } = plans.status { since } else { time.elapsed_secs_f64() };
                plans.status = PlanStatus::Running { primitive: Some(primitive), since, step: Some(k) };
            }
            PlanMsg::Generated(r, g) if r == plans.revision => plans.generated = g,
            PlanMsg::Primitive(r, i, p) if r == plans.revision => {
                plans.primitives.truncate(i);
                plans.primitives.push(*p);
            }
            PlanMsg::Post(r, p, flown) if r == plans.revision => {
                plans.post = Some(*p);
                plans.flown = flown;
                plans.status = PlanStatus::Done { seconds: planner.started.map_or(0.0, |s| s.elapsed().as_secs_f64()) };
            }
            PlanMsg::Failed(r, e) if r == plans.revision => plans.status = PlanStatus::Failed(e),
            _ => {}
        }
    }
}

/// The selected primitive.
#[derive(Resource, Default)]
pub struct Selection {
    /// Index into the routine's primitives.
    pub primitive: Option<usize>,
}

impl Plans {
    /// The flown sample nearest to `t`.
    pub fn flown_at(&self, t: f64) -> Option<&FlownSample> {
        if self.flown.is_empty() {
            return None;
        }
        let k = ((t / FLOWN_DT).round().max(0.0) as usize).min(self.flown.len() - 1);
        self.flown.get(k)
    }

    /// Duration (s) of the flight shown (post-processed, else the primitives planned so far).
    pub fn duration(&self) -> f64 {
        match &self.post {
            Some(p) => p.trajectory.duration(),
            None => self.primitives.iter().map(|p| p.trajectory.duration()).sum(),
        }
    }
}

/// Playback of the planned flight.
#[derive(Resource)]
pub struct Playback {
    /// Time (s) along the flight.
    pub t: f64,
    /// Whether it advances.
    pub playing: bool,
    /// Speed multiplier.
    pub speed: f64,
}

impl Default for Playback {
    fn default() -> Self {
        Playback { t: 0.0, playing: false, speed: 1.0 }
    }
}

/// How the path is coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColorBy {
    /// Speed against the limit.
    #[default]
    Speed,
    /// Clearance to the nearest obstacle.
    Clearance,
}

/// View options.
#[derive(Resource, Default)]
pub struct ViewOptions {
    /// Path colouring.
    pub color_by: ColorBy,
    /// Show the keyboard help overlay.
    pub help: bool,
    /// Height (m) of the working plane clicks land on when they miss the venue.
    pub plane_height: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::routine::{ANY, Primitive};

    /// The planner's two systems over a document in the factory, with the shipped model proposing
    /// (blocking, small batches).
    fn app(targets: &[[f64; 3]]) -> App {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let world = World::load(&root.join("scenes/factory.json")).unwrap();
        let library = Library::builtin().unwrap();
        let mut routine = Routine::new("factory", &world);
        routine.start.pos = [2.0, 6.5, 1.5];
        routine.primitives =
            targets.iter().map(|t| Primitive { target: *t, maneuver: ANY.into(), mirrored: None }).collect();
        let doc = Doc::new(routine, None, Arc::new(world), Arc::new(library), Quadrotor::default());
        let mut planner = Planner::with_shipped_model();
        assert!(planner.model.is_ok(), "the shipped model loads");
        assert_eq!(planner.proposer, Proposer::Model, "the model proposes by default");
        planner.blocking = true;
        planner.generate.batch = 4;
        let mut app = App::new();
        app.insert_resource(doc)
            .insert_resource(planner)
            .init_resource::<Plans>()
            .init_resource::<Time>()
            .add_systems(Update, (request_plans, receive_plans).chain());
        app
    }

    #[test]
    fn an_edit_regenerates_from_the_primitive_it_changed_and_keeps_the_ones_before() {
        let mut app = app(&[[6.0, 6.5, 2.0], [10.0, 6.0, 2.5], [14.0, 6.5, 2.0]]);
        app.update();
        let sampled = app.world().resource::<Planner>().sampled_primitives.clone();
        let count = || sampled.load(Ordering::Relaxed);
        let before = app.world().resource::<Plans>().generated.clone();
        let post_before = app.world().resource::<Plans>().post.as_ref().map(|p| p.trajectory.clone());
        assert_eq!(before.len(), 3, "every primitive generated");
        assert_eq!(count(), 3);
        // Move the third target 1 m: the first two primitives stay bit-identical.
        {
            let mut doc = app.world_mut().resource_mut::<Doc>();
            let from = doc.routine.primitives[2].target;
            doc.edit(Edit::SetTarget { index: 2, from, to: [from[0], from[1] + 1.0, from[2]] }, None);
        }
        app.update();
        let after = app.world().resource::<Plans>().generated.clone();
        assert_eq!(after.len(), 3);
        assert_eq!(after[..2], before[..2], "the primitives before the edit are kept as they were");
        assert_ne!(after[2], before[2], "the edited one regenerated");
        assert_eq!(count(), 4, "only the edited primitive was sampled");
        // Undo: the routine as it was, and the flight as it was.
        app.world_mut().resource_mut::<Doc>().undo();
        app.update();
        assert_eq!(app.world().resource::<Plans>().generated, before, "undo gives the earlier flight back");
        assert_eq!(count(), 4, "…from the cache, with nothing sampled");
        let post_undone = app.world().resource::<Plans>().post.as_ref().map(|p| p.trajectory.clone());
        assert!(post_before.is_some() && post_undone == post_before, "and its post-processed flight");
        // Redo: the edited state, again from the cache.
        app.world_mut().resource_mut::<Doc>().redo();
        app.update();
        assert_eq!(app.world().resource::<Plans>().generated, after);
        assert_eq!(count(), 4);
    }
    #[test]
    fn a_cancelled_plan_stops_ignores_what_the_worker_still_sends_and_plans_again_when_asked() {
        let mut app = app(&[[6.0, 6.5, 2.0]]);
        app.add_message::<PlannerCommand>();
        app.add_systems(Update, apply_planner_commands.before(request_plans));
        app.update();
        assert!(matches!(app.world().resource::<Plans>().status, PlanStatus::Done { .. }));
        // A plan under way (as the non-blocking worker leaves it), cancelled by the panels.
        let flag = Arc::new(AtomicBool::new(false));
        app.world_mut().resource_mut::<Planner>().cancel = Some(flag.clone());
        let revision = {
            let mut plans = app.world_mut().resource_mut::<Plans>();
            plans.status = PlanStatus::Running { primitive: Some(0), since: 0.0, step: Some(3) };
            plans.revision
        };
        app.world_mut().write_message(PlannerCommand::Cancel);
        app.update();
        assert!(flag.load(Ordering::Relaxed), "the worker is told to stop");
        assert_eq!(app.world().resource::<Plans>().status, PlanStatus::Cancelled);
        // A step the worker sent before it stopped changes nothing.
        let tx = app.world().resource::<Planner>().tx.clone();
        tx.send(PlanMsg::Step(revision, 0, 2)).unwrap();
        app.update();
        assert_eq!(app.world().resource::<Plans>().status, PlanStatus::Cancelled);
        // "Plan again" plans the routine anew.
        app.world_mut().write_message(PlannerCommand::Replan);
        app.update();
        assert!(matches!(app.world().resource::<Plans>().status, PlanStatus::Done { .. }));
        assert_eq!(app.world().resource::<Plans>().generated.len(), 1);
    }
}
