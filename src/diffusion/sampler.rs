//! A trained model on disk (`weights/`: `aerodm.safetensors` + `config.json`) and the DDPM
//! sampler for x⁰-prediction (paper Sec. III-D; MPD's `ddpm_sample_fn` without guidance):
//! from `x_{T−1} ~ N(0, I)`, each step predicts `x̂⁰`, clamps it to the box the normalized
//! training data fills (per channel) and draws `x_{k−1}` from the posterior `q(x_{k−1} | x_k, x̂⁰)`; the last
//! step returns `x̂⁰`. Batched, seeded (the same seed gives the same samples), with a callback
//! after every step that sees the current prediction and may stop the run.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::guidance::{Guide, Placement};
use super::model::{Config, Denoiser, MAX_DIFFUSION_STEPS, seeded_normal};
use super::schedule::Schedule;
use super::train::{CheckpointInfo, Normalizer};
use super::{Error, file_err, read_f32};
use crate::base::{FRAME_DIM, Frame};
use crate::dataset::{HISTORY, HORIZON};

/// The `format` of a model's `config.json`.
pub const MODEL_FORMAT: &str = "aerodm.model";
/// The weights file of a model directory, beside its `config.json`.
pub const WEIGHTS_FILE: &str = "aerodm.safetensors";

/// `config.json` of a model directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// `aerodm.model`.
    pub format: String,
    /// 1.
    pub version: u32,
    /// The network.
    pub model: Config,
    /// Denoising steps.
    pub diffusion_steps: usize,
    /// Whether the model sees the history (false: the no-history ablation).
    pub history: bool,
    /// The data's normalizer.
    pub normalizer: Normalizer,
    /// Maneuver names by action id.
    pub actions: Vec<String>,
    /// Free-form facts about the training (steps, data, time).
    #[serde(default)]
    pub trained: serde_json::Value,
    /// Classifier-free guidance scale `w` of the sampler: `x̂⁰ = x̂⁰_∅ + w (x̂⁰_c − x̂⁰_∅)`,
    /// with `∅` the learned "none" for target and action (the history kept). 1 = plain
    /// conditional sampling (one network pass per step); above 1 sharpens the conditions at
    /// twice the passes.
    #[serde(default = "one")]
    pub cfg_scale: f32,
    /// Whether `∅` keeps the target, so that the guidance sharpens the action alone: `x̂⁰_∅`
    /// is then the "target only" prediction and a request without an action is sampled
    /// plainly. False (the default): `∅` drops both.
    #[serde(default)]
    pub cfg_keeps_target: bool,
    /// The guidance interval: the denoising steps `[lo, hi]` (`k` counts down from
    /// `diffusion_steps − 1`, pure noise, to 0) at which the guidance acts; the other steps
    /// take the conditional prediction alone, in one pass. Absent: every step (Kynkäänniemi et
    /// al. 2024 find guidance at the noisiest and at the last steps costs more than it gives).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cfg_steps: Option<[usize; 2]>,
}

fn one() -> f32 {
    1.0
}

impl ModelFile {
    /// The description of a model made from a training run's checkpoint, whose maneuvers are
    /// `actions` (by id).
    pub fn from_checkpoint(info: &CheckpointInfo, actions: Vec<String>) -> ModelFile {
        ModelFile {
            format: MODEL_FORMAT.into(),
            version: 1,
            model: info.config.model,
            diffusion_steps: info.config.diffusion_steps,
            history: info.config.history,
            normalizer: info.normalizer.clone(),
            actions,
            // Steps in all: a warm restart's own and those of the run it started from.
            trained: serde_json::json!({ "steps": info.init_step + info.step, "batch": info.config.batch, "train_seconds": info.train_seconds, "data": info.data }),
            cfg_scale: 1.0,
            cfg_keeps_target: false,
            cfg_steps: None,
        }
    }

