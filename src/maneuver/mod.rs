//! The maneuver library: each aerobatic maneuver is a data file (`assets/maneuvers/*.json`)
//! holding its key body-z (thrust) sequence in a local frame, its geometry ranges, the rules by
//! which the expert generator randomizes it, and the attitude signature by which the
//! [`classify`] module recognizes it from frames alone. A maneuver is added by adding a file.
//!
//! The local frame of a maneuver: origin at its entry point, `x` along the direction of entry,
//! `y` to the left, `z` up. Key positions are linear in the maneuver's named geometry
//! parameters (e.g. `{"r": [1, 0, 1]}` is `r · (1, 0, 1)`; the name `m` stands for metres, a
//! constant).

pub mod classify;
pub mod design;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::io::{FileError, read_json};

/// `format` of a maneuver file.
pub const MANEUVER_FORMAT: &str = "aerodm.maneuver";

/// Where the library lives in the source tree (found relative to the crate at build time and
/// to the working directory at run time).
pub const LIBRARY_DIR: &str = "assets/maneuvers";

/// A linear expression in the geometry parameters: `Σ coefficient · parameter`, with `m` a
/// constant one metre.
pub type Expr<T> = BTreeMap<String, T>;

/// One key point of a maneuver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Key {
    /// Position in the local frame as a linear expression in the parameters (empty: origin).
    #[serde(default)]
    pub pos: Expr<[f64; 3]>,
    /// Key body-z (thrust) direction in the local frame, if this key constrains the attitude.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_z: Option<[f64; 3]>,
    /// Tolerance radius (m) of the key's position, as an expression; free if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<Expr<f64>>,
}

/// Random perturbations of a maneuver instance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Jitter {
    /// Uniform jitter (m) of every key position, per axis.
    pub position: f64,
    /// Uniform jitter of every key body-z component before renormalization.
    pub body_z: f64,
    /// Uniform jitter (deg) of the maneuver's heading, on top of the shared rules' turn.
    pub heading_deg: f64,
    /// Uniform jitter (m) of the entry height.
    pub height: f64,
}

/// What the classifier looks for, measured only from frames (positions and attitudes); see
/// [`classify`] for how each feature is measured. Every range given must hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Signature {
    /// The thrust points well below the horizon at some frame (flight through inverted).
    pub inverted: bool,
    /// If set, a bank near 90° (body z within ~25° of horizontal) held at least this long (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bank_hold_s: Option<f64>,
    /// Range of the largest tilt from upright (deg, 0–180) over the frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_tilt_deg: Option<[f64; 2]>,
    /// Range of the heading change (deg, 0–180) from the approach to the exit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_change_deg: Option<[f64; 2]>,
    /// Range of the altitude change (m) at the exit: from the inverted apex for inverted
    /// maneuvers, from the start of the core otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub altitude_change_m: Option<[f64; 2]>,
    /// Range of the share of the thrust direction's turning that is a roll about the
    /// direction of travel (0 = a pure loop's pitch, 1 = a pure roll).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roll_share: Option<[f64; 2]>,
}

/// A maneuver as stored in its file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Maneuver {
    /// Must be [`MANEUVER_FORMAT`].
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Action id: the model's action label. Ids of a library are 0, 1, … without gaps.
    pub id: u32,
    /// Name used on the command line and in files (`power_loop`).
    pub name: String,
    /// Human name (`Power Loop`).
    pub title: String,
    /// What the maneuver looks like and how its keys were derived.
    pub description: String,
    /// Geometry parameters and their sampling ranges `[lo, hi]` (m).
    pub params: BTreeMap<String, [f64; 2]>,
    /// Speed range (m/s) at which the drone approaches the primitive's start.
    pub approach_speed: [f64; 2],
    /// Height of the entry point above the start, as an expression.
    #[serde(default)]
    pub entry_height: Expr<f64>,
    /// Whether a mirror image (local y → −y) is equally valid (roll direction, wall side).
    pub mirror: bool,
    /// If set, the flight stays within this many metres above its highest and below its
    /// lowest waypoint (overrides the shared rules' `vertical_room`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vertical_room: Option<f64>,
    /// Random perturbations.
    pub jitter: Jitter,
    /// The key sequence.
    pub keys: Vec<Key>,
    /// Heading of travel when leaving the last key, in the local frame.
    pub exit_direction: [f64; 3],
    /// What the classifier recognizes it by. Required in a maneuver file; absent in a
    /// dataset's copy of the library (the classifier is the program's, not the data's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signature: Option<Signature>,
}

/// A maneuver file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ManeuverError {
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
    /// No maneuver of this name.
    #[error("unknown maneuver `{name}`; the library has: {known}")]
    Unknown {
        /// The name asked for.
        name: String,
        /// The names available.
        known: String,
    },
}

/// Sampled geometry of one maneuver instance.
pub type ParamValues = BTreeMap<String, f64>;

fn eval_expr3(e: &Expr<[f64; 3]>, v: &ParamValues) -> Vector3<f64> {
    e.iter().map(|(k, c)| Vector3::from(*c) * v.get(k).copied().unwrap_or(if k == "m" { 1.0 } else { 0.0 })).sum()
}

