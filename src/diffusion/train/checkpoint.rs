//! Checkpoints (weights, AdamW moments, EMA and the run's description in one safetensors file,
//! so a run resumes exactly) and the start of a run from a model directory.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::super::{Error, file_err, read_f32};
use super::{AdamW, Normalizer, TrainConfig, TrainData};

pub(super) fn sorted_vars(vm: &VarMap) -> Vec<(String, Var)> {
    let data = vm.data().lock().unwrap_or_else(|e| e.into_inner());
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// A checkpoint's description (its safetensors metadata).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointInfo {
    /// Steps done.
    pub step: usize,
    /// The run's configuration.
    pub config: TrainConfig,
    /// The data's normalizer.
    pub normalizer: Normalizer,
    /// Seconds of training so far (all runs).
    pub train_seconds: f64,
    /// Dataset seed and config hash it was trained on.
    pub data: String,
    /// Sum and count of the training losses since the last log row (so a resumed run logs
    /// the same rows as an uninterrupted one).
    #[serde(default)]
    pub pending_loss: (f64, usize),
    /// Steps of the run this one started from (`TrainConfig::init`; 0 for a fresh run).
    #[serde(default)]
    pub init_step: usize,
    /// Steps AdamW's moments had seen when this run started: `init_step` from a checkpoint
    /// (none: the same), 0 from a model directory (fresh moments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_moment_steps: Option<usize>,
}

impl CheckpointInfo {
    /// Steps AdamW's moments had seen when this run started.
    pub(super) fn moment_steps(&self) -> usize {
        self.init_moment_steps.unwrap_or(self.init_step)
    }
}

pub(super) fn save_checkpoint(
    path: &Path,
    vars: &[(String, Var)],
    st: &AdamW,
    info: &CheckpointInfo,
) -> Result<(), Error> {
    let mut t: HashMap<String, Tensor> = HashMap::new();
    for (n, v) in vars {
        t.insert(format!("w/{n}"), v.as_tensor().clone());
        t.insert(format!("m/{n}"), st.m[n].clone());
        t.insert(format!("v/{n}"), st.v[n].clone());
        t.insert(format!("ema/{n}"), st.ema[n].clone());
    }
    let meta = serde_json::to_string(info).map_err(|e| file_err(path, e))?;
    let views: Vec<(String, Tensor)> = t.into_iter().collect();
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = views
        .iter()
        .map(|(n, t)| -> candle_core::Result<_> {
            let v = t.flatten_all()?.to_vec1::<f32>()?;
            Ok((n.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect(), t.dims().to_vec()))
        })
        .collect::<candle_core::Result<_>>()?;
    let tv: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(n, b, s)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).map(|v| (n.clone(), v))
        })
        .collect::<Result<_, _>>()
        .map_err(|e| file_err(path, e))?;
    let serialized = safetensors::serialize(tv, Some(HashMap::from([("aerodm".to_string(), meta)])))
        .map_err(|e| file_err(path, e))?;
    Ok(crate::io::write_atomic(path, &serialized, true)?)
}

/// The description a checkpoint carries in its safetensors metadata.
pub(super) fn checkpoint_info(path: &Path, bytes: &[u8]) -> Result<CheckpointInfo, Error> {
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| file_err(path, format!("not a checkpoint: {e}")))?;
    meta.metadata()
        .as_ref()
        .and_then(|m| m.get("aerodm"))
        .ok_or_else(|| file_err(path, "not an aerodm checkpoint (no description)"))
        .and_then(|s| serde_json::from_str(s).map_err(|e| file_err(path, format!("description: {e}"))))
}

/// Loads a checkpoint into `vars` after `check` has accepted its description.
pub(super) fn load_checkpoint(
    path: &Path,
    vars: &[(String, Var)],
    check: impl Fn(&CheckpointInfo) -> Result<(), Error>,
) -> Result<(AdamW, CheckpointInfo), Error> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e))?;
    let info = checkpoint_info(path, &bytes)?;
    check(&info)?;
    Ok((load_tensors(path, &bytes, vars)?, info))
}

