//! The show's other drones in the editor: every drone's flight planned in the background (the
//! selected one by the live planner, the others one at a time by a second worker whenever the
//! live one is idle, so editing stays live), kept per resolved routine so that undo, selection
//! and unchanged copies cost nothing; the separation of every pair checked whenever a flight
//! changes; the flights drawn in their drones' colours and flown together at the playback time;
//! violations marked in the viewport. The drones panel lists the drones (visibility, selection,
//! colour, status) and adds, edits, detaches and removes formation copies.
//!
//! **Keeping clear of each other** ([`Fleet::plan_clear`], with the model): the whole show
//! generated again drone after drone, each among the drones before it
//! ([`crate::show::plan`]'s avoidance, what `aerodm show check --generate --avoid-others` does),
//! on a background thread; each flight replaces the drone's under the same key, so selection,
//! undo and export take it like any other, and the drone is marked "clear". An edit stops it
//! (what landed stays); a drone edited later is planned alone again, as usual.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::time::Instant;

use bevy::prelude::*;
use bevy_egui::egui;
use nalgebra::Vector3;

use super::convert::to_bevy;
use super::state::{Doc, FlownSample, PlanStatus, Planner, Plans, Playback, Selection};
use crate::plan::PostResult;
use crate::plan::live::{News, Worker, sample_flown};
use crate::routine::Routine;
use crate::show::edit::ShowEdit;
use crate::show::plan::{Proposer, check_separation, plan_show, separation_limit};
use crate::show::separation::{SEPARATION_DT, Separation};
use crate::show::{Colour, Copy, Drone, Flight, Plane, Show};

/// One drone's planned flight.
#[derive(Debug)]
pub struct DroneFlight {
    /// The post-processed flight.
    pub post: PostResult,
    /// Its flown samples every [`FLOWN_DT`](super::state::FLOWN_DT).
    pub flown: Vec<FlownSample>,
}

impl DroneFlight {
    /// Where the drone is at `t` (it holds its last point after its flight, as in the checks).
    pub fn at(&self, t: f64) -> Option<&FlownSample> {
        super::state::flown_at(&self.flown, t)
    }
}

/// Where a drone's flight is.
#[derive(Debug, Clone, Default)]
pub struct DroneState {
    /// What its flight is planned from (the proposer, its settings and the resolved routine).
    pub key: String,
    /// Its flight, when planned for this key.
    pub flight: Option<Arc<DroneFlight>>,
    /// Why it could not be planned.
    pub failed: Option<String>,
    /// Whether its flight was planned clear of the drones before it ([`Fleet::plan_clear`]).
    pub clear: bool,
}

/// What the show's planning clear of each other sends: a drone's flight (or why it has none)
/// and the generations it took.
type Cleared = (usize, Result<DroneFlight, String>, usize);

/// The show being planned clear of each other.
struct Clearing {
    /// The revision it plans, and each drone's key then.
    revision: u64,
    keys: Vec<String>,
    cancel: Arc<AtomicBool>,
    /// (A resource is shared between threads; only the fleet's update reads it.)
    rx: std::sync::Mutex<Receiver<Cleared>>,
    started: Instant,
    landed: usize,
    passes: usize,
}

/// A drone planned in the background.
struct Running {
    drone: usize,
    key: String,
    revision: u64,
}

/// Every drone's flight and the show's separation.
#[derive(Resource, Default)]
pub struct Fleet {
    /// Per drone of the show, in order.
    pub drones: Vec<DroneState>,
    /// The separation of the drones planned so far (`None`: fewer than two).
    pub separation: Option<Separation>,
    /// The drones not drawn (by name, so that a hidden drone stays hidden through edits).
    pub hidden: HashSet<String>,
    /// Show the drones panel for a one-drone show too (View → Drones), to add copies.
    pub show_panel: bool,
    flights: HashMap<String, Arc<DroneFlight>>,
    failures: HashMap<String, String>,
    /// Made on first use, sharing the live planner's engine.
    worker: Option<Worker>,
    running: Option<Running>,
    revisions: u64,
    keyed: Option<(u64, usize)>,
    taken: Option<u64>,
    /// The flights the separation was checked over.
    separation_of: Vec<Option<Arc<DroneFlight>>>,
    separation_limit: f64,
    /// The keys whose flights were planned clear of the drones before them.
    clear: HashSet<String>,
    clearing: Option<Clearing>,
    /// What the last planning clear of each other came to (the panel shows it).
    pub clear_note: Option<String>,
    /// A cleared flight for the selected drone, to be shown in its plans.
    adopt: Option<String>,
}

/// What a drone's flight depends on: the proposer, its batch, and the routine (its name, which
/// only labels it, left out).
pub fn key(routine: &Routine, planner: &Planner) -> String {
    let r = Routine { name: String::new(), export: None, ..routine.clone() };
    let proposer = match planner.proposing_model() {
        Some(_) => format!("model/{}", planner.generate.batch),
        None => "layouts".to_string(),
    };
    format!("{proposer}/{}", serde_json::to_string(&r).unwrap_or_default())
}

impl Fleet {
    /// Whether another drone's flight than the `selected` one's (which the live planner's
    /// status tells) is still to come: planning under way or waiting for its turn, or the show
    /// being planned clear of each other.
    pub fn busy(&self, selected: usize) -> bool {
        self.clearing.is_some()
            || self
                .drones
                .iter()
                .enumerate()
                .any(|(i, d)| i != selected && !d.key.is_empty() && d.flight.is_none() && d.failed.is_none())
    }

    /// The drones planned clear of each other so far and of how many, while that runs.
    pub fn clearing(&self) -> Option<(usize, usize)> {
        self.clearing.as_ref().map(|c| (c.landed, c.keys.len()))
    }