fn eval_expr(e: &Expr<f64>, v: &ParamValues) -> f64 {
    e.iter().map(|(k, c)| c * v.get(k).copied().unwrap_or(if k == "m" { 1.0 } else { 0.0 })).sum()
}

impl Maneuver {
    /// Reads and validates one file.
    pub fn load(path: &Path) -> Result<Self, ManeuverError> {
        let m: Maneuver = read_json(path)?;
        m.validate(path)?;
        Ok(m)
    }

    fn validate(&self, path: &Path) -> Result<(), ManeuverError> {
        let bad = |field: &str, expected: &str, got: String| ManeuverError::Invalid {
            path: path.to_path_buf(),
            field: field.into(),
            expected: expected.into(),
            got,
        };
        if self.format != MANEUVER_FORMAT {
            return Err(bad("format", &format!("\"{MANEUVER_FORMAT}\""), format!("{:?}", self.format)));
        }
        if self.version != 1 {
            return Err(bad("version", "1", self.version.to_string()));
        }
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        {
            return Err(bad("name", "lowercase letters, digits and `_`", format!("{:?}", self.name)));
        }
        if self.name == "none" {
            return Err(bad(
                "name",
                "a name other than `none` (the classifier's answer for no maneuver)",
                "\"none\"".into(),
            ));
        }
        for (k, r) in &self.params {
            if k == "m" {
                return Err(bad("params", "parameter names other than `m` (metres)", "\"m\"".into()));
            }
            if !(r[0].is_finite() && r[1].is_finite() && 0.0 < r[0] && r[0] <= r[1]) {
                return Err(bad(&format!("params.{k}"), "[lo, hi] with 0 < lo ≤ hi", format!("{r:?}")));
            }
        }
        let s = self.approach_speed;
        if !(s[0].is_finite() && s[1].is_finite() && 0.0 <= s[0] && s[0] <= s[1]) {
            return Err(bad("approach_speed", "[lo, hi] with 0 ≤ lo ≤ hi (m/s)", format!("{s:?}")));
        }
        let known = |k: &String| k == "m" || self.params.contains_key(k);
        if let Some(k) = self.entry_height.keys().find(|k| !known(k)) {
            return Err(bad("entry_height", "terms in the declared params or `m`", format!("{k:?}")));
        }
        if let Some(r) = self.vertical_room
            && !(r.is_finite() && r > 0.0)
        {
            return Err(bad("vertical_room", "a finite number > 0 (m)", r.to_string()));
        }
        let j = self.jitter;
        for (name, v) in
            [("position", j.position), ("body_z", j.body_z), ("heading_deg", j.heading_deg), ("height", j.height)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(&format!("jitter.{name}"), "a finite number ≥ 0", v.to_string()));
            }
        }
        if self.keys.len() < 2 {
            return Err(bad("keys", "at least two keys", self.keys.len().to_string()));
        }
        if !self.keys.iter().any(|k| k.body_z.is_some()) {
            return Err(bad("keys", "at least one key with a body_z", "none".into()));
        }
        for (i, k) in self.keys.iter().enumerate() {
            if let Some(t) = k.pos.keys().find(|t| !known(t)) {
                return Err(bad(&format!("keys[{i}].pos"), "terms in the declared params or `m`", format!("{t:?}")));
            }
            if k.pos.values().flatten().any(|c| !c.is_finite()) {
                return Err(bad(&format!("keys[{i}].pos"), "finite coefficients", format!("{:?}", k.pos)));
            }
            if let Some(z) = k.body_z
                && !(z.iter().all(|c| c.is_finite()) && Vector3::from(z).norm() > 1e-6)
            {
                return Err(bad(&format!("keys[{i}].body_z"), "a finite non-zero direction", format!("{z:?}")));
            }
            if let Some(r) = &k.radius {
                if let Some(t) = r.keys().find(|t| !known(t)) {
                    return Err(bad(
                        &format!("keys[{i}].radius"),
                        "terms in the declared params or `m`",
                        format!("{t:?}"),
                    ));
                }
                let lo: ParamValues = self.params.iter().map(|(k, r)| (k.clone(), r[0])).collect();
                let v = eval_expr(r, &lo);
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(
                        &format!("keys[{i}].radius"),
                        "a radius > 0 at the smallest parameters",
                        v.to_string(),
                    ));
                }
            }
        }
        let e = Vector3::from(self.exit_direction);
        if !(e.iter().all(|c| c.is_finite()) && e.norm() > 1e-6) {
            return Err(bad("exit_direction", "a finite non-zero direction", format!("{:?}", self.exit_direction)));
        }
        let Some(sig) = &self.signature else {
            return Err(bad("signature", "the classifier signature of the maneuver", "none".into()));
        };
        if let Some(h) = sig.bank_hold_s
            && !(h.is_finite() && h > 0.0)
        {
            return Err(bad("signature.bank_hold_s", "a duration > 0 (s)", h.to_string()));
        }
        for (name, r) in [
            ("max_tilt_deg", sig.max_tilt_deg),
            ("heading_change_deg", sig.heading_change_deg),
            ("altitude_change_m", sig.altitude_change_m),
            ("roll_share", sig.roll_share),
        ] {
            if let Some([lo, hi]) = r
                && !(lo <= hi && !lo.is_nan() && !hi.is_nan())
            {
                return Err(bad(&format!("signature.{name}"), "[lo, hi] with lo ≤ hi", format!("{:?}", [lo, hi])));
            }
        }
        Ok(())
    }

    /// Key positions (local frame) for the given geometry.
    pub fn key_positions(&self, v: &ParamValues) -> Vec<Vector3<f64>> {
        self.keys.iter().map(|k| eval_expr3(&k.pos, v)).collect()
    }

    /// Key radii (m) for the given geometry.
    pub fn key_radii(&self, v: &ParamValues) -> Vec<Option<f64>> {
        self.keys.iter().map(|k| k.radius.as_ref().map(|r| eval_expr(r, v))).collect()
    }

    /// Entry height above the start–target line (m) for the given geometry.
    pub fn entry_height(&self, v: &ParamValues) -> f64 {
        eval_expr(&self.entry_height, v)
    }
}

