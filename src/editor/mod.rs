//! The desktop editor (Bevy + egui) and its headless twin, which renders the same app offscreen
//! into an image for `aerodm render` and the snapshot tests.
//!
//! One plugin per feature — [`CorePlugin`] (the shared state and the order of a frame),
//! [`ViewportPlugin`] (cameras), [`InputPlugin`] (mouse and keys), [`PanelsPlugin`] (egui),
//! [`PlanningPlugin`] (the background planner), [`FilesPlugin`] (open, save, autosave, title),
//! [`venue::VenuePlugin`] and [`routine_view::RoutineViewPlugin`] (drawing) and
//! `HeadlessCapturePlugin` (the offscreen screenshot) — whose systems run in the
//! [`EditorSet`]s, in that set order. The document is plain data ([`crate::routine`]); input and
//! panels turn into edits on it (and [`state::PlannerCommand`]s to the planner), and the scene
//! is drawn from it.

pub mod camera;
pub mod check;
pub mod convert;
pub mod drones;
pub mod export;
pub mod files;
pub mod input;
pub mod routine_view;
pub mod state;
pub mod ui;
pub mod venue;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use bevy::app::ScheduleRunnerPlugin;
use bevy::camera::{CameraOutputMode, RenderTarget, visibility::RenderLayers};
use bevy::image::Image;
use bevy::prelude::*;
use bevy::render::render_resource::{CachedPipelineState, PipelineCache, TextureFormat};
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use bevy::render::{Render, RenderApp};
use bevy::window::{ExitCondition, PresentMode};
use bevy_egui::{EguiGlobalSettings, EguiPlugin, EguiPrimaryContextPass, PrimaryEguiContext};

use self::camera::{Orbit, Preset, ViewRequest};
use self::state::{Doc, Planner, Plans, Playback, Selection, ViewOptions};
use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::routine::Routine;
use crate::world::World;

/// The order of the editor's work within a frame's `Update`: input becomes edits, files are
/// read and written, the camera takes a requested view (framing what the document holds at the
/// start of the frame) and follows the drone, the planner hears the panels and is asked for what
/// changed, and the scene is drawn from the result. The panels run in egui's pass after
/// `Update`; what they send is applied by the next frame's [`EditorSet::Plan`].
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EditorSet {
    /// Mouse, keys, playback.
    Input,
    /// File dialogs, autosave, the window title.
    Files,
    /// The viewport camera.
    Camera,
    /// Planner commands, plan requests and their results.
    Plan,
    /// The venue, the routine and the drone.
    Draw,
}

/// The state every feature shares (selection, playback, view options, plans) and the order of
/// the [`EditorSet`]s.
pub struct CorePlugin;

impl Plugin for CorePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<Plans>()
            .init_resource::<Selection>()
            .init_resource::<Playback>()
            .init_resource::<ViewOptions>()
            .init_resource::<ViewRequest>()
            .init_resource::<check::FlightCheck>()
            .init_resource::<drones::Fleet>()
            .configure_sets(
                Update,
                (EditorSet::Input, EditorSet::Files, EditorSet::Camera, EditorSet::Plan, EditorSet::Draw).chain(),
            );
    }
}

/// The 3-D camera (with the viewport the panels leave) and egui's camera over the whole target.
pub struct ViewportPlugin;

impl Plugin for ViewportPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(Startup, spawn_cameras).add_systems(Update, camera::update_camera.in_set(EditorSet::Camera));
    }
}

/// Mouse (pick, place, drag, orbit), keyboard shortcuts and playback; interactive only.
pub struct InputPlugin;

impl Plugin for InputPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<input::Drag>().add_systems(
            Update,
            (camera::orbit_input, input::mouse, input::shortcuts, input::advance_playback).in_set(EditorSet::Input),
        );
    }
}

/// The panels (menus, routine, properties, timeline, plots, status): they edit the document and
/// send [`state::PlannerCommand`]s.
pub struct PanelsPlugin;

