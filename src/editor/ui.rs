//! The panels, drawn with egui each frame from the resources: a menu bar, the routine list and
//! the selected primitive's properties (left), the timeline, playback controls and plots of
//! speed, thrust and body rates with their limit bands and one shared time cursor (bottom), a
//! status bar, and the keyboard help. Every change to the routine goes through [`Doc::edit`].
//! The 3-D viewport is what the panels leave free.

use bevy::camera::Viewport;
use bevy::prelude::*;
use bevy::window::PrimaryWindow;
use bevy_egui::{EguiContexts, egui};
use egui_plot::{HLine, Line, Plot, PlotPoints, VLine};
use nalgebra::Vector3;

use super::camera::{Preset, ViewRequest};
use super::files::FileRequest;
use super::routine_view::maneuver_color;
use super::state::{ColorBy, Doc, PlanStatus, Plans, Playback, Selection, Stage, ViewOptions};
use crate::routine::{ANY, Edit, End, MAX_HOLD, Primitive, Routine};

/// Whether egui wants the pointer / keyboard this frame (the viewport ignores them then).
#[derive(Resource, Default)]
pub struct UiCapture {
    /// Pointer over a panel or dragging a widget.
    pub pointer: bool,
    /// A text field has focus.
    pub keyboard: bool,
    /// The 3-D view's rect in logical window pixels (what the panels leave).
    pub view: Option<egui::Rect>,
}

impl UiCapture {
    /// Whether a pointer at `cursor` (logical window pixels) acts on the 3-D view: inside the
    /// view's rect and not on a panel or window. The rect matters on its own: egui's own
    /// answer is last frame's, and at a few frames per second a click can land on a panel
    /// before egui has seen the pointer there.
    pub fn over_view(&self, cursor: Vec2) -> bool {
        !self.pointer && self.view.is_some_and(|r| r.contains(egui::pos2(cursor.x, cursor.y)))
    }
}

/// Marks the 3-D camera (its viewport is set to the free rect).
#[derive(Component)]
pub struct ViewportCamera;

/// Frame-rate estimate for the status bar (smoothed).
#[derive(Resource, Default)]
pub struct FrameRate(pub f64);

fn to_egui(c: Color) -> egui::Color32 {
    let s = c.to_srgba();
    egui::Color32::from_rgba_unmultiplied(
        (s.red * 255.0) as u8,
        (s.green * 255.0) as u8,
        (s.blue * 255.0) as u8,
        (s.alpha * 255.0) as u8,
    )
}

fn title(doc: &Doc, name: &str) -> String {
    if name == ANY {
        "Any (model's choice)".into()
    } else {
        doc.library.get(name).map_or(name.to_string(), |m| m.title.clone())
    }
}

/// Draws every panel and sets the viewport.
#[allow(clippy::too_many_arguments)]
pub fn panels(
    mut contexts: EguiContexts,
    mut doc: ResMut<Doc>,
    plans: Res<Plans>,
    mut sel: ResMut<Selection>,
    mut playback: ResMut<Playback>,
    mut view: ResMut<ViewOptions>,
    mut view_req: ResMut<ViewRequest>,
    mut files: ResMut<FileRequest>,
    mut capture: ResMut<UiCapture>,
    fps: Res<FrameRate>,
    planner: Res<super::state::Planner>,
    mut to_planner: MessageWriter<super::state::PlannerCommand>,
    mut cams: Query<&mut Camera, With<ViewportCamera>>,
    windows: Query<&Window, With<PrimaryWindow>>,
    mut drag_id: Local<u64>,
    (mut check, mut fleet): (ResMut<super::check::FlightCheck>, ResMut<super::drones::Fleet>),
) -> Result {
    let ctx = contexts.ctx_mut()?.clone();
    let mut root = egui::Ui::new(
        ctx.clone(),
        "root".into(),
        egui::UiBuilder::new().layer_id(egui::LayerId::background()).max_rect(ctx.viewport_rect()),
    );
    // Everything outside last frame's 3-D view is panel: fill it first, so no pixel the
    // panels leave unpainted shows a stale frame.
    let full = ctx.viewport_rect();
    let fill = root.visuals().panel_fill;
    let v = capture.view.unwrap_or(egui::Rect::NOTHING);
    if v.is_positive() {
        for r in [
            egui::Rect::from_min_max(full.min, egui::pos2(full.max.x, v.min.y)),
            egui::Rect::from_min_max(egui::pos2(full.min.x, v.max.y), full.max),
            egui::Rect::from_min_max(egui::pos2(full.min.x, v.min.y), egui::pos2(v.min.x, v.max.y)),
            egui::Rect::from_min_max(egui::pos2(v.max.x, v.min.y), egui::pos2(full.max.x, v.max.y)),
        ] {
            root.painter().rect_filled(r, 0.0, fill);
        }
    } else {
        root.painter().rect_filled(full, 0.0, fill);
    }
    egui::Panel::top("menu").show(&mut root, |ui| {
        menu_bar(ui, &mut doc, &mut sel, (&mut view, &mut view_req), &mut files, (&mut check, &mut fleet))
    });
    if let Some(msg) = doc.message.clone() {
        let mut dismiss = false;
        super::files::banner(&mut root, "Problem", |ui| {
            ui.colored_label(egui::Color32::from_rgb(255, 150, 120), &msg);
            dismiss = ui.button("Dismiss").clicked();
        });
        if dismiss {
            doc.message = None;
        }
    }
    files.show_dialogs(&mut root, &mut doc, &plans, &fleet);
    egui::Panel::bottom("status").exact_size(22.0).show(&mut root, |ui| {
        let mut asks = Vec::new();
        status_bar(ui, (&doc, &fleet), &plans, if planner.blocking { None } else { Some(fps.0) }, &mut asks);
        to_planner.write_batch(asks);
    });
    egui::Panel::bottom("timeline").exact_size(240.0).show(&mut root, |ui| {
        // The tracking plot while the flight check (or its ghost) is on.
        let sim = if check.open || check.ghost { check.current(&plans) } else { None };
        bottom_panel(ui, &doc, &plans, &fleet, &mut sel, &mut playback, sim)
    });
    if check.open {
        egui::Panel::right("flight check").resizable(true).default_size(380.0).show(&mut root, |ui| {
            // The content takes the panel's whole width: a narrower one would leave a strip
            // the panel fills over the 3-D view while the view stops at the panel's edge.
            ui.set_min_width(ui.available_width());
            super::check::panel(ui, &mut check, &plans, &mut playback)
        });
    }
    egui::Panel::left("routine").resizable(true).default_size(300.0).show(&mut root, |ui| {
        let mut asks = Vec::new();
        if doc.show.drones.len() > 1 || fleet.show_panel {
            super::drones::panel(ui, (&mut doc, &planner), &mut fleet, &mut sel, &mut playback, &mut drag_id);
            ui.separator();
        }
        side_panel(ui, &mut doc, &plans, (&planner, &mut asks), &mut sel, &mut drag_id);
        to_planner.write_batch(asks);
    });
    if view.help {
        egui::Window::new("Keyboard and mouse")
            .collapsible(false)
            .resizable(false)
            .anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO)
            .show(&ctx, |ui| help(ui, &mut view.help));
    }
    capture.pointer = ctx.egui_wants_pointer_input() || ctx.is_pointer_over_egui();
    capture.keyboard = ctx.egui_wants_keyboard_input();
    // The 3-D view gets exactly what the panels leave.
    let free = root.available_rect_before_wrap();
    capture.view = Some(free);
    let scale = windows.single().map_or(ctx.pixels_per_point(), |w| w.scale_factor());
    if let Ok(mut cam) = cams.single_mut() {
        let target = cam.physical_target_size().unwrap_or(UVec2::new(
            (ctx.viewport_rect().width() * scale) as u32,
            (ctx.viewport_rect().height() * scale) as u32,
        ));
        let pos = UVec2::new((free.left() * scale).round() as u32, (free.top() * scale).round() as u32);
        let size = UVec2::new((free.width() * scale).round() as u32, (free.height() * scale).round() as u32);
        if size.x >= 8 && size.y >= 8 && pos.x + size.x <= target.x && pos.y + size.y <= target.y {
            cam.viewport = Some(Viewport { physical_position: pos, physical_size: size, ..default() });
        }
    }
    Ok(())
}

