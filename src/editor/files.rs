//! New / open / save / save as through an in-app path window (a path field and the folder's
//! routine files) with the native dialog behind its "Browse…" (rfd's async dialogs on the IO
//! task pool, polled each frame: nothing blocks the frame), File → Export… ([`super::export`]), recent files, an unsaved-changes guard on
//! new, open and quit, and an autosave to a recovery file that is offered back after a crash.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy::prelude::*;
use bevy::tasks::{IoTaskPool, Task, futures::check_ready};
use bevy_egui::egui;

use super::state::Doc;
use crate::io::write_json;
use crate::routine::Routine;
use crate::show::Show;
use crate::world::World;

/// What the user asked for.
#[derive(Debug, Clone, PartialEq)]
pub enum FileAction {
    /// A new routine in the current venue.
    New,
    /// Pick a routine to open.
    Open,
    /// Open this routine.
    OpenPath(PathBuf),
    /// Save (as, if never saved).
    Save,
    /// Pick where to save.
    SaveAs,
    /// Open the export bar.
    Export,
    /// Leave.
    Quit,
}

/// Pending file work.
#[derive(Resource, Default)]
pub struct FileRequest {
    /// Asked for, not yet done.
    pending: Option<FileAction>,
    /// An action waiting for the unsaved-changes answer.
    guard: Option<FileAction>,
    /// A dialog in flight and what its answer is for.
    dialog: Option<(FileAction, Task<Option<PathBuf>>)>,
    /// Recently used routine files, newest first.
    pub recent: Vec<PathBuf>,
    /// A recovery file found at start, offered back.
    pub recovery: Option<PathBuf>,
    /// What was set aside at start (an unreadable recent list or recovery file), to tell.
    pub note: Option<String>,
    /// Quit when this frame's work is done.
    pub quit: bool,
    /// Seconds since the last autosave.
    since_autosave: f64,
    /// Revision last autosaved.
    autosaved: u64,
    /// The open / save-as window: the action and the path typed so far.
    prompt: Option<(FileAction, String)>,
    /// The routine files of the folder the prompt last showed, and that folder.
    listing: Option<(PathBuf, Vec<PathBuf>)>,
    /// File → Export….
    pub export: super::export::ExportBar,
}

/// Where aerodm keeps its own files ([`crate::io::user_dir`]: `~/.config/aerodm` on Linux).
pub fn config_dir() -> Option<PathBuf> {
    crate::io::user_dir(crate::io::UserDir::Config)
}

fn recovery_path() -> Option<PathBuf> {
    config_dir().map(|d| d.join("recovery.aerodm.json"))
}

fn recent_path() -> Option<PathBuf> {
    config_dir().map(|d| d.join("recent.json"))
}

impl FileRequest {
    /// Loads the recent list and looks for a recovery file. Either, if unreadable (torn by a
    /// crash of another program, edited by hand), is set aside with a note and started afresh:
    /// aerodm's own state never stops it from starting.
    pub fn load() -> Self {
        Self::load_from(recent_path(), recovery_path())
    }

    /// [`FileRequest::load`] from these files (the recent list, the recovery copy).
    fn load_from(recent: Option<PathBuf>, recovery: Option<PathBuf>) -> Self {
        let s = crate::routine::SessionFiles::read(recent, recovery);
        let note = (!s.notes.is_empty()).then(|| s.notes.join("\n"));
        FileRequest { recent: s.recent, recovery: s.recovery, note, ..default() }
    }

    /// Queues an action.
    pub fn request(&mut self, a: FileAction) {
        self.pending = Some(a);
    }

    fn remember(&mut self, p: &Path) {
        let p = p.to_path_buf();
        self.recent.retain(|q| q != &p);
        self.recent.insert(0, p);
        self.recent.truncate(10);
        if let (Some(path), Some(dir)) = (recent_path(), config_dir()) {
            let _ = std::fs::create_dir_all(dir);
            let _ = write_json(&path, &self.recent, true);
        }
    }

