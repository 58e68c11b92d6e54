//! Part 1, target conditioning (the paper's box plots): primitives sampled for random targets
//! in the paper's four regions, and the distance of each one's last real frame from its target.
//!
//! The regions are the paper's, relative to the primitive's start in the frame of the heading
//! it arrives with ([`super::history_heading`]: the training grid's design frame, which the
//! dataset turns by 0°, 90°, 180° and 270°). Each target takes the history and maneuver of one
//! held-out (validation) primitive, ten targets per maneuver, and draws `per` samples.
//! UncondS asks the IDS targets' conditions with the target left out.

use std::ops::ControlFlow;
use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Saved, history_heading, provenance, quantile as q, table, turn, verdict};
use crate::base::{frame_pos, stats};
use crate::dataset::Primitive;
use crate::diffusion::sampler::{Conditions, Model, SampleError, truncate};
use crate::io::FileError;
use crate::plot::{BoxGroup, Canvas, box_plot, colors};

/// A region of targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// The paper's name.
    pub name: String,
    /// Lower corner (m, heading frame).
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
    /// Whether the model is given the target (UncondS: not).
    pub target_given: bool,
    /// Which draw of targets (UncondS draws the IDS targets again).
    pub draw: u64,
}

/// The paper's regions: IDS `[0, 8] × [−6, 6] × [−1, 1]` (the training grid), N-OODS
/// `[9, 12] × [−9, 9] × [−1, 1]`, F-OODS `[12, 16] × [−12, 12] × [−1, 1]`, and UncondS (the IDS
/// targets, not given).
pub fn regions() -> Vec<Region> {
    let r = |name: &str, min: [f64; 3], max: [f64; 3], target_given: bool, draw: u64| Region {
        name: name.to_string(),
        min,
        max,
        target_given,
        draw,
    };
    vec![
        r("IDS", [0.0, -6.0, -1.0], [8.0, 6.0, 1.0], true, 0),
        r("N-OODS", [9.0, -9.0, -1.0], [12.0, 9.0, 1.0], true, 1),
        r("F-OODS", [12.0, -12.0, -1.0], [16.0, 12.0, 1.0], true, 2),
        r("UncondS", [0.0, -6.0, -1.0], [8.0, 6.0, 1.0], false, 0),
    ]
}

/// What one region measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RegionResult {
    /// The region.
    pub region: Region,
    /// Each target (m, heading frame).
    pub targets: Vec<[f64; 3]>,
    /// Each target's maneuver (the held-out primitive's whose history it takes).
    pub maneuvers: Vec<String>,
    /// Terminal error (m) of every sample, `per` per target in target order (rounded to 0.1 mm).
    pub errors: Vec<f32>,
    /// Wall time (s).
    pub seconds: f64,
}

/// How far the held-out primitives themselves reach, in the same frame: what "in
/// distribution" is for the model's conditions.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Reach {
    /// Held-out primitives looked at.
    pub n: usize,
    /// Share of their targets inside IDS.
    pub inside_ids: f64,
    /// Share inside N-OODS, F-OODS.
    pub inside_oods: [f64; 2],
    /// Median and 90th percentile of the target's distance (m).
    pub distance: [f64; 2],
}

/// The part's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TargetResult {
    /// Targets per region.
    pub targets: usize,
    /// Samples per target.
    pub per: usize,
    /// Seed.
    pub seed: u64,
    /// The regions done, in [`regions`] order.
    pub regions: Vec<RegionResult>,
    /// The held-out primitives' own reach.
    pub reach: Reach,
}

fn inside(t: &Vector3<f64>, r: &Region) -> bool {
    (0..3).all(|k| t[k] >= r.min[k] && t[k] <= r.max[k])
}

/// The held-out primitives' targets in their heading frames: how many fall in each region.
pub fn reach(prims: &[Primitive]) -> Reach {
    let rs = regions();
    let local: Vec<Vector3<f64>> = prims
        .iter()
        .map(|p| {
            let t = Vector3::new(p.target[0] as f64, p.target[1] as f64, p.target[2] as f64);
            turn(-history_heading(&p.history), t)
        })
        .collect();
    let share = |r: &Region| local.iter().filter(|t| inside(t, r)).count() as f64 / local.len().max(1) as f64;
    let d = stats(local.iter().map(|t| t.norm()).collect());
    Reach {
        n: local.len(),
        inside_ids: share(&rs[0]),
        inside_oods: [share(&rs[1]), share(&rs[2])],
        distance: [d.median, d.p90],
    }
}