fn menu_bar(
    ui: &mut egui::Ui,
    doc: &mut Doc,
    sel: &mut Selection,
    (view, view_req): (&mut ViewOptions, &mut ViewRequest),
    files: &mut FileRequest,
    (check, fleet): (&mut super::check::FlightCheck, &mut super::drones::Fleet),
) {
    egui::MenuBar::new().ui(ui, |ui| {
        ui.menu_button("File", |ui| {
            if ui.button("New").clicked() {
                files.request(super::files::FileAction::New);
            }
            if ui.button("Open…  (Ctrl+O)").clicked() {
                files.request(super::files::FileAction::Open);
            }
            if ui.button("Save  (Ctrl+S)").clicked() {
                files.request(super::files::FileAction::Save);
            }
            if ui.button("Save as…  (Ctrl+Shift+S)").clicked() {
                files.request(super::files::FileAction::SaveAs);
            }
            if ui.button("Export…  (Ctrl+E)").clicked() {
                files.request(super::files::FileAction::Export);
            }
            ui.menu_button("Open recent", |ui| {
                let recent = files.recent.clone();
                if recent.is_empty() {
                    ui.label("(none)");
                }
                for p in recent {
                    if ui.button(p.display().to_string()).clicked() {
                        files.request(super::files::FileAction::OpenPath(p));
                    }
                }
            });
            ui.separator();
            if ui.button("Quit  (Ctrl+Q)").clicked() {
                files.request(super::files::FileAction::Quit);
            }
        });
        ui.menu_button("Edit", |ui| {
            if ui.add_enabled(doc.history.can_undo(), egui::Button::new("Undo  (Ctrl+Z)")).clicked() {
                doc.undo();
            }
            if ui.add_enabled(doc.history.can_redo(), egui::Button::new("Redo  (Ctrl+Shift+Z)")).clicked() {
                doc.redo();
            }
            ui.separator();
            if ui.button("Add primitive at the end").clicked() {
                add_primitive(doc, sel, None);
            }
            if ui.add_enabled(sel.primitive.is_some(), egui::Button::new("Delete selected  (Del)")).clicked() {
                delete_selected(doc, sel);
            }
        });
        ui.menu_button("View", |ui| {
            for (name, p) in [
                ("Top  (1)", Preset::Top),
                ("Side  (2)", Preset::Side),
                ("Perspective  (3)", Preset::Perspective),
                ("Follow the drone  (4)", Preset::Follow),
            ] {
                if ui.button(name).clicked() {
                    view_req.0 = Some(p);
                }
            }
            if ui.button("Frame the routine  (F)").clicked() {
                view_req.0 = Some(Preset::Perspective);
            }
            ui.checkbox(&mut check.open, "Flight check  (C)");
            ui.checkbox(&mut check.ghost, "Simulated ghost");
            let several = doc.show.drones.len() > 1;
            let mut drones = fleet.show_panel || several;
            if ui
                .add_enabled(!several, egui::Checkbox::new(&mut drones, "Drones (formation copies)"))
                .on_hover_text("The drones panel: add offset, mirrored or delayed copies of this drone")
                .changed()
            {
                fleet.show_panel = drones;
            }
            ui.separator();
            ui.radio_value(&mut view.color_by, ColorBy::Speed, "Colour path by speed");
            ui.radio_value(&mut view.color_by, ColorBy::Clearance, "Colour path by clearance");
        });
        ui.menu_button("Help", |ui| {
            if ui.button("Keyboard and mouse  (F1)").clicked() {
                view.help = true;
            }
        });
        ui.separator();
        ui.label(egui::RichText::new(doc.title()).strong());
        ui.label(format!("— {}", doc.world.scene.name));
        if let Some(done) = &files.export.done {
            ui.separator();
            ui.colored_label(egui::Color32::from_rgb(120, 220, 120), done);
        }
        // The flight check's switch at the right end.
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            ui.toggle_value(&mut check.open, "Flight check  (C)");
        });
    });
}

/// Adds a primitive after `after` (or at the end): its target 4 m on from the last one.
pub fn add_primitive(doc: &mut Doc, sel: &mut Selection, after: Option<usize>) {
    let index = after.map_or(doc.routine.primitives.len(), |i| i + 1);
    let from = doc.routine.start_of(index);
    let target = from + Vector3::new(4.0, 0.0, 0.0);
    doc.edit(Edit::Insert { index, primitive: Primitive::new(target.into(), ANY) }, None);
    sel.primitive = Some(index);
}

/// Rerolls primitive `i`: a new seed of its own, so the model samples it (and, their histories
/// changing, those after it) anew; the primitives before it stay as they are. One undo step.
pub fn reroll(doc: &mut Doc, i: usize) {
    if let Some(p) = doc.routine.primitives.get(i) {
        let from = p.seed;
        doc.edit(Edit::SetSeed { index: i, from, to: from.wrapping_add(1) }, None);
    }
}

/// Deletes the selected primitive.
pub fn delete_selected(doc: &mut Doc, sel: &mut Selection) {
    let Some(i) = sel.primitive else { return };
    let Some(p) = doc.routine.primitives.get(i).cloned() else { return };
    doc.edit(Edit::Remove { index: i, primitive: p }, None);
    sel.primitive =
        if doc.routine.primitives.is_empty() { None } else { Some(i.min(doc.routine.primitives.len() - 1)) };
}

