//! `aerodm bench edit`: live editing through the model, measured as the editor meets it — the
//! same worker ([`crate::plan::live::Worker`], on its own thread) and the same document edits
//! ([`crate::routine::History`]), without a window. Per routine: a cold generation, then for
//! the first, middle and last primitive a move of its target by 1 m, a change of its maneuver,
//! a reroll and an undo; each edit is submitted as the next revision and timed until its
//! post-processed flight arrives.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::diffusion::sampler::Model;
use crate::flight::Quadrotor;
use crate::maneuver::Library;
use crate::plan::generate::GenerateSettings;
use crate::plan::live::{Job, News, Worker};
use crate::plan::preview::PreviewSettings;
use crate::routine::{ANY, Edit, History, Reach, Routine};
use crate::world::World;

/// The routines `aerodm bench edit` drives by default (shipped in `assets/routines/`).
pub const ROUTINES: [&str; 4] = [
    "assets/routines/factory5.json",
    "assets/routines/factory10.json",
    "assets/routines/forest5.json",
    "assets/routines/forest10.json",
];

/// How the benchmark runs.
#[derive(Debug, Clone)]
pub struct EditBenchOptions {
    /// Routine files.
    pub routines: Vec<PathBuf>,
    /// Full-quality generation settings.
    pub generate: GenerateSettings,
    /// Samples per primitive of the preview pass (0: none).
    pub preview_batch: usize,
    /// Which edits (`move`, `maneuver`, `reroll`, `undo`).
    pub edits: Vec<String>,
    /// Longest wait for one revision's flight.
    pub timeout: Duration,
}

/// One timed revision.
#[derive(Debug, Clone, Serialize)]
pub struct EditTiming {
    /// The routine file.
    pub routine: String,
    /// Its primitives.
    pub primitives: usize,
    /// `cold`, `move`, `maneuver`, `reroll` or `undo`.
    pub edit: String,
    /// The primitive edited (0-based; 0 for cold).
    pub primitive: usize,
    /// Which one it is: `first`, `middle`, `last` (or `all` for cold).
    pub place: String,
    /// Seconds from the submission to the first streamed denoising step of the edited
    /// primitive (`None`: nothing was sampled, e.g. served from the cache).
    pub first_step: Option<f64>,
    /// … to the edited primitive's first frames (its preview, or its final frames).
    pub edited_preview: Option<f64>,
    /// … to frames (preview or final) of every primitive from the edited one on.
    pub all_previewed: Option<f64>,
    /// … to the final frames of every primitive.
    pub all_final: Option<f64>,
    /// … to the post-processed flight of the previews (`None`: no preview pass).
    pub preview_flight: Option<f64>,
    /// Whether that flight's report passed.
    pub preview_flyable: bool,
    /// … to the post-processed flight.
    pub flight: Option<f64>,
    /// Whether the flight's feasibility report passed.
    pub flyable: bool,
    /// Primitives sampled at full quality for this revision.
    pub recomputed: usize,
    /// Primitives kept from the cache.
    pub kept: usize,
    /// Why the revision failed, if it did.
    pub failed: Option<String>,
    /// What the preview flight's report failed (`constraint in primitive p: value/limit`).
    pub preview_failures: Vec<String>,
    /// What the final flight's report failed.
    pub failures: Vec<String>,
}

/// The failed checks of a report, one line per constraint and primitive (its worst).
fn failures(report: &crate::plan::FeasibilityReport) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for f in &report.failures {
        let line = format!("{} in primitive {}", f.constraint, f.primitive + 1);
        if !out.iter().any(|o| o.starts_with(&line)) {
            out.push(format!("{line}: {:.3}/{:.3} at t = {:.2} s", f.value, f.limit, f.t));
        }
    }
    out
}

