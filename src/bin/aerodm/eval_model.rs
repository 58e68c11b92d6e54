//! `aerodm eval-model`: a trained model's quality bars on the held-out data.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::dataset::manifest::Dataset;

#[derive(Args)]
pub struct EvalModelArgs {
    /// Model directory.
    #[arg(long, default_value = "weights")]
    model: PathBuf,
    /// Dataset whose validation split is held out.
    #[arg(long)]
    data: PathBuf,
    /// Held-out primitives per maneuver.
    #[arg(long, default_value_t = 100)]
    per: usize,
    /// Seed of the samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Samples per batch.
    #[arg(long, default_value_t = 250)]
    batch: usize,
    #[command(flatten)]
    sampler: crate::sampler::SamplerFlags,
    /// Also write the JSON report here.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Also write every action-conditioned pair here, one JSON object per line: the history,
    /// the held-out primitive's and the sample's frames and classifier features, lengths,
    /// terminal error and the name the classifier gave the sample.
    #[arg(long)]
    pairs: Option<PathBuf>,
}

pub fn run(a: &EvalModelArgs) -> Result<()> {
    aerodm::io::distinct_outputs(&[("--output", a.output.as_deref()), ("--pairs", a.pairs.as_deref())])
        .map_err(anyhow::Error::msg)?;
    let m = crate::sampler::load_sampler(&a.model, &a.sampler)?;
    let ds = Dataset::open(&a.data).with_context(|| format!("{}: cannot open the dataset", a.data.display()))?;
    if ds.manifest.actions != m.file.actions {
        bail!(
            "{}: the dataset's maneuvers {:?} differ from the model's {:?}",
            a.data.display(),
            ds.manifest.actions,
            m.file.actions
        );
    }
    let lib = aerodm::maneuver::Library::builtin()?;
    let classifier = aerodm::maneuver::classify::Classifier::new(&lib);
    let t = std::time::Instant::now();
    let r = aerodm::diffusion::quality::evaluate(&m, &ds.records, &classifier, a.per, a.seed, a.batch)?;
    let json = serde_json::to_value(&r)?;
    if let Some(o) = &a.output {
        aerodm::io::write_json(o, &json, true)?;
    }
    if let Some(p) = &a.pairs {
        let mut lines = String::new();
        for pair in &r.pairs {
            lines += &serde_json::to_string(pair)?;
            lines.push('\n');
        }
        aerodm::io::write_atomic(p, lines.as_bytes(), true)?;
    }
    println!("{}", serde_json::to_string_pretty(&json)?);
    eprintln!("evaluated in {:.0} s", t.elapsed().as_secs_f64());
    Ok(())
}