    /// Plans the whole show again with the model, drone after drone, each among the drones
    /// before it (see the module), on a background thread (on this one when the planner
    /// blocks). Refused, saying why, without the model or with one drone.
    pub fn plan_clear(&mut self, doc: &Doc, planner: &Planner) -> Result<(), String> {
        let Some(model) = planner.proposing_model() else {
            return Err(
                "keeping clear of each other is the model's guidance: choose the AeroDM model as the proposer".into()
            );
        };
        if doc.show.drones.len() < 2 {
            return Err("one drone: there is no other to keep clear of".into());
        }
        self.stop_clearing();
        if let Some(w) = &self.worker {
            w.cancel();
        }
        self.running = None;
        let keys: Vec<String> = (0..doc.show.drones.len()).map(|i| key(&doc.drone_routine(i), planner)).collect();
        let (tx, rx) = channel::<Cleared>();
        let cancel = Arc::new(AtomicBool::new(false));
        let (show, library, world, quad) = (doc.show.clone(), doc.library.clone(), doc.world.clone(), doc.quad);
        let (settings, generate, stop) = (planner.settings, planner.generate, cancel.clone());
        let work = move |pool: Option<&rayon::ThreadPool>| {
            let run = || {
                let done = |i: usize, p: &crate::show::plan::DronePlan| {
                    let flight = match &p.result {
                        Ok(post) => Ok(DroneFlight { post: post.clone(), flown: sample_flown(post, &world) }),
                        Err(e) => Err(e.clone()),
                    };
                    let _ = tx.send((i, flight, p.generations));
                };
                let proposer = Proposer::Model { model: &model, settings: generate, avoid: true };
                plan_show(&show, &library, &world, &quad, &settings, proposer, &stop, &done);
            };
            match pool {
                Some(p) => p.install(run),
                None => run(),
            }
        };
        if planner.blocking {
            work(None);
        } else {
            crate::plan::live::in_background("aerodm-show", work).map_err(|e| format!("no thread to plan on: {e}"))?;
        }
        self.clearing = Some(Clearing {
            revision: doc.revision,
            keys,
            cancel,
            rx: std::sync::Mutex::new(rx),
            started: Instant::now(),
            landed: 0,
            passes: 0,
        });
        self.clear_note = None;
        Ok(())
    }

    /// Stops planning clear of each other (what landed stays).
    pub fn stop_clearing(&mut self) {
        if let Some(c) = self.clearing.take() {
            c.cancel.store(true, Ordering::Relaxed);
            self.clear_note =
                Some(format!("stopped: {} of {} drones planned clear of each other", c.landed, c.keys.len()));
        }
    }

