//! `aerodm eval …`: the experiments, each into a Markdown report — post-processing of noisy
//! expert primitives, the paper's Table I, the guidance sweep.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use aerodm::corridor::CorridorBuilder;
use aerodm::eval::collision::{Run, TargetRule, Variant, run as run_table, targets};
use aerodm::flight::Quadrotor;
use aerodm::io::{read_json, write_json};
use aerodm::progress::Progress;
use aerodm::sim::SimSettings;
use aerodm::world::World;

use crate::postprocess::settings_from;
use crate::sampler::{SamplerFlags, guidance_from, load_model, model_dir};
use crate::vehicle::VehicleArgs;

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Noisy expert primitives through post-processing and simulated flight, in venues.
    Postprocess(EvalPostArgs),
    /// The paper's Table I: success rate of guided, checked generation and its ablations in
    /// cluttered venues as the number of primitives grows.
    Collision(EvalCollisionArgs),
    /// The sweep behind the guidance defaults (each knob alone, no coarse check).
    Guidance(EvalGuidanceArgs),
    /// The paper's experiments (Sec. V) in one report with figures: target and action
    /// conditioning, maneuver fidelity in routines, transitions, Table I, the room flight, cost.
    Paper(crate::eval_paper::EvalPaperArgs),
}

#[derive(Args)]
pub struct EvalPostArgs {
    /// Dataset whose validation primitives are the sources.
    #[arg(long)]
    data: PathBuf,
    /// Primitives per maneuver and venue.
    #[arg(long, default_value_t = 14)]
    per: usize,
    /// Venues.
    #[arg(long, value_delimiter = ',', default_value = "scenes/forest.json,scenes/factory.json,scenes/workshop.json")]
    scenes: Vec<PathBuf>,
    /// Seed of the placement and the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Key-frame threshold α (deg).
    #[arg(long)]
    alpha: Option<f64>,
    /// Skip the single-stage and raw-frames comparisons.
    #[arg(long)]
    no_compare: bool,
    /// Simulation settings for the tracking checks (JSON, fields of `SimSettings`).
    #[arg(long)]
    sim_settings: Option<PathBuf>,
    /// Post-processing settings (JSON, fields of `PostSettings`); `--alpha` wins.
    #[arg(long)]
    settings: Option<PathBuf>,
    #[command(flatten)]
    vehicle: VehicleArgs,
    /// Markdown report.
    #[arg(short, long)]
    output: PathBuf,
    /// Also every case as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(c: &EvalCommand) -> Result<ExitCode> {
    match c {
        EvalCommand::Postprocess(a) => eval_post(a),
        EvalCommand::Collision(a) => eval_collision(a),
        EvalCommand::Guidance(a) => eval_guidance(a),
        EvalCommand::Paper(a) => crate::eval_paper::run(a),
    }
}

fn sources(dir: &Path, pool: usize) -> Result<Vec<aerodm::eval::postprocess::Source>> {
    use aerodm::base::{frame_pos, frame_rot};
    use aerodm::eval::postprocess::Source;
    let ds = aerodm::dataset::manifest::Dataset::open(dir)
        .with_context(|| format!("{}: cannot open the dataset", dir.display()))?;
    let names = ds.manifest.actions.clone();
    let prims = aerodm::diffusion::quality::held_out(&ds.records, names.len(), pool);
    Ok(prims
        .iter()
        .map(|p| {
            let f = p.real_frames();
            Source {
                maneuver: names[p.action as usize].clone(),
                pos: f.iter().map(frame_pos).collect(),
                rot: f.iter().map(frame_rot).collect(),
            }
        })
        .collect())
}

