//! Several drones in one show. A show (file format `aerodm.show` v1) is a venue, a minimum
//! separation and a list of drones, each with a colour and either a routine of its own (start,
//! primitives, holds, as a routine file has them) or a **formation copy** of another drone: an
//! offset copy (a fixed displacement in the leader's start frame), a mirror image (about a plane,
//! with every maneuver's side mirrored), a time-delayed echo, or any of these together.
//!
//! A copy is resolved into a routine of its own ([`Show::routine`]: its start and targets
//! transformed, its sides flipped, its delay added) and planned as its own flight in its own
//! place ([`plan`]), so a copy that would meet an obstacle is re-planned around it by the
//! post-processing or flagged by the venue checks — never a shifted copy of the leader's
//! trajectory. [`separation`] checks every pair of flights over the whole show.
//!
//! A routine file opens as a one-drone show ([`Show::from_routine`]) and a one-drone show whose
//! drone has its own routine turns back into that routine unchanged ([`Show::as_routine`]).

pub mod edit;
pub mod export;
pub mod plan;
pub mod separation;

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::io::read_json;
use crate::maneuver::Library;
use crate::routine::{End, MAX_HOLD, Primitive, ROUTINE_FORMAT, Routine, RoutineError, Start, valid_hold};

pub use crate::routine::SHOW_FORMAT;

/// The default minimum distance (m) between two drones' centres beyond their two radii.
pub const DEFAULT_SEPARATION: f64 = 1.0;

/// The most drones a show may have.
pub const MAX_DRONES: usize = 200;

/// The farthest a formation copy may be displaced (m): beyond any venue.
pub const MAX_OFFSET: f64 = 10_000.0;

/// A drone's light colour, written `"#rrggbb"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Colour(pub [u8; 3]);

impl Colour {
    /// White.
    pub const WHITE: Colour = Colour([255, 255, 255]);

    /// The colour of the `i`-th drone of a new show: well apart on the hue circle, bright.
    pub fn palette(i: usize) -> Colour {
        const P: [[u8; 3]; 8] = [
            [255, 90, 40],
            [40, 160, 255],
            [80, 220, 90],
            [255, 210, 40],
            [200, 90, 255],
            [40, 230, 220],
            [255, 80, 170],
            [240, 240, 240],
        ];
        Colour(P[i % P.len()])
    }

    /// `#rrggbb`.
    pub fn hex(&self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.0[0], self.0[1], self.0[2])
    }

    /// Parses `#rrggbb` (or `rrggbb`).
    pub fn parse(s: &str) -> Option<Colour> {
        let h = s.strip_prefix('#').unwrap_or(s);
        if h.len() != 6 || !h.is_ascii() {
            return None;
        }
        let c = |i: usize| u8::from_str_radix(&h[i..i + 2], 16).ok();
        Some(Colour([c(0)?, c(2)?, c(4)?]))
    }
}

impl Serialize for Colour {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.hex())
    }
}

impl<'de> Deserialize<'de> for Colour {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Colour, D::Error> {
        let s = String::deserialize(d)?;
        Colour::parse(&s).ok_or_else(|| serde::de::Error::custom(format!("expected a colour \"#rrggbb\", got {s:?}")))
    }
}

/// A drone's own routine: what a routine file holds but for the venue and the name, which the
/// show gives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flight {
    /// Start state.
    pub start: Start,
    /// The primitives, in flight order.
    #[serde(default)]
    pub primitives: Vec<Primitive>,
    /// Seed of everything random made from this flight.
    #[serde(default)]
    pub seed: u64,
    /// How the flight ends.
    #[serde(default, skip_serializing_if = "is_hover")]
    pub end: End,
}

fn is_hover(e: &End) -> bool {
    *e == End::Hover
}

/// A plane (world frame): a point on it and its normal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plane {
    /// A point of the plane (m).
    pub point: [f64; 3],
    /// Its normal (any length but zero).
    pub normal: [f64; 3],
}

impl Plane {
    /// The vertical plane through `point` whose normal is the world's `axis` (0: x, 1: y).
    pub fn across(axis: usize, point: [f64; 3]) -> Plane {
        let mut normal = [0.0; 3];
        normal[axis.min(2)] = 1.0;
        Plane { point, normal }
    }

