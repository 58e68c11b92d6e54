//! `aerodm eval paper`: the paper's experiments into one report (`aerodm::eval::paper`): each
//! part run (or resumed, or skipped where its kept result was made the same way), then the
//! report rendered from every kept result.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser};

use aerodm::dataset::Primitive;
use aerodm::dataset::manifest::Dataset;
use aerodm::diffusion::sampler::Model;
use aerodm::eval::paper::{self, Meta, PARTS, Saved};
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;
use aerodm::progress::Progress;
use aerodm::world::World;

use crate::sampler::{SamplerFlags, load_model, model_dir};

#[derive(Args)]
pub struct EvalPaperArgs {
    /// The report's directory (`README.md`, figures, each part's result as `<part>.json`).
    #[arg(short, long)]
    output: PathBuf,
    /// Parts to run (target, action, fidelity, transition, collision, room, cost); the report
    /// is remade from every kept part either way.
    #[arg(long, value_delimiter = ',', default_value = "target,action,fidelity,transition,collision,room,cost")]
    parts: Vec<String>,
    /// Only remake the report (and figures) from the kept results.
    #[arg(long)]
    report_only: bool,
    /// The expert dataset (its validation split gives the held-out conditions); generated
    /// there (`aerodm dataset generate --seed 1`, 18–37 min on 2 cores) if absent, its time kept in
    /// `dataset.json` of the report.
    #[arg(long, default_value = "~/data/aerodm-v2")]
    data: String,
    /// Model directory (default: the shipped `weights/`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Seed of every part.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Part 1: targets per region.
    #[arg(long, default_value_t = 50)]
    targets: usize,
    /// Part 1: samples per target; parts 2 and 4: held-out primitives per maneuver.
    #[arg(long, default_value_t = 100)]
    per: usize,
    /// Part 3: batch sizes.
    #[arg(long, value_delimiter = ',', default_value = "8,64,500")]
    fidelity_batches: Vec<usize>,
    /// Part 3: routines per venue and batch size (seeds 0..N).
    #[arg(long, default_value_t = 2)]
    fidelity_seeds: u64,
    /// Part 3: primitives per routine.
    #[arg(long, default_value_t = 10)]
    fidelity_primitives: usize,
    /// Part 3: venues.
    #[arg(long, value_delimiter = ',', default_value = "forest,factory,workshop")]
    fidelity_scenes: Vec<String>,
    /// Part 6: the routine.
    #[arg(long, default_value = "assets/routines/room5.json")]
    room_routine: PathBuf,
    /// Part 6: samples per primitive.
    #[arg(long, default_value_t = 64)]
    room_batch: usize,
    /// Part 7: batch sizes timed.
    #[arg(long, value_delimiter = ',', default_value = "8,16,32,64,128,256,500")]
    cost_batches: Vec<usize>,
}

/// `eval collision`'s arguments with its defaults, into `dir`.
#[derive(Parser)]
struct CollisionCli {
    #[command(flatten)]
    a: crate::eval::EvalCollisionArgs,
}

fn collision_args(dir: &Path, model: &Option<PathBuf>) -> crate::eval::EvalCollisionArgs {
    let out = dir.join("collision.md");
    let mut argv: Vec<String> = vec!["collision".into(), "-o".into(), out.display().to_string()];
    if let Some(m) = model {
        argv.extend(["--model".into(), m.display().to_string()]);
    }
    CollisionCli::parse_from(argv).a
}

fn expand(p: &str) -> PathBuf {
    match (p.strip_prefix("~/"), std::env::var_os("HOME")) {
        (Some(rest), Some(home)) => PathBuf::from(home).join(rest),
        _ => PathBuf::from(p),
    }
}

/// The aerodm version and commit, and whether the source differs from it (changes inside the
/// report's own directory `out`, which the run itself writes, do not count).
fn version(out: &Path) -> String {
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let status = |paths: &[String]| {
        std::process::Command::new("git")
            .args(["status", "--porcelain", "--untracked-files=no", "--"])
            .args(paths)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| !o.stdout.is_empty())
    };
    // A report directory outside the work tree is no pathspec git takes: then every change counts.
    let dirty = status(&[":/".into(), format!(":(exclude){}", out.display())]).or_else(|| status(&[])).unwrap_or(false);
    format!(
        "aerodm {} ({}{})",
        env!("CARGO_PKG_VERSION"),
        commit.map_or("commit unknown".into(), |c| format!("commit {c}")),
        if dirty { ", with uncommitted changes" } else { "" }
    )
}