fn side_panel(
    ui: &mut egui::Ui,
    doc: &mut Doc,
    plans: &Plans,
    (planner, asks): (&super::state::Planner, &mut Vec<super::state::PlannerCommand>),
    sel: &mut Selection,
    drag_id: &mut u64,
) {
    ui.heading("Routine");
    proposer(ui, planner, asks);
    let mut name = doc.routine.name.clone();
    ui.horizontal(|ui| {
        ui.label("Name");
        if ui.text_edit_singleline(&mut name).lost_focus() && name != doc.routine.name {
            let from = doc.routine.name.clone();
            doc.edit(Edit::Rename { from, to: name.clone() }, None);
        }
    });
    ui.separator();
    ui.label(egui::RichText::new("Start").strong());
    let mut start = doc.routine.start;
    if xyz(ui, "start", &mut start.pos, drag_id) {
        let from = doc.routine.start;
        doc.edit(Edit::SetStart { from, to: start }, Some(*drag_id));
    }
    let from = doc.routine.start.delay;
    let hint = "Hover at the start this long before the first primitive (part of the flight in every export)";
    if let Some(to) = seconds(ui, "Delay", from, hint, drag_id) {
        doc.edit(Edit::SetDelay { from, to }, Some(*drag_id));
    }
    let mut hover = doc.routine.end == End::Hover;
    if ui
        .checkbox(&mut hover, "End in a hover")
        .on_hover_text(
            "Brake to a hover after the last target (planned and checked like the rest); off: the flight ends \
             moving, as the last primitive leaves it, and a drone flying the files must be stopped by other means",
        )
        .changed()
    {
        let from = doc.routine.end;
        doc.edit(Edit::SetEnd { from, to: if hover { End::Hover } else { End::Moving } }, None);
    }
    ui.separator();
    ui.horizontal(|ui| {
        ui.label(egui::RichText::new(format!("Primitives ({})", doc.routine.primitives.len())).strong());
        if ui.small_button("+ add").on_hover_text("Add a primitive at the end (or click the venue)").clicked() {
            add_primitive(doc, sel, None);
        }
    });
    // Each primitive's own flight time, as the timeline has it (flown, optimized or sampled).
    let durations: Vec<Option<f64>> =
        primitive_spans(plans, &doc.routine).iter().map(|&(t0, t1, known)| known.then_some(t1 - t0)).collect();
    egui::ScrollArea::vertical().max_height(ui.available_height() * 0.5).id_salt("list").show(ui, |ui| {
        for i in 0..doc.routine.primitives.len() {
            let p = doc.routine.primitives[i].clone();
            let flagged = doc.issues.iter().any(|x| x.primitive == Some(i));
            ui.horizontal(|ui| {
                let (rect, _) = ui.allocate_exact_size(egui::vec2(10.0, 10.0), egui::Sense::hover());
                ui.painter().rect_filled(rect, 2.0, to_egui(maneuver_color(&p.maneuver)));
                let dur = durations[i].map_or("…".into(), |d| format!("{d:.1} s"));
                let hold = if p.rests() { format!(" + hold {:.1} s", p.hold) } else { String::new() };
                let text = format!(
                    "{}. {}  ({:.1}, {:.1}, {:.1})  {dur}{hold}{}",
                    i + 1,
                    title(doc, &p.maneuver),
                    p.target[0],
                    p.target[1],
                    p.target[2],
                    if flagged { "  (!)" } else { "" }
                );
                let text = if flagged {
                    egui::RichText::new(text).color(egui::Color32::from_rgb(255, 110, 100))
                } else {
                    egui::RichText::new(text)
                };
                if ui.selectable_label(sel.primitive == Some(i), text).clicked() {
                    sel.primitive = Some(i);
                }
            });
        }
    });
    ui.separator();
    let Some(i) = sel.primitive.filter(|&i| i < doc.routine.primitives.len()) else {
        ui.label("Click the venue to add a target; select a primitive to edit it.");
        return;
    };
    ui.label(egui::RichText::new(format!("Primitive {}", i + 1)).strong());
    let p = doc.routine.primitives[i].clone();
    let mut maneuver = p.maneuver.clone();
    egui::ComboBox::from_label("Maneuver").selected_text(title(doc, &maneuver)).show_ui(ui, |ui| {
        let mut names = doc.library.names();
        names.push(ANY.into());
        for n in names {
            let t = title(doc, &n);
            ui.selectable_value(&mut maneuver, n, t);
        }
    });
    if maneuver != p.maneuver {
        doc.edit(Edit::SetManeuver { index: i, from: p.maneuver.clone(), to: maneuver }, None);
    }
    // The side of a maneuver with a mirror image (the wall on the right or the left, the roll
    // one way or the other).
    if doc.library.get(&p.maneuver).is_ok_and(|m| m.mirror) {
        let side_text = |m: Option<bool>| match m {
            None => "either (layouts: as designed)",
            Some(false) => "as designed",
            Some(true) => "mirrored",
        };
        let mut mirrored = p.mirrored;
        egui::ComboBox::from_label("Side")
            .selected_text(side_text(mirrored))
            .show_ui(ui, |ui| {
                for m in [None, Some(false), Some(true)] {
                    ui.selectable_value(&mut mirrored, m, side_text(m));
                }
            })
            .response
            .on_hover_text("Mirrored: the maneuver's mirror image (the wall ride's wall on the left, the rolls the other way). Either: the model flies whichever side its sample takes.");
        if mirrored != p.mirrored {
            doc.edit(Edit::SetMirrored { index: i, from: p.mirrored, to: mirrored }, None);
        }
    }
    let mut target = p.target;
    if xyz(ui, "target", &mut target, drag_id) {
        doc.edit(Edit::SetTarget { index: i, from: p.target, to: target }, Some(*drag_id));
    }
    let hint = "Hover this long after the target before the next primitive: the drone comes to rest (the layouts \
                at the target, the model's flight braking straight on), holds still, and goes on from rest. Part \
                of the flight in every export.";
    if let Some(to) = seconds(ui, "Hold after", p.hold, hint, drag_id) {
        doc.edit(Edit::SetHold { index: i, from: p.hold, to }, Some(*drag_id));
    }
    ui.horizontal(|ui| {
        ui.label(format!("seed {}", p.seed));
        if ui
            .button("Reroll")
            .on_hover_text("R: sample this primitive again with a new seed (the ones before it stay; those after it follow from it)")
            .clicked()
        {
            reroll(doc, i);
        }
        if let Some(stage) = plans.stages.get(i) {
            ui.label(stage_text(*stage));
        }
    });
    if plans.stages.get(i) == Some(&Stage::Failed)
        && let PlanStatus::Failed(why) = &plans.status
    {
        ui.colored_label(egui::Color32::from_rgb(255, 110, 100), format!("! {why}"));
    }
    ui.horizontal(|ui| {
        if ui.button("Insert after").clicked() {
            add_primitive(doc, sel, Some(i));
        }
        if ui.add_enabled(i > 0, egui::Button::new("Up")).on_hover_text("Move earlier").clicked() {
            doc.edit(Edit::Move { from: i, to: i - 1 }, None);
            sel.primitive = Some(i - 1);
        }
        if ui
            .add_enabled(i + 1 < doc.routine.primitives.len(), egui::Button::new("Down"))
            .on_hover_text("Move later")
            .clicked()
        {
            doc.edit(Edit::Move { from: i, to: i + 1 }, None);
            sel.primitive = Some(i + 1);
        }
        if ui.button("Delete").clicked() {
            delete_selected(doc, sel);
        }
    });
    for issue in doc.issues.iter().filter(|x| x.primitive == Some(i)) {
        ui.colored_label(egui::Color32::from_rgb(255, 110, 100), format!("! {issue}"));
    }
    if let Some(plan) = plans.primitives.get(i) {
        let r = &plan.report;
        ui.label(format!(
            "optimized: {:.2} s, max speed {:.1} m/s, thrust {:.1}–{:.1} m/s², |ω_xy| ≤ {:.1} rad/s",
            plan.trajectory.duration(),
            r.max_speed,
            r.thrust_min,
            r.thrust_max,
            r.max_omega_xy
        ));
        if !r.passed {
            for v in &r.violations {
                ui.colored_label(
                    egui::Color32::from_rgb(255, 170, 80),
                    format!("{}: {:.2} beyond {:.2} at {:.2} s", v.constraint, v.value, v.limit, v.t),
                );
            }
        }
    }
}

/// x/y/z drag values; returns whether one changed. A drag of one widget is one merge key.
/// Which proposer makes the flights: the optimizer's layouts or the model (disabled with the
/// reason when no model loaded). Changing it re-plans the whole routine.
fn proposer(ui: &mut egui::Ui, planner: &super::state::Planner, asks: &mut Vec<super::state::PlannerCommand>) {
    use super::state::{PlannerCommand, Proposer};
    let name = |p: Proposer| match p {
        Proposer::Optimizer => "optimizer (layouts)",
        Proposer::Model => "AeroDM model",
    };
    let mut chosen = planner.proposer;
    ui.horizontal(|ui| {
        ui.label("Flights from");
        egui::ComboBox::from_id_salt("proposer").selected_text(name(chosen)).show_ui(ui, |ui| {
            ui.selectable_value(&mut chosen, Proposer::Optimizer, name(Proposer::Optimizer));
            match &planner.model {
                Ok(_) => {
                    ui.selectable_value(&mut chosen, Proposer::Model, name(Proposer::Model));
                }
                Err(e) => {
                    ui.add_enabled(false, egui::Button::new(name(Proposer::Model)))
                        .on_disabled_hover_text(format!("no model: {e}"));
                }
            }
        });
    });
    if chosen != planner.proposer {
        asks.push(PlannerCommand::Proposer(chosen));
    }
    if planner.proposer == Proposer::Model {
        ui.horizontal(|ui| {
            ui.label("Samples per primitive");
            let mut b = planner.generate.batch;
            if ui.add(egui::DragValue::new(&mut b).range(1..=1000)).changed() && b != planner.generate.batch {
                asks.push(PlannerCommand::Batch(b));
            }
        });
    }
}

/// A time in seconds (a hold, the start's delay: 0 to [`MAX_HOLD`]) as a labelled drag value;
/// the new value when it changed. A drag of it is one merge key.
pub(crate) fn seconds(ui: &mut egui::Ui, label: &str, value: f64, hint: &str, drag_id: &mut u64) -> Option<f64> {
    let mut v = value;
    let r = ui
        .horizontal(|ui| {
            ui.label(label);
            ui.add(egui::DragValue::new(&mut v).speed(0.05).fixed_decimals(2).suffix(" s").range(0.0..=MAX_HOLD))
                .on_hover_text(hint)
        })
        .inner;
    if r.drag_started() || r.gained_focus() {
        *drag_id += 1;
    }
    (r.changed() && v != value && v.is_finite()).then_some(v)
}