    /// Reads and checks `dir/config.json` (format, version, action names, guidance scale).
    pub fn load(dir: &Path) -> Result<ModelFile, Error> {
        let cfg_path = dir.join("config.json");
        let file: ModelFile = crate::io::read_json(&cfg_path).map_err(|e| Error::File {
            path: cfg_path.clone(),
            msg: e.to_string().replacen(&format!("{}: ", cfg_path.display()), "", 1),
        })?;
        if file.format != MODEL_FORMAT || file.version != 1 {
            return Err(file_err(
                &cfg_path,
                format!(
                    "format: expected {MODEL_FORMAT:?} version 1, found {:?} version {}",
                    file.format, file.version
                ),
            ));
        }
        if let Err(msg) = file.model.validate() {
            return Err(file_err(&cfg_path, msg));
        }
        if !(2..=MAX_DIFFUSION_STEPS).contains(&file.diffusion_steps) {
            return Err(file_err(
                &cfg_path,
                format!("diffusion_steps: expected 2 to {MAX_DIFFUSION_STEPS}, found {}", file.diffusion_steps),
            ));
        }
        if file.actions.len() != file.model.actions {
            return Err(file_err(
                &cfg_path,
                format!("actions: {} names for model.actions = {}", file.actions.len(), file.model.actions),
            ));
        }
        if let Some((field, msg)) = file.sampler_problem() {
            return Err(file_err(&cfg_path, format!("{field}: {msg}")));
        }
        Ok(file)
    }

    /// The first sampler setting out of range, as its field and what was expected: the one
    /// rule for the file's values and for those a command line puts in their place.
    pub fn sampler_problem(&self) -> Option<(&'static str, String)> {
        if !(self.cfg_scale.is_finite() && self.cfg_scale >= 0.0) {
            return Some(("cfg_scale", format!("expected a finite number ≥ 0, found {}", self.cfg_scale)));
        }
        if let Some([lo, hi]) = self.cfg_steps
            && !(lo <= hi && hi < self.diffusion_steps)
        {
            return Some((
                "cfg_steps",
                format!(
                    "expected [lo, hi] with lo ≤ hi < diffusion_steps = {}, found [{lo}, {hi}]",
                    self.diffusion_steps
                ),
            ));
        }
        None
    }

    /// The tensors of the weights file `weights`, each checked against this description (name,
    /// shape, dtype, finite values; no extra tensors), with the file's bytes.
    pub fn read_weights(&self, weights: &Path) -> Result<(HashMap<String, Tensor>, Vec<u8>), Error> {
        let bytes = std::fs::read(weights).map_err(|e| file_err(weights, e))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| file_err(weights, format!("not a readable safetensors file (truncated or corrupt?): {e}")))?;
        let want = expected_tensors(&self.model)?;
        let mut tensors = HashMap::new();
        for (name, shape) in &want {
            let t = read_f32(&st, name, shape, weights)?;
            if t.flatten_all()?.to_vec1::<f32>()?.iter().any(|x| !x.is_finite()) {
                return Err(file_err(weights, format!("tensor {name}: holds a NaN or infinity")));
            }
            tensors.insert(name.clone(), t);
        }
        let extra: Vec<String> =
            st.names().into_iter().filter(|n| !tensors.contains_key(*n)).map(String::from).collect();
        if !extra.is_empty() {
            return Err(file_err(weights, format!("tensors the configuration does not have: {}", extra.join(", "))));
        }
        Ok((tensors, bytes))
    }
}

/// A loaded model.
#[derive(Debug, Clone)]
pub struct Model {
    /// Its description.
    pub file: ModelFile,
    /// The network (weights detached: inference only).
    pub net: Denoiser,
    /// The schedule.
    pub schedule: Schedule,
    /// What identifies these weights: the first 16 hex digits of the SHA-256 of the weights
    /// file and the description (results made with other weights are not mixed with these).
    pub fingerprint: String,
}

