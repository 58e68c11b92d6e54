//! `aerodm dataset …`: generate the expert dataset, summarize it, plot it.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

use aerodm::dataset::expert::{GenerateConfig, generate};
use aerodm::dataset::manifest::{Dataset, stats};
use aerodm::io::write_json;
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Generate (or resume) the expert dataset: every grid target × maneuver, optimized,
    /// post-checked, sliced into primitives and rotated ×4. Parallel on all cores.
    Generate {
        /// Output directory (created; an interrupted run in it is resumed).
        #[arg(long)]
        out: PathBuf,
        /// Dataset seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Use only this many grid targets, spread evenly (a small sample).
        #[arg(long)]
        limit: Option<usize>,
        /// Designs that must pass per target and maneuver (at most three times as many are
        /// tried).
        #[arg(long)]
        variants: Option<usize>,
        /// Primitives cut from each trajectory (before the ×4 rotation).
        #[arg(long)]
        windows: Option<usize>,
        /// Maneuver library directory (default: the shipped assets/maneuvers).
        #[arg(long, value_name = "DIR")]
        maneuvers: Option<PathBuf>,
    },
    /// Counts per maneuver, optimizer success, length histogram, extremes against the limits,
    /// classifier confusion matrix (JSON).
    Stats {
        /// Dataset directory.
        dir: PathBuf,
        /// Also write the JSON here.
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Library whose classifier signatures to use (default: the shipped one).
        #[arg(long, value_name = "DIR")]
        maneuvers: Option<PathBuf>,
    },
    /// PNG figures: each maneuver's examples in 3-D with body axes, length histograms.
    Plot {
        /// Dataset directory.
        dir: PathBuf,
        /// Output directory.
        #[arg(short, long, default_value = "reports/dataset")]
        output: PathBuf,
        /// Library whose classifier signatures to use (default: the shipped one).
        #[arg(long, value_name = "DIR")]
        maneuvers: Option<PathBuf>,
    },
    /// Lay out one demonstration as the generator would (a problem file for `aerodm optimize`).
    Design {
        /// Maneuver name.
        maneuver: String,
        /// Target (design frame: start at the origin heading +x), `x,y,z` in metres.
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        target: Vec<f64>,
        /// Seed of the random layout.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Where to write the problem.
        #[arg(short, long)]
        output: PathBuf,
        /// Maneuver library directory (default: the shipped assets/maneuvers).
        #[arg(long, value_name = "DIR")]
        maneuvers: Option<PathBuf>,
        /// Also optimize it as the generator does and draw its primitives into this PNG.
        #[arg(long, value_name = "PNG")]
        plot: Option<PathBuf>,
        /// Weight of the total time in the optimizer (default: the optimizer's).
        #[arg(long)]
        weight_time: Option<f64>,
        /// Keep the flight within this many metres above and below its waypoints.
        #[arg(long)]
        vertical_room: Option<f64>,
    },
    /// The classifier's features of primitives, one JSON object per line (for calibrating a
    /// new maneuver's signature).
    Features {
        /// Dataset directory.
        dir: PathBuf,
        /// Only this maneuver (or `transit`).
        #[arg(long)]
        maneuver: Option<String>,
        /// Only primitives the classifier gets wrong.
        #[arg(long)]
        wrong: bool,
        /// At most this many lines.
        #[arg(long, default_value_t = 50)]
        count: usize,
        /// Library whose classifier signatures to use (default: the shipped one).
        #[arg(long, value_name = "DIR")]
        maneuvers: Option<PathBuf>,
    },
}

fn library(dir: &Option<PathBuf>) -> Result<Library> {
    Ok(match dir {
        Some(d) => Library::load(d)?,
        None => Library::builtin()?,
    })
}

