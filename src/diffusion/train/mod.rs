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

pub mod adamw;
mod checkpoint;
mod config;
mod data;
mod log;
mod loss;
mod normalizer;

use std::io::Write;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::Serialize;

pub use adamw::{AdamW, StepSettings};
pub use checkpoint::{CheckpointInfo, checkpoint_ema, read_checkpoint};
use checkpoint::{init_from_model, load_checkpoint, save_checkpoint, sorted_vars};
pub use config::TrainConfig;
pub use data::TrainData;
use data::{draws, noised};
use log::LOG_HEADER;
pub use log::{RunFiles, plot_log, read_log};
pub use loss::{
    acceleration_loss, acceleration_scale, anchor_loss, loss, position_scale, rotation_affine, snr_weight, thrust_loss,
};
pub use normalizer::Normalizer;

use super::model::{Config, Denoiser, seeded_normal};
use super::schedule::Schedule;
use super::{Error, file_err};
use crate::base::FRAME_DIM;
use crate::dataset::HORIZON;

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
fn ema_model(opt: &AdamW, cfg: &Config) -> candle_core::Result<Denoiser> {
    let vb = VarBuilder::from_tensors(opt.ema().clone(), DType::F32, &Device::Cpu);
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
    let (mut opt, mut step, mut train_seconds, pending, init_step, init_moment_steps) = if files.checkpoint.exists() {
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
        (AdamW::new(&vars)?, 0, secs, (0.0, 0), steps, Some(0))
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
        (AdamW::new(&vars)?, 0, 0.0, (0.0, 0), 0, None)
    };
    let moment_steps = init_moment_steps.unwrap_or(init_step);
    // Both rewritten whole, atomically: a run killed while writing them leaves the old ones.
    crate::io::write_atomic(&files.config, serde_json::to_string_pretty(cfg).unwrap_or_default().as_bytes(), true)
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
    crate::io::write_atomic(&files.log, (rows.join("\n") + "\n").as_bytes(), true)
        .map_err(|e| file_err(&files.log, e))?;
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
        let lr = cfg.lr_at(step);
        opt.step(
            &vars,
            &grads,
            &StepSettings {
                lr,
                betas: cfg.betas,
                eps: cfg.eps,
                weight_decay: cfg.weight_decay,
                grad_clip: cfg.grad_clip,
                t: moment_steps + step + 1,
                ema_decay: cfg.ema_decay.min((1.0 + seen as f64) / (10.0 + seen as f64)),
            },
        )?;
        drop(grads);
        step += 1;
        train_seconds += t0.elapsed().as_secs_f64();
        loss_acc += lv;
        loss_n += 1;
        let mut val = None;
        if step.is_multiple_of(cfg.validate_every) || step == cfg.steps {
            val = Some(validation_loss(&ema_model(&opt, &cfg.model)?, data, cfg, &schedule)?);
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
            save_checkpoint(&files.checkpoint, &vars, &opt, &info(step, train_seconds, (loss_acc, loss_n)))?;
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