/// The names and shapes a network of `cfg` has.
pub fn expected_tensors(cfg: &Config) -> candle_core::Result<Vec<(String, Vec<usize>)>> {
    let vm = candle_nn::VarMap::new();
    Denoiser::new(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu), *cfg)?;
    let data = vm.data().lock().unwrap_or_else(|e| e.into_inner());
    let mut v: Vec<(String, Vec<usize>)> = data.iter().map(|(k, t)| (k.clone(), t.dims().to_vec())).collect();
    v.sort();
    Ok(v)
}

impl Model {
    /// Loads `dir/config.json` and `dir/aerodm.safetensors`, checking every tensor's name,
    /// shape and dtype against the configuration ([`ModelFile::load`], [`ModelFile::read_weights`]).
    pub fn load(dir: &Path) -> Result<Model, Error> {
        Self::from_parts(ModelFile::load(dir)?, &dir.join(WEIGHTS_FILE))
    }

    /// A model from its description and a weights file.
    pub fn from_parts(file: ModelFile, weights: &Path) -> Result<Model, Error> {
        let (tensors, bytes) = file.read_weights(weights)?;
        let net = Denoiser::new(VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu), file.model)?.detached();
        let schedule = Schedule::exponential(file.diffusion_steps);
        let mut h = Sha256::new();
        h.update(&bytes);
        h.update(serde_json::to_vec(&file).unwrap_or_default());
        let fingerprint = h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect();
        Ok(Model { file, net, schedule, fingerprint })
    }

    /// Writes `dir/config.json` and `dir/aerodm.safetensors` from `tensors` (the model's
    /// variable names).
    pub fn save(dir: &Path, file: &ModelFile, tensors: &HashMap<String, Tensor>) -> Result<(), Error> {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let w = dir.join(WEIGHTS_FILE);
        candle_core::safetensors::save(tensors, &w).map_err(|e| file_err(&w, e))?;
        crate::io::write_json(&dir.join("config.json"), file, true)
            .map_err(|e| file_err(&dir.join("config.json"), e))?;
        Ok(())
    }

    /// The action id of a maneuver name.
    pub fn action_id(&self, name: &str) -> Option<u32> {
        self.file.actions.iter().position(|a| a == name).map(|i| i as u32)
    }
}

/// What to sample: all in the dataset's frame convention (positions relative to the last
/// history frame, world axes).
#[derive(Debug, Clone)]
pub struct Request {
    /// The 5 history frames (the last one at the origin).
    pub history: [Frame; HISTORY],
    /// The target position, or none (unconditional in the target).
    pub target: Option<[f32; 3]>,
    /// The action id, or none.
    pub action: Option<u32>,
    /// Samples.
    pub batch: usize,
    /// Seed of the initial noise and of every step's noise.
    pub seed: u64,
}

/// A hovering history: five frames at the origin, level, flag 0.
pub fn hover_history() -> [Frame; HISTORY] {
    let mut f = [0f32; FRAME_DIM];
    f[4] = 1.0; // R e_x = e_x
    f[8] = 1.0; // R e_y = e_y
    [f; HISTORY]
}

/// Why sampling stopped early.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cancelled;

/// The most samples one batch may hold: 8× the paper's B = 500. Memory grows linearly with
/// the batch (the network's activations for every sample and its classifier-free twin), so the
/// cap keeps a mistyped `--batch` from asking for gigabytes; larger sets are several batches.
pub const MAX_BATCH: usize = 4096;

/// Errors of a sampling request.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// A bad request, naming the field.
    #[error("{0}")]
    Request(String),
    /// The callback stopped the run.
    #[error("cancelled")]
    Cancelled,
    /// The network failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The conditions of one sample (the dataset's frame convention).
#[derive(Debug, Clone)]
pub struct Conditions {
    /// The 5 history frames (the last one at the origin).
    pub history: [Frame; HISTORY],
    /// The target, or none.
    pub target: Option<[f32; 3]>,
    /// The action id, or none.
    pub action: Option<u32>,
}