fn eval_post(a: &EvalPostArgs) -> Result<ExitCode> {
    use aerodm::eval::postprocess::{ExperimentSettings, place_all, render, run};
    aerodm::io::distinct_outputs(&[("--output", Some(&a.output)), ("--json", a.json.as_deref())])
        .map_err(anyhow::Error::msg)?;
    let t = std::time::Instant::now();
    // A pool of 20 per case wanted: long maneuvers often fit nowhere in a cluttered venue.
    let src = sources(&a.data, 20 * a.per)?;
    if src.is_empty() {
        anyhow::bail!(
            "{}: no held-out (validation) primitives: the experiment's sources are the dataset's validation split (a `--limit` sample may have none; the README's `dataset generate` makes the full one)",
            a.data.display()
        );
    }
    let settings = settings_from(&a.settings, a.alpha, false)?;
    let worlds: Vec<(String, World)> =
        a.scenes.iter().map(|p| crate::load_world(p).map(|w| (w.scene.name.clone(), w))).collect::<Result<_, _>>()?;
    let venues: Vec<(String, CorridorBuilder)> =
        worlds.iter().map(|(n, w)| (n.clone(), CorridorBuilder::new(w, settings.corridor))).collect();
    let sim: SimSettings = match &a.sim_settings {
        Some(p) => {
            let s: SimSettings = read_json(p)?;
            s.validate().map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            s
        }
        None => SimSettings::default(),
    };
    let ex = ExperimentSettings { seed: a.seed, compare: !a.no_compare, sim, ..ExperimentSettings::default() };
    let quad = a.vehicle.apply(Quadrotor::default())?;
    let (placed, skipped) = place_all(&worlds.iter().map(|(_, w)| w).collect::<Vec<_>>(), &src, a.per, a.seed);
    if placed.is_empty() {
        anyhow::bail!("`--scenes`: none of the {} sources fits anywhere free in these venues", src.len());
    }
    let bar = std::sync::Mutex::new(aerodm::progress::Progress::new("post-processing cases", placed.len() as u64, 0));
    let cases = run(&venues, &quad, &src, &placed, &settings, &ex, &|_, _| {
        if let Ok(mut b) = bar.lock() {
            b.advance(1, "");
        }
    });
    let skipped: Vec<(String, String, usize)> =
        skipped.into_iter().map(|(v, m, k)| (worlds[v].0.clone(), m, k)).collect();
    let md = render(&cases, &skipped, &settings, &ex, &quad, t.elapsed().as_secs_f64());
    aerodm::io::write_atomic(&a.output, md.as_bytes(), true)?;
    if let Some(j) = &a.json {
        write_json(j, &cases, true)?;
    }
    println!("{md}");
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

/// What a Table I run of `a` is made with, and the runs already kept beside its report.
struct CollisionSetup {
    variants: Vec<Variant>,
    n_max: usize,
    guidance: aerodm::diffusion::guidance::GuidanceConfig,
    dir: PathBuf,
    model: aerodm::diffusion::sampler::Model,
    runs_path: PathBuf,
    runs: Vec<Run>,
    worlds: Vec<World>,
    /// Per venue: the protocol of UnGuided, then of the guided variants.
    protocols: Vec<[String; 2]>,
}

impl CollisionSetup {
    fn new(a: &EvalCollisionArgs) -> Result<CollisionSetup> {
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
        let runs: Vec<Run> = if runs_path.exists() { read_json(&runs_path)? } else { Vec::new() };
        let worlds: Vec<World> = a
            .scene
            .iter()
            .map(|s| crate::load_world(&aerodm::routine::resolve_scene(s, Path::new("."))))
            .collect::<Result<_, _>>()?;
        let mut protocols = Vec::new();
        for v in Self::venues_of(&worlds, a)? {
            protocols.push([
                aerodm::eval::collision::protocol(None, &v),
                aerodm::eval::collision::protocol(Some(&guidance), &v),
            ]);
        }
        Ok(CollisionSetup { variants, n_max, guidance, dir, model, runs_path, runs, worlds, protocols })
    }

    fn venues_of<'w>(worlds: &'w [World], a: &EvalCollisionArgs) -> Result<Vec<aerodm::plan::generate::Venue<'w>>> {
        Ok(worlds
            .iter()
            .map(|w| {
                aerodm::plan::generate::Venue::new(w).map(|v| aerodm::plan::generate::Venue {
                    coarse_interpolate: a.coarse_interpolate,
                    coarse_threshold: a.coarse_threshold,
                    ..v
                })
            })
            .collect::<Result<_, _>>()?)
    }

    /// A kept run counts only if it was made the same way (venue, batch, guidance, check)
    /// with the same weights.
    fn current(&self, r: &Run, batch: usize) -> bool {
        self.worlds.iter().position(|w| w.scene.name == r.venue).is_some_and(|i| {
            r.batch == batch
                && r.weights == self.model.fingerprint
                && r.protocol == self.protocols[i][usize::from(r.variant != Variant::UnGuided)]
        })
    }

    fn done(&self, w: &World, v: Variant, s: u64, batch: usize) -> bool {
        self.runs.iter().any(|r| {
            r.venue == w.scene.name
                && r.variant == v
                && r.seed == s
                && r.success.len() >= self.n_max
                && r.success_centre.len() >= self.n_max
                && self.current(r, batch)
        })
    }

    /// Runs the whole table has.
    fn expected(&self, seeds: u64) -> usize {
        self.worlds.len() * self.variants.len() * seeds as usize
    }
}

