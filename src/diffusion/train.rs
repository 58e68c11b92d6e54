//! Training (paper Sec. III-D, V-A): x⁰-prediction on the expert primitives with the
//! reconstruction loss plus MDM's velocity loss (and, where the config asks, loss terms in
//! physical units: [`acceleration_loss`], [`anchor_loss`], [`thrust_loss`]), AdamW with warm-up and cosine decay,
//! gradient clipping by global norm, EMA weights, condition dropout (target and action
//! independently, so one model serves "target + action", "target only" and "unconditional"),
//! validation on a fixed held-out subset, a CSV log, a loss-curve PNG and checkpoints that
//! resume exactly.
//!
//! **Exact resume.** Every random draw of step `k` (the batch, the diffusion steps, the noise,
//! the condition drops) comes from a generator seeded by `(seed, k)`, and the optimizer state
//! (AdamW moments, EMA, step) is in the checkpoint, so a run killed and resumed from its last
//! checkpoint computes the same weights as one that was never stopped (the kernels are
//! deterministic: every parallel reduction is combined in a fixed order).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::model::{Config, Denoiser, seeded_normal};
use super::schedule::Schedule;
use super::{Error, file_err, read_f32};
use crate::dataset::store::Records;
use crate::dataset::{FRAME_DIM, HISTORY, HORIZON, NO_ACTION};

/// Per-channel standardization of frames and targets (z-scores over the training frames), and
/// the box the normalized training data fills, per channel, to which the sampler clamps its x⁰
/// predictions (MPD clamps to its limits box the same way).
///
/// Why not MPD's min/max map to `[−1, 1]`: a few primitives reach 27 m from their start while
/// the positions' standard deviation is 4.2 m, so min/max would squeeze the positions into a
/// sixth of the range and the loss would all but ignore a 0.3 m error next to the rotation
/// channels (measured: a first run's samples sat at a constant position after 500 steps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Per frame channel mean.
    pub frame_mean: [f32; FRAME_DIM],
    /// Per frame channel standard deviation.
    pub frame_std: [f32; FRAME_DIM],
    /// Per frame channel `[min, max]` of the normalized training frames and histories.
    pub frame_box: [[f32; 2]; FRAME_DIM],
    /// Per target coordinate mean.
    pub target_mean: [f32; 3],
    /// Per target coordinate standard deviation.
    pub target_std: [f32; 3],
}

impl Normalizer {
    /// The statistics of the given records' training rows.
    pub fn fit(r: &Records) -> Normalizer {
        let mut sum = [0f64; FRAME_DIM];
        let mut sq = [0f64; FRAME_DIM];
        let mut n = 0f64;
        let mut tsum = [0f64; 3];
        let mut tsq = [0f64; 3];
        let mut tn = 0f64;
        let train = || (0..r.len()).filter(|&i| r.split[i] == 0);
        for i in train() {
            for row in r.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM].chunks(FRAME_DIM) {
                for c in 0..FRAME_DIM {
                    sum[c] += row[c] as f64;
                    sq[c] += (row[c] as f64).powi(2);
                }
                n += 1.0;
            }
            for c in 0..3 {
                let v = r.target[i * 3 + c] as f64;
                tsum[c] += v;
                tsq[c] += v * v;
            }
            tn += 1.0;
        }
        let stat = |s: f64, q: f64, n: f64| {
            let m = if n > 0.0 { s / n } else { 0.0 };
            let sd = if n > 0.0 { (q / n - m * m).max(0.0).sqrt() } else { 1.0 };
            (m as f32, if sd > 1e-6 { sd as f32 } else { 1.0 })
        };
        let mut frame_mean = [0f32; FRAME_DIM];
        let mut frame_std = [1f32; FRAME_DIM];
        for c in 0..FRAME_DIM {
            (frame_mean[c], frame_std[c]) = stat(sum[c], sq[c], n);
        }
        let mut target_mean = [0f32; 3];
        let mut target_std = [1f32; 3];
        for c in 0..3 {
            (target_mean[c], target_std[c]) = stat(tsum[c], tsq[c], tn);
        }
        let mut frame_box = [[f32::INFINITY, f32::NEG_INFINITY]; FRAME_DIM];
        for i in train() {
            let rows = r.history[i * HISTORY * FRAME_DIM..(i + 1) * HISTORY * FRAME_DIM]
                .chunks(FRAME_DIM)
                .chain(r.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM].chunks(FRAME_DIM));
            for row in rows {
                for c in 0..FRAME_DIM {
                    let u = (row[c] - frame_mean[c]) / frame_std[c];
                    frame_box[c][0] = frame_box[c][0].min(u);
                    frame_box[c][1] = frame_box[c][1].max(u);
                }
            }
        }
        for b in frame_box.iter_mut() {
            if !(b[0].is_finite() && b[1].is_finite()) || b[0] > b[1] {
                *b = [-1.0, 1.0];
            }
        }
        Normalizer { frame_mean, frame_std, frame_box, target_mean, target_std }
    }
    /// Frames (rows of `FRAME_DIM`) to normalized units, in place.
    pub fn frames_to_unit(&self, x: &mut [f32]) {
        for row in x.chunks_mut(FRAME_DIM) {
            for c in 0..row.len() {
                row[c] = (row[c] - self.frame_mean[c]) / self.frame_std[c];
            }
        }
    }
    /// Frames back to physical units, in place.
    pub fn frames_from_unit(&self, x: &mut [f32]) {
        for row in x.chunks_mut(FRAME_DIM) {
            for c in 0..row.len() {
                row[c] = row[c] * self.frame_std[c] + self.frame_mean[c];
            }
        }
    }
    /// Targets (rows of 3) to normalized units, in place.
    pub fn targets_to_unit(&self, x: &mut [f32]) {
        for row in x.chunks_mut(3) {
            for c in 0..row.len() {
                row[c] = (row[c] - self.target_mean[c]) / self.target_std[c];
            }
        }
    }
}

