//! Part 3, maneuver fidelity in a routine, which is what a designer meets: routines of
//! collision-free random targets in the venues (the Table I targets), each primitive asking for
//! one of the five maneuvers in turn, generated as `aerodm generate` does (guided, batched,
//! checked, the kept sample chosen by target error, seam, classifier and clearance) at several
//! batch sizes; the share of kept samples the classifier names as asked, and the wall ride's
//! bank depth against the expert's.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::{Saved, provenance, quantile as q, table};
use crate::base::{Frame, make_frame};
use crate::diffusion::sampler::Model;
use crate::eval::collision::{TargetRule, targets};
use crate::flight::rotation::r6_to_matrix;
use crate::io::FileError;
use crate::maneuver::Library;
use crate::maneuver::classify::Classifier;
use crate::plan::generate::{Event, FrameChain, GenerateSettings, generate};
use crate::plot::{BoxGroup, Canvas, box_plot, colors};
use crate::routine::{Primitive, Routine, Start};
use crate::world::World;

/// One kept primitive.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Kept {
    /// The maneuver asked.
    pub asked: String,
    /// What the classifier names the kept sample.
    pub named: String,
    /// Its largest tilt from upright (deg).
    pub tilt_deg: f64,
    /// Its junction jumps ([`super::transition::jumps`]): position (m), attitude (rad).
    pub jump: [f32; 2],
    /// Distance of its end from the target (m).
    pub target_error: f64,
}

/// One routine at one batch size.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RoutineRun {
    /// Venue.
    pub venue: String,
    /// Samples per primitive.
    pub batch: usize,
    /// Seed of the targets and the samples.
    pub seed: u64,
    /// The primitives kept, in order.
    pub kept: Vec<Kept>,
    /// Why the routine stopped early, if it did (its kept primitives still count).
    pub failed: Option<String>,
    /// Wall time (s).
    pub seconds: f64,
}

/// The part's result.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct FidelityResult {
    /// Primitives per routine.
    pub primitives: usize,
    /// The routines done.
    pub runs: Vec<RoutineRun>,
}

/// The frames of primitive `i` of `t` with the history before it, relative to the history's last.
pub fn chain_frames(t: &FrameChain, i: usize) -> Vec<Frame> {
    let h = crate::dataset::HISTORY;
    let from = t.starts[i] - h;
    let to = t.starts.get(i + 1).copied().unwrap_or(t.pos.len());
    let o = t.pos[t.starts[i] - 1];
    (from..to).map(|j| make_frame(false, &(t.pos[j] - o), &r6_to_matrix(&t.r6[j]))).collect()
}

/// The routine of `n` Table I targets in `world` for `seed`, primitive `i` asking for maneuver
/// `(i + seed) mod 5`.
pub fn routine(world: &World, names: &[String], n: usize, seed: u64) -> Routine {
    let s = &world.scene.start;
    let tg = targets(world, Vector3::from(s.pos), s.yaw, n, &TargetRule::default(), seed);
    Routine {
        format: crate::routine::ROUTINE_FORMAT.to_string(),
        version: 1,
        name: format!("{} fidelity seed {seed}", world.scene.name),
        scene: world.scene.name.clone(),
        start: Start { pos: s.pos, yaw: s.yaw, delay: 0.0 },
        primitives: tg
            .iter()
            .enumerate()
            .map(|(i, t)| Primitive::new([t.x, t.y, t.z], &names[(i + seed as usize) % names.len()]))
            .collect(),
        seed,
        end: Default::default(),
        export: None,
    }
}