pub(crate) fn xyz(ui: &mut egui::Ui, id: &str, v: &mut [f64; 3], drag_id: &mut u64) -> bool {
    let mut changed = false;
    ui.horizontal(|ui| {
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            ui.label(*axis);
            let r = ui
                .add(egui::DragValue::new(&mut v[k]).speed(0.05).fixed_decimals(2).suffix(" m").range(-500.0..=500.0))
                .on_hover_text(format!("{id} {axis} (m)"));
            if r.drag_started() || r.gained_focus() {
                *drag_id += 1;
            }
            changed |= r.changed();
        }
    });
    changed
}

fn bottom_panel(
    ui: &mut egui::Ui,
    doc: &Doc,
    plans: &Plans,
    fleet: &super::drones::Fleet,
    sel: &mut Selection,
    playback: &mut Playback,
    sim: Option<&crate::sim::SimResult>,
) {
    // The whole show's length: the other drones' flights may be longer.
    let total = plans.duration().max(fleet.duration());
    // Playback controls.
    ui.horizontal(|ui| {
        if ui.button(if playback.playing { "Pause" } else { "Play" }).clicked() {
            playback.playing = !playback.playing;
            if playback.t >= total {
                playback.t = 0.0;
            }
        }
        if ui.button("|<").on_hover_text("To the start (Home)").clicked() {
            playback.t = 0.0;
        }
        ui.add(egui::Slider::new(&mut playback.t, 0.0..=total.max(0.01)).text("s").fixed_decimals(2));
        ui.label(format!("total {total:.1} s"))
            .on_hover_text("The whole flight: the start's delay, every primitive, its hold, and the final braking");
        egui::ComboBox::from_id_salt("speed").selected_text(format!("×{}", playback.speed)).width(60.0).show_ui(
            ui,
            |ui| {
                for s in [0.25, 0.5, 1.0, 2.0] {
                    ui.selectable_value(&mut playback.speed, s, format!("×{s}"));
                }
            },
        );
    });
    // Timeline: one box per primitive, coloured by maneuver, width by duration (as flown once
    // post-processed, else as planned or sampled so far; primitives still to come get a
    // nominal width), labelled with where its planning is.
    let (rect, resp) = ui.allocate_exact_size(egui::vec2(ui.available_width(), 26.0), egui::Sense::click_and_drag());
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 3.0, egui::Color32::from_gray(35));
    let spans = primitive_spans(plans, &doc.routine);
    let holds_end = spans.last().map_or(0.0, |s| s.1 + doc.routine.primitives.last().map_or(0.0, |p| p.hold));
    let span = holds_end.max(total).max(1e-6);
    let x_of = |t: f64| rect.left() + (t / span) as f32 * rect.width();
    // The hovers: the start's delay and each hold, grey, between the primitives' boxes.
    let mut hovers: Vec<(f64, f64, String)> = Vec::new();
    if let Some(first) = spans.first().filter(|s| s.0 > 1e-9) {
        hovers.push((0.0, first.0, format!("delay {:.1} s", doc.routine.start.delay)));
    }
    for (i, p) in doc.routine.primitives.iter().enumerate().filter(|(_, p)| p.rests()) {
        if let Some(s) = spans.get(i) {
            let next = spans.get(i + 1).map_or(s.1 + p.hold, |n| n.0);
            hovers.push((s.1, next, format!("hold {:.1} s", p.hold)));
        }
    }
    for (t0, t1, text) in &hovers {
        let r = egui::Rect::from_min_max(
            egui::pos2(x_of(*t0), rect.top() + 6.0),
            egui::pos2(x_of(*t1) - 1.0, rect.bottom() - 6.0),
        );
        painter.rect_filled(r, 2.0, egui::Color32::from_gray(95));
        painter.text(
            r.left_center() + egui::vec2(3.0, 0.0),
            egui::Align2::LEFT_CENTER,
            text,
            egui::FontId::proportional(10.0),
            egui::Color32::from_gray(225),
        );
    }
    for (i, &(t0, t1, known)) in spans.iter().enumerate() {
        let name = doc.routine.primitives.get(i).map_or(ANY, |p| p.maneuver.as_str());
        let r = egui::Rect::from_min_max(
            egui::pos2(x_of(t0), rect.top() + 2.0),
            egui::pos2(x_of(t1) - 1.0, rect.bottom() - 2.0),
        );
        let stage = plans.stages.get(i).copied();
        let mut c = match stage {
            Some(Stage::Failed) => egui::Color32::from_rgb(200, 60, 50),
            _ if !known => egui::Color32::from_gray(70),
            _ => to_egui(maneuver_color(name)),
        };
        if sel.primitive != Some(i) {
            c = c.gamma_multiply(0.7);
        }
        painter.rect_filled(r, 2.0, c);
        // Its start time (and length), or where its planning is.
        let label = match stage {
            Some(st) if st != Stage::Flyable => format!("{} {}", i + 1, stage_text(st)),
            _ => format!("{} @ {:.1} s  ({:.1} s)", i + 1, t0, t1 - t0),
        };
        painter.text(
            r.left_center() + egui::vec2(4.0, 0.0),
            egui::Align2::LEFT_CENTER,
            label,
            egui::FontId::proportional(11.0),
            if known { egui::Color32::BLACK } else { egui::Color32::from_gray(200) },
        );
    }
    // Where two drones come too close: red bars over the timeline.
    if let Some(sep) = &fleet.separation {
        for v in &sep.violations {
            let r = egui::Rect::from_min_max(
                egui::pos2(x_of(v.from), rect.top()),
                egui::pos2(x_of(v.to).max(x_of(v.from) + 3.0), rect.top() + 5.0),
            );
            painter.rect_filled(r, 1.0, egui::Color32::from_rgb(255, 40, 40));
        }
    }
    if let Some(pos) = resp.interact_pointer_pos() {
        let t = ((pos.x - rect.left()) / rect.width()) as f64 * span;
        playback.t = t.clamp(0.0, total);
        if resp.clicked() {
            sel.primitive = spans.iter().rposition(|s| s.0 <= t);
        }
    }
    let cursor = x_of(playback.t);
    painter.line_segment(
        [egui::pos2(cursor, rect.top()), egui::pos2(cursor, rect.bottom())],
        egui::Stroke::new(2.0, egui::Color32::WHITE),
    );
    // Plots.
    if plans.flown.is_empty() {
        ui.label(match &plans.status {
            PlanStatus::Running { .. } => "planning…",
            PlanStatus::Failed(_) => "no flight: planning failed (see the status bar)",
            PlanStatus::Cancelled => "no flight: planning was cancelled (see the status bar)",
            _ => "add targets to plan a flight",
        });
        return;
    }
    let q = &doc.quad;
    let ts: Vec<f64> = plans.flown.iter().map(|s| s.t).collect();
    let series = |f: &dyn Fn(&super::state::FlownSample) -> f64| -> PlotPoints<'static> {
        ts.iter().zip(&plans.flown).map(|(t, s)| [*t, f(s)]).collect::<Vec<_>>().into()
    };
    let band = egui::Color32::from_rgba_unmultiplied(255, 90, 80, 150);
    let h = (ui.available_height() - 8.0).max(60.0);
    let separation = fleet.separation.as_ref().filter(|_| doc.show.drones.len() > 1);
    let n_plots = 3.0 + f32::from(sim.is_some()) + f32::from(separation.is_some());
    let w = (ui.available_width() / n_plots - 8.0).max(100.0);
    let mut set_t: Option<f64> = None;
    ui.horizontal(|ui| {
        let plot = |id: &str, label: &str| {
            Plot::new(id.to_string())
                .height(h)
                .width(w)
                .link_cursor("time", [true, false])
                .allow_zoom(false)
                .allow_drag(false)
                .allow_scroll(false)
                .y_axis_label(label.to_string())
                .x_axis_label("t (s)")
        };
        let r = plot("speed", "speed (m/s)").include_y(0.0).include_y(q.v_max * 1.1).show(ui, |p| {
            p.line(Line::new("speed", series(&|s| s.speed)).color(egui::Color32::from_rgb(120, 200, 255)));
            p.hline(HLine::new("", q.v_max).color(band));
            p.vline(VLine::new("", playback.t).color(egui::Color32::WHITE));
            p.pointer_coordinate()
        });
        if r.response.clicked() || r.response.dragged() {
            set_t = r.inner.map(|c| c.x);
        }
        let r = plot("thrust", "thrust (m/s²)").include_y(0.0).include_y(q.thrust_max * 1.1).show(ui, |p| {
            p.line(Line::new("thrust", series(&|s| s.thrust)).color(egui::Color32::from_rgb(255, 200, 90)));
            p.hline(HLine::new("", q.thrust_max).color(band));
            p.hline(HLine::new("", q.thrust_min).color(band));
            p.vline(VLine::new("", playback.t).color(egui::Color32::WHITE));
            p.pointer_coordinate()
        });
        if r.response.clicked() || r.response.dragged() {
            set_t = r.inner.map(|c| c.x);
        }
        let r = plot("rates", "body rates (rad/s)")
            .include_y(-q.omega_xy_max * 1.1)
            .include_y(q.omega_xy_max * 1.1)
            .legend(egui_plot::Legend::default().position(egui_plot::Corner::LeftTop))
            .show(ui, |p| {
                p.line(Line::new("ω_x", series(&|s| s.omega.x)).color(egui::Color32::from_rgb(240, 90, 90)));
                p.line(Line::new("ω_y", series(&|s| s.omega.y)).color(egui::Color32::from_rgb(110, 220, 110)));
                p.line(Line::new("ω_z", series(&|s| s.omega.z)).color(egui::Color32::from_rgb(110, 150, 255)));
                p.hline(HLine::new("", q.omega_xy_max).color(band));
                p.hline(HLine::new("", -q.omega_xy_max).color(band));
                p.hline(HLine::new("", q.omega_z_max).color(egui::Color32::from_rgba_unmultiplied(120, 150, 255, 120)));
                p.hline(
                    HLine::new("", -q.omega_z_max).color(egui::Color32::from_rgba_unmultiplied(120, 150, 255, 120)),
                );
                p.vline(VLine::new("", playback.t).color(egui::Color32::WHITE));
                p.pointer_coordinate()
            });
        if r.response.clicked() || r.response.dragged() {
            set_t = r.inner.map(|c| c.x);
        }
        // The simulated flight's tracking error against the export gate's limits.
        if let Some(sim) = sim {
            use crate::export::gate::{TRACK_ATTITUDE_DEG, TRACK_POSITION_M};
            let pts = |f: &dyn Fn(&crate::sim::SimSample) -> f64| -> PlotPoints<'static> {
                // Every step is recorded; a point every 10 ms draws it.
                sim.samples.iter().step_by(20).map(|s| [s.t, f(s)]).collect::<Vec<_>>().into()
            };
            let r = plot("tracking", "tracking error (° / cm)")
                .include_y(0.0)
                .include_y(TRACK_ATTITUDE_DEG * 1.1)
                .legend(egui_plot::Legend::default().position(egui_plot::Corner::LeftTop))
                .show(ui, |p| {
                    p.line(
                        Line::new("attitude (°)", pts(&|s| s.att_error_deg))
                            .color(egui::Color32::from_rgb(255, 140, 240)),
                    );
                    p.line(
                        Line::new("position (cm)", pts(&|s| s.pos_error * 100.0))
                            .color(egui::Color32::from_rgb(140, 240, 200)),
                    );
                    p.hline(HLine::new("", TRACK_ATTITUDE_DEG).color(band));
                    p.hline(HLine::new("", TRACK_POSITION_M * 100.0).color(band));
                    p.vline(VLine::new("", playback.t).color(egui::Color32::WHITE));
                    p.pointer_coordinate()
                });
            if r.response.clicked() || r.response.dragged() {
                set_t = r.inner.map(|c| c.x);
            }
        }
        // The show's closest pair of drones over time against the separation limit.
        if let Some(sep) = separation {
            let pts: PlotPoints<'static> = sep
                .closest_over_time
                .chunks(5)
                .enumerate()
                .map(|(k, d)| [(5 * k) as f64 * sep.dt, f64::from(d.iter().copied().fold(f32::INFINITY, f32::min))])
                .collect::<Vec<_>>()
                .into();
            let r = plot("separation", "closest pair (m)").include_y(0.0).include_y(sep.limit * 2.0).show(ui, |p| {
                p.line(Line::new("closest pair", pts).color(egui::Color32::from_rgb(230, 230, 120)));
                p.hline(HLine::new("", sep.limit).color(band));
                p.vline(VLine::new("", playback.t).color(egui::Color32::WHITE));
                p.pointer_coordinate()
            });
            if r.response.clicked() || r.response.dragged() {
                set_t = r.inner.map(|c| c.x);
            }
        }
    });
    if let Some(t) = set_t {
        playback.t = t.clamp(0.0, total);
    }
}