/// Everything that defines a training run (`--config` file; missing fields take these
/// defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The network.
    pub model: Config,
    /// Denoising steps `T`.
    pub diffusion_steps: usize,
    /// Optimizer steps of this run (the schedule's length; a warm restart counts its own from 0).
    pub steps: usize,
    /// Samples per step.
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Final learning rate as a fraction of the peak (cosine decay).
    pub lr_final_fraction: f64,
    /// Linear warm-up steps.
    pub warmup: usize,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// AdamW β₁, β₂, ε.
    pub betas: [f64; 2],
    /// AdamW ε.
    pub eps: f64,
    /// Gradient clipping by global norm.
    pub grad_clip: f64,
    /// EMA decay (warmed up as `min(decay, (1+k)/(10+k))`).
    pub ema_decay: f64,
    /// Weight of the velocity loss.
    pub velocity_weight: f64,
    /// Weight of the acceleration loss ([`acceleration_loss`]; 0, the default, is the paper's
    /// loss: reconstruction + velocity).
    pub acceleration_weight: f64,
    /// The acceleration loss weighs a sample at denoising step `k` by `min(1, SNR_k / γ)`
    /// (`SNR_k = ᾱ_k / (1 − ᾱ_k)`; the "min-SNR" weighting of Hang et al. 2023 scaled to 1):
    /// this is `γ`. The terminal and start losses are weighted the same way.
    pub acceleration_snr: f64,
    /// Weight of the terminal loss ([`anchor_loss`] at the last real frame of samples whose
    /// target is given; 0, the default, is the paper's loss).
    pub terminal_weight: f64,
    /// Weight of the thrust-consistency loss ([`thrust_loss`]: the generated positions'
    /// acceleration plus gravity against the generated body z; 0, the default, is the paper's
    /// loss). Weighted by denoising step like the acceleration loss.
    pub thrust_weight: f64,
    /// Weight of the start loss ([`anchor_loss`] at the first frame of samples that see their
    /// history; 0, the default, is the paper's loss).
    pub start_weight: f64,
    /// How often each maneuver's primitives are drawn, by action id (the dataset's maneuver
    /// order): a primitive of action `a` is drawn with probability proportional to
    /// `action_weights[a]`, primitives without an action with weight 1. Empty, the default:
    /// every training primitive equally often (the paper's uniform sampling).
    #[serde(default)]
    pub action_weights: Vec<f64>,
    /// Probability that a sample's target is dropped (the learned "none").
    pub drop_target: f64,
    /// Probability that a sample's action is dropped ("none").
    pub drop_action: f64,
    /// Whether the history frames are given (false: the no-history ablation, which sees zeros).
    pub history: bool,
    /// Seed of every random draw.
    pub seed: u64,
    /// Log a CSV row every this many steps.
    pub log_every: usize,
    /// Validate (EMA weights) every this many steps.
    pub validate_every: usize,
    /// Held-out samples of the validation loss.
    pub validation_samples: usize,
    /// Write a checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Start from this checkpoint (of another run with the same network, denoising steps and
    /// data) instead of the seeded initialization: its weights, AdamW moments and EMA, with
    /// this run's schedule from step 0 (a warm restart). The batches, AdamW's bias correction
    /// and the EMA's warm-up count the earlier run's steps, so all of them carry on as they
    /// were: with a constant learning rate, 10 + 10 steps this way are 20 steps of one run.
    ///
    /// A model directory (`config.json` + `aerodm.safetensors`, what `export-model` writes)
    /// may be given instead, when its run's checkpoint is gone: its (EMA) weights start both
    /// the weights and the EMA, AdamW's moments start at zero with their bias correction from
    /// step 1, and the batches carry on after the steps the model says it was trained for.
    pub init: Option<std::path::PathBuf>,
    /// Fine-tune: `init` (a model directory) may have been trained on another dataset, such as
    /// an earlier version of this one with a maneuver redesigned. The run keeps that model's
    /// normalization (the data must be normalized with it, as `aerodm train` does), so the
    /// network's inputs and outputs mean what they meant, and trains on this run's data.
    /// False, the default: `init` must come from this very data.
    pub fine_tune: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            model: Config::default(),
            diffusion_steps: 30,
            steps: 10_000,
            batch: 256,
            lr: 3e-4,
            lr_final_fraction: 0.05,
            warmup: 300,
            weight_decay: 0.01,
            betas: [0.9, 0.999],
            eps: 1e-8,
            grad_clip: 1.0,
            ema_decay: 0.999,
            velocity_weight: 1.0,
            acceleration_weight: 0.0,
            acceleration_snr: 5.0,
            terminal_weight: 0.0,
            thrust_weight: 0.0,
            start_weight: 0.0,
            action_weights: Vec::new(),
            drop_target: 0.15,
            drop_action: 0.15,
            history: true,
            seed: 1,
            log_every: 20,
            validate_every: 250,
            validation_samples: 1024,
            checkpoint_every: 100,
            init: None,
            fine_tune: false,
        }
    }
}

impl TrainConfig {
    /// The learning rate at step `k`.
    pub fn lr_at(&self, k: usize) -> f64 {
        if k < self.warmup {
            return self.lr * (k + 1) as f64 / self.warmup as f64;
        }
        let span = (self.steps.saturating_sub(self.warmup)).max(1) as f64;
        let f = ((k - self.warmup) as f64 / span).min(1.0);
        let lo = self.lr * self.lr_final_fraction;
        lo + (self.lr - lo) * 0.5 * (1.0 + (std::f64::consts::PI * f).cos())
    }

    /// Checks the values, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |f: &str, want: &str| Err(format!("{f}: expected {want}"));
        if self.steps == 0 || self.batch == 0 {
            return bad("steps/batch", "at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "a finite number > 0");
        }
        if !(0.0..=1.0).contains(&self.drop_target) || !(0.0..=1.0).contains(&self.drop_action) {
            return bad("drop_target/drop_action", "probabilities in [0, 1]");
        }
        let weights = [
            ("velocity_weight", self.velocity_weight),
            ("acceleration_weight", self.acceleration_weight),
            ("terminal_weight", self.terminal_weight),
            ("start_weight", self.start_weight),
            ("thrust_weight", self.thrust_weight),
        ];
        if let Some((f, _)) = weights.iter().find(|(_, w)| !(w.is_finite() && *w >= 0.0)) {
            return bad(f, "a finite number ≥ 0");
        }
        if !self.action_weights.is_empty() {
            if self.action_weights.len() != self.model.actions {
                return Err(format!(
                    "action_weights: expected {} weights (one per maneuver, by id) or none, found {}",
                    self.model.actions,
                    self.action_weights.len()
                ));
            }
            if let Some(i) = self.action_weights.iter().position(|w| !(w.is_finite() && *w >= 0.0)) {
                return Err(format!(
                    "action_weights[{i}]: expected a finite number ≥ 0, found {}",
                    self.action_weights[i]
                ));
            }
        }
        if !(self.acceleration_snr.is_finite() && self.acceleration_snr > 0.0) {
            return bad("acceleration_snr", "a finite number > 0");
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return bad("ema_decay", "a number in [0, 1)");
        }
        if self.diffusion_steps < 2 {
            return bad("diffusion_steps", "at least 2");
        }
        if self.model.heads == 0 || !self.model.d_model.is_multiple_of(self.model.heads) {
            return bad("model.heads", "a divisor of model.d_model");
        }
        if self.fine_tune && self.init.is_none() {
            return bad("fine_tune", "an `init` model directory to fine-tune");
        }
        Ok(())
    }
}

/// One batch of training inputs in normalized space.
struct TrainBatch {
    history: Tensor,
    x0: Tensor,
    /// 1 where frame `i+1` is real (the velocity loss's mask), `[B, 59, 1]`.
    vel_mask: Tensor,
    /// 1 at the last real frame of each sample whose target is given, `[B, 60, 1]`.
    end_mask: Tensor,
    /// 1 at the first frame of each sample that sees its history, `[B, 60, 1]`.
    start_mask: Tensor,
    target: Tensor,
    target_mask: Tensor,
    action: Tensor,
}

/// The training data: the records in normalized space, by split.
pub struct TrainData {
    records: Records,
    norm: Normalizer,
    train: Vec<usize>,
    validation: Vec<usize>,
    actions: usize,
}

impl TrainData {
    /// Normalizes `records` with `norm`.
    pub fn new(mut records: Records, norm: Normalizer, actions: usize) -> TrainData {
        norm.frames_to_unit(&mut records.history);
        norm.frames_to_unit(&mut records.frames);
        norm.targets_to_unit(&mut records.target);
        let train = (0..records.len()).filter(|&i| records.split[i] == 0).collect();
        let validation = (0..records.len()).filter(|&i| records.split[i] != 0).collect();
        TrainData { records, norm, train, validation, actions }
    }

    /// The cumulative sampling weights of the training rows under `weights` (by action id;
    /// rows without an action weigh 1), or `None` for uniform sampling (no weights). An error
    /// names the field when no training row has any weight.
    fn cumulative_weights(&self, weights: &[f64]) -> Result<Option<Vec<f64>>, String> {
        if weights.is_empty() {
            return Ok(None);
        }
        let mut acc = 0.0;
        let cum: Vec<f64> = self
            .train
            .iter()
            .map(|&i| {
                acc += weights.get(self.records.action[i] as usize).copied().unwrap_or(1.0);
                acc
            })
            .collect();
        if acc <= 0.0 {
            return Err("action_weights: every training primitive has weight 0".into());
        }
        Ok(Some(cum))
    }

    /// Training and validation rows.
    pub fn sizes(&self) -> (usize, usize) {
        (self.train.len(), self.validation.len())
    }

    /// The normalizer.
    pub fn normalizer(&self) -> &Normalizer {
        &self.norm
    }