    /// The open / save-as window: a path field (Enter confirms), the routine files of its
    /// folder to pick from, and the system's own file dialog behind "Browse…" (which needs a
    /// desktop portal, so it is not the only way).
    fn show_prompt(&mut self, root: &mut egui::Ui, doc: &mut Doc) {
        let Some((action, mut text)) = self.prompt.clone() else { return };
        let opening = action == FileAction::Open;
        let (mut confirm, mut cancel, mut browse) = (false, false, false);
        let listing = &mut self.listing;
        banner(root, if opening { "Open routine" } else { "Save routine as" }, |ui| {
            let r =
                ui.add(egui::TextEdit::singleline(&mut text).desired_width(420.0).hint_text("path/to/routine.json"));
            if r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter)) {
                confirm = true;
            }
            let typed_buf = PathBuf::from(text.trim());
            let typed = typed_buf.as_path();
            let dir = if typed.is_dir() {
                typed.to_path_buf()
            } else {
                typed.parent().filter(|d| !d.as_os_str().is_empty()).map_or(PathBuf::from("."), Path::to_path_buf)
            };
            // The folder is read when it changes, not every frame.
            if listing.as_ref().is_none_or(|(d, _)| *d != dir) {
                let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
                    .map(|rd| {
                        rd.filter_map(|e| e.ok().map(|e| e.path()))
                            .filter(|p| p.extension().is_some_and(|x| x == "json"))
                            .collect()
                    })
                    .unwrap_or_default();
                found.sort();
                *listing = Some((dir.clone(), found));
            }
            let files = listing.as_ref().map_or(&[][..], |(_, f)| f.as_slice());
            if !files.is_empty() {
                ui.label(format!("Routine files in {}:", dir.display()));
                egui::ScrollArea::vertical().max_height(160.0).show(ui, |ui| {
                    for f in files.iter().take(200) {
                        let name = f.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
                        if ui.selectable_label(Path::new(text.trim()) == f.as_path(), name).clicked() {
                            text = f.display().to_string();
                        }
                    }
                });
            }
            if !opening && typed.is_file() {
                ui.colored_label(egui::Color32::from_rgb(255, 190, 90), "exists: saving replaces it");
            }
            ui.horizontal(|ui| {
                confirm |= ui.button(if opening { "Open" } else { "Save" }).clicked();
                browse = ui.button("Browse…").clicked();
                cancel = ui.button("Cancel").clicked();
            });
        });
        self.prompt = Some((action.clone(), text.clone()));
        let path = PathBuf::from(text.trim());
        if cancel {
            self.prompt = None;
        } else if browse {
            self.prompt = None;
            self.dialog =
                Some((action.clone(), spawn_dialog(!opening, doc.path.clone().or_else(|| Some(path.clone())))));
        } else if confirm && !path.as_os_str().is_empty() && !path.is_dir() {
            self.prompt = None;
            self.answer(action, path, doc);
        }
    }

    /// Acts on a path chosen for an open or save-as.
    fn answer(&mut self, action: FileAction, path: PathBuf, doc: &mut Doc) {
        match action {
            FileAction::Open => self.run(FileAction::OpenPath(path), doc, true),
            _ => {
                let before = doc.path.replace(path.clone());
                if !save(doc, self) {
                    // Keep the question open with the path, to correct it.
                    doc.path = before;
                    self.prompt = Some((action, path.display().to_string()));
                }
            }
        }
    }

    fn ask_path(&mut self, action: FileAction, doc: &Doc) {
        let cwd = std::env::current_dir().unwrap_or_default();
        let text = match (&action, &doc.path) {
            (FileAction::Open, Some(p)) => p.parent().map_or(String::new(), |d| format!("{}/", d.display())),
            (FileAction::Open, None) => format!("{}/", cwd.display()),
            (_, Some(p)) => p.display().to_string(),
            (_, None) => cwd.join("routine.json").display().to_string(),
        };
        self.prompt = Some((action, text));
        // Read the folder afresh each time the bar opens.
        self.listing = None;
    }

    /// The questions to the designer, each a bar under the menu (the open / save-as path, the
    /// unsaved-changes guard, the recovery offer): bars, not floating windows, so they take
    /// the pointer whatever the frame rate.
    pub fn show_dialogs(
        &mut self,
        root: &mut egui::Ui,
        doc: &mut Doc,
        plans: &super::state::Plans,
        fleet: &super::drones::Fleet,
    ) {
        self.show_prompt(root, doc);
        self.export.show(root, doc, plans, fleet);
        if let Some(action) = self.guard.clone() {
            banner(root, "Unsaved changes", |ui| {
                ui.label(format!("{} has changes that are not saved.", doc.title()));
                ui.horizontal(|ui| {
                    if ui.button("Save").clicked() {
                        self.guard = None;
                        if save(doc, self) {
                            self.run(action.clone(), doc, true);
                        }
                    }
                    if ui.button("Discard").clicked() {
                        self.guard = None;
                        self.run(action.clone(), doc, true);
                    }
                    if ui.button("Cancel").clicked() {
                        self.guard = None;
                    }
                });
            });
        }
        if let Some(rec) = self.recovery.clone() {
            banner(root, "Recover unsaved work?", |ui| {
                ui.label("aerodm did not close normally last time; a recovery copy of the open routine was kept.");
                ui.horizontal(|ui| {
                    if ui.button("Recover").clicked() {
                        self.recovery = None;
                        match Show::load(&rec, &doc.library) {
                            Ok(show) => {
                                let world = doc.world.clone();
                                doc.replace_show(show, None, world);
                            }
                            Err(e) => doc.message = Some(format!("could not recover: {e}")),
                        }
                    }
                    if ui.button("Discard").clicked() {
                        self.recovery = None;
                        let _ = std::fs::remove_file(&rec);
                    }
                });
            });
        }
    }

    /// Does (or guards, or starts the dialog of) an action.
    fn run(&mut self, action: FileAction, doc: &mut Doc, confirmed: bool) {
        let needs_guard =
            matches!(action, FileAction::New | FileAction::Open | FileAction::OpenPath(_) | FileAction::Quit);
        if needs_guard && doc.history.dirty() && !confirmed {
            self.guard = Some(action);
            return;
        }
        match action {
            FileAction::New => {
                let r = Routine::new(&doc.routine.scene, &doc.world);
                let world = doc.world.clone();
                doc.replace(r, None, world);
            }
            FileAction::Open | FileAction::SaveAs => self.ask_path(action, doc),
            FileAction::OpenPath(p) => match open(&p, doc) {
                Ok(()) => self.remember(&p),
                Err(e) => doc.message = Some(e),
            },
            FileAction::Save => {
                save(doc, self);
            }
            FileAction::Export => self.export.open(doc),
            FileAction::Quit => {
                if let Some(p) = recovery_path() {
                    let _ = std::fs::remove_file(p);
                }
                self.quit = true;
            }
        }
    }
}