impl Plugin for PanelsPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<ui::UiCapture>()
            .init_resource::<ui::FrameRate>()
            .add_message::<state::PlannerCommand>()
            .add_systems(Update, (ui::measure_fps, ui::log_frame, ui::capture_while_planning).in_set(EditorSet::Input))
            .add_systems(EguiPrimaryContextPass, ui::panels);
    }
}

/// The background planner: the panels' commands, then a request for what the edits made stale,
/// then whatever the workers have finished.
pub struct PlanningPlugin;

impl Plugin for PlanningPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(
            Update,
            (
                state::apply_planner_commands,
                state::request_plans,
                state::receive_plans,
                check::update_check,
                drones::update_fleet,
            )
                .chain()
                .in_set(EditorSet::Plan),
        );
    }
}

/// Open, save, recent files, autosave and recovery, the window title; interactive only (the
/// headless render reads no user files).
pub struct FilesPlugin;

impl Plugin for FilesPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(files::FileRequest::load())
            .add_systems(Update, (files::file_system, window_title).in_set(EditorSet::Files));
    }
}

/// Every plugin of the editor; with `interactive`, input and files too.
fn add_editor(app: &mut App, interactive: bool) {
    app.add_plugins((
        CorePlugin,
        ViewportPlugin,
        PanelsPlugin,
        PlanningPlugin,
        venue::VenuePlugin,
        routine_view::RoutineViewPlugin,
    ));
    if interactive {
        app.add_plugins((InputPlugin, FilesPlugin));
    } else {
        app.init_resource::<files::FileRequest>();
    }
}

fn spawn_cameras(
    mut commands: Commands,
    doc: Res<Doc>,
    plans: Res<Plans>,
    target: Option<Res<OffscreenTarget>>,
    mut egui: ResMut<EguiGlobalSettings>,
) {
    egui.auto_create_primary_context = false;
    let (lo, hi) = camera::routine_box(&doc, &plans);
    let orbit = Orbit::framing(lo, hi, Preset::Perspective);
    let mut cam3d = commands.spawn((
        Camera3d::default(),
        Camera { order: 0, ..default() },
        Msaa::Off,
        orbit,
        orbit.transform(),
        ui::ViewportCamera,
    ));
    if let Some(t) = &target {
        cam3d.insert(RenderTarget::Image(t.0.clone().into()));
    }
    // egui draws through its own camera over the whole target (the 3-D camera has a viewport).
    let mut cam_ui = commands.spawn((
        PrimaryEguiContext,
        Camera2d,
        RenderLayers::none(),
        Camera {
            order: 1,
            output_mode: CameraOutputMode::Write {
                blend_state: Some(bevy::render::render_resource::BlendState::ALPHA_BLENDING),
                clear_color: ClearColorConfig::None,
            },
            clear_color: ClearColorConfig::Custom(Color::NONE),
            ..default()
        },
    ));
    if let Some(t) = &target {
        cam_ui.insert(RenderTarget::Image(t.0.clone().into()));
    }
}

fn window_title(doc: Res<Doc>, mut windows: Query<&mut Window>) {
    let title = doc.title();
    for mut w in &mut windows {
        if w.title != title {
            w.title = title.clone();
        }
    }
}

/// What the editor opens.
pub struct Launch {
    /// A routine file to open (`None`: a new routine in `scene`).
    pub routine: Option<PathBuf>,
    /// The venue of a new routine (a name in `scenes/` or a path).
    pub scene: String,
    /// The model that proposes the flights (else the shipped one; the optimizer's layouts when
    /// neither loads).
    pub model: Option<PathBuf>,
}

/// Loads the document to start with.
fn initial_doc(routine: Option<&Path>, scene: &str, quad: Quadrotor) -> Result<Doc> {
    let library = Arc::new(Library::builtin()?);
    match routine {
        Some(p) => {
            let show = crate::show::Show::load(p, &library)?;
            let r = show.routine(0).with_context(|| format!("{}: no drone with a routine", p.display()))?;
            let (world, message) = files::load_venue(&r, p);
            if let Some(m) = &message {
                eprintln!("warning: {m}");
            }
            let mut doc = Doc::with_show(show, Some(p.to_path_buf()), world, library, quad);
            doc.message = message;
            Ok(doc)
        }
        None => {
            let path = crate::routine::resolve_scene(scene, Path::new("."));
            let world = World::load(&path)?;
            let r = Routine::new(scene, &world);
            Ok(Doc::new(r, None, Arc::new(world), library, quad))
        }
    }
}