    /// Takes what the planning clear of each other sent: each flight under its drone's key if
    /// the drone is as it was then.
    fn receive_clear(&mut self, doc: &Doc) {
        let Some(c) = &mut self.clearing else { return };
        let mut finished = false;
        let Ok(rx) = c.rx.get_mut() else { return };
        loop {
            match rx.try_recv() {
                Ok((i, flight, passes)) => {
                    c.landed += 1;
                    c.passes += passes;
                    let k = &c.keys[i];
                    match flight {
                        Ok(f) if self.drones.get(i).is_some_and(|d| &d.key == k) => {
                            self.flights.insert(k.clone(), Arc::new(f));
                            self.failures.remove(k);
                            self.clear.insert(k.clone());
                            if i == doc.drone {
                                self.adopt = Some(k.clone());
                            }
                        }
                        Ok(_) => {}
                        Err(e) => {
                            let name = doc.show.drones.get(i).map_or("?", |d| d.name.as_str());
                            self.clear_note = Some(format!("{name}: not planned clear of the others: {e}"));
                        }
                    }
                }
                Err(std::sync::mpsc::TryRecvError::Empty) => break,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    finished = true;
                    break;
                }
            }
        }
        if finished || c.landed == c.keys.len() {
            let note = format!(
                "{} of {} drones planned clear of each other in {:.0} s ({} generations)",
                c.landed,
                c.keys.len(),
                c.started.elapsed().as_secs_f64(),
                c.passes
            );
            self.clear_note = Some(self.clear_note.take().map_or(note.clone(), |n| format!("{note}; {n}")));
            self.clearing = None;
        }
    }

    /// Whether every drone has its flight.
    pub fn complete(&self) -> bool {
        self.drones.iter().all(|d| d.flight.is_some())
    }

    /// The show's length: its longest flight.
    pub fn duration(&self) -> f64 {
        self.drones.iter().filter_map(|d| d.flight.as_ref()).map(|f| f.post.trajectory.duration()).fold(0.0, f64::max)
    }

    /// The flight planned for `key` ([`key`]), if any.
    pub fn flight_for(&self, key: &str) -> Option<&Arc<DroneFlight>> {
        self.flights.get(key)
    }

    /// Whether drone `name` is drawn.
    pub fn visible(&self, name: &str) -> bool {
        !self.hidden.contains(name)
    }

    /// Brings the drones' flights up to date with the document: new keys after a change, the
    /// live planner's finished flight taken for the selected drone, the background worker's
    /// results taken, the next drone without a flight started while the live planner is idle,
    /// and the separation checked again when the flights changed.
    pub fn update(&mut self, doc: &Doc, plans: &mut Plans, planner: &Planner) {
        let n = doc.show.drones.len();
        if self.clearing.as_ref().is_some_and(|c| c.revision != doc.revision) {
            self.stop_clearing();
        }
        // On the calling thread when the live planner is (the headless render, tests).
        let blocking = planner.blocking;
        if self.keyed != Some((doc.revision, n)) {
            self.keyed = Some((doc.revision, n));
            self.drones = (0..n)
                .map(|i| {
                    let key = key(&doc.drone_routine(i), planner);
                    DroneState { key, ..DroneState::default() }
                })
                .collect();
            self.prune();
        }
        // The live planner's flight of the selected drone.
        let current = plans.revision == doc.revision;
        if current && self.taken != Some(plans.revision) {
            let sel = self.drones.get(doc.drone).map(|d| d.key.clone());
            match (&plans.status, &plans.post, sel) {
                (PlanStatus::Done { .. }, Some(post), Some(k)) if !plans.post_preview => {
                    // (A flight adopted from here on selection is already here.)
                    self.flights
                        .entry(k.clone())
                        .or_insert_with(|| Arc::new(DroneFlight { post: post.clone(), flown: plans.flown.clone() }));
                    self.failures.remove(&k);
                    self.taken = Some(plans.revision);
                }
                (PlanStatus::Failed(why), _, Some(k)) => {
                    self.failures.insert(k, why.clone());
                    self.taken = Some(plans.revision);
                }
                _ => {}
            }
        }
        self.receive();
        self.receive_clear(doc);
        if let Some(k) = self.adopt.take()
            && self.drones.get(doc.drone).is_some_and(|d| d.key == k)
            && let Some(f) = self.flights.get(&k)
        {
            planner.worker.cancel();
            *plans = Plans::adopted(&f.post, &f.flown, doc.routine.primitives.len(), doc.revision);
        }
        let live_busy = matches!(plans.status, PlanStatus::Running { .. });
        // A background drone gives way to the live planner, and to an edit that changed it.
        if let Some(r) = &self.running {
            let stale = self.drones.get(r.drone).is_none_or(|d| d.key != r.key) || r.drone == doc.drone;
            if stale || (live_busy && !blocking) {
                if let Some(w) = &self.worker {
                    w.cancel();
                }
                self.running = None;
            }
        }
        while self.running.is_none() && self.clearing.is_none() && (!live_busy || blocking) {
            let next = (0..n).find(|&i| {
                let k = &self.drones[i].key;
                i != doc.drone && !k.is_empty() && !self.flights.contains_key(k) && !self.failures.contains_key(k)
            });
            let Some(i) = next else { break };
            // The routine as the live planner would plan it (the same name and all), so that the
            // shared engine serves either from what the other made.
            let routine = doc.drone_routine(i);
            self.revisions += 1;
            let job = planner.job(self.revisions, routine, doc, 0, Vec::new());
            self.running = Some(Running { drone: i, key: self.drones[i].key.clone(), revision: self.revisions });
            let worker = self.worker.get_or_insert_with(|| Worker::sharing(&planner.worker));
            worker.blocking = blocking;
            worker.submit(job);
            self.receive();
            if !blocking {
                break;
            }
        }
        for d in &mut self.drones {
            d.flight = self.flights.get(&d.key).cloned();
            d.failed = if d.flight.is_some() { None } else { self.failures.get(&d.key).cloned() };
            d.clear = d.flight.is_some() && self.clear.contains(&d.key);
        }
        let same = |a: &Option<Arc<DroneFlight>>, b: &Option<Arc<DroneFlight>>| match (a, b) {
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            (a, b) => a.is_none() && b.is_none(),
        };
        let unchanged = self.separation_of.len() == n
            && self.drones.iter().zip(&self.separation_of).all(|(d, s)| same(&d.flight, s));
        let limit = separation_limit(&doc.show, &doc.world);
        if !unchanged || limit != self.separation_limit {
            let flights: Vec<_> = self.drones.iter().map(|d| d.flight.as_ref().map(|f| &f.post.trajectory)).collect();
            self.separation = (flights.iter().flatten().count() >= 2 && n >= 2)
                .then(|| check_separation(&flights, limit, SEPARATION_DT));
            self.separation_of = self.drones.iter().map(|d| d.flight.clone()).collect();
            self.separation_limit = limit;
        }
    }

    /// Takes the background worker's news of the drone it plans.
    fn receive(&mut self) {
        let updates = self.worker.as_ref().map(Worker::drain).unwrap_or_default();
        for u in updates {
            let Some(r) = self.running.as_ref().filter(|r| r.revision == u.revision) else { continue };
            match u.news {
                News::Flight(f) if !f.preview => {
                    let flight = DroneFlight { post: f.post.clone(), flown: f.flown.clone() };
                    self.flights.insert(r.key.clone(), Arc::new(flight));
                    self.running = None;
                }
                News::Failed { reason, .. } => {
                    self.failures.insert(r.key.clone(), reason);
                    self.running = None;
                }
                _ => {}
            }
        }
    }

    /// Forgets flights no drone flies once there are many (undo keeps the recent ones).
    fn prune(&mut self) {
        let limit = 4 * self.drones.len() + 16;
        if self.flights.len() > limit {
            let used: HashSet<&String> = self.drones.iter().map(|d| &d.key).collect();
            self.flights.retain(|k, _| used.contains(k));
            self.failures.retain(|k, _| used.contains(k));
            self.clear.retain(|k| used.contains(k));
        }
    }
}

/// Keeps the fleet in step with the document and the live planner.
pub fn update_fleet(mut fleet: ResMut<Fleet>, doc: Res<Doc>, mut plans: ResMut<Plans>, planner: Res<Planner>) {
    fleet.update(&doc, &mut plans, &planner);
}

/// The lines of the other drones' flights: thinner than the selected one's.
#[derive(Default, Reflect, GizmoConfigGroup)]
pub struct FleetLines;