/// A bar under the menu with a title and its content.
pub fn banner(root: &mut egui::Ui, title: &str, add: impl FnOnce(&mut egui::Ui)) {
    egui::Panel::top(egui::Id::new(("banner", title))).show(root, |ui| {
        ui.add_space(4.0);
        ui.label(egui::RichText::new(title).strong());
        add(ui);
        ui.add_space(4.0);
    });
}

fn spawn_dialog(save: bool, current: Option<PathBuf>) -> Task<Option<PathBuf>> {
    IoTaskPool::get().spawn(async move {
        let mut d = rfd::AsyncFileDialog::new().add_filter("aerodm routine", &["json"]);
        if let Some(dir) = current.as_ref().and_then(|p| p.parent()) {
            d = d.set_directory(dir);
        }
        if save {
            d = d.set_file_name(
                current
                    .as_ref()
                    .and_then(|p| p.file_name())
                    .map_or("routine.json".to_string(), |n| n.to_string_lossy().into_owned()),
            );
            d.save_file().await.map(|h| h.path().to_path_buf())
        } else {
            d.pick_file().await.map(|h| h.path().to_path_buf())
        }
    })
}

/// The venue of a routine read from `path`, and what the designer must be told about it. A
/// venue that cannot be loaded never keeps the routine from opening: an obstacle whose mesh is
/// missing is left out, and a missing or broken scene file is replaced by an empty venue
/// around the routine (its `scene` field is kept, so saving loses nothing).
pub fn load_venue(routine: &Routine, path: &Path) -> (Arc<World>, Option<String>) {
    let scene = routine.scene_path(path.parent().unwrap_or(Path::new(".")));
    match World::load_lenient(&scene) {
        Ok(w) if w.warnings.is_empty() => (Arc::new(w), None),
        Ok(w) => {
            let msg = format!("{}: venue `{}`:\n{}", path.display(), routine.scene, w.warnings.join("\n"));
            (Arc::new(w), Some(msg))
        }
        Err(e) => {
            let mut points = vec![routine.start.pos];
            points.extend(routine.primitives.iter().map(|p| p.target));
            let msg = format!(
                "{}: `scene`: {e}\nThe routine is shown in an empty venue; its targets are not checked against obstacles until the venue loads.",
                path.display()
            );
            (Arc::new(World::empty_around(&routine.scene, &points)), Some(msg))
        }
    }
}

