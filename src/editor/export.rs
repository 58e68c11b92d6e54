//! File → Export… (Ctrl+E): the current trajectory written by one of [`crate::export`]'s
//! writers, through a bar under the menu like Save's — format, path (the ending follows the
//! format), and the questions: a trajectory that fails the export gate
//! ([`crate::plan::PostResult::gate`]: every limit, the clearance, the simulated flight within
//! 10° and 0.10 m) is written only after the designer confirms with what fails and where in
//! front of them; an existing file is replaced only after asking. Writes are atomic (an error
//! leaves any existing file as it was). Only a current, complete flight is exported: while
//! planning runs the bar says so and can wait for it; after a failed plan it says why. The
//! gate's simulation runs on its own thread, so the window keeps drawing. The last export
//! (format and path) is kept in the routine and the bar starts from it.
//!
//! A show of several drones is exported whole into a folder ("Show folder"): `show.skyc` with
//! every drone and its colour, and per drone its CSVs and JSON ([`crate::show::export`]). Every
//! drone's flight must be planned and current; each passes the gate on the same thread, the
//! separation is the fleet's, and a show that fails either is written only when confirmed.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, TryRecvError, channel};

use bevy_egui::egui;

use super::drones::Fleet;
use super::state::{Doc, PlanStatus, Plans};
use crate::export::gate::Gate;
use crate::export::{Format, Options};
use crate::optim::TrajectoryFile;
use crate::routine::ExportTarget;

/// A question waiting for the designer's answer.
#[derive(Debug, Clone)]
enum Question {
    /// The trajectory fails the gate: these lines say what and where.
    Gate(String),
    /// The file (or the CSV's sidecar) exists.
    Replace(PathBuf),
}

/// The trajectories being checked for export (one, or every drone's), off the frame.
struct Checking {
    revision: u64,
    /// (In a mutex: a resource is shared between threads, a receiver may not be.)
    answer: std::sync::Mutex<Receiver<Vec<(TrajectoryFile, Gate)>>>,
    /// For a show: its drones and what the separation check found wrong.
    show: Option<ShowPart>,
}

/// What a show's export needs beside the drones' flights.
#[derive(Clone)]
struct ShowPart {
    drones: Vec<(String, crate::show::Colour)>,
    limit: f64,
    /// The separation's violations, one line each (empty: passed).
    violations: Vec<String>,
}

/// Checked trajectories on their way to the files: what the designer has confirmed so far.
struct Pending {
    revision: u64,
    files: Vec<(TrajectoryFile, Gate)>,
    format: Format,
    path: PathBuf,
    show: Option<ShowPart>,
    gate_confirmed: bool,
    replace_confirmed: bool,
}

impl Pending {
    /// Whether every flight passes its gate and the drones keep apart.
    fn passed(&self) -> bool {
        self.files.iter().all(|(_, g)| g.passed()) && self.show.as_ref().is_none_or(|s| s.violations.is_empty())
    }

    /// What fails, by drone for a show.
    fn describe(&self) -> String {
        let Some(show) = &self.show else { return self.files.first().map(|(_, g)| g.describe()).unwrap_or_default() };
        let mut out: Vec<String> = Vec::new();
        for ((_, g), (name, _)) in self.files.iter().zip(&show.drones) {
            out.extend(g.describe().lines().filter(|l| !l.is_empty()).map(|l| format!("{name}: {l}")));
        }
        out.extend(show.violations.iter().cloned());
        out.join("\n")
    }
}

/// The export bar and its work.
#[derive(Default)]
pub struct ExportBar {
    /// Whether the bar is shown.
    pub open: bool,
    format: Option<Format>,
    /// The whole show into a folder (else the selected drone's flight into one file).
    folder: bool,
    path: String,
    /// What the bar says (an error, or what it is waiting for).
    pub note: Option<String>,
    /// Export as soon as the plan in progress is done.
    waiting: bool,
    checking: Option<Checking>,
    pending: Option<Pending>,
    question: Option<Question>,
    /// The last export's outcome, for the status line (cleared by the next edit of the bar).
    pub done: Option<String>,
}