impl Model {
    /// Network passes per primitive: the chain's steps, plus the guide's noise-free steps at
    /// `k = 0` when sampling is guided (each reported to `on_step`).
    pub fn network_passes(&self, guidance: Option<&super::guidance::GuidanceConfig>) -> usize {
        self.schedule.steps() + guidance.map_or(0, |g| g.extra_steps)
    }

    /// Samples `req.batch` primitives under one set of conditions: `[batch][HORIZON]` frames
    /// in physical units (the flag included; see [`truncate`]). `on_step(k, x̂⁰)` runs after
    /// each denoising step with the step index (from `T−1` down to 0) and the clamped
    /// prediction in normalized space; returning `Break` cancels.
    pub fn sample(
        &self,
        req: &Request,
        on_step: impl FnMut(usize, &Tensor) -> ControlFlow<()>,
    ) -> Result<Vec<Vec<Frame>>, SampleError> {
        let c = Conditions { history: req.history, target: req.target, action: req.action };
        self.sample_each(&vec![c; req.batch], req.seed, on_step)
    }

    /// Samples one primitive per entry of `conds` (each with its own conditions) in one
    /// batch.
    pub fn sample_each(
        &self,
        conds: &[Conditions],
        seed: u64,
        on_step: impl FnMut(usize, &Tensor) -> ControlFlow<()>,
    ) -> Result<Vec<Vec<Frame>>, SampleError> {
        self.sample_guided(conds, seed, None, on_step)
    }

