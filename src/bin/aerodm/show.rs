//! `aerodm show …`: several drones in one show — check it (every flight and the separation of
//! every pair) and export it (one `.skyc` with every drone, CSVs per drone).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use aerodm::export::gate::Gate;
use aerodm::flight::Quadrotor;
use aerodm::maneuver::Library;
use aerodm::optim::TrajectoryFile;
use aerodm::show::Show;
use aerodm::show::plan::{Proposer, ShowPlan, plan_show};

use crate::generate::GenerateOptions;
use crate::sampler::{load_model, model_dir};
use crate::vehicle::VehicleArgs;

/// How a show's flights are proposed (`aerodm show check` and `export`).
#[derive(Args)]
pub struct ShowGeneration {
    /// Generate every drone's primitives with the shipped model (`--model` names another), drone
    /// after drone in the show's order, instead of the maneuvers' layouts; post-processed as the
    /// editor does.
    #[arg(long)]
    generate: bool,
    /// With the model: each drone generated among the flights of the drones before it as moving
    /// obstacles (guidance keeps its samples off them, and a sample that keeps the show's
    /// distance is preferred).
    #[arg(long)]
    avoid_others: bool,
    #[command(flatten)]
    options: GenerateOptions,
}

#[derive(Subcommand)]
pub enum ShowCommand {
    /// Plan every drone of a show (a routine file is a one-drone show) and check it: each
    /// flight's limits, clearance and simulated tracking (the export gate), and the distance
    /// between every pair of drones over the whole show. Exits 2 if anything fails.
    Check {
        /// The show file (`aerodm.show`) or a routine file.
        show: PathBuf,
        /// Also write what was found as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Replace an existing report.
        #[arg(long)]
        overwrite: bool,
        #[command(flatten)]
        generation: ShowGeneration,
        #[command(flatten)]
        vehicle: VehicleArgs,
    },
    /// Plan, check and export a show into a folder: `show.skyc` with every drone (its colour as
    /// a light program) and per drone, named by it, `NAME.csv` (full state), `NAME.cf.csv`
    /// (Crazyflie) and `NAME.traj.json`. Nothing is written if the check fails, unless --force.
    Export {
        /// The show file (`aerodm.show`) or a routine file.
        show: PathBuf,
        /// The folder to write into (made if missing).
        #[arg(short, long)]
        out: PathBuf,
        #[command(flatten)]
        writers: crate::export::WriterArgs,
        /// Replace existing files.
        #[arg(long)]
        overwrite: bool,
        /// Write the files even if a check fails (what fails is still printed).
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        generation: ShowGeneration,
        #[command(flatten)]
        vehicle: VehicleArgs,
    },
}

/// A show planned and checked, with each drone's export gate.
struct Checked {
    show: Show,
    plan: ShowPlan,
    gates: Vec<Option<(TrajectoryFile, Gate)>>,
}

impl Checked {
    fn passed(&self) -> bool {
        self.plan.separation.passed()
            && self
                .plan
                .drones
                .iter()
                .zip(&self.gates)
                .all(|(d, g)| d.unreachable.is_empty() && g.as_ref().is_some_and(|(_, g)| g.passed()))
    }
}

/// Reads the show in `path` (a routine file is a one-drone show).
fn load(path: &Path) -> Result<(Show, Library)> {
    let library = Library::builtin()?;
    let show = Show::load(path, &library)?;
    Ok((show, library))
}