/// The Table I runs kept beside `a`'s report that a run of `a` would keep (same weights and
/// protocol), how many the whole table has, and its venues; runs nothing.
pub fn collision_kept(a: &EvalCollisionArgs) -> Result<(Vec<Run>, usize, Vec<String>, usize)> {
    let s = CollisionSetup::new(a)?;
    let kept = s.runs.iter().filter(|r| s.current(r, a.batch)).cloned().collect();
    Ok((kept, s.expected(a.seeds), s.worlds.iter().map(|w| w.scene.name.clone()).collect(), a.batch))
}

pub fn eval_collision(a: &EvalCollisionArgs) -> Result<ExitCode> {
    let mut setup = CollisionSetup::new(a)?;
    let n_max = setup.n_max;
    let total = setup.expected(a.seeds) as u64 * n_max as u64;
    let venues = CollisionSetup::venues_of(&setup.worlds, a)?;
    let worlds = &setup.worlds;
    let resumed: u64 = worlds
        .iter()
        .flat_map(|w| setup.variants.iter().flat_map(move |&v| (0..a.seeds).map(move |s| (w, v, s))))
        .filter(|&(w, v, s)| setup.done(w, v, s, a.batch))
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
            for v in setup.variants.clone() {
                if setup.done(w, v, seed, a.batch) {
                    continue;
                }
                let note = format!("{} {} seed {seed}", w.scene.name, v.label());
                let r = run_table(&setup.model, venue, &tg, v, &setup.guidance, a.batch, seed, |_, _| {
                    ControlFlow::Continue(())
                })?;
                p.advance(
                    n_max as u64,
                    &format!("{note}: {:.1} % after {n_max}", 100.0 * r.success.last().copied().unwrap_or(0.0)),
                );
                setup.runs.retain(|x| !(x.venue == r.venue && x.variant == r.variant && x.seed == r.seed));
                setup.runs.push(r);
                write_json(&setup.runs_path, &setup.runs, true)?;
            }
        }
    }
    let names: Vec<String> = worlds.iter().map(|w| w.scene.name.clone()).collect();
    let mine: Vec<Run> = setup.runs.iter().filter(|r| setup.current(r, a.batch)).cloned().collect();
    std::fs::write(
        &a.output,
        aerodm::eval::collision::report(
            &mine,
            &a.n_aero,
            &names,
            &setup.model,
            &setup.dir,
            a.batch,
            &setup.guidance,
            venues.first().context("--scene: expected at least one venue")?,
        ),
    )
    .with_context(|| format!("{}: cannot write", a.output.display()))?;
    eprintln!("{} runs in {:.0} s → {}", mine.len(), t.elapsed().as_secs_f64(), a.output.display());
    Ok(ExitCode::SUCCESS)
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

/// `aerodm eval guidance`: [`aerodm::eval::guidance::sweep`], its report written as it grows.
pub fn eval_guidance(a: &EvalGuidanceArgs) -> Result<ExitCode> {
    let dir = model_dir(&a.model, false);
    let model = load_model(&dir, false, &SamplerFlags::default())?;
    let worlds: Vec<World> = a
        .scene
        .iter()
        .map(|s| crate::load_world(&aerodm::routine::resolve_scene(s, Path::new("."))))
        .collect::<Result<_, _>>()?;
    let sweep = aerodm::eval::guidance::Sweep { seeds: a.seeds, n_aero: a.n_aero, batch: a.batch };
    aerodm::eval::guidance::sweep(&model, &dir, &worlds, sweep, |s| std::fs::write(&a.output, s))
        .with_context(|| format!("{}", a.output.display()))?;
    eprintln!("→ {}", a.output.display());
    Ok(ExitCode::SUCCESS)
}
