//! `aerodm export-model`: a model directory (EMA weights + config.json) from a training run.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use aerodm::diffusion::train::{RunFiles, checkpoint_ema};

#[derive(Args)]
pub struct ExportModelArgs {
    /// Run directory of `aerodm train`.
    #[arg(long)]
    run: PathBuf,
    /// The dataset it was trained on (for the maneuver names).
    #[arg(long)]
    data: PathBuf,
    /// Model directory to write (`aerodm.safetensors` with the EMA weights, `config.json`).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: &ExportModelArgs) -> Result<()> {
    use aerodm::diffusion::sampler::{Model, ModelFile};
    let ckpt = RunFiles::new(&a.run).checkpoint;
    let (ema, info) = checkpoint_ema(&ckpt)?;
    let ds: aerodm::dataset::manifest::Manifest = aerodm::io::read_json(&a.data.join("manifest.json"))?;
    let file = ModelFile::from_checkpoint(&info, ds.actions.clone());
    Model::save(&a.out, &file, &ema)?;
    // Load it back: the check every user of the directory will run.
    Model::load(&a.out)?;
    let log = RunFiles::new(&a.run).log;
    if log.exists() {
        std::fs::copy(&log, a.out.join("training_log.csv"))
            .with_context(|| format!("{}: cannot copy the log", log.display()))?;
    }
    println!("{}: step {}, {:.0} s of training", a.out.display(), info.step, info.train_seconds);
    Ok(())
}