    fn unit_normal(&self) -> Vector3<f64> {
        Vector3::from(self.normal).normalize()
    }

    /// The mirror image of a point.
    pub fn reflect_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let n = self.unit_normal();
        p - 2.0 * (p - Vector3::from(self.point)).dot(&n) * n
    }

    /// The mirror image of a direction.
    pub fn reflect_dir(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let n = self.unit_normal();
        v - 2.0 * v.dot(&n) * n
    }
}

/// How a drone follows another ([`Drone::copy`]): the leader's routine mirrored (if asked),
/// then displaced, then delayed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Copy {
    /// The name of the drone it follows (itself a drone with a routine or another copy).
    pub of: String,
    /// Displacement (m) in the leader's start frame (x: the leader's heading at its start, y:
    /// to its left, z: up), added after the mirror.
    #[serde(default, skip_serializing_if = "is_zero3")]
    pub offset: [f64; 3],
    /// Mirror image about this plane: positions reflected, headings reflected, and every
    /// maneuver flown on its other side ([`Primitive::mirrored`] flipped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mirror: Option<Plane>,
    /// Seconds later than the leader (an echo): added to the start's delay.
    #[serde(default, skip_serializing_if = "is_zero_f")]
    pub delay: f64,
}

impl Copy {
    /// What is wrong with the copy's numbers, if anything: `(field, expected, got)`.
    pub fn problem(&self) -> Option<(&'static str, String, String)> {
        if !self.offset.iter().all(|v| v.is_finite() && v.abs() <= MAX_OFFSET) {
            let expected = format!("three finite numbers within ±{MAX_OFFSET} m");
            return Some(("offset", expected, format!("{:?}", self.offset)));
        }
        if let Some(m) = &self.mirror {
            if !m.point.iter().all(|v| v.is_finite() && v.abs() <= MAX_OFFSET) {
                return Some(("mirror.point", "three finite numbers (m)".into(), format!("{:?}", m.point)));
            }
            let n = Vector3::from(m.normal);
            if !(n.iter().all(|v| v.is_finite()) && n.norm() > 1e-9 && n.norm() < 1e9) {
                let expected = "a direction (three finite numbers, not all zero)".to_string();
                return Some(("mirror.normal", expected, format!("{:?}", m.normal)));
            }
        }
        if !valid_hold(self.delay) {
            return Some(("delay", format!("a time from 0 to {MAX_HOLD} s"), self.delay.to_string()));
        }
        None
    }
}

fn is_zero3(v: &[f64; 3]) -> bool {
    *v == [0.0; 3]
}

fn is_zero_f(v: &f64) -> bool {
    *v == 0.0
}

/// One drone of a show: exactly one of `routine` and `copy`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drone {
    /// Its name (unique in the show; the export files are named by it).
    pub name: String,
    /// The colour of its lights (and of its flight in the editor).
    #[serde(default = "white")]
    pub colour: Colour,
    /// Its own routine.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub routine: Option<Flight>,
    /// Or a formation copy of another drone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub copy: Option<Copy>,
}

fn white() -> Colour {
    Colour::WHITE
}

fn default_separation() -> f64 {
    DEFAULT_SEPARATION
}

fn is_default_separation(s: &f64) -> bool {
    *s == DEFAULT_SEPARATION
}

/// A show file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Show {
    /// Must be [`SHOW_FORMAT`].
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// A name for the show.
    #[serde(default)]
    pub name: String,
    /// The venue: a scene name in `scenes/` or a path to a scene file (relative to the show).
    pub scene: String,
    /// The minimum distance (m) between two drones' centres beyond their two radii.
    #[serde(default = "default_separation", skip_serializing_if = "is_default_separation")]
    pub separation: f64,
    /// The drones.
    pub drones: Vec<Drone>,
    /// The folder of the last export.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub export: Option<PathBuf>,
    /// The last single-file export of a show opened from a routine file (kept so that the
    /// routine is saved back as it was).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub routine_export: Option<crate::routine::ExportTarget>,
}

/// A show file that cannot be used.
pub type ShowError = RoutineError;