/// Each primitive's time span on the timeline `(start, end, known)`, its own flight only: the
/// start's delay before the first and each primitive's hold after it are the gaps between them
/// (and after the last, up to the end). As flown once post-processed (the report's
/// per-primitive times, which count a primitive's hold, and the first's the delay), else as
/// optimized (layouts) or sampled (the model's frames, 0.1 s apart) so far, with the holds
/// added; primitives not planned yet follow with a nominal 2 s (`known` false).
pub fn primitive_spans(plans: &Plans, routine: &Routine) -> Vec<(f64, f64, bool)> {
    let n = routine.primitives.len();
    let hold = |i: usize| routine.primitives.get(i).filter(|p| p.rests()).map_or(0.0, |p| p.hold);
    let mut spans: Vec<(f64, f64, bool)> = Vec::with_capacity(n);
    if let Some(post) = &plans.post {
        let mut by: Vec<Option<[f64; 2]>> = vec![None; n];
        for s in &post.report.primitives {
            if let Some(p) = s.primitive.map(|p| p as usize).filter(|p| *p < n) {
                by[p] = Some(s.t);
            }
        }
        if by.iter().all(Option::is_some) {
            // Each primitive from where the one before it (and its hold) ends, so the boxes and
            // the holds tile the flight.
            let mut t = 0.0;
            for (i, b) in by.iter().flatten().enumerate() {
                let end = if i + 1 == n { post.trajectory.duration() } else { b[1] };
                let start = if i == 0 { t + routine.start.delay } else { t };
                let own_end = (end - hold(i)).max(start);
                spans.push((start, own_end, true));
                t = end.max(own_end);
            }
            return spans;
        }
    }
    let mut t = routine.start.delay;
    let durations: Vec<f64> = if plans.primitives.is_empty() {
        plans.generated.iter().map(|g| g.len().saturating_sub(1) as f64 * crate::base::DT).collect()
    } else {
        plans.primitives.iter().map(|p| p.trajectory.duration()).collect()
    };
    for i in 0..n {
        let (d, known) = durations.get(i).map_or((2.0, false), |d| (*d, true));
        spans.push((t, t + d, known));
        t += d + hold(i);
    }
    spans
}

/// A primitive's stage, as the timeline and the panel say it.
fn stage_text(s: Stage) -> &'static str {
    match s {
        Stage::Waiting => "waiting",
        Stage::Previewing => "previewing…",
        Stage::Previewed => "preview",
        Stage::Sampling => "sampling…",
        Stage::Sampled => "sampled",
        Stage::Flyable => "flyable",
        Stage::Failed => "failed",
    }
}

/// How far the job under way is (0–1): primitives done, the one denoising by its step, and
/// post-processing as one more primitive's worth.
fn progress(plans: &Plans) -> f32 {
    let n = plans.stages.len().max(1) as f32 + 1.0;
    let done = plans.stages.iter().filter(|s| matches!(s, Stage::Sampled | Stage::Flyable)).count() as f32;
    let step = plans.step.as_ref().filter(|v| !v.preview).map_or(0.0, |v| 1.0 - v.k as f32 / v.steps.max(1) as f32);
    ((done + step) / n).clamp(0.0, 1.0)
}