/// Runs the benchmark.
pub fn run(model: Arc<Model>, o: &EditBenchOptions) -> Result<Vec<EditTiming>> {
    let library = Arc::new(Library::builtin()?);
    let mut out = Vec::new();
    let mut worker = Worker::default();
    let mut revision = 0u64;
    for path in &o.routines {
        let mut routine =
            Routine::load(path, &library).with_context(|| format!("{}: cannot load the routine", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let world = Arc::new(World::load(&routine.scene_path(dir))?);
        let name = path.display().to_string();
        let n = routine.primitives.len();
        if n == 0 {
            bail!("{name}: the routine has no primitives");
        }
        // `then`: a second document submitted while the first one's preview flight is being
        // post-processed (an edit that supersedes a solve under way); the row times that one.
        let mut submit = |routine: &Routine,
                          edit: &str,
                          primitive: usize,
                          place: &str,
                          then: Option<Routine>|
         -> EditTiming {
            revision += 1;
            let job = |revision: u64, routine: &Routine| Job {
                revision,
                routine: routine.clone(),
                world: world.clone(),
                library: library.clone(),
                quad: Quadrotor::default(),
                preview: PreviewSettings::default(),
                generate: o.generate,
                model: Some(model.clone()),
                preview_batch: o.preview_batch,
                keep: Vec::new(),
            };
            let mut then = then;
            let mut before = worker.sampled.load(std::sync::atomic::Ordering::Relaxed);
            let mut t0 = Instant::now();
            worker.submit(job(revision, routine));
            let mut t = EditTiming {
                routine: name.clone(),
                primitives: routine.primitives.len(),
                edit: edit.into(),
                primitive,
                place: place.into(),
                first_step: None,
                edited_preview: None,
                all_previewed: None,
                all_final: None,
                preview_flight: None,
                preview_flyable: false,
                flight: None,
                flyable: false,
                recomputed: 0,
                kept: 0,
                failed: None,
                preview_failures: Vec::new(),
                failures: Vec::new(),
            };
            let m = routine.primitives.len();
            let (mut seen, mut fin) = (vec![false; m], vec![false; m]);
            while t0.elapsed() < o.timeout {
                let Some(u) = worker.recv_timeout(Duration::from_millis(50)) else { continue };
                if u.revision != revision {
                    continue;
                }
                let s = t0.elapsed().as_secs_f64();
                match u.news {
                    News::PostProcessing if then.is_some() => {
                        std::thread::sleep(Duration::from_millis(200));
                        let next = then.take().expect("checked");
                        revision += 1;
                        (before, t0) = (worker.sampled.load(std::sync::atomic::Ordering::Relaxed), Instant::now());
                        worker.submit(job(revision, &next));
                        (seen, fin) = (vec![false; m], vec![false; m]);
                    }
                    News::Started { kept } => t.kept = kept,
                    News::Kept(frames) => {
                        for i in 0..frames.len().min(m) {
                            seen[i] = true;
                            fin[i] = true;
                        }
                    }
                    News::Step(v) if v.primitive == primitive => {
                        t.first_step.get_or_insert(s);
                    }
                    News::Frames { index, preview, .. } if index < m => {
                        seen[index] = true;
                        fin[index] |= !preview;
                        if index == primitive {
                            t.edited_preview.get_or_insert(s);
                        }
                    }
                    News::Flight(f) if f.preview => {
                        t.preview_flight.get_or_insert(s);
                        t.preview_flyable = f.post.report.passed;
                        t.preview_failures = failures(&f.post.report);
                    }
                    News::Flight(f) => {
                        t.flight = Some(s);
                        t.flyable = f.post.report.passed;
                        t.failures = failures(&f.post.report);
                        break;
                    }
                    News::Failed { reason, .. } => {
                        t.failed = Some(reason);
                        break;
                    }
                    _ => {}
                }
                if t.all_previewed.is_none() && seen[primitive.min(m - 1)..].iter().all(|&x| x) {
                    t.all_previewed = Some(s);
                }
                if t.all_final.is_none() && fin.iter().all(|&x| x) {
                    t.all_final = Some(s);
                }
            }
            if t.flight.is_none() && t.failed.is_none() {
                t.failed = Some(format!("no flight within {:.0} s", o.timeout.as_secs_f64()));
                worker.cancel();
            }
            // Served from the cache: everything was there at once.
            let s = t.flight.unwrap_or(0.0);
            t.edited_preview.get_or_insert(s);
            t.all_previewed.get_or_insert(s);
            t.all_final.get_or_insert(s);
            t.recomputed = worker.sampled.load(std::sync::atomic::Ordering::Relaxed) - before;
            eprintln!(
                "{name}: {edit} {place} (primitive {}): first step {}, edited preview {}, all previewed {}, preview flight {} ({}), all final {}, flight {} ({}), {} recomputed, {} kept{}",
                primitive + 1,
                secs(t.first_step),
                secs(t.edited_preview),
                secs(t.all_previewed),
                secs(t.preview_flight),
                if t.preview_flyable { "flyable" } else { "not flyable" },
                secs(t.all_final),
                secs(t.flight),
                if t.flyable { "flyable" } else { "NOT flyable" },
                t.recomputed,
                t.kept,
                t.failed.as_ref().map_or(String::new(), |f| format!(", failed: {f}"))
            );
            for (which, f) in [("preview flight", &t.preview_failures), ("flight", &t.failures)] {
                if !f.is_empty() {
                    eprintln!("    {which} failed: {}", f.join("; "));
                }
            }
            t
        };
        out.push(submit(&routine, "cold", 0, "all", None));
        let mut history = History::default();
        let names = library.names();
        for (k, place) in [(0, "first"), (n / 2, "middle"), (n - 1, "last")] {
            for e in &o.edits {
                let edit = match e.as_str() {
                    "move" => match moved_target(&routine, k, &world) {
                        Some(to) => Edit::SetTarget { index: k, from: routine.primitives[k].target, to },
                        None => {
                            eprintln!("{name}: no valid 1 m move of primitive {}; skipped", k + 1);
                            continue;
                        }
                    },
                    "maneuver" => {
                        let from = routine.primitives[k].maneuver.clone();
                        let i = names.iter().position(|m| *m == from).map_or(0, |i| (i + 1) % names.len());
                        let to = if from == ANY { names[0].clone() } else { names[i].clone() };
                        Edit::SetManeuver { index: k, from, to }
                    }
                    "reroll" => {
                        let from = routine.primitives[k].seed;
                        Edit::SetSeed { index: k, from, to: from.wrapping_add(1) }
                    }
                    "undo" => {
                        if history.undo(&mut routine).is_none() {
                            continue;
                        }
                        out.push(submit(&routine, "undo", k, place, None));
                        continue;
                    }
                    "interrupt" => {
                        // Reroll, then reroll again while the first reroll's preview flight is
                        // being post-processed: how soon the second one starts.
                        // Seeds far from those `reroll` (and its undo) visited, so neither
                        // document is in the cache.
                        let seed = routine.primitives[k].seed;
                        let (a, b) = (seed.wrapping_add(1000), seed.wrapping_add(1001));
                        let reroll = |from: u64, to: u64| Edit::SetSeed { index: k, from, to };
                        history
                            .apply(&mut routine, reroll(seed, a), None)
                            .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                        let first = routine.clone();
                        history.apply(&mut routine, reroll(a, b), None).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                        out.push(submit(&first, e, k, place, Some(routine.clone())));
                        continue;
                    }
                    other => {
                        bail!("--edits: unknown edit {other:?}; expected move, maneuver, reroll, undo or interrupt")
                    }
                };
                history.apply(&mut routine, edit, None).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                out.push(submit(&routine, e, k, place, None));
            }
        }
    }
    Ok(out)
}

fn secs(v: Option<f64>) -> String {
    v.map_or("—".into(), |s| format!("{s:.2} s"))
}

/// Primitive `k`'s target moved 1 m (sideways, then up, down or back) to a place the routine
/// accepts: inside the venue, clear of obstacles, within reach.
fn moved_target(routine: &Routine, k: usize, world: &World) -> Option<[f64; 3]> {
    let t = routine.primitives[k].target;
    for d in [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]] {
        let mut r = routine.clone();
        r.primitives[k].target = [t[0] + d[0], t[1] + d[1], t[2] + d[2]];
        if r.issues(world, &Reach::default()).is_empty() {
            return Some(r.primitives[k].target);
        }
    }
    None
}

/// The medians of the budget rows: (what, median seconds, budget, how many runs).
pub fn budgets(rows: &[EditTiming]) -> Vec<(String, Option<f64>, f64, usize)> {
    let median = |mut v: Vec<f64>| -> Option<f64> {
        v.sort_by(f64::total_cmp);
        (!v.is_empty()).then(|| v[v.len() / 2])
    };
    let edits = |r: &&EditTiming| r.edit != "cold" && r.edit != "undo";
    let pick = |f: &dyn Fn(&EditTiming) -> Option<f64>, keep: &dyn Fn(&EditTiming) -> bool| -> (Option<f64>, usize) {
        let v: Vec<f64> = rows.iter().filter(|r| keep(r)).filter_map(f).collect();
        let n = v.len();
        (median(v), n)
    };
    let mid10 = |r: &EditTiming| edits(&r) && r.primitives >= 10 && r.place == "middle";
    let mut out = Vec::new();
    let mut row = |what: &str, (m, n): (Option<f64>, usize), budget: f64| out.push((what.to_string(), m, budget, n));
    row("edit → first streamed denoising step of the edited primitive", pick(&|r| r.first_step, &|r| edits(&r)), 0.1);
    row(
        "edit while a flight is being post-processed → first streamed step",
        pick(&|r| r.first_step, &|r| r.edit == "interrupt"),
        0.1,
    );
    row("edit → the edited primitive's preview", pick(&|r| r.edited_preview, &|r| edits(&r)), 0.5);
    row(
        "middle edit of a 10-primitive routine → every regenerated primitive previewed",
        pick(&|r| r.all_previewed, &mid10),
        2.0,
    );
    // Flyable: the preview flight when its report passed, else the final one.
    let flyable = |r: &EditTiming| if r.preview_flyable { r.preview_flight } else { r.flight.filter(|_| r.flyable) };
    row("middle edit of a 10-primitive routine → whole routine flyable", pick(&flyable, &mid10), 5.0);
    row("middle edit of a 10-primitive routine → full-quality flight", pick(&|r| r.flight, &mid10), f64::NAN);
    row("undo / redo → the earlier result", pick(&|r| r.flight, &|r| r.edit == "undo"), 0.1);
    row("cold 10-primitive routine → flyable", pick(&flyable, &|r| r.edit == "cold" && r.primitives >= 10), 15.0);
    row(
        "cold 10-primitive routine → full-quality flight",
        pick(&|r| r.flight, &|r| r.edit == "cold" && r.primitives >= 10),
        f64::NAN,
    );
    out
}

/// The CPU's model name (from `/proc/cpuinfo`), for the record.
pub fn cpu_name() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines().find_map(|l| l.strip_prefix("model name").map(|v| v.trim_start_matches([' ', '\t', ':']).to_string()))
}