/// The selected drone's flight in a show of several: bolder than the others'.
#[derive(Default, Reflect, GizmoConfigGroup)]
pub struct SelectedLine;

/// The two line groups' widths (pixels): the other drones', and the selected one's.
pub fn gizmo_configs(app: &mut App) {
    let width = |w: f32| GizmoConfig { line: GizmoLineConfig { width: w, ..default() }, ..default() };
    app.insert_gizmo_config(FleetLines, width(1.3)).insert_gizmo_config(SelectedLine, width(3.5));
}

/// The colour of drone `i` for drawing.
pub fn colour_of(show: &Show, i: usize) -> Color {
    let c = show.drones.get(i).map_or(Colour::WHITE, |d| d.colour).0;
    Color::srgb_u8(c[0], c[1], c[2])
}

/// Draws the other drones' flights (in their colours), where every drone is at the playback
/// time, and each separation violation: the closest place marked, and the two drones joined in
/// red while it lasts.
pub fn draw_fleet(
    doc: Res<Doc>,
    fleet: Res<Fleet>,
    playback: Res<Playback>,
    mut gizmos: Gizmos,
    mut lines: Gizmos<FleetLines>,
) {
    if doc.show.drones.len() < 2 {
        return;
    }
    let iso = |p: &Vector3<f64>| Isometry3d::from_translation(to_bevy(p));
    let floor = doc.world.scene.bounds.min[2];
    let radius = doc.world.scene.drone_radius.max(0.1) as f32;
    for (i, d) in fleet.drones.iter().enumerate() {
        let name = &doc.show.drones[i].name;
        if i == doc.drone || !fleet.visible(name) {
            continue;
        }
        let colour = colour_of(&doc.show, i);
        if let Some(r) = doc.show.routine(i) {
            let start = Vector3::from(r.start.pos);
            gizmos.sphere(iso(&start), 0.12, colour.with_alpha(0.8));
            gizmos.line(to_bevy(&start), to_bevy(&Vector3::new(start.x, start.y, floor)), colour.with_alpha(0.25));
            for p in &r.primitives {
                gizmos.sphere(iso(&Vector3::from(p.target)), 0.14, colour.with_alpha(0.7));
            }
        }
        let Some(f) = &d.flight else { continue };
        let pts: Vec<Vec3> = f.flown.iter().step_by(4).map(|s| to_bevy(&s.pos)).collect();
        lines.linestrip(pts, colour.with_alpha(0.8));
        if let Some(s) = f.at(playback.t) {
            gizmos.sphere(iso(&s.pos), radius, colour);
            let up = s.pos + s.rot.column(2).into_owned() * 0.5;
            gizmos.arrow(to_bevy(&s.pos), to_bevy(&up), colour);
        }
    }
    let Some(sep) = &fleet.separation else { return };
    let red = Color::srgb(1.0, 0.15, 0.15);
    for v in &sep.violations {
        let c = &v.closest;
        gizmos.sphere(iso(&Vector3::from(c.place)), (sep.limit / 2.0) as f32, red.with_alpha(0.8));
        if (v.from..=v.to).contains(&playback.t) {
            let at = |k: usize| fleet.drones.get(k).and_then(|d| d.flight.as_ref()).and_then(|f| f.at(playback.t));
            if let (Some(a), Some(b)) = (at(c.a), at(c.b)) {
                gizmos.line(to_bevy(&a.pos), to_bevy(&b.pos), red);
            }
        }
    }
}

/// The drones' names, `a`–`b`.
pub fn pair(show: &Show, a: usize, b: usize) -> String {
    let name = |i: usize| show.drones.get(i).map_or("?", |d| d.name.as_str());
    format!("{}–{}", name(a), name(b))
}

/// A name for a new drone: `base`, or `base 2`, `base 3`… where it is taken.
fn fresh_name(show: &Show, base: &str) -> String {
    let taken = |n: &str| show.drones.iter().any(|d| d.name == n);
    if !taken(base) {
        return base.to_string();
    }
    (2..).map(|k| format!("{base} {k}")).find(|n| !taken(n)).unwrap_or_else(|| base.to_string())
}

/// The kinds of formation copy the panel adds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CopyKind {
    /// Displaced 3 m to the leader's right (of the copies already there).
    Offset,
    /// The mirror image across the venue's centre plane (normal y).
    Mirror,
    /// The same flight 3 m behind and 2 s later.
    Echo,
}

/// The centre of the venue's bounds (a mirror plane through it splits the venue in two).
fn venue_centre(world: &crate::world::World) -> [f64; 3] {
    let b = &world.scene.bounds;
    std::array::from_fn(|k| (b.min[k] + b.max[k]) / 2.0)
}

/// A new copy of drone `of` (its name, colour and settings for `kind`).
pub fn new_copy(show: &Show, of: usize, kind: CopyKind, centre: [f64; 3]) -> Drone {
    let leader = &show.drones[of].name;
    // An offset copy goes 3 m to the right of the rightmost one already beside the leader.
    let right = show
        .drones
        .iter()
        .filter_map(|d| d.copy.as_ref().filter(|c| &c.of == leader && c.mirror.is_none()))
        .map(|c| c.offset[1])
        .fold(0.0, f64::min);
    let (base, copy) = match kind {
        CopyKind::Offset => {
            ("wing", Copy { of: leader.clone(), offset: [0.0, right - 3.0, 0.0], mirror: None, delay: 0.0 })
        }
        CopyKind::Mirror => (
            "mirror",
            Copy { of: leader.clone(), offset: [0.0; 3], mirror: Some(Plane::across(1, centre)), delay: 0.0 },
        ),
        CopyKind::Echo => ("echo", Copy { of: leader.clone(), offset: [-3.0, 0.0, 0.0], mirror: None, delay: 2.0 }),
    };
    Drone { name: fresh_name(show, base), colour: Colour::palette(show.drones.len()), routine: None, copy: Some(copy) }
}