/// `fps`: `None` in headless renders, which show nothing that depends on the clock.
fn status_bar(
    ui: &mut egui::Ui,
    (doc, fleet): (&Doc, &super::drones::Fleet),
    plans: &Plans,
    fps: Option<f64>,
    asks: &mut Vec<super::state::PlannerCommand>,
) {
    use super::state::PlannerCommand;
    let cancel = |ui: &mut egui::Ui, asks: &mut Vec<PlannerCommand>| {
        if ui.small_button("Cancel").on_hover_text("Stop planning; the next edit plans again").clicked() {
            asks.push(PlannerCommand::Cancel);
        }
    };
    ui.horizontal(|ui| {
        let n = doc.issues.len();
        if n == 0 {
            ui.colored_label(egui::Color32::from_rgb(120, 220, 120), "targets valid");
        } else {
            ui.colored_label(
                egui::Color32::from_rgb(255, 110, 100),
                format!("{n} issue{}: {}", if n == 1 { "" } else { "s" }, doc.issues[0]),
            )
            .on_hover_text(doc.issues.iter().map(|i| i.to_string()).collect::<Vec<_>>().join("\n"));
        }
        ui.separator();
        // The other drones' planning, in a show of several.
        let n = fleet.drones.len();
        if n > 1 {
            let planned = fleet.drones.iter().filter(|d| d.flight.is_some()).count();
            let failed = fleet.drones.iter().filter(|d| d.failed.is_some()).count();
            if fleet.busy(doc.drone) {
                ui.spinner();
            }
            let text = match fleet.clearing() {
                Some((landed, of)) => format!("drones: keeping clear of each other, {landed} of {of}"),
                None => format!(
                    "drones: {planned} of {n} planned{}",
                    if failed > 0 { format!(", {failed} failed") } else { String::new() }
                ),
            };
            if failed > 0 {
                ui.colored_label(egui::Color32::from_rgb(255, 110, 100), text);
            } else {
                ui.label(text);
            }
            ui.separator();
        }
        match &plans.status {
            PlanStatus::Idle => {
                ui.label("no primitives");
            }
            PlanStatus::Running { primitive: Some(i), step: Some(k), .. } => {
                ui.spinner();
                ui.add(egui::ProgressBar::new(progress(plans)).desired_width(90.0));
                let preview = plans.step.as_ref().is_some_and(|v| v.preview);
                ui.label(format!(
                    "{} primitive {} of {} (denoising step {}){}",
                    if preview { "previewing" } else { "sampling" },
                    i + 1,
                    doc.routine.primitives.len(),
                    k,
                    match &plans.post {
                        Some(p) if plans.post_preview && p.report.passed => "; the preview flight shown is flyable",
                        Some(_) if plans.post_preview => "; the preview flight shown is NOT flyable",
                        _ => "",
                    }
                ));
                cancel(ui, asks);
            }
            PlanStatus::Running { primitive: Some(i), .. } => {
                ui.spinner();
                ui.add(egui::ProgressBar::new(progress(plans)).desired_width(90.0));
                ui.label(format!("planning primitive {} of {}", i + 1, doc.routine.primitives.len()));
                cancel(ui, asks);
            }
            PlanStatus::Running { primitive: None, .. } => {
                ui.spinner();
                ui.label("post-processing (corridor, hierarchical MINCO)");
                cancel(ui, asks);
            }
            PlanStatus::Cancelled => {
                ui.label("planning cancelled");
                if ui.small_button("Plan again").clicked() {
                    asks.push(PlannerCommand::Replan);
                }
            }
            PlanStatus::Done { seconds } => {
                if let Some(post) = &plans.post {
                    let r = &post.report;
                    if r.passed {
                        ui.colored_label(
                            egui::Color32::from_rgb(120, 220, 120),
                            format!(
                                "flyable: {:.1} s, every limit met, clearance ≥ {:.2} m",
                                post.trajectory.duration(),
                                r.whole.min_clearance
                            ),
                        );
                    } else {
                        let what: Vec<String> = r
                            .failures
                            .iter()
                            .take(3)
                            .map(|f| format!("{} (primitive {})", f.constraint, f.primitive + 1))
                            .collect();
                        ui.colored_label(
                            egui::Color32::from_rgb(255, 170, 80),
                            format!("NOT flyable: {}", what.join(", ")),
                        );
                    }
                }
                if fps.is_some() {
                    // (0 s: a flight the show's planning had made, shown at once.)
                    ui.label(if *seconds > 0.0 {
                        format!("planned in {seconds:.1} s")
                    } else {
                        "planned with the show".to_string()
                    });
                }
            }
            PlanStatus::Failed(e) => {
                ui.colored_label(egui::Color32::from_rgb(255, 110, 100), format!("planning failed: {e}"));
            }
        }
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            if let Some(fps) = fps.filter(|f| *f > 0.0) {
                ui.label(format!("{fps:.0} fps"));
            }
        });
    });
}

fn help(ui: &mut egui::Ui, open: &mut bool) {
    egui::Grid::new("keys").striped(true).show(ui, |ui| {
        for (k, what) in [
            ("Left click on the venue", "add a target (on the surface hit, or the working plane)"),
            ("Left drag a target", "move it (one undo step); Shift: move in height"),
            ("Right drag", "orbit"),
            ("Middle drag / Shift + right drag", "pan"),
            ("Wheel", "zoom"),
            ("1 / 2 / 3 / 4", "top / side / perspective / follow the drone"),
            ("F", "frame the routine"),
            ("Space", "play / pause"),
            ("Home", "to the start"),
            ("Del", "delete the selected primitive"),
            ("] / [", "select the next / previous primitive"),
            ("M / Shift+M", "next / previous maneuver for the selected primitive"),
            ("R", "reroll the selected primitive (a new seed; the ones before it stay)"),
            ("Ctrl+Z / Ctrl+Shift+Z", "undo / redo"),
            ("Ctrl+S / Ctrl+Shift+S / Ctrl+O", "save / save as / open"),
            ("Ctrl+E", "export the flight (CSV, Crazyflie, Skybrush, JSON)"),
            ("C", "the flight check: every limit, the simulated flight, the violations"),
            ("F1", "this help"),
        ] {
            ui.label(egui::RichText::new(k).strong());
            ui.label(what);
            ui.end_row();
        }
    });
    if ui.button("Close").clicked() {
        *open = false;
    }
}

/// With `AERODM_FRAME_LOG=FILE` set, every frame appends `seconds,frame_ms,planning,drones`
/// (`drones`: other drones of the show still being planned) to FILE
/// (`planning` 1 while the planner works): how `BENCHMARKS.md` measures the frame time during
/// generation against idle.
pub fn log_frame(
    time: Res<Time<Real>>,
    plans: Res<Plans>,
    (doc, fleet): (Res<Doc>, Res<super::drones::Fleet>),
    mut log: Local<Option<Option<std::io::BufWriter<std::fs::File>>>>,
) {
    use std::io::Write;
    let file = log.get_or_insert_with(|| {
        let path = std::env::var_os("AERODM_FRAME_LOG")?;
        let f = std::fs::File::create(&path)
            .map_err(|e| eprintln!("AERODM_FRAME_LOG: {}: {e}", std::path::Path::new(&path).display()))
            .ok()?;
        Some(std::io::BufWriter::new(f))
    });
    if let Some(w) = file {
        let planning = matches!(plans.status, PlanStatus::Running { .. });
        let _ = writeln!(
            w,
            "{:.4},{:.2},{},{}",
            time.elapsed_secs_f64(),
            time.delta_secs_f64() * 1e3,
            u8::from(planning),
            u8::from(fleet.busy(doc.drone))
        );
        let _ = w.flush();
    }
}

/// With `AERODM_CAPTURE=DIR` set, a screenshot of the window every `AERODM_CAPTURE_EVERY`
/// seconds (default 1) while the planner works, as `DIR/capture_NNN.png` (at most 60): how the
/// README's sequence of the streamed denoising was taken under Xvfb.
pub fn capture_while_planning(
    mut commands: Commands,
    time: Res<Time<Real>>,
    plans: Res<Plans>,
    mut next: Local<(f64, usize)>,
) {
    use bevy::render::view::screenshot::{Screenshot, save_to_disk};
    let Some(dir) = std::env::var_os("AERODM_CAPTURE").map(std::path::PathBuf::from) else { return };
    let every = std::env::var("AERODM_CAPTURE_EVERY").ok().and_then(|v| v.parse::<f64>().ok()).unwrap_or(1.0);
    let now = time.elapsed_secs_f64();
    if !matches!(plans.status, PlanStatus::Running { .. }) || now < next.0 || next.1 >= 60 {
        return;
    }
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("capture_{:03}.png", next.1));
    commands.spawn(Screenshot::primary_window()).observe(save_to_disk(path));
    *next = (now + every, next.1 + 1);
}

