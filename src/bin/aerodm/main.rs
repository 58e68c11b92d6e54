//! The `aerodm` command line: every stage of the pipeline, headless, JSON in and JSON out. One
//! module per subcommand; this file only parses and dispatches.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bench;
mod dataset;
#[cfg(feature = "editor")]
mod editor;
mod eval;
mod eval_model;
mod eval_paper;
mod export;
mod export_model;
mod generate;
mod grow_model;
mod optimize;
mod plan;
mod postprocess;
mod sample;
mod sampler;
mod scene;
mod show;
mod simulate;
mod train;
mod vehicle;

#[derive(Parser)]
#[command(
    name = "aerodm",
    version,
    about = "Aerobatic quadrotor routines: diffusion-proposed maneuvers made flyable by trajectory optimization"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Optimize a problem file into a flyable trajectory (spatial-temporal MINCO, hierarchical).
    Optimize(optimize::OptimizeArgs),
    /// Venues: generate, import, inspect, plot, check a trajectory against one.
    Scene {
        #[command(subcommand)]
        what: scene::SceneCommand,
    },
    /// Export a trajectory file for another tool: full-state CSV, Crazyflie polynomial CSV,
    /// Skybrush `.skyc`, or aerodm JSON.
    Export(export::ExportArgs),
    /// The expert dataset: generate, summarize, plot.
    Dataset {
        #[command(subcommand)]
        what: dataset::DatasetCommand,
    },
    /// Train (or resume) the denoiser on a dataset.
    Train(train::TrainArgs),
    /// Write a model directory (EMA weights + config.json) from a training run.
    ExportModel(export_model::ExportModelArgs),
    /// Write a deeper or twice as wide copy of a model (the same function: new blocks start as
    /// identities, widened units as twins) to warm-start a larger network with `aerodm train --init`.
    GrowModel(grow_model::GrowModelArgs),
    /// Sample primitives from a trained model.
    Sample(sample::SampleArgs),
    /// Measure a trained model's quality bars on the held-out data.
    EvalModel(eval_model::EvalModelArgs),
    /// Generate a routine's primitives with the model: batched, guided, collision-checked
    /// sampling, chained by their histories, into frames for `aerodm postprocess`.
    Generate(generate::GenerateArgs),
    /// Post-process frames (key frames, FIRI corridor, hierarchical MINCO) into a checked,
    /// flyable trajectory and a feasibility report.
    Postprocess(postprocess::PostprocessArgs),
    /// Fly a trajectory in simulation (rigid body, SE(3) controller): tracking errors, thrust
    /// and body rates over time.
    Simulate(simulate::SimulateArgs),
    /// Open the editor (the default with no command): a routine file, or a new routine in a venue.
    #[cfg(feature = "editor")]
    Edit(editor::EditArgs),
    /// Render the editor for a routine offscreen into a PNG (viewport and panels), with no
    /// window: for snapshot tests and documentation.
    #[cfg(feature = "editor")]
    Render(editor::RenderArgs),
    /// Plan a routine without the model: each primitive laid out from its target and maneuver
    /// and optimized, the chained frames post-processed into one checked trajectory.
    Plan(plan::PlanArgs),
    /// Several drones in one show: check it (every flight, the separation of every pair) and
    /// export it (one `.skyc` with every drone, CSVs per drone).
    Show {
        #[command(subcommand)]
        what: show::ShowCommand,
    },
    /// The experiments: reports in Markdown.
    Eval {
        #[command(subcommand)]
        what: eval::EvalCommand,
    },
    /// Measure speed; prints JSON.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

fn run() -> Result<ExitCode> {
    let Some(command) = Cli::parse().command else {
        #[cfg(feature = "editor")]
        return editor::edit(&editor::EditArgs::default());
        #[cfg(not(feature = "editor"))]
        anyhow::bail!(
            "this build has no editor (built without the `editor` feature); see `aerodm --help` for the commands"
        );
    };
    let done = |r: Result<()>| r.map(|_| ExitCode::SUCCESS);
    match command {
        #[cfg(feature = "editor")]
        Command::Edit(args) => editor::edit(&args),
        #[cfg(feature = "editor")]
        Command::Render(args) => editor::render(&args),
        Command::Optimize(args) => optimize::run(&args),
        Command::Scene { what } => scene::run(what),
        Command::Export(args) => export::run(&args),
        Command::Dataset { what } => dataset::run(what),
        Command::Train(args) => done(train::run(&args)),
        Command::ExportModel(args) => done(export_model::run(&args)),
        Command::GrowModel(args) => done(grow_model::run(&args)),
        Command::Sample(args) => done(sample::run(&args)),
        Command::EvalModel(args) => done(eval_model::run(&args)),
        Command::Generate(args) => generate::run(&args),
        Command::Postprocess(args) => postprocess::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Plan(args) => plan::run(&args),
        Command::Show { what } => show::run(what),
        Command::Eval { what } => eval::run(&what),
        Command::Bench { what } => bench::run(what),
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", message(&e));
            ExitCode::FAILURE
        }
    }
}

/// Loads a venue (its scene file and meshes) and says on stderr what its loader warned of (an
/// open mesh that has no inside, an obstacle left out).
pub fn load_world(path: &std::path::Path) -> Result<aerodm::world::World> {
    let world = aerodm::world::World::load(path)?;
    for w in &world.warnings {
        eprintln!("warning: {w}");
    }
    Ok(world)
}

/// The error and its causes, each cause once: a cause whose text the message already holds
/// (the file errors say their cause themselves) is not repeated.
fn message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out += ": ";
            }
            out += &text;
        }
    }
    out
}
