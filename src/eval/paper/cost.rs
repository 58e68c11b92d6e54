//! Part 7, cost: the time of each stage for one primitive (sampling, the guidance's share,
//! the coarse and the precise collision checks) at each batch size, and how generation and
//! post-processing grow with the number of primitives.

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Saved, provenance, table};
use crate::corridor::CorridorBuilder;
use crate::diffusion::guidance::GuidanceConfig;
use crate::diffusion::sampler::{Model, SampleError};
use crate::eval::collision::{TargetRule, targets};
use crate::flight::Quadrotor;
use crate::io::FileError;
use crate::maneuver::Library;
use crate::maneuver::classify::Classifier;
use crate::plan::generate::{
    Ask, Event, FrameChain, GenerateError, GenerateSettings, Generated, Venue, generate, step,
};
use crate::plan::{LabeledFrames, PostProcessor, PostSettings};
use crate::plot::{Canvas, Series, colors, line_chart};
use crate::world::World;

/// One batch size's stage times for one primitive (s).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BatchCost {
    /// Samples.
    pub batch: usize,
    /// Sampling without guidance.
    pub sample: f64,
    /// Sampling with the cost guidance.
    pub guided: f64,
    /// The coarse check of every sample (the field, in parallel as `generate` runs it).
    pub coarse: f64,
    /// The precise check of every sample (exact geometry, swept; `generate` runs it only until
    /// one passes, so this is its worst case).
    pub precise: f64,
}

/// The part's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CostResult {
    /// Venue.
    pub venue: String,
    /// The CPU and the threads used.
    pub machine: String,
    /// Per batch size.
    pub batches: Vec<BatchCost>,
    /// Batch of the routine below.
    pub routine_batch: usize,
    /// Generation time (s) after each primitive of a routine.
    pub cumulative: Vec<f64>,
    /// Post-processing of the routine's first `k` primitives: `(k, seconds, passed)`.
    pub post: Vec<(usize, f64, bool)>,
}

/// The CPU's model name (Linux) and rayon's threads.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    format!("{cpu}, {} threads", rayon::current_num_threads())
}

/// Runs of each timed stage; the least is kept.
pub const REPEATS: usize = 3;

/// Times the stages of the first Table I primitive of `world` at each batch size (the least of
/// [`REPEATS`] runs of each).
pub fn batches(
    model: &Model,
    world: &World,
    sizes: &[usize],
    seed: u64,
    mut on: impl FnMut(usize),
) -> Result<Vec<BatchCost>, SampleError> {
    let venue = Venue::new(world).map_err(|e| SampleError::Request(e.to_string()))?;
    let s = &world.scene.start;
    let tg = targets(world, Vector3::from(s.pos), s.yaw, 1, &TargetRule::default(), seed);
    let target = tg.first().copied().unwrap_or_else(|| Vector3::from(s.pos) + Vector3::new(4.0, 0.0, 0.0));
    let track = FrameChain::hover(Vector3::from(s.pos), s.yaw);
    let guidance = GuidanceConfig::default();
    let ask = Ask { target, action: None, time: 0.0 };
    let mut out = Vec::new();
    for &b in sizes {
        let copies = vec![&track; b];
        // The least of three runs of each: the machine is shared, and what a run can take
        // is the least it took.
        let mut sample = f64::INFINITY;
        let mut guided = f64::INFINITY;
        let mut frames = Vec::new();
        for _ in 0..REPEATS {
            let t = Instant::now();
            step(model, &venue, &copies, ask, None, seed, |_, _| ControlFlow::Continue(()))?;
            sample = sample.min(t.elapsed().as_secs_f64());
            let t = Instant::now();
            frames = step(model, &venue, &copies, ask, Some(&guidance), seed, |_, _| ControlFlow::Continue(()))?;
            guided = guided.min(t.elapsed().as_secs_f64());
        }
        let o = track.origin();
        let t = Instant::now();
        let free = frames.par_iter().filter(|f| !venue.coarse_collides(&o, f)).count();
        let coarse = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let clear = frames
            .par_iter()
            .filter(|f| {
                let mut c = track.clone();
                c.push(f);
                world.check_frames(&c.timed(track.pos.len() - 1), venue.radius).collision.is_none()
            })
            .count();
        let precise = t.elapsed().as_secs_f64();
        std::hint::black_box((free, clear));
        out.push(BatchCost { batch: b, sample, guided, coarse, precise });
        on(b);
    }
    Ok(out)
}