/// When and how long the dataset took to generate, kept in the report's `dataset.json` by the
/// run that generated it.
#[derive(serde::Serialize, serde::Deserialize)]
struct Generated {
    path: String,
    seconds: f64,
    primitives: u64,
    /// Transit primitives (the classifier's negatives).
    #[serde(default)]
    transit: u64,
    config_hash: String,
    machine: String,
    written: String,
    /// Chunks already there from an earlier, stopped run (the time is this run's only).
    #[serde(default)]
    resumed_chunks: usize,
    /// Chunks in all.
    #[serde(default)]
    chunks: usize,
}

fn chunks_in(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| {
        d.filter_map(|e| e.ok())
            .filter(|e| {
                let n = e.file_name();
                let n = n.to_string_lossy();
                n.starts_with("chunk_") && n.ends_with(".safetensors")
            })
            .count()
    })
}

/// The held-out primitives (`per` of each maneuver) of the dataset, generating it if absent
/// (its time kept in `report/dataset.json`).
fn held_out(data: &Path, report: &Path, model: &Model, per: usize) -> Result<(Vec<Primitive>, String)> {
    let mut generated = None;
    if !data.join("manifest.json").exists() {
        eprintln!("{}: no dataset; generating it (`aerodm dataset generate --seed 1`)", data.display());
        let before = chunks_in(data);
        let t = std::time::Instant::now();
        crate::dataset::run(crate::dataset::DatasetCommand::Generate {
            out: data.to_path_buf(),
            seed: 1,
            limit: None,
            variants: None,
            windows: None,
            maneuvers: None,
        })?;
        eprintln!("dataset generated in {:.0} s", t.elapsed().as_secs_f64());
        generated = Some((t.elapsed().as_secs_f64(), before));
    }
    let ds = Dataset::open(data).with_context(|| format!("{}: cannot open the dataset", data.display()))?;
    if let Some((seconds, resumed_chunks)) = generated {
        let g = Generated {
            path: data.display().to_string(),
            seconds,
            primitives: ds.manifest.primitives,
            transit: ds.manifest.transit_primitives,
            config_hash: ds.manifest.config_hash.clone(),
            machine: aerodm::eval::paper::cost::machine(),
            written: paper::now(),
            resumed_chunks,
            chunks: ds.manifest.chunks.len(),
        };
        let text = serde_json::to_string_pretty(&g)? + "\n";
        aerodm::io::write_atomic(&report.join("dataset.json"), text.as_bytes(), true)?;
    }
    if ds.manifest.actions != model.file.actions {
        bail!(
            "{}: the dataset's maneuvers {:?} differ from the model's {:?}",
            data.display(),
            ds.manifest.actions,
            model.file.actions
        );
    }
    let prims = aerodm::diffusion::quality::held_out(&ds.records, model.file.actions.len(), per);
    if prims.is_empty() {
        bail!("{}: no held-out (validation) primitives (a `--limit` sample may have none)", data.display());
    }
    Ok((
        prims,
        format!(
            "dataset seed {} (config {})",
            ds.manifest.seed,
            &ds.manifest.config_hash[..12.min(ds.manifest.config_hash.len())]
        ),
    ))
}

struct Runner<'a> {
    a: &'a EvalPaperArgs,
    dir: PathBuf,
    version: String,
}

impl Runner<'_> {
    fn command(&self, part: &str) -> String {
        let a = self.a;
        let extra = match part {
            "target" => format!(" --data {} --targets {} --per {}", a.data, a.targets, a.per),
            "action" | "transition" => format!(" --data {} --per {}", a.data, a.per),
            "fidelity" => format!(
                " --fidelity-batches {} --fidelity-seeds {} --fidelity-primitives {}",
                a.fidelity_batches.iter().map(|b| b.to_string()).collect::<Vec<_>>().join(","),
                a.fidelity_seeds,
                a.fidelity_primitives
            ),
            "room" => format!(" --room-routine {} --room-batch {}", a.room_routine.display(), a.room_batch),
            _ => String::new(),
        };
        format!("aerodm eval paper --parts {part}{extra} -o {}", self.dir.display())
    }

    fn meta(&self, part: &str, seeds: String, weights: &str, protocol: String, seconds: f64, complete: bool) -> Meta {
        Meta {
            command: self.command(part),
            seeds,
            weights: weights.to_string(),
            protocol,
            version: self.version.clone(),
            seconds,
            complete,
            written: paper::now(),
        }
    }

    /// The kept result of `part` if made by `weights` with `protocol`; a kept one made
    /// otherwise is set aside (renamed `.old.json`) and the part starts over.
    fn kept<T: serde::de::DeserializeOwned>(
        &self,
        part: &str,
        weights: &str,
        protocol: &str,
    ) -> Result<Option<Saved<T>>> {
        let Some(s) = paper::load::<T>(&self.dir, part)? else { return Ok(None) };
        if s.meta.weights == weights && s.meta.protocol == protocol {
            return Ok(Some(s));
        }
        let p = paper::path(&self.dir, part);
        let old = p.with_extension("old.json");
        eprintln!("{part}: the kept result was made otherwise ({}); set aside as {}", s.meta.protocol, old.display());
        std::fs::rename(&p, &old).with_context(|| format!("{}: cannot set aside", p.display()))?;
        Ok(None)
    }
}

