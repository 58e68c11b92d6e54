//! Loading the model and its sampler and guidance settings, as the generating commands share it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::diffusion::guidance::GuidanceConfig;
use aerodm::diffusion::sampler::{Model, ModelFile};
use aerodm::io::{read_json, shipped};

/// Where the model is: `--model`, else the shipped weights (`weights/`, or `weights/no_history`
/// for the transition ablation).
pub fn model_dir(model: &Option<PathBuf>, no_history: bool) -> PathBuf {
    model.clone().unwrap_or_else(|| shipped(if no_history { "weights/no_history" } else { "weights" }))
}

/// The sampler's settings a command line may put in place of a model's `config.json`.
#[derive(Args, Debug, Clone, Default)]
pub struct SamplerFlags {
    /// Classifier-free guidance scale (default: the model's `cfg_scale`, 2.5 for the shipped
    /// weights): 1 samples plainly, one network pass per step (the guided steps take two),
    /// above 1 sharpens the maneuvers.
    #[arg(long)]
    pub cfg_scale: Option<f32>,
    /// Classifier-free guidance on the action alone: the "none" half keeps the target
    /// (default: the model's `cfg_keeps_target`).
    #[arg(long)]
    pub cfg_keeps_target: bool,
    /// The guidance interval `LO,HI`: the denoising steps (29, pure noise, down to 0) at which
    /// the guidance acts (default: the model's `cfg_steps`, else every step).
    #[arg(long, value_name = "LO,HI", value_parser = parse_steps)]
    pub cfg_steps: Option<[usize; 2]>,
}

fn parse_steps(s: &str) -> Result<[usize; 2], String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    match v.as_slice() {
        [lo, hi] if let (Ok(lo), Ok(hi)) = (lo.parse(), hi.parse()) => Ok([lo, hi]),
        _ => Err(format!("expected two step numbers LO,HI, got {s:?}")),
    }
}

/// Loads the model in `dir` with its sampler settings overridden from the command line
/// ([`SamplerFlags`]). The model is built from the changed description, so its fingerprint
/// names the sampler used.
pub fn load_sampler(dir: &Path, flags: &SamplerFlags) -> Result<Model> {
    let f = ModelFile::load(dir).with_context(|| format!("{}: cannot load the model", dir.display()))?;
    let file = ModelFile {
        cfg_scale: flags.cfg_scale.unwrap_or(f.cfg_scale),
        cfg_keeps_target: f.cfg_keeps_target || flags.cfg_keeps_target,
        cfg_steps: flags.cfg_steps.or(f.cfg_steps),
        ..f
    };
    // The file's own values passed `load`: a problem now is a flag's.
    if let Some((field, msg)) = file.sampler_problem() {
        bail!("--{}: {msg}", field.replace('_', "-"));
    }
    Model::from_parts(file, &dir.join(aerodm::diffusion::sampler::WEIGHTS_FILE))
        .with_context(|| format!("{}: cannot load the model", dir.display()))
}

/// Loads the model in `dir` ([`load_sampler`]); with `no_history`, checks that it was trained
/// without the history.
pub fn load_model(dir: &Path, no_history: bool, flags: &SamplerFlags) -> Result<Model> {
    let m = load_sampler(dir, flags)?;
    if no_history && m.file.history {
        bail!(
            "--no-history: the model in {} was trained with history; give the no-history model (weights/no_history) with --model",
            dir.display()
        );
    }
    Ok(m)
}

pub fn guidance_from(file: &Option<PathBuf>, off: bool) -> Result<Option<GuidanceConfig>> {
    if off {
        return Ok(None);
    }
    let g: GuidanceConfig = match file {
        Some(p) => read_json(p)?,
        None => GuidanceConfig::default(),
    };
    if let Err(e) = g.validate() {
        bail!("{}: {e}", file.as_ref().map_or("--guidance".into(), |p| p.display().to_string()));
    }
    Ok(Some(g))
}