/// Smooths the frame rate the status bar shows (wall-clock frame times: the virtual clock's
/// steps are capped at 250 ms).
pub fn measure_fps(time: Res<Time<Real>>, mut fps: ResMut<FrameRate>) {
    let dt = time.delta_secs_f64();
    if dt > 0.0 {
        fps.0 = if fps.0 == 0.0 { 1.0 / dt } else { fps.0 * 0.95 + 0.05 / dt };
    }
}

#[cfg(test)]
mod tests {
    //! The panels driven as a user would, through egui's accessibility tree (egui_kittest):
    //! widgets found by their labels, clicked and typed into; the document checked after.
    use super::*;
    use crate::flight::Quadrotor;
    use crate::maneuver::Library;
    use crate::routine::Routine;
    use crate::world::World;
    use egui_kittest::Harness;
    use egui_kittest::kittest::Queryable;
    use std::sync::Arc;

    struct State {
        doc: Doc,
        plans: Plans,
        sel: Selection,
        drag_id: u64,
        view: ViewOptions,
        view_req: ViewRequest,
        files: FileRequest,
        check: super::super::check::FlightCheck,
        fleet: super::super::drones::Fleet,
        playback: Playback,
        planner: super::super::state::Planner,
        /// What the panels asked of the planner.
        asks: Vec<super::super::state::PlannerCommand>,
    }

    fn state(targets: &[[f64; 3]]) -> State {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let world = World::load(&root.join("scenes/factory.json")).unwrap();
        let library = Library::load(&root.join("assets/maneuvers")).unwrap();
        let mut routine = Routine::new("factory", &world);
        for t in targets {
            routine.primitives.push(Primitive::new(*t, ANY));
        }
        State {
            doc: Doc::new(routine, None, Arc::new(world), Arc::new(library), Quadrotor::default()),
            plans: Plans::default(),
            sel: Selection::default(),
            drag_id: 0,
            view: ViewOptions::default(),
            view_req: ViewRequest::default(),
            files: FileRequest::default(),
            check: Default::default(),
            fleet: Default::default(),
            playback: Playback::default(),
            planner: super::super::state::Planner::default(),
            asks: Vec::new(),
        }
    }