/// Drone `i` as a routine of its own: its copy's flight as resolved now (editable from then on).
pub fn detached(show: &Show, i: usize) -> Option<Drone> {
    let d = show.drones.get(i)?;
    d.copy.as_ref()?;
    let r = show.routine(i)?;
    Some(Drone {
        routine: Some(Flight { start: r.start, primitives: r.primitives, seed: r.seed, end: r.end }),
        copy: None,
        ..d.clone()
    })
}

fn status_text(d: &DroneState) -> (String, egui::Color32) {
    match (&d.flight, &d.failed) {
        (Some(f), _) => {
            let ok = f.post.report.passed;
            let c = if ok { egui::Color32::from_rgb(130, 220, 130) } else { egui::Color32::from_rgb(255, 170, 80) };
            let clear = if d.clear { " · clear" } else { "" };
            (format!("{:.1} s{}{clear}", f.post.trajectory.duration(), if ok { "" } else { " (!)" }), c)
        }
        (None, Some(_)) => ("failed".into(), egui::Color32::from_rgb(255, 110, 100)),
        (None, None) => ("planning…".into(), egui::Color32::from_gray(170)),
    }
}

/// The drones panel: the list (visibility, colour, selection, status), the separation with
/// its violations, and the selected drone's copy settings. Edits go through the show's history.
pub fn panel(
    ui: &mut egui::Ui,
    (doc, planner): (&mut Doc, &Planner),
    fleet: &mut Fleet,
    sel: &mut Selection,
    playback: &mut Playback,
    drag_id: &mut u64,
) {
    let n = doc.show.drones.len();
    ui.horizontal(|ui| {
        ui.label(egui::RichText::new(format!("Drones ({n})")).strong());
        let centre = venue_centre(&doc.world);
        for (label, kind, hint) in [
            ("+ offset", CopyKind::Offset, "Add a copy of the selected drone 3 m to its right"),
            ("+ mirror", CopyKind::Mirror, "Add the selected drone's mirror image across the venue's centre"),
            ("+ echo", CopyKind::Echo, "Add a copy of the selected drone 3 m behind it and 2 s later"),
        ] {
            if ui.small_button(label).on_hover_text(hint).clicked() {
                let drone = new_copy(&doc.show, doc.drone, kind, centre);
                doc.show_edit(ShowEdit::Insert { index: n, drone }, None);
                if doc.show.drones.len() > n {
                    doc.select(n);
                    sel.primitive = None;
                }
            }
        }
    });
    let mut select = None;
    egui::ScrollArea::vertical().max_height(140.0).id_salt("drones").show(ui, |ui| {
        for i in 0..n {
            let d = doc.show.drones[i].clone();
            ui.horizontal(|ui| {
                let mut shown = fleet.visible(&d.name);
                if ui.checkbox(&mut shown, "").on_hover_text("Draw this drone's flight").changed() {
                    if shown {
                        fleet.hidden.remove(&d.name);
                    } else {
                        fleet.hidden.insert(d.name.clone());
                    }
                }
                let mut rgb = d.colour.0;
                let r = egui::color_picker::color_edit_button_srgb(ui, &mut rgb).on_hover_text("Its light colour");
                if r.clicked() {
                    *drag_id += 1;
                }
                if rgb != d.colour.0 {
                    let to = Drone { colour: Colour(rgb), ..d.clone() };
                    doc.show_edit(
                        ShowEdit::Set { index: i, from: Box::new(d.clone()), to: Box::new(to) },
                        Some(*drag_id),
                    );
                }
                let kind = match &d.copy {
                    Some(c) => format!("  (copy of {})", c.of),
                    None => String::new(),
                };
                if ui.selectable_label(doc.drone == i, format!("{}{kind}", d.name)).clicked() {
                    select = Some(i);
                }
                if let Some(s) = fleet.drones.get(i) {
                    let (text, c) = status_text(s);
                    let r = ui.colored_label(c, text);
                    if let Some(why) = &s.failed {
                        r.on_hover_text(why);
                    } else if s.clear {
                        r.on_hover_text("Planned clear of the drones listed before it (Keep clear of each other)");
                    }
                }
            });
        }
    });
    if let Some(i) = select {
        doc.select(i);
        sel.primitive = None;
    }
    separation_summary(ui, doc, fleet, playback, drag_id);
    keep_clear(ui, doc, planner, fleet);
    selected_drone(ui, doc, sel, drag_id);
}

/// The action planning the show clear of each other ([`Fleet::plan_clear`]), its progress and
/// what it came to.
fn keep_clear(ui: &mut egui::Ui, doc: &Doc, planner: &Planner, fleet: &mut Fleet) {
    ui.horizontal(|ui| match fleet.clearing() {
        Some((landed, n)) => {
            ui.spinner();
            ui.label(format!("keeping clear: {landed} of {n} drones…"));
            if ui.small_button("Stop").clicked() {
                fleet.stop_clearing();
            }
        }
        None => {
            let why = if planner.proposing_model().is_none() {
                Some("the model's guidance does it: choose the AeroDM model as the proposer")
            } else if doc.show.drones.len() < 2 {
                Some("one drone: there is no other to keep clear of")
            } else {
                None
            };
            let b = ui
                .add_enabled(why.is_none(), egui::Button::new("Keep clear of each other"))
                .on_hover_text(
                    "Generate every drone again, in the list's order, each among the flights of the drones \
                     before it: guidance keeps its samples off them, and a drone that still comes too close \
                     is generated again (as `aerodm show check --generate --avoid-others`)",
                )
                .on_disabled_hover_text(why.unwrap_or_default());
            if b.clicked()
                && let Err(e) = fleet.plan_clear(doc, planner)
            {
                fleet.clear_note = Some(e);
            }
        }
    });
    if let Some(note) = &fleet.clear_note {
        ui.label(egui::RichText::new(note).small().weak());
    }
}

