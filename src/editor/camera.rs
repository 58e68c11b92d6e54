//! The viewport camera: orbit (right drag), pan (middle drag or shift + right drag), zoom
//! (wheel), presets (top, side, perspective, follow the drone) and frame-the-routine. Its state
//! is in world coordinates (z up); the transform is derived from it every frame.

use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll};
use bevy::prelude::*;
use nalgebra::Vector3;

use super::convert::to_bevy;
use super::state::{Doc, Plans, Playback};

/// Camera presets (also `aerodm render --camera`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// Looking down.
    Top,
    /// From the side (−y), level.
    Side,
    /// Three-quarter view.
    #[value(alias = "persp")]
    Perspective,
    /// Behind and above the drone, following it.
    Follow,
}

/// The orbit camera's state (world coordinates).
#[derive(Component, Debug, Clone, Copy)]
pub struct Orbit {
    /// The point looked at.
    pub focus: Vector3<f64>,
    /// Heading of the view direction (rad, from +x).
    pub yaw: f64,
    /// Elevation of the camera above the focus (rad).
    pub pitch: f64,
    /// Distance to the focus (m).
    pub distance: f64,
    /// Following the drone.
    pub follow: bool,
}

impl Orbit {
    /// Where the camera is (world).
    pub fn eye(&self) -> Vector3<f64> {
        let (cp, sp) = (self.pitch.cos(), self.pitch.sin());
        self.focus - Vector3::new(self.yaw.cos() * cp, self.yaw.sin() * cp, -sp) * self.distance
    }

    /// The Bevy transform.
    pub fn transform(&self) -> Transform {
        // Straight down would make "up" degenerate; a top view keeps +y up on screen.
        let up = if self.pitch > 1.5 { to_bevy(&Vector3::new(self.yaw.cos(), self.yaw.sin(), 0.0)) } else { Vec3::Y };
        Transform::from_translation(to_bevy(&self.eye())).looking_at(to_bevy(&self.focus), up)
    }

    /// The view of a box (its centre, and a distance that shows it whole at a 45° lens).
    pub fn framing(lo: Vector3<f64>, hi: Vector3<f64>, preset: Preset) -> Orbit {
        let focus = (lo + hi) * 0.5;
        let size = (hi - lo).norm().max(4.0);
        let (yaw, pitch) = match preset {
            Preset::Top => (std::f64::consts::FRAC_PI_2, 1.55),
            Preset::Side => (std::f64::consts::FRAC_PI_2, 0.05),
            Preset::Perspective | Preset::Follow => (0.9, 0.55),
        };
        Orbit { focus, yaw, pitch, distance: size * 1.05, follow: preset == Preset::Follow }
    }
}

/// The box the routine occupies (start, targets, and the planned flight) with every other
/// drone's start and targets, or the venue's.
pub fn routine_box(doc: &Doc, plans: &Plans) -> (Vector3<f64>, Vector3<f64>) {
    let others = if doc.show.drones.len() > 1 { doc.show.routines() } else { Vec::new() };
    let mut pts: Vec<Vector3<f64>> = std::iter::once(&doc.routine)
        .chain(&others)
        .flat_map(|r| {
            std::iter::once(Vector3::from(r.start.pos)).chain(r.primitives.iter().map(|p| Vector3::from(p.target)))
        })
        .collect();
    for p in &plans.primitives {
        pts.extend(p.trajectory.sample(0.25).iter().map(|s| s.pos));
    }
    if pts.len() < 2 {
        let b = &doc.world.scene.bounds;
        return (Vector3::from(b.min), Vector3::from(b.max));
    }
    let lo = pts.iter().fold(Vector3::repeat(f64::INFINITY), |a, p| a.inf(p));
    let hi = pts.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, p| a.sup(p));
    (lo, hi)
}

/// A request to change the view (from the menu, keys or the command line).
#[derive(Resource, Default)]
pub struct ViewRequest(pub Option<Preset>);

/// Mouse and wheel input over the viewport.
pub fn orbit_input(
    mut cams: Query<&mut Orbit>,
    buttons: Res<ButtonInput<MouseButton>>,
    keys: Res<ButtonInput<KeyCode>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    ui: Res<super::ui::UiCapture>,
    windows: Query<&Window, With<bevy::window::PrimaryWindow>>,
    mut grabbed: Local<bool>,
) {
    // A drag or a scroll acts on the view when it starts over it (then it may leave it).
    let over = windows.single().ok().and_then(|w| w.cursor_position()).is_some_and(|c| ui.over_view(c));
    let any = buttons.pressed(MouseButton::Middle) || buttons.pressed(MouseButton::Right);
    if buttons.just_pressed(MouseButton::Middle) || buttons.just_pressed(MouseButton::Right) {
        *grabbed = over;
    } else if !any {
        *grabbed = false;
    }
    if !(over || *grabbed) {
        return;
    }
    let Ok(mut o) = cams.single_mut() else { return };
    let d = motion.delta;
    let shift = keys.pressed(KeyCode::ShiftLeft) || keys.pressed(KeyCode::ShiftRight);
    if *grabbed && (buttons.pressed(MouseButton::Middle) || (buttons.pressed(MouseButton::Right) && shift)) {
        let right = Vector3::new(o.yaw.sin(), -o.yaw.cos(), 0.0);
        let up = Vector3::z();
        let k = o.distance * 0.0015;
        let f = o.focus - right * (d.x as f64 * k) + up * (d.y as f64 * k);
        o.focus = f;
        o.follow = false;
    } else if *grabbed && buttons.pressed(MouseButton::Right) {
        o.yaw -= d.x as f64 * 0.005;
        o.pitch = (o.pitch + d.y as f64 * 0.005).clamp(-1.4, 1.55);
    }
    if over && scroll.delta.y != 0.0 {
        o.distance = (o.distance * (1.0 - 0.1 * scroll.delta.y as f64).clamp(0.5, 1.5)).clamp(1.0, 400.0);
    }
}

/// Applies view requests, follows the drone, and writes the transform.
pub fn update_camera(
    mut cams: Query<(&mut Orbit, &mut Transform)>,
    mut req: ResMut<ViewRequest>,
    doc: Res<Doc>,
    plans: Res<Plans>,
    playback: Res<Playback>,
    mut check: ResMut<super::check::FlightCheck>,
) {
    let Ok((mut o, mut tf)) = cams.single_mut() else { return };
    if let Some(p) = req.0.take() {
        let (lo, hi) = routine_box(&doc, &plans);
        *o = Orbit::framing(lo, hi, p);
    }
    // A violation clicked in the flight check: look at it from close by.
    if let Some(f) = check.focus.take() {
        o.focus = f;
        o.follow = false;
        o.distance = o.distance.min(8.0);
    }
    if o.follow
        && let Some(post) = &plans.post
    {
        let t = playback.t.clamp(0.0, post.trajectory.duration());
        let p = post.trajectory.eval(t, 0);
        let v = post.trajectory.eval(t, 1);
        o.focus = p;
        if v.xy().norm() > 0.5 {
            let target_yaw = v.y.atan2(v.x);
            o.yaw += crate::flight::rotation::wrap_angle(target_yaw - o.yaw) * 0.05;
        }
        o.distance = o.distance.min(12.0);
    }
    *tf = o.transform();
}
