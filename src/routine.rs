//! The document a show designer edits: a routine is a start state and a list of primitives,
//! each a target waypoint and a maneuver. Plain data (serde, file format `aerodm.routine` v1);
//! every change is an [`Edit`] applied through a [`History`], which undoes and redoes it and
//! merges the many small moves of one drag into one step. Validation says at once what is wrong
//! with a target and why, without touching the document.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::io::{FileError, read_json};
use crate::maneuver::Library;
use crate::world::World;

/// `format` of a routine file.
pub const ROUTINE_FORMAT: &str = "aerodm.routine";

/// `format` of a show file ([`crate::show`]: several drones; the editor's recovery copy holds
/// either).
pub const SHOW_FORMAT: &str = "aerodm.show";

/// The maneuver name that lets the generator choose (no action condition).
pub const ANY: &str = "any";

/// The editor's own files at start-up: the recent list and the recovery copy of an unsaved
/// routine. Either, if unreadable (torn by a crash of another program, edited by hand), is set
/// aside with a note ([`crate::io::set_aside`]) and started afresh: aerodm's own state never
/// stops it from starting.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SessionFiles {
    /// Recently opened routines, newest first.
    pub recent: Vec<PathBuf>,
    /// A recovery copy to offer (a file that holds a routine or a show), if any.
    pub recovery: Option<PathBuf>,
    /// What was set aside, and why.
    pub notes: Vec<String>,
}

impl SessionFiles {
    /// Reads the recent list and looks at the recovery copy (either path may be absent).
    pub fn read(recent: Option<PathBuf>, recovery: Option<PathBuf>) -> SessionFiles {
        let mut notes = Vec::new();
        let recent = match recent.filter(|p| p.exists()) {
            Some(p) => match read_json::<Vec<PathBuf>>(&p) {
                Ok(r) => r,
                Err(e) => {
                    notes.push(crate::io::set_aside(&p, &e.to_string()));
                    Vec::new()
                }
            },
            None => Vec::new(),
        };
        let recovery = recovery.filter(|p| p.exists()).and_then(|p| match read_json::<serde_json::Value>(&p) {
            Ok(v) if matches!(v.get("format").and_then(|f| f.as_str()), Some(ROUTINE_FORMAT | SHOW_FORMAT)) => Some(p),
            Ok(_) => {
                notes.push(crate::io::set_aside(&p, "not a routine or a show"));
                None
            }
            Err(e) => {
                notes.push(crate::io::set_aside(&p, &e.to_string()));
                None
            }
        });
        SessionFiles { recent, recovery, notes }
    }
}

/// Where the drone starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Start {
    /// Position (m, world, z up).
    pub pos: [f64; 3],
    /// Heading (rad, from +x towards +y).
    #[serde(default)]
    pub yaw: f64,
    /// Seconds to hover at the start before the first primitive (0 when absent): part of the
    /// flight in every export, so a show can begin on its music's cue.
    #[serde(default, skip_serializing_if = "is_zero_f")]
    pub delay: f64,
}

impl Start {
    /// At `pos` heading `yaw`, with no delay.
    pub fn at(pos: [f64; 3], yaw: f64) -> Start {
        Start { pos, yaw, delay: 0.0 }
    }

    /// The same place and heading (what the flight's frames depend on; the delay only adds a
    /// hover before them).
    pub fn same_place(&self, other: &Start) -> bool {
        self.pos == other.pos && self.yaw == other.yaw
    }
}

/// One primitive of a routine: fly a maneuver and arrive at a target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Primitive {
    /// Target waypoint (m, world).
    pub target: [f64; 3],
    /// Maneuver name from the library, or [`ANY`].
    #[serde(default = "any")]
    pub maneuver: String,
    /// Whether to fly the maneuver's mirror image (its local y → −y: the wall ride's wall on
    /// the left instead of the right, the barrel roll, split-S and Immelmann rolling the other
    /// way). Absent: the optimizer's layouts fly it as designed and the model chooses. Kept but
    /// not used for a maneuver without a mirror image (`mirror` in its file) or [`ANY`], so
    /// that switching the maneuver back keeps the choice.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mirrored: Option<bool>,
    /// The primitive's own seed: with the routine's seed and its place, it seeds the model's
    /// samples for this primitive alone (*Reroll* changes it; 0 when absent).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub seed: u64,
    /// Seconds to hover after this primitive before the next one (0 when absent): the drone
    /// comes to rest after its target (the layouts stop at the target, the model's frames brake
    /// straight on beyond it), holds exactly still for this long, and the next primitive starts
    /// from rest there. After the last primitive it lengthens the final hover.
    #[serde(default, skip_serializing_if = "is_zero_f")]
    pub hold: f64,
}

impl Primitive {
    /// Fly `maneuver` to `target`, on the maneuver's own side, with seed 0 and no hold.
    pub fn new(target: [f64; 3], maneuver: &str) -> Primitive {
        Primitive { target, maneuver: maneuver.into(), mirrored: None, seed: 0, hold: 0.0 }
    }