/// Opens a show or a routine (a one-drone show) and its venue. A file that cannot be read
/// leaves the document as it was (the error says why); a venue that cannot be loaded is
/// reported ([`load_venue`]).
pub fn open(path: &Path, doc: &mut Doc) -> Result<(), String> {
    let show = Show::load(path, &doc.library).map_err(|e| e.to_string())?;
    let r = show.routine(0).ok_or_else(|| format!("{}: no drone with a routine", path.display()))?;
    let scene = r.scene_path(path.parent().unwrap_or(Path::new(".")));
    let (world, message) = if scene == r.scene_path(Path::new("."))
        && doc.world.scene.name == r.scene
        && !doc.world.scene.obstacles.is_empty()
    {
        (doc.world.clone(), None)
    } else {
        load_venue(&r, path)
    };
    doc.replace_show(show, Some(path.to_path_buf()), world);
    doc.message = message;
    Ok(())
}

/// Saves to the document's path (asks for one first if it has none); true if saved.
fn save(doc: &mut Doc, files: &mut FileRequest) -> bool {
    let Some(path) = doc.path.clone() else {
        files.ask_path(FileAction::SaveAs, doc);
        return false;
    };
    match doc.show.save(&path, true) {
        Ok(()) => {
            doc.history.mark_saved();
            files.remember(&path);
            if let Some(p) = recovery_path() {
                let _ = std::fs::remove_file(p);
            }
            true
        }
        Err(e) => {
            doc.message = Some(format!("could not save: {e}"));
            false
        }
    }
}

