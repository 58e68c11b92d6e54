//! Mouse and keyboard in the viewport: click the venue (or the working plane) to add a target,
//! drag a target to move it (horizontally; with Shift in height) as one undo step, shortcuts,
//! and playback advancing with time.

use bevy::prelude::*;
use bevy::window::{PrimaryWindow, WindowCloseRequested};
use nalgebra::Vector3;

use super::camera::{Preset, ViewRequest};
use super::convert::{from_bevy, to_bevy};
use super::files::{FileAction, FileRequest};
use super::state::{Doc, Plans, Playback, Selection, ViewOptions};
use super::ui::{UiCapture, ViewportCamera, delete_selected};
use crate::routine::{ANY, Edit, Primitive};

/// A target being dragged.
#[derive(Resource, Default)]
pub struct Drag {
    /// Which primitive, and the merge key of its edits.
    active: Option<(usize, u64)>,
    /// Where the press happened (a press that moves less than a few pixels is a click).
    press: Option<Vec2>,
    next_key: u64,
}

/// The cursor's ray in world coordinates (origin, direction).
fn cursor_ray(camera: &Camera, gt: &GlobalTransform, window: &Window) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let cursor = window.cursor_position()?;
    let ray = camera.viewport_to_world(gt, cursor).ok()?;
    Some((from_bevy(ray.origin), from_bevy(*ray.direction)))
}

/// Where a ray meets the horizontal plane `z = h` (in front of the camera).
fn hit_plane_z(o: &Vector3<f64>, d: &Vector3<f64>, h: f64) -> Option<Vector3<f64>> {
    if d.z.abs() < 1e-9 {
        return None;
    }
    let t = (h - o.z) / d.z;
    (t > 0.0).then(|| o + d * t)
}

/// Mouse in the viewport: add, select and drag targets.
#[allow(clippy::too_many_arguments)]
pub fn mouse(
    mut doc: ResMut<Doc>,
    mut sel: ResMut<Selection>,
    mut drag: ResMut<Drag>,
    view: Res<ViewOptions>,
    ui: Res<UiCapture>,
    buttons: Res<ButtonInput<MouseButton>>,
    keys: Res<ButtonInput<KeyCode>>,
    windows: Query<&Window, With<PrimaryWindow>>,
    cams: Query<(&Camera, &GlobalTransform), With<ViewportCamera>>,
) {
    let (Ok(window), Ok((camera, gt))) = (windows.single(), cams.single()) else { return };
    let Some(cursor) = window.cursor_position() else { return };
    let shift = keys.pressed(KeyCode::ShiftLeft) || keys.pressed(KeyCode::ShiftRight);
    if buttons.just_pressed(MouseButton::Left) && ui.over_view(cursor) {
        drag.press = Some(cursor);
        // Grab the nearest target marker within 14 px.
        let nearest = doc
            .routine
            .primitives
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                camera.world_to_viewport(gt, to_bevy(&Vector3::from(p.target))).ok().map(|s| (i, s.distance(cursor)))
            })
            .filter(|(_, d)| *d < 14.0)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = nearest {
            drag.next_key += 1;
            drag.active = Some((i, drag.next_key));
            sel.primitive = Some(i);
        }
    }
    if buttons.pressed(MouseButton::Left)
        && let Some((i, key)) = drag.active
        && drag.press.is_some_and(|p| p.distance(cursor) > 3.0)
        && let Some((o, d)) = cursor_ray(camera, gt, window)
        && let Some(p) = doc.routine.primitives.get(i)
    {
        let old = Vector3::from(p.target);
        let new = if shift {
            // In height: the vertical plane through the target facing the camera.
            let n = Vector3::new(d.x, d.y, 0.0).try_normalize(1e-9).unwrap_or_else(Vector3::x);
            let t = (old - o).dot(&n) / d.dot(&n);
            (t > 0.0).then(|| Vector3::new(old.x, old.y, (o + d * t).z))
        } else {
            hit_plane_z(&o, &d, old.z)
        };
        if let Some(new) = new
            && (new - old).norm() > 1e-4
        {
            let key = key + (1 << 40);
            doc.edit(Edit::SetTarget { index: i, from: old.into(), to: new.into() }, Some(key));
        }
    }
    if buttons.just_released(MouseButton::Left) {
        let was_click = drag.press.is_some_and(|p| p.distance(cursor) <= 3.0);
        if drag.active.take().is_some() {
            doc.history.seal();
        } else if was_click && ui.over_view(cursor) {
            add_at_cursor(&mut doc, &mut sel, &view, camera, gt, window);
        }
        drag.press = None;
    }
}

fn add_at_cursor(
    doc: &mut Doc,
    sel: &mut Selection,
    view: &ViewOptions,
    camera: &Camera,
    gt: &GlobalTransform,
    window: &Window,
) {
    let Some((o, d)) = cursor_ray(camera, gt, window) else { return };
    let d = d.normalize();
    let clearance = doc.world.scene.drone_radius + doc.world.scene.safety_margin + 0.2;
    let plane = if view.plane_height > 0.0 { view.plane_height } else { doc.routine.start.pos[2] };
    let on_plane = hit_plane_z(&o, &d, plane);
    let on_surface = doc.world.ray_cast(&o, &d, 500.0).map(|(t, _)| o + d * (t - clearance).max(0.0));
    // The nearer of the working plane and the surface hit (a click on a wall stops at the wall).
    let target = match (on_plane, on_surface) {
        (Some(p), Some(s)) => {
            if (p - o).norm() < (s - o).norm() {
                p
            } else {
                s
            }
        }
        (p, s) => match p.or(s) {
            Some(x) => x,
            None => return,
        },
    };
    // A click past the venue's edge lands on its flyable box, not outside it.
    let b = crate::plan::preview::flyable_bounds(&doc.world);
    let target = Vector3::new(
        target.x.clamp(b.min[0], b.max[0]),
        target.y.clamp(b.min[1], b.max[1]),
        target.z.clamp(b.min[2], b.max[2]),
    );
    let index = sel.primitive.map_or(doc.routine.primitives.len(), |i| i + 1).min(doc.routine.primitives.len());
    doc.edit(Edit::Insert { index, primitive: Primitive::new(target.into(), ANY) }, None);
    sel.primitive = Some(index);
}