/// What stands between the plans and an export, if anything.
fn not_ready(doc: &Doc, plans: &Plans) -> Option<(String, bool)> {
    if doc.routine.primitives.is_empty() {
        return Some(("the routine has no primitives: nothing to export".into(), false));
    }
    match &plans.status {
        PlanStatus::Failed(e) => {
            return Some((format!("the last plan failed ({e}): nothing flyable to export"), false));
        }
        PlanStatus::Cancelled => return Some(("planning was cancelled: plan again to export".into(), false)),
        _ => {}
    }
    let current = plans.revision == doc.revision;
    let running = matches!(plans.status, PlanStatus::Running { .. });
    if !current || running || plans.post.is_none() || plans.post_preview {
        return Some(("planning is under way: the flight is not complete yet".into(), true));
    }
    None
}

/// What stands between the fleet's flights and a show export, if anything.
fn show_not_ready(doc: &Doc, fleet: &Fleet) -> Option<(String, bool)> {
    let failed: Vec<String> = fleet
        .drones
        .iter()
        .zip(&doc.show.drones)
        .filter(|(f, _)| f.flight.is_none() && f.failed.is_some())
        .map(|(f, d)| format!("{} ({})", d.name, f.failed.as_deref().unwrap_or("")))
        .collect();
    if !failed.is_empty() {
        return Some((format!("not every drone has a flight: {}", failed.join("; ")), false));
    }
    if fleet.drones.len() != doc.show.drones.len() || !fleet.complete() {
        return Some(("the drones' flights are being planned".into(), true));
    }
    None
}

/// Where a document's exports go by default: its folder (else the working one) and a stem —
/// its file's, else `name` made file-safe, else `fallback`.
fn beside(doc: &Doc, name: &str, fallback: &str) -> (PathBuf, String) {
    let stem = doc.path.as_ref().and_then(|p| p.file_stem()).map_or_else(
        || if name.is_empty() { fallback.to_string() } else { name.replace(['/', ' '], "_") },
        |s| s.to_string_lossy().into_owned(),
    );
    let dir = doc
        .path
        .as_ref()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .or_else(|| std::env::current_dir().ok())
        .unwrap_or_default();
    (dir, stem)
}

/// The folder a show is exported to by default: beside the show file, named after it.
fn default_folder(doc: &Doc) -> PathBuf {
    let (dir, stem) = beside(doc, &doc.show.name, "show");
    dir.join(format!("{stem}_export"))
}

impl ExportBar {
    /// Opens the bar, starting from the show's last export (a folder, for a show of several
    /// drones) or the routine's, else beside the file, named after it.
    pub fn open(&mut self, doc: &Doc) {
        self.open = true;
        self.note = None;
        self.question = None;
        self.pending = None;
        self.waiting = false;
        self.folder = doc.show.drones.len() > 1;
        if self.folder {
            self.path = doc.show.export.clone().unwrap_or_else(|| default_folder(doc)).display().to_string();
        } else if let Some(last) = &doc.routine.export {
            self.format = Some(last.format);
            self.path = last.path.display().to_string();
        } else {
            // This document's own default (not a path typed for another one).
            let format = self.format.unwrap_or(Format::Skyc);
            self.format = Some(format);
            let (dir, stem) = beside(doc, &doc.routine.name, "routine");
            self.path = dir.join(format.file_name(&stem)).display().to_string();
        }
    }

    fn format(&self) -> Format {
        self.format.unwrap_or(Format::Skyc)
    }