/// Samples `per` primitives for each of `n` targets drawn uniformly in `region`, target `i`
/// with the history and maneuver of `prims[i % prims.len()]`; `on_target(i)` after each.
#[allow(clippy::too_many_arguments)]
pub fn run_region(
    model: &Model,
    prims: &[Primitive],
    region: &Region,
    n: usize,
    per: usize,
    seed: u64,
    mut on_target: impl FnMut(usize),
) -> Result<RegionResult, SampleError> {
    let t0 = std::time::Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(region.draw));
    let (mut targets, mut maneuvers, mut errors) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let p = &prims[i % prims.len()];
        let local: [f64; 3] = std::array::from_fn(|k| rng.random_range(region.min[k]..=region.max[k]));
        let world = turn(history_heading(&p.history), Vector3::from(local));
        let t = [world.x as f32, world.y as f32, world.z as f32];
        let c = Conditions { history: p.history, target: region.target_given.then_some(t), action: Some(p.action) };
        let samples = model.sample_each(
            &vec![c; per],
            seed.wrapping_add(7919 * (i as u64 + 1)).wrapping_add(region.draw << 32),
            |_, _| ControlFlow::Continue(()),
        )?;
        for s in &samples {
            let last = frame_pos(truncate(s).last().unwrap_or(&s[0]));
            errors.push(((last - world).norm() * 1e4).round() as f32 / 1e4);
        }
        targets.push(local);
        maneuvers.push(model.file.actions.get(p.action as usize).cloned().unwrap_or_default());
        on_target(i);
    }
    Ok(RegionResult { region: region.clone(), targets, maneuvers, errors, seconds: t0.elapsed().as_secs_f64() })
}

/// The bar of a region (the reading of the paper's box plots): IDS median ≤ 0.25 m,
/// N-OODS ≤ 0.6 m, F-OODS reported, UncondS clearly worse (median ≥ 5× IDS's).
fn bar(name: &str, median: f64, ids_median: f64) -> (String, Option<bool>) {
    match name {
        "IDS" => ("median ≤ 0.25 m".into(), Some(median <= 0.25)),
        "N-OODS" => ("median ≤ 0.6 m".into(), Some(median <= 0.6)),
        "UncondS" => ("clearly worse than IDS (median ≥ 5×)".into(), Some(median >= 5.0 * ids_median)),
        _ => ("reported (the paper: degrades)".into(), None),
    }
}

/// The report's section; writes `target_conditioning.png` into `dir`.
pub fn render(s: &Saved<TargetResult>, dir: &Path) -> Result<String, FileError> {
    let r = &s.result;
    let errs: Vec<Vec<f64>> = r.regions.iter().map(|g| g.errors.iter().map(|e| *e as f64).collect()).collect();
    let ids_median = errs.first().map_or(f64::NAN, |e| q(e, 0.5));
    let mut out = "## 1. Target conditioning\n\n".to_string();
    out += &provenance(&s.meta);
    out += &format!(
        "\n{} targets per region, {} samples each, drawn uniformly in the paper's regions (m, relative to the primitive's start, x along the heading it arrives with); each target takes the history and maneuver of one held-out primitive (10 per maneuver). The error is the distance of the last real frame (by the model's end flag) from the target. The paper shows these as box plots without numbers; the bars are the issue's reading of them.\n\n",
        r.targets, r.per
    );
    let mut rows = Vec::new();
    for (g, e) in r.regions.iter().zip(&errs) {
        let m = q(e, 0.5);
        let (b, ok) = bar(&g.region.name, m, ids_median);
        rows.push(vec![
            format!("**{}**", g.region.name),
            format!(
                "[{}, {}] × [{}, {}] × [{}, {}]{}",
                g.region.min[0],
                g.region.max[0],
                g.region.min[1],
                g.region.max[1],
                g.region.min[2],
                g.region.max[2],
                if g.region.target_given { "" } else { ", not given" }
            ),
            e.len().to_string(),
            format!("{:.3}", q(e, 0.25)),
            format!("**{m:.3}**"),
            format!("{:.3}", q(e, 0.75)),
            format!("{:.3}", q(e, 0.9)),
            format!("{:.2}", e.iter().copied().fold(0.0, f64::max)),
            b,
            ok.map_or("—".to_string(), |o| verdict(o).to_string()),
        ]);
    }
    out += &table(
        &["region", "targets (m)", "samples", "p25 (m)", "median (m)", "p75 (m)", "p90 (m)", "max (m)", "bar", ""],
        &rows,
    );
    // Per maneuver: where a region's error comes from.
    let names: Vec<String> = {
        let mut n: Vec<String> = r.regions.iter().flat_map(|g| g.maneuvers.clone()).collect();
        n.dedup();
        let mut seen = Vec::new();
        for x in n {
            if !seen.contains(&x) {
                seen.push(x);
            }
        }
        seen
    };
    let mut rows = Vec::new();
    for name in &names {
        let mut row = vec![name.clone()];
        for g in &r.regions {
            let v: Vec<f64> = g
                .maneuvers
                .iter()
                .enumerate()
                .filter(|(_, m)| *m == name)
                .flat_map(|(i, _)| g.errors[i * r.per..((i + 1) * r.per).min(g.errors.len())].iter().map(|e| *e as f64))
                .collect();
            row.push(format!("{:.3} / {:.3}", q(&v, 0.5), q(&v, 0.9)));
        }
        rows.push(row);
    }
    let header: Vec<String> = std::iter::once("maneuver: median / p90 (m)".to_string())
        .chain(r.regions.iter().map(|g| g.region.name.clone()))
        .collect();
    out += "\nBy maneuver:\n\n";
    out += &table(&header.iter().map(String::as_str).collect::<Vec<_>>(), &rows);
    let rc = &r.reach;
    out += &format!(
        "\nWhat the model was trained on, in the same frame: the targets of {} held-out primitives (the validation split) are {:.0} % inside IDS, {:.0} % inside N-OODS and {:.0} % inside F-OODS; their distance has median {:.1} m and p90 {:.1} m. (A primitive is a window cut from a longer expert flight, so its own target is not the grid target the flight was designed for.)\n",
        rc.n,
        100.0 * rc.inside_ids,
        100.0 * rc.inside_oods[0],
        100.0 * rc.inside_oods[1],
        rc.distance[0],
        rc.distance[1]
    );
    let mut cv = Canvas::new(900, 520);
    let groups: Vec<BoxGroup<'_>> = r
        .regions
        .iter()
        .zip(&errs)
        .enumerate()
        .map(|(i, (g, e))| BoxGroup {
            label: &g.region.name,
            values: e,
            color: colors::SERIES[i % colors::SERIES.len()],
        })
        .collect();
    box_plot(
        &mut cv,
        (0, 0, 900, 520),
        "Terminal error by target region",
        "distance to target (m), log scale",
        &groups,
        true,
        &[(0.25, "IDS bar 0.25 m"), (0.6, "N-OODS bar 0.6 m")],
    );
    cv.save(&dir.join("target_conditioning.png"))?;
    out += "\n![Terminal error by target region](target_conditioning.png)\n\n";
    out += &describe(r, &errs);
    Ok(out)
}