    fn batch(
        &self,
        rows: &[usize],
        drops: &[(bool, bool)],
        with_history: bool,
        dev: &Device,
    ) -> candle_core::Result<TrainBatch> {
        let b = rows.len();
        let r = &self.records;
        let mut h = Vec::with_capacity(b * HISTORY * FRAME_DIM);
        let mut x = Vec::with_capacity(b * HORIZON * FRAME_DIM);
        let mut vm = Vec::with_capacity(b * (HORIZON - 1));
        let mut em = Vec::with_capacity(b * HORIZON);
        let mut sm = Vec::with_capacity(b * HORIZON);
        let mut tg = Vec::with_capacity(b * 3);
        let mut tm = Vec::with_capacity(b);
        let mut ac = Vec::with_capacity(b);
        for (&i, &(drop_t, drop_a)) in rows.iter().zip(drops) {
            if with_history {
                h.extend_from_slice(&r.history[i * HISTORY * FRAME_DIM..(i + 1) * HISTORY * FRAME_DIM]);
            } else {
                h.extend(std::iter::repeat_n(0f32, HISTORY * FRAME_DIM));
            }
            x.extend_from_slice(&r.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM]);
            let len = r.length[i] as usize;
            vm.extend((1..HORIZON).map(|k| if k < len { 1f32 } else { 0.0 }));
            em.extend((0..HORIZON).map(|k| if !drop_t && k + 1 == len.clamp(1, HORIZON) { 1f32 } else { 0.0 }));
            sm.extend((0..HORIZON).map(|k| if with_history && k == 0 { 1f32 } else { 0.0 }));
            tg.extend_from_slice(&r.target[i * 3..i * 3 + 3]);
            tm.push(if drop_t { 0f32 } else { 1.0 });
            let a = r.action[i];
            ac.push(if drop_a || a == NO_ACTION || a as usize >= self.actions { self.actions as u32 } else { a });
        }
        Ok(TrainBatch {
            history: Tensor::from_vec(h, (b, HISTORY, FRAME_DIM), dev)?,
            x0: Tensor::from_vec(x, (b, HORIZON, FRAME_DIM), dev)?,
            vel_mask: Tensor::from_vec(vm, (b, HORIZON - 1, 1), dev)?,
            end_mask: Tensor::from_vec(em, (b, HORIZON, 1), dev)?,
            start_mask: Tensor::from_vec(sm, (b, HORIZON, 1), dev)?,
            target: Tensor::from_vec(tg, (b, 3), dev)?,
            target_mask: Tensor::from_vec(tm, b, dev)?,
            action: Tensor::from_vec(ac, b, dev)?,
        })
    }
}

/// Reconstruction MSE plus `w` × the velocity MSE over the position and rotation channels,
/// the latter only between real frames.
pub fn loss(pred: &Tensor, x0: &Tensor, vel_mask: &Tensor, w: f64) -> candle_core::Result<Tensor> {
    let rec = (pred - x0)?.sqr()?.mean_all()?;
    let n = pred.dim(1)?;
    let dp = (pred.narrow(1, 1, n - 1)? - pred.narrow(1, 0, n - 1)?)?.narrow(2, 1, FRAME_DIM - 1)?;
    let dx = (x0.narrow(1, 1, n - 1)? - x0.narrow(1, 0, n - 1)?)?.narrow(2, 1, FRAME_DIM - 1)?;
    let se = (dp - dx)?.sqr()?.broadcast_mul(vel_mask)?.sum_all()?;
    let count = (vel_mask.sum_all()? * (FRAME_DIM - 1) as f64)?.maximum(1.0)?;
    rec + ((se / count)? * w)?
}

/// The acceleration loss: the squared error of the positions' second differences (the
/// acceleration the frames imply, `Δ²p / Δt²`) in physical units of `g`, over the frames whose
/// neighbours are both real, each sample weighted by `signal` (`[B, 1, 1]`; training gives
/// [`snr_weight`]), averaged over the real entries.
///
/// Why: the thrust direction of a frame is `a + g` (differential flatness), so the attitude the
/// model generates only agrees with its positions if their curvature is right to a few
/// centimetres; in normalized units a 6 m/s² error at 0.1 s is 0.011 (positions' std 5.4 m), a
/// share of the reconstruction loss too small to learn from. `scale` is
/// `std_c / (Δt² g)` for the three position channels (`[1, 1, 3]`).
pub fn acceleration_loss(
    pred: &Tensor,
    x0: &Tensor,
    vel_mask: &Tensor,
    scale: &Tensor,
    signal: &Tensor,
) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    let d2 = |t: &Tensor| -> candle_core::Result<Tensor> {
        let p = t.narrow(2, 1, 3)?;
        let a = ((p.narrow(1, 2, n - 2)? - p.narrow(1, 1, n - 2)?.affine(2.0, 0.0)?)? + p.narrow(1, 0, n - 2)?)?;
        a.broadcast_mul(scale)
    };
    // Frame i+2 real ⇔ the velocity mask at i+1 (real frames are a prefix).
    let mask = vel_mask.narrow(1, 1, n - 2)?;
    let se = (d2(pred)? - d2(x0)?)?.sqr()?.broadcast_mul(&mask)?.broadcast_mul(signal)?.sum_all()?;
    let count = (mask.sum_all()? * 3.0)?.maximum(1.0)?;
    se / count
}

/// The anchor loss: the squared distance in metres between the predicted and the true
/// position at the frames `mask` marks (`[B, 60, 1]`, at most one per sample), each sample
/// weighted by `signal` (`[B, 1, 1]`), averaged over the marked frames. Training uses it at the
/// last real frame of samples whose target is given (the terminal loss) and at the first
/// frame of samples that see their history (the start loss).
///
/// Why: the target is the last real frame's position and the history fixes where the first
/// frame must be, so the terminal error and the transition jump the model is judged by are
/// one frame's three position entries among 600 of the reconstruction loss, in units of the
/// positions' 5.4 m std: a 0.3 m miss is 0.003 of a loss near 0.03, diluted 600 times.
/// `scale` is `std_c` (metres per normalized unit) for the three position channels
/// ([`position_scale`]).
pub fn anchor_loss(
    pred: &Tensor,
    x0: &Tensor,
    mask: &Tensor,
    scale: &Tensor,
    signal: &Tensor,
) -> candle_core::Result<Tensor> {
    let d = (pred.narrow(2, 1, 3)? - x0.narrow(2, 1, 3)?)?.broadcast_mul(scale)?;
    let se = d.sqr()?.broadcast_mul(mask)?.broadcast_mul(signal)?.sum_all()?;
    se / mask.sum_all()?.maximum(1.0)?
}

/// The thrust-consistency loss: how far the thrust direction the predicted positions imply
/// (their acceleration `Δ²p / Δt²` plus gravity, in units of `g`: `t = a/g + e₃`) is from the
/// predicted body z `ẑ` of the same frame, as `|t| − t·ẑ` (= `|t| (1 − cos θ)`: zero when they
/// agree, smooth, and small where `|t|` is, near free fall, where the direction says little),
/// over the frames whose neighbours are both real, each sample weighted by `signal`
/// (`[B, 1, 1]`), averaged over those frames. The body z is taken as it is (no gradient), so
/// the term moves the positions towards the attitude the model generates, never the attitude
/// towards the positions.
///
/// Why: differential flatness ties the two (the thrust is along `a + g`), and the sampler's
/// attitude is only flyable if its positions carry it. [`acceleration_loss`] ties the
/// positions' curvature to the expert's instead, which at the small width cost the wall rides
/// their bank (`assets/train/probes/README.md`); this term asks for the same agreement the
/// evaluation measures (`eval::thrust_angles`) from the generated frames alone, whatever
/// maneuver they make. `acc_scale` is [`acceleration_scale`]; `rot` is [`rotation_affine`].
pub fn thrust_loss(
    pred: &Tensor,
    vel_mask: &Tensor,
    acc_scale: &Tensor,
    rot: &(Tensor, Tensor),
    signal: &Tensor,
) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    let dev = pred.device();
    let p = pred.narrow(2, 1, 3)?;
    let acc = ((p.narrow(1, 2, n - 2)? - p.narrow(1, 1, n - 2)?.affine(2.0, 0.0)?)? + p.narrow(1, 0, n - 2)?)?
        .broadcast_mul(acc_scale)?;
    let up = Tensor::from_vec(vec![0f32, 0.0, 1.0], (1, 1, 3), dev)?;
    let t = acc.broadcast_add(&up)?;
    // Body z of the middle frames: the unit cross product of the two 6-D columns (the third
    // column of their Gram–Schmidt rotation), in physical units.
    let r6 = pred.narrow(1, 1, n - 2)?.narrow(2, 4, 6)?.detach().broadcast_mul(&rot.0)?.broadcast_add(&rot.1)?;
    let c = |t: &Tensor, i: usize| t.narrow(2, i, 1);
    let (a, b) = (r6.narrow(2, 0, 3)?, r6.narrow(2, 3, 3)?);
    let z = Tensor::cat(
        &[
            (c(&a, 1)?.mul(&c(&b, 2)?)? - c(&a, 2)?.mul(&c(&b, 1)?)?)?,
            (c(&a, 2)?.mul(&c(&b, 0)?)? - c(&a, 0)?.mul(&c(&b, 2)?)?)?,
            (c(&a, 0)?.mul(&c(&b, 1)?)? - c(&a, 1)?.mul(&c(&b, 0)?)?)?,
        ],
        2,
    )?;
    let z = z.broadcast_div(&(z.sqr()?.sum_keepdim(2)? + 1e-12)?.sqrt()?)?;
    // √(|t|² + ε): the norm's gradient stays finite at t = 0.
    let norm = (t.sqr()?.sum_keepdim(2)? + 1e-6)?.sqrt()?;
    let miss = (norm - t.mul(&z)?.sum_keepdim(2)?)?;
    let mask = vel_mask.narrow(1, 1, n - 2)?;
    let se = miss.broadcast_mul(&mask)?.broadcast_mul(signal)?.sum_all()?;
    se / mask.sum_all()?.maximum(1.0)?
}