fn separation_summary(ui: &mut egui::Ui, doc: &mut Doc, fleet: &Fleet, playback: &mut Playback, drag_id: &mut u64) {
    if doc.show.drones.len() < 2 {
        return;
    }
    ui.horizontal(|ui| {
        ui.label("Separation");
        let from = doc.show.separation;
        let mut to = from;
        let r = ui
            .add(egui::DragValue::new(&mut to).speed(0.02).fixed_decimals(2).suffix(" m").range(0.0..=100.0))
            .on_hover_text("Least distance between two drones beyond their radii");
        if r.drag_started() || r.gained_focus() {
            *drag_id += 1;
        }
        if r.changed() && to != from && to.is_finite() {
            doc.show_edit(ShowEdit::SetSeparation { from, to }, Some(*drag_id));
        }
        ui.label(format!("+ 2 × {:.2} m radius", doc.world.scene.drone_radius));
    });
    let Some(sep) = &fleet.separation else {
        ui.label("closest approach: waiting for the flights");
        return;
    };
    let partial = if fleet.complete() { "" } else { " (of the flights planned so far)" };
    if let Some(c) = sep.closest() {
        let text = format!(
            "closest {:.2} m ({}, t = {:.1} s), limit {:.2} m{partial}",
            c.distance,
            pair(&doc.show, c.a, c.b),
            c.t,
            sep.limit
        );
        let colour =
            if sep.passed() { egui::Color32::from_rgb(130, 220, 130) } else { egui::Color32::from_rgb(255, 110, 100) };
        if ui.add(egui::Label::new(egui::RichText::new(text).color(colour)).sense(egui::Sense::click())).clicked() {
            playback.t = c.t;
        }
    }
    for v in sep.violations.iter().take(8) {
        let c = &v.closest;
        let text = format!(
            "! {} {:.2} m at t = {:.2} s ({:.1}–{:.1} s) near ({:.1}, {:.1}, {:.1})",
            pair(&doc.show, c.a, c.b),
            c.distance,
            c.t,
            v.from,
            v.to,
            c.place[0],
            c.place[1],
            c.place[2]
        );
        let r = ui.add(
            egui::Label::new(egui::RichText::new(text).color(egui::Color32::from_rgb(255, 110, 100)))
                .sense(egui::Sense::click()),
        );
        if r.on_hover_text("Go there on the timeline").clicked() {
            playback.t = c.t;
        }
    }
    if sep.violations.len() > 8 {
        ui.label(format!("… and {} more", sep.violations.len() - 8));
    }
}