/// Runs queued actions, polls dialogs, autosaves, and quits when asked.
pub fn file_system(
    mut files: ResMut<FileRequest>,
    mut doc: ResMut<Doc>,
    time: Res<Time>,
    mut exit: MessageWriter<AppExit>,
) {
    if let Some(note) = files.note.take() {
        doc.message = Some(note);
    }
    if let Some(a) = files.pending.take() {
        files.run(a, &mut doc, false);
    }
    if let Some((action, task)) = &mut files.dialog
        && let Some(answer) = check_ready(task)
    {
        let action = action.clone();
        files.dialog = None;
        if let Some(path) = answer {
            files.answer(action, path, &mut doc);
        }
    }
    files.since_autosave += time.delta_secs_f64();
    if files.since_autosave > 20.0 && doc.history.dirty() && files.autosaved != doc.revision {
        files.since_autosave = 0.0;
        files.autosaved = doc.revision;
        if let (Some(p), Some(dir)) = (recovery_path(), config_dir()) {
            let _ = std::fs::create_dir_all(dir);
            let _ = doc.show.save(&p, true);
        }
    }
    if files.quit {
        exit.write(AppExit::Success);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::Quadrotor;
    use crate::maneuver::Library;

    fn doc() -> Doc {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let world = World::load(&root.join("scenes/room.json")).unwrap();
        let library = Library::load(&root.join("assets/maneuvers")).unwrap();
        let mut r = Routine::new("room", &world);
        r.name = "mine".into();
        r.primitives.push(crate::routine::Primitive::new([5.0, 0.0, 1.5], "barrel_roll"));
        Doc::new(r, None, Arc::new(world), Arc::new(library), Quadrotor::default())
    }

    #[test]
    fn a_show_is_edited_undone_saved_and_opened_whole_and_a_routine_stays_a_routine() {
        use crate::show::edit::ShowEdit;
        use crate::show::{Colour, Copy, Drone};
        let dir = tempfile::tempdir().unwrap();
        let mut d = doc();
        // A one-drone show saves as the routine file it is.
        let single = dir.path().join("single.json");
        d.path = Some(single.clone());
        assert!(save(&mut d, &mut FileRequest::default()));
        let text = std::fs::read_to_string(&single).unwrap();
        assert!(text.contains("\"aerodm.routine\"") && !text.contains("drones"), "{text}");
        // A mirrored copy: planned from its own routine, edits of it refused, the leader's
        // edits carried to it, all one history.
        let wing = Drone {
            name: "wing".into(),
            colour: Colour::palette(1),
            routine: None,
            copy: Some(Copy { of: "drone 1".into(), offset: [0.0, 0.0, 0.5], mirror: None, delay: 1.0 }),
        };
        d.show_edit(ShowEdit::Insert { index: 1, drone: wing }, None);
        d.select(1);
        assert_eq!(d.routine.primitives[0].target, [5.0, 0.0, 2.0]);
        assert_eq!(d.routine.start.delay, 1.0);
        let before = d.show.clone();
        d.edit(crate::routine::Edit::SetHold { index: 0, from: 0.0, to: 1.0 }, None);
        assert!(d.message.take().unwrap().contains("is a copy of"));
        assert_eq!(d.show, before);
        d.select(0);
        d.edit(crate::routine::Edit::SetTarget { index: 0, from: [5.0, 0.0, 1.5], to: [6.0, 0.0, 1.5] }, None);
        assert_eq!(d.show.routine(1).unwrap().primitives[0].target, [6.0, 0.0, 2.0]);
        d.undo();
        assert_eq!(d.show, before);
        d.redo();
        // Saved as a show and opened again whole.
        let path = dir.path().join("show.json");
        d.path = Some(path.clone());
        assert!(save(&mut d, &mut FileRequest::default()));
        assert!(!d.history.dirty());
        let saved = d.show.clone();
        let mut e = doc();
        open(&path, &mut e).unwrap();
        assert_eq!(e.show, saved);
        assert_eq!(e.drone, 0);
        assert!(std::fs::read_to_string(&path).unwrap().contains("\"aerodm.show\""));
    }

    #[test]
    fn an_unreadable_recent_list_or_recovery_copy_is_set_aside_with_a_note() {
        let dir = tempfile::tempdir().unwrap();
        let (recent, recovery) = (dir.path().join("recent.json"), dir.path().join("recovery.aerodm.json"));
        // Torn mid-write by another program, and a recovery copy that is not a routine.
        std::fs::write(&recent, "[\"/home/a/show.json\", \"/ho").unwrap();
        std::fs::write(&recovery, "{\"format\": \"aerodm.scene\"}").unwrap();
        let f = FileRequest::load_from(Some(recent.clone()), Some(recovery.clone()));
        assert!(f.recent.is_empty() && f.recovery.is_none());
        let note = f.note.as_deref().unwrap();
        assert!(note.contains("recent.json.corrupt") && note.contains("recovery.aerodm.json.corrupt"), "{note}");
        assert!(!recent.exists() && dir.path().join("recent.json.corrupt").exists());
        // Good files load as they are, with nothing to tell.
        let d = doc();
        write_json(&recent, &vec![PathBuf::from("/home/a/show.json")], true).unwrap();
        write_json(&recovery, &d.routine, true).unwrap();
        let f = FileRequest::load_from(Some(recent), Some(recovery.clone()));
        assert_eq!(f.recent, vec![PathBuf::from("/home/a/show.json")]);
        assert_eq!(f.recovery, Some(recovery));
        assert!(f.note.is_none());
    }

    #[test]
    fn a_corrupt_or_wrong_version_routine_is_refused_and_the_document_is_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let mut d = doc();
        let before = d.routine.clone();
        let broken = dir.path().join("broken.json");
        std::fs::write(&broken, "{ \"format\": \"aerodm.routine\", \"version\": 1, \"primitives\": [").unwrap();
        let e = open(&broken, &mut d).unwrap_err();
        assert!(e.contains("broken.json"), "{e}");
        let future = dir.path().join("future.json");
        let mut text = serde_json::to_value(&before).unwrap();
        text["version"] = 99.into();
        std::fs::write(&future, text.to_string()).unwrap();
        let e = open(&future, &mut d).unwrap_err();
        assert!(e.contains("future.json") && e.contains("version"), "{e}");
        assert_eq!(d.routine, before);
        assert_eq!(d.world.scene.name, "room");
    }

    #[test]
    fn a_routine_whose_venue_is_missing_or_broken_still_opens_and_says_why() {
        let dir = tempfile::tempdir().unwrap();
        let mut d = doc();
        // A scene that does not exist: an empty stand-in around the routine, `scene` kept.
        let mut r = d.routine.clone();
        r.scene = "no_such_venue".into();
        let p = dir.path().join("lost.json");
        write_json(&p, &r, true).unwrap();
        open(&p, &mut d).unwrap();
        assert_eq!(d.routine.primitives, r.primitives);
        assert_eq!(d.routine.scene, "no_such_venue");
        assert!(
            d.world.scene.obstacles.is_empty() && d.world.scene.bounds.contains(&nalgebra::Vector3::new(5.0, 0.0, 1.5))
        );
        assert!(
            d.message.as_deref().is_some_and(|m| m.contains("`scene`") && m.contains("empty venue")),
            "{:?}",
            d.message
        );
        // A scene whose mesh obstacle is missing: the other obstacles load, the mesh is named.
        let scene = dir.path().join("half.json");
        let mut s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/room.json")).unwrap(),
        )
        .unwrap();
        s["render_mesh"] = serde_json::Value::Null;
        s["obstacles"]
            .as_array_mut()
            .unwrap()
            .push(serde_json::json!({ "name": "statue", "shape": { "type": "mesh", "path": "statue.glb" } }));
        std::fs::write(&scene, s.to_string()).unwrap();
        r.scene = "half.json".into();
        write_json(&p, &r, true).unwrap();
        open(&p, &mut d).unwrap();
        assert_eq!(d.world.scene.obstacles.len(), 10, "the room's own obstacles");
        assert!(
            d.message.as_deref().is_some_and(|m| m.contains("statue.glb") && m.contains("left out")),
            "{:?}",
            d.message
        );
        // Saving keeps what the designer wrote.
        let out = dir.path().join("saved.json");
        d.path = Some(out.clone());
        let mut files = FileRequest::default();
        assert!(save(&mut d, &mut files));
        let back: Routine = crate::io::read_json(&out).unwrap();
        assert_eq!(back.scene, "half.json");
        assert_eq!(back.primitives, r.primitives);
    }
}
