//! `aerodm generate` (a routine → chained primitives), `aerodm eval collision` (the paper's
//! Table I) and `aerodm bench generate`.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::diffusion::guidance::GuidanceConfig;
use aerodm::diffusion::sampler::{Model, ModelFile};
use aerodm::eval::collision::{Run, TargetRule, Variant, details, render, run, targets};
use aerodm::io::{read_json, shipped, write_json};
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;
use aerodm::plan::generate::{Event, GenerateSettings, generate as generate_routine};
use aerodm::progress::Progress;
use aerodm::routine::Routine;
use aerodm::world::World;

/// Where the model is: `--model`, else the shipped weights (`weights/`, or `weights/no_history`
/// for the transition ablation).
fn model_dir(model: &Option<PathBuf>, no_history: bool) -> PathBuf {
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
    Model::from_parts(file, &dir.join("aerodm.safetensors"))
        .with_context(|| format!("{}: cannot load the model", dir.display()))
}

/// Loads the model in `dir` ([`load_sampler`]); with `no_history`, checks that it was trained
/// without the history.
fn load_model(dir: &Path, no_history: bool, flags: &SamplerFlags) -> Result<Model> {
    let m = load_sampler(dir, flags)?;
    if no_history && m.file.history {
        bail!(
            "--no-history: the model in {} was trained with history; give the no-history model (weights/no_history) with --model",
            dir.display()
        );
    }
    Ok(m)
}

