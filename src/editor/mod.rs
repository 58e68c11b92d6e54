//! The desktop editor (Bevy + egui) and its headless twin, which renders the same app offscreen
//! into an image for `aerodm render` and the snapshot tests.
//!
//! One plugin per feature: [`venue::VenuePlugin`] (meshes, grid), [`routine_view::RoutineViewPlugin`]
//! (targets, path, drone), and [`EditorPlugin`] (document, planning, panels, camera, input,
//! files). The document is plain data ([`crate::routine`]); systems turn input into edits on it
//! and draw from it.

pub mod camera;
pub mod convert;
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

/// Everything but the venue and routine drawing: the document, planning, panels, camera,
/// input and files.
pub struct EditorPlugin {
    /// Interactive (input, files, autosave) or headless (drawing only).
    pub interactive: bool,
}

impl Plugin for EditorPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<Plans>()
            .init_resource::<Selection>()
            .init_resource::<Playback>()
            .init_resource::<ViewOptions>()
            .init_resource::<ViewRequest>()
            .init_resource::<ui::UiCapture>()
            .init_resource::<ui::FrameRate>()
            .init_resource::<input::Drag>()
            .add_systems(Startup, spawn_cameras)
            .add_systems(
                Update,
                ((state::request_plans, state::receive_plans).chain(), camera::update_camera, ui::measure_fps),
            )
            .add_systems(EguiPrimaryContextPass, ui::panels);
        if self.interactive {
            app.insert_resource(files::FileRequest::load()).add_systems(
                Update,
                (
                    camera::orbit_input,
                    input::mouse,
                    input::shortcuts,
                    input::advance_playback,
                    files::file_system,
                    window_title,
                ),
            );
        } else {
            app.init_resource::<files::FileRequest>();
        }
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
    /// Start with the flights proposed by the model in this directory (else the optimizer,
    /// with the shipped model one click away).
    pub model: Option<PathBuf>,
}

/// Loads the document to start with.
fn initial_doc(routine: Option<&Path>, scene: &str, quad: Quadrotor) -> Result<Doc> {
    let library = Arc::new(Library::builtin()?);
    match routine {
        Some(p) => {
            let r = Routine::load(p, &library)?;
            let (world, message) = files::load_venue(&r, p);
            if let Some(m) = &message {
                eprintln!("warning: {m}");
            }
            let mut doc = Doc::new(r, Some(p.to_path_buf()), world, library, quad);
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
    let doc = initial_doc(launch.routine.as_deref(), &launch.scene, Quadrotor::default())?;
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
    App::new()
        .add_plugins(DefaultPlugins.set(WindowPlugin {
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
        .insert_resource(planner)
        .add_plugins((venue::VenuePlugin, routine_view::RoutineViewPlugin, EditorPlugin { interactive: true }))
        .run();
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
    let planned = !matches!(plans.status, state::PlanStatus::Running { .. });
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
    let mut routine = Routine::load(&opts.routine, &library)?;
    if let Some(s) = &opts.scene {
        routine.scene = s.clone();
    }
    let dir = opts.routine.parent().unwrap_or(Path::new(".")).to_path_buf();
    let world =
        World::load(&routine.scene_path(&dir)).with_context(|| format!("{}: `scene`", opts.routine.display()))?;
    let doc = Doc::new(routine, Some(opts.routine.clone()), Arc::new(world), Arc::new(library), Quadrotor::default());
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
    let mut planner = Planner::default();
    planner.blocking = true;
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
        .insert_resource(ready.clone())
        .insert_resource(captured.clone())
        .add_plugins((venue::VenuePlugin, routine_view::RoutineViewPlugin, EditorPlugin { interactive: false }))
        .add_systems(Update, capture_when_ready);
    app.sub_app_mut(RenderApp).insert_resource(ready).add_systems(Render, check_pipelines);
    let exit = app.run();
    if exit.is_error() {
        bail!("the offscreen render did not finish (pipelines never ready or the capture failed)");
    }
    let img = captured.0.lock().ok().and_then(|mut c| c.take()).context("no image was captured")?;
    let dynamic = img.try_into_dynamic().map_err(|e| anyhow::anyhow!("captured image: {e}"))?;
    Ok(dynamic.to_rgba8())
}