    /// Whether the flight comes to rest after this primitive (it has a hold).
    pub fn rests(&self) -> bool {
        self.hold > 0.0
    }

    /// The same flight up to its end: equal but for the hold's length (whether it holds at all
    /// changes how the primitive ends; how long only moves what follows in time).
    pub fn same_flight(&self, other: &Primitive) -> bool {
        Primitive { hold: 0.0, ..self.clone() } == Primitive { hold: 0.0, ..other.clone() }
            && self.rests() == other.rests()
    }
}

/// The longest hold or start delay (s) a routine may have.
pub const MAX_HOLD: f64 = 600.0;

/// The most primitives a routine may have: about 50 minutes of flight, longer than any
/// battery lasts (a longer show is several routines).
pub const MAX_PRIMITIVES: usize = 1000;

/// Whether `t` is a hold or start delay a routine may have: finite, 0 to [`MAX_HOLD`] s.
pub fn valid_hold(t: f64) -> bool {
    t.is_finite() && (0.0..=MAX_HOLD).contains(&t)
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

fn is_zero_f(v: &f64) -> bool {
    *v == 0.0
}

fn any() -> String {
    ANY.into()
}

/// A routine file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Routine {
    /// Must be [`ROUTINE_FORMAT`].
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// A name for the routine.
    #[serde(default)]
    pub name: String,
    /// The venue: a scene name in `scenes/` (e.g. `factory`) or a path to a scene file.
    pub scene: String,
    /// Start state.
    pub start: Start,
    /// The primitives, in flight order.
    #[serde(default)]
    pub primitives: Vec<Primitive>,
    /// Seed of everything random made from this routine.
    #[serde(default)]
    pub seed: u64,
    /// How the flight ends: in a hover after its last target (the default: a drone cannot be
    /// asked to stop instantly), or still moving (`"moving"`, as the last primitive leaves it).
    #[serde(default, skip_serializing_if = "End::is_hover")]
    pub end: End,
    /// The last export made from this routine (the editor's export bar starts from it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub export: Option<ExportTarget>,
}

/// Where and how a routine was last exported ([`Routine::export`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportTarget {
    /// The format.
    pub format: crate::export::Format,
    /// The file written.
    pub path: PathBuf,
}

/// How a routine's flight ends ([`Routine::end`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum End {
    /// Brakes after the last target to a hover (planned, optimized and checked like any piece).
    #[default]
    Hover,
    /// Ends as the last primitive leaves it, moving.
    Moving,
}

impl End {
    fn is_hover(&self) -> bool {
        *self == End::Hover
    }
}

/// A routine file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RoutineError {
    /// The file could not be read or parsed.
    #[error(transparent)]
    File(#[from] FileError),
    /// A field has an invalid value.
    #[error("{path}: `{field}`: expected {expected}, got {got}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field path.
        field: String,
        /// What was expected.
        expected: String,
        /// What was found.
        got: String,
    },
}

impl Routine {
    /// An empty routine in a venue, starting at its start pose.
    pub fn new(scene: &str, world: &World) -> Self {
        let s = &world.scene.start;
        Routine {
            format: ROUTINE_FORMAT.into(),
            version: 1,
            name: String::new(),
            scene: scene.into(),
            start: Start::at(s.pos, s.yaw),
            primitives: Vec::new(),
            seed: 0,
            end: End::Hover,
            export: None,
        }
    }

    /// Reads and validates a routine file (fields and maneuver names; targets are judged by
    /// [`Routine::issues`], which needs the venue, and never make a file unreadable).
    pub fn load(path: &Path, library: &Library) -> Result<Self, RoutineError> {
        let r: Routine = read_json(path)?;
        r.validate(path, library)?;
        Ok(r)
    }

    /// Checks the fields a file can get wrong.
    pub fn validate(&self, path: &Path, library: &Library) -> Result<(), RoutineError> {
        let bad = |field: String, expected: &str, got: String| RoutineError::Invalid {
            path: path.to_path_buf(),
            field,
            expected: expected.into(),
            got,
        };
        if self.format != ROUTINE_FORMAT {
            return Err(bad("format".into(), &format!("\"{ROUTINE_FORMAT}\""), format!("{:?}", self.format)));
        }
        if self.version != 1 {
            return Err(bad("version".into(), "1", self.version.to_string()));
        }
        if self.scene.trim().is_empty() {
            return Err(bad("scene".into(), "a scene name or path", "\"\"".into()));
        }
        if !self.start.pos.iter().all(|c| c.is_finite()) {
            return Err(bad("start.pos".into(), "three finite numbers (m)", format!("{:?}", self.start.pos)));
        }
        if !self.start.yaw.is_finite() {
            return Err(bad("start.yaw".into(), "a finite angle (rad)", self.start.yaw.to_string()));
        }
        let hold_expected = format!("a time from 0 to {MAX_HOLD} s");
        if !valid_hold(self.start.delay) {
            return Err(bad("start.delay".into(), &hold_expected, self.start.delay.to_string()));
        }
        if self.primitives.len() > MAX_PRIMITIVES {
            return Err(bad(
                "primitives".into(),
                &format!(
                    "at most {MAX_PRIMITIVES} primitives (about 50 minutes of flight; split a longer show into several routines)"
                ),
                self.primitives.len().to_string(),
            ));
        }
        let names = library.names();
        for (i, p) in self.primitives.iter().enumerate() {
            if !p.target.iter().all(|c| c.is_finite()) {
                return Err(bad(
                    format!("primitives[{i}].target"),
                    "three finite numbers (m)",
                    format!("{:?}", p.target),
                ));
            }
            if p.maneuver != ANY && !names.contains(&p.maneuver) {
                return Err(bad(
                    format!("primitives[{i}].maneuver"),
                    &format!("one of {}, {ANY}", names.join(", ")),
                    format!("{:?}", p.maneuver),
                ));
            }
            if !valid_hold(p.hold) {
                return Err(bad(format!("primitives[{i}].hold"), &hold_expected, p.hold.to_string()));
            }
        }
        Ok(())
    }