/// The selected drone's name, and for a copy its settings (leader, offset, mirror, delay) with
/// "make it a routine of its own"; removing it.
fn selected_drone(ui: &mut egui::Ui, doc: &mut Doc, sel: &mut Selection, drag_id: &mut u64) {
    let i = doc.drone;
    let d = doc.show.drones[i].clone();
    ui.horizontal(|ui| {
        ui.label("Drone");
        let mut name = d.name.clone();
        if ui.text_edit_singleline(&mut name).lost_focus() && name != d.name {
            doc.show_edit(ShowEdit::Rename { index: i, from: d.name.clone(), to: name }, None);
        }
        if doc.show.drones.len() > 1
            && ui.small_button("Remove").on_hover_text("Remove this drone from the show").clicked()
        {
            doc.show_edit(ShowEdit::Remove { index: i, drone: d.clone() }, None);
            sel.primitive = None;
        }
    });
    let Some(c) = d.copy.clone() else { return };
    let set = |doc: &mut Doc, copy: Copy, merge: Option<u64>| {
        let to = Drone { copy: Some(copy), ..d.clone() };
        doc.show_edit(ShowEdit::Set { index: i, from: Box::new(d.clone()), to: Box::new(to) }, merge);
    };
    ui.horizontal(|ui| {
        ui.label("Copy of");
        let mut of = c.of.clone();
        let followers = doc.show.followers(i);
        egui::ComboBox::from_id_salt("copy of").selected_text(&of).show_ui(ui, |ui| {
            for (j, o) in doc.show.drones.iter().enumerate() {
                if j != i && !followers.contains(&j) {
                    ui.selectable_value(&mut of, o.name.clone(), &o.name);
                }
            }
        });
        if of != c.of {
            set(doc, Copy { of, ..c.clone() }, None);
        }
    });
    ui.label("Offset (in the leader's start frame: x ahead, y left, z up)");
    let mut offset = c.offset;
    if super::ui::xyz(ui, "offset", &mut offset, drag_id) {
        set(doc, Copy { offset, ..c.clone() }, Some(*drag_id));
    }
    let mut mirrored = c.mirror.is_some();
    if ui
        .checkbox(&mut mirrored, "Mirror image")
        .on_hover_text("Reflected across a plane (its maneuvers flown on their other side)")
        .changed()
    {
        let centre = venue_centre(&doc.world);
        set(doc, Copy { mirror: mirrored.then(|| Plane::across(1, centre)), ..c.clone() }, None);
    }
    if let Some(m) = c.mirror {
        ui.label("Mirror plane: a point and its normal");
        let mut point = m.point;
        if super::ui::xyz(ui, "mirror point", &mut point, drag_id) {
            set(doc, Copy { mirror: Some(Plane { point, ..m }), ..c.clone() }, Some(*drag_id));
        }
        ui.horizontal(|ui| {
            ui.label("normal");
            for (label, axis) in [("x", 0), ("y", 1)] {
                let on = Plane::across(axis, m.point).normal == m.normal;
                if ui.selectable_label(on, label).clicked() && !on {
                    set(doc, Copy { mirror: Some(Plane::across(axis, m.point)), ..c.clone() }, None);
                }
            }
        });
    }
    let hint = "Fly this much later than the leader (an echo)";
    if let Some(delay) = super::ui::seconds(ui, "Later by", c.delay, hint, drag_id) {
        set(doc, Copy { delay, ..c.clone() }, Some(*drag_id));
    }
    if ui
        .button("Make it a routine of its own")
        .on_hover_text("Its flight as the copy makes it now, edited from then on on its own")
        .clicked()
        && let Some(to) = detached(&doc.show, i)
    {
        doc.show_edit(ShowEdit::Set { index: i, from: Box::new(d.clone()), to: Box::new(to) }, None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::Quadrotor;
    use crate::maneuver::Library;
    use crate::world::World;

    fn root() -> &'static std::path::Path {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
    }

    /// The shipped three-drone factory show in a document, with the layouts planning
    /// (blocking) and the two systems of a frame.
    fn app() -> App {
        let library = Library::builtin().unwrap();
        let path = root().join("assets/shows/factory3.json");
        let show = Show::load(&path, &library).unwrap();
        let world = World::load(&show.scene_path(path.parent().unwrap())).unwrap();
        let doc = Doc::with_show(show, Some(path), Arc::new(world), Arc::new(library), Quadrotor::default());
        let mut planner = Planner::default();
        planner.blocking = true;
        app_with(doc, planner)
    }

    /// `doc` planned by `planner`, with the systems of a frame that plan and take the flights.
    fn app_with(doc: Doc, planner: Planner) -> App {
        let mut app = App::new();
        app.insert_resource(doc)
            .insert_resource(planner)
            .init_resource::<Plans>()
            .init_resource::<Fleet>()
            .init_resource::<Time>()
            .add_systems(
                Update,
                (super::super::state::request_plans, super::super::state::receive_plans, update_fleet).chain(),
            );
        app
    }

    /// A leader flying a power loop and hovering at its end, and a drone crossing its hover
    /// point in a barrel roll meanwhile, planned by the shipped model (blocking).
    fn crossing_app() -> App {
        let library = Library::builtin().unwrap();
        let show: Show = serde_json::from_value(serde_json::json!({
            "format": "aerodm.show", "version": 1, "name": "crossing", "scene": "factory",
            "drones": [
                { "name": "lead", "colour": "#ff5a28", "routine": {
                    "start": { "pos": [2.0, 6.5, 1.5], "yaw": 0.0 },
                    "primitives": [{ "target": [7.0, 6.5, 1.5], "maneuver": "power_loop", "hold": 12.0 }] } },
                { "name": "crosser", "colour": "#50dc5a", "routine": {
                    "start": { "pos": [8.5, 4.0, 1.6], "yaw": std::f64::consts::FRAC_PI_2, "delay": 8.0 },
                    "primitives": [{ "target": [8.5, 9.0, 1.6], "maneuver": "barrel_roll" }] } }
            ]
        }))
        .unwrap();
        let world = World::load(&root().join("scenes/factory.json")).unwrap();
        let doc = Doc::with_show(show, None, Arc::new(world), Arc::new(library), Quadrotor::default());
        let mut planner = Planner::with_shipped_model();
        planner.blocking = true;
        planner.preview_batch = 0;
        assert!(planner.proposing_model().is_some(), "the shipped model loads: {:?}", planner.model.as_ref().err());
        app_with(doc, planner)
    }

    #[test]
    fn keeping_clear_replans_the_show_among_each_other_and_the_selected_drone_shows_its_flight() {
        let mut app = crossing_app();
        app.update();
        app.update();
        assert!(app.world().resource::<Fleet>().complete(), "both drones planned alone first");
        app.world_mut().resource_mut::<Doc>().select(1);
        app.update();
        // Refused without the model, with a reason.
        {
            let world = app.world_mut();
            let doc = world.resource::<Doc>();
            let layouts = Planner::default();
            let e = world.resource::<Fleet>().drones.len();
            assert_eq!(e, 2);
            let mut fleet = Fleet::default();
            assert!(fleet.plan_clear(doc, &layouts).unwrap_err().contains("model"));
        }
        app.world_mut().resource_scope(|world, mut fleet: Mut<Fleet>| {
            let (doc, planner) = (world.resource::<Doc>(), world.resource::<Planner>());
            fleet.plan_clear(doc, planner).unwrap();
        });
        app.update();
        let fleet = app.world().resource::<Fleet>();
        assert!(fleet.clearing().is_none(), "done: {:?}", fleet.clear_note);
        assert!(fleet.drones.iter().all(|d| d.clear), "both flights planned clear: {:?}", fleet.clear_note);
        assert!(fleet.clear_note.as_ref().is_some_and(|n| n.starts_with("2 of 2 drones planned clear")));
        // The flights are what the show's planning among each other makes (an independent run).
        let doc = app.world().resource::<Doc>();
        let planner = app.world().resource::<Planner>();
        let model = planner.proposing_model().unwrap();
        let cancel = AtomicBool::new(false);
        let proposer = Proposer::Model { model: &model, settings: planner.generate, avoid: true };
        let plan =
            plan_show(&doc.show, &doc.library, &doc.world, &doc.quad, &planner.settings, proposer, &cancel, &|_, _| {});
        for (d, p) in fleet.drones.iter().zip(&plan.drones) {
            let (a, b) = (&d.flight.as_ref().unwrap().post.trajectory, p.trajectory().unwrap());
            assert!((a.duration() - b.duration()).abs() < 1e-9 && (a.eval(1.0, 0) - b.eval(1.0, 0)).norm() < 1e-9);
        }
        let sep = fleet.separation.as_ref().unwrap();
        assert!((sep.closest().unwrap().distance - plan.separation.closest().unwrap().distance).abs() < 1e-9);
        assert!(sep.passed(), "clear of each other: {:?}", sep.violations);
        // The selected drone's plans show its new flight.
        let plans = app.world().resource::<Plans>();
        let shown = &plans.post.as_ref().unwrap().trajectory;
        assert!((shown.duration() - fleet.drones[1].flight.as_ref().unwrap().post.trajectory.duration()).abs() < 1e-12);
        assert_eq!(plans.status, PlanStatus::Done { seconds: 0.0 });
    }

    #[test]
    fn every_drone_is_planned_checked_and_kept_through_selection_and_undo() {
        let mut app = app();
        app.update();
        let fleet = app.world().resource::<Fleet>();
        assert_eq!(fleet.drones.len(), 3);
        assert!(
            fleet.complete(),
            "every drone planned: {:?}",
            fleet.drones.iter().map(|d| &d.failed).collect::<Vec<_>>()
        );
        let sep = fleet.separation.clone().expect("separation checked");
        assert!(sep.passed(), "the shipped show keeps its drones apart: {:?}", sep.violations);
        // The same flights as the show check plans (the layouts, the same routines).
        let doc = app.world().resource::<Doc>();
        for (i, d) in fleet.drones.iter().enumerate() {
            let r = doc.show.routine(i).unwrap();
            let f = d.flight.as_ref().unwrap();
            assert!(
                (f.post.trajectory.eval(0.0, 0) - nalgebra::Vector3::from(r.start.pos)).norm() < 1e-6,
                "drone {i} starts at its start"
            );
        }
        let before: Vec<_> = fleet.drones.iter().map(|d| d.flight.clone().unwrap()).collect();
        let closest = sep.closest().unwrap().distance;
        // Move the wing 1 m nearer the leader (an edit of a copy): only the wing is planned
        // again, and the check finds the pair too close (in the wall ride).
        {
            let mut doc = app.world_mut().resource_mut::<Doc>();
            let from = doc.show.drones[2].clone();
            let mut to = from.clone();
            to.copy.as_mut().unwrap().offset[1] += 1.0;
            doc.show_edit(ShowEdit::Set { index: 2, from: Box::new(from), to: Box::new(to) }, None);
        }
        app.update();
        let fleet = app.world().resource::<Fleet>();
        assert!(Arc::ptr_eq(fleet.drones[0].flight.as_ref().unwrap(), &before[0]), "the leader is kept");
        assert!(Arc::ptr_eq(fleet.drones[1].flight.as_ref().unwrap(), &before[1]), "the mirror is kept");
        assert!(!Arc::ptr_eq(fleet.drones[2].flight.as_ref().unwrap(), &before[2]), "the wing re-planned");
        let sep = fleet.separation.as_ref().unwrap();
        assert!(!sep.passed(), "3 m to the leader's right is too close: closest {:?}", sep.closest());
        let v = &sep.violations[0];
        assert!((v.closest.a, v.closest.b) == (0, 2), "the leader and the wing: {v:?}");
        // Undo: the earlier flights and the earlier separation, planning nothing.
        app.world_mut().resource_mut::<Doc>().undo();
        app.update();
        let fleet = app.world().resource::<Fleet>();
        for (d, b) in fleet.drones.iter().zip(&before) {
            assert!(Arc::ptr_eq(d.flight.as_ref().unwrap(), b));
        }
        assert_eq!(fleet.separation.as_ref().unwrap().closest().unwrap().distance, closest);
        // Selecting another drone plans nothing new for the fleet either.
        app.world_mut().resource_mut::<Doc>().select(1);
        app.update();
        let fleet = app.world().resource::<Fleet>();
        for (d, b) in fleet.drones.iter().zip(&before) {
            assert!(
                Arc::ptr_eq(d.flight.as_ref().unwrap(), b)
                    || d.flight.as_ref().unwrap().post.trajectory == b.post.trajectory
            );
        }
    }

    #[test]
    fn copies_are_added_detached_and_named_apart() {
        let library = Library::builtin().unwrap();
        let path = root().join("assets/shows/factory3.json");
        let mut show = Show::load(&path, &library).unwrap();
        let wing = new_copy(&show, 0, CopyKind::Offset, [0.0; 3]);
        assert_eq!(wing.name, "wing 2", "the shipped show has a wing already");
        assert_eq!(wing.copy.as_ref().unwrap().offset, [0.0, -7.0, 0.0], "beside the copy 4 m to the right");
        show.drones.push(wing);
        show.validate(&path, &library).unwrap();
        let echo = new_copy(&show, 0, CopyKind::Echo, [0.0; 3]);
        assert_eq!(echo.copy.as_ref().unwrap().delay, 2.0);
        // Detached, the copy flies what it flew as a copy.
        let i = show.drones.len() - 1;
        let before = show.routine(i).unwrap();
        let d = detached(&show, i).unwrap();
        assert!(d.copy.is_none());
        show.drones[i] = d;
        show.validate(&path, &library).unwrap();
        let after = show.routine(i).unwrap();
        assert_eq!((after.start, &after.primitives), (before.start, &before.primitives));
        assert!(detached(&show, 0).is_none(), "the leader has its own routine already");
    }
}