/// `(std_c, mean_c)` of the six rotation channels, each `[1, 1, 6]`: normalized 6-D rotations
/// back to physical units ([`thrust_loss`]).
pub fn rotation_affine(norm: &Normalizer, dev: &Device) -> candle_core::Result<(Tensor, Tensor)> {
    Ok((
        Tensor::from_vec(norm.frame_std[4..10].to_vec(), (1, 1, 6), dev)?,
        Tensor::from_vec(norm.frame_mean[4..10].to_vec(), (1, 1, 6), dev)?,
    ))
}

/// `std_c` (metres per normalized unit) for the position channels: [`anchor_loss`]'s scale.
pub fn position_scale(norm: &Normalizer, dev: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_vec((1..4).map(|c| norm.frame_std[c]).collect::<Vec<f32>>(), (1, 1, 3), dev)
}

/// `std_c / (Δt² g)` for the position channels: [`acceleration_loss`]'s scale.
pub fn acceleration_scale(norm: &Normalizer, dev: &Device) -> candle_core::Result<Tensor> {
    let g = crate::flight::Quadrotor::default().gravity;
    position_scale(norm, dev)?.affine(1.0 / (crate::dataset::DT * crate::dataset::DT * g), 0.0)
}

/// `min(1, SNR_k / γ)` per sample, `[B, 1, 1]`: the weight at step `k` of the loss terms in
/// physical units ([`acceleration_loss`], [`anchor_loss`]).
pub fn snr_weight(k: &[u32], s: &Schedule, gamma: f64, dev: &Device) -> candle_core::Result<Tensor> {
    let w = |k: u32| {
        let a = s.alpha_bar[k as usize];
        ((a / (1.0 - a).max(1e-12)) / gamma).min(1.0) as f32
    };
    Tensor::from_vec(k.iter().map(|&k| w(k)).collect::<Vec<_>>(), (k.len(), 1, 1), dev)
}

/// The step's random draws.
struct Draws {
    rows: Vec<usize>,
    k: Vec<u32>,
    drops: Vec<(bool, bool)>,
    noise: Vec<f32>,
}

/// The step's draws: rows of `pool`, uniformly or, with `cum` (the pool's cumulative weights,
/// [`TrainData::cumulative_weights`]), in proportion to their weights.
fn draws(cfg: &TrainConfig, step: usize, pool: &[usize], cum: Option<&[f64]>) -> Draws {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step as u64);
    let rows = (0..cfg.batch)
        .map(|_| match cum {
            None => pool[rng.random_range(0..pool.len())],
            Some(c) => {
                let u = rng.random_range(0.0..c[c.len() - 1]);
                pool[c.partition_point(|&x| x <= u).min(pool.len() - 1)]
            }
        })
        .collect();
    let k = (0..cfg.batch).map(|_| rng.random_range(0..cfg.diffusion_steps as u32)).collect();
    let drops = (0..cfg.batch).map(|_| (rng.random_bool(cfg.drop_target), rng.random_bool(cfg.drop_action))).collect();
    let noise = seeded_normal(cfg.batch * HORIZON * FRAME_DIM, rng.random());
    Draws { rows, k, drops, noise }
}

/// `x_k = √ᾱ_k x⁰ + √(1−ᾱ_k) ε` per sample.
fn noised(x0: &Tensor, k: &[u32], noise: Vec<f32>, s: &Schedule) -> candle_core::Result<Tensor> {
    let b = k.len();
    let dev = x0.device();
    let (a, c): (Vec<f32>, Vec<f32>) =
        k.iter().map(|&k| s.q_coefficients(k as usize)).map(|(a, c)| (a as f32, c as f32)).unzip();
    let a = Tensor::from_vec(a, (b, 1, 1), dev)?;
    let c = Tensor::from_vec(c, (b, 1, 1), dev)?;
    let eps = Tensor::from_vec(noise, x0.shape(), dev)?;
    x0.broadcast_mul(&a)? + eps.broadcast_mul(&c)?
}

/// AdamW moments and the EMA of every variable, by name.
struct OptState {
    m: HashMap<String, Tensor>,
    v: HashMap<String, Tensor>,
    ema: HashMap<String, Tensor>,
}

fn sorted_vars(vm: &VarMap) -> Vec<(String, Var)> {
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
    fn moment_steps(&self) -> usize {
        self.init_moment_steps.unwrap_or(self.init_step)
    }
}

fn save_checkpoint(path: &Path, vars: &[(String, Var)], st: &OptState, info: &CheckpointInfo) -> Result<(), Error> {
    let mut t: HashMap<String, Tensor> = HashMap::new();
    for (n, v) in vars {
        t.insert(format!("w/{n}"), v.as_tensor().clone());
        t.insert(format!("m/{n}"), st.m[n].clone());
        t.insert(format!("v/{n}"), st.v[n].clone());
        t.insert(format!("ema/{n}"), st.ema[n].clone());
    }
    let meta = serde_json::to_string(info).map_err(|e| file_err(path, e))?;
    let tmp = path.with_extension("tmp");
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
    std::fs::write(&tmp, serialized).map_err(|e| file_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| file_err(path, e))?;
    Ok(())
}

/// The description a checkpoint carries in its safetensors metadata.
fn checkpoint_info(path: &Path, bytes: &[u8]) -> Result<CheckpointInfo, Error> {
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| file_err(path, format!("not a checkpoint: {e}")))?;
    meta.metadata()
        .as_ref()
        .and_then(|m| m.get("aerodm"))
        .ok_or_else(|| file_err(path, "not an aerodm checkpoint (no description)"))
        .and_then(|s| serde_json::from_str(s).map_err(|e| file_err(path, format!("description: {e}"))))
}

/// Loads a checkpoint into `vars` after `check` has accepted its description.
fn load_checkpoint(
    path: &Path,
    vars: &[(String, Var)],
    check: impl Fn(&CheckpointInfo) -> Result<(), Error>,
) -> Result<(OptState, CheckpointInfo), Error> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e))?;
    let info = checkpoint_info(path, &bytes)?;
    check(&info)?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| file_err(path, format!("corrupt: {e}")))?;
    let get = |name: &str, want: &[usize]| read_f32(&st, name, want, path);
    let mut s = OptState { m: HashMap::new(), v: HashMap::new(), ema: HashMap::new() };
    for (n, var) in vars {
        let dims = var.dims().to_vec();
        var.set(&get(&format!("w/{n}"), &dims)?)?;
        s.m.insert(n.clone(), get(&format!("m/{n}"), &dims)?);
        s.v.insert(n.clone(), get(&format!("v/{n}"), &dims)?);
        s.ema.insert(n.clone(), get(&format!("ema/{n}"), &dims)?);
    }
    Ok((s, info))
}

