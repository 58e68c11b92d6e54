//! `aerodm generate`: a routine's primitives from the model, chained by their histories.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::io::write_json;
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;
use aerodm::plan::generate::{Event, GenerateSettings, generate as generate_routine};
use aerodm::progress::Progress;
use aerodm::routine::Routine;
use aerodm::world::World;

use crate::sampler::{SamplerFlags, guidance_from, load_model, model_dir};

#[derive(Args)]
pub struct GenerateArgs {
    /// The routine (start, targets, maneuvers).
    routine: PathBuf,
    /// Where the frames go (`aerodm.frames`, for `aerodm postprocess`).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    options: GenerateOptions,
    /// Replace an existing output.
    #[arg(long)]
    overwrite: bool,
}

/// How a routine's primitives are generated (shared by `aerodm generate` and the one-step
/// `aerodm export ROUTINE --model`).
#[derive(Args)]
pub struct GenerateOptions {
    /// The venue (a scene name or file); default: the routine's own.
    #[arg(long)]
    pub scene: Option<String>,
    /// Seed (default: the routine's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Model directory (default: the shipped `weights/`).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Samples per primitive.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Guidance settings (JSON, fields of `GuidanceConfig`).
    #[arg(long)]
    pub guidance: Option<PathBuf>,
    /// No cost guidance (the UnGuided ablation).
    #[arg(long)]
    pub no_guidance: bool,
    /// No coarse collision check (the UnCheck ablation): the best-scored sample is kept
    /// whatever it hits.
    #[arg(long)]
    pub no_check: bool,
    /// Use the model trained without history (the transition ablation).
    #[arg(long)]
    pub no_history: bool,
    /// Ignore the routine's maneuvers (target-only conditioning).
    #[arg(long)]
    pub no_action: bool,
    /// Retries (new seed, twice the batch) when no sample is collision-free.
    #[arg(long, default_value_t = 2)]
    pub retries: usize,
    #[command(flatten)]
    pub sampler: SamplerFlags,
}

/// A routine's generated frames (with the seed used) and its venue.
pub struct Generated {
    pub world: World,
    pub frames: aerodm::base::FramesFile,
}

impl GenerateOptions {
    /// The generation settings these options ask for.
    pub fn settings(&self) -> Result<GenerateSettings> {
        Ok(GenerateSettings {
            batch: self.batch,
            guidance: guidance_from(&self.guidance, self.no_guidance)?,
            check: !self.no_check,
            action: !self.no_action,
            retries: self.retries,
        })
    }
}

/// Generates the primitives of the routine in `path` with the model, printing each one's
/// outcome and the progress on stderr.
pub fn generate_frames(path: &Path, a: &GenerateOptions) -> Result<Generated> {
    let lib = Library::builtin()?;
    let mut routine = Routine::load(path, &lib)?;
    if let Some(s) = a.seed {
        routine.seed = s;
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let scene_path = match &a.scene {
        Some(s) => aerodm::routine::resolve_scene(s, Path::new(".")),
        None => routine.scene_path(base),
    };
    let world = crate::load_world(&scene_path)?;
    let settings = a.settings()?;
    let model = load_model(&model_dir(&a.model, a.no_history), a.no_history, &a.sampler)?;
    aerodm::plan::generate::validate(&routine, &world, &model, &settings)
        .with_context(|| format!("{}", path.display()))?;
    let classifier = Classifier::new(&lib);
    let n = routine.primitives.len();
    let mut p = Progress::new("denoising steps", (n * model.network_passes(settings.guidance.as_ref())) as u64, 0);
    let t = std::time::Instant::now();
    let g = generate_routine(&model, &world, &routine, &settings, &lib, &classifier, |e| {
        if let Event::Step { primitive, attempt: 0, .. } = e {
            p.advance(1, &format!("primitive {}/{n}", primitive + 1));
        }
        ControlFlow::Continue(())
    })
    .with_context(|| format!("{}", path.display()))?;
    for (i, o) in g.outcomes.iter().enumerate() {
        eprintln!(
            "primitive {}: {} (classified {}), {} frames, target error {:.2} m, seam {:.3} m, clearance {:.2} m, {}/{} samples coarse-free, {} tr{}",
            i + 1,
            o.requested,
            o.classified,
            o.frames,
            o.target_error,
            o.seam_jump,
            o.min_clearance,
            o.coarse_free,
            o.samples,
            o.tries,
            if o.tries == 1 { "y" } else { "ies" }
        );
    }
    eprintln!(
        "{} frames ({:.1} s of flight) generated in {:.1} s",
        g.frames.positions.len(),
        g.frames.positions.len() as f64 * g.frames.dt,
        t.elapsed().as_secs_f64(),
    );
    Ok(Generated { world, frames: g.frames })
}

pub fn run(a: &GenerateArgs) -> Result<ExitCode> {
    if a.output.exists() && !a.overwrite {
        bail!("{}: exists; pass --overwrite to replace it", a.output.display());
    }
    let g = generate_frames(&a.routine, &a.options)?;
    write_json(&a.output, &g.frames, true)?;
    eprintln!("→ {}", a.output.display());
    Ok(ExitCode::SUCCESS)
}