/// Opens the editor window (blocks until it is closed).
pub fn run(launch: Launch) -> Result<()> {
    let mut doc = initial_doc(launch.routine.as_deref(), &launch.scene, Quadrotor::default())?;
    let planner = match &launch.model {
        Some(dir) => {
            let mut p = Planner::default();
            p.model = Ok(Arc::new(
                crate::diffusion::sampler::Model::load(dir)
                    .with_context(|| format!("{}: cannot load the model", dir.display()))?,
            ));
            p.proposer = state::Proposer::Model;
            p
        }
        None => Planner::with_shipped_model(),
    };
    if let Err(why) = &planner.model {
        // Said once where the user looks; the proposer menu keeps the reason on the disabled entry.
        doc.message
            .get_or_insert_with(|| format!("The model did not load, so the optimizer lays out the flights: {why}"));
    }
    let mut app = App::new();
    app.add_plugins(DefaultPlugins.set(WindowPlugin {
        primary_window: Some(Window {
            title: doc.title(),
            resolution: (1400, 900).into(),
            present_mode: PresentMode::AutoNoVsync,
            ..default()
        }),
        close_when_requested: false,
        ..default()
    }))
    .add_plugins(EguiPlugin::default())
    .insert_resource(doc)
    .insert_resource(planner);
    add_editor(&mut app, true);
    app.run();
    Ok(())
}

/// How to render a routine offscreen.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// The routine file.
    pub routine: PathBuf,
    /// Replace the routine's venue (name or path).
    pub scene: Option<String>,
    /// Image size (physical pixels).
    pub size: (u32, u32),
    /// Camera preset.
    pub camera: Preset,
    /// Playback time (s) the drone is shown at.
    pub time: f64,
    /// Which primitive is selected (highlighted, its properties shown).
    pub select: Option<usize>,
    /// Propose the flights with the model in this directory (else the optimizer's layouts).
    pub model: Option<PathBuf>,
}

#[derive(Resource)]
struct OffscreenTarget(Handle<Image>);

/// The offscreen screenshot: once planning is done and every render pipeline is compiled (the
/// render world reports it), a few frames later the target is captured and the app exits.
struct HeadlessCapturePlugin {
    ready: PipelinesReady,
    captured: Captured,
}

impl Plugin for HeadlessCapturePlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(self.ready.clone())
            .insert_resource(self.captured.clone())
            .add_systems(Update, capture_when_ready.after(EditorSet::Draw));
        app.sub_app_mut(RenderApp).insert_resource(self.ready.clone()).add_systems(Render, check_pipelines);
    }
}

/// Set by the render world when every pipeline is compiled.
#[derive(Resource, Clone, Default)]
struct PipelinesReady(Arc<AtomicBool>);

#[derive(Resource, Clone, Default)]
struct Captured(Arc<Mutex<Option<Image>>>);

fn check_pipelines(cache: Res<PipelineCache>, ready: Res<PipelinesReady>) {
    let ok = cache.waiting_pipelines().count() == 0
        && cache.pipelines().all(|p| matches!(p.state, CachedPipelineState::Ok(_)));
    ready.0.store(ok, Ordering::Relaxed);
}

