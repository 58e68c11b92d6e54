//! `aerodm train`: train (or resume) the denoiser on a dataset, in resumable chunks.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::dataset::stats::Dataset;
use aerodm::diffusion::train::{Normalizer, TrainConfig, TrainData, train};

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
}

pub fn run(a: &TrainArgs) -> Result<()> {
    let cfg: TrainConfig = match &a.config {
        Some(p) => aerodm::io::read_json(p)?,
        None => TrainConfig::default(),
    };
    if let Err(e) = cfg.validate() {
        bail!("{}: {e}", a.config.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "default configuration".into()));
    }
    let ds = Dataset::open(&a.data).with_context(|| format!("{}: cannot open the dataset", a.data.display()))?;
    if ds.manifest.actions.len() != cfg.model.actions {
        bail!("{}: the dataset has {} maneuvers, model.actions is {}", a.data.display(), ds.manifest.actions.len(), cfg.model.actions);
    }
    let data_id = format!("seed {} config {}", ds.manifest.seed, ds.manifest.config_hash);
    let norm = Normalizer::fit(&ds.records);
    let data = TrainData::new(ds.records, norm, cfg.model.actions);
    let (ntrain, nval) = data.sizes();
    eprintln!("{}: {ntrain} training and {nval} validation primitives", a.data.display());
    let s = train(&a.out, &cfg, &data, &data_id, a.chunk, false)?;
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}
