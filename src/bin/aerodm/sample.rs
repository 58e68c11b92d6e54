//! `aerodm sample`: primitives sampled from a trained model.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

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

pub fn run(a: &SampleArgs) -> Result<()> {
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