impl Show {
    /// A show of one drone flying `r` (a routine file opened as a show).
    pub fn from_routine(r: Routine) -> Show {
        Show {
            format: SHOW_FORMAT.into(),
            version: 1,
            name: r.name,
            scene: r.scene,
            separation: DEFAULT_SEPARATION,
            drones: vec![Drone {
                name: "drone 1".into(),
                colour: Colour::palette(0),
                routine: Some(Flight { start: r.start, primitives: r.primitives, seed: r.seed, end: r.end }),
                copy: None,
            }],
            export: None,
            routine_export: r.export,
        }
    }

    /// The routine file this show is, when it is one drone with a routine of its own (and
    /// nothing a routine file cannot hold): what [`Show::from_routine`] made it from.
    pub fn as_routine(&self) -> Option<Routine> {
        let [d] = &self.drones[..] else { return None };
        let f = d.routine.as_ref()?;
        (self.separation == DEFAULT_SEPARATION && self.export.is_none()).then(|| Routine {
            format: ROUTINE_FORMAT.into(),
            version: 1,
            name: self.name.clone(),
            scene: self.scene.clone(),
            start: f.start,
            primitives: f.primitives.clone(),
            seed: f.seed,
            end: f.end,
            export: self.routine_export.clone(),
        })
    }

    /// Writes the show to `path` (atomically): as a routine file when it is one
    /// ([`Show::as_routine`]: one drone with a routine of its own and nothing else a routine
    /// file cannot hold), so that a routine opened as a show is saved back as a routine.
    pub fn save(&self, path: &Path, overwrite: bool) -> Result<(), crate::io::FileError> {
        match self.as_routine() {
            Some(r) => crate::io::write_json(path, &r, overwrite),
            None => crate::io::write_json(path, self, overwrite),
        }
    }

    /// Reads a show file, or a routine file as a one-drone show, and validates it.
    pub fn load(path: &Path, library: &Library) -> Result<Show, ShowError> {
        let value: serde_json::Value = read_json(path)?;
        let show = match value.get("format").and_then(|f| f.as_str()) {
            Some(ROUTINE_FORMAT) => Show::from_routine(Routine::load(path, library)?),
            Some(SHOW_FORMAT) => crate::io::parse_json(path, &value.to_string())?,
            other => {
                return Err(invalid(
                    path,
                    "format".into(),
                    &format!("\"{SHOW_FORMAT}\" (a show) or \"{ROUTINE_FORMAT}\" (a routine)"),
                    other.map_or("nothing".to_string(), |f| format!("{f:?}")),
                ));
            }
        };
        show.validate(path, library)?;
        Ok(show)
    }