/// A routine of `n` primitives at batch `batch` timed primitive by primitive, then the
/// post-processing of its first `k` primitives for each `k` of `ks`.
#[allow(clippy::too_many_arguments)]
pub fn growth(
    model: &Model,
    world: &World,
    library: &Library,
    classifier: &Classifier,
    n: usize,
    batch: usize,
    ks: &[usize],
    seed: u64,
) -> Result<(Vec<f64>, Vec<(usize, f64, bool)>), GenerateError> {
    let r = super::fidelity::routine(world, &model.file.actions, n, seed);
    let settings = GenerateSettings { batch, ..GenerateSettings::default() };
    let t0 = Instant::now();
    let mut cumulative = Vec::new();
    let g = generate(model, world, &r, &settings, library, classifier, |e| {
        if let Event::Primitive { .. } = e {
            cumulative.push(t0.elapsed().as_secs_f64());
        }
        ControlFlow::Continue(())
    })?;
    let post = PostSettings::default();
    let corridors = CorridorBuilder::new(world, post.corridor);
    let pp = PostProcessor::new(&corridors, Quadrotor::default(), post);
    let mut out = Vec::new();
    for &k in ks.iter().filter(|&&k| k >= 1 && k <= g.outcomes.len()) {
        let mut part = Generated::new(g.track.first(k), g.outcomes[..k].to_vec(), &world.scene.name, r.seed);
        part.frames.start = g.frames.start;
        part.frames.hover = true;
        let frames = LabeledFrames::from_file(&part.frames, &world.scene.name)
            .map_err(|e| GenerateError::Invalid { field: "frames".into(), message: e.to_string() })?;
        let t = Instant::now();
        let passed = pp.run(&frames).map(|p| p.report.passed).unwrap_or(false);
        out.push((k, t.elapsed().as_secs_f64(), passed));
    }
    Ok((cumulative, out))
}

