//! Dataset files: safetensors chunks of primitives (struct of arrays) with the chunk's own
//! description in the safetensors metadata, written atomically so an interrupted run leaves
//! either a whole chunk or none.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use super::{HISTORY, HORIZON, Primitive};
use crate::base::{FRAME_DIM, Frame};
use crate::io::{FileError, write_atomic};

/// Metadata key holding a chunk's [`ChunkInfo`] as JSON.
pub const CHUNK_META_KEY: &str = "aerodm";

/// A dataset file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Reading or writing failed.
    #[error(transparent)]
    File(#[from] FileError),
    /// The file is not a valid chunk.
    #[error(
        "{path}: corrupt or foreign dataset chunk: {reason} (delete it and run `aerodm dataset generate` again with the same --seed to regenerate it)"
    )]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Columns of primitives.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Records {
    /// `[N, HISTORY, FRAME_DIM]`.
    pub history: Vec<f32>,
    /// `[N, HORIZON, FRAME_DIM]`.
    pub frames: Vec<f32>,
    /// `[N, 3]`.
    pub target: Vec<f32>,
    /// `[N]`.
    pub action: Vec<u32>,
    /// `[N]`.
    pub length: Vec<u32>,
    /// `[N]`: 0 training, 1 validation.
    pub split: Vec<u8>,
    /// `[N]`: the trajectory each primitive was cut from (unique within a dataset).
    pub trajectory: Vec<u32>,
}

/// What one optimized demonstration gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    /// Dataset-wide trajectory id.
    pub id: u32,
    /// Maneuver name, or `transit`.
    pub maneuver: String,
    /// Index of the grid target.
    pub target_index: u32,
    /// Whether it passed the post-check (only passed ones give primitives).
    pub passed: bool,
    /// What failed, if it did not pass.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub failed: Vec<String>,
    /// Duration (s).
    pub duration: f64,
    /// Maximum speed (m/s).
    pub max_speed: f64,
    /// Thrust range (m/s²).
    pub thrust: [f64; 2],
    /// Maximum |ω_xy| (rad/s).
    pub max_omega_xy: f64,
    /// Maximum |ω_z| (rad/s).
    pub max_omega_z: f64,
    /// Primitives before augmentation.
    pub windows: u32,
    /// Optimization wall time (s).
    pub seconds: f64,
}

/// The description of one chunk, stored inside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkInfo {
    /// Generator version that wrote it.
    pub generator_version: u32,
    /// Dataset seed.
    pub seed: u64,
    /// Hash of the generator configuration (everything that changes the data).
    pub config_hash: String,
    /// Chunk index.
    pub chunk: u32,
    /// Units `[first, last)` it covers.
    pub units: [u32; 2],
    /// Primitives it holds.
    pub records: u64,
    /// Wall time (s) it took to generate.
    pub seconds: f64,
    /// Every optimization it ran, passed or not.
    pub trajectories: Vec<TrajectoryRecord>,
}

impl Records {
    /// Number of primitives.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// Appends one primitive.
    pub fn push(&mut self, p: &Primitive, split: u8, trajectory: u32) {
        self.history.extend(p.history.iter().flatten());
        self.frames.extend(p.frames.iter().flatten());
        self.target.extend(p.target);
        self.action.push(p.action);
        self.length.push(p.length);
        self.split.push(split);
        self.trajectory.push(trajectory);
    }

    /// Appends all of another's.
    pub fn extend(&mut self, o: &Records) {
        self.history.extend(&o.history);
        self.frames.extend(&o.frames);
        self.target.extend(&o.target);
        self.action.extend(&o.action);
        self.length.extend(&o.length);
        self.split.extend(&o.split);
        self.trajectory.extend(&o.trajectory);
    }

