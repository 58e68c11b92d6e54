//! The AeroDM denoiser (paper Sec. III-C/D): a pre-LayerNorm transformer over the 5 history
//! frames and the 60 noisy frames (self-attention between them) with the conditions — step,
//! target, action — as three tokens for cross-attention; it predicts the clean primitive.
//! The architecture is specified in DESIGN.md ("The denoiser") and mirrored by
//! `bench/torch_reference.py`; parameter names are the same in both.

pub mod fast;
pub mod guidance;
pub mod kernels;
pub mod model;
pub mod quality;
pub mod sampler;
pub mod schedule;
pub mod train;

pub use model::{Backend, Batch, BlockWeights, Config, Denoiser};

use std::path::{Path, PathBuf};

/// Errors of reading or writing models and training runs, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file problem: what was wrong or expected.
    #[error("{path}: {msg}")]
    File {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        msg: String,
    },
    /// A file could not be read or written (the error names it).
    #[error(transparent)]
    Io(#[from] crate::io::FileError),
    /// The network failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// An [`Error::File`].
pub(crate) fn file_err(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::File { path: path.to_path_buf(), msg: msg.to_string() }
}

/// Tensor `name` of a safetensors file, checked to be f32 of shape `shape`.
pub(crate) fn read_f32(
    st: &safetensors::SafeTensors<'_>,
    name: &str,
    shape: &[usize],
    path: &Path,
) -> Result<candle_core::Tensor, Error> {
    let t = st
        .tensor(name)
        .map_err(|_| file_err(path, format!("tensor {name} missing (expected with shape {shape:?})")))?;
    if t.dtype() != safetensors::Dtype::F32 {
        return Err(file_err(path, format!("tensor {name}: expected dtype F32, found {:?}", t.dtype())));
    }
    if t.shape() != shape {
        return Err(file_err(path, format!("tensor {name}: expected shape {shape:?}, found {:?}", t.shape())));
    }
    let v: Vec<f32> = t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok(candle_core::Tensor::from_vec(v, shape, &candle_core::Device::Cpu)?)
}
