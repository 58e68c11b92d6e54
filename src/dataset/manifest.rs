//! The manifest written after generation and `aerodm dataset stats`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::expert::{DATASET_FORMAT, GENERATOR_VERSION, GenerateConfig, GenerateError, GeneratorFile, chunk_name};
use super::store::{ChunkInfo, Records, read_chunk};
use super::{HISTORY, HORIZON, NO_ACTION};
use crate::base::FRAME_DIM;
use crate::flight::Quadrotor;
use crate::io::{FileError, read_json};
use crate::maneuver::classify::{Classifier, NONE};

/// How positions and rotations are expressed (also in the module docs).
pub const FRAME_CONVENTION: &str = "frame x = [s, p, r6] every 0.1 s; s = 0 real, 1 padding (padding repeats the last real state); \
p = position (m) relative to the last history frame, in world axes (z up); r6 = first two columns of the world attitude R_wb; \
history = 5 frames ending at the primitive's start (the last is the origin); target = position of the last real frame.";

/// One chunk as listed in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkEntry {
    /// File name in the dataset directory.
    pub file: String,
    /// Primitives it holds.
    pub records: u64,
    /// Units `[first, last)`.
    pub units: [u32; 2],
}

/// Counts for one maneuver (or the transits).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ManeuverCounts {
    /// Designs optimized.
    pub designs: u64,
    /// Passed the post-check (only these give primitives).
    pub passed: u64,
    /// Share of designs that failed.
    pub failure_rate: f64,
    /// What failed, by constraint (a design may fail several).
    pub failures_by_constraint: BTreeMap<String, u64>,
    /// Primitives (after augmentation).
    pub primitives: u64,
}

/// Per-channel statistics over the training split's maneuver primitives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Mean of each frame value over the history frames.
    pub history_mean: [f64; FRAME_DIM],
    /// Standard deviation of each frame value over the history frames.
    pub history_std: [f64; FRAME_DIM],
    /// Mean of each frame value over the primitive frames (padding included: the model
    /// outputs them).
    pub frames_mean: [f64; FRAME_DIM],
    /// Standard deviation over the primitive frames.
    pub frames_std: [f64; FRAME_DIM],
    /// Mean of the target.
    pub target_mean: [f64; 3],
    /// Standard deviation of the target.
    pub target_std: [f64; 3],
}

/// The train/validation split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Split {
    /// Training primitives (maneuvers).
    pub train: u64,
    /// Validation primitives (maneuvers), all from held-out grid targets.
    pub validation: u64,
    /// The held-out grid targets (design frame).
    pub validation_targets: Vec<[f64; 3]>,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`DATASET_FORMAT`].
    pub format: String,
    /// Manifest version (1).
    pub version: u32,
    /// Generator version.
    pub generator_version: u32,
    /// Dataset seed.
    pub seed: u64,
    /// Identity of the configuration (`generator.json` holds it in full).
    pub config_hash: String,
    /// [`FRAME_CONVENTION`].
    pub frame_convention: String,
    /// Action names by id.
    pub actions: Vec<String>,
    /// The chunk files.
    pub chunks: Vec<ChunkEntry>,
    /// Maneuver primitives (after augmentation): the training data.
    pub primitives: u64,
    /// Transit primitives (classifier negatives, action = none).
    pub transit_primitives: u64,
    /// Counts per maneuver, and `transit`.
    pub per_maneuver: BTreeMap<String, ManeuverCounts>,
    /// Train/validation split.
    pub split: Split,
    /// Normalization statistics.
    pub normalization: Normalization,
    /// Vehicle limits every stored trajectory passed.
    pub limits: Quadrotor,
    /// Sum of the chunks' generation wall times (s), across resumed runs.
    pub generation_seconds: f64,
    /// Primitives (all) per second of generation.
    pub primitives_per_second: f64,
}