    /// The path typed, checked: a file name with the format's ending in a folder that exists
    /// (for a show: a folder, new or existing, in a folder that exists).
    fn target(&self) -> Result<PathBuf, String> {
        let text = self.path.trim();
        if self.folder {
            if text.is_empty() {
                return Err("give the folder to write the show into".into());
            }
            let path = PathBuf::from(text);
            if path.exists() && !path.is_dir() {
                return Err(format!("{text}: a file; the show is written into a folder"));
            }
            let parent = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
            if !path.is_dir() && !parent.is_dir() {
                return Err(format!("{}: the folder does not exist", parent.display()));
            }
            return Ok(path);
        }
        let format = self.format();
        if text.is_empty() {
            return Err(format!("give the file to write, e.g. {}", format.file_name("show")));
        }
        let path = PathBuf::from(text);
        let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else {
            return Err(format!("{text}: not a file name"));
        };
        if text.ends_with('/') || path.is_dir() {
            return Err(format!("{text}: a folder; give a file name in it, e.g. {}", format.file_name("show")));
        }
        if !name.ends_with(&format!(".{}", format.extension())) {
            return Err(format!(
                "{name}: a {} file ends in .{} (e.g. {})",
                format.label(),
                format.extension(),
                format.file_name(&name)
            ));
        }
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            return Err(format!("{}: the folder does not exist", dir.display()));
        }
        Ok(path)
    }

    /// What stands between the plans and this export, if anything.
    fn not_ready(&self, doc: &Doc, plans: &Plans, fleet: &Fleet) -> Option<(String, bool)> {
        if self.folder { show_not_ready(doc, fleet) } else { not_ready(doc, plans) }
    }

    /// Starts an export of the current flight (or every drone's): refused with the reason,
    /// waited for, or its gate check started on its own thread.
    fn start(&mut self, doc: &Doc, plans: &Plans, fleet: &Fleet) {
        if self.checking.is_some() {
            return;
        }
        self.done = None;
        self.question = None;
        self.pending = None;
        if let Err(e) = self.target() {
            self.note = Some(e);
            return;
        }
        if let Some((why, can_wait)) = self.not_ready(doc, plans, fleet) {
            self.waiting = can_wait;
            self.note = Some(if can_wait { format!("{why}; the export waits for it") } else { why });
            return;
        }
        self.waiting = false;
        // Each flight with the seed of the routine it flies.
        let (flights, show): (Vec<(crate::plan::PostResult, u64)>, Option<ShowPart>) = if self.folder {
            let flights = fleet
                .drones
                .iter()
                .enumerate()
                .filter_map(|(i, d)| Some((d.flight.as_ref()?.post.clone(), doc.show.routine(i)?.seed)))
                .collect();
            let sep = fleet.separation.as_ref();
            let violations = sep
                .map(|s| {
                    s.violations
                        .iter()
                        .map(|v| {
                            format!(
                                "separation: {} {:.2} m against {:.2} m at t = {:.2} s",
                                super::drones::pair(&doc.show, v.closest.a, v.closest.b),
                                v.closest.distance,
                                s.limit,
                                v.closest.t
                            )
                        })
                        .collect()
                })
                .unwrap_or_default();
            let part = ShowPart {
                drones: doc.show.drones.iter().map(|d| (d.name.clone(), d.colour)).collect(),
                limit: crate::show::plan::separation_limit(&doc.show, &doc.world),
                violations,
            };
            (flights, Some(part))
        } else {
            let Some(post) = plans.post.clone() else { return };
            (vec![(post, doc.routine.seed)], None)
        };
        let (tx, rx) = channel();
        let spawned = std::thread::Builder::new().name("export gate".into()).spawn(move || {
            use rayon::prelude::*;
            let sim = crate::sim::SimSettings::default();
            let _ = tx.send(flights.par_iter().map(|(post, seed)| post.gate(Some(*seed), &sim)).collect());
        });
        match spawned {
            Ok(_) => {
                let what = if self.folder { "every drone's flight" } else { "the flight" };
                self.note = Some(format!("checking {what} (limits, clearance, simulated tracking)…"));
                self.checking = Some(Checking { revision: doc.revision, answer: std::sync::Mutex::new(rx), show });
            }
            Err(e) => self.note = Some(format!("could not start the check: {e}")),
        }
    }

    /// Moves the work on: a wait that can end, a check that has answered, a confirmed step.
    pub fn poll(&mut self, doc: &mut Doc, plans: &Plans, fleet: &Fleet) {
        if self.waiting && self.open && self.not_ready(doc, plans, fleet).is_none_or(|(_, wait)| !wait) {
            self.waiting = false;
            self.start(doc, plans, fleet);
        }
        if let Some(c) = &self.checking {
            let answer = match c.answer.lock() {
                Ok(rx) => rx.try_recv(),
                Err(_) => Err(TryRecvError::Disconnected),
            };
            match answer {
                Ok(files) => {
                    let revision = c.revision;
                    let show = c.show.clone();
                    self.checking = None;
                    if revision != doc.revision {
                        self.note = Some("the routine changed while its flight was checked: export again".into());
                        return;
                    }
                    let Ok(path) = self.target() else { return };
                    self.note = None;
                    self.pending = Some(Pending {
                        revision,
                        files,
                        format: self.format(),
                        path,
                        show,
                        gate_confirmed: false,
                        replace_confirmed: false,
                    });
                }
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) => {
                    self.checking = None;
                    self.note = Some("the flight check stopped without an answer".into());
                }
            }
        }
        self.advance(doc);
    }

    /// Asks what is still to ask about the pending export, or writes it.
    fn advance(&mut self, doc: &mut Doc) {
        let Some(p) = &mut self.pending else { return };
        if self.question.is_some() {
            return;
        }
        if p.revision != doc.revision {
            self.pending = None;
            self.note = Some("the routine changed: export again".into());
            return;
        }
        if !p.passed() && !p.gate_confirmed {
            self.question = Some(Question::Gate(p.describe()));
            return;
        }
        if let Some(show) = p.show.clone() {
            let stems = crate::show::export::stems(&show.drones.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>());
            let existing = crate::show::export::files(&p.path, &stems).into_iter().find(|f| f.exists());
            if let Some(f) = existing
                && !p.replace_confirmed
            {
                self.question = Some(Question::Replace(f));
                return;
            }
            let Some(p) = self.pending.take() else { return };
            let drones: Vec<crate::show::export::DroneExport> = p
                .files
                .iter()
                .zip(&show.drones)
                .map(|((file, _), (name, colour))| crate::show::export::DroneExport {
                    name: name.clone(),
                    colour: *colour,
                    file: file.clone(),
                })
                .collect();
            let title = if doc.show.name.is_empty() { doc.title() } else { doc.show.name.clone() };
            let forced = if p.passed() { "" } else { " — exported past the checks" };
            match crate::show::export::export_show(&drones, &title, show.limit, &p.path, &Options::default(), true) {
                Ok(w) => {
                    self.done = Some(format!(
                        "exported {} drones to {} ({} files: show.skyc, and each drone's CSVs and JSON){forced}",
                        drones.len(),
                        p.path.display(),
                        w.files.len()
                    ));
                    self.note = None;
                    self.open = false;
                    doc.show.export = Some(p.path);
                }
                Err(e) => self.note = Some(format!("could not export: {e}")),
            }
            return;
        }
        let sidecar = crate::export::state_csv::sidecar_path(&p.path);
        let exists = p.path.exists() || (p.format == Format::Csv && sidecar.exists());
        if exists && !p.replace_confirmed {
            self.question = Some(Question::Replace(p.path.clone()));
            return;
        }
        let Some(p) = self.pending.take() else { return };
        let Some((file, _)) = p.files.first() else { return };
        let origin = doc.title();
        match crate::export::export(file, &origin, p.format, &p.path, &Options::default(), exists) {
            Ok(summary) => {
                let forced = if p.passed() { String::new() } else { " — exported past the gate".to_string() };
                self.done = Some(format!(
                    "exported {} ({}, {} items){forced}",
                    p.path.display(),
                    p.format.label(),
                    summary.items
                ));
                self.note = None;
                self.open = false;
                doc.remember_export(ExportTarget { format: p.format, path: p.path });
            }
            Err(e) => self.note = Some(format!("could not export: {e}")),
        }
    }

    /// The bar (under the menu while open) with its questions.
    pub fn show(&mut self, root: &mut egui::Ui, doc: &mut Doc, plans: &Plans, fleet: &Fleet) {
        if !self.open {
            return;
        }
        let mut go = false;
        let mut close = false;
        let several = doc.show.drones.len() > 1;
        let title = if self.folder { "Export the show" } else { "Export the flight" };
        super::files::banner(root, title, |ui| {
            ui.horizontal(|ui| {
                let before = self.format();
                let was_folder = self.folder;
                const FOLDER: &str = "Show folder (show.skyc + each drone's CSVs and JSON)";
                let label = if self.folder { FOLDER.to_string() } else { before.label().to_string() };
                egui::ComboBox::from_id_salt("export format").selected_text(label).show_ui(ui, |ui| {
                    if several {
                        ui.selectable_value(&mut self.folder, true, FOLDER);
                    }
                    for f in Format::ALL {
                        if ui.selectable_label(!self.folder && before == f, f.label()).clicked() {
                            self.folder = false;
                            self.format = Some(f);
                        }
                    }
                });
                let after = self.format();
                if self.folder != was_folder {
                    // A folder for the show; a file of the chosen format for one drone.
                    self.path = if self.folder {
                        doc.show.export.clone().unwrap_or_else(|| default_folder(doc)).display().to_string()
                    } else {
                        let stem = doc.show.drones[doc.drone].name.replace(['/', ' '], "_");
                        default_folder(doc).with_file_name(after.file_name(&stem)).display().to_string()
                    };
                    self.note = None;
                } else if after != before && !self.folder {
                    // The ending follows the format.
                    let p = PathBuf::from(self.path.trim());
                    if let Some(name) = p.file_name().map(|n| n.to_string_lossy().into_owned()) {
                        self.path = p.with_file_name(after.file_name(&name)).display().to_string();
                    }
                    self.note = None;
                }
                let r = ui.add(
                    egui::TextEdit::singleline(&mut self.path)
                        .desired_width(460.0)
                        .hint_text(after.file_name("path/to/show")),
                );
                if r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter)) {
                    go = true;
                }
            });
            if let Some(n) = &self.note {
                ui.colored_label(egui::Color32::from_rgb(255, 190, 90), n);
            }
            match self.question.clone() {
                Some(Question::Gate(lines)) => {
                    let what =
                        if self.folder { "This show fails its checks:" } else { "This flight fails the export gate:" };
                    ui.colored_label(egui::Color32::from_rgb(255, 130, 110), what);
                    for l in lines.lines() {
                        ui.label(l);
                    }
                    ui.horizontal(|ui| {
                        if ui.button("Export anyway").clicked() {
                            self.question = None;
                            if let Some(p) = &mut self.pending {
                                p.gate_confirmed = true;
                            }
                        }
                        if ui.button("Don't export").clicked() {
                            self.question = None;
                            self.pending = None;
                        }
                    });
                }
                Some(Question::Replace(path)) => {
                    ui.colored_label(
                        egui::Color32::from_rgb(255, 190, 90),
                        format!("{} exists. Replace it?", path.display()),
                    );
                    ui.horizontal(|ui| {
                        if ui.button("Replace").clicked() {
                            self.question = None;
                            if let Some(p) = &mut self.pending {
                                p.replace_confirmed = true;
                            }
                        }
                        if ui.button("Keep it").clicked() {
                            self.question = None;
                            self.pending = None;
                        }
                    });
                }
                None => {
                    ui.horizontal(|ui| {
                        let busy = self.checking.is_some() || self.pending.is_some();
                        if self.waiting {
                            ui.spinner();
                            if ui.button("Stop waiting").clicked() {
                                self.waiting = false;
                                self.note = None;
                            }
                        } else if ui.add_enabled(!busy, egui::Button::new("Export")).clicked() {
                            go = true;
                        }
                        if ui.button("Close").clicked() {
                            close = true;
                        }
                    });
                }
            }
        });
        if go && self.question.is_none() {
            self.start(doc, plans, fleet);
        }
        if close {
            self.open = false;
            self.waiting = false;
            self.pending = None;
            self.question = None;
            self.note = None;
        }
        self.poll(doc, plans, fleet);
    }
}