pub fn run(a: &EvalPaperArgs) -> Result<ExitCode> {
    for p in &a.parts {
        if !PARTS.contains(&p.as_str()) {
            bail!("--parts: unknown part {p:?}; expected {}", PARTS.join(", "));
        }
    }
    std::fs::create_dir_all(&a.output).with_context(|| format!("{}: cannot create", a.output.display()))?;
    let r = Runner { a, dir: a.output.clone(), version: version(&a.output) };
    let dir_m = model_dir(&a.model, false);
    let model = load_model(&dir_m, false, &SamplerFlags::default())?;
    let data = expand(&a.data);
    let want = |p: &str| !a.report_only && a.parts.iter().any(|x| x == p);
    let lib = Library::builtin()?;
    let classifier = Classifier::new(&lib);
    let w = model.fingerprint.clone();
    let mut data_line = String::new();
    let needs_data = ["target", "action", "transition"].iter().any(|p| want(p));
    let prims = if needs_data {
        let (p, line) = held_out(&data, &a.output, &model, a.per)?;
        data_line = line;
        p
    } else {
        Vec::new()
    };

    if want("target") {
        use aerodm::eval::paper::target::{TargetResult, reach, regions, run_region};
        let tprims = &prims[..];
        let per_maneuver: Vec<Primitive> = {
            // Ten per maneuver, in maneuver order: target i takes prims[i % 50].
            let n = model.file.actions.len();
            (0..10 * n)
                .filter_map(|i| tprims.iter().filter(|p| p.action as usize == i / 10).nth(i % 10).cloned())
                .collect()
        };
        let protocol = format!("targets {} per {} seed {} {}", a.targets, a.per, a.seed, data_line);
        let mut s: Saved<TargetResult> = match r.kept("target", &w, &protocol)? {
            Some(s) => s,
            None => Saved {
                meta: r.meta("target", format!("{}", a.seed), &w, protocol.clone(), 0.0, false),
                result: TargetResult {
                    targets: a.targets,
                    per: a.per,
                    seed: a.seed,
                    regions: Vec::new(),
                    reach: reach(tprims),
                },
            },
        };
        let all = regions();
        let todo: Vec<_> = all.iter().filter(|g| !s.result.regions.iter().any(|d| d.region == **g)).cloned().collect();
        if !todo.is_empty() {
            let mut p = Progress::new(
                "target conditioning: targets",
                (all.len() * a.targets) as u64,
                ((all.len() - todo.len()) * a.targets) as u64,
            );
            for g in todo {
                let res = run_region(&model, &per_maneuver, &g, a.targets, a.per, a.seed, |_| p.advance(1, &g.name))?;
                s.meta.seconds += res.seconds;
                s.result.regions.push(res);
                s.result.regions.sort_by_key(|x| all.iter().position(|g| *g == x.region));
                s.meta.complete = s.result.regions.len() == all.len();
                s.meta.written = paper::now();
                paper::save(&r.dir, "target", &s)?;
            }
        }
    }

    if want("action") {
        let protocol = format!("per {} seed {} {}", a.per, a.seed, data_line);
        if r.kept::<aerodm::eval::paper::action::ActionResult>("action", &w, &protocol)?.is_none() {
            let t = std::time::Instant::now();
            let mut p = Progress::new(
                "action conditioning: batches",
                (model.file.actions.len() + 2 * prims.len().div_ceil(250)) as u64,
                0,
            );
            let res = aerodm::eval::paper::action::run(&model, &prims, &classifier, a.seed, |note| p.advance(1, note))?;
            let meta = r.meta("action", format!("{}", a.seed), &w, protocol, t.elapsed().as_secs_f64(), true);
            paper::save(&r.dir, "action", &Saved { meta, result: res })?;
        }
    }

    if want("fidelity") {
        use aerodm::eval::paper::fidelity::{FidelityResult, run_routine};
        let protocol = format!(
            "batches {:?} seeds {} primitives {} venues {:?} seed {}",
            a.fidelity_batches, a.fidelity_seeds, a.fidelity_primitives, a.fidelity_scenes, a.seed
        );
        let mut s: Saved<FidelityResult> = match r.kept("fidelity", &w, &protocol)? {
            Some(s) => s,
            None => Saved {
                meta: r.meta("fidelity", format!("routines 0..{}", a.fidelity_seeds), &w, protocol.clone(), 0.0, false),
                result: FidelityResult { primitives: a.fidelity_primitives, runs: Vec::new() },
            },
        };
        let worlds: Vec<World> = a
            .fidelity_scenes
            .iter()
            .map(|v| crate::load_world(&aerodm::routine::resolve_scene(v, Path::new("."))))
            .collect::<Result<_, _>>()?;
        let jobs: Vec<(usize, usize, u64)> = a
            .fidelity_batches
            .iter()
            .flat_map(|&b| (0..worlds.len()).flat_map(move |v| (0..a.fidelity_seeds).map(move |k| (b, v, k))))
            .collect();
        let done = |s: &Saved<FidelityResult>, (b, v, k): (usize, usize, u64)| {
            s.result.runs.iter().any(|x| x.batch == b && x.venue == worlds[v].scene.name && x.seed == a.seed + k)
        };
        let left: Vec<_> = jobs.iter().copied().filter(|j| !done(&s, *j)).collect();
        let mut p = Progress::new(
            "fidelity: primitives",
            (jobs.len() * a.fidelity_primitives) as u64,
            ((jobs.len() - left.len()) * a.fidelity_primitives) as u64,
        );
        for (b, v, k) in left {
            let note = format!("{} B = {b} seed {}", worlds[v].scene.name, a.seed + k);
            let run = run_routine(&model, &worlds[v], &lib, &classifier, a.fidelity_primitives, b, a.seed + k, |_| {
                p.advance(1, &note)
            });
            let short = a.fidelity_primitives.saturating_sub(run.kept.len());
            if short > 0 {
                p.advance(short as u64, &note);
            }
            s.meta.seconds += run.seconds;
            s.result.runs.push(run);
            s.meta.complete = jobs.iter().all(|j| done(&s, *j));
            s.meta.written = paper::now();
            paper::save(&r.dir, "fidelity", &s)?;
        }
    }

    if want("transition") {
        use aerodm::eval::paper::transition::{TransitionResult, expert, sample};
        let protocol = format!("per {} seed {} {}", a.per, a.seed, data_line);
        if r.kept::<TransitionResult>("transition", &w, &protocol)?.is_none() {
            let t = std::time::Instant::now();
            let mut flights = vec![expert(&prims)];
            let ablation = [
                ("weights", "shipped (history)"),
                ("weights/no_history_twin", "twin (history)"),
                ("weights/no_history", "no history"),
            ];
            for (d, label) in ablation {
                let dir = if d == "weights" { dir_m.clone() } else { aerodm::io::shipped(d) };
                let m = if d == "weights" {
                    None
                } else {
                    Some(crate::sampler::load_sampler(&dir, &SamplerFlags::default())?)
                };
                let m_ref = m.as_ref().unwrap_or(&model);
                eprintln!("transition: {label} ({})", dir.display());
                flights.push(sample(m_ref, label, &dir.display().to_string(), &prims, a.seed)?);
            }
            let maneuvers =
                prims.iter().map(|p| model.file.actions.get(p.action as usize).cloned().unwrap_or_default()).collect();
            let res = TransitionResult { n: prims.len(), seed: a.seed, flights, maneuvers };
            let meta = r.meta("transition", format!("{}", a.seed), &w, protocol, t.elapsed().as_secs_f64(), true);
            paper::save(&r.dir, "transition", &Saved { meta, result: res })?;
        }
    }

    let ca = collision_args(&r.dir, &a.model);
    if want("collision") {
        crate::eval::eval_collision(&ca)?;
    }

    if want("room") {
        use aerodm::eval::paper::room::{RoomResult, run as run_room};
        let routine: aerodm::routine::Routine = aerodm::routine::Routine::load(&a.room_routine, &lib)?;
        let protocol = format!("routine {} batch {}", serde_json::to_string(&routine)?, a.room_batch);
        if r.kept::<RoomResult>("room", &w, &protocol)?.is_none() {
            let t = std::time::Instant::now();
            let world = crate::load_world(&aerodm::routine::resolve_scene(
                &routine.scene,
                a.room_routine.parent().unwrap_or(Path::new(".")),
            ))?;
            eprintln!("room: generating {} at B = {}", a.room_routine.display(), a.room_batch);
            let res = run_room(&model, &world, &a.room_routine, &routine, a.room_batch, &lib, &classifier)
                .map_err(|e| anyhow::anyhow!("{}: {e}", a.room_routine.display()))?;
            let meta =
                r.meta("room", format!("routine seed {}", routine.seed), &w, protocol, t.elapsed().as_secs_f64(), true);
            paper::save(&r.dir, "room", &Saved { meta, result: res })?;
        }
    }

    if want("cost") {
        use aerodm::eval::paper::cost::{CostResult, batches, growth, machine};
        let protocol =
            format!("batches {:?} seed {} repeats {}", a.cost_batches, a.seed, aerodm::eval::paper::cost::REPEATS);
        if r.kept::<CostResult>("cost", &w, &protocol)?.is_none() {
            let t = std::time::Instant::now();
            let world = crate::load_world(&aerodm::routine::resolve_scene("factory", Path::new(".")))?;
            let mut p = Progress::new("cost: batch sizes", a.cost_batches.len() as u64, 0);
            let bs = batches(&model, &world, &a.cost_batches, a.seed, |b| p.advance(1, &format!("B = {b}")))?;
            eprintln!("cost: a 10-primitive routine at B = 64 and its post-processing");
            let (cumulative, post) = growth(&model, &world, &lib, &classifier, 10, 64, &[1, 2, 3, 5, 10], a.seed)?;
            let res = CostResult {
                venue: world.scene.name.clone(),
                machine: machine(),
                batches: bs,
                routine_batch: 64,
                cumulative,
                post,
            };
            let meta = r.meta("cost", format!("{}", a.seed), &w, protocol, t.elapsed().as_secs_f64(), true);
            paper::save(&r.dir, "cost", &Saved { meta, result: res })?;
        }
    }

    let (runs, expected, venues, batch) = crate::eval::collision_kept(&ca)?;
    let generated = std::fs::read_to_string(r.dir.join("dataset.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Generated>(&t).ok())
        .map(|g| {
            format!(
                " It was generated by this command ({} primitives and {} transit negatives, config {}) in {} on {}, {}{}.",
                paper::thousands(g.primitives),
                paper::thousands(g.transit),
                &g.config_hash[..12.min(g.config_hash.len())],
                paper::fmt_duration(g.seconds),
                g.machine,
                &g.written[..10.min(g.written.len())],
                if g.resumed_chunks > 0 {
                    format!(
                        " (that time is of the last {} of {} chunks: the run resumed the {} an earlier, stopped one had written)",
                        g.chunks.saturating_sub(g.resumed_chunks),
                        g.chunks,
                        g.resumed_chunks
                    )
                } else {
                    String::new()
                }
            )
        })
        .unwrap_or_default();
    let header = format!(
        "Every number below is measured by `aerodm eval paper -o {dir}` (each part alone: `--parts NAME`; a stopped part resumes; a part kept from the same weights and settings is not redone) with the shipped weights `{}` ({}), {}. The paper's numbers are beside ours where it gives them. Figures are PNGs in this directory. Dataset: {}.{generated}\n",
        model.fingerprint,
        dir_m.display(),
        r.version,
        if data_line.is_empty() { "as recorded in each part's settings".to_string() } else { data_line.clone() },
        dir = r.dir.display()
    );
    let command = |p: &str| r.command(p);
    let ctx = paper::Context {
        dir: &r.dir,
        header,
        collision: runs,
        collision_expected: expected,
        collision_command: format!("aerodm eval paper --parts collision -o {}", r.dir.display()),
        collision_batch: batch,
        venues,
        command: &command,
    };
    let md = paper::readme(&ctx)?;
    aerodm::io::write_atomic(&r.dir.join("README.md"), md.as_bytes(), true)?;
    eprintln!("→ {}", r.dir.join("README.md").display());
    Ok(ExitCode::SUCCESS)
}