    /// The scene file: a name is looked up as `scenes/NAME.json` in the working directory,
    /// then in the source tree; a path (with `/` or ending `.json`) is taken relative to the
    /// directory of the routine file.
    pub fn scene_path(&self, routine_dir: &Path) -> PathBuf {
        resolve_scene(&self.scene, routine_dir)
    }

    /// Where primitive `i` starts: the previous target, or the start.
    pub fn start_of(&self, i: usize) -> Vector3<f64> {
        if i == 0 { Vector3::from(self.start.pos) } else { Vector3::from(self.primitives[i - 1].target) }
    }

    /// What is wrong with each primitive's target in `world` (empty when nothing is).
    pub fn issues(&self, world: &World, reach: &Reach) -> Vec<Issue> {
        let mut out = Vec::new();
        let clearance = world.scene.drone_radius + world.scene.safety_margin;
        let start = Vector3::from(self.start.pos);
        let sd = world.signed_distance(&start);
        if sd < clearance {
            out.push(Issue { primitive: None, kind: IssueKind::InObstacle { clearance: sd, needed: clearance } });
        }
        for (i, p) in self.primitives.iter().enumerate() {
            let t = Vector3::from(p.target);
            let b = &world.scene.bounds;
            if (0..3).any(|k| t[k] < b.min[k] + clearance || t[k] > b.max[k] - clearance) {
                out.push(Issue { primitive: Some(i), kind: IssueKind::OutOfBounds });
                continue;
            }
            let sd = world.signed_distance(&t);
            if sd < clearance {
                out.push(Issue {
                    primitive: Some(i),
                    kind: IssueKind::InObstacle { clearance: sd, needed: clearance },
                });
            }
            let d = t - self.start_of(i);
            let h = d.xy().norm();
            if h > reach.max_horizontal || d.z.abs() > reach.max_vertical || d.norm() < reach.min_distance {
                out.push(Issue {
                    primitive: Some(i),
                    kind: IssueKind::OutOfReach { horizontal: h, vertical: d.z, reach: *reach },
                });
            }
        }
        out
    }
}

/// A scene reference (name or path) as a file; see [`Routine::scene_path`].
pub fn resolve_scene(scene: &str, base_dir: &Path) -> PathBuf {
    if scene.contains('/') || scene.ends_with(".json") {
        return base_dir.join(scene);
    }
    crate::io::shipped(&format!("scenes/{scene}.json"))
}

/// How far one primitive can carry the drone: the range of the expert primitives' own targets
/// (a 60-frame primitive starts 0–2.5 m before its maneuver, whose exit is followed by a target
/// grid of [0, 8] × [−6, 6] × [−1, 1] m; loops, Immelmann turns and split-S add their ±2.6 m of
/// height). Targets beyond it are outside what the model has seen and what the maneuver
/// layouts reach.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Reach {
    /// Largest horizontal distance (m) from the primitive's start.
    pub max_horizontal: f64,
    /// Largest height change (m).
    pub max_vertical: f64,
    /// Smallest distance (m): a maneuver needs room.
    pub min_distance: f64,
}

impl Default for Reach {
    fn default() -> Self {
        Reach { max_horizontal: 14.0, max_vertical: 3.6, min_distance: 2.0 }
    }
}

/// Something wrong with a routine's target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Issue {
    /// The primitive whose target it is (`None`: the start).
    pub primitive: Option<usize>,
    /// What is wrong.
    pub kind: IssueKind,
}

/// What is wrong with a target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IssueKind {
    /// Closer to an obstacle than the drone radius plus the safety margin (or inside one).
    InObstacle {
        /// Signed distance to the nearest obstacle (m; negative inside).
        clearance: f64,
        /// What it must be at least (m).
        needed: f64,
    },
    /// Outside the venue's flyable box.
    OutOfBounds,
    /// Farther from (or nearer to) the primitive's start than a primitive reaches.
    OutOfReach {
        /// Horizontal distance (m).
        horizontal: f64,
        /// Height change (m).
        vertical: f64,
        /// The reach.
        reach: Reach,
    },
}