/// The start of a run from a model directory (`TrainConfig::init`): its weights into `vars`
/// (checked as `Model::load` checks them, and against this run's network and data); returns
/// the steps and seconds it was trained for.
fn init_from_model(
    dir: &Path,
    vars: &[(String, Var)],
    cfg: &TrainConfig,
    data: &TrainData,
    data_id: &str,
) -> Result<(usize, f64), Error> {
    let f = super::sampler::ModelFile::load(dir)?;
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
    let (tensors, _) = f.read_weights(&dir.join("aerodm.safetensors"))?;
    for (n, var) in vars {
        var.set(&tensors[n])?;
    }
    Ok((steps, secs))
}

/// Zero AdamW moments and an EMA equal to the current weights.
fn fresh_state(vars: &[(String, Var)]) -> candle_core::Result<OptState> {
    let zeros = |v: &Var| Tensor::zeros(v.shape(), DType::F32, &Device::Cpu);
    let mut st = OptState { m: HashMap::new(), v: HashMap::new(), ema: HashMap::new() };
    for (n, v) in vars {
        st.m.insert(n.clone(), zeros(v)?);
        st.v.insert(n.clone(), zeros(v)?);
        st.ema.insert(n.clone(), v.as_tensor().copy()?);
    }
    Ok(st)
}

/// What a run reports.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Steps done (all runs).
    pub step: usize,
    /// Last validation loss (EMA weights), if any.
    pub validation_loss: Option<f64>,
    /// Training seconds (all runs).
    pub train_seconds: f64,
    /// Samples per second in this run.
    pub samples_per_second: f64,
}

/// The EMA weights as a model.
fn ema_model(st: &OptState, cfg: &Config) -> candle_core::Result<Denoiser> {
    let vb = VarBuilder::from_tensors(st.ema.clone(), DType::F32, &Device::Cpu);
    Ok(Denoiser::new(vb, *cfg)?.detached())
}

/// The validation loss: the paper's loss (reconstruction + velocity) whatever the weights of
/// the terms in physical units are, so runs with and without them compare.
fn validation_loss(m: &Denoiser, data: &TrainData, cfg: &TrainConfig, s: &Schedule) -> candle_core::Result<f64> {
    let dev = Device::Cpu;
    let n = cfg.validation_samples.min(data.validation.len());
    if n == 0 {
        return Ok(f64::NAN);
    }
    // A fixed subset, fixed steps and fixed noise: comparable across validations.
    let stride = (data.validation.len() / n).max(1);
    let rows: Vec<usize> = (0..n).map(|i| data.validation[i * stride]).collect();
    let mut total = 0.0;
    let mut count = 0;
    let w = m.block_weights(false)?;
    for (ci, chunk) in rows.chunks(256).enumerate() {
        let drops = vec![(false, false); chunk.len()];
        let b = data.batch(chunk, &drops, cfg.history, &dev)?;
        let k: Vec<u32> = (0..chunk.len()).map(|i| ((ci * 256 + i) % cfg.diffusion_steps) as u32).collect();
        let x = noised(&b.x0, &k, seeded_normal(chunk.len() * HORIZON * FRAME_DIM, 1_000_003 + ci as u64), s)?;
        let kt = Tensor::from_vec(k, chunk.len(), &dev)?;
        let cond = m.conditions(&kt, &b.target, &b.target_mask, &b.action)?;
        let pred = m.forward_weights(&b.history, &x, &cond, Some(&w))?;
        total += loss(&pred, &b.x0, &b.vel_mask, cfg.velocity_weight)?.to_scalar::<f32>()? as f64 * chunk.len() as f64;
        count += chunk.len();
    }
    Ok(total / count as f64)
}

/// Files of a run directory.
pub struct RunFiles {
    /// `checkpoint.safetensors`.
    pub checkpoint: PathBuf,
    /// `log.csv`.
    pub log: PathBuf,
    /// `loss.png`.
    pub plot: PathBuf,
    /// `config.json` (the run's configuration).
    pub config: PathBuf,
}

impl RunFiles {
    /// The files under `dir`.
    pub fn new(dir: &Path) -> RunFiles {
        RunFiles {
            checkpoint: dir.join("checkpoint.safetensors"),
            log: dir.join("log.csv"),
            plot: dir.join("loss.png"),
            config: dir.join("config.json"),
        }
    }
}

const LOG_HEADER: &str = "step,lr,train_loss,validation_loss,samples_per_second,train_seconds";

/// Reads the CSV log's rows `(step, train_loss, validation_loss)`.
pub fn read_log(path: &Path) -> Vec<(usize, f64, f64)> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.first()?.parse().ok()?,
                f.get(2)?.parse().unwrap_or(f64::NAN),
                f.get(3)?.parse().unwrap_or(f64::NAN),
            ))
        })
        .collect()
}

/// Draws the loss curves of a log.
pub fn plot_log(log: &Path, png: &Path, title: &str) -> Result<(), crate::io::FileError> {
    let rows = read_log(log);
    let train: Vec<(f64, f64)> = rows.iter().filter(|r| r.1.is_finite()).map(|r| (r.0 as f64, r.1)).collect();
    let val: Vec<(f64, f64)> = rows.iter().filter(|r| r.2.is_finite()).map(|r| (r.0 as f64, r.2)).collect();
    let mut cv = crate::plot::Canvas::new(900, 500);
    let series = [
        crate::plot::Series { label: "training loss", points: &train, color: crate::plot::colors::SERIES[0] },
        crate::plot::Series { label: "validation loss (EMA)", points: &val, color: crate::plot::colors::SERIES[1] },
    ];
    crate::plot::line_chart(&mut cv, (0, 0, 900, 500), title, "step", &series, true);
    cv.save(png)
}