/// The report's section; writes `cost.png` into `dir`.
pub fn render(s: &Saved<CostResult>, dir: &Path) -> Result<String, FileError> {
    let r = &s.result;
    let mut out = "## 7. Cost\n\n".to_string();
    out += &provenance(&s.meta);
    out += &format!(
        "\nOn {} ({}; sampling and guidance: the least of {} runs each). One primitive from the start hover to the first Table I target:\n\n",
        r.machine, r.venue, REPEATS
    );
    out += &table(
        &[
            "B",
            "sampling (s)",
            "with guidance (s)",
            "guidance's share",
            "coarse check (ms)",
            "precise check, all samples (ms)",
            "per sample, guided (ms)",
        ],
        &r.batches
            .iter()
            .map(|b| {
                vec![
                    b.batch.to_string(),
                    format!("{:.2}", b.sample),
                    format!("{:.2}", b.guided),
                    format!("{:.0} %", 100.0 * (b.guided - b.sample) / b.guided.max(1e-9)),
                    format!("{:.2}", 1e3 * b.coarse),
                    format!("{:.2}", 1e3 * b.precise),
                    format!("{:.1}", 1e3 * b.guided / b.batch as f64),
                ]
            })
            .collect::<Vec<_>>(),
    );
    let per = |i: usize| if i == 0 { r.cumulative[0] } else { r.cumulative[i] - r.cumulative[i - 1] };
    if !r.cumulative.is_empty() {
        out += &format!(
            "\nA {}-primitive routine at B = {} (`aerodm generate`'s default): {:.1} s in all, {:.1}–{:.1} s per primitive (linear in the number of primitives: each is sampled once from the last one's end).\n",
            r.cumulative.len(),
            r.routine_batch,
            r.cumulative.last().copied().unwrap_or(0.0),
            (0..r.cumulative.len()).map(per).fold(f64::INFINITY, f64::min),
            (0..r.cumulative.len()).map(per).fold(0.0, f64::max)
        );
    }
    out += "\nPost-processing the routine's first k primitives:\n\n";
    out += &table(
        &["k", "seconds", "per primitive", "passed"],
        &r.post
            .iter()
            .map(|(k, s, p)| {
                vec![
                    k.to_string(),
                    format!("{s:.2}"),
                    format!("{:.2}", s / *k as f64),
                    if *p { "yes".into() } else { "no".into() },
                ]
            })
            .collect::<Vec<_>>(),
    );
    let mut cv = Canvas::new(1100, 420);
    let pts = |f: &dyn Fn(&BatchCost) -> f64| -> Vec<(f64, f64)> {
        r.batches.iter().map(|b| (b.batch as f64, f(b))).collect()
    };
    let (a, b, c, d) = (pts(&|b| b.sample), pts(&|b| b.guided), pts(&|b| b.coarse), pts(&|b| b.precise));
    line_chart(
        &mut cv,
        (0, 0, 550, 420),
        "One primitive: seconds by batch size",
        "B (samples)",
        &[
            Series { label: "sampling", points: &a, color: colors::SERIES[0] },
            Series { label: "with guidance", points: &b, color: colors::SERIES[1] },
            Series { label: "coarse check", points: &c, color: colors::SERIES[2] },
            Series { label: "precise check", points: &d, color: colors::SERIES[3] },
        ],
        true,
    );
    let g: Vec<(f64, f64)> = r.cumulative.iter().enumerate().map(|(i, t)| ((i + 1) as f64, *t)).collect();
    let p: Vec<(f64, f64)> = r.post.iter().map(|(k, s, _)| (*k as f64, *s)).collect();
    line_chart(
        &mut cv,
        (550, 0, 550, 420),
        "Seconds by routine length",
        "primitives (N_aero)",
        &[
            Series { label: "generation (cumulative)", points: &g, color: colors::SERIES[0] },
            Series { label: "post-processing", points: &p, color: colors::SERIES[1] },
        ],
        false,
    );
    cv.save(&dir.join("cost.png"))?;
    out += "\n![Cost by batch size and routine length](cost.png)\n\n";
    if let (Some(lo), Some(hi)) = (r.batches.first(), r.batches.last()) {
        let share = |b: &BatchCost| 100.0 * (b.guided - b.sample) / b.guided.max(1e-9);
        out += &format!(
            "*What it shows.* Left (log scale): one primitive's sampling takes {:.2} s at B = {} and {:.2} s at B = {} ({:.1}× for {:.0}× the samples, {:.0}–{:.0} ms per sample: the network's passes, which grow with the batch, are nearly all of it), guidance adds {:.0}–{:.0} %, and the checks of every sample stay under {:.0} ms (the field's coarse check of every frame; the exact one culls what is far from every obstacle). Right: generation grows linearly with the routine's length{}.\n\n",
            lo.guided,
            lo.batch,
            hi.guided,
            hi.batch,
            hi.guided / lo.guided.max(1e-9),
            hi.batch as f64 / lo.batch.max(1) as f64,
            r.batches.iter().map(|b| 1e3 * b.guided / b.batch as f64).fold(f64::INFINITY, f64::min),
            r.batches.iter().map(|b| 1e3 * b.guided / b.batch as f64).fold(0.0, f64::max),
            r.batches.iter().map(share).fold(f64::INFINITY, f64::min),
            r.batches.iter().map(share).fold(f64::NEG_INFINITY, f64::max),
            (1e3 * r.batches.iter().map(|b| b.coarse + b.precise).fold(0.0, f64::max)).ceil(),
            match (r.post.first(), r.post.last()) {
                (Some(a), Some(b)) =>
                    format!(", post-processing from {:.2} s for {} primitive to {:.2} s for {}", a.1, a.0, b.1, b.0),
                _ => String::new(),
            }
        );
    }
    Ok(out)
}