    /// [`Model::sample_each`] with cost guidance: `guide` steers each sample, placed in the
    /// world by its [`Placement`] (see [`super::guidance`]).
    pub fn sample_guided(
        &self,
        conds: &[Conditions],
        seed: u64,
        guide: Option<(&Guide, &Placement)>,
        on_step: impl FnMut(usize, &Tensor) -> ControlFlow<()>,
    ) -> Result<Vec<Vec<Frame>>, SampleError> {
        let b = conds.len();
        if b == 0 {
            return Err(SampleError::Request("batch: expected at least 1".into()));
        }
        if b > MAX_BATCH {
            return Err(SampleError::Request(format!(
                "batch: expected at most {MAX_BATCH} samples in one batch (run several batches for more), got {b}"
            )));
        }
        for (i, c) in conds.iter().enumerate() {
            if let Some(t) = c.target
                && t.iter().any(|v| !v.is_finite())
            {
                return Err(SampleError::Request(format!(
                    "target (sample {i}): expected three finite numbers, got {t:?}"
                )));
            }
            if c.history.iter().flatten().any(|v| !v.is_finite()) {
                return Err(SampleError::Request(format!("history (sample {i}): holds a NaN or infinity")));
            }
            if let Some(a) = c.action
                && a as usize >= self.file.actions.len()
            {
                return Err(SampleError::Request(format!(
                    "action (sample {i}): expected an id below {}, got {a}",
                    self.file.actions.len()
                )));
            }
        }
        if let Some((_, at)) = guide
            && (at.origins.len() != b || at.histories.len() != b)
        {
            return Err(SampleError::Request(format!(
                "guidance: {} origins and {} histories for {b} samples",
                at.origins.len(),
                at.histories.len()
            )));
        }
        let dev = Device::Cpu;
        let norm = &self.file.normalizer;
        let mut h: Vec<f32> = conds.iter().flat_map(|c| c.history.iter().flatten().copied()).collect();
        norm.frames_to_unit(&mut h);
        if !self.file.history {
            h.fill(0.0);
        }
        let hist = Tensor::from_vec(h, (b, HISTORY, FRAME_DIM), &dev)?;
        let mut tg: Vec<f32> = conds.iter().flat_map(|c| c.target.unwrap_or([0.0; 3])).collect();
        norm.targets_to_unit(&mut tg);
        let target = Tensor::from_vec(tg, (b, 3), &dev)?;
        let mask = Tensor::from_vec(
            conds.iter().map(|c| if c.target.is_some() { 1f32 } else { 0.0 }).collect::<Vec<_>>(),
            b,
            &dev,
        )?;
        let none = self.file.model.actions as u32;
        let action = Tensor::from_vec(conds.iter().map(|c| c.action.unwrap_or(none)).collect::<Vec<_>>(), b, &dev)?;
        let weights = self.net.block_weights(false)?;
        let w = self.file.cfg_scale;
        let keep_target = self.file.cfg_keeps_target;
        let conditioned = conds.iter().any(|c| c.action.is_some() || (c.target.is_some() && !keep_target));
        // Classifier-free guidance: the conditional and the "none" halves in one batch.
        let (hist2, target2, mask2, action2) = if w != 1.0 && conditioned {
            let nones = Tensor::from_vec(vec![none; b], b, &dev)?;
            let none_mask = if keep_target { mask.clone() } else { mask.zeros_like()? };
            (
                Tensor::cat(&[&hist, &hist], 0)?,
                Tensor::cat(&[&target, &target], 0)?,
                Tensor::cat(&[&mask, &none_mask], 0)?,
                Tensor::cat(&[&action, &nones], 0)?,
            )
        } else {
            (hist.clone(), target.clone(), mask.clone(), action.clone())
        };
        let pairs = hist2.dim(0)? / b;
        let in_interval = |k: usize| self.file.cfg_steps.is_none_or(|[lo, hi]| lo <= k && k <= hi);
        let predict = |x: &Tensor, k: usize| -> candle_core::Result<Tensor> {
            if pairs == 1 || !in_interval(k) {
                let kt = Tensor::from_vec(vec![k as u32; b], b, &dev)?;
                let cond = self.net.conditions(&kt, &target, &mask, &action)?;
                return self.net.forward_weights(&hist, x, &cond, Some(&weights));
            }
            let kt = Tensor::from_vec(vec![k as u32; b * pairs], b * pairs, &dev)?;
            let cond = self.net.conditions(&kt, &target2, &mask2, &action2)?;
            let out = self.net.forward_weights(&hist2, &Tensor::cat(&[x, x], 0)?, &cond, Some(&weights))?;
            let (c, u) = (out.narrow(0, 0, b)?, out.narrow(0, b, b)?);
            &u + ((c - &u)? * w as f64)?
        };
        let mut v = denoise(&self.schedule, norm, b, seed, predict, guide, on_step)?;
        norm.frames_from_unit(&mut v);
        Ok(v.chunks(HORIZON * FRAME_DIM)
            .map(|s| s.chunks(FRAME_DIM).map(|f| std::array::from_fn(|j| f[j])).collect())
            .collect())
    }
}

impl Model {
    /// A denoising step's estimate x̂⁰ (what `sample_guided`'s `on_step` sees: normalized,
    /// `[b, HORIZON, FRAME_DIM]`) as each sample's real frames ([`truncate`]d), relative to its
    /// origin: what a live view draws while the samples denoise.
    pub fn frames_of(&self, x0: &Tensor) -> Result<Vec<Vec<Frame>>, SampleError> {
        let mut v = x0.flatten_all()?.to_vec1::<f32>()?;
        self.file.normalizer.frames_from_unit(&mut v);
        Ok(v.chunks(HORIZON * FRAME_DIM)
            .map(|s| {
                let f: Vec<Frame> = s.chunks(FRAME_DIM).map(|f| std::array::from_fn(|j| f[j])).collect();
                truncate(&f).to_vec()
            })
            .collect())
    }
}