/// Trains (or resumes) the run in `dir` on `data` up to `cfg.steps` or `stop_after` more
/// steps, whichever comes first; checkpoints every `cfg.checkpoint_every` steps and at the
/// end. `data_id` names the data in the checkpoint.
pub fn train(
    dir: &Path,
    cfg: &TrainConfig,
    data: &TrainData,
    data_id: &str,
    stop_after: Option<usize>,
    quiet: bool,
) -> Result<TrainSummary, Error> {
    cfg.validate().map_err(|e| file_err(&dir.join("config.json"), e))?;
    std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
    let files = RunFiles::new(dir);
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let model = Denoiser::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), cfg.model)?;
    // Initial weights from the seed (candle's own initializers are not seeded).
    let vars = sorted_vars(&vm);
    for (i, (name, v)) in vars.iter().enumerate() {
        let init = super::model::initial_value(name, v.dims(), cfg.seed.wrapping_mul(7919).wrapping_add(i as u64))?;
        v.set(&init)?;
    }
    let (mut st, mut step, mut train_seconds, pending, init_step, init_moment_steps) = if files.checkpoint.exists() {
        let (st, info) = load_checkpoint(&files.checkpoint, &vars, |info| {
            if info.config != *cfg {
                return Err(file_err(
                    &files.checkpoint,
                    "was written with another configuration (start a new run directory, or use the same --config)",
                ));
            }
            if info.data != data_id {
                return Err(file_err(&files.checkpoint, format!("was trained on data {}, not {data_id}", info.data)));
            }
            if info.normalizer != data.norm {
                return Err(file_err(
                    &files.checkpoint,
                    "was trained with another normalization of the data (an older aerodm?); start a new run directory",
                ));
            }
            Ok(())
        })?;
        (st, info.step, info.train_seconds, info.pending_loss, info.init_step, info.init_moment_steps)
    } else if let Some(init) = cfg.init.as_ref().filter(|p| p.is_dir()) {
        let (steps, secs) = init_from_model(init, &vars, cfg, data, data_id)?;
        (fresh_state(&vars)?, 0, secs, (0.0, 0), steps, Some(0))
    } else if let Some(init) = cfg.init.as_ref().filter(|_| cfg.fine_tune) {
        return Err(file_err(
            init,
            "fine_tune: expected a model directory (config.json + aerodm.safetensors, `aerodm export-model`) to start from",
        ));
    } else if let Some(init) = &cfg.init {
        let (st, info) = load_checkpoint(init, &vars, |info| {
            let c = &info.config;
            if c.model != cfg.model || c.diffusion_steps != cfg.diffusion_steps {
                return Err(file_err(
                    init,
                    format!(
                        "init: this checkpoint is of another network (model {:?}, {} denoising steps; the config asks for {:?}, {})",
                        c.model, c.diffusion_steps, cfg.model, cfg.diffusion_steps
                    ),
                ));
            }
            if info.data != data_id || info.normalizer != data.norm {
                return Err(file_err(
                    init,
                    format!(
                        "init: this checkpoint was trained on data {}, not {data_id} (or with another normalization)",
                        info.data
                    ),
                ));
            }
            Ok(())
        })?;
        (st, 0, info.train_seconds, (0.0, 0), info.init_step + info.step, Some(info.moment_steps() + info.step))
    } else {
        (fresh_state(&vars)?, 0, 0.0, (0.0, 0), 0, None)
    };
    let moment_steps = init_moment_steps.unwrap_or(init_step);
    std::fs::write(&files.config, serde_json::to_string_pretty(cfg).unwrap_or_default())
        .map_err(|e| file_err(&files.config, e))?;
    // The log keeps only rows up to the checkpoint (a killed run may have logged past it).
    let mut rows: Vec<String> = std::fs::read_to_string(&files.log)
        .unwrap_or_default()
        .lines()
        .skip(1)
        .filter(|l| l.split(',').next().and_then(|s| s.parse::<usize>().ok()).is_some_and(|s| s <= step))
        .map(String::from)
        .collect();
    rows.insert(0, LOG_HEADER.to_string());
    std::fs::write(&files.log, rows.join("\n") + "\n").map_err(|e| file_err(&files.log, e))?;
    let mut log = std::fs::OpenOptions::new().append(true).open(&files.log).map_err(|e| file_err(&files.log, e))?;

    let cum = data.cumulative_weights(&cfg.action_weights).map_err(|e| file_err(&dir.join("config.json"), e))?;
    let schedule = Schedule::exponential(cfg.diffusion_steps);
    let acc_scale = acceleration_scale(&data.norm, &dev)?;
    let pos_scale = position_scale(&data.norm, &dev)?;
    let rot_affine = rotation_affine(&data.norm, &dev)?;
    let end = stop_after.map_or(cfg.steps, |n| (step + n).min(cfg.steps));
    let start_step = step;
    let mut progress = crate::progress::Progress::new("training steps", cfg.steps as u64, step as u64);
    let run_start = std::time::Instant::now();
    let (mut loss_acc, mut loss_n) = pending;
    let mut last_val = None;
    let info = |step: usize, secs: f64, pending_loss: (f64, usize)| CheckpointInfo {
        step,
        config: cfg.clone(),
        normalizer: data.norm.clone(),
        train_seconds: secs,
        data: data_id.to_string(),
        pending_loss,
        init_step,
        init_moment_steps,
    };
    while step < end {
        let t0 = std::time::Instant::now();
        // Every step these weights have seen, the earlier run's included: the batches and the
        // EMA warm-up carry on from where that run stopped (and AdamW's bias correction, unless
        // the moments started afresh from a model directory).
        let seen = init_step + step;
        let d = draws(cfg, seen, &data.train, cum.as_deref());
        let b = data.batch(&d.rows, &d.drops, cfg.history, &dev)?;
        let x = noised(&b.x0, &d.k, d.noise, &schedule)?;
        let kt = Tensor::from_vec(d.k.clone(), cfg.batch, &dev)?;
        let pred = model.forward(&b.history, &x, &kt, &b.target, &b.target_mask, &b.action)?;
        let mut l = loss(&pred, &b.x0, &b.vel_mask, cfg.velocity_weight)?;
        if cfg.acceleration_weight > 0.0
            || cfg.terminal_weight > 0.0
            || cfg.start_weight > 0.0
            || cfg.thrust_weight > 0.0
        {
            let signal = snr_weight(&d.k, &schedule, cfg.acceleration_snr, &dev)?;
            if cfg.acceleration_weight > 0.0 {
                l = (l
                    + (acceleration_loss(&pred, &b.x0, &b.vel_mask, &acc_scale, &signal)? * cfg.acceleration_weight)?)?;
            }
            if cfg.terminal_weight > 0.0 {
                l = (l + (anchor_loss(&pred, &b.x0, &b.end_mask, &pos_scale, &signal)? * cfg.terminal_weight)?)?;
            }
            if cfg.start_weight > 0.0 {
                l = (l + (anchor_loss(&pred, &b.x0, &b.start_mask, &pos_scale, &signal)? * cfg.start_weight)?)?;
            }
            if cfg.thrust_weight > 0.0 {
                l = (l + (thrust_loss(&pred, &b.vel_mask, &acc_scale, &rot_affine, &signal)? * cfg.thrust_weight)?)?;
            }
        }
        let lv = l.to_scalar::<f32>()? as f64;
        if !lv.is_finite() {
            return Err(file_err(
                &files.checkpoint,
                format!("the loss became {lv} at step {step}; the last checkpoint is kept"),
            ));
        }
        let grads = l.backward()?;
        // Global gradient norm, then clipping, AdamW and the EMA in one pass per variable
        // over plain slices (candle's elementwise ops would take ~17 passes with a thread
        // hand-off each: measured as a third of a B = 128 step).
        let mut gs: Vec<Option<Vec<f32>>> = Vec::with_capacity(vars.len());
        let mut sq = 0f64;
        for (_, v) in &vars {
            let g = match grads.get(v.as_tensor()) {
                Some(g) => Some(g.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            if let Some(g) = &g {
                sq += g.iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>();
            }
            gs.push(g);
        }
        drop(grads);
        let scale = if sq.sqrt() > cfg.grad_clip { (cfg.grad_clip / sq.sqrt()) as f32 } else { 1.0 };
        let lr = cfg.lr_at(step);
        let t = (moment_steps + step + 1) as i32;
        let (b1, b2) = (cfg.betas[0] as f32, cfg.betas[1] as f32);
        let (c1, c2) = ((1.0 - cfg.betas[0].powi(t)) as f32, (1.0 - cfg.betas[1].powi(t)) as f32);
        let ema_d = cfg.ema_decay.min((1.0 + seen as f64) / (10.0 + seen as f64)) as f32;
        let (lr32, decay, eps) = (lr as f32, (1.0 - lr * cfg.weight_decay) as f32, cfg.eps as f32);
        for ((n, v), g) in vars.iter().zip(gs) {
            let Some(g) = g else { continue };
            let mut w = v.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let mut m = st.m[n].flatten_all()?.to_vec1::<f32>()?;
            let mut vv = st.v[n].flatten_all()?.to_vec1::<f32>()?;
            let mut e = st.ema[n].flatten_all()?.to_vec1::<f32>()?;
            for i in 0..w.len() {
                let gi = g[i] * scale;
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                vv[i] = b2 * vv[i] + (1.0 - b2) * gi * gi;
                w[i] = w[i] * decay - lr32 * (m[i] / c1) / ((vv[i] / c2).sqrt() + eps);
                e[i] = ema_d * e[i] + (1.0 - ema_d) * w[i];
            }
            let shape = v.shape().clone();
            v.set(&Tensor::from_vec(w, shape.clone(), &dev)?)?;
            st.m.insert(n.clone(), Tensor::from_vec(m, shape.clone(), &dev)?);
            st.v.insert(n.clone(), Tensor::from_vec(vv, shape.clone(), &dev)?);
            st.ema.insert(n.clone(), Tensor::from_vec(e, shape, &dev)?);
        }
        step += 1;
        train_seconds += t0.elapsed().as_secs_f64();
        loss_acc += lv;
        loss_n += 1;
        let mut val = None;
        if step.is_multiple_of(cfg.validate_every) || step == cfg.steps {
            val = Some(validation_loss(&ema_model(&st, &cfg.model)?, data, cfg, &schedule)?);
            last_val = val;
        }
        if step.is_multiple_of(cfg.log_every) || val.is_some() || step == cfg.steps {
            let sps = (step - start_step) as f64 * cfg.batch as f64 / run_start.elapsed().as_secs_f64().max(1e-9);
            writeln!(
                log,
                "{step},{lr:.6e},{:.6},{},{sps:.1},{train_seconds:.1}",
                loss_acc / loss_n.max(1) as f64,
                val.map(|v| format!("{v:.6}")).unwrap_or_default()
            )
            .map_err(|e| file_err(&files.log, e))?;
            (loss_acc, loss_n) = (0.0, 0);
        }
        if step.is_multiple_of(cfg.checkpoint_every) || step == end {
            save_checkpoint(&files.checkpoint, &vars, &st, &info(step, train_seconds, (loss_acc, loss_n)))?;
            let _ = plot_log(&files.log, &files.plot, "AeroDM training");
        }
        if !quiet {
            progress.advance(
                1,
                &format!("loss {lv:.4}, lr {lr:.2e}, {:.0} samples/s", cfg.batch as f64 / t0.elapsed().as_secs_f64()),
            );
        }
    }
    Ok(TrainSummary {
        step,
        validation_loss: last_val,
        train_seconds,
        samples_per_second: (step - start_step) as f64 * cfg.batch as f64 / run_start.elapsed().as_secs_f64().max(1e-9),
    })
}

/// The EMA weights of a run's checkpoint, under the model's variable names.
pub fn checkpoint_ema(path: &Path) -> Result<(HashMap<String, Tensor>, CheckpointInfo), Error> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e))?;
    let info = checkpoint_info(path, &bytes)?;
    let all = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    let ema = all.into_iter().filter_map(|(k, v)| k.strip_prefix("ema/").map(|n| (n.to_string(), v))).collect();
    Ok((ema, info))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_loss_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Two frames, one sample: x0 all zeros, prediction moves channel 1 by 1 and channel 0
        // (the flag, excluded from the velocity term) by 2 at the second frame.
        let mut p = vec![0f32; 2 * FRAME_DIM];
        p[FRAME_DIM] = 2.0;
        p[FRAME_DIM + 1] = 1.0;
        let pred = Tensor::from_vec(p, (1, 2, FRAME_DIM), &dev)?;
        let x0 = Tensor::zeros((1, 2, FRAME_DIM), DType::F32, &dev)?;
        let mask = Tensor::ones((1, 1, 1), DType::F32, &dev)?;
        // Reconstruction: (4 + 1) / 20. Velocity: Δ = 1 on one of 9 channels → 1/9.
        let l = loss(&pred, &x0, &mask, 1.0)?.to_scalar::<f32>()?;
        assert!((l - (5.0 / 20.0 + 1.0 / 9.0)).abs() < 1e-6, "{l}");
        // A masked (padded) next frame removes the velocity term.
        let l0 = loss(&pred, &x0, &Tensor::zeros((1, 1, 1), DType::F32, &dev)?, 1.0)?.to_scalar::<f32>()?;
        assert!((l0 - 5.0 / 20.0).abs() < 1e-6, "{l0}");
        Ok(())
    }

    #[test]
    fn acceleration_loss_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Three frames, one sample: x0 all zeros, the prediction's middle frame moved by δ in
        // x (channel 1): Δ²x = −2δ, in units of g: −2δ·s_x; one of three channels, weight ½.
        let d = 0.01f32;
        let mut p = vec![0f32; 3 * FRAME_DIM];
        p[FRAME_DIM + 1] = d;
        // The flag and the rotation channels do not enter.
        p[FRAME_DIM] = 3.0;
        p[FRAME_DIM + 5] = -2.0;
        let pred = Tensor::from_vec(p, (1, 3, FRAME_DIM), &dev)?;
        let x0 = Tensor::zeros((1, 3, FRAME_DIM), DType::F32, &dev)?;
        let mut norm = Normalizer {
            frame_mean: [0.0; FRAME_DIM],
            frame_std: [1.0; FRAME_DIM],
            frame_box: [[-1.0, 1.0]; FRAME_DIM],
            target_mean: [0.0; 3],
            target_std: [1.0; 3],
        };
        norm.frame_std[1] = 5.0;
        let scale = acceleration_scale(&norm, &dev)?;
        let sx = 5.0 / (crate::dataset::DT * crate::dataset::DT * crate::flight::Quadrotor::default().gravity);
        let signal = Tensor::from_vec(vec![0.5f32], (1, 1, 1), &dev)?;
        let real = Tensor::ones((1, 2, 1), DType::F32, &dev)?;
        let l = acceleration_loss(&pred, &x0, &real, &scale, &signal)?.to_scalar::<f32>()? as f64;
        let want = 0.5 * (2.0 * d as f64 * sx).powi(2) / 3.0;
        assert!((l - want).abs() < 1e-6 * want.max(1.0), "{l} vs {want}");
        // The same offset on x0 too: no error. The third frame padded: no term.
        assert!(acceleration_loss(&pred, &pred, &real, &scale, &signal)?.to_scalar::<f32>()?.abs() < 1e-9);
        let padded = Tensor::from_vec(vec![1f32, 0.0], (1, 2, 1), &dev)?;
        assert_eq!(acceleration_loss(&pred, &x0, &padded, &scale, &signal)?.to_scalar::<f32>()?, 0.0);
        Ok(())
    }

    #[test]
    fn anchor_loss_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Two samples of three frames. Sample 0 ends at frame 1 (target given), sample 1 has
        // its target dropped. The prediction is off by δ in y (channel 2) at every frame of
        // both, and by 7 in the flag and a rotation channel, which do not enter.
        let d = 0.02f32;
        let mut p = vec![0f32; 2 * 3 * FRAME_DIM];
        for f in 0..6 {
            p[f * FRAME_DIM + 2] = d;
            p[f * FRAME_DIM] = 7.0;
            p[f * FRAME_DIM + 6] = 7.0;
        }
        let pred = Tensor::from_vec(p, (2, 3, FRAME_DIM), &dev)?;
        let x0 = Tensor::zeros((2, 3, FRAME_DIM), DType::F32, &dev)?;
        let mut norm = Normalizer {
            frame_mean: [0.0; FRAME_DIM],
            frame_std: [1.0; FRAME_DIM],
            frame_box: [[-1.0, 1.0]; FRAME_DIM],
            target_mean: [0.0; 3],
            target_std: [1.0; 3],
        };
        norm.frame_std[2] = 4.0;
        let scale = position_scale(&norm, &dev)?;
        let end = Tensor::from_vec(vec![0f32, 1.0, 0.0, 0.0, 0.0, 0.0], (2, 3, 1), &dev)?;
        let signal = Tensor::from_vec(vec![0.5f32, 1.0], (2, 1, 1), &dev)?;
        let l = anchor_loss(&pred, &x0, &end, &scale, &signal)?.to_scalar::<f32>()? as f64;
        // One masked frame: ½ (4 δ)² metres².
        let want = 0.5 * (4.0 * d as f64).powi(2);
        assert!((l - want).abs() < 1e-6 * want, "{l} vs {want}");
        assert_eq!(
            anchor_loss(&pred, &x0, &Tensor::zeros((2, 3, 1), DType::F32, &dev)?, &scale, &signal)?
                .to_scalar::<f32>()?,
            0.0
        );
        Ok(())
    }

    #[test]
    fn thrust_loss_matches_a_hand_computation_and_moves_only_the_positions() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let g = crate::flight::Quadrotor::default().gravity;
        let dt = crate::dataset::DT;
        // Rotation channel 4 (the first column's x) is stored as (v − 0.5) / 2: the loss must
        // read rotations in physical units.
        let mut norm = Normalizer {
            frame_mean: [0.0; FRAME_DIM],
            frame_std: [1.0; FRAME_DIM],
            frame_box: [[-1.0, 1.0]; FRAME_DIM],
            target_mean: [0.0; 3],
            target_std: [1.0; 3],
        };
        norm.frame_mean[4] = 0.5;
        norm.frame_std[4] = 2.0;
        norm.frame_std[1] = 3.0;
        let acc = acceleration_scale(&norm, &dev)?;
        let rot = rotation_affine(&norm, &dev)?;
        // Three frames; the third frame's x (3 m per unit) is chosen so that a/g = (1, 0, 0)
        // at the middle frame: t = (1, 0, 1), |t| = √2. A level attitude (columns x, y) at
        // the middle frame: ẑ = e₃, t·ẑ = 1, so the loss is √2 − 1 (× signal ½).
        let frames = |x2: f32, col1: [f32; 3]| {
            let mut p = vec![0f32; 3 * FRAME_DIM];
            for f in 0..3 {
                p[f * FRAME_DIM + 4] = (col1[0] - 0.5) / 2.0;
                p[f * FRAME_DIM + 5] = col1[1];
                p[f * FRAME_DIM + 6] = col1[2];
                p[f * FRAME_DIM + 8] = 1.0;
            }
            p[2 * FRAME_DIM + 1] = x2;
            p
        };
        let x2 = (dt * dt * g / 3.0) as f32;
        let signal = Tensor::from_vec(vec![0.5f32], (1, 1, 1), &dev)?;
        let real = Tensor::ones((1, 2, 1), DType::F32, &dev)?;
        let level = Tensor::from_vec(frames(x2, [1.0, 0.0, 0.0]), (1, 3, FRAME_DIM), &dev)?;
        let l = thrust_loss(&level, &real, &acc, &rot, &signal)?.to_scalar::<f32>()? as f64;
        let want = 0.5 * (2f64.sqrt() - 1.0);
        assert!((l - want).abs() < 1e-5, "{l} vs {want}");
        // Tilted along t (first column (1, 0, −1)/√2 × second (0, 1, 0) = (1, 0, 1)/√2): no loss.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let along = Tensor::from_vec(frames(x2, [h, 0.0, -h]), (1, 3, FRAME_DIM), &dev)?;
        assert!(thrust_loss(&along, &real, &acc, &rot, &signal)?.to_scalar::<f32>()?.abs() < 1e-5);
        // The third frame padded: no term.
        let padded = Tensor::from_vec(vec![1f32, 0.0], (1, 2, 1), &dev)?;
        assert_eq!(thrust_loss(&level, &padded, &acc, &rot, &signal)?.to_scalar::<f32>()?, 0.0);
        // The gradient: on the positions it is the finite difference's, on the rotations zero.
        let var = Var::from_tensor(&level)?;
        let grads = thrust_loss(var.as_tensor(), &real, &acc, &rot, &signal)?.backward()?;
        let grad = grads.get(var.as_tensor()).expect("a gradient").flatten_all()?.to_vec1::<f32>()?;
        let base = frames(x2, [1.0, 0.0, 0.0]);
        for (i, &gi) in grad.iter().enumerate() {
            let ch = i % FRAME_DIM;
            if ch >= 4 {
                assert_eq!(gi, 0.0, "rotation entry {i} got a gradient");
                continue;
            }
            let e = 1e-3f32;
            let at = |d: f32| -> candle_core::Result<f64> {
                let mut p = base.clone();
                p[i] += d;
                Ok(thrust_loss(&Tensor::from_vec(p, (1, 3, FRAME_DIM), &dev)?, &real, &acc, &rot, &signal)?
                    .to_scalar::<f32>()? as f64)
            };
            let fd = (at(e)? - at(-e)?) / (2.0 * e as f64);
            assert!(
                (gi as f64 - fd).abs() < 2e-2 * fd.abs().max(1.0),
                "entry {i}: gradient {gi} vs finite difference {fd}"
            );
        }
        assert!(grad[FRAME_DIM + 1].abs() > 1.0, "the middle frame's x pulls the loss");
        Ok(())
    }

    #[test]
    fn the_anchor_masks_mark_the_last_real_frame_of_targeted_samples_and_the_first_with_history()
    -> candle_core::Result<()> {
        let mut r = Records::default();
        for (length, action) in [(3u32, 0u32), (HORIZON as u32, 1)] {
            let p = crate::dataset::Primitive {
                history: [[0.0; FRAME_DIM]; HISTORY],
                frames: [[0.0; FRAME_DIM]; HORIZON],
                target: [1.0, 2.0, 3.0],
                action,
                length,
            };
            r.push(&p, 0, 0);
        }
        let norm = Normalizer::fit(&r);
        let data = TrainData::new(r, norm, 5);
        let b = data.batch(&[0, 1, 0], &[(false, false), (false, true), (true, false)], true, &Device::Cpu)?;
        let m = b.end_mask.squeeze(2)?.to_vec2::<f32>()?;
        let ones = |row: &[f32]| row.iter().enumerate().filter(|(_, v)| **v == 1.0).map(|(i, _)| i).collect::<Vec<_>>();
        assert_eq!(ones(&m[0]), vec![2]);
        assert_eq!(ones(&m[1]), vec![HORIZON - 1]);
        assert!(ones(&m[2]).is_empty(), "a dropped target has no terminal term");
        let s = b.start_mask.squeeze(2)?.to_vec2::<f32>()?;
        assert!(s.iter().all(|row| ones(row) == vec![0]));
        let b = data.batch(&[0], &[(false, false)], false, &Device::Cpu)?;
        assert_eq!(b.start_mask.sum_all()?.to_scalar::<f32>()?, 0.0, "no history, no start term");
        Ok(())
    }

    #[test]
    fn action_weights_draw_each_maneuver_in_proportion() {
        let mut r = Records::default();
        // 400 primitives of each of 5 maneuvers, and 400 without an action.
        for i in 0..2400u32 {
            let action = if i % 6 == 5 { NO_ACTION } else { i % 6 };
            let p = crate::dataset::Primitive {
                history: [[0.0; FRAME_DIM]; HISTORY],
                frames: [[0.0; FRAME_DIM]; HORIZON],
                target: [1.0, 2.0, 3.0],
                action,
                length: 10,
            };
            r.push(&p, 0, 0);
        }
        let norm = Normalizer::fit(&r);
        let data = TrainData::new(r, norm, 5);
        let cfg = TrainConfig { batch: 4000, action_weights: vec![1.0, 2.0, 0.0, 1.0, 4.0], ..Default::default() };
        assert!(cfg.validate().is_ok());
        let cum = data.cumulative_weights(&cfg.action_weights).unwrap();
        let d = draws(&cfg, 3, &data.train, cum.as_deref());
        let share =
            |a: u32| d.rows.iter().filter(|&&i| data.records.action[i] == a).count() as f64 / d.rows.len() as f64;
        // Weights 1, 2, 0, 1, 4 and 1 (no action): shares 1/9, 2/9, 0, 1/9, 4/9, 1/9.
        for (a, want) in
            [(0, 1.0 / 9.0), (1, 2.0 / 9.0), (2, 0.0), (3, 1.0 / 9.0), (4, 4.0 / 9.0), (NO_ACTION, 1.0 / 9.0)]
        {
            assert!((share(a) - want).abs() < 0.025, "action {a}: share {} vs {want}", share(a));
        }
        // Reproducible, and no weights is uniform sampling as before.
        assert_eq!(draws(&cfg, 3, &data.train, cum.as_deref()).rows, d.rows);
        assert!(data.cumulative_weights(&[]).unwrap().is_none());
        // Bad weights name the field.
        let e = TrainConfig { action_weights: vec![1.0; 3], ..Default::default() }.validate().unwrap_err();
        assert!(e.starts_with("action_weights:"), "{e}");
        let e = TrainConfig { action_weights: vec![1.0, f64::NAN, 1.0, 1.0, 1.0], ..Default::default() }
            .validate()
            .unwrap_err();
        assert!(e.starts_with("action_weights[1]"), "{e}");
        assert!(data.cumulative_weights(&[0.0; 5]).is_ok(), "the primitives without an action still weigh 1");
    }

    #[test]
    fn learning_rate_warms_up_and_decays() {
        let c = TrainConfig { steps: 1000, warmup: 100, lr: 1e-3, lr_final_fraction: 0.1, ..Default::default() };
        assert!((c.lr_at(0) - 1e-5).abs() < 1e-12);
        assert!((c.lr_at(99) - 1e-3).abs() < 1e-12);
        assert!((c.lr_at(100) - 1e-3).abs() < 1e-12);
        assert!((c.lr_at(1000) - 1e-4).abs() < 1e-12);
        assert!(c.lr_at(550) < 1e-3 && c.lr_at(550) > 1e-4);
    }
}
