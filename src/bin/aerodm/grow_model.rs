//! `aerodm grow-model`: a deeper or wider copy of a model computing the same function.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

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
pub fn run(a: &GrowModelArgs) -> Result<()> {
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