/// Generates one routine at batch `batch`, keeping what each primitive kept.
#[allow(clippy::too_many_arguments)]
pub fn run_routine(
    model: &Model,
    world: &World,
    library: &Library,
    classifier: &Classifier,
    n: usize,
    batch: usize,
    seed: u64,
    mut on_primitive: impl FnMut(usize),
) -> RoutineRun {
    let t0 = std::time::Instant::now();
    let r = routine(world, &model.file.actions, n, seed);
    let settings = GenerateSettings { batch, ..GenerateSettings::default() };
    let mut kept = Vec::new();
    let res = generate(model, world, &r, &settings, library, classifier, |e| {
        if let Event::Primitive { primitive, track, outcomes } = e {
            let f = chain_frames(track, primitive);
            let j = super::transition::jumps(&f, crate::dataset::HISTORY);
            let o = &outcomes[primitive];
            kept.push(Kept {
                asked: o.requested.clone(),
                named: o.classified.clone(),
                tilt_deg: classifier.features(&f).min_up.clamp(-1.0, 1.0).acos().to_degrees(),
                jump: [j[0] as f32, j[1] as f32],
                target_error: o.target_error,
            });
            on_primitive(primitive);
        }
        ControlFlow::Continue(())
    });
    RoutineRun {
        venue: world.scene.name.clone(),
        batch,
        seed,
        kept,
        failed: res.err().map(|e| e.to_string()),
        seconds: t0.elapsed().as_secs_f64(),
    }
}

/// Every kept primitive's junction jumps at batch `b`: (position, attitude).
pub fn jumps_at(r: &FidelityResult, b: usize) -> (Vec<f32>, Vec<f32>) {
    r.runs.iter().filter(|x| x.batch == b).flat_map(|x| x.kept.iter().map(|k| (k.jump[0], k.jump[1]))).unzip()
}