impl std::fmt::Display for Issue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.primitive {
            Some(i) => write!(f, "primitive {}: ", i + 1)?,
            None => write!(f, "start: ")?,
        }
        match self.kind {
            IssueKind::InObstacle { clearance, needed } if clearance < 0.0 => {
                write!(f, "inside an obstacle ({:.2} m deep; needs {needed:.2} m of clearance)", -clearance)
            }
            IssueKind::InObstacle { clearance, needed } => {
                write!(f, "{clearance:.2} m from an obstacle (needs {needed:.2} m)")
            }
            IssueKind::OutOfBounds => write!(f, "outside the venue's flyable box"),
            IssueKind::OutOfReach { horizontal, vertical, reach } => write!(
                f,
                "out of reach: {horizontal:.1} m away and {vertical:+.1} m up from the primitive's start (a primitive covers {:.1}–{:.0} m across and ±{:.1} m up)",
                reach.min_distance, reach.max_horizontal, reach.max_vertical
            ),
        }
    }
}

/// One change of a routine, with what it replaced, so it can be undone.
#[derive(Debug, Clone, PartialEq)]
pub enum Edit {
    /// Insert a primitive at an index.
    Insert {
        /// Where.
        index: usize,
        /// What.
        primitive: Primitive,
    },
    /// Remove the primitive at an index (the removed one is kept for undo).
    Remove {
        /// Where.
        index: usize,
        /// What was there.
        primitive: Primitive,
    },
    /// Move a primitive from one index to another.
    Move {
        /// From.
        from: usize,
        /// To (index after removal).
        to: usize,
    },
    /// Change a target.
    SetTarget {
        /// Which primitive.
        index: usize,
        /// Before.
        from: [f64; 3],
        /// After.
        to: [f64; 3],
    },
    /// Change a maneuver.
    SetManeuver {
        /// Which primitive.
        index: usize,
        /// Before.
        from: String,
        /// After.
        to: String,
    },
    /// Choose the side of a mirrored maneuver ([`Primitive::mirrored`]).
    SetMirrored {
        /// Which primitive.
        index: usize,
        /// Before.
        from: Option<bool>,
        /// After.
        to: Option<bool>,
    },
    /// Change a primitive's own seed ([`Primitive::seed`]: *Reroll*).
    SetSeed {
        /// Which primitive.
        index: usize,
        /// Before.
        from: u64,
        /// After.
        to: u64,
    },
    /// Change the start.
    SetStart {
        /// Before.
        from: Start,
        /// After.
        to: Start,
    },
    /// Rename.
    Rename {
        /// Before.
        from: String,
        /// After.
        to: String,
    },
    /// Change how the flight ends.
    SetEnd {
        /// Before.
        from: End,
        /// After.
        to: End,
    },
    /// Change the hover after a primitive ([`Primitive::hold`], s).
    SetHold {
        /// Which primitive.
        index: usize,
        /// Before.
        from: f64,
        /// After.
        to: f64,
    },
    /// Change the hover before the first primitive ([`Start::delay`], s).
    SetDelay {
        /// Before.
        from: f64,
        /// After.
        to: f64,
    },
}

/// [`Edit::first_affected`] of an edit that changes no primitive's frames, only how the flight
/// ends after the last one (post-processing is redone, the primitives are kept).
pub const ONLY_THE_END: usize = usize::MAX - 1;

/// An edit that does not fit the routine (an index past its end).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("edit {edit} does not apply: {reason}")]
pub struct EditError {
    /// The edit, described.
    pub edit: String,
    /// Why.
    pub reason: String,
}

impl Edit {
    /// The edit that undoes this one.
    pub fn inverse(&self) -> Edit {
        match self.clone() {
            Edit::Insert { index, primitive } => Edit::Remove { index, primitive },
            Edit::Remove { index, primitive } => Edit::Insert { index, primitive },
            Edit::Move { from, to } => Edit::Move { from: to, to: from },
            Edit::SetTarget { index, from, to } => Edit::SetTarget { index, from: to, to: from },
            Edit::SetManeuver { index, from, to } => Edit::SetManeuver { index, from: to, to: from },
            Edit::SetMirrored { index, from, to } => Edit::SetMirrored { index, from: to, to: from },
            Edit::SetSeed { index, from, to } => Edit::SetSeed { index, from: to, to: from },
            Edit::SetStart { from, to } => Edit::SetStart { from: to, to: from },
            Edit::Rename { from, to } => Edit::Rename { from: to, to: from },
            Edit::SetEnd { from, to } => Edit::SetEnd { from: to, to: from },
            Edit::SetHold { index, from, to } => Edit::SetHold { index, from: to, to: from },
            Edit::SetDelay { from, to } => Edit::SetDelay { from: to, to: from },
        }
    }