/// Counts frames with every pipeline ready; takes the screenshot after a few, then exits.
fn capture_when_ready(
    mut commands: Commands,
    ready: Res<PipelinesReady>,
    plans: Res<Plans>,
    (doc, fleet): (Res<Doc>, Res<drones::Fleet>),
    target: Res<OffscreenTarget>,
    captured: Res<Captured>,
    mut frames: Local<u32>,
    mut asked: Local<bool>,
    mut exit: MessageWriter<AppExit>,
    mut total: Local<u32>,
) {
    *total += 1;
    if *total > 600 {
        // Never hang a test: give up after 600 frames.
        exit.write(AppExit::error());
        return;
    }
    if captured.0.lock().map(|c| c.is_some()).unwrap_or(false) {
        exit.write(AppExit::Success);
        return;
    }
    let planned = !matches!(plans.status, state::PlanStatus::Running { .. }) && !fleet.busy(doc.drone);
    if ready.0.load(Ordering::Relaxed) && planned {
        *frames += 1;
    } else {
        *frames = 0;
    }
    if *frames >= 4 && !*asked {
        *asked = true;
        let sink = captured.0.clone();
        commands.spawn(Screenshot::image(target.0.clone())).observe(move |shot: On<ScreenshotCaptured>| {
            if let Ok(mut s) = sink.lock() {
                *s = Some(shot.image.clone());
            }
        });
    }
}

/// Renders the editor (viewport and panels) for a routine offscreen, with no window and no
/// input, deterministically: planning runs to completion first, and the capture waits until
/// every render pipeline is compiled.
pub fn render(opts: &RenderOptions) -> Result<image::RgbaImage> {
    let library = Library::builtin()?;
    let mut show = crate::show::Show::load(&opts.routine, &library)?;
    if let Some(s) = &opts.scene {
        show.scene = s.clone();
    }
    let dir = opts.routine.parent().unwrap_or(Path::new(".")).to_path_buf();
    let world = World::load(&show.scene_path(&dir)).with_context(|| format!("{}: `scene`", opts.routine.display()))?;
    let doc =
        Doc::with_show(show, Some(opts.routine.clone()), Arc::new(world), Arc::new(library), Quadrotor::default());
    let (w, h) = opts.size;
    if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
        bail!("--size: expected WxH between 16 and 8192 pixels, got {w}x{h}");
    }
    let ready = PipelinesReady::default();
    let captured = Captured::default();
    let mut app = App::new();
    app.add_plugins(
        DefaultPlugins
            .set(WindowPlugin {
                primary_window: None,
                exit_condition: ExitCondition::DontExit,
                close_when_requested: false,
                ..default()
            })
            .disable::<bevy::winit::WinitPlugin>()
            .disable::<bevy::log::LogPlugin>(),
    )
    .add_plugins(ScheduleRunnerPlugin::run_loop(Duration::ZERO))
    .add_plugins(EguiPlugin::default());
    let image = Image::new_target_texture(w, h, TextureFormat::Rgba8UnormSrgb, None);
    let handle = app.world_mut().resource_mut::<Assets<Image>>().add(image);
    // Blocking and without the preview pass: one deterministic full-quality result per render.
    let mut planner = Planner::default();
    planner.blocking = true;
    planner.preview_batch = 0;
    if let Some(dir) = &opts.model {
        planner.model = Ok(Arc::new(
            crate::diffusion::sampler::Model::load(dir)
                .with_context(|| format!("{}: cannot load the model", dir.display()))?,
        ));
        planner.proposer = state::Proposer::Model;
    }
    app.insert_resource(OffscreenTarget(handle))
        .insert_resource(doc)
        .insert_resource(planner)
        .insert_resource(Selection { primitive: opts.select })
        .insert_resource(Playback { t: opts.time, playing: false, speed: 1.0 })
        .insert_resource(ViewRequest(Some(opts.camera)))
        .add_plugins(HeadlessCapturePlugin { ready, captured: captured.clone() });
    add_editor(&mut app, false);
    let exit = app.run();
    if exit.is_error() {
        bail!("the offscreen render did not finish (pipelines never ready or the capture failed)");
    }
    let img = captured.0.lock().ok().and_then(|mut c| c.take()).context("no image was captured")?;
    let dynamic = img.try_into_dynamic().map_err(|e| anyhow::anyhow!("captured image: {e}"))?;
    Ok(dynamic.to_rgba8())
}
