//! `aerodm train`: train (or resume) the denoiser on a dataset, in resumable chunks.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::dataset::manifest::Dataset;
use aerodm::diffusion::train::{Normalizer, RunFiles, TrainConfig, TrainData, checkpoint_ema, train};

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset directory (`aerodm dataset generate --out DIR`).
    #[arg(long)]
    data: PathBuf,
    /// Training configuration (JSON, fields of `TrainConfig`; missing ones take the defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory: checkpoint, CSV log, loss curve (an existing run there is resumed).
    #[arg(long)]
    out: PathBuf,
    /// Stop after this many more steps (a resumable chunk); default: to the end.
    #[arg(long)]
    chunk: Option<usize>,
    /// Start from this checkpoint (a warm restart: its weights, moments and EMA, this run's
    /// schedule; `init` of `TrainConfig`), or from a model directory such as `weights` (its
    /// weights as weights and EMA, fresh moments). Resume such a run with the same command.
    #[arg(long)]
    init: Option<PathBuf>,
}

pub fn run(a: &TrainArgs) -> Result<()> {
    let mut cfg: TrainConfig = match &a.config {
        Some(p) => aerodm::io::read_json(p)?,
        None => TrainConfig::default(),
    };
    if let Some(init) = &a.init {
        if cfg.init.as_ref().is_some_and(|c| c != init) {
            bail!(
                "--init {}: the configuration names another init, {}",
                init.display(),
                cfg.init.as_ref().map(|c| c.display().to_string()).unwrap_or_default()
            );
        }
        cfg.init = Some(init.clone());
    }
    if let Err(e) = cfg.validate() {
        bail!(
            "{}: {e}",
            a.config.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "default configuration".into())
        );
    }
    let ds = Dataset::open(&a.data).with_context(|| format!("{}: cannot open the dataset", a.data.display()))?;
    if ds.manifest.actions.len() != cfg.model.actions {
        bail!(
            "{}: the dataset has {} maneuvers, model.actions is {}",
            a.data.display(),
            ds.manifest.actions.len(),
            cfg.model.actions
        );
    }
    let data_id = format!("seed {} config {}", ds.manifest.seed, ds.manifest.config_hash);
    // A fine-tuning run keeps its model's normalization (`TrainConfig::fine_tune`): the one
    // its checkpoint was trained with when it resumes (the model directory may be gone by
    // then), else the init model's; `train` names what is wrong with a bad init.
    let checkpoint = RunFiles::new(&a.out).checkpoint;
    let norm = match cfg.init.as_ref().filter(|_| cfg.fine_tune) {
        Some(_) if checkpoint.exists() => checkpoint_ema(&checkpoint)?.1.normalizer,
        Some(init) if init.is_dir() => aerodm::diffusion::sampler::ModelFile::load(init)?.normalizer,
        _ => Normalizer::fit(&ds.records),
    };
    let data = TrainData::new(ds.records, norm, cfg.model.actions);
    let (ntrain, nval) = data.sizes();
    eprintln!("{}: {ntrain} training and {nval} validation primitives", a.data.display());
    let s = train(&a.out, &cfg, &data, &data_id, a.chunk, false)?;
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}
