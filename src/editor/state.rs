//! The editor's state as resources: the document with its history, the plans made from it in
//! the background, the selection, playback and view options. Systems read these; only
//! [`Doc::edit`], [`Doc::undo`] and [`Doc::redo`] change the routine.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use bevy::prelude::*;

use crate::diffusion::sampler::Model;
use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::plan::PostResult;
use crate::plan::generate::GenerateSettings;
use crate::plan::live::{Job, News, PREVIEW_BATCH, Update, Worker};
use crate::plan::preview::{PreviewSettings, PrimitivePlan};
use crate::routine::{Edit, History, Issue, Reach, Routine};
use crate::show::Show;
use crate::show::edit::ShowEdit;

/// Drone `i`'s routine as the editor shows it (named as the show, which an [`Edit::Rename`]
/// renames).
fn selected_routine(show: &Show, i: usize) -> Routine {
    let mut r = show.routine(i).or_else(|| show.routine(0)).expect("a show has a drone with a routine");
    r.name = show.name.clone();
    r.export = show.routine_export.clone();
    r
}
use crate::world::World;

/// The open document: a show of one or more drones, the selected drone's routine beside it.
#[derive(Resource)]
pub struct Doc {
    /// The show (a routine file opens as a one-drone show and is saved back as a routine).
    pub show: Show,
    /// The selected drone (the one edited, planned live and plotted).
    pub drone: usize,
    /// The selected drone's routine (a copy's as its copy makes it): kept in step with the
    /// show by every change; edits go through [`Doc::edit`].
    pub routine: Routine,
    /// The show's undo/redo stack.
    pub history: History<ShowEdit>,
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
    /// A document over `routine` (a one-drone show) in `world`.
    pub fn new(
        routine: Routine,
        path: Option<PathBuf>,
        world: Arc<World>,
        library: Arc<Library>,
        quad: Quadrotor,
    ) -> Self {
        Doc::with_show(Show::from_routine(routine), path, world, library, quad)
    }