#[derive(Default)]
struct Moments {
    n: f64,
    sum: Vec<f64>,
    sq: Vec<f64>,
}

impl Moments {
    fn new(dim: usize) -> Self {
        Moments { n: 0.0, sum: vec![0.0; dim], sq: vec![0.0; dim] }
    }
    fn add(&mut self, v: &[f32]) {
        self.n += 1.0;
        for (k, x) in v.iter().enumerate() {
            self.sum[k] += *x as f64;
            self.sq[k] += (*x as f64) * (*x as f64);
        }
    }
    fn mean_std<const D: usize>(&self) -> ([f64; D], [f64; D]) {
        let n = self.n.max(1.0);
        let mean: [f64; D] = std::array::from_fn(|k| self.sum[k] / n);
        let std: [f64; D] = std::array::from_fn(|k| (self.sq[k] / n - mean[k] * mean[k]).max(0.0).sqrt());
        (mean, std)
    }
}

/// Reads every chunk of `dir` (validating each) and summarizes them.
pub fn build_manifest(dir: &Path, cfg: &GenerateConfig) -> Result<Manifest, GenerateError> {
    let mut chunks = Vec::new();
    let mut per: BTreeMap<String, ManeuverCounts> = BTreeMap::new();
    let (mut hist, mut frames, mut target) = (Moments::new(FRAME_DIM), Moments::new(FRAME_DIM), Moments::new(3));
    let (mut primitives, mut transit_primitives, mut train, mut validation) = (0u64, 0u64, 0u64, 0u64);
    let mut seconds = 0.0;
    let names: Vec<String> = cfg.maneuvers.iter().map(|m| m.name.clone()).collect();
    for c in 0..cfg.chunks() {
        let file = chunk_name(c);
        let (r, info) = read_chunk(&dir.join(&file))?;
        seconds += info.seconds;
        count_trajectories(&info, &mut per);
        for i in 0..r.len() {
            let name = if r.action[i] == NO_ACTION {
                "transit".to_string()
            } else {
                names.get(r.action[i] as usize).cloned().unwrap_or_default()
            };
            per.entry(name).or_default().primitives += 1;
            if r.action[i] == NO_ACTION {
                transit_primitives += 1;
                continue;
            }
            primitives += 1;
            if r.split[i] == 1 {
                validation += 1;
                continue;
            }
            train += 1;
            for k in 0..HISTORY {
                hist.add(&r.history[(i * HISTORY + k) * FRAME_DIM..(i * HISTORY + k + 1) * FRAME_DIM]);
            }
            for k in 0..HORIZON {
                frames.add(&r.frames[(i * HORIZON + k) * FRAME_DIM..(i * HORIZON + k + 1) * FRAME_DIM]);
            }
            target.add(&r.target[3 * i..3 * i + 3]);
        }
        chunks.push(ChunkEntry { file, records: info.records, units: info.units });
    }
    for c in per.values_mut() {
        c.failure_rate = if c.designs > 0 { 1.0 - c.passed as f64 / c.designs as f64 } else { 0.0 };
    }
    let (history_mean, history_std) = hist.mean_std::<FRAME_DIM>();
    let (frames_mean, frames_std) = frames.mean_std::<FRAME_DIM>();
    let (target_mean, target_std) = target.mean_std::<3>();
    let targets = cfg.targets();
    Ok(Manifest {
        format: DATASET_FORMAT.into(),
        version: 1,
        generator_version: GENERATOR_VERSION,
        seed: cfg.seed,
        config_hash: cfg.hash(),
        frame_convention: FRAME_CONVENTION.into(),
        actions: names,
        chunks,
        primitives,
        transit_primitives,
        per_maneuver: per,
        split: Split {
            train,
            validation,
            validation_targets: (0..targets.len()).filter(|&t| cfg.is_validation(t)).map(|t| targets[t]).collect(),
        },
        normalization: Normalization { history_mean, history_std, frames_mean, frames_std, target_mean, target_std },
        limits: cfg.vehicle,
        generation_seconds: seconds,
        primitives_per_second: (primitives + transit_primitives) as f64 / seconds.max(1e-9),
    })
}