/// The report's section; writes `wall_ride_bank.png` into `dir`. `raw` is the largest tilt of
/// raw wall-ride samples (the maneuver given, no selection) and of the expert's held-out wall
/// rides, from part 2, where it ran.
pub fn render(
    s: &Saved<FidelityResult>,
    raw: Option<&[Vec<f64>; 2]>,
    order: &[String],
    dir: &Path,
) -> Result<String, FileError> {
    let r = &s.result;
    let mut out = "## 3. Maneuver fidelity in a routine\n\n".to_string();
    out += &provenance(&s.meta);
    let batches: Vec<usize> = {
        let mut b: Vec<usize> = r.runs.iter().map(|x| x.batch).collect();
        b.sort_unstable();
        b.dedup();
        b
    };
    let venues: Vec<String> = {
        let mut v: Vec<String> = Vec::new();
        for x in &r.runs {
            if !v.contains(&x.venue) {
                v.push(x.venue.clone());
            }
        }
        v
    };
    out += &format!(
        "\nRoutines of {} collision-free random targets (Table I's) in {}, primitive i asking for maneuver (i + seed) mod 5, generated as `aerodm generate` does at each batch size B: the share of the **kept** samples (after the coarse and precise checks and the selection) that the classifier names as asked.\n\n",
        r.primitives,
        venues.join(", ")
    );
    let mut rows = Vec::new();
    for &b in &batches {
        let runs: Vec<&RoutineRun> = r.runs.iter().filter(|x| x.batch == b).collect();
        let mut row = vec![format!("B = {b}"), runs.len().to_string()];
        let mut all = (0, 0);
        for name in order {
            let k: Vec<&Kept> = runs.iter().flat_map(|x| x.kept.iter()).filter(|k| &k.asked == name).collect();
            let right = k.iter().filter(|k| &k.named == name).count();
            all = (all.0 + right, all.1 + k.len());
            row.push(if k.is_empty() {
                "—".into()
            } else {
                format!("{:.0} % ({right}/{})", 100.0 * right as f64 / k.len() as f64, k.len())
            });
        }
        row.push(format!("{:.0} % ({}/{})", 100.0 * all.0 as f64 / all.1.max(1) as f64, all.0, all.1));
        let failed = runs.iter().filter(|x| x.failed.is_some()).count();
        let te: Vec<f64> = runs.iter().flat_map(|x| x.kept.iter().map(|k| k.target_error)).collect();
        row.push(format!("{:.3} m", q(&te, 0.5)));
        row.push(failed.to_string());
        rows.push(row);
    }
    let header: Vec<String> = ["batch", "routines"]
        .iter()
        .map(|s| s.to_string())
        .chain(order.iter().cloned())
        .chain(["all", "target error (median)", "stopped early"].iter().map(|s| s.to_string()))
        .collect();
    out += &table(&header.iter().map(String::as_str).collect::<Vec<_>>(), &rows);
    for x in r.runs.iter().filter(|x| x.failed.is_some()) {
        out += &format!(
            "\n- {} B = {} seed {}: stopped after {} primitive{}: {}",
            x.venue,
            x.batch,
            x.seed,
            x.kept.len(),
            if x.kept.len() == 1 { "" } else { "s" },
            x.failed.as_deref().unwrap_or("")
        );
    }
    let wall = "wall_ride";
    let kept_tilt: BTreeMap<usize, Vec<f64>> = batches
        .iter()
        .map(|&b| {
            (
                b,
                r.runs
                    .iter()
                    .filter(|x| x.batch == b)
                    .flat_map(|x| x.kept.iter())
                    .filter(|k| k.asked == wall)
                    .map(|k| k.tilt_deg)
                    .collect(),
            )
        })
        .collect();
    let mut rows = Vec::new();
    let mut groups_data: Vec<(String, Vec<f64>)> = Vec::new();
    if let Some([model_tilt, exp]) = raw {
        groups_data.push(("expert".into(), exp.clone()));
        groups_data.push(("model, raw".into(), model_tilt.clone()));
    }
    for (b, v) in &kept_tilt {
        groups_data.push((format!("kept, B={b}"), v.clone()));
    }
    for (l, v) in &groups_data {
        if v.is_empty() {
            rows.push(vec![l.clone(), "0".into(), "—".into(), "—".into(), "—".into()]);
            continue;
        }
        rows.push(vec![
            l.clone(),
            v.len().to_string(),
            format!("{:.1}°", q(v, 0.1)),
            format!("{:.1}°", q(v, 0.5)),
            format!("{:.0} %", 100.0 * v.iter().filter(|t| **t >= 65.0).count() as f64 / v.len().max(1) as f64),
        ]);
    }
    out += "\n\n**The wall ride's bank depth** (largest tilt from upright over the flight; the classifier asks for a bank past 65° held over horizontal travel, the design banks to ~71°, the most a level turn at the 30 m/s² thrust limit allows):\n\n";
    out += &table(&["wall rides", "n", "10th percentile", "median", "≥ 65°"], &rows);
    let mut cv = Canvas::new(800, 420);
    let groups: Vec<BoxGroup<'_>> = groups_data
        .iter()
        .enumerate()
        .map(|(i, (l, v))| BoxGroup { label: l, values: v, color: colors::SERIES[i % colors::SERIES.len()] })
        .collect();
    box_plot(
        &mut cv,
        (0, 0, 800, 420),
        "Wall ride: largest tilt (deg)",
        "deg",
        &groups,
        false,
        &[(65.0, "classifier 65 deg"), (70.9, "level at thrust limit")],
    );
    cv.save(&dir.join("wall_ride_bank.png"))?;
    out += "\n![Wall ride bank depth](wall_ride_bank.png)\n\n";
    let said: Vec<String> = groups_data
        .iter()
        .filter(|(_, v)| !v.is_empty())
        .map(|(l, v)| format!("{l} {:.1}° ({:.1}°)", q(v, 0.5), q(v, 0.1)))
        .collect();
    if !said.is_empty() {
        out += &format!(
            "*What it shows.* The largest bank of each wall ride, median (10th percentile): {}; the lines are the classifier's 65° and the 70.9° of a level turn at the thrust limit.\n\n",
            said.join(", ")
        );
    }
    Ok(out)
}