fn guidance_from(file: &Option<PathBuf>, off: bool) -> Result<Option<GuidanceConfig>> {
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

#[derive(Args)]
pub struct GenerateArgs {
    /// The routine (start, targets, maneuvers).
    routine: PathBuf,
    /// The venue (a scene name or file); default: the routine's own.
    #[arg(long)]
    scene: Option<String>,
    /// Where the frames go (`aerodm.frames`, for `aerodm postprocess`).
    #[arg(short, long)]
    output: PathBuf,
    /// Seed (default: the routine's).
    #[arg(long)]
    seed: Option<u64>,
    /// Model directory (default: the shipped `weights/`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Samples per primitive.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Guidance settings (JSON, fields of `GuidanceConfig`).
    #[arg(long)]
    guidance: Option<PathBuf>,
    /// No cost guidance (the UnGuided ablation).
    #[arg(long)]
    no_guidance: bool,
    /// No coarse collision check (the UnCheck ablation): the best-scored sample is kept
    /// whatever it hits.
    #[arg(long)]
    no_check: bool,
    /// Use the model trained without history (the transition ablation).
    #[arg(long)]
    no_history: bool,
    /// Ignore the routine's maneuvers (target-only conditioning).
    #[arg(long)]
    no_action: bool,
    /// Retries (new seed, twice the batch) when no sample is collision-free.
    #[arg(long, default_value_t = 2)]
    retries: usize,
    #[command(flatten)]
    sampler: SamplerFlags,
    /// Replace an existing output.
    #[arg(long)]
    overwrite: bool,
}

pub fn generate(a: &GenerateArgs) -> Result<ExitCode> {
    if a.output.exists() && !a.overwrite {
        bail!("{}: exists; pass --overwrite to replace it", a.output.display());
    }
    let lib = Library::builtin()?;
    let mut routine = Routine::load(&a.routine, &lib)?;
    if let Some(s) = a.seed {
        routine.seed = s;
    }
    let base = a.routine.parent().unwrap_or(Path::new("."));
    let scene_path = match &a.scene {
        Some(s) => aerodm::routine::resolve_scene(s, Path::new(".")),
        None => routine.scene_path(base),
    };
    let world = World::load(&scene_path)?;
    let settings = GenerateSettings {
        batch: a.batch,
        guidance: guidance_from(&a.guidance, a.no_guidance)?,
        check: !a.no_check,
        action: !a.no_action,
        retries: a.retries,
    };
    let model = load_model(&model_dir(&a.model, a.no_history), a.no_history, &a.sampler)?;
    aerodm::plan::generate::validate(&routine, &world, &model, &settings)
        .with_context(|| format!("{}", a.routine.display()))?;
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
    .with_context(|| format!("{}", a.routine.display()))?;
    write_json(&a.output, &g.frames, true)?;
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
        "{} frames ({:.1} s of flight) in {:.1} s → {}",
        g.frames.positions.len(),
        g.frames.positions.len() as f64 * g.frames.dt,
        t.elapsed().as_secs_f64(),
        a.output.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct EvalCollisionArgs {
    /// Venues (names or scene files).
    #[arg(long, value_delimiter = ',', default_value = "forest,factory,workshop")]
    scene: Vec<String>,
    /// Seeds 0..N.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Columns: success after this many primitives.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,5,10")]
    n_aero: Vec<usize>,
    /// Tracks grown side by side (B).
    #[arg(long, default_value_t = 500)]
    batch: usize,
    /// Variants (ours, unguided, uncheck).
    #[arg(long, value_delimiter = ',', default_value = "ours,unguided,uncheck")]
    variants: Vec<String>,
    /// Model directory (default: the shipped `weights/`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Guidance settings (JSON, fields of `GuidanceConfig`).
    #[arg(long)]
    guidance: Option<PathBuf>,
    /// Points between consecutive frames the coarse check looks at besides the frames (0: the
    /// frames alone).
    #[arg(long, default_value_t = aerodm::plan::generate::COARSE_INTERPOLATE)]
    coarse_interpolate: usize,
    /// The coarse check's threshold on the field (m): 0 is the paper's `sdf < 0` (the centre
    /// inside an obstacle); the drone radius makes it a check of the drone's body.
    #[arg(long, default_value_t = 0.0)]
    coarse_threshold: f64,
    /// The report (Markdown); the runs are kept beside it as `.runs.json` and a rerun
    /// continues from them.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn eval_collision(a: &EvalCollisionArgs) -> Result<ExitCode> {
    let variants: Vec<Variant> = a
        .variants
        .iter()
        .map(|v| {
            Variant::parse(v)
                .ok_or_else(|| anyhow::anyhow!("--variants: unknown {v:?}; expected ours, unguided, uncheck"))
        })
        .collect::<Result<_>>()?;
    if a.n_aero.is_empty() || a.n_aero.contains(&0) {
        bail!("--n-aero: expected primitive counts >= 1, got {:?}", a.n_aero);
    }
    if a.batch == 0 {
        bail!("--batch: expected at least 1");
    }
    if !(a.coarse_threshold.is_finite() && a.coarse_threshold >= 0.0) {
        bail!("--coarse-threshold: expected a distance >= 0 m, got {}", a.coarse_threshold);
    }
    let n_max = *a.n_aero.iter().max().expect("checked non-empty");
    let guidance = guidance_from(&a.guidance, false)?.expect("guidance is on");
    let dir = model_dir(&a.model, false);
    let model = load_model(&dir, false, &SamplerFlags::default())?;
    let runs_path = a.output.with_extension("runs.json");
    let mut runs: Vec<Run> = if runs_path.exists() { read_json(&runs_path)? } else { Vec::new() };
    let worlds: Vec<World> = a
        .scene
        .iter()
        .map(|s| World::load(&aerodm::routine::resolve_scene(s, Path::new("."))))
        .collect::<Result<_, _>>()?;
    let total = worlds.len() as u64 * variants.len() as u64 * a.seeds * n_max as u64;
    let venues: Vec<aerodm::plan::generate::Venue<'_>> = worlds
        .iter()
        .map(|w| {
            aerodm::plan::generate::Venue::new(w).map(|v| aerodm::plan::generate::Venue {
                coarse_interpolate: a.coarse_interpolate,
                coarse_threshold: a.coarse_threshold,
                ..v
            })
        })
        .collect::<Result<_, _>>()?;
    let protocols: Vec<[String; 2]> = venues
        .iter()
        .map(|v| [aerodm::eval::collision::protocol(None, v), aerodm::eval::collision::protocol(Some(&guidance), v)])
        .collect();
    // A kept run counts only if it was made the same way (venue, batch, guidance, check) with
    // the same weights.
    let current = |r: &Run| {
        worlds.iter().position(|w| w.scene.name == r.venue).is_some_and(|i| {
            r.batch == a.batch
                && r.weights == model.fingerprint
                && r.protocol == protocols[i][usize::from(r.variant != Variant::UnGuided)]
        })
    };
    let done = |runs: &[Run], w: &World, v: Variant, s: u64| {
        runs.iter().any(|r| {
            r.venue == w.scene.name
                && r.variant == v
                && r.seed == s
                && r.success.len() >= n_max
                && r.success_centre.len() >= n_max
                && current(r)
        })
    };
    let resumed: u64 = worlds
        .iter()
        .flat_map(|w| variants.iter().flat_map(move |&v| (0..a.seeds).map(move |s| (w, v, s))))
        .filter(|&(w, v, s)| done(&runs, w, v, s))
        .count() as u64
        * n_max as u64;
    let mut p = Progress::new("primitives", total, resumed);
    let t = std::time::Instant::now();
    for (w, venue) in worlds.iter().zip(&venues) {
        for seed in 0..a.seeds {
            let start = &w.scene.start;
            let tg = targets(w, start.pos.into(), start.yaw, n_max, &TargetRule::default(), seed);
            if tg.len() < n_max {
                bail!("{}: found only {} collision-free targets of {n_max} (seed {seed})", w.scene.name, tg.len());
            }
            for &v in &variants {
                if done(&runs, w, v, seed) {
                    continue;
                }
                let note = format!("{} {} seed {seed}", w.scene.name, v.label());
                let r = run(&model, venue, &tg, v, &guidance, a.batch, seed, |_, _| ControlFlow::Continue(()))?;
                p.advance(
                    n_max as u64,
                    &format!("{note}: {:.1} % after {n_max}", 100.0 * r.success.last().copied().unwrap_or(0.0)),
                );
                runs.retain(|x| !(x.venue == r.venue && x.variant == r.variant && x.seed == r.seed));
                runs.push(r);
                write_json(&runs_path, &runs, true)?;
            }
        }
    }
    let names: Vec<String> = worlds.iter().map(|w| w.scene.name.clone()).collect();
    let mine: Vec<Run> = runs.iter().filter(|r| current(r)).cloned().collect();
    std::fs::write(
        &a.output,
        report(
            &mine,
            &a.n_aero,
            &names,
            &model,
            &dir,
            a.batch,
            &guidance,
            venues.first().context("--scene: expected at least one venue")?,
        ),
    )
    .with_context(|| format!("{}: cannot write", a.output.display()))?;
    eprintln!("{} runs in {:.0} s → {}", mine.len(), t.elapsed().as_secs_f64(), a.output.display());
    Ok(ExitCode::SUCCESS)
}

#[allow(clippy::too_many_arguments)]
fn report(
    runs: &[Run],
    n_aero: &[usize],
    venues: &[String],
    model: &Model,
    dir: &Path,
    batch: usize,
    g: &GuidanceConfig,
    coarse: &aerodm::plan::generate::Venue<'_>,
) -> String {
    let mut s = String::from("# Table I: success rate of long-horizon generation in cluttered venues\n\n");
    s.push_str(&format!(
        "`aerodm eval collision --batch {batch}` with the model in `{}` (weights {}; d {}, {} layers, {} heads; {} denoising steps), guidance {}.\n\n",
        dir.display(),
        model.fingerprint,
        model.file.model.d_model,
        model.file.model.layers,
        model.file.model.heads,
        model.file.diffusion_steps,
        serde_json::to_string(g).unwrap_or_default()
    ));
    s.push_str(&format!("Protocol (`src/eval/collision.rs`): per venue and seed, collision-free targets covering the venue (each leg from the previous target clear by 0.6 m); B tracks grow side by side from the venue's start, each sample from its own history (target only); the coarse check (`sdf < {} m` on the field at the frames and {} points between each two) replaces colliding tracks with copies of random free ones; success = share of tracks passing the precise check (exact geometry at every frame and the swept drone sphere between frames) after N_aero primitives. Cells: median over seeds ± the largest deviation of a seed from it.\n\n", coarse.coarse_threshold, coarse.coarse_interpolate));
    s.push_str(&render(runs, n_aero, venues));
    s.push_str("\n**The paper's order** (medians):\n\n");
    s.push_str(&aerodm::eval::collision::ordering(runs, n_aero, venues));
    s.push_str("\n**The same runs with the drone as a point** (the centre's interpolated path against the exact geometry, no radius): what is left when near-misses within the drone radius are not counted — the reading of the paper's precise check in which only the path itself must stay out of the obstacles.\n\n");
    s.push_str(&aerodm::eval::collision::render_series(runs, n_aero, venues, |r| &r.success_centre));
    s.push_str("\n| venue | variant | seconds per run | tracks replaced per primitive | primitives with no free sample |\n| --- | --- | ---: | ---: | ---: |\n");
    for ((v, var), (secs, repl, none)) in details(runs) {
        s.push_str(&format!("| {v} | {} | {secs:.0} | {repl:.1} | {none} |\n", var.label()));
    }
    let ours: Vec<&Run> = runs.iter().filter(|r| r.variant == Variant::Ours).collect();
    if !ours.is_empty() {
        let j: usize = ours.iter().map(|r| r.seams.junctions).sum();
        let pw: usize = ours.iter().map(|r| r.seams.position_within).sum();
        let aw: usize = ours.iter().map(|r| r.seams.attitude_within).sum();
        let pr = ours.iter().map(|r| r.seams.max_position_ratio).fold(0.0, f64::max);
        let ar = ours.iter().map(|r| r.seams.max_attitude_ratio).fold(0.0, f64::max);
        s.push_str(&format!(
            "\n**Seams** (Ours, up to 100 distinct tracks per run, {j} junctions): position jump no larger than the track's largest step inside a primitive at {:.1} % of junctions (worst ratio {pr:.2}), attitude at {:.1} % (worst ratio {ar:.2}).\n",
            100.0 * pw as f64 / j.max(1) as f64,
            100.0 * aw as f64 / j.max(1) as f64
        ));
    }
    s
}

/// `aerodm bench generate`: one guided primitive at several batch sizes (and per denoising
/// step, guided and not), and a 10-primitive routine at the default batch.
pub fn bench(model: &Option<PathBuf>, scene: &str, batches: &[usize]) -> Result<serde_json::Value> {
    use aerodm::plan::generate::{Ask, Track, Venue, step};
    let dir = model_dir(model, false);
    let m = load_model(&dir, false, &SamplerFlags::default())?;
    let world = World::load(&aerodm::routine::resolve_scene(scene, Path::new(".")))?;
    let venue = Venue::new(&world)?;
    let start = &world.scene.start;
    let tg = targets(&world, start.pos.into(), start.yaw, 10, &TargetRule::default(), 0);
    let track = Track::hover(start.pos.into(), start.yaw);
    let g = GuidanceConfig::default();
    let steps = m.schedule.steps();
    let mut rows = Vec::new();
    for &b in batches {
        let copies = vec![&track; b];
        let ask = Ask { target: tg[0], action: None };
        let time = |guided: bool| -> Result<f64> {
            let t = std::time::Instant::now();
            step(&m, &venue, &copies, ask, guided.then_some(&g), 1, |_| ControlFlow::Continue(()))?;
            Ok(t.elapsed().as_secs_f64())
        };
        let guided = time(true)?;
        let plain = time(false)?;
        let n_guided = m.network_passes(Some(&g));
        eprintln!(
            "B = {b}: guided primitive {guided:.3} s ({:.1} ms per network pass), unguided {plain:.3} s ({:.1} ms per step)",
            1e3 * guided / n_guided as f64,
            1e3 * plain / steps as f64
        );
        rows.push(serde_json::json!({ "batch": b, "guided_s": guided, "guided_ms_per_pass": 1e3 * guided / n_guided as f64, "network_passes": n_guided, "unguided_s": plain, "unguided_ms_per_step": 1e3 * plain / steps as f64 }));
    }
    let lib = Library::builtin()?;
    let classifier = Classifier::new(&lib);
    let mut routine = Routine::new(scene, &world);
    routine.primitives = tg
        .iter()
        .map(|p| aerodm::routine::Primitive {
            target: [p.x, p.y, p.z],
            maneuver: aerodm::routine::ANY.into(),
            mirrored: None,
        })
        .collect();
    let settings = GenerateSettings::default();
    let t = std::time::Instant::now();
    let r = generate_routine(&m, &world, &routine, &settings, &lib, &classifier, |_| ControlFlow::Continue(()));
    let secs = t.elapsed().as_secs_f64();
    let outcome = match &r {
        Ok(g) => format!("{} frames", g.frames.positions.len()),
        Err(e) => format!("failed: {e}"),
    };
    eprintln!("10-primitive routine in {scene} at B = {}: {secs:.1} s ({outcome})", settings.batch);
    Ok(serde_json::json!({
        "model": { "dir": dir, "d_model": m.file.model.d_model, "layers": m.file.model.layers, "heads": m.file.model.heads, "ff": m.file.model.ff, "diffusion_steps": steps },
        "scene": world.scene.name,
        "guidance": g,
        "primitive": rows,
        "routine_10": { "batch": settings.batch, "seconds": secs, "outcome": outcome },
        "threads": rayon::current_num_threads(),
    }))
}

#[derive(Args)]
pub struct EvalGuidanceArgs {
    /// Venues.
    #[arg(long, value_delimiter = ',', default_value = "forest,factory,workshop")]
    scene: Vec<String>,
    /// Seeds 0..N.
    #[arg(long, default_value_t = 2)]
    seeds: u64,
    /// Primitives per run.
    #[arg(long, default_value_t = 3)]
    n_aero: usize,
    /// Tracks per run.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Model directory (default: the shipped `weights/`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The report (Markdown).
    #[arg(short, long)]
    output: PathBuf,
}

/// The sweep behind [`GuidanceConfig`]'s defaults: each knob varied alone around the
/// defaults, measured without the coarse check (so the success is guidance's own).
pub fn eval_guidance(a: &EvalGuidanceArgs) -> Result<ExitCode> {
    let dir = model_dir(&a.model, false);
    let model = load_model(&dir, false, &SamplerFlags::default())?;
    let worlds: Vec<World> = a
        .scene
        .iter()
        .map(|s| World::load(&aerodm::routine::resolve_scene(s, Path::new("."))))
        .collect::<Result<_, _>>()?;
    let venues: Vec<aerodm::plan::generate::Venue<'_>> =
        worlds.iter().map(aerodm::plan::generate::Venue::new).collect::<Result<_, _>>()?;
    let d = GuidanceConfig::default();
    let mut configs: Vec<(String, Option<GuidanceConfig>)> =
        vec![("no guidance".into(), None), ("defaults".into(), Some(d))];
    let vary: Vec<(String, GuidanceConfig)> = vec![
        ("start_fraction 0.25".into(), GuidanceConfig { start_fraction: 0.25, ..d }),
        ("start_fraction 1.0".into(), GuidanceConfig { start_fraction: 1.0, ..d }),
        ("steps 5".into(), GuidanceConfig { steps: 5, ..d }),
        ("steps 20".into(), GuidanceConfig { steps: 20, ..d }),
        ("extra_steps 2".into(), GuidanceConfig { extra_steps: 2, ..d }),
        ("extra_steps 10".into(), GuidanceConfig { extra_steps: 10, ..d }),
        ("final_steps 0".into(), GuidanceConfig { final_steps: 0, ..d }),
        ("final_steps 200".into(), GuidanceConfig { final_steps: 200, ..d }),
        ("final_margin 0.02".into(), GuidanceConfig { final_margin: 0.02, ..d }),
        ("final_margin 0.5".into(), GuidanceConfig { final_margin: 0.5, ..d }),
        ("step_size 0.05".into(), GuidanceConfig { step_size: 0.05, ..d }),
        ("step_size 0.2".into(), GuidanceConfig { step_size: 0.2, ..d }),
        ("margin 0.3".into(), GuidanceConfig { margin: 0.3, ..d }),
        ("margin 0.8".into(), GuidanceConfig { margin: 0.8, ..d }),
        ("smooth_weight 0".into(), GuidanceConfig { smooth_weight: 0.0, ..d }),
        ("smooth_weight 2".into(), GuidanceConfig { smooth_weight: 2.0, ..d }),
        ("interpolate 0".into(), GuidanceConfig { interpolate: 0, ..d }),
        ("interpolate 5".into(), GuidanceConfig { interpolate: 5, ..d }),
        ("target_weight 0".into(), GuidanceConfig { target_weight: 0.0, ..d }),
        ("target_weight 2".into(), GuidanceConfig { target_weight: 2.0, ..d }),
        ("continuity_weight 0".into(), GuidanceConfig { continuity_weight: 0.0, ..d }),
        ("continuity_weight 2".into(), GuidanceConfig { continuity_weight: 2.0, ..d }),
        ("continuity_frames 5".into(), GuidanceConfig { continuity_frames: 5, ..d }),
        ("continuity_frames 20".into(), GuidanceConfig { continuity_frames: 20, ..d }),
    ];
    configs.extend(vary.into_iter().map(|(n, c)| (n, Some(c))));
    let mut p = Progress::new("runs", (configs.len() * worlds.len()) as u64 * a.seeds, 0);
    let mut s = format!(
        "# Guidance sweep\n\n`aerodm eval guidance --batch {} --n-aero {} --seeds {}` with `{}` (d {}): each knob of `GuidanceConfig` varied alone around the defaults ({}). Runs as Table I's protocol with the coarse check off (UnCheck), so the success rate is guidance's own: share of tracks passing the precise check after {} primitives, median over seeds; target error = median distance of the last frame from the target; seams = share of junctions no larger than the largest step inside.\n\n| config | {} | target error (m) | seams within (%) | s per run |\n| --- | {} ---: | ---: | ---: |\n",
        a.batch,
        a.n_aero,
        a.seeds,
        dir.display(),
        model.file.model.d_model,
        serde_json::to_string(&d)?,
        a.n_aero,
        worlds.iter().map(|w| format!("success {} (%)", w.scene.name)).collect::<Vec<_>>().join(" | "),
        worlds.iter().map(|_| "---: |").collect::<String>()
    );
    for (name, c) in &configs {
        let mut cells = Vec::new();
        let (mut errs, mut within, mut junctions, mut secs, mut n) = (Vec::new(), 0, 0, 0.0, 0);
        for (w, venue) in worlds.iter().zip(&venues) {
            let mut succ = Vec::new();
            for seed in 0..a.seeds {
                let start = &w.scene.start;
                let tg = targets(w, start.pos.into(), start.yaw, a.n_aero, &TargetRule::default(), seed);
                let r =
                    aerodm::eval::collision::run_with(&model, venue, &tg, c.as_ref(), false, a.batch, seed, |_, _| {
                        ControlFlow::Continue(())
                    })?;
                succ.push(100.0 * r.success.last().copied().unwrap_or(0.0));
                errs.extend(r.target_error.iter().copied());
                within += r.seams.position_within.min(r.seams.attitude_within);
                junctions += r.seams.junctions;
                secs += r.seconds;
                n += 1;
                p.advance(1, &format!("{name} in {}", w.scene.name));
            }
            cells.push(format!("{:.1}", aerodm::eval::collision::median_spread(&succ).0));
        }
        s.push_str(&format!(
            "| {name} | {} | {:.2} | {:.1} | {:.0} |\n",
            cells.join(" | "),
            aerodm::eval::stats(errs).median,
            100.0 * within as f64 / junctions.max(1) as f64,
            secs / n.max(1) as f64
        ));
        std::fs::write(&a.output, &s).with_context(|| format!("{}: cannot write", a.output.display()))?;
    }
    eprintln!("→ {}", a.output.display());
    Ok(ExitCode::SUCCESS)
}
