//! `aerodm dataset generate`: the expert dataset. For every grid target and maneuver, several
//! random designs ([`crate::maneuver::design`]) are optimized by the trajectory core; those
//! that pass the post-check are sampled every 0.1 s and sliced into primitives (windows that
//! contain the whole maneuver), each also turned by 90°, 180° and 270° about z.
//!
//! Work is split into units (one target × one maneuver, or one target's plain transits for
//! the classifier's negatives), each with its own random generator seeded from the dataset
//! seed and the unit, so the data do not depend on scheduling or on interruptions. Units are
//! grouped into chunks written atomically; a resumed run validates every chunk it finds and
//! generates the missing ones.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::store::{ChunkInfo, Records, StoreError, TrajectoryRecord, read_chunk, read_chunk_info, write_chunk};
use super::{HISTORY, HORIZON, NO_ACTION, Primitive};
use crate::base::{DT, Frames};
use crate::flight::Quadrotor;
use crate::io::{FileError, read_json, write_json};
use crate::maneuver::design::{Design, DesignRules, Placement3, design, design_transit};
use crate::maneuver::{Library, Maneuver};
use crate::optim::report::post_check;
use crate::optim::{Settings, solve};
use crate::progress::Progress;

/// Bumped whenever the generator's output for a configuration changes.
pub const GENERATOR_VERSION: u32 = 1;
/// `format` of `generator.json` and `manifest.json`.
pub const DATASET_FORMAT: &str = "aerodm.dataset";

/// The target grid (design frame: the primitive starts at the origin heading about `+x`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Lower corner (m).
    pub min: [f64; 3],
    /// Upper corner (m).
    pub max: [f64; 3],
    /// Spacing (m).
    pub step: f64,
}

impl Default for Grid {
    /// The paper's: [0, 8] × [−6, 6] × [−1, 1] m every 1 m (351 targets).
    fn default() -> Self {
        Grid { min: [0.0, -6.0, -1.0], max: [8.0, 6.0, 1.0], step: 1.0 }
    }
}

impl Grid {
    /// Every grid point, x fastest.
    pub fn points(&self) -> Vec<[f64; 3]> {
        let n = |k: usize| ((self.max[k] - self.min[k]) / self.step + 1e-9).floor() as usize + 1;
        let mut out = Vec::new();
        for iz in 0..n(2) {
            for iy in 0..n(1) {
                for ix in 0..n(0) {
                    out.push([
                        self.min[0] + ix as f64 * self.step,
                        self.min[1] + iy as f64 * self.step,
                        self.min[2] + iz as f64 * self.step,
                    ]);
                }
            }
        }
        out
    }
}

/// Everything that determines the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateConfig {
    /// Dataset seed.
    pub seed: u64,
    /// Target grid.
    pub grid: Grid,
    /// With `Some(k)`, only `k` targets spread evenly over the grid (a small sample).
    pub limit: Option<usize>,
    /// Designs that must pass and give primitives per target and maneuver …
    pub variants: usize,
    /// … out of at most this many tried.
    pub max_attempts: usize,
    /// Primitives cut from each passed trajectory (before augmentation).
    pub windows: usize,
    /// Plain transits per target (negatives for the classifier; not training data).
    pub transits: usize,
    /// Add the 90°, 180°, 270° z-rotations.
    pub augment: bool,
    /// One target in this many is held out for validation (every maneuver at it).
    pub validation_every: u32,
    /// Units per chunk file.
    pub units_per_chunk: usize,
    /// Shortest primitive (frames) a window may give.
    pub min_length: usize,
    /// Frames (0.1 s each) a window must extend past the maneuver's last key.
    pub exit_margin: usize,
    /// Layout rules shared by the maneuvers.
    pub rules: DesignRules,
    /// Vehicle limits every demonstration is checked against.
    pub vehicle: Quadrotor,
    /// The optimizer aims at limits this fraction tighter (speed, thrust range, body rates),
    /// so that what it returns passes the post-check on the real limits more often.
    pub design_margin: f64,
    /// Optimizer settings of every demonstration.
    pub settings: Settings,
    /// The maneuver library (by id), without the classifier signatures.
    pub maneuvers: Vec<Maneuver>,
}