    /// A document over `show` in `world`, its first drone selected.
    pub fn with_show(
        show: Show,
        path: Option<PathBuf>,
        world: Arc<World>,
        library: Arc<Library>,
        quad: Quadrotor,
    ) -> Self {
        let routine = selected_routine(&show, 0);
        let mut d = Doc {
            show,
            drone: 0,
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
        self.drone = self.drone.min(self.show.drones.len().saturating_sub(1));
        self.routine = selected_routine(&self.show, self.drone);
        self.issues = self.routine.issues(&self.world, &Reach::default());
        self.revision += 1;
    }

    fn invalidate(&mut self, from: usize) {
        if from == usize::MAX {
            return;
        }
        self.dirty_from = Some(self.dirty_from.map_or(from, |d| d.min(from)));
    }

    /// What a show edit invalidates of the selected drone's plan.
    fn invalidate_for(&mut self, e: &ShowEdit) {
        match e {
            ShowEdit::Routine { drone, edit } if *drone == self.drone => self.invalidate(edit.first_affected()),
            ShowEdit::Routine { edit: crate::routine::Edit::Rename { .. }, .. } => {}
            e => match e.affected(&self.show) {
                Some(v) if !v.contains(&self.drone) => {}
                _ => self.invalidate(0),
            },
        }
    }

    /// Applies an edit of the selected drone's routine through the history (`merge`: the drag
    /// it belongs to). A copy has no routine of its own to edit: the message says so.
    pub fn edit(&mut self, edit: Edit, merge: Option<u64>) {
        let d = &self.show.drones[self.drone];
        if let Some(c) = &d.copy {
            self.message = Some(format!(
                "{:?} is a copy of {:?}: edit {:?}, or make {:?} a routine of its own",
                d.name, c.of, c.of, d.name
            ));
            return;
        }
        self.show_edit(ShowEdit::Routine { drone: self.drone, edit }, merge);
    }

    /// Applies an edit of the show through the history.
    pub fn show_edit(&mut self, edit: ShowEdit, merge: Option<u64>) {
        match self.history.apply(&mut self.show, edit.clone(), merge) {
            Ok(()) => {
                self.invalidate_for(&edit);
                self.refresh();
            }
            Err(e) => self.message = Some(e.to_string()),
        }
    }

    /// Selects drone `i` (its routine is planned live and plotted).
    pub fn select(&mut self, i: usize) {
        if i < self.show.drones.len() && i != self.drone {
            self.drone = i;
            self.invalidate(0);
            self.refresh();
        }
    }

    /// Drone `i`'s routine as the editor plans it (the selected drone's is [`Doc::routine`]).
    pub fn drone_routine(&self, i: usize) -> Routine {
        selected_routine(&self.show, i)
    }

    /// Undoes the last step.
    pub fn undo(&mut self) {
        if let Some(e) = self.history.undo(&mut self.show) {
            self.invalidate_for(&e);
            self.refresh();
        }
    }

    /// Redoes the last undone step.
    pub fn redo(&mut self) {
        if let Some(e) = self.history.redo(&mut self.show) {
            self.invalidate_for(&e);
            self.refresh();
        }
    }

    /// Plans the whole routine again (the planner's settings changed, not the routine).
    pub fn replan(&mut self) {
        self.invalidate(0);
        self.revision += 1;
    }

    /// Replaces the whole document (new / open) with a one-drone show of `routine`.
    pub fn replace(&mut self, routine: Routine, path: Option<PathBuf>, world: Arc<World>) {
        self.replace_show(Show::from_routine(routine), path, world);
    }

    /// Replaces the whole document (new / open).
    pub fn replace_show(&mut self, show: Show, path: Option<PathBuf>, world: Arc<World>) {
        self.show = show;
        self.drone = 0;
        self.path = path;
        self.world = world;
        self.history.clear();
        self.invalidate(0);
        self.refresh();
    }

    /// Remembers the last single-file export (with the show, so that it is saved).
    pub fn remember_export(&mut self, target: crate::routine::ExportTarget) {
        self.show.routine_export = Some(target.clone());
        self.routine.export = Some(target);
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

pub use crate::plan::live::{FLOWN_DT, FlownSample, Proposer, Stage, StepView, sample_flown};

/// What the background planner has made for the document.
#[derive(Resource, Default)]
pub struct Plans {
    /// Per primitive, its optimized flight (in order; shorter than the routine while planning).
    pub primitives: Vec<PrimitivePlan>,
    /// The post-processed routine, when planning has finished.
    pub post: Option<PostResult>,
    /// Whether it is the flight of the preview samples (the full-quality one is on its way).
    pub post_preview: bool,
    /// Its flown attitude, thrust and rates every [`FLOWN_DT`].
    pub flown: Vec<FlownSample>,
    /// The model's frames so far (world positions), per generated primitive.
    pub generated: Vec<Vec<nalgebra::Vector3<f64>>>,
    /// Per generated primitive, whether its frames are a preview (the full-quality ones follow).
    pub generated_preview: Vec<bool>,
    /// Per primitive of the routine, where planning is.
    pub stages: Vec<Stage>,
    /// Per primitive, its post-processed segment so far (positions, whether it passed its own
    /// check), until the whole flight is assembled.
    pub segments: Vec<(Vec<nalgebra::Vector3<f64>>, bool)>,
    /// The last denoising step streamed (every sample's current estimate), while sampling.
    pub step: Option<StepView>,
    /// The revision the plans belong to.
    pub revision: u64,
    /// Planning status for the status bar.
    pub status: PlanStatus,
}

impl Plans {
    /// The plans of a flight the show's planning made for this revision's routine: shown as it
    /// is, nothing planned (status done in 0 s, which the status bar tells as planned with the
    /// show).
    pub fn adopted(post: &PostResult, flown: &[FlownSample], primitives: usize, revision: u64) -> Plans {
        Plans {
            post: Some(post.clone()),
            flown: flown.to_vec(),
            stages: vec![Stage::Flyable; primitives],
            revision,
            status: PlanStatus::Done { seconds: 0.0 },
            ..Plans::default()
        }
    }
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
                planner.worker.cancel();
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

/// The background planner: the editor's handle on the long-lived planning worker
/// ([`crate::plan::live::Worker`]) and the settings jobs are made with.
#[derive(Resource)]
pub struct Planner {
    /// The worker (its thread starts with the first job).
    pub worker: Worker,
    started: Option<Instant>,
    /// Run planning on the calling thread (headless rendering: deterministic, no frame skew).
    pub blocking: bool,
    /// Preview settings.
    pub settings: PreviewSettings,
    /// What proposes the flights.
    pub proposer: Proposer,
    /// The model, if one loaded (else why not).
    pub model: Result<Arc<Model>, String>,
    /// How the model generates (full quality).
    pub generate: GenerateSettings,
    /// Samples per primitive of the fast preview drawn before the full-quality result (0: none).
    pub preview_batch: usize,
}

impl Default for Planner {
    fn default() -> Self {
        Planner {
            worker: Worker::default(),
            started: None,
            blocking: false,
            settings: PreviewSettings::default(),
            proposer: Proposer::Optimizer,
            model: Err("no model loaded".into()),
            generate: GenerateSettings::default(),
            preview_batch: PREVIEW_BATCH,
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

    /// The model, when it is what proposes the flights (else the layouts do).
    pub fn proposing_model(&self) -> Option<Arc<Model>> {
        match (self.proposer, &self.model) {
            (Proposer::Model, Ok(m)) => Some(m.clone()),
            _ => None,
        }
    }

    /// A job planning `routine` in the document's venue with this planner's settings.
    pub fn job(
        &self,
        revision: u64,
        routine: Routine,
        doc: &Doc,
        preview_batch: usize,
        keep: Vec<PrimitivePlan>,
    ) -> Job {
        Job {
            revision,
            routine,
            world: doc.world.clone(),
            library: doc.library.clone(),
            quad: doc.quad,
            preview: self.settings,
            generate: self.generate,
            model: self.proposing_model(),
            preview_batch,
            keep,
        }
    }

    /// Primitives the model has sampled at full quality since the planner was made (kept,
    /// resumed and served ones are not counted): what edits recomputed.
    pub fn sampled_primitives(&self) -> usize {
        self.worker.sampled.load(Ordering::Relaxed)
    }
}

/// Starts planning when the document changed: the worker gets a job for the new revision
/// (superseding the one under way); with the layouts, primitives before the first changed one
/// keep their plans.
pub fn request_plans(
    mut doc: ResMut<Doc>,
    mut plans: ResMut<Plans>,
    mut planner: ResMut<Planner>,
    time: Res<Time>,
    fleet: Option<Res<super::drones::Fleet>>,
) {
    let Some(from) = doc.dirty_from.take() else { return };
    // A flight the show's planning already made for this routine (another drone's turn, an
    // earlier selection, an undone edit): shown at once, nothing planned.
    let cached = fleet.and_then(|f| f.flight_for(&super::drones::key(&doc.routine, &planner)).cloned());
    if let Some(f) = cached {
        planner.worker.cancel();
        *plans = Plans::adopted(&f.post, &f.flown, doc.routine.primitives.len(), doc.revision);
        return;
    }
    let model = planner.proposing_model();
    // The model resumes from the worker's cached generations (frames, not per-primitive plans,
    // so none are kept here); the layouts keep the plans before the first change.
    let keep_n = if model.is_some() { 0 } else { from.min(doc.routine.primitives.len()) };
    let keep: Vec<PrimitivePlan> = plans.primitives.iter().take(keep_n).cloned().collect();
    plans.primitives.truncate(keep.len());
    plans.post = None;
    plans.post_preview = false;
    plans.flown.clear();
    plans.step = None;
    plans.segments.clear();
    plans.revision = doc.revision;
    plans.stages = vec![Stage::Waiting; doc.routine.primitives.len()];
    if model.is_some() {
        // Kept frames arrive with the job's first updates; until then the old ones stay drawn
        // only where they are still right.
        let n = from.min(plans.generated.len());
        plans.generated.truncate(n);
        plans.generated_preview.truncate(n);
    } else {
        plans.generated.clear();
        plans.generated_preview.clear();
    }
    if doc.routine.primitives.is_empty() {
        planner.worker.cancel();
        plans.status = PlanStatus::Idle;
        return;
    }
    plans.status = PlanStatus::Running { primitive: Some(keep.len()), since: time.elapsed_secs_f64(), step: None };
    planner.started = Some(Instant::now());
    let job = planner.job(doc.revision, doc.routine.clone(), &doc, planner.preview_batch, keep);
    planner.worker.blocking = planner.blocking;
    planner.worker.submit(job);
}

/// Applies one update of the worker to the plans (those of other revisions are dropped).
pub fn apply_update(plans: &mut Plans, update: Update, now: f64, started: Option<Instant>) {
    if update.revision != plans.revision {
        return;
    }
    let since = |p: &Plans| if let PlanStatus::Running { since, .. } = p.status { since } else { now };
    match update.news {
        News::Started { kept } => {
            plans.status = PlanStatus::Running { primitive: Some(kept), since: since(plans), step: None }
        }
        News::Kept(frames) => {
            plans.generated_preview = vec![false; frames.len()];
            plans.generated = frames;
        }
        News::Stage(i, stage) => {
            if let Some(s) = plans.stages.get_mut(i) {
                *s = stage;
            }
        }
        News::Step(view) => {
            plans.status =
                PlanStatus::Running { primitive: Some(view.primitive), since: since(plans), step: Some(view.k) };
            plans.step = Some(*view);
        }
        News::Frames { index, pos, preview } => {
            if index < plans.generated.len() {
                plans.generated[index] = pos;
                plans.generated_preview[index] = preview;
            } else if index == plans.generated.len() {
                plans.generated.push(pos);
                plans.generated_preview.push(preview);
            }
            plans.step = None;
            plans.status = PlanStatus::Running { primitive: Some(index + 1), since: since(plans), step: None };
        }
        News::Planned(i, p) => {
            plans.primitives.truncate(i);
            plans.primitives.push(*p);
            plans.status = PlanStatus::Running { primitive: Some(i + 1), since: since(plans), step: None };
        }
        News::Segment { index, pos, passed } => {
            plans.segments.truncate(index);
            plans.segments.push((pos, passed));
        }
        News::PostProcessing => {
            plans.step = None;
            plans.status = PlanStatus::Running { primitive: None, since: since(plans), step: None };
        }
        News::Flight(f) => {
            plans.post = Some(f.post.clone());
            plans.flown = f.flown.clone();
            plans.post_preview = f.preview;
            plans.step = None;
            plans.segments.clear();
            if !f.preview {
                plans.status = PlanStatus::Done { seconds: started.map_or(0.0, |s| s.elapsed().as_secs_f64()) };
            }
        }
        News::Failed { reason, .. } => {
            plans.step = None;
            plans.status = PlanStatus::Failed(reason);
        }
    }
}

/// Takes what the planner has sent (never blocks); drops results of superseded revisions.
pub fn receive_plans(mut plans: ResMut<Plans>, planner: Res<Planner>, time: Res<Time>) {
    let now = time.elapsed_secs_f64();
    for u in planner.worker.drain() {
        apply_update(&mut plans, u, now, planner.started);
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
        flown_at(&self.flown, t)
    }

    /// Duration (s) of the flight shown (post-processed, else the primitives planned so far).
    pub fn duration(&self) -> f64 {
        match &self.post {
            Some(p) => p.trajectory.duration(),
            // (`0.0 +`: an empty sum is −0.0, which would show as "-0.0 s")
            None => 0.0 + self.primitives.iter().map(|p| p.trajectory.duration()).sum::<f64>(),
        }
    }
}

/// The sample of `flown` (every [`FLOWN_DT`]) nearest to `t`; after the flight its last one.
pub fn flown_at(flown: &[FlownSample], t: f64) -> Option<&FlownSample> {
    let last = flown.len().checked_sub(1)?;
    flown.get(((t / FLOWN_DT).round().max(0.0) as usize).min(last))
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
        routine.primitives = targets.iter().map(|t| Primitive::new(*t, ANY)).collect();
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
        let sampled = app.world().resource::<Planner>().worker.sampled.clone();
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
        let revision = {
            let mut plans = app.world_mut().resource_mut::<Plans>();
            plans.status = PlanStatus::Running { primitive: Some(0), since: 0.0, step: Some(3) };
            plans.revision
        };
        app.world_mut().write_message(PlannerCommand::Cancel);
        app.update();
        assert!(!app.world().resource::<Planner>().worker.wanted(revision), "the worker is told to stop");
        assert_eq!(app.world().resource::<Plans>().status, PlanStatus::Cancelled);
        // A step the worker sent before it stopped changes nothing.
        let mut plans = Plans { revision: u64::MAX, status: PlanStatus::Cancelled, ..Plans::default() };
        let late = Update { revision, news: News::Started { kept: 0 } };
        apply_update(&mut plans, late, 0.0, None);
        assert_eq!(plans.status, PlanStatus::Cancelled);
        assert_eq!(app.world().resource::<Plans>().revision, u64::MAX, "the plans wait for no revision");
        // "Plan again" plans the routine anew.
        app.world_mut().write_message(PlannerCommand::Replan);
        app.update();
        assert!(matches!(app.world().resource::<Plans>().status, PlanStatus::Done { .. }));
        assert_eq!(app.world().resource::<Plans>().generated.len(), 1);
    }
}