#[cfg(test)]
pub(crate) mod tests {
    //! The export bar driven as a designer would (egui_kittest: widgets found by their labels),
    //! on a real planned flight; the files checked after.
    use std::sync::{Arc, OnceLock};

    use egui_kittest::Harness;
    use egui_kittest::kittest::Queryable;

    use super::*;
    use crate::flight::Quadrotor;
    use crate::maneuver::Library;
    use crate::plan::PostResult;
    use crate::routine::{Primitive, Routine};
    use crate::world::World;

    struct State {
        doc: Doc,
        plans: Plans,
        bar: ExportBar,
        fleet: Fleet,
    }

    fn root() -> &'static Path {
        Path::new(env!("CARGO_MANIFEST_DIR"))
    }

    fn routine(world: &World) -> Routine {
        let mut r = Routine::new("room", world);
        r.name = "loop".into();
        r.start.pos = [1.0, 0.0, 1.2];
        r.primitives.push(Primitive::new([6.0, 0.3, 1.2], "power_loop"));
        r
    }

    /// One power loop in the room, planned as the editor's optimizer layouts plan it (once per
    /// test run).
    pub(crate) fn planned() -> &'static (Arc<World>, PostResult) {
        static PLANNED: OnceLock<(Arc<World>, PostResult)> = OnceLock::new();
        PLANNED.get_or_init(|| {
            use crate::plan::preview::{PreviewSettings, frames, plan_primitives, post_process_frames};
            let world = World::load(&root().join("scenes/room.json")).unwrap();
            let library = Library::load(&root().join("assets/maneuvers")).unwrap();
            let quad = Quadrotor::default();
            let r = routine(&world);
            let settings = PreviewSettings::default();
            let stop = std::sync::atomic::AtomicBool::new(false);
            let plans =
                plan_primitives(&r, Vec::new(), &library, &world, &quad, &settings, &stop, &mut |_, _| {}).unwrap();
            let f = frames(&plans, &quad, &r, &world.scene.name).unwrap();
            let post = post_process_frames(&f, &world, &quad, &settings).unwrap();
            assert!(post.report.passed, "{:?}", post.report.failures);
            (Arc::new(world), post)
        })
    }

    /// The document with its flight planned and current, and the bar open on `path`.
    fn state(path: &Path, post: PostResult) -> State {
        let (world, _) = planned();
        let library = Library::load(&root().join("assets/maneuvers")).unwrap();
        let doc = Doc::new(routine(world), None, world.clone(), Arc::new(library), Quadrotor::default());
        let plans = Plans {
            post: Some(post),
            revision: doc.revision,
            status: PlanStatus::Done { seconds: 1.0 },
            ..Plans::default()
        };
        let mut bar = ExportBar::default();
        bar.open(&doc);
        bar.format = Some(Format::from_path(path));
        bar.path = path.display().to_string();
        State { doc, plans, bar, fleet: Fleet::default() }
    }

    fn harness(st: State) -> Harness<'static, State> {
        Harness::builder()
            .with_size(egui::vec2(1000.0, 500.0))
            .build_ui_state(|ui, st: &mut State| st.bar.show(ui, &mut st.doc, &st.plans, &st.fleet), st)
    }

    /// Steps the frames until the gate's thread has answered.
    fn settle(h: &mut Harness<'_, State>) {
        for _ in 0..2000 {
            h.step();
            if h.state().bar.checking.is_none() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        h.run_steps(3);
    }

    impl Format {
        fn from_path(p: &Path) -> Format {
            let name = p.file_name().unwrap().to_string_lossy();
            *Format::ALL
                .iter()
                .filter(|f| name.ends_with(&format!(".{}", f.extension())))
                .max_by_key(|f| f.extension().len())
                .unwrap_or(&Format::Skyc)
        }
    }

    #[test]
    fn a_flyable_flight_is_written_without_a_question_and_remembered() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("loop.skyc");
        let mut h = harness(state(&out, planned().1.clone()));
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        assert!(h.query_by_label_contains("fails the export gate").is_none());
        assert!(h.query_by_label_contains("Replace it?").is_none());
        let bytes = std::fs::read(&out).expect("written");
        assert!(bytes.starts_with(b"PK"), "a zip archive");
        let st = h.state();
        assert!(!st.bar.open, "the bar closes");
        assert!(st.bar.done.as_deref().is_some_and(|d| d.contains("loop.skyc")), "{:?}", st.bar.done);
        assert_eq!(st.doc.routine.export, Some(ExportTarget { format: Format::Skyc, path: out.clone() }));
        // Opened again, the bar starts from the last export.
        let st = h.state_mut();
        st.bar.path.clear();
        st.bar.open(&st.doc);
        assert_eq!(st.bar.path, out.display().to_string());
        // The same flight's CSV: exactly what the CLI's writer makes of the same trajectory file.
        let csv = dir.path().join("loop.csv");
        st.bar.format = Some(Format::Csv);
        st.bar.path = csv.display().to_string();
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        let direct = dir.path().join("direct.csv");
        let file = planned().1.trajectory_file(Some(h.state().doc.routine.seed));
        crate::export::export(&file, "test", Format::Csv, &direct, &Options::default(), false).unwrap();
        assert_eq!(std::fs::read(&csv).unwrap(), std::fs::read(&direct).unwrap());
    }

    #[test]
    fn a_flight_that_fails_the_gate_asks_and_names_what_fails() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("loop.cf.csv");
        let mut post = planned().1.clone();
        // The same flight judged for a slower vehicle: the speed fails.
        post.vehicle.v_max = post.report.whole.max_speed / 2.0;
        let mut h = harness(state(&out, post));
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label("This flight fails the export gate:");
        h.get_by_label_contains("speed: ");
        h.get_by_label_contains("(primitive 1)");
        assert!(!out.exists(), "nothing written before the answer");
        h.get_by_label("Don't export").click();
        h.run_steps(3);
        assert!(!out.exists());
        // Asked again and confirmed: written, and the status says it went past the gate.
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label("Export anyway").click();
        h.run_steps(3);
        assert!(std::fs::read_to_string(&out).unwrap().starts_with("Duration,"));
        assert!(h.state().bar.done.as_deref().is_some_and(|d| d.contains("past the gate")));
    }

    #[test]
    fn an_existing_file_is_replaced_only_when_the_designer_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("loop.traj.json");
        std::fs::write(&out, "previous").unwrap();
        let mut h = harness(state(&out, planned().1.clone()));
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label_contains("exists. Replace it?");
        h.get_by_label("Keep it").click();
        h.run_steps(3);
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label("Replace").click();
        h.run_steps(3);
        let back: TrajectoryFile = crate::io::read_json(&out).unwrap();
        assert_eq!(back.trajectory, planned().1.trajectory);
    }

    #[test]
    fn bad_paths_are_refused_in_the_bar_and_nothing_is_touched() {
        let dir = tempfile::tempdir().unwrap();
        let existing = dir.path().join("keep.skyc");
        std::fs::write(&existing, "previous").unwrap();
        let mut h = harness(state(&existing, planned().1.clone()));
        let cases = [
            (dir.path().join("no/such/folder/show.skyc"), "the folder does not exist"),
            (dir.path().join("show"), "ends in .skyc"),
            (dir.path().join("show.csv"), "ends in .skyc"),
            (dir.path().to_path_buf(), "a folder"),
        ];
        for (path, says) in cases {
            h.state_mut().bar.format = Some(Format::Skyc);
            h.state_mut().bar.path = path.display().to_string();
            h.run();
            h.get_by_label("Export").click();
            settle(&mut h);
            h.get_by_label_contains(says);
            assert!(h.state().bar.open && h.state().bar.done.is_none());
        }
        // A folder that cannot be written (not for root, who may write anywhere).
        let locked = dir.path().join("locked");
        std::fs::create_dir(&locked).unwrap();
        let mut perms = std::fs::metadata(&locked).unwrap().permissions();
        std::os::unix::fs::PermissionsExt::set_mode(&mut perms, 0o555);
        std::fs::set_permissions(&locked, perms).unwrap();
        if std::fs::write(locked.join("probe"), "x").is_err() {
            h.state_mut().bar.path = locked.join("show.skyc").display().to_string();
            h.get_by_label("Export").click();
            settle(&mut h);
            h.get_by_label_contains("could not export");
        }
        assert_eq!(std::fs::read_to_string(&existing).unwrap(), "previous");
        assert_eq!(h.state().doc.routine.export, None);
        // A full disk part-way through the write: the bar says so, the file being replaced is
        // as it was, no partial or temporary file is left, and the document is unchanged.
        let names = || {
            let mut v: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
            v.sort();
            v
        };
        let before = names();
        let routine = h.state().doc.routine.clone();
        crate::io::DISK_ROOM.set(Some(1000));
        h.state_mut().bar.path = existing.display().to_string();
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label("Replace").click();
        settle(&mut h);
        crate::io::DISK_ROOM.set(None);
        h.get_by_label_contains("No space left on device");
        h.get_by_label_contains("keep.skyc");
        assert_eq!(std::fs::read_to_string(&existing).unwrap(), "previous");
        assert_eq!(before, names(), "nothing left behind");
        assert_eq!(h.state().doc.routine, routine);
        assert!(h.state().bar.open && h.state().bar.done.is_none());
    }

    #[test]
    fn while_planning_the_bar_says_so_and_exports_when_the_plan_is_done() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("later.skyc");
        let mut st = state(&out, planned().1.clone());
        let done = std::mem::take(&mut st.plans);
        st.plans.status = PlanStatus::Running { primitive: Some(0), since: 0.0, step: None };
        st.plans.revision = st.doc.revision;
        let mut h = harness(st);
        h.run_steps(2);
        h.get_by_label("Export").click();
        h.run_steps(2);
        h.get_by_label_contains("planning is under way");
        assert!(!out.exists());
        // The plan lands: the export goes on by itself.
        h.state_mut().plans = done;
        h.run_steps(2);
        settle(&mut h);
        assert!(out.exists(), "{:?}", h.state().bar.note);
        // A failed plan: refused with the planner's reason.
        h.state_mut().plans.status = PlanStatus::Failed("frame 3 hits the wall".into());
        let st = h.state_mut();
        st.bar.open(&st.doc);
        h.run();
        h.get_by_label("Export").click();
        h.run_steps(2);
        h.get_by_label_contains("the last plan failed (frame 3 hits the wall)");
    }

    /// A two-drone show in the room: the loop, and a copy of it `offset` (m) to its side, both
    /// planned (the copy in its own place, as the fleet plans it); the bar open on `dir`.
    fn show_state(dir: &Path, offset: f64) -> State {
        use super::super::drones::{DroneFlight, DroneState};
        use crate::show::{Copy, Drone, Show};
        let (world, post) = planned();
        let library = Library::load(&root().join("assets/maneuvers")).unwrap();
        let mut show = Show::from_routine(routine(world));
        show.drones.push(Drone {
            name: "wing".into(),
            colour: crate::show::Colour([255, 0, 128]),
            routine: None,
            copy: Some(Copy { of: "drone 1".into(), offset: [0.0, offset, 0.0], mirror: None, delay: 0.0 }),
        });
        let doc = Doc::with_show(show, None, world.clone(), Arc::new(library), Quadrotor::default());
        let stop = std::sync::atomic::AtomicBool::new(false);
        let wing = crate::show::plan::plan_drone(
            "wing",
            doc.show.routine(1).unwrap(),
            &doc.library,
            world,
            &doc.quad,
            &crate::plan::preview::PreviewSettings::default(),
            &stop,
        )
        .result
        .unwrap();
        let mut fleet = Fleet::default();
        for p in [post.clone(), wing] {
            let flown = crate::plan::live::sample_flown(&p, world);
            fleet.drones.push(DroneState {
                key: String::new(),
                flight: Some(Arc::new(DroneFlight { post: p, flown })),
                ..DroneState::default()
            });
        }
        let flights: Vec<_> = fleet.drones.iter().map(|d| d.flight.as_ref().map(|f| &f.post.trajectory)).collect();
        let limit = crate::show::plan::separation_limit(&doc.show, world);
        fleet.separation = Some(crate::show::plan::check_separation(&flights, limit, 0.01));
        let mut bar = ExportBar::default();
        bar.open(&doc);
        assert!(bar.folder, "a show of several drones exports into a folder");
        bar.path = dir.join("show").display().to_string();
        State { doc, plans: Plans::default(), bar, fleet }
    }

    #[test]
    fn a_show_is_exported_whole_into_its_folder_and_remembered() {
        let dir = tempfile::tempdir().unwrap();
        let mut h = harness(show_state(dir.path(), -1.8));
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        let fails = h.state().bar.pending.as_ref().map(Pending::describe);
        assert!(h.query_by_label_contains("fails its checks").is_none(), "{fails:?}");
        let out = dir.path().join("show");
        let skyc = std::fs::read(out.join("show.skyc")).unwrap();
        assert_eq!(&skyc[..2], b"PK", "a zip archive");
        for stem in ["drone_1", "wing"] {
            for end in ["traj.json", "csv", "meta.json", "cf.csv"] {
                assert!(out.join(format!("{stem}.{end}")).is_file(), "{stem}.{end} written");
            }
        }
        let back: TrajectoryFile = crate::io::read_json(&out.join("wing.traj.json")).unwrap();
        assert_eq!(back.trajectory, h.state().fleet.drones[1].flight.as_ref().unwrap().post.trajectory);
        assert_eq!(h.state().doc.show.export.as_deref(), Some(out.as_path()), "the folder is remembered");
        assert!(h.state().bar.done.as_deref().is_some_and(|d| d.contains("exported 2 drones")));
        // Again: the files exist, so it asks before replacing them.
        let st = h.state_mut();
        st.bar.open(&st.doc);
        assert_eq!(st.bar.path, out.display().to_string(), "the bar starts from the last export");
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label_contains("exists. Replace it?");
        h.get_by_label("Keep it").click();
        h.run_steps(2);
        assert_eq!(std::fs::read(out.join("show.skyc")).unwrap(), skyc);
    }

    #[test]
    fn a_show_whose_drones_come_too_close_asks_and_says_which_and_when() {
        let dir = tempfile::tempdir().unwrap();
        let mut h = harness(show_state(dir.path(), -0.8));
        h.run();
        h.get_by_label("Export").click();
        settle(&mut h);
        h.get_by_label("This show fails its checks:");
        h.get_by_label_contains("separation: drone 1–wing 0.80 m against 1.50 m");
        h.get_by_label("Don't export").click();
        h.run_steps(2);
        assert!(!dir.path().join("show").exists(), "nothing written");
        // A drone without a flight: refused, naming it and why.
        h.state_mut().fleet.drones[1] = super::super::drones::DroneState {
            key: String::new(),
            flight: None,
            failed: Some("frame 3 hits the wall".into()),
            clear: false,
        };
        h.get_by_label("Export").click();
        h.run_steps(2);
        h.get_by_label_contains("not every drone has a flight: wing (frame 3 hits the wall)");
    }
}