impl GenerateConfig {
    /// The defaults for a seed and library: 3 passed designs (of at most 15 tried) per target
    /// and maneuver, up to 24 windows each, 4 rotations.
    pub fn new(seed: u64, library: &Library) -> Self {
        GenerateConfig {
            seed,
            grid: Grid::default(),
            limit: None,
            variants: 3,
            max_attempts: 15,
            windows: 24,
            transits: 2,
            augment: true,
            validation_every: 10,
            units_per_chunk: 20,
            min_length: 15,
            exit_margin: 3,
            rules: DesignRules::default(),
            vehicle: Quadrotor::default(),
            design_margin: 0.05,
            // Demonstrations are proposals (their frames' thrust axes and attitudes are what the
            // model learns); post-processing keeps the rotors, so neither the penalty nor the
            // check of the rotors decides a demonstration (and the dataset stays what it was).
            settings: Settings { chi_rotor: 0.0, ..Settings::default() },
            maneuvers: library.maneuvers.iter().map(|m| Maneuver { signature: None, ..m.clone() }).collect(),
        }
    }

    /// Hex SHA-256 of the configuration's JSON: the identity chunks are checked against.
    /// The maneuvers' classifier signatures are not in it ([`new`](Self::new) leaves them
    /// out): they do not change the data.
    pub fn hash(&self) -> String {
        let json = serde_json::to_string(self).expect("config serializes");
        Sha256::digest(json.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The targets used (all grid points, or `limit` of them evenly spread).
    pub fn targets(&self) -> Vec<[f64; 3]> {
        let all = self.grid.points();
        match self.limit {
            Some(k) if k < all.len() => {
                (0..k).map(|i| all[(i * all.len()) / k.max(1) + all.len() / (2 * k.max(1))]).collect()
            }
            _ => all,
        }
    }

    fn maneuver_units(&self) -> usize {
        self.targets().len() * self.maneuvers.len()
    }

    /// Total units: maneuver units, then one transit unit per target (if any transits).
    pub fn units(&self) -> usize {
        self.maneuver_units() + if self.transits > 0 { self.targets().len() } else { 0 }
    }

    /// Number of chunks.
    pub fn chunks(&self) -> usize {
        self.units().div_ceil(self.units_per_chunk.max(1))
    }

    /// Whether grid target `t` is held out for validation.
    pub fn is_validation(&self, t: usize) -> bool {
        self.validation_every > 0 && mix(self.seed, 0x7a11, t as u64).is_multiple_of(self.validation_every as u64)
    }
}

/// A 64-bit mix of three numbers (splitmix64 steps): independent seeds per unit and variant.
fn mix(a: u64, b: u64, c: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ c.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    for _ in 0..2 {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// `generator.json`: written first, checked by every resumed run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratorFile {
    /// [`DATASET_FORMAT`].
    pub format: String,
    /// [`GENERATOR_VERSION`].
    pub generator_version: u32,
    /// [`GenerateConfig::hash`].
    pub config_hash: String,
    /// The configuration.
    pub config: GenerateConfig,
}

/// A generation that cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// A file problem.
    #[error(transparent)]
    File(#[from] FileError),
    /// A chunk problem.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The directory holds another dataset.
    #[error(
        "{path}: this directory holds a different dataset ({what}); use another --out, or the same settings to resume it"
    )]
    Foreign {
        /// `generator.json` of the directory.
        path: PathBuf,
        /// How it differs.
        what: String,
    },
}

/// Time of each waypoint along an optimized trajectory.
fn waypoint_times(traj: &crate::minco::Trajectory) -> Vec<f64> {
    let mut t = traj.piece_starts();
    t.push(traj.duration());
    t
}

/// Start and end frames of the primitives to cut: the designed one (start waypoint to
/// target) first, then random ones. Every window contains the maneuver's keys and its
/// aerobatic core (`core`: first and last frame tilted beyond 50°, if any) with at least
/// `exit_margin` frames of margin on either side, so the whole maneuver is in the primitive.
pub fn windows(
    design: &Design,
    times: &[f64],
    frames: usize,
    core: Option<(usize, usize)>,
    cfg: &GenerateConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, usize)> {
    let frame_at = |t: f64| (t / DT).round() as usize;
    let mut s_max = (times[design.keys.0] / DT).floor() as usize;
    let mut e_min = (times[design.keys.1] / DT).ceil() as usize + cfg.exit_margin;
    if let Some((c0, c1)) = core {
        s_max = s_max.min(c0.saturating_sub(cfg.exit_margin));
        e_min = e_min.max(c1 + cfg.exit_margin);
    }
    let s_min = HISTORY - 1;
    let ok = |s: usize, e: usize| {
        s >= s_min && s <= s_max && e >= e_min && e < frames && e > s && e - s <= HORIZON && e - s >= cfg.min_length
    };
    let mut out = Vec::new();
    let designed = (frame_at(times[design.start_index]).max(s_min), frame_at(times[design.target_index]));
    if ok(designed.0, designed.1) {
        out.push(designed);
    }
    if s_max < s_min {
        return out;
    }
    let mut tries = 0;
    while out.len() < cfg.windows && tries < 20 * cfg.windows {
        tries += 1;
        let s = rng.random_range(s_min..=s_max);
        let (lo, hi) = (e_min.max(s + cfg.min_length), (s + HORIZON).min(frames.saturating_sub(1)));
        if lo > hi {
            continue;
        }
        let e = rng.random_range(lo..=hi);
        if ok(s, e) && !out.contains(&(s, e)) {
            out.push((s, e));
        }
    }
    out
}

/// What one unit gave.
struct UnitOutput {
    records: Records,
    trajectories: Vec<TrajectoryRecord>,
}

/// A design, optimized and cut: the primitives (before augmentation) and its record.
pub struct Demonstration {
    /// The primitives, in the order cut.
    pub primitives: Vec<Primitive>,
    /// The optimization's record.
    pub record: TrajectoryRecord,
    /// The optimized trajectory placed in the world, if it passed.
    pub trajectory: Option<crate::minco::Trajectory>,
}

/// Optimizes one design and cuts it (no primitives if it failed the post-check).
pub fn demonstrate(
    d: &Design,
    action: u32,
    name: &str,
    id: u32,
    target_index: u32,
    cfg: &GenerateConfig,
    rng: &mut ChaCha8Rng,
) -> Demonstration {
    let mut problem = d.problem.clone();
    problem.vehicle = cfg.vehicle;
    problem.settings = cfg.settings;
    let mut aimed = problem.clone();
    let (q, k) = (&mut aimed.vehicle, 1.0 - cfg.design_margin);
    q.v_max *= k;
    q.thrust_max *= k;
    q.thrust_min /= k;
    q.omega_xy_max *= k;
    q.omega_z_max *= k;
    let mut record = TrajectoryRecord {
        id,
        maneuver: name.into(),
        target_index,
        passed: false,
        failed: Vec::new(),
        duration: 0.0,
        max_speed: 0.0,
        thrust: [0.0, 0.0],
        max_omega_xy: 0.0,
        max_omega_z: 0.0,
        windows: 0,
        seconds: 0.0,
    };
    let sol = match solve(&aimed) {
        Ok(mut s) => {
            let (stages, retries, seconds) =
                (std::mem::take(&mut s.report.stages), s.report.retries, s.report.total_seconds);
            s.report = post_check(&problem, &s.trajectory);
            (s.report.stages, s.report.retries, s.report.total_seconds) = (stages, retries, seconds);
            s
        }
        Err(e) => {
            record.failed.push(format!("invalid problem: {e}"));
            return Demonstration { primitives: Vec::new(), record, trajectory: None };
        }
    };
    let r = &sol.report;
    record.passed = r.passed_but_rotors();
    record.failed = r
        .violations
        .iter()
        .filter(|v| v.constraint != crate::optim::report::ROTOR_THRUST)
        .map(|v| v.constraint.clone())
        .collect();
    record.duration = r.duration;
    record.max_speed = r.max_speed;
    record.thrust = [r.thrust_min, r.thrust_max];
    record.max_omega_xy = r.max_omega_xy;
    record.max_omega_z = r.max_omega_z;
    record.seconds = r.total_seconds;
    if !record.passed {
        return Demonstration { primitives: Vec::new(), record, trajectory: None };
    }
    let placed = d.place.place(&sol.trajectory);
    let Some(sampled) = Frames::from_trajectory(&placed, &problem.vehicle) else {
        record.passed = false;
        record.failed.push("singular attitude at a frame".into());
        return Demonstration { primitives: Vec::new(), record, trajectory: None };
    };
    let times = waypoint_times(&placed);
    let cos_core = crate::maneuver::classify::CORE_TILT_DEG.to_radians().cos();
    let tilted: Vec<usize> = (0..sampled.len()).filter(|&k| sampled.rot[k][(2, 2)] < cos_core).collect();
    let core = tilted.first().zip(tilted.last()).map(|(a, b)| (*a, *b));
    let primitives: Vec<Primitive> =
        windows(d, &times, sampled.len(), if action == NO_ACTION { None } else { core }, cfg, rng)
            .into_iter()
            .filter_map(|(s, e)| Primitive::slice(&sampled, s, e, action))
            .collect();
    record.windows = primitives.len() as u32;
    Demonstration { primitives, record, trajectory: Some(placed) }
}

fn run_unit(cfg: &GenerateConfig, targets: &[[f64; 3]], unit: usize) -> UnitOutput {
    let mu = cfg.maneuver_units();
    let nm = cfg.maneuvers.len();
    let (t, maneuver) = if unit < mu { (unit / nm, Some(&cfg.maneuvers[unit % nm])) } else { (unit - mu, None) };
    let variants = if maneuver.is_some() { cfg.variants } else { cfg.transits };
    let target = Vector3::from(targets[t]);
    let split = u8::from(cfg.is_validation(t));
    let place = Placement3::default();
    let mut records = Records::default();
    let mut trajectories = Vec::new();
    let rotations = if cfg.augment { 4 } else { 1 };
    // Designs are tried in a fixed order until `variants` have passed and given primitives
    // (or `max_attempts` were tried), so maneuvers the optimizer finds harder, or that fit
    // the 6 s window less often, are not under-represented.
    let attempts = if maneuver.is_some() { cfg.max_attempts.max(variants) } else { variants };
    let mut passed = 0;
    for v in 0..attempts {
        if passed >= variants {
            break;
        }
        let id = (unit * cfg.max_attempts.max(cfg.variants).max(cfg.transits) + v) as u32;
        let mut rng = ChaCha8Rng::seed_from_u64(mix(cfg.seed, unit as u64, v as u64));
        let (d, action, name) = match maneuver {
            Some(m) => (design(m, target, &cfg.rules, &place, &mut rng), m.id, m.name.as_str()),
            None => (design_transit(target, &cfg.rules, &place, &mut rng), NO_ACTION, "transit"),
        };
        let demo = demonstrate(&d, action, name, id, t as u32, cfg, &mut rng);
        for p in &demo.primitives {
            for k in 0..rotations {
                records.push(&p.rotated(k), split, id);
            }
        }
        passed += usize::from(demo.record.passed && !demo.primitives.is_empty());
        trajectories.push(demo.record);
    }
    UnitOutput { records, trajectories }
}

/// File name of chunk `c`.
pub fn chunk_name(c: usize) -> String {
    format!("chunk_{c:05}.safetensors")
}

/// Generates (or resumes) the dataset in `dir`; returns the manifest written at the end.
pub fn generate(dir: &Path, cfg: &GenerateConfig) -> Result<super::manifest::Manifest, GenerateError> {
    std::fs::create_dir_all(dir).map_err(|e| FileError::Write { path: dir.to_path_buf(), source: e })?;
    let gen_path = dir.join("generator.json");
    let hash = cfg.hash();
    if gen_path.exists() {
        let old: GeneratorFile = read_json(&gen_path)?;
        if old.config.seed != cfg.seed {
            return Err(GenerateError::Foreign {
                path: gen_path,
                what: format!("seed {} where --seed {} was asked", old.config.seed, cfg.seed),
            });
        }
        if old.generator_version != GENERATOR_VERSION || old.config_hash != hash {
            return Err(GenerateError::Foreign {
                path: gen_path,
                what: format!(
                    "generator version {} / configuration {} where this run has version {GENERATOR_VERSION} / {} (settings, limits or maneuver files differ)",
                    old.generator_version,
                    &old.config_hash[..12.min(old.config_hash.len())],
                    &hash[..12]
                ),
            });
        }
    } else {
        let file = GeneratorFile {
            format: DATASET_FORMAT.into(),
            generator_version: GENERATOR_VERSION,
            config_hash: hash.clone(),
            config: cfg.clone(),
        };
        write_json(&gen_path, &file, false)?;
    }
    // Leftovers of an interrupted atomic write are never chunks; remove them.
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.starts_with('.') && name.contains(".tmp") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let targets = cfg.targets();
    let n_chunks = cfg.chunks();
    let mut done = Vec::new();
    for c in 0..n_chunks {
        let path = dir.join(chunk_name(c));
        if path.exists() {
            let info = read_chunk_info(&path)?;
            let units = chunk_units(cfg, c);
            if info.config_hash != hash || info.seed != cfg.seed || info.chunk as usize != c || info.units != units {
                return Err(StoreError::Corrupt {
                    path,
                    reason: "written by a different configuration or for another chunk".into(),
                }
                .into());
            }
            done.push(c);
        }
    }
    let resumed_units: u64 = done.iter().map(|&c| (chunk_units(cfg, c)[1] - chunk_units(cfg, c)[0]) as u64).sum();
    if !done.is_empty() {
        eprintln!("resuming: {} of {n_chunks} chunks already in {}", done.len(), dir.display());
    }
    let mut progress = Progress::new("units", cfg.units() as u64, resumed_units);
    let mut primitives_this_run = 0u64;
    for c in 0..n_chunks {
        if done.contains(&c) {
            continue;
        }
        let started = std::time::Instant::now();
        let [u0, u1] = chunk_units(cfg, c);
        let outputs: Vec<UnitOutput> =
            (u0 as usize..u1 as usize).into_par_iter().map(|u| run_unit(cfg, &targets, u)).collect();
        let mut records = Records::default();
        let mut trajectories = Vec::new();
        for o in outputs {
            records.extend(&o.records);
            trajectories.extend(o.trajectories);
        }
        let info = ChunkInfo {
            generator_version: GENERATOR_VERSION,
            seed: cfg.seed,
            config_hash: hash.clone(),
            chunk: c as u32,
            units: [u0, u1],
            records: records.len() as u64,
            seconds: started.elapsed().as_secs_f64(),
            trajectories,
        };
        write_chunk(&dir.join(chunk_name(c)), &records, &info)?;
        primitives_this_run += records.len() as u64;
        let passed = info.trajectories.iter().filter(|t| t.passed).count();
        progress.advance(
            (u1 - u0) as u64,
            &format!(
                "chunk {c}: {passed}/{} passed, {} primitives ({:.0} primitives/s this run)",
                info.trajectories.len(),
                records.len(),
                primitives_this_run as f64 / progress.elapsed().max(1e-9)
            ),
        );
    }
    let manifest = super::manifest::build_manifest(dir, cfg)?;
    write_json(&dir.join("manifest.json"), &manifest, true)?;
    Ok(manifest)
}

/// Units `[first, last)` of chunk `c`.
pub fn chunk_units(cfg: &GenerateConfig, c: usize) -> [u32; 2] {
    let k = cfg.units_per_chunk.max(1);
    [(c * k) as u32, ((c + 1) * k).min(cfg.units()) as u32]
}

/// Reads every chunk of a finished dataset directory in order (maneuvers and transits).
pub fn read_all(dir: &Path, cfg: &GenerateConfig) -> Result<(Records, Vec<ChunkInfo>), GenerateError> {
    let mut all = Records::default();
    let mut infos = Vec::new();
    for c in 0..cfg.chunks() {
        let (r, i) = read_chunk(&dir.join(chunk_name(c)))?;
        all.extend(&r);
        infos.push(i);
    }
    Ok((all, infos))
}