pub fn run(what: DatasetCommand) -> Result<ExitCode> {
    match what {
        DatasetCommand::Generate { out, seed, limit, variants, windows, maneuvers } => {
            let lib = library(&maneuvers)?;
            let mut cfg = GenerateConfig::new(seed, &lib);
            cfg.limit = limit;
            if let Some(v) = variants {
                cfg.variants = v;
                cfg.max_attempts = 3 * v;
            }
            if let Some(w) = windows {
                cfg.windows = w;
            }
            if limit == Some(0) || cfg.variants == 0 || cfg.windows == 0 {
                bail!("--limit, --variants and --windows: expected at least 1");
            }
            let m = generate(&out, &cfg)?;
            eprintln!(
                "{}: {} primitives ({} train / {} validation) + {} transit negatives, {:.0} s of generation, {:.0} primitives/s",
                out.display(),
                m.primitives,
                m.split.train,
                m.split.validation,
                m.transit_primitives,
                m.generation_seconds,
                m.primitives_per_second
            );
            Ok(ExitCode::SUCCESS)
        }
        DatasetCommand::Stats { dir, output, maneuvers } => {
            let ds = Dataset::open(&dir)?;
            let classifier = Classifier::new(&library(&maneuvers)?);
            let s = stats(&ds, &classifier);
            if let Some(o) = &output {
                write_json(o, &s, true)?;
            }
            println!("{}", serde_json::to_string_pretty(&s).context("serializing the statistics")?);
            Ok(ExitCode::SUCCESS)
        }
        DatasetCommand::Design { maneuver, target, seed, output, maneuvers, plot, weight_time, vertical_room } => {
            aerodm::io::distinct_outputs(&[("--output", Some(&output)), ("--plot", plot.as_deref())])
                .map_err(anyhow::Error::msg)?;
            use rand::SeedableRng;
            let lib = library(&maneuvers)?;
            let m = lib.get(&maneuver)?;
            if target.len() != 3 || target.iter().any(|v| !v.is_finite()) {
                bail!("--target: expected three finite numbers x,y,z");
            }
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let rules = aerodm::maneuver::design::DesignRules { vertical_room, ..Default::default() };
            let d = aerodm::maneuver::design::design(
                m,
                nalgebra::Vector3::new(target[0], target[1], target[2]),
                &rules,
                &Default::default(),
                &mut rng,
            );
            write_json(&output, &d.problem, true)?;
            eprintln!("{}: {}", output.display(), d.problem.description.as_deref().unwrap_or(""));
            if let Some(png) = plot {
                let mut cfg = GenerateConfig::new(seed, &lib);
                if let Some(w) = weight_time {
                    cfg.settings.weight_time = w;
                }
                let demo = aerodm::dataset::expert::demonstrate(&d, m.id, &m.name, 0, 0, &cfg, &mut rng);
                let classifier = Classifier::new(&lib);
                eprintln!(
                    "passed: {} {:?}, {:.2} s flight, {} primitives, classified: {:?}",
                    demo.record.passed,
                    demo.record.failed,
                    demo.record.duration,
                    demo.primitives.len(),
                    demo.primitives
                        .iter()
                        .map(|p| classifier.classify(&p.flown_frames()).to_string())
                        .collect::<Vec<_>>()
                );
                if let Some(p) = demo.primitives.first() {
                    eprintln!(
                        "features of the first: {}",
                        serde_json::to_string(&classifier.features(&p.flown_frames()))?
                    );
                }
                let n = demo.primitives.len().min(3);
                let mut cv = aerodm::plot::Canvas::new(520 * n.max(1) as u32, 440);
                for (i, p) in demo.primitives.iter().take(n).enumerate() {
                    let title = format!("{} frames, classified: {}", p.length, classifier.classify(&p.flown_frames()));
                    aerodm::dataset::figures::draw_primitive(
                        &mut cv,
                        (520.0 * i as f64, 0.0, 520.0, 440.0),
                        p,
                        &title,
                        3,
                    );
                }
                cv.save(&png)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        DatasetCommand::Plot { dir, output, maneuvers } => {
            let ds = Dataset::open(&dir)?;
            let classifier = Classifier::new(&library(&maneuvers)?);
            for p in aerodm::dataset::figures::plot(&ds, &classifier, &output)? {
                println!("{}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        DatasetCommand::Features { dir, maneuver, wrong, count, maneuvers } => {
            let ds = Dataset::open(&dir)?;
            let lib = library(&maneuvers)?;
            let classifier = Classifier::new(&lib);
            let want = match maneuver.as_deref() {
                None => None,
                Some("transit") => Some(aerodm::dataset::NO_ACTION),
                Some(n) => Some(lib.get(n)?.id),
            };
            let r = &ds.records;
            let mut shown = 0;
            for i in 0..r.len() {
                if shown >= count {
                    break;
                }
                if want.is_some_and(|a| a != r.action[i]) {
                    continue;
                }
                let p = r.get(i);
                let truth = if p.action == aerodm::dataset::NO_ACTION {
                    "none".to_string()
                } else {
                    lib.maneuvers[p.action as usize].name.clone()
                };
                let got = classifier.classify(&p.flown_frames()).to_string();
                if wrong && got == truth {
                    continue;
                }
                let f = classifier.features(&p.flown_frames());
                println!(
                    "{}",
                    serde_json::json!({ "record": i, "trajectory": r.trajectory[i], "truth": truth, "classified": got, "features": f })
                );
                shown += 1;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