    /// Checks every field a file can get wrong: the show's, each drone's, each copy's leader
    /// (named, not itself, no cycle) and each resolved routine's.
    pub fn validate(&self, path: &Path, library: &Library) -> Result<(), ShowError> {
        let bad = |field: String, expected: &str, got: String| Err(invalid(path, field, expected, got));
        if self.format != SHOW_FORMAT {
            return bad("format".into(), &format!("\"{SHOW_FORMAT}\""), format!("{:?}", self.format));
        }
        if self.version != 1 {
            return bad("version".into(), "1", self.version.to_string());
        }
        if self.scene.trim().is_empty() {
            return bad("scene".into(), "a scene name or path", "\"\"".into());
        }
        if !(self.separation.is_finite() && (0.0..=100.0).contains(&self.separation)) {
            return bad("separation".into(), "a distance from 0 to 100 m", self.separation.to_string());
        }
        if self.drones.is_empty() || self.drones.len() > MAX_DRONES {
            return bad("drones".into(), &format!("1 to {MAX_DRONES} drones"), self.drones.len().to_string());
        }
        for (i, d) in self.drones.iter().enumerate() {
            let field = |f: &str| format!("drones[{i}].{f}");
            if d.name.trim().is_empty() || d.name.len() > 64 || d.name.chars().any(|c| c.is_control()) {
                return bad(field("name"), "a name of 1 to 64 printable characters", format!("{:?}", d.name));
            }
            if let Some(j) = self.drones[..i].iter().position(|o| o.name == d.name) {
                return bad(
                    field("name"),
                    &format!("a name no other drone has (drones[{j}] has it)"),
                    format!("{:?}", d.name),
                );
            }
            match (&d.routine, &d.copy) {
                (Some(_), None) => {}
                (None, Some(c)) => {
                    if c.of == d.name {
                        return bad(field("copy.of"), "another drone's name", format!("{:?} (itself)", c.of));
                    }
                    if !self.drones.iter().any(|o| o.name == c.of) {
                        let names: Vec<_> = self.drones.iter().map(|o| format!("{:?}", o.name)).collect();
                        return bad(field("copy.of"), &format!("one of {}", names.join(", ")), format!("{:?}", c.of));
                    }
                    if let Some((f, expected, got)) = c.problem() {
                        return bad(field(&format!("copy.{f}")), &expected, got);
                    }
                }
                (r, c) => {
                    return bad(
                        field("routine"),
                        "exactly one of `routine` (its own flight) and `copy` (a formation copy)",
                        if r.is_some() && c.is_some() { "both".into() } else { "neither".into() },
                    );
                }
            }
        }
        for i in 0..self.drones.len() {
            self.leaders(i).map_err(|chain| {
                invalid(
                    path,
                    format!("drones[{i}].copy.of"),
                    "a chain of copies that ends at a drone with a routine",
                    chain,
                )
            })?;
            let r = self.routine(i).expect("leaders resolved");
            if !valid_hold(r.start.delay) {
                return bad(
                    format!("drones[{i}].copy.delay"),
                    &format!("a start delay of at most {MAX_HOLD} s with the leaders' delays"),
                    r.start.delay.to_string(),
                );
            }
            r.validate(path, library).map_err(|e| match e {
                RoutineError::Invalid { path, field, expected, got } => {
                    let at = if self.drones[i].routine.is_some() { "routine" } else { "copy (as resolved)" };
                    RoutineError::Invalid { path, field: format!("drones[{i}].{at}.{field}"), expected, got }
                }
                e => e,
            })?;
        }
        Ok(())
    }

    /// The index of the drone named `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.drones.iter().position(|d| d.name == name)
    }

    /// The chain of drones drone `i` follows, nearest first, ending at one with a routine; or,
    /// for a chain that loops or names no drone, the chain as far as it goes (for the message).
    fn leaders(&self, i: usize) -> Result<Vec<usize>, String> {
        let mut chain = vec![i];
        let mut at = i;
        while let Some(c) = &self.drones[at].copy {
            let Some(next) = self.index_of(&c.of) else {
                return Err(format!("{:?} names no drone", c.of));
            };
            if chain.contains(&next) {
                let names: Vec<_> = chain.iter().chain([&next]).map(|&k| self.drones[k].name.as_str()).collect();
                return Err(format!("a loop: {}", names.join(" → ")));
            }
            chain.push(next);
            at = next;
        }
        Ok(chain[1..].to_vec())
    }

    /// Drone `i`'s flight as a routine of its own: its routine, or its leader's resolved and
    /// transformed as its copy says. `None` if a chain of copies does not end at a routine.
    pub fn routine(&self, i: usize) -> Option<Routine> {
        let d = self.drones.get(i)?;
        let r = match (&d.routine, &d.copy) {
            (Some(f), _) => Routine {
                format: ROUTINE_FORMAT.into(),
                version: 1,
                name: String::new(),
                scene: String::new(),
                start: f.start,
                primitives: f.primitives.clone(),
                seed: f.seed,
                end: f.end,
                export: None,
            },
            (None, Some(c)) => {
                self.leaders(i).ok()?;
                copy_of(&self.routine(self.index_of(&c.of)?)?, c)
            }
            (None, None) => return None,
        };
        let name = if self.name.is_empty() { d.name.clone() } else { format!("{} — {}", self.name, d.name) };
        Some(Routine { name, scene: self.scene.clone(), export: None, ..r })
    }

    /// Every drone's routine, in order ([`Show::routine`]; the show must be valid).
    pub fn routines(&self) -> Vec<Routine> {
        (0..self.drones.len()).filter_map(|i| self.routine(i)).collect()
    }

    /// The scene file, relative to the folder of the show file.
    pub fn scene_path(&self, show_dir: &Path) -> PathBuf {
        crate::routine::resolve_scene(&self.scene, show_dir)
    }
}