    fn harness(st: State) -> Harness<'static, State> {
        Harness::builder().with_size(egui::vec2(900.0, 900.0)).build_ui_state(
            |ui, st: &mut State| {
                egui::Panel::top("menu").show(ui, |ui| {
                    menu_bar(
                        ui,
                        &mut st.doc,
                        &mut st.sel,
                        (&mut st.view, &mut st.view_req),
                        &mut st.files,
                        (&mut st.check, &mut st.fleet),
                    )
                });
                if st.doc.show.drones.len() > 1 || st.fleet.show_panel {
                    super::super::drones::panel(
                        ui,
                        (&mut st.doc, &st.planner),
                        &mut st.fleet,
                        &mut st.sel,
                        &mut st.playback,
                        &mut st.drag_id,
                    );
                }
                side_panel(ui, &mut st.doc, &st.plans, (&st.planner, &mut st.asks), &mut st.sel, &mut st.drag_id);
            },
            st,
        )
    }

    fn targets(h: &Harness<'_, State>) -> Vec<[f64; 3]> {
        h.state().doc.routine.primitives.iter().map(|p| p.target).collect()
    }

    #[test]
    fn add_reorder_and_delete_primitives_from_the_side_panel() {
        let mut h = harness(state(&[[2.0, 0.0, 2.0], [6.0, 0.0, 2.0]]));
        h.run();
        h.get_by_label("+ add").click();
        h.run();
        assert_eq!(targets(&h).len(), 3);
        // The new one is 4 m on from the last, and selected.
        assert_eq!(targets(&h)[2], [10.0, 0.0, 2.0]);
        assert_eq!(h.state().sel.primitive, Some(2));
        // Up: it becomes the second.
        h.get_by_label("Up").click();
        h.run();
        assert_eq!(targets(&h), vec![[2.0, 0.0, 2.0], [10.0, 0.0, 2.0], [6.0, 0.0, 2.0]]);
        assert_eq!(h.state().sel.primitive, Some(1));
        h.get_by_label("Down").click();
        h.run();
        assert_eq!(targets(&h), vec![[2.0, 0.0, 2.0], [6.0, 0.0, 2.0], [10.0, 0.0, 2.0]]);
        // Select the first by its row and delete it.
        h.get_by_label_contains("1. Any").click();
        h.run();
        assert_eq!(h.state().sel.primitive, Some(0));
        h.get_by_label("Delete").click();
        h.run();
        assert_eq!(targets(&h), vec![[6.0, 0.0, 2.0], [10.0, 0.0, 2.0]]);
        // Insert after the (now first) selected one.
        h.get_by_label("Insert after").click();
        h.run();
        assert_eq!(targets(&h).len(), 3);
        assert_eq!(targets(&h)[1], [10.0, 0.0, 2.0], "4 m on from the one it follows");
        assert_eq!(h.state().sel.primitive, Some(1));
    }

    #[test]
    fn numeric_entry_sets_a_target_and_undo_redo_restore_it() {
        let mut st = state(&[[2.0, 0.0, 2.0], [6.0, 0.0, 2.0]]);
        st.sel.primitive = Some(1);
        let mut h = harness(st);
        h.run();
        // The target's x field, found by its value (the start's x differs). A click on a
        // drag value opens its text entry; type a number and Enter.
        let xs: Vec<_> = h.get_all_by_value("6.00 m").collect();
        assert_eq!(xs.len(), 1, "one field shows the target's x");
        xs[0].click();
        h.run();
        assert!(h.get_all_by_value("6.00").any(|n| n.is_focused()), "the clicked field is a focused text entry");
        h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
        h.run();
        h.get_all_by_value("6.00").find(|n| n.is_focused()).expect("still focused").type_text("7.25");
        h.run();
        h.key_press(egui::Key::Enter);
        h.run();
        assert_eq!(targets(&h)[1], [7.25, 0.0, 2.0]);
        assert!(h.state().doc.history.can_undo());
        // Undo and redo from the Edit menu.
        h.get_by_label("Edit").click();
        h.run();
        h.get_by_label("Undo  (Ctrl+Z)").click();
        h.run();
        assert_eq!(targets(&h)[1], [6.0, 0.0, 2.0]);
        h.get_by_label("Edit").click();
        h.run();
        h.get_by_label("Redo  (Ctrl+Shift+Z)").click();
        h.run();
        assert_eq!(targets(&h)[1], [7.25, 0.0, 2.0]);
    }

    /// Types `text` into the drag value showing `value` (a click opens its text entry).
    fn type_into(h: &mut Harness<'_, State>, value: &str, text: &str) {
        let fields: Vec<_> = h.get_all_by_value(value).collect();
        assert_eq!(fields.len(), 1, "one field shows {value}");
        fields[0].click();
        h.run();
        h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
        h.run();
        let bare = value.trim_end_matches(" s");
        h.get_all_by_value(bare).find(|n| n.is_focused()).expect("a focused text entry").type_text(text);
        h.run();
        h.key_press(egui::Key::Enter);
        h.run();
    }

    #[test]
    fn a_hold_and_the_start_delay_are_typed_in_the_panel_and_undone_like_any_edit() {
        let mut st = state(&[[4.0, 0.0, 2.0], [8.0, 0.0, 2.0]]);
        let (mut r, world) = (st.doc.routine.clone(), st.doc.world.clone());
        r.start.delay = 0.5;
        st.doc.replace(r, None, world);
        st.sel.primitive = Some(0);
        let mut h = harness(st);
        h.run();
        // The selected primitive's "Hold after" (the start's delay shows 0.50 s).
        type_into(&mut h, "0.00 s", "2");
        assert_eq!(h.state().doc.routine.primitives[0].hold, 2.0);
        assert_eq!(h.state().doc.routine.primitives[1].hold, 0.0);
        h.get_by_label_contains("+ hold 2.0 s");
        type_into(&mut h, "0.50 s", "1.25");
        assert_eq!(h.state().doc.routine.start.delay, 1.25);
        // Saved as the file's fields, and each an undo step of its own.
        let json = serde_json::to_string(&h.state().doc.routine).unwrap();
        assert!(json.contains("\"hold\":2.0") && json.contains("\"delay\":1.25"), "{json}");
        h.state_mut().doc.undo();
        h.run();
        assert_eq!(h.state().doc.routine.start.delay, 0.5);
        h.state_mut().doc.undo();
        h.run();
        assert_eq!(h.state().doc.routine.primitives[0].hold, 0.0);
        assert!(!h.state().doc.history.can_undo());
    }

    #[test]
    fn the_maneuver_menu_sets_the_selected_primitives_maneuver_in_one_undo_step() {
        let mut st = state(&[[4.0, 0.0, 2.0]]);
        st.sel.primitive = Some(0);
        let mut h = harness(st);
        h.run();
        h.get_by_label("Maneuver").click();
        h.run();
        h.get_by_label("Barrel Roll").click();
        h.run();
        assert_eq!(h.state().doc.routine.primitives[0].maneuver, "barrel_roll");
        h.state_mut().doc.undo();
        assert_eq!(h.state().doc.routine.primitives[0].maneuver, ANY);
        assert!(!h.state().doc.history.can_undo());
    }

    #[test]
    fn the_side_menu_mirrors_a_maneuver_that_has_a_mirror_image() {
        let mut st = state(&[[8.0, 0.0, 2.0]]);
        st.doc.routine.primitives[0].maneuver = "power_loop".into();
        st.sel.primitive = Some(0);
        let mut h = harness(st);
        h.run();
        assert!(h.query_by_label("Side").is_none(), "a loop has no mirror image");
        h.state_mut().doc.routine.primitives[0].maneuver = "wall_ride".into();
        h.run();
        h.get_by_label("Side").click();
        h.run();
        h.get_by_label("mirrored").click();
        h.run();
        assert_eq!(h.state().doc.routine.primitives[0].mirrored, Some(true));
        h.state_mut().doc.undo();
        assert_eq!(h.state().doc.routine.primitives[0].mirrored, None);
    }

    #[test]
    fn a_failed_plan_says_so_in_the_timeline_and_the_status_bar() {
        // What a user sees when planning fails (a routine whose frames cross an obstacle): no
        // plots, a pointer to the status bar, and the planner's reason there.
        let mut st = state(&[[4.0, 0.0, 2.0]]);
        st.plans.status =
            PlanStatus::Failed("frame 48 (primitive 0) is 0.030 m from obstacle \"partition 1 left\"".into());
        let mut playback = Playback::default();
        let mut h = Harness::builder().with_size(egui::vec2(900.0, 400.0)).build_ui_state(
            move |ui, st: &mut State| {
                egui::Panel::bottom("status")
                    .show(ui, |ui| status_bar(ui, (&st.doc, &st.fleet), &st.plans, None, &mut st.asks));
                bottom_panel(ui, &st.doc, &st.plans, &st.fleet, &mut st.sel, &mut playback, None);
            },
            st,
        );
        h.run();
        h.get_by_label("no flight: planning failed (see the status bar)");
        h.get_by_label_contains(
            "planning failed: frame 48 (primitive 0) is 0.030 m from obstacle \"partition 1 left\"",
        );
    }

    #[test]
    fn planning_under_way_can_be_cancelled_and_started_again() {
        use super::super::state::PlannerCommand;
        let mut st = state(&[[4.0, 0.0, 2.0]]);
        st.plans.status = PlanStatus::Running { primitive: Some(0), since: 0.0, step: Some(12) };
        let mut h = Harness::builder().with_size(egui::vec2(900.0, 100.0)).build_ui_state(
            |ui, st: &mut State| {
                egui::Panel::bottom("status")
                    .show(ui, |ui| status_bar(ui, (&st.doc, &st.fleet), &st.plans, None, &mut st.asks));
            },
            st,
        );
        // The spinner repaints every frame: step instead of running to rest.
        h.run_steps(2);
        h.get_by_label_contains("sampling primitive 1 of 1 (denoising step 12)");
        h.get_by_label("Cancel").click();
        h.run_steps(2);
        assert_eq!(h.state().asks, [PlannerCommand::Cancel]);
        h.state_mut().asks.clear();
        h.state_mut().plans.status = PlanStatus::Cancelled;
        h.run();
        h.get_by_label("planning cancelled");
        h.get_by_label("Plan again").click();
        h.run();
        assert_eq!(h.state().asks, [PlannerCommand::Replan]);
    }

    #[test]
    fn a_window_over_the_panels_takes_its_clicks() {
        // The structure of `panels`: a root Ui on the background layer holding the panels,
        // then a window on top. Its button must take the click.
        let mut h = Harness::builder().with_size(egui::vec2(600.0, 400.0)).build_ui_state(
            |ui, pressed: &mut bool| {
                let ctx = ui.ctx().clone();
                let mut root = egui::Ui::new(
                    ctx.clone(),
                    "root".into(),
                    egui::UiBuilder::new().layer_id(egui::LayerId::background()).max_rect(ctx.viewport_rect()),
                );
                egui::Panel::left("side").show(&mut root, |ui| ui.label("side"));
                egui::Window::new("Ask").anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO).show(&ctx, |ui| {
                    if ui.button("Press").clicked() {
                        *pressed = true;
                    }
                });
            },
            false,
        );
        h.run();
        h.get_by_label("Press").click();
        h.run();
        assert!(*h.state());
    }

    #[test]
    fn formation_copies_are_added_edited_detached_and_undone_from_the_drones_panel() {
        let mut st = state(&[[6.0, 6.5, 2.0], [10.0, 6.0, 2.5]]);
        st.doc.routine.start.pos = [2.0, 6.5, 1.5];
        st.fleet.show_panel = true;
        let mut h = harness(st);
        h.run();
        h.get_by_label("+ offset").click();
        h.run();
        let doc = &h.state().doc;
        assert_eq!(doc.show.drones.len(), 2, "{:?}", doc.message);
        assert_eq!(doc.drone, 1, "the new copy is selected");
        assert_eq!(doc.show.drones[1].copy.as_ref().map(|c| c.offset), Some([0.0, -3.0, 0.0]));
        // Its routine is the leader's, 3 m to the right (the leader heads along +x).
        let (lead, wing) = (doc.show.routine(0).unwrap(), doc.show.routine(1).unwrap());
        assert!((wing.primitives[1].target[1] - (lead.primitives[1].target[1] - 3.0)).abs() < 1e-9);
        // A copy cannot be edited as a routine: the panel says what to do instead.
        h.state_mut().doc.edit(Edit::SetHold { index: 0, from: 0.0, to: 1.0 }, None);
        assert!(h.state().doc.message.as_deref().is_some_and(|m| m.contains("make \"wing\" a routine of its own")));
        h.get_by_label("Mirror image").click();
        h.run();
        assert!(h.state().doc.show.drones[1].copy.as_ref().unwrap().mirror.is_some());
        h.get_by_label("Make it a routine of its own").click();
        h.run();
        let doc = &h.state().doc;
        assert!(doc.show.drones[1].copy.is_none() && doc.show.drones[1].routine.is_some(), "detached");
        assert_eq!(doc.routine.primitives.len(), 2);
        // Three steps, three undos: back to the one drone, which saves as the routine it was.
        for _ in 0..3 {
            h.state_mut().doc.undo();
        }
        h.run();
        let doc = &h.state().doc;
        assert_eq!(doc.show.drones.len(), 1);
        assert!(doc.show.as_routine().is_some());
        // Hidden drones are kept hidden by name.
        h.get_by_label("+ mirror").click();
        h.run();
        assert_eq!(h.state().doc.show.drones[1].name, "mirror");
        assert!(h.state().doc.show.drones[1].copy.as_ref().unwrap().mirror.is_some());
        h.get_by_label("Remove").click();
        h.run();
        assert_eq!(h.state().doc.show.drones.len(), 1, "the selected copy removed");
    }
}