fn count_trajectories(info: &ChunkInfo, per: &mut BTreeMap<String, ManeuverCounts>) {
    for t in &info.trajectories {
        let c = per.entry(t.maneuver.clone()).or_default();
        c.designs += 1;
        if t.passed {
            c.passed += 1;
        } else {
            for f in &t.failed {
                *c.failures_by_constraint.entry(f.clone()).or_default() += 1;
            }
        }
    }
}

/// A finished dataset: its configuration, manifest and records.
pub struct Dataset {
    /// From `generator.json`.
    pub config: GenerateConfig,
    /// From `manifest.json`.
    pub manifest: Manifest,
    /// All records (maneuvers and transits), in chunk order.
    pub records: Records,
    /// The chunks' descriptions.
    pub chunks: Vec<ChunkInfo>,
}

impl Dataset {
    /// Opens a finished dataset directory (after `generate` wrote its manifest), validating
    /// every chunk against it.
    pub fn open(dir: &Path) -> Result<Dataset, GenerateError> {
        let generator: GeneratorFile = read_json(&dir.join("generator.json"))?;
        let manifest_path = dir.join("manifest.json");
        if !manifest_path.exists() {
            return Err(FileError::Read {
                path: manifest_path,
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "no manifest: the generation has not finished (run `aerodm dataset generate` again to resume it)",
                ),
            }
            .into());
        }
        let manifest: Manifest = read_json(&manifest_path)?;
        if manifest.config_hash != generator.config_hash {
            return Err(GenerateError::Foreign {
                path: manifest_path,
                what: "manifest and generator.json describe different configurations".into(),
            });
        }
        let (records, chunks) = super::expert::read_all(dir, &generator.config)?;
        for (c, i) in chunks.iter().enumerate() {
            if i.config_hash != manifest.config_hash {
                return Err(GenerateError::Store(super::store::StoreError::Corrupt {
                    path: dir.join(chunk_name(c)),
                    reason: "written by a different configuration".into(),
                }));
            }
        }
        Ok(Dataset { config: generator.config, manifest, records, chunks })
    }
}

/// Largest values over the stored (passed) trajectories, against the limits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Extremes {
    /// Maximum speed (m/s) and its limit.
    pub max_speed: [f64; 2],
    /// Minimum thrust (m/s²) and its limit.
    pub min_thrust: [f64; 2],
    /// Maximum thrust (m/s²) and its limit.
    pub max_thrust: [f64; 2],
    /// Maximum |ω_xy| (rad/s) and its limit.
    pub max_omega_xy: [f64; 2],
    /// Maximum |ω_z| (rad/s) and its limit.
    pub max_omega_z: [f64; 2],
    /// Whether every stored trajectory passed the post-check (which allows the settings'
    /// `limit_tolerance` over each limit).
    pub all_passed: bool,
}

/// `aerodm dataset stats`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    /// Dataset seed.
    pub seed: u64,
    /// Counts per maneuver (and transit), with the optimizer's failure share.
    pub per_maneuver: BTreeMap<String, ManeuverCounts>,
    /// Optimizer success rate over all designs.
    pub success_rate: f64,
    /// Histogram of primitive lengths (frames) per maneuver, in bins of 5 frames
    /// (`[0]` = 1–5, …, `[11]` = 56–60).
    pub length_histogram: BTreeMap<String, Vec<u64>>,
    /// Median length (frames) per maneuver.
    pub median_length: BTreeMap<String, u32>,
    /// Extremes over the stored trajectories.
    pub extremes: Extremes,
    /// Classifier confusion: `confusion[true][predicted]` counts over every primitive.
    pub confusion: BTreeMap<String, BTreeMap<String, u64>>,
    /// Share of each true class the classifier names correctly.
    pub classifier_accuracy: BTreeMap<String, f64>,
    /// Primitives (training, after augmentation), and the split.
    pub primitives: u64,
    /// Train/validation counts.
    pub split: [u64; 2],
    /// Generation wall time (s) and throughput (primitives/s).
    pub generation: [f64; 2],
}