/// The line under the figure: what it shows, read off the errors.
fn describe(r: &TargetResult, errs: &[Vec<f64>]) -> String {
    let m = |name: &str| {
        r.regions.iter().zip(errs).find(|(g, _)| g.region.name == name).map(|(_, e)| (q(e, 0.5), q(e, 0.9)))
    };
    let mut parts = Vec::new();
    let ids = m("IDS");
    if let Some((med, p90)) = ids {
        parts.push(format!(
            "the given target pulls the end of the primitive onto it in IDS (median {med:.3} m, p90 {p90:.2} m)"
        ));
    }
    let ratio = |v: f64| ids.map_or(f64::NAN, |(i, _)| v / i.max(1e-9));
    let times = |v: f64| if ratio(v).is_finite() { format!(", {:.1}× IDS", ratio(v)) } else { String::new() };
    if let Some((med, p90)) = m("N-OODS") {
        parts.push(format!(
            "N-OODS, just past the training targets, stays {} its 0.6 m line (median {med:.3} m, p90 {p90:.2} m{})",
            if med <= 0.6 { "under" } else { "above" },
            times(med)
        ));
    }
    if let Some((med, p90)) = m("F-OODS") {
        if ratio(med) >= 2.0 {
            parts.push(format!("F-OODS degrades as in the paper (median {med:.3} m, p90 {p90:.2} m{})", times(med)));
        } else {
            parts.push(format!(
                "F-OODS does **not** degrade here as it does in the paper (median {med:.3} m, p90 {p90:.2} m{}): this dataset's primitives reach that far — {:.0} % of the held-out targets lie in F-OODS and their median distance is {:.1} m — so F-OODS is not outside this model's distribution",
                times(med),
                100.0 * r.reach.inside_oods[1],
                r.reach.distance[0]
            ));
        }
    }
    if let Some((med, p90)) = m("UncondS") {
        parts.push(format!(
            "without the target (UncondS) the ends scatter over the maneuvers' own reach (median {med:.2} m, p90 {p90:.2} m{})",
            times(med)
        ));
    }
    format!(
        "*What it shows.* One box per region (box from p25 to p75, the line the median, whiskers to 1.5 × the box, dots beyond; log scale): {}.\n\n",
        parts.join("; ")
    )
}