/// All maneuvers of a library, ordered by action id.
#[derive(Debug, Clone, PartialEq)]
pub struct Library {
    /// By id: `maneuvers[i].id == i`.
    pub maneuvers: Vec<Maneuver>,
}

impl Library {
    /// Reads every `*.json` in `dir`; ids must be 0, 1, … without gaps or repeats and names
    /// unique.
    pub fn load(dir: &Path) -> Result<Self, ManeuverError> {
        let entries = std::fs::read_dir(dir).map_err(|e| FileError::Read { path: dir.to_path_buf(), source: e })?;
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        paths.sort();
        let mut maneuvers = Vec::new();
        for p in &paths {
            maneuvers.push((Maneuver::load(p)?, p.clone()));
        }
        maneuvers.sort_by_key(|(m, _)| m.id);
        for (i, (m, p)) in maneuvers.iter().enumerate() {
            if m.id as usize != i {
                return Err(ManeuverError::Invalid {
                    path: p.clone(),
                    field: "id".into(),
                    expected: format!("ids 0..{} without gaps or repeats across {}", maneuvers.len(), dir.display()),
                    got: m.id.to_string(),
                });
            }
            if let Some((_, q)) = maneuvers[..i].iter().find(|(o, _)| o.name == m.name) {
                return Err(ManeuverError::Invalid {
                    path: p.clone(),
                    field: "name".into(),
                    expected: format!("a name not already used by {}", q.display()),
                    got: m.name.clone(),
                });
            }
        }
        if maneuvers.is_empty() {
            return Err(ManeuverError::Invalid {
                path: dir.to_path_buf(),
                field: "*.json".into(),
                expected: "at least one maneuver file".into(),
                got: "none".into(),
            });
        }
        Ok(Library { maneuvers: maneuvers.into_iter().map(|(m, _)| m).collect() })
    }

    /// The library shipped with the program: `assets/maneuvers`, found by
    /// [`crate::io::shipped`].
    pub fn builtin() -> Result<Self, ManeuverError> {
        Self::load(&crate::io::shipped(LIBRARY_DIR))
    }

    /// The maneuver of a name.
    pub fn get(&self, name: &str) -> Result<&Maneuver, ManeuverError> {
        self.maneuvers
            .iter()
            .find(|m| m.name == name)
            .ok_or_else(|| ManeuverError::Unknown { name: name.into(), known: self.names().join(", ") })
    }

    /// Names by id.
    pub fn names(&self) -> Vec<String> {
        self.maneuvers.iter().map(|m| m.name.clone()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_library_has_the_five_maneuvers_in_the_papers_order() {
        let lib = Library::builtin().unwrap();
        assert_eq!(lib.names(), ["power_loop", "barrel_roll", "split_s", "immelmann", "wall_ride"]);
        assert!(matches!(lib.get("loop"), Err(ManeuverError::Unknown { .. })));
    }

    #[test]
    fn malformed_files_are_rejected_with_file_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let good =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/maneuvers/power_loop.json"))
                .unwrap();
        let cases = [
            (good.replace("\"r\": [1.0", "\"r\": [-1.0"), "params.r"),
            (good.replace("\"aerodm.maneuver\"", "\"aerodm.scene\""), "format"),
            (good.replace("\"keys\"", "\"kees\""), "kees"),
            (good.replace("{ \"r\": 0.7 }", "{ \"q\": 0.7 }"), "radius"),
        ];
        for (i, (text, field)) in cases.iter().enumerate() {
            assert_ne!(text, &good, "case {i} did not change the file");
            let p = dir.path().join(format!("bad{i}.json"));
            std::fs::write(&p, text).unwrap();
            let e = Maneuver::load(&p).unwrap_err().to_string();
            assert!(e.contains(&format!("bad{i}.json")) && e.contains(field), "case {i}: {e}");
        }
    }
}
