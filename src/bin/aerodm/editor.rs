//! `aerodm edit` (the default command) and `aerodm render`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Args;

use aerodm::editor::camera::Preset;
use aerodm::editor::{Launch, RenderOptions};

#[derive(Args, Default)]
pub struct EditArgs {
    /// A routine file to open.
    routine: Option<PathBuf>,
    /// The venue of a new routine (a name in `scenes/`, or a scene file).
    #[arg(long, default_value = "factory")]
    scene: String,
    /// The model that proposes the flights (default: the shipped `weights/`; the optimizer lays
    /// them out when no model loads).
    #[arg(long)]
    model: Option<PathBuf>,
}

pub fn edit(a: &EditArgs) -> Result<ExitCode> {
    let scene = if a.scene.is_empty() { "factory".to_string() } else { a.scene.clone() };
    aerodm::editor::run(Launch { routine: a.routine.clone(), scene, model: a.model.clone() })?;
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct RenderArgs {
    /// Routine file.
    routine: PathBuf,
    /// Replace the routine's venue (a name in `scenes/`, or a scene file).
    #[arg(long)]
    scene: Option<String>,
    /// The PNG to write.
    #[arg(short, long)]
    output: PathBuf,
    /// Camera.
    #[arg(long, value_enum, default_value_t = Preset::Perspective)]
    camera: Preset,
    /// Image size, WxH (physical pixels).
    #[arg(long, default_value = "1280x800")]
    size: String,
    /// Playback time (s) at which the drone is shown.
    #[arg(long, default_value_t = 0.0)]
    time: f64,
    /// Select this primitive (1-based) so its properties show.
    #[arg(long)]
    select: Option<usize>,
    /// Propose the flights with the model in this directory (default: the optimizer's layouts).
    #[arg(long)]
    model: Option<PathBuf>,
}

pub fn render(a: &RenderArgs) -> Result<ExitCode> {
    let camera = a.camera;
    let size = a
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.trim().parse::<u32>().ok()?, h.trim().parse::<u32>().ok()?)))
        .ok_or_else(|| anyhow::anyhow!("--size: expected WxH in pixels (e.g. 1280x800), got {:?}", a.size))?;
    if !a.time.is_finite() || a.time < 0.0 {
        bail!("--time: expected a time >= 0 (s), got {}", a.time);
    }
    let select = match a.select {
        Some(0) => bail!("--select: primitives are numbered from 1"),
        s => s.map(|i| i - 1),
    };
    let img = aerodm::editor::render(&RenderOptions {
        routine: a.routine.clone(),
        scene: a.scene.clone(),
        size,
        camera,
        time: a.time,
        select,
        model: a.model.clone(),
    })?;
    img.save(&a.output).map_err(|e| anyhow::anyhow!("{}: {e}", a.output.display()))?;
    eprintln!("wrote {} ({}x{})", a.output.display(), img.width(), img.height());
    Ok(ExitCode::SUCCESS)
}
