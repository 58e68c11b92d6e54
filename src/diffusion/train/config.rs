//! The definition of a training run: network, schedule, optimizer, losses, data sampling.

use serde::{Deserialize, Serialize};

use super::super::model::{Config, MAX_DIFFUSION_STEPS};
#[cfg(doc)]
use super::loss::{acceleration_loss, anchor_loss, thrust_loss};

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
        self.model.validate()?;
        if self.diffusion_steps > MAX_DIFFUSION_STEPS {
            return Err(format!(
                "diffusion_steps: expected at most {MAX_DIFFUSION_STEPS}, found {}",
                self.diffusion_steps
            ));
        }
        if self.fine_tune && self.init.is_none() {
            return bad("fine_tune", "an `init` model directory to fine-tune");
        }
        Ok(())
    }
}
#[cfg(test)]
mod tests {
    use super::*;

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
