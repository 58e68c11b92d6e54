//! `aerodm train`: train (or resume) the denoiser on a dataset, in resumable chunks.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::dataset::stats::Dataset;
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

pub fn export_model(a: &ExportModelArgs) -> Result<()> {
    use aerodm::diffusion::sampler::{Model, ModelFile};
    let ckpt = RunFiles::new(&a.run).checkpoint;
    let (ema, info) = checkpoint_ema(&ckpt)?;
    let ds: aerodm::dataset::stats::Manifest = aerodm::io::read_json(&a.data.join("manifest.json"))?;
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

#[derive(Args)]
pub struct GrowModelArgs {
    /// Model directory to grow.
    #[arg(long, default_value = "weights")]
    model: PathBuf,
    /// Transformer blocks of the grown model (more than the model's).
    #[arg(long)]
    layers: Option<usize>,
    /// Twice the latent and feed-forward widths (`d_model`, `ff`; the heads kept), before any
    /// new blocks are added.
    #[arg(long)]
    wider: bool,
    /// Seed of the new blocks' inner weights and of the widened twins' noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Model directory to write (for `aerodm train --init DIR` with the grown `model` in its
    /// config).
    #[arg(long)]
    out: PathBuf,
}

/// Writes a larger copy of a model computing the same function: twice as wide
/// ([`aerodm::diffusion::model::widen`]), then deeper, with new blocks that start as identities
/// ([`aerodm::diffusion::model::grow_layers`]).
pub fn grow_model(a: &GrowModelArgs) -> Result<()> {
    use aerodm::diffusion::sampler::{Model, ModelFile};
    if a.layers.is_none() && !a.wider {
        bail!("grow-model: expected --layers N, --wider or both");
    }
    let file = ModelFile::load(&a.model)?;
    let (mut tensors, _) = file.read_weights(&a.model.join("aerodm.safetensors"))?;
    let from = file.model;
    let mut model = from;
    let cannot = || format!("{}: cannot grow the model", a.model.display());
    if a.wider {
        (tensors, model) = aerodm::diffusion::model::widen(&tensors, &model, a.seed).with_context(cannot)?;
    }
    if let Some(layers) = a.layers {
        (tensors, model) =
            aerodm::diffusion::model::grow_layers(&tensors, &model, layers, a.seed).with_context(cannot)?;
    }
    let mut trained = file.trained.clone();
    if let Some(t) = trained.as_object_mut() {
        t.insert("grown".into(), serde_json::json!({ "from": from, "to": model, "seed": a.seed }));
    }
    let out = ModelFile { model, trained, ..file };
    Model::save(&a.out, &out, &tensors)?;
    Model::load(&a.out)?;
    println!(
        "{}: {} blocks of width {} (from {} of width {}); new blocks start as identities, widened units as twins",
        a.out.display(),
        model.layers,
        model.d_model,
        from.layers,
        from.d_model
    );
    Ok(())
}

#[derive(Args)]
pub struct SampleArgs {
    /// Model directory.
    #[arg(long, default_value = "weights")]
    model: PathBuf,
    /// Target `x,y,z` (m, relative to the start).
    #[arg(long)]
    target: Option<String>,
    /// Maneuver name.
    #[arg(long)]
    action: Option<String>,
    /// History: a JSON file of 5 frames `[s, x, y, z, r6…]` (default: hovering at the origin).
    #[arg(long)]
    history: Option<PathBuf>,
    /// Samples.
    #[arg(long, default_value_t = 1)]
    batch: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output JSON: per sample its real frames (truncated by the flag).
    #[arg(short, long)]
    output: PathBuf,
}

pub fn sample(a: &SampleArgs) -> Result<()> {
    use aerodm::diffusion::sampler::{Model, Request, hover_history, truncate};
    let m = Model::load(&a.model)?;
    let target = match &a.target {
        None => None,
        Some(s) => {
            let v: Vec<f32> = s
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|_| anyhow::anyhow!("--target: expected x,y,z in metres, got {s:?}"))?;
            if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
                bail!("--target: expected three finite numbers x,y,z, got {s:?}");
            }
            Some([v[0], v[1], v[2]])
        }
    };
    let action = match &a.action {
        None => None,
        Some(n) => Some(m.action_id(n).ok_or_else(|| {
            anyhow::anyhow!("--action: unknown maneuver {n:?}; expected one of {}", m.file.actions.join(", "))
        })?),
    };
    let history = match &a.history {
        None => hover_history(),
        Some(p) => {
            let v: Vec<[f32; 10]> = aerodm::io::read_json(p)?;
            v.try_into().map_err(|v: Vec<[f32; 10]>| {
                anyhow::anyhow!("{}: expected 5 history frames, found {}", p.display(), v.len())
            })?
        }
    };
    let out = m.sample(&Request { history, target, action, batch: a.batch, seed: a.seed }, |_, _| {
        std::ops::ControlFlow::Continue(())
    })?;
    let frames: Vec<Vec<[f32; 10]>> = out.iter().map(|s| truncate(s).to_vec()).collect();
    aerodm::io::write_json(
        &a.output,
        &serde_json::json!({ "frame": "[s, x, y, z, r6 (first two columns of R_wb)], positions relative to the start, 0.1 s apart", "samples": frames }),
        true,
    )?;
    Ok(())
}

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
    sampler: crate::cli_generate::SamplerFlags,
    /// Also write the JSON report here.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Also write every action-conditioned pair here, one JSON object per line: the history,
    /// the held-out primitive's and the sample's frames and classifier features, lengths,
    /// terminal error and the name the classifier gave the sample.
    #[arg(long)]
    pairs: Option<PathBuf>,
}

pub fn eval_model(a: &EvalModelArgs) -> Result<()> {
    let m = crate::cli_generate::load_sampler(&a.model, &a.sampler)?;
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
    let r = aerodm::diffusion::eval::evaluate(&m, &ds.records, &classifier, a.per, a.seed, a.batch)?;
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