    /// The first primitive whose flight this edit changes (everything after it is re-planned).
    pub fn first_affected(&self) -> usize {
        match self {
            Edit::Insert { index, .. }
            | Edit::Remove { index, .. }
            | Edit::SetTarget { index, .. }
            | Edit::SetManeuver { index, .. }
            | Edit::SetMirrored { index, .. }
            | Edit::SetSeed { index, .. } => *index,
            Edit::Move { from, to } => *from.min(to),
            Edit::SetStart { .. } => 0,
            Edit::Rename { .. } => usize::MAX,
            Edit::SetEnd { .. } => ONLY_THE_END,
            // Starting or ending a hold changes how the primitive ends (at rest or moving);
            // lengthening one, or the start's delay, only moves what follows in time.
            Edit::SetHold { index, from, to } if (*from > 0.0) != (*to > 0.0) => *index,
            Edit::SetHold { .. } | Edit::SetDelay { .. } => ONLY_THE_END,
        }
    }

    /// Applies the edit, or says why it does not fit (the routine is then unchanged).
    pub fn apply(&self, r: &mut Routine) -> Result<(), EditError> {
        let n = r.primitives.len();
        let fail = |reason: String| Err(EditError { edit: format!("{self:?}"), reason });
        match self {
            Edit::Insert { index, primitive } => {
                if *index > n {
                    return fail(format!("index {index} > {n} primitives"));
                }
                r.primitives.insert(*index, primitive.clone());
            }
            Edit::Remove { index, .. } => {
                if *index >= n {
                    return fail(format!("index {index} ≥ {n} primitives"));
                }
                r.primitives.remove(*index);
            }
            Edit::Move { from, to } => {
                if *from >= n || *to >= n {
                    return fail(format!("move {from} → {to} with {n} primitives"));
                }
                let p = r.primitives.remove(*from);
                r.primitives.insert(*to, p);
            }
            Edit::SetTarget { index, to, .. } => match r.primitives.get_mut(*index) {
                Some(p) => p.target = *to,
                None => return fail(format!("index {index} ≥ {n} primitives")),
            },
            Edit::SetManeuver { index, to, .. } => match r.primitives.get_mut(*index) {
                Some(p) => p.maneuver = to.clone(),
                None => return fail(format!("index {index} ≥ {n} primitives")),
            },
            Edit::SetMirrored { index, to, .. } => match r.primitives.get_mut(*index) {
                Some(p) => p.mirrored = *to,
                None => return fail(format!("index {index} ≥ {n} primitives")),
            },
            Edit::SetSeed { index, to, .. } => match r.primitives.get_mut(*index) {
                Some(p) => p.seed = *to,
                None => return fail(format!("index {index} ≥ {n} primitives")),
            },
            Edit::SetStart { to, .. } => r.start = *to,
            Edit::Rename { to, .. } => r.name = to.clone(),
            Edit::SetEnd { to, .. } => r.end = *to,
            Edit::SetHold { index, to, .. } => {
                if !valid_hold(*to) {
                    return fail(format!("a hold of {to} s (expected 0 to {MAX_HOLD} s)"));
                }
                match r.primitives.get_mut(*index) {
                    Some(p) => p.hold = *to,
                    None => return fail(format!("index {index} ≥ {n} primitives")),
                }
            }
            Edit::SetDelay { to, .. } => {
                if !valid_hold(*to) {
                    return fail(format!("a start delay of {to} s (expected 0 to {MAX_HOLD} s)"));
                }
                r.start.delay = *to;
            }
        }
        Ok(())
    }
}

/// An edit a [`History`] can undo, redo and merge.
pub trait Undoable: Clone + std::fmt::Debug {
    /// The document it changes.
    type Doc;
    /// Applies the edit, or says why it does not fit (the document is then unchanged).
    fn apply_to(&self, doc: &mut Self::Doc) -> Result<(), EditError>;
    /// The edit that undoes this one.
    fn undo_edit(&self) -> Self;
    /// Folds `next` (applied right after this one, in the same drag) into this one, if it is
    /// the same change carried further; whether it did.
    fn absorb(&mut self, next: &Self) -> bool;
}

impl Undoable for Edit {
    type Doc = Routine;

    fn apply_to(&self, doc: &mut Routine) -> Result<(), EditError> {
        self.apply(doc)
    }

    fn undo_edit(&self) -> Edit {
        self.inverse()
    }

    /// A target, the start, a hold or the start's delay changed again.
    fn absorb(&mut self, next: &Edit) -> bool {
        match (self, next) {
            (Edit::SetTarget { index: a, to, .. }, Edit::SetTarget { index: b, to: new, .. }) if a == b => *to = *new,
            (Edit::SetStart { to, .. }, Edit::SetStart { to: new, .. }) => *to = *new,
            (Edit::SetHold { index: a, to, .. }, Edit::SetHold { index: b, to: new, .. }) if a == b => *to = *new,
            (Edit::SetDelay { to, .. }, Edit::SetDelay { to: new, .. }) => *to = *new,
            _ => return false,
        }
        true
    }
}