/// Keyboard shortcuts (ignored while a text field has focus).
#[allow(clippy::too_many_arguments)]
pub fn shortcuts(
    keys: Res<ButtonInput<KeyCode>>,
    ui: Res<UiCapture>,
    mut doc: ResMut<Doc>,
    mut sel: ResMut<Selection>,
    mut playback: ResMut<Playback>,
    mut view: ResMut<ViewOptions>,
    mut view_req: ResMut<ViewRequest>,
    mut files: ResMut<FileRequest>,
    mut check: ResMut<super::check::FlightCheck>,
    mut close: MessageReader<WindowCloseRequested>,
) {
    if close.read().count() > 0 {
        files.request(FileAction::Quit);
    }
    if ui.keyboard {
        return;
    }
    // A modifier released within the same frame as the key still counts (at a few frames per
    // second a quick Ctrl+Z is pressed and released between two frames).
    let held =
        |a: KeyCode, b: KeyCode| keys.pressed(a) || keys.pressed(b) || keys.just_released(a) || keys.just_released(b);
    let ctrl = held(KeyCode::ControlLeft, KeyCode::ControlRight);
    let shift = held(KeyCode::ShiftLeft, KeyCode::ShiftRight);
    if ctrl && keys.just_pressed(KeyCode::KeyZ) {
        if shift { doc.redo() } else { doc.undo() }
    } else if ctrl && keys.just_pressed(KeyCode::KeyY) {
        doc.redo();
    } else if ctrl && keys.just_pressed(KeyCode::KeyS) {
        files.request(if shift { FileAction::SaveAs } else { FileAction::Save });
    } else if ctrl && keys.just_pressed(KeyCode::KeyE) {
        files.request(FileAction::Export);
    } else if ctrl && keys.just_pressed(KeyCode::KeyO) {
        files.request(FileAction::Open);
    } else if ctrl && keys.just_pressed(KeyCode::KeyN) {
        files.request(FileAction::New);
    } else if ctrl && keys.just_pressed(KeyCode::KeyQ) {
        files.request(FileAction::Quit);
    }
    if ctrl {
        return;
    }
    if keys.just_pressed(KeyCode::KeyC) {
        check.open = !check.open;
    }
    if keys.just_pressed(KeyCode::Delete) || keys.just_pressed(KeyCode::Backspace) {
        delete_selected(&mut doc, &mut sel);
    }
    if keys.just_pressed(KeyCode::KeyR)
        && let Some(i) = sel.primitive
    {
        super::ui::reroll(&mut doc, i);
    }
    if keys.just_pressed(KeyCode::KeyM)
        && let Some(i) = sel.primitive
        && let Some(p) = doc.routine.primitives.get(i)
    {
        // Cycle the selected primitive's maneuver (Shift: backwards) through the library and "any".
        let mut names = doc.library.names();
        names.push(ANY.into());
        let k = names.iter().position(|n| *n == p.maneuver).unwrap_or(names.len() - 1);
        let next = if shift { (k + names.len() - 1) % names.len() } else { (k + 1) % names.len() };
        let from = p.maneuver.clone();
        doc.edit(Edit::SetManeuver { index: i, from, to: names[next].clone() }, None);
    }
    // `]` / `[` select the next / previous primitive (Tab belongs to egui's focus).
    let step = if keys.just_pressed(KeyCode::BracketRight) {
        Some(1)
    } else if keys.just_pressed(KeyCode::BracketLeft) {
        Some(-1)
    } else {
        None
    };
    if let Some(s) = step
        && !doc.routine.primitives.is_empty()
    {
        let n = doc.routine.primitives.len() as i64;
        sel.primitive = Some(sel.primitive.map_or(0, |i| (i as i64 + s).rem_euclid(n) as usize));
    }
    if keys.just_pressed(KeyCode::Space) {
        playback.playing = !playback.playing;
    }
    if keys.just_pressed(KeyCode::Home) {
        playback.t = 0.0;
    }
    if keys.just_pressed(KeyCode::F1) {
        view.help = !view.help;
    }
    for (k, p) in [
        (KeyCode::Digit1, Preset::Top),
        (KeyCode::Digit2, Preset::Side),
        (KeyCode::Digit3, Preset::Perspective),
        (KeyCode::Digit4, Preset::Follow),
        (KeyCode::KeyF, Preset::Perspective),
    ] {
        if keys.just_pressed(k) {
            view_req.0 = Some(p);
        }
    }
}

/// Advances playback with real time.
pub fn advance_playback(
    time: Res<Time>,
    plans: Res<Plans>,
    fleet: Res<super::drones::Fleet>,
    mut playback: ResMut<Playback>,
) {
    let total = plans.duration().max(fleet.duration());
    if playback.playing {
        playback.t += time.delta_secs_f64() * playback.speed;
        if playback.t >= total {
            playback.t = total;
            playback.playing = false;
        }
    }
    playback.t = playback.t.clamp(0.0, total.max(0.0));
}