/// Computes the statistics of an opened dataset (the classifier runs on every primitive).
pub fn stats(ds: &Dataset, classifier: &Classifier) -> Stats {
    use rayon::prelude::*;
    let names = &ds.manifest.actions;
    let class_name = |a: u32| {
        if a == NO_ACTION {
            "transit".to_string()
        } else {
            names.get(a as usize).cloned().unwrap_or_else(|| format!("#{a}"))
        }
    };
    let r = &ds.records;
    let predicted: Vec<String> =
        (0..r.len()).into_par_iter().map(|i| classifier.classify(&r.get(i).flown_frames()).to_string()).collect();
    let mut confusion: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    let mut lengths: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    for i in 0..r.len() {
        let truth = class_name(r.action[i]);
        *confusion.entry(truth.clone()).or_default().entry(predicted[i].clone()).or_default() += 1;
        lengths.entry(truth).or_default().push(r.length[i]);
    }
    let classifier_accuracy = confusion
        .iter()
        .map(|(t, row)| {
            let want = if t == "transit" { NONE } else { t.as_str() };
            let total: u64 = row.values().sum();
            (t.clone(), row.get(want).copied().unwrap_or(0) as f64 / total.max(1) as f64)
        })
        .collect();
    let length_histogram = lengths
        .iter()
        .map(|(k, v)| {
            let mut h = vec![0u64; HORIZON.div_ceil(5)];
            for &l in v {
                h[((l.max(1) - 1) / 5) as usize] += 1;
            }
            (k.clone(), h)
        })
        .collect();
    let median_length = lengths
        .iter_mut()
        .map(|(k, v)| {
            v.sort_unstable();
            (k.clone(), v[v.len() / 2])
        })
        .collect();
    let q = &ds.config.vehicle;
    let mut ex = Extremes {
        max_speed: [0.0, q.v_max],
        min_thrust: [f64::INFINITY, q.thrust_min],
        max_thrust: [0.0, q.thrust_max],
        max_omega_xy: [0.0, q.omega_xy_max],
        max_omega_z: [0.0, q.omega_z_max],
        all_passed: true,
    };
    let stored: std::collections::HashSet<u32> = r.trajectory.iter().copied().collect();
    for t in ds.chunks.iter().flat_map(|c| &c.trajectories).filter(|t| stored.contains(&t.id)) {
        ex.all_passed &= t.passed;
        ex.max_speed[0] = ex.max_speed[0].max(t.max_speed);
        ex.min_thrust[0] = ex.min_thrust[0].min(t.thrust[0]);
        ex.max_thrust[0] = ex.max_thrust[0].max(t.thrust[1]);
        ex.max_omega_xy[0] = ex.max_omega_xy[0].max(t.max_omega_xy);
        ex.max_omega_z[0] = ex.max_omega_z[0].max(t.max_omega_z);
    }
    let (designs, passed) = ds.manifest.per_maneuver.values().fold((0, 0), |(d, p), c| (d + c.designs, p + c.passed));
    Stats {
        seed: ds.manifest.seed,
        per_maneuver: ds.manifest.per_maneuver.clone(),
        success_rate: passed as f64 / designs.max(1) as f64,
        length_histogram,
        median_length,
        extremes: ex,
        confusion,
        classifier_accuracy,
        primitives: ds.manifest.primitives,
        split: [ds.manifest.split.train, ds.manifest.split.validation],
        generation: [ds.manifest.generation_seconds, ds.manifest.primitives_per_second],
    }
}