/// The undo/redo stack of one document. Edits pushed with the same `merge` key one after
/// another (the moves of one drag) become one undo step.
///
/// Every state the document passes through gets an id of its own (a new edit, or a merged one,
/// makes a new id; undo and redo return to the ids they left), so "unsaved" means "not the state
/// that was saved" — not "a different number of edits from it", which a save, an undo and another
/// edit would give back.
#[derive(Debug, Clone)]
pub struct History<E: Undoable = Edit> {
    /// Applied steps: the edit, its merge key and the id of the state before it.
    undo: Vec<(E, Option<u64>, u64)>,
    /// Undone steps: the edit and the id of the state it leads back to.
    redo: Vec<(E, u64)>,
    /// The id of the current state (0: as opened or created).
    state: u64,
    /// The last id handed out.
    last_id: u64,
    /// The id of the state last saved (0: as opened or created).
    saved: u64,
}

impl<E: Undoable> Default for History<E> {
    fn default() -> Self {
        History { undo: Vec::new(), redo: Vec::new(), state: 0, last_id: 0, saved: 0 }
    }
}

impl<E: Undoable> History<E> {
    /// Applies `edit` to `r` and records it. A `merge` key equal to the last edit's merges the
    /// two into one step where the edit can ([`Undoable::absorb`]: for a routine, a target,
    /// the start, a hold or the start's delay changed again).
    pub fn apply(&mut self, r: &mut E::Doc, edit: E, merge: Option<u64>) -> Result<(), EditError> {
        edit.apply_to(r)?;
        self.redo.clear();
        let before = self.state;
        self.last_id += 1;
        self.state = self.last_id;
        if let (Some(key), Some((last, Some(k), _))) = (merge, self.undo.last_mut())
            && *k == key
            && last.absorb(&edit)
        {
            return Ok(());
        }
        self.undo.push((edit, merge, before));
        Ok(())
    }

    /// Undoes the last step; returns it (as applied before the undo) or `None` if there is none.
    pub fn undo(&mut self, r: &mut E::Doc) -> Option<E> {
        let (edit, _, before) = self.undo.pop()?;
        if edit.undo_edit().apply_to(r).is_err() {
            return None;
        }
        self.redo.push((edit.clone(), self.state));
        self.state = before;
        Some(edit)
    }

    /// Redoes the last undone step.
    pub fn redo(&mut self, r: &mut E::Doc) -> Option<E> {
        let (edit, after) = self.redo.pop()?;
        if edit.apply_to(r).is_err() {
            return None;
        }
        self.undo.push((edit.clone(), None, self.state));
        self.state = after;
        Some(edit)
    }

    /// Whether there is something to undo / redo.
    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    /// Whether there is something to redo.
    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    /// Ends a merge run: the next edit starts a new undo step even with the same key.
    pub fn seal(&mut self) {
        if let Some((_, k, _)) = self.undo.last_mut() {
            *k = None;
        }
    }

    /// Whether the document differs from what was last saved.
    pub fn dirty(&self) -> bool {
        self.state != self.saved
    }

    /// Marks the current state as saved.
    pub fn mark_saved(&mut self) {
        self.saved = self.state;
    }