/// The DDPM chain for x⁰-prediction, generic over the network (`predict(x_k, k) → x̂⁰`, all
/// in normalized space, `[b, HORIZON, FRAME_DIM]`): from `x_{T−1} ~ N(0, I)`, each step clamps
/// `x̂⁰` to the data's box, takes the posterior mean `μ`, guides it if the step is guided, and
/// adds the posterior noise (none at `k = 0`, where `μ = x̂⁰`); then the guide's extra
/// noise-free steps at `k = 0` and its final pass ([`Guide::finish`]). Returns the
/// normalized frames, flattened.
pub fn denoise(
    schedule: &Schedule,
    norm: &Normalizer,
    b: usize,
    seed: u64,
    mut predict: impl FnMut(&Tensor, usize) -> candle_core::Result<Tensor>,
    guide: Option<(&Guide, &Placement)>,
    mut on_step: impl FnMut(usize, &Tensor) -> ControlFlow<()>,
) -> Result<Vec<f32>, SampleError> {
    let dev = Device::Cpu;
    let shape = (b, HORIZON, FRAME_DIM);
    let lo = Tensor::from_vec(norm.frame_box.iter().map(|b| b[0]).collect::<Vec<_>>(), (1, 1, FRAME_DIM), &dev)?;
    let hi = Tensor::from_vec(norm.frame_box.iter().map(|b| b[1]).collect::<Vec<_>>(), (1, 1, FRAME_DIM), &dev)?;
    let n = b * HORIZON * FRAME_DIM;
    let mut x = Tensor::from_vec(seeded_normal(n, seed), shape, &dev)?;
    let steps = schedule.steps();
    let extra = guide.map_or(0, |(g, _)| g.config.extra_steps);
    let guided = |mu: Tensor, k: usize| -> Result<Tensor, SampleError> {
        match guide {
            Some((g, at)) if g.config.guides(k, steps) => {
                let mut v = mu.flatten_all()?.to_vec1::<f32>()?;
                g.apply(&mut v, norm, at);
                Ok(Tensor::from_vec(v, shape, &dev)?)
            }
            _ => Ok(mu),
        }
    };
    for k in (0..steps).rev() {
        let x0 = predict(&x, k)?.broadcast_maximum(&lo)?.broadcast_minimum(&hi)?;
        if on_step(k, &x0).is_break() {
            return Err(SampleError::Cancelled);
        }
        let (c1, c2, var) = schedule.posterior(k);
        let mu = if k == 0 { x0 } else { ((&x0 * c1)? + (&x * c2)?)? };
        let mu = guided(mu, k)?;
        x = if k == 0 {
            mu
        } else {
            let z = Tensor::from_vec(seeded_normal(n, seed.wrapping_mul(31).wrapping_add(k as u64 + 1)), shape, &dev)?;
            (mu + (z * var.sqrt())?)?
        };
    }
    for _ in 0..extra {
        let x0 = predict(&x, 0)?.broadcast_maximum(&lo)?.broadcast_minimum(&hi)?;
        if on_step(0, &x0).is_break() {
            return Err(SampleError::Cancelled);
        }
        x = guided(x0, 0)?;
    }
    let mut out = x.flatten_all()?.to_vec1::<f32>()?;
    if let Some((g, at)) = guide
        && g.config.final_steps > 0
        && g.config.guides(0, steps)
    {
        g.finish(&mut out, norm, at);
    }
    Ok(out)
}

/// The real frames of a sampled primitive: up to the first frame whose flag says padding
/// (`s > 0.5`), at least one.
pub fn truncate(frames: &[Frame]) -> &[Frame] {
    let n = frames.iter().position(|f| f[0] > 0.5).unwrap_or(frames.len()).max(1);
    &frames[..n.min(frames.len())]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncation_keeps_at_least_one_frame() {
        let mut f = vec![[0f32; FRAME_DIM]; 4];
        assert_eq!(truncate(&f).len(), 4);
        f[2][0] = 1.0;
        assert_eq!(truncate(&f).len(), 2);
        f[0][0] = 0.9;
        assert_eq!(truncate(&f).len(), 1);
    }
}