/// The weights (into `vars`), moments and EMA of the checkpoint `bytes` read from `path`.
fn load_tensors(path: &Path, bytes: &[u8], vars: &[(String, Var)]) -> Result<AdamW, Error> {
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| file_err(path, format!("corrupt: {e}")))?;
    let get = |name: &str, want: &[usize]| read_f32(&st, name, want, path);
    let mut s = AdamW { m: HashMap::new(), v: HashMap::new(), ema: HashMap::new() };
    for (n, var) in vars {
        let dims = var.dims().to_vec();
        var.set(&get(&format!("w/{n}"), &dims)?)?;
        s.m.insert(n.clone(), get(&format!("m/{n}"), &dims)?);
        s.v.insert(n.clone(), get(&format!("v/{n}"), &dims)?);
        s.ema.insert(n.clone(), get(&format!("ema/{n}"), &dims)?);
    }
    Ok(s)
}

/// The start of a run from a model directory (`TrainConfig::init`): its weights into `vars`
/// (checked as `Model::load` checks them, and against this run's network and data); returns
/// the steps and seconds it was trained for.
pub(super) fn init_from_model(
    dir: &Path,
    vars: &[(String, Var)],
    cfg: &TrainConfig,
    data: &TrainData,
    data_id: &str,
) -> Result<(usize, f64), Error> {
    let f = super::super::sampler::ModelFile::load(dir)?;
    let cfg_path = dir.join("config.json");
    if f.model != cfg.model || f.diffusion_steps != cfg.diffusion_steps || f.history != cfg.history {
        return Err(file_err(
            &cfg_path,
            format!(
                "init: this model is another network (model {:?}, {} denoising steps, history {}; the config asks for {:?}, {}, {})",
                f.model, f.diffusion_steps, f.history, cfg.model, cfg.diffusion_steps, cfg.history
            ),
        ));
    }
    let trained_on = f.trained.get("data").and_then(|d| d.as_str()).unwrap_or("(not recorded)");
    if cfg.fine_tune {
        if f.normalizer != data.norm {
            return Err(file_err(
                &cfg_path,
                "fine_tune: the data must be normalized as this model normalizes it (its config.json's normalizer)",
            ));
        }
    } else if trained_on != data_id || f.normalizer != data.norm {
        return Err(file_err(
            &cfg_path,
            format!(
                "init: this model was trained on data {trained_on}, not {data_id} (or with another normalization; `fine_tune` starts from a model of other data)"
            ),
        ));
    }
    let steps = f
        .trained
        .get("steps")
        .and_then(|s| s.as_u64())
        .ok_or_else(|| file_err(&cfg_path, "init: trained.steps: expected the steps the model was trained for"))?
        as usize;
    let secs = f.trained.get("train_seconds").and_then(|s| s.as_f64()).unwrap_or(0.0);
    let (tensors, _) = f.read_weights(&dir.join(crate::diffusion::sampler::WEIGHTS_FILE))?;
    for (n, var) in vars {
        var.set(&tensors[n])?;
    }
    Ok((steps, secs))
}

/// The EMA weights of a run's checkpoint, under the model's variable names.
pub fn checkpoint_ema(path: &Path) -> Result<(HashMap<String, Tensor>, CheckpointInfo), Error> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e))?;
    let info = checkpoint_info(path, &bytes)?;
    let all = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    let ema = all.into_iter().filter_map(|(k, v)| k.strip_prefix("ema/").map(|n| (n.to_string(), v))).collect();
    Ok((ema, info))
}

/// Reads a checkpoint as a resumed run does: its description (whose configuration must be
/// valid), then every weight, moment and EMA tensor into a network of that configuration.
pub fn read_checkpoint(path: &Path) -> Result<CheckpointInfo, Error> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e))?;
    let info = checkpoint_info(path, &bytes)?;
    info.config.validate().map_err(|e| file_err(path, format!("description: {e}")))?;
    let vm = VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&vm, candle_core::DType::F32, &Device::Cpu);
    super::super::model::Denoiser::new(vb, info.config.model)?;
    load_tensors(path, &bytes, &sorted_vars(&vm))?;
    Ok(info)
}