    /// Forgets everything (a new or opened document).
    pub fn clear(&mut self) {
        *self = History::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn routine() -> Routine {
        Routine {
            format: ROUTINE_FORMAT.into(),
            version: 1,
            name: "t".into(),
            scene: "factory".into(),
            start: Start::at([1.0, 0.0, 1.5], 0.0),
            primitives: (0..3)
                .map(|i| Primitive {
                    target: [3.0 * (i + 1) as f64, 0.0, 2.0],
                    maneuver: ANY.into(),
                    mirrored: None,
                    seed: 0,
                    hold: 0.0,
                })
                .collect(),
            seed: 0,
            end: End::Hover,
            export: None,
        }
    }

    #[test]
    fn the_end_is_a_hover_unless_the_file_says_moving() {
        let mut r = routine();
        let json = serde_json::to_string(&r).unwrap();
        assert!(!json.contains("\"end\""), "the default is not written: {json}");
        assert_eq!(serde_json::from_str::<Routine>(&json).unwrap().end, End::Hover);
        r.end = End::Moving;
        let json = serde_json::to_string(&r).unwrap();
        assert!(json.contains("\"end\":\"moving\""), "{json}");
        assert_eq!(serde_json::from_str::<Routine>(&json).unwrap(), r);
        let bad = json.replace("\"moving\"", "\"stop\"");
        let e = serde_json::from_str::<Routine>(&bad).unwrap_err().to_string();
        assert!(e.contains("hover") && e.contains("moving"), "the error lists what is accepted: {e}");
    }

    #[test]
    fn every_edit_undoes_and_redoes_exactly() {
        let base = routine();
        let edits = vec![
            Edit::Insert {
                index: 1,
                primitive: Primitive {
                    target: [0.0, 1.0, 2.0],
                    maneuver: "power_loop".into(),
                    mirrored: None,
                    seed: 0,
                    hold: 1.5,
                },
            },
            Edit::Remove { index: 2, primitive: base.primitives[2].clone() },
            Edit::Move { from: 0, to: 2 },
            Edit::SetTarget { index: 1, from: base.primitives[1].target, to: [9.0, 9.0, 9.0] },
            Edit::SetManeuver { index: 0, from: ANY.into(), to: "split_s".into() },
            Edit::SetMirrored { index: 0, from: None, to: Some(true) },
            Edit::SetStart { from: base.start, to: Start { pos: [2.0, 2.0, 2.0], yaw: 1.0, delay: 0.0 } },
            Edit::Rename { from: "t".into(), to: "u".into() },
            Edit::SetEnd { from: End::Hover, to: End::Moving },
            Edit::SetHold { index: 1, from: 0.0, to: 2.0 },
            Edit::SetDelay { from: 0.0, to: 3.5 },
        ];
        let (mut r, mut h) = (base.clone(), History::default());
        let mut states = vec![r.clone()];
        for e in edits {
            // Each edit is built against the base; re-target to the current state where needed.
            let e = match e {
                Edit::Remove { index, .. } => Edit::Remove { index, primitive: r.primitives[index].clone() },
                Edit::SetTarget { index, to, .. } => Edit::SetTarget { index, from: r.primitives[index].target, to },
                Edit::SetManeuver { index, to, .. } => {
                    Edit::SetManeuver { index, from: r.primitives[index].maneuver.clone(), to }
                }
                Edit::SetMirrored { index, to, .. } => {
                    Edit::SetMirrored { index, from: r.primitives[index].mirrored, to }
                }
                Edit::SetHold { index, to, .. } => Edit::SetHold { index, from: r.primitives[index].hold, to },
                e => e,
            };
            h.apply(&mut r, e, None).unwrap();
            states.push(r.clone());
        }
        assert!(h.dirty());
        for s in states.iter().rev().skip(1) {
            h.undo(&mut r).unwrap();
            assert_eq!(&r, s);
        }
        assert!(h.undo(&mut r).is_none() && !h.dirty());
        for s in states.iter().skip(1) {
            h.redo(&mut r).unwrap();
            assert_eq!(&r, s);
        }
        assert!(h.redo(&mut r).is_none());
    }

    #[test]
    fn a_drag_is_one_undo_step_and_a_bad_edit_changes_nothing() {
        let (mut r, mut h) = (routine(), History::default());
        let before = r.clone();
        let mut from = r.primitives[0].target;
        for _ in 0..20 {
            let to = [from[0] + 0.1, from[1], from[2]];
            h.apply(&mut r, Edit::SetTarget { index: 0, from, to }, Some(7)).unwrap();
            from = to;
        }
        h.seal();
        h.apply(&mut r, Edit::SetTarget { index: 0, from, to: [0.0, 0.0, 3.0] }, Some(7)).unwrap();
        h.undo(&mut r).unwrap();
        assert!((r.primitives[0].target[0] - (before.primitives[0].target[0] + 2.0)).abs() < 1e-9);
        h.undo(&mut r).unwrap();
        assert_eq!(r, before);
        let err =
            h.apply(&mut r, Edit::Remove { index: 9, primitive: before.primitives[0].clone() }, None).unwrap_err();
        assert!(err.reason.contains("index 9"), "{err}");
        assert_eq!(r, before);
    }

    #[test]
    fn unsaved_means_not_the_saved_state_whichever_way_it_was_reached() {
        let (mut r, mut h) = (routine(), History::default());
        assert!(!h.dirty());
        let target =
            |i: usize, to: [f64; 3], r: &Routine| Edit::SetTarget { index: i, from: r.primitives[i].target, to };
        let e = target(0, [1.0, 1.0, 1.0], &r);
        h.apply(&mut r, e, None).unwrap();
        h.mark_saved();
        let saved = r.clone();
        assert!(!h.dirty());
        // Save, undo, then a different edit: as many edits as at the save, but another document.
        h.undo(&mut r).unwrap();
        assert!(h.dirty());
        let e = target(1, [5.0, 5.0, 5.0], &r);
        h.apply(&mut r, e, None).unwrap();
        assert_ne!(r, saved);
        assert!(h.dirty(), "a different edit after save and undo must be unsaved");
        // Undoing back to the state before the save is still not the saved state.
        h.undo(&mut r).unwrap();
        assert!(h.dirty());
        // Save, undo, redo: back at the saved state.
        let (mut r, mut h) = (routine(), History::default());
        let e = target(0, [1.0, 1.0, 1.0], &r);
        h.apply(&mut r, e, None).unwrap();
        let e = target(1, [2.0, 2.0, 2.0], &r);
        h.apply(&mut r, e, None).unwrap();
        h.mark_saved();
        h.undo(&mut r).unwrap();
        h.undo(&mut r).unwrap();
        assert!(h.dirty());
        h.redo(&mut r).unwrap();
        assert!(h.dirty());
        h.redo(&mut r).unwrap();
        assert!(!h.dirty(), "redo back to the saved state is clean");
        // A drag merged into the saved step changes the document: unsaved.
        let e = target(2, [3.0, 0.0, 2.0], &r);
        h.apply(&mut r, e, Some(4)).unwrap();
        h.mark_saved();
        let e = target(2, [3.5, 0.0, 2.0], &r);
        h.apply(&mut r, e, Some(4)).unwrap();
        assert!(h.dirty(), "a drag continued after a save is unsaved");
        h.undo(&mut r).unwrap();
        assert!(h.dirty());
        h.redo(&mut r).unwrap();
        assert!(h.dirty());
    }

    #[test]
    fn files_with_bad_fields_name_the_field() {
        let lib = Library::builtin().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let good = serde_json::to_string_pretty(&routine()).unwrap();
        let cases = [
            (good.replace("\"aerodm.routine\"", "\"aerodm.scene\""), "format"),
            (good.replacen("\"any\"", "\"loopy\"", 1), "primitives[0].maneuver"),
            (good.replace("\"scene\": \"factory\"", "\"scene\": \" \""), "scene"),
            (good.replace("\"primitives\"", "\"primitivs\""), "primitivs"),
        ];
        for (i, (text, field)) in cases.iter().enumerate() {
            assert_ne!(text, &good, "case {i}");
            let p = dir.path().join(format!("r{i}.json"));
            std::fs::write(&p, text).unwrap();
            let e = Routine::load(&p, &lib).unwrap_err().to_string();
            assert!(e.contains(&format!("r{i}.json")) && e.contains(field), "case {i}: {e}");
        }
        let p = dir.path().join("ok.json");
        std::fs::write(&p, &good).unwrap();
        assert_eq!(Routine::load(&p, &lib).unwrap(), routine());
        // The last export travels with the routine; a format no writer has is named.
        let mut r = routine();
        r.export = Some(ExportTarget { format: crate::export::Format::Crazyflie, path: "out/show.cf.csv".into() });
        let text = serde_json::to_string_pretty(&r).unwrap();
        assert!(text.contains("\"format\": \"crazyflie\""), "{text}");
        std::fs::write(&p, &text).unwrap();
        assert_eq!(Routine::load(&p, &lib).unwrap(), r);
        std::fs::write(&p, text.replace("\"crazyflie\"", "\"mp4\"")).unwrap();
        let e = Routine::load(&p, &lib).unwrap_err().to_string();
        assert!(e.contains("ok.json") && e.contains("mp4") && e.contains("skyc"), "{e}");
        // Holds and the start's delay: written only when set (old files load as before), read
        // back exactly, and a bad one names its field and the range.
        let mut r = routine();
        assert!(!good.contains("hold") && !good.contains("delay"), "{good}");
        r.primitives[1].hold = 2.0;
        r.start.delay = 1.25;
        let text = serde_json::to_string_pretty(&r).unwrap();
        assert!(text.contains("\"hold\": 2.0") && text.contains("\"delay\": 1.25"), "{text}");
        std::fs::write(&p, &text).unwrap();
        assert_eq!(Routine::load(&p, &lib).unwrap(), r);
        for (bad, field) in [("\"hold\": -1.0", "primitives[1].hold"), ("\"hold\": 1e9", "primitives[1].hold")] {
            std::fs::write(&p, text.replace("\"hold\": 2.0", bad)).unwrap();
            let e = Routine::load(&p, &lib).unwrap_err().to_string();
            assert!(e.contains("ok.json") && e.contains(field) && e.contains("600"), "{e}");
        }
        std::fs::write(&p, text.replace("\"delay\": 1.25", "\"delay\": -2.0")).unwrap();
        let e = Routine::load(&p, &lib).unwrap_err().to_string();
        assert!(e.contains("start.delay"), "{e}");
    }

    #[test]
    fn lengthening_a_hold_keeps_the_primitives_starting_or_ending_one_does_not() {
        let set = |from: f64, to: f64| Edit::SetHold { index: 2, from, to }.first_affected();
        assert_eq!(set(0.0, 1.0), 2);
        assert_eq!(set(1.0, 0.0), 2);
        assert_eq!(set(1.0, 3.0), ONLY_THE_END);
        assert_eq!(Edit::SetDelay { from: 0.0, to: 2.0 }.first_affected(), ONLY_THE_END);
        let mut r = routine();
        let err = Edit::SetHold { index: 0, from: 0.0, to: f64::NAN }.apply(&mut r).unwrap_err();
        assert!(err.reason.contains("600"), "{err}");
        assert_eq!(r, routine());
        let (a, mut b) = (r.primitives[0].clone(), r.primitives[0].clone());
        b.hold = 1.0;
        assert!(!a.same_flight(&b));
        let mut c = b.clone();
        c.hold = 4.0;
        assert!(b.same_flight(&c));
    }
}