    /// Primitive `i`.
    pub fn get(&self, i: usize) -> Primitive {
        let h = &self.history[i * HISTORY * FRAME_DIM..(i + 1) * HISTORY * FRAME_DIM];
        let f = &self.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM];
        let frame = |s: &[f32], k: usize| -> Frame { std::array::from_fn(|j| s[k * FRAME_DIM + j]) };
        Primitive {
            history: std::array::from_fn(|k| frame(h, k)),
            frames: std::array::from_fn(|k| frame(f, k)),
            target: [self.target[3 * i], self.target[3 * i + 1], self.target[3 * i + 2]],
            action: self.action[i],
            length: self.length[i],
        }
    }

    /// Serializes to safetensors bytes with `meta` under [`CHUNK_META_KEY`].
    pub fn to_safetensors(&self, meta: &str) -> Vec<u8> {
        let n = self.len();
        let bytes_f32 = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let bytes_u32 = |v: &[u32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let columns: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            ("history", Dtype::F32, vec![n, HISTORY, FRAME_DIM], bytes_f32(&self.history)),
            ("frames", Dtype::F32, vec![n, HORIZON, FRAME_DIM], bytes_f32(&self.frames)),
            ("target", Dtype::F32, vec![n, 3], bytes_f32(&self.target)),
            ("action", Dtype::U32, vec![n], bytes_u32(&self.action)),
            ("length", Dtype::U32, vec![n], bytes_u32(&self.length)),
            ("split", Dtype::U8, vec![n], self.split.clone()),
            ("trajectory", Dtype::U32, vec![n], bytes_u32(&self.trajectory)),
        ];
        let views: Vec<(&str, TensorView<'_>)> = columns
            .iter()
            .map(|(name, dt, shape, data)| {
                (*name, TensorView::new(*dt, shape.clone(), data).expect("shapes match the column lengths"))
            })
            .collect();
        let meta = HashMap::from([(CHUNK_META_KEY.to_string(), meta.to_string())]);
        safetensors::tensor::serialize(views, Some(meta)).expect("a chunk's header is far below the safetensors limit")
    }

    /// Parses safetensors bytes written by [`to_safetensors`](Self::to_safetensors); returns
    /// the records and the metadata string.
    pub fn from_safetensors(path: &Path, bytes: &[u8]) -> Result<(Records, String), StoreError> {
        let corrupt = |reason: String| StoreError::Corrupt { path: path.to_path_buf(), reason };
        let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(format!("not a safetensors file: {e}")))?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(e.to_string()))?;
        let meta = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(CHUNK_META_KEY))
            .cloned()
            .ok_or_else(|| corrupt(format!("no `{CHUNK_META_KEY}` metadata")))?;
        let n = st
            .tensor("action")
            .map_err(|e| corrupt(format!("tensor `action`: {e}")))?
            .shape()
            .first()
            .copied()
            .unwrap_or(0);
        let column = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<&[u8], StoreError> {
            let t = st.tensor(name).map_err(|e| corrupt(format!("tensor `{name}`: {e}")))?;
            if t.dtype() != dtype || t.shape() != shape {
                return Err(corrupt(format!(
                    "tensor `{name}`: expected {dtype:?} {shape:?}, got {:?} {:?}",
                    t.dtype(),
                    t.shape()
                )));
            }
            Ok(t.data())
        };
        let f32s = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        };
        let u32s = |b: &[u8]| -> Vec<u32> {
            b.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        };
        let r = Records {
            history: f32s(column("history", Dtype::F32, &[n, HISTORY, FRAME_DIM])?),
            frames: f32s(column("frames", Dtype::F32, &[n, HORIZON, FRAME_DIM])?),
            target: f32s(column("target", Dtype::F32, &[n, 3])?),
            action: u32s(column("action", Dtype::U32, &[n])?),
            length: u32s(column("length", Dtype::U32, &[n])?),
            split: column("split", Dtype::U8, &[n])?.to_vec(),
            trajectory: u32s(column("trajectory", Dtype::U32, &[n])?),
        };
        if let Some(i) = r.length.iter().position(|&l| l == 0 || l as usize > HORIZON) {
            return Err(corrupt(format!("record {i}: length {} outside 1..={HORIZON}", r.length[i])));
        }
        if let Some(i) = r.frames.iter().position(|x| !x.is_finite()) {
            return Err(corrupt(format!("record {}: a non-finite frame value", i / (HORIZON * FRAME_DIM))));
        }
        // A NaN in a history or a target would reach the training loss as silently as one in
        // the frames.
        if let Some(i) = r.history.iter().position(|x| !x.is_finite()) {
            return Err(corrupt(format!("record {}: a non-finite history value", i / (HISTORY * FRAME_DIM))));
        }
        if let Some(i) = r.target.iter().position(|x| !x.is_finite()) {
            return Err(corrupt(format!("record {}: a non-finite target", i / 3)));
        }
        if let Some(i) = r.split.iter().position(|&s| s > 1) {
            return Err(corrupt(format!("record {i}: split {} (expected 0, training, or 1, validation)", r.split[i])));
        }
        Ok((r, meta))
    }
}

/// Writes a chunk atomically.
pub fn write_chunk(path: &Path, records: &Records, info: &ChunkInfo) -> Result<(), StoreError> {
    let meta = serde_json::to_string(info).expect("chunk info serializes");
    write_atomic(path, &records.to_safetensors(&meta), true)?;
    Ok(())
}

/// Reads a chunk and its description.
pub fn read_chunk(path: &Path) -> Result<(Records, ChunkInfo), StoreError> {
    let bytes = std::fs::read(path).map_err(|e| FileError::Read { path: path.to_path_buf(), source: e })?;
    let (records, meta) = Records::from_safetensors(path, &bytes)?;
    let info: ChunkInfo = serde_json::from_str(&meta)
        .map_err(|e| StoreError::Corrupt { path: path.to_path_buf(), reason: format!("metadata: {e}") })?;
    if info.records as usize != records.len() {
        return Err(StoreError::Corrupt {
            path: path.to_path_buf(),
            reason: format!("metadata says {} records, the tensors hold {}", info.records, records.len()),
        });
    }
    Ok((records, info))
}

/// Reads a chunk's description after validating the whole chunk (what a resumed run does
/// with every chunk it keeps).
pub fn read_chunk_info(path: &Path) -> Result<ChunkInfo, StoreError> {
    read_chunk(path).map(|(_, i)| i)
}
