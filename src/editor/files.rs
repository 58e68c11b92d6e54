//! New / open / save / save as through native dialogs that never block the frame (rfd's async
//! dialogs on the IO task pool, polled each frame), recent files, an unsaved-changes guard on
//! new, open and quit, and an autosave to a recovery file that is offered back after a crash.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy::prelude::*;
use bevy::tasks::{IoTaskPool, Task, futures::check_ready};
use bevy_egui::egui;

use super::state::Doc;
use crate::io::write_json;
use crate::routine::Routine;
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
    /// Quit when this frame's work is done.
    pub quit: bool,
    /// Seconds since the last autosave.
    since_autosave: f64,
    /// Revision last autosaved.
    autosaved: u64,
}

/// Where aerodm keeps its own files (`$XDG_CONFIG_HOME/aerodm`, else `~/.config/aerodm`).
pub fn config_dir() -> Option<PathBuf> {
    std::env::var_os("XDG_CONFIG_HOME").map(PathBuf::from).or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".config"))).map(|d| d.join("aerodm"))
}

fn recovery_path() -> Option<PathBuf> {
    config_dir().map(|d| d.join("recovery.aerodm.json"))
}

fn recent_path() -> Option<PathBuf> {
    config_dir().map(|d| d.join("recent.json"))
}

impl FileRequest {
    /// Loads the recent list and looks for a recovery file.
    pub fn load() -> Self {
        let recent = recent_path().and_then(|p| std::fs::read_to_string(p).ok()).and_then(|s| serde_json::from_str::<Vec<PathBuf>>(&s).ok()).unwrap_or_default();
        let recovery = recovery_path().filter(|p| p.is_file());
        FileRequest { recent, recovery, ..default() }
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
            let _ = std::fs::write(path, serde_json::to_string_pretty(&self.recent).unwrap_or_default());
        }
    }

    /// The modal windows: the unsaved-changes guard and the recovery offer.
    pub fn show_dialogs(&mut self, ctx: &egui::Context, doc: &mut Doc) {
        if let Some(action) = self.guard.clone() {
            egui::Window::new("Unsaved changes").collapsible(false).resizable(false).anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO).show(ctx, |ui| {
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
            egui::Window::new("Recover unsaved work?").collapsible(false).resizable(false).anchor(egui::Align2::CENTER_CENTER, egui::Vec2::ZERO).show(ctx, |ui| {
                ui.label("aerodm did not close normally last time; a recovery copy of the open routine was kept.");
                ui.horizontal(|ui| {
                    if ui.button("Recover").clicked() {
                        self.recovery = None;
                        match Routine::load(&rec, &doc.library) {
                            Ok(r) => {
                                let world = doc.world.clone();
                                doc.replace(r, None, world);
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
        let needs_guard = matches!(action, FileAction::New | FileAction::Open | FileAction::OpenPath(_) | FileAction::Quit);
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
            FileAction::Open => self.dialog = Some((FileAction::Open, spawn_dialog(false, None))),
            FileAction::SaveAs => self.dialog = Some((FileAction::SaveAs, spawn_dialog(true, doc.path.clone()))),
            FileAction::OpenPath(p) => match open(&p, doc) {
                Ok(()) => self.remember(&p),
                Err(e) => doc.message = Some(e),
            },
            FileAction::Save => {
                save(doc, self);
            }
            FileAction::Quit => {
                if let Some(p) = recovery_path() {
                    let _ = std::fs::remove_file(p);
                }
                self.quit = true;
            }
        }
    }
}

fn spawn_dialog(save: bool, current: Option<PathBuf>) -> Task<Option<PathBuf>> {
    IoTaskPool::get().spawn(async move {
        let mut d = rfd::AsyncFileDialog::new().add_filter("aerodm routine", &["json"]);
        if let Some(dir) = current.as_ref().and_then(|p| p.parent()) {
            d = d.set_directory(dir);
        }
        if save {
            d = d.set_file_name(current.as_ref().and_then(|p| p.file_name()).map_or("routine.json".to_string(), |n| n.to_string_lossy().into_owned()));
            d.save_file().await.map(|h| h.path().to_path_buf())
        } else {
            d.pick_file().await.map(|h| h.path().to_path_buf())
        }
    })
}

/// Opens a routine and its venue; on any error the document is left as it was.
pub fn open(path: &Path, doc: &mut Doc) -> Result<(), String> {
    let r = Routine::load(path, &doc.library).map_err(|e| e.to_string())?;
    let scene = r.scene_path(path.parent().unwrap_or(Path::new(".")));
    let world = if scene == r.scene_path(Path::new(".")) && doc.world.scene.name == r.scene {
        doc.world.clone()
    } else {
        Arc::new(World::load(&scene).map_err(|e| format!("{}: `scene`: {e}", path.display()))?)
    };
    doc.replace(r, Some(path.to_path_buf()), world);
    Ok(())
}

/// Saves to the document's path (asks for one first if it has none); true if saved.
fn save(doc: &mut Doc, files: &mut FileRequest) -> bool {
    let Some(path) = doc.path.clone() else {
        files.dialog = Some((FileAction::SaveAs, spawn_dialog(true, None)));
        return false;
    };
    match write_json(&path, &doc.routine, true) {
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
pub fn file_system(mut files: ResMut<FileRequest>, mut doc: ResMut<Doc>, time: Res<Time>, mut exit: MessageWriter<AppExit>) {
    if let Some(a) = files.pending.take() {
        files.run(a, &mut doc, false);
    }
    if let Some((action, task)) = &mut files.dialog
        && let Some(answer) = check_ready(task)
    {
        let action = action.clone();
        files.dialog = None;
        if let Some(path) = answer {
            match action {
                FileAction::Open => files.run(FileAction::OpenPath(path), &mut doc, true),
                _ => {
                    doc.path = Some(path);
                    save(&mut doc, &mut files);
                }
            }
        }
    }
    files.since_autosave += time.delta_secs_f64();
    if files.since_autosave > 20.0 && doc.history.dirty() && files.autosaved != doc.revision {
        files.since_autosave = 0.0;
        files.autosaved = doc.revision;
        if let (Some(p), Some(dir)) = (recovery_path(), config_dir()) {
            let _ = std::fs::create_dir_all(dir);
            let _ = write_json(&p, &doc.routine, true);
        }
    }
    if files.quit {
        exit.write(AppExit::Success);
    }
}