fn check(
    path: &Path,
    (mut show, library): (Show, Library),
    quad: Quadrotor,
    generation: &ShowGeneration,
) -> Result<Checked> {
    let o = &generation.options;
    let generate = generation.generate || o.model.is_some();
    if o.scene.is_some() {
        bail!("--scene: a show flies in the venue it names");
    }
    if generation.avoid_others && !generate {
        bail!("--avoid-others: the other drones are avoided by the model's guidance; give --generate");
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let world = crate::load_world(&show.scene_path(dir)).with_context(|| format!("{}: `scene`", path.display()))?;
    if let Some(seed) = o.seed {
        // Every drone's own routine (a copy flies its leader's).
        show.drones.iter_mut().filter_map(|d| d.routine.as_mut()).for_each(|r| r.seed = seed);
    }
    let model = if generate {
        let settings = o.settings()?;
        let model = load_model(&model_dir(&o.model, o.no_history), o.no_history, &o.sampler)?;
        for (i, r) in show.routines().iter().enumerate() {
            aerodm::plan::generate::validate(r, &world, &model, &settings)
                .with_context(|| format!("{}: drone {:?}", path.display(), show.drones[i].name))?;
        }
        Some((model, settings))
    } else {
        None
    };
    let proposer = match &model {
        Some((model, settings)) => Proposer::Model { model, settings: *settings, avoid: generation.avoid_others },
        None => Proposer::Layouts,
    };
    let n = show.drones.len();
    eprintln!(
        "{}: {n} drone{} in {}, {}",
        path.display(),
        if n == 1 { "" } else { "s" },
        world.scene.name,
        match proposer {
            Proposer::Layouts => "the maneuvers' layouts",
            Proposer::Model { avoid: true, .. } => "the model, each drone among those before it",
            Proposer::Model { avoid: false, .. } => "the model",
        }
    );
    let t = std::time::Instant::now();
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let settings = aerodm::plan::preview::PreviewSettings::default();
    let plan = plan_show(&show, &library, &world, &quad, &settings, proposer, &cancel, &|i, p| {
        let apart = p.outcomes.iter().filter_map(|o| o.separation).fold(f64::INFINITY, f64::min);
        eprintln!(
            "  planned {} ({}/{n}): {}{}{}",
            p.name,
            i + 1,
            match &p.result {
                Ok(r) => format!("{:.2} s of flight", r.trajectory.duration()),
                Err(e) => format!("not planned: {e}"),
            },
            if apart.is_finite() {
                format!(", its frames ≥ {apart:.2} m from those before it")
            } else {
                String::new()
            },
            if p.generations > 1 {
                format!(" (generated {} times: it came too close; flies generation {})", p.generations, p.passes)
            } else {
                String::new()
            }
        );
    });
    eprintln!("planned in {:.1} s", t.elapsed().as_secs_f64());
    let sim = aerodm::sim::SimSettings::default();
    let gates =
        plan.drones.iter().map(|d| d.result.as_ref().ok().map(|r| r.gate(Some(d.routine.seed), &sim))).collect();
    Ok(Checked { show, plan, gates })
}

/// Prints each drone's verdict and the separation.
fn print(c: &Checked) {
    for (i, (d, gate)) in c.plan.drones.iter().zip(&c.gates).enumerate() {
        let source = match &c.show.drones[i].copy {
            Some(copy) => {
                let mut how = Vec::new();
                if copy.mirror.is_some() {
                    how.push("mirrored".to_string());
                }
                if copy.offset != [0.0; 3] {
                    how.push(format!("offset {:?} m", copy.offset));
                }
                if copy.delay > 0.0 {
                    how.push(format!("{} s later", copy.delay));
                }
                format!("copy of {} ({})", copy.of, if how.is_empty() { "the same".into() } else { how.join(", ") })
            }
            None => "own routine".into(),
        };
        let verdict = match gate {
            Some((_, g)) if g.passed() && d.unreachable.is_empty() => "passed".to_string(),
            Some(_) => "FAILED".to_string(),
            None => "NOT PLANNED".to_string(),
        };
        let flight = d.result.as_ref().map_or(String::new(), |r| {
            let w = &r.report.whole;
            format!(
                ", {:.2} s, speed ≤ {:.2} m/s, thrust {:.1}–{:.1} m/s², |ω_xy| ≤ {:.2} rad/s, clearance ≥ {:.3} m",
                r.trajectory.duration(),
                w.max_speed,
                w.thrust[0],
                w.thrust[1],
                w.max_omega_xy,
                w.min_clearance
            )
        });
        println!("{}: {verdict} — {source}, {} primitives{flight}", d.name, d.routine.primitives.len());
        for issue in &d.unreachable {
            println!("  FAILED {issue}: the flight cannot reach it");
        }
        for issue in &d.issues {
            println!("  warning: {issue}");
        }
        match gate {
            Some((_, g)) => {
                if let Some(f) = &g.flight {
                    println!(
                        "  simulated flight: attitude error ≤ {:.1}°, position error ≤ {:.3} m",
                        f.max_att_error_deg, f.max_pos_error
                    );
                }
                for line in g.describe().lines() {
                    println!("  FAILED {line}");
                }
            }
            None => {
                for p in d.problems() {
                    println!("  {p}");
                }
            }
        }
    }
    let s = &c.plan.separation;
    let name = |i: usize| c.show.drones[i].name.as_str();
    match s.closest() {
        None => println!("separation: one drone, nothing to check"),
        Some(cl) => println!(
            "separation: closest {} and {} at {:.3} m at t = {:.2} s near ({:.1}, {:.1}, {:.1}); limit {:.2} m ({} m + two radii), checked every {} s over {:.1} s",
            name(cl.a),
            name(cl.b),
            cl.distance,
            cl.t,
            cl.place[0],
            cl.place[1],
            cl.place[2],
            s.limit,
            c.show.separation,
            s.dt,
            s.duration
        ),
    }
    for v in &s.violations {
        let cl = &v.closest;
        println!(
            "  TOO CLOSE {} and {}: {:.2}–{:.2} s, {:.3} m at t = {:.2} s near ({:.1}, {:.1}, {:.1})",
            name(cl.a),
            name(cl.b),
            v.from,
            v.to,
            cl.distance,
            cl.t,
            cl.place[0],
            cl.place[1],
            cl.place[2]
        );
    }
    println!("{}", if c.passed() { "show passed every check" } else { "show FAILED: see above" });
}

fn report_json(c: &Checked) -> serde_json::Value {
    let drones: Vec<_> = c
        .plan
        .drones
        .iter()
        .zip(&c.gates)
        .enumerate()
        .map(|(i, (d, g))| {
            serde_json::json!({
                "name": d.name,
                "copy_of": c.show.drones[i].copy.as_ref().map(|x| x.of.clone()),
                "passed": d.unreachable.is_empty() && g.as_ref().is_some_and(|(_, g)| g.passed()),
                "duration": d.trajectory().map(|t| t.duration()),
                "passes": d.passes,
                "generations": d.generations,
                "frames_apart": d.outcomes.iter().filter_map(|o| o.separation).reduce(f64::min),
                "issues": d.issues.iter().map(|x| x.to_string()).collect::<Vec<_>>(),
                "failures": match g {
                    Some((_, g)) => d
                        .unreachable
                        .iter()
                        .map(|x| format!("{x}: the flight cannot reach it"))
                        .chain(g.describe().lines().map(String::from))
                        .collect::<Vec<_>>(),
                    None => d.problems(),
                },
                "report": d.result.as_ref().ok().map(|r| &r.report),
            })
        })
        .collect();
    serde_json::json!({
        "passed": c.passed(),
        "drones": drones,
        "separation": c.plan.separation,
    })
}

pub fn run(what: ShowCommand) -> Result<ExitCode> {
    match what {
        ShowCommand::Check { show, report, overwrite, generation, vehicle } => {
            if let Some(r) = &report
                && r.exists()
                && !overwrite
            {
                return Err(aerodm::io::FileError::Exists { path: r.clone() }.into());
            }
            // The flags first: a mistyped limit is told before any file is read.
            let quad = vehicle.apply(Quadrotor::default())?;
            let c = check(&show, load(&show)?, quad, &generation)?;
            print(&c);
            if let Some(r) = &report {
                aerodm::io::write_json(r, &report_json(&c), overwrite)?;
            }
            Ok(if c.passed() { ExitCode::SUCCESS } else { ExitCode::from(2) })
        }
        ShowCommand::Export { show, out, writers, overwrite, force, generation, vehicle } => {
            let options = writers.options();
            let quad = vehicle.apply(Quadrotor::default())?;
            let loaded = load(&show)?;
            // Before any planning: existing files are not replaced unless asked.
            if !overwrite {
                let names: Vec<&str> = loaded.0.drones.iter().map(|d| d.name.as_str()).collect();
                let files = aerodm::show::export::files(&out, &aerodm::show::export::stems(&names));
                if let Some(p) = files.iter().find(|p| p.exists()) {
                    return Err(aerodm::io::FileError::Exists { path: p.clone() }.into());
                }
            }
            let c = check(&show, loaded, quad, &generation)?;
            print(&c);
            if !c.passed() && !force {
                eprintln!("{} not written: the show fails its check (pass --force to write it anyway)", out.display());
                return Ok(ExitCode::from(2));
            }
            let mut drones = Vec::new();
            for ((d, g), sd) in c.plan.drones.iter().zip(&c.gates).zip(&c.show.drones) {
                let Some((file, _)) = g else {
                    anyhow::bail!("{}: drone {:?} has no flight to export", show.display(), d.name);
                };
                drones.push(aerodm::show::export::DroneExport {
                    name: d.name.clone(),
                    colour: sd.colour,
                    file: file.clone(),
                });
            }
            let title = if c.show.name.is_empty() {
                format!("aerodm {}", env!("CARGO_PKG_VERSION"))
            } else {
                c.show.name.clone()
            };
            let w =
                aerodm::show::export::export_show(&drones, &title, c.plan.separation.limit, &out, &options, overwrite)?;
            for f in &w.files {
                eprintln!("→ {}", f.display());
            }
            for n in &w.notes {
                eprintln!("note: {n}");
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