fn invalid(path: &Path, field: String, expected: &str, got: String) -> ShowError {
    RoutineError::Invalid { path: path.to_path_buf(), field, expected: expected.into(), got }
}

/// `leader` as `c` copies it: mirrored (positions, headings, the maneuvers' sides), then
/// displaced in the leader's start frame, then delayed.
pub fn copy_of(leader: &Routine, c: &Copy) -> Routine {
    let mut r = leader.clone();
    let shift = Rotation3::from_axis_angle(&Vector3::z_axis(), leader.start.yaw) * Vector3::from(c.offset);
    let place = |p: [f64; 3]| -> [f64; 3] {
        let v = Vector3::from(p);
        let m = c.mirror.as_ref().map_or(v, |m| m.reflect_point(&v));
        (m + shift).into()
    };
    r.start.pos = place(leader.start.pos);
    if let Some(m) = &c.mirror {
        let h = m.reflect_dir(&Vector3::new(leader.start.yaw.cos(), leader.start.yaw.sin(), 0.0));
        // A plane that is not vertical tilts the heading: keep its horizontal part.
        if h.xy().norm() > 1e-9 {
            r.start.yaw = h.y.atan2(h.x);
        }
    }
    r.start.delay = leader.start.delay + c.delay;
    for p in &mut r.primitives {
        p.target = place(p.target);
        if c.mirror.is_some() {
            // A reflection turns every maneuver's side over: as designed (None) becomes the
            // mirror image.
            p.mirrored = Some(!p.mirrored.unwrap_or(false));
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn library() -> Library {
        Library::builtin().unwrap()
    }

    fn leader() -> Routine {
        let mut r: Routine = serde_json::from_str(
            &std::fs::read_to_string(crate::io::shipped("assets/routines/factory5.json")).unwrap(),
        )
        .unwrap();
        r.start.yaw = 0.3;
        r.primitives[1].mirrored = Some(true);
        r
    }

    fn show(copies: Vec<Drone>) -> Show {
        let mut s = Show::from_routine(leader());
        s.drones.extend(copies);
        s
    }

    fn copy(name: &str, c: Copy) -> Drone {
        Drone { name: name.into(), colour: Colour::palette(1), routine: None, copy: Some(c) }
    }

    #[test]
    fn a_routine_opens_as_a_one_drone_show_and_turns_back_into_itself() {
        let r = leader();
        let s = Show::from_routine(r.clone());
        assert_eq!(s.as_routine().unwrap(), r);
        let mut r0 = s.routine(0).unwrap();
        r0.name = r.name.clone();
        assert_eq!(r0, Routine { export: None, ..r });
        let text = serde_json::to_string(&s).unwrap();
        let back: Show = serde_json::from_str(&text).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn an_offset_copy_is_displaced_in_the_leaders_start_frame_and_a_mirror_flips_the_sides() {
        let l = leader();
        let s = show(vec![
            copy("offset", Copy { of: "drone 1".into(), offset: [0.0, -2.0, 0.5], mirror: None, delay: 1.5 }),
            copy(
                "mirror",
                Copy { of: "drone 1".into(), offset: [0.0; 3], mirror: Some(Plane::across(1, [0.0; 3])), delay: 0.0 },
            ),
        ]);
        s.validate(Path::new("t.json"), &library()).unwrap();
        let o = s.routine(1).unwrap();
        let shift = Vector3::new(2.0 * 0.3_f64.sin(), -2.0 * 0.3_f64.cos(), 0.5);
        for (a, b) in o.primitives.iter().zip(&l.primitives) {
            assert!((Vector3::from(a.target) - Vector3::from(b.target) - shift).norm() < 1e-12);
            assert_eq!(a.mirrored, b.mirrored, "an offset copy flies the same sides");
        }
        assert_eq!(o.start.delay, l.start.delay + 1.5);
        let m = s.routine(2).unwrap();
        for (a, b) in m.primitives.iter().zip(&l.primitives) {
            assert_eq!(a.target, [b.target[0], -b.target[1], b.target[2]]);
            assert_eq!(a.mirrored, Some(!b.mirrored.unwrap_or(false)));
        }
        assert!((m.start.yaw + 0.3).abs() < 1e-12, "the heading is reflected: {}", m.start.yaw);
        // A mirror of a mirror is the original.
        let mm = copy_of(&m, s.drones[2].copy.as_ref().unwrap());
        for (a, b) in mm.primitives.iter().zip(&l.primitives) {
            assert!((Vector3::from(a.target) - Vector3::from(b.target)).norm() < 1e-12);
            assert_eq!(a.mirrored.unwrap_or(false), b.mirrored.unwrap_or(false));
        }
    }

    #[test]
    fn chains_of_copies_resolve_and_loops_or_unknown_leaders_are_named() {
        let lib = library();
        let p = Path::new("show.json");
        let c = |of: &str, dx: f64| Copy { of: of.into(), offset: [dx, 0.0, 0.0], mirror: None, delay: 0.5 };
        let s = show(vec![copy("b", c("drone 1", 1.0)), copy("c", c("b", 1.0))]);
        s.validate(p, &lib).unwrap();
        let (r0, r2) = (s.routine(0).unwrap(), s.routine(2).unwrap());
        assert_eq!(r2.start.delay, r0.start.delay + 1.0);
        let want = Vector3::from(r0.start.pos) + 2.0 * Vector3::new(0.3_f64.cos(), 0.3_f64.sin(), 0.0);
        assert!((Vector3::from(r2.start.pos) - want).norm() < 1e-12);

        let mut looped = show(vec![copy("b", c("c", 1.0)), copy("c", c("b", 1.0))]);
        let e = looped.validate(p, &lib).unwrap_err().to_string();
        assert!(e.contains("drones[1].copy.of") && e.contains("loop"), "{e}");
        looped.drones[2].copy.as_mut().unwrap().of = "nobody".into();
        let e = looped.validate(p, &lib).unwrap_err().to_string();
        assert!(e.contains("drones[2].copy.of") && e.contains("\"nobody\""), "{e}");
    }

    #[test]
    fn bad_fields_are_refused_naming_the_drone_and_the_field() {
        let lib = library();
        let p = Path::new("show.json");
        let good =
            show(vec![copy("b", Copy { of: "drone 1".into(), offset: [1.0, 0.0, 0.0], mirror: None, delay: 0.0 })]);
        good.validate(p, &lib).unwrap();
        let cases: Vec<(Box<dyn Fn(&mut Show)>, &str)> = vec![
            (Box::new(|s| s.drones[1].name = "drone 1".into()), "drones[1].name"),
            (Box::new(|s| s.drones[1].copy.as_mut().unwrap().offset[0] = f64::NAN), "drones[1].copy.offset"),
            (Box::new(|s| s.drones[1].copy.as_mut().unwrap().delay = -1.0), "drones[1].copy.delay"),
            (
                Box::new(|s| {
                    s.drones[1].copy.as_mut().unwrap().mirror = Some(Plane { point: [0.0; 3], normal: [0.0; 3] })
                }),
                "drones[1].copy.mirror.normal",
            ),
            (Box::new(|s| s.drones[1].routine = s.drones[0].routine.clone()), "drones[1].routine"),
            (
                Box::new(|s| s.drones[0].routine.as_mut().unwrap().primitives[2].maneuver = "flip".into()),
                "drones[0].routine.primitives[2].maneuver",
            ),
            (Box::new(|s| s.separation = -1.0), "separation"),
            (Box::new(|s| s.drones.clear()), "drones"),
            (Box::new(|s| s.drones[1].copy.as_mut().unwrap().delay = MAX_HOLD), "drones[1].copy.delay"),
        ];
        for (change, field) in cases {
            let mut s = good.clone();
            s.drones[0].routine.as_mut().unwrap().start.delay = 1.0;
            change(&mut s);
            let e = s.validate(p, &lib).unwrap_err().to_string();
            assert!(e.contains("show.json") && e.contains(&format!("`{field}`")), "{field}: {e}");
        }
        assert!(serde_json::from_str::<Colour>("\"#12345\"").is_err());
        assert_eq!(serde_json::from_str::<Colour>("\"#ff8000\"").unwrap(), Colour([255, 128, 0]));
    }
}
