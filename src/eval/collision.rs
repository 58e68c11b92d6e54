//! The paper's Table I (Sec. V-C, "Collision Avoidance"): the success rate of long-horizon
//! generation in cluttered venues, for the full method and two ablations, as the number of
//! primitives `N_aero` grows.
//!
//! **Protocol** (as the paper's numbers imply; issue "Guided long-horizon generation"): per
//! venue and seed, a sequence of targets is drawn collision-free and covering the venue
//! ([`targets`]); `B` tracks start hovering at the venue's start and grow side by side, one
//! primitive per target, each sample conditioned on its own track's history and the target
//! (target only: the model chooses the maneuver). With the coarse check on, every track whose
//! new sample collides  is replaced by a
//! copy of a random collision-free track of the same batch; the coarse check is the paper's
//! `sdf(τ) < 0` on the field at the frames and at 15 points between consecutive frames (a
//! centre inside an obstacle, or a step through a thin wall). After each primitive the
//! **precise check** runs on every track: the exact geometry (parry3d) at every frame and the
//! swept sphere of the drone radius between consecutive frames (the interpolated path). The
//! success rate after `n` primitives is the share of the `B` tracks that pass it on all `n`.
//!
//! **Why the centre, not the drone's body** (`DESIGN.md`, "Coarse check"): with the body in
//! the check (`eval collision --coarse-threshold 0.25`, the drone radius) it is nearly the
//! precise one, and UnGuided keeps ~100 % of its tracks while any sample is free, above
//! UnCheck — not the paper's order.
//!
//! Variants: **Ours** (guidance + check), **UnGuided** (check, no guidance), **UnCheck**
//! (guidance, no check). Table cells: the median over seeds ± the largest deviation of a
//! seed from it.

use std::collections::BTreeMap;
use std::ops::ControlFlow;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::diffusion::guidance::GuidanceConfig;
use crate::diffusion::sampler::{Model, SampleError};
use crate::flight::rotation::{r6_to_matrix, rotation_angle};
use crate::plan::generate::{Ask, FrameChain, Venue, step};
use crate::world::World;

/// One of the compared configurations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, Hash)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// Guidance and the coarse check.
    Ours,
    /// The check without guidance.
    UnGuided,
    /// Guidance without the check.
    UnCheck,
}

impl Variant {
    /// All three, in the paper's order.
    pub const ALL: [Variant; 3] = [Variant::Ours, Variant::UnGuided, Variant::UnCheck];
    /// The paper's name.
    pub fn label(self) -> &'static str {
        match self {
            Variant::Ours => "Ours",
            Variant::UnGuided => "UnGuided",
            Variant::UnCheck => "UnCheck",
        }
    }
    /// Parses `ours`, `unguided`, `uncheck`.
    pub fn parse(s: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.label().eq_ignore_ascii_case(s))
    }
    fn guided(self) -> bool {
        self != Variant::UnGuided
    }
    fn checked(self) -> bool {
        self != Variant::UnCheck
    }
}

/// How targets are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TargetRule {
    /// Horizontal distance from the previous target (m): the dataset's reach.
    pub horizontal: [f64; 2],
    /// Height change from the previous target (m).
    pub vertical: f64,
    /// Least exact clearance of a target (m).
    pub clearance: f64,
    /// Largest turn from the previous leg's direction (deg).
    pub max_turn_deg: f64,
    /// Height band of the targets above the floor (m), clipped to the venue's room.
    pub height: [f64; 2],
    /// Candidates per target; the one farthest from the earlier targets wins (coverage).
    pub candidates: usize,
    /// Clearance (m) of the straight leg from the previous target: a sphere of this radius
    /// swept along it touches nothing, so the venue can be traversed from target to target
    /// (the model sees no walls beyond what guidance feels; a target behind a wall with no
    /// way round it nearby is not "collision-free" in any useful sense).
    pub leg_clearance: f64,
}

impl Default for TargetRule {
    fn default() -> Self {
        TargetRule {
            horizontal: [4.0, 8.0],
            vertical: 1.0,
            clearance: 1.0,
            max_turn_deg: 100.0,
            height: [1.2, 6.0],
            candidates: 24,
            leg_clearance: 0.6,
        }
    }
}

/// `n` collision-free targets from the start: each within a primitive's reach of the previous
/// one, clear of obstacles, inside the venue, the straight leg to it clear, the most distant of several candidates from the
/// targets so far (so the sequence covers the venue). Seeded.
pub fn targets(
    world: &World,
    start: Vector3<f64>,
    start_yaw: f64,
    n: usize,
    rule: &TargetRule,
    seed: u64,
) -> Vec<Vector3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x007a_29e7);
    let b = &world.scene.bounds;
    let (zlo, zhi) = (b.min[2] + rule.height[0], (b.min[2] + rule.height[1]).min(b.max[2] - rule.height[0]));
    let margin = rule.clearance.max(world.scene.drone_radius + world.scene.safety_margin);
    let mut out: Vec<Vector3<f64>> = Vec::with_capacity(n);
    let mut prev = start;
    let mut heading = start_yaw;
    for _ in 0..n {
        let mut best: Option<(f64, Vector3<f64>)> = None;
        let mut found = 0;
        for attempt in 0..4000 {
            // Widen the turn allowed when the venue leaves no room ahead.
            let turn = (rule.max_turn_deg + 40.0 * (attempt / 500) as f64).min(180.0).to_radians();
            let a = heading + rng.random_range(-turn..=turn);
            let r = rng.random_range(rule.horizontal[0]..=rule.horizontal[1]);
            let z = (prev.z + rng.random_range(-rule.vertical..=rule.vertical)).clamp(zlo, zhi.max(zlo));
            let p = Vector3::new(prev.x + r * a.cos(), prev.y + r * a.sin(), z);
            if (0..3).any(|k| p[k] < b.min[k] + margin || p[k] > b.max[k] - margin)
                || world.signed_distance(&p) < margin
                || world.sweep(&prev, &p, rule.leg_clearance).is_some()
            {
                continue;
            }
            let spread =
                out.iter().chain(std::iter::once(&start)).map(|q| (p - q).norm()).fold(f64::INFINITY, f64::min);
            if best.is_none_or(|(s, _)| spread > s) {
                best = Some((spread, p));
            }
            found += 1;
            if found >= rule.candidates {
                break;
            }
        }
        let Some((_, p)) = best else { break };
        let d = p - prev;
        heading = d.y.atan2(d.x);
        out.push(p);
        prev = p;
    }
    out
}

/// Seams of grown tracks: the jump at each junction against the largest adjacent-frame
/// change inside the primitives of the same track.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Seams {
    /// Junctions measured.
    pub junctions: usize,
    /// Of those, position jumps no larger than the track's largest step inside a primitive.
    pub position_within: usize,
    /// Attitude jumps no larger than the largest inside.
    pub attitude_within: usize,
    /// Largest ratio (junction / largest inside), position.
    pub max_position_ratio: f64,
    /// Largest ratio, attitude.
    pub max_attitude_ratio: f64,
    /// Median position jump at junctions (m; 0 without junctions).
    pub median_position_jump: f64,
    /// Median attitude jump at junctions (rad).
    pub median_attitude_jump: f64,
}

fn angle(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let (ra, rb) = (r6_to_matrix(a), r6_to_matrix(b));
    rotation_angle(&ra, &rb)
}

/// The [`Seams`] of tracks.
pub fn seams(tracks: &[&FrameChain]) -> Seams {
    let mut s = Seams::default();
    let (mut pj, mut aj) = (Vec::new(), Vec::new());
    for t in tracks {
        let junction = |i: usize| t.starts.contains(&i);
        let (mut inside_p, mut inside_a) = (0f64, 0f64);
        let mut js = Vec::new();
        for i in crate::dataset::HISTORY..t.pos.len() {
            let dp = (t.pos[i] - t.pos[i - 1]).norm();
            let da = angle(&t.r6[i - 1], &t.r6[i]);
            // The first primitive's junction is with the hover: not a seam between primitives.
            if junction(i) && i != t.starts[0] {
                js.push((dp, da));
            } else if !junction(i) {
                inside_p = inside_p.max(dp);
                inside_a = inside_a.max(da);
            }
        }
        for (dp, da) in js {
            s.junctions += 1;
            s.position_within += usize::from(dp <= inside_p);
            s.attitude_within += usize::from(da <= inside_a);
            s.max_position_ratio = s.max_position_ratio.max(dp / inside_p.max(1e-9));
            s.max_attitude_ratio = s.max_attitude_ratio.max(da / inside_a.max(1e-9));
            pj.push(dp);
            aj.push(da);
        }
    }
    // (0 with no junctions: a one-primitive run, kept in a file that must read back.)
    if s.junctions > 0 {
        s.median_position_jump = crate::base::stats(pj).median;
        s.median_attitude_jump = crate::base::stats(aj).median;
    }
    s
}

/// One venue × variant × seed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Run {
    /// Venue name.
    pub venue: String,
    /// Variant.
    pub variant: Variant,
    /// Seed (targets and samples).
    pub seed: u64,
    /// Tracks.
    pub batch: usize,
    /// Share of tracks passing the precise check after 1, 2, … primitives.
    pub success: Vec<f64>,
    /// The same with the drone as a point: the centre's interpolated path against the exact
    /// geometry (what is left when near-misses within the drone radius are not counted).
    #[serde(default)]
    pub success_centre: Vec<f64>,
    /// Tracks replaced by the coarse check at each primitive.
    pub replaced: Vec<usize>,
    /// Primitives at which no sample of the batch passed the coarse check.
    pub no_free: Vec<usize>,
    /// Median distance (m) of the samples' last frames from each primitive's target (before
    /// replacement).
    #[serde(default)]
    pub target_error: Vec<f64>,
    /// What the tracks hit first, by the precise check: obstacle name (or "bounds") and
    /// whether at a frame or between frames → count.
    #[serde(default)]
    pub hits: BTreeMap<String, usize>,
    /// Seams of up to 100 distinct final tracks.
    pub seams: Seams,
    /// The targets.
    pub targets: Vec<[f64; 3]>,
    /// Wall time (s).
    pub seconds: f64,
    /// What the run did ([`protocol`]): a rerun reuses a kept run only if it is the same.
    #[serde(default)]
    pub protocol: String,
    /// The weights that made it ([`Model::fingerprint`]): a rerun reuses a kept run only if
    /// they are the same.
    #[serde(default)]
    pub weights: String,
}

/// The settings a run's result depends on besides venue, variant, seed and batch: the guidance
/// (if any) and the coarse check.
pub fn protocol(guidance: Option<&GuidanceConfig>, venue: &Venue<'_>) -> String {
    format!(
        "guidance {}; coarse sdf < {} at {} points between frames",
        guidance.map_or("off".to_string(), |g| serde_json::to_string(g).unwrap_or_default()),
        venue.coarse_threshold,
        venue.coarse_interpolate
    )
}

/// The radius (m) of the point-drone check behind [`Run::success_centre`] (a swept sphere of
/// 1 mm: the centre's path).
pub const CENTRE_RADIUS: f64 = 1e-3;

/// Grows `batch` tracks side by side through `targets` under `variant`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    model: &Model,
    venue: &Venue<'_>,
    targets: &[Vector3<f64>],
    variant: Variant,
    guidance: &GuidanceConfig,
    batch: usize,
    seed: u64,
    on_step: impl FnMut(usize, usize) -> ControlFlow<()>,
) -> Result<Run, SampleError> {
    let mut r =
        run_with(model, venue, targets, variant.guided().then_some(guidance), variant.checked(), batch, seed, on_step)?;
    r.variant = variant;
    r.seed = seed;
    Ok(r)
}

/// [`run`] with guidance and the check chosen separately (the run is labelled by what it
/// did: no check → UnCheck, else no guidance → UnGuided, else Ours).
#[allow(clippy::too_many_arguments)]
pub fn run_with(
    model: &Model,
    venue: &Venue<'_>,
    targets: &[Vector3<f64>],
    guidance: Option<&GuidanceConfig>,
    checked: bool,
    batch: usize,
    seed: u64,
    mut on_step: impl FnMut(usize, usize) -> ControlFlow<()>,
) -> Result<Run, SampleError> {
    if batch == 0 || batch > crate::diffusion::sampler::MAX_BATCH {
        return Err(SampleError::Request(format!(
            "batch: expected 1 to {} tracks, got {batch}",
            crate::diffusion::sampler::MAX_BATCH
        )));
    }
    let variant = if !checked {
        Variant::UnCheck
    } else if guidance.is_none() {
        Variant::UnGuided
    } else {
        Variant::Ours
    };
    let t0 = std::time::Instant::now();
    let world = venue.world;
    let start = &world.scene.start;
    let mut tracks = vec![FrameChain::hover(Vector3::from(start.pos), start.yaw); batch];
    let mut ok = vec![true; batch];
    let mut ok_centre = vec![true; batch];
    let mut success_centre = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let (mut success, mut replaced, mut no_free, mut target_error) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut hits = BTreeMap::new();
    for (i, target) in targets.iter().enumerate() {
        let refs: Vec<&FrameChain> = tracks.iter().collect();
        let out = step(
            model,
            venue,
            &refs,
            Ask { target: *target, action: None, time: 0.0 },
            guidance,
            rng.random(),
            |k, _| on_step(i, k),
        )?;
        target_error.push(
            crate::base::stats(
                tracks
                    .iter()
                    .zip(&out)
                    .map(|(t, f)| (t.origin() + crate::base::frame_pos(f.last().expect("a frame")) - target).norm())
                    .collect(),
            )
            .median,
        );
        let collides: Vec<bool> =
            tracks.par_iter().zip(out.par_iter()).map(|(t, f)| venue.coarse_collides(&t.origin(), f)).collect();
        let free: Vec<usize> = (0..batch).filter(|&j| !collides[j]).collect();
        // Which sample each track continues with (its own, or a free one's whole track).
        let source: Vec<usize> = if checked && !free.is_empty() {
            (0..batch).map(|j| if collides[j] { free[rng.random_range(0..free.len())] } else { j }).collect()
        } else {
            (0..batch).collect()
        };
        replaced.push(if checked && !free.is_empty() { batch - free.len() } else { 0 });
        if free.is_empty() {
            no_free.push(i + 1);
        }
        // The precise check of each distinct source's new primitive (and the junction).
        let grown: Vec<(FrameChain, Option<String>, bool)> = (0..batch)
            .into_par_iter()
            .map(|j| {
                let mut t = tracks[j].clone();
                let from = t.pos.len() - 1;
                t.push(&out[j]);
                let frames = t.timed(from);
                let hit =
                    world.check_frames(&frames, venue.radius).collision.map(|c| format!("{} ({})", c.obstacle, c.kind));
                let centre_hit = hit.is_some() && world.check_frames(&frames, CENTRE_RADIUS).collision.is_some();
                (t, hit, centre_hit)
            })
            .collect();
        let prev_ok = ok.clone();
        let prev_centre = ok_centre.clone();
        for j in 0..batch {
            let s = source[j];
            tracks[j] = grown[s].0.clone();
            ok[j] = prev_ok[s] && grown[s].1.is_none();
            ok_centre[j] = prev_centre[s] && !grown[s].2;
            if prev_ok[s]
                && let Some(h) = &grown[s].1
            {
                *hits.entry(h.clone()).or_default() += 1;
            }
        }
        success.push(ok.iter().filter(|&&o| o).count() as f64 / batch as f64);
        success_centre.push(ok_centre.iter().filter(|&&o| o).count() as f64 / batch as f64);
    }
    // Seams of up to 100 distinct tracks (copies share their frames).
    let mut distinct: Vec<&FrameChain> = Vec::new();
    for t in &tracks {
        if distinct.len() < 100 && !distinct.iter().any(|d| d.pos == t.pos) {
            distinct.push(t);
        }
    }
    Ok(Run {
        venue: world.scene.name.clone(),
        variant,
        seed,
        batch,
        success,
        success_centre,
        replaced,
        no_free,
        target_error,
        hits,
        seams: seams(&distinct),
        targets: targets.iter().map(|p| [p.x, p.y, p.z]).collect(),
        seconds: t0.elapsed().as_secs_f64(),
        protocol: protocol(guidance, venue),
        weights: model.fingerprint.clone(),
    })
}

/// Median over seeds and the largest deviation from it.
pub fn median_spread(v: &[f64]) -> (f64, f64) {
    let m = crate::base::stats(v.to_vec()).median;
    let spread = v.iter().map(|x| (x - m).abs()).fold(0.0, f64::max);
    (m, spread)
}

/// The table: venues × variants × `n_aero`, in percent.
pub fn render(runs: &[Run], n_aero: &[usize], venues: &[String]) -> String {
    render_series(runs, n_aero, venues, |r| &r.success)
}

/// [`render`] of another success series of the runs (e.g. [`Run::success_centre`]).
pub fn render_series(runs: &[Run], n_aero: &[usize], venues: &[String], series: impl Fn(&Run) -> &Vec<f64>) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "| venue | variant | {} |\n",
        n_aero.iter().map(|n| format!("N_aero = {n} (%)")).collect::<Vec<_>>().join(" | ")
    ));
    s.push_str(&format!("| --- | --- | {} |\n", n_aero.iter().map(|_| "---:").collect::<Vec<_>>().join(" | ")));
    for v in venues {
        for var in Variant::ALL {
            let rs: Vec<&Run> = runs.iter().filter(|r| &r.venue == v && r.variant == var).collect();
            if rs.is_empty() {
                continue;
            }
            let cells: Vec<String> = n_aero
                .iter()
                .map(|&n| match cell(&rs, n, &series) {
                    None => "–".into(),
                    Some((m, sp)) if var == Variant::Ours => format!("**{m:.1} ± {sp:.1}**"),
                    Some((m, sp)) => format!("{m:.1} ± {sp:.1}"),
                })
                .collect();
            s.push_str(&format!(
                "| {v} | {} ({} seed{}) | {} |\n",
                var.label(),
                rs.len(),
                if rs.len() == 1 { "" } else { "s" },
                cells.join(" | ")
            ));
        }
    }
    s
}

/// A table cell: the median over `runs` of a success series after `n` primitives, in
/// percent, and the largest deviation from it; `None` where no run has `n` primitives.
fn cell(runs: &[&Run], n: usize, series: impl Fn(&Run) -> &Vec<f64>) -> Option<(f64, f64)> {
    let vals: Vec<f64> = runs.iter().filter_map(|r| series(r).get(n - 1)).map(|x| 100.0 * x).collect();
    (!vals.is_empty()).then(|| median_spread(&vals))
}

/// The paper's order of the variants, checked per venue on the medians over seeds: at which
/// `n_aero` Ours > UnCheck > UnGuided holds strictly, where two tie, and where it is broken
/// (a variant above one the paper finds better). A tie of Ours and UnCheck where the coarse
/// check replaced no track is named as such: the two are then the same runs (same seeds, the
/// check a no-op), so no order between them can show.
pub fn ordering(runs: &[Run], n_aero: &[usize], venues: &[String]) -> String {
    use std::cmp::Ordering::{Equal, Greater, Less};
    // Medians of shares of B tracks: equal to well under one track is a tie.
    let cmp = |a: f64, b: f64| if (a - b).abs() < 1e-9 { Equal } else { a.total_cmp(&b) };
    let list = |ns: &[usize]| ns.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", ");
    let mut s = String::new();
    for v in venues {
        let of = |var: Variant| -> Vec<&Run> { runs.iter().filter(|r| &r.venue == v && r.variant == var).collect() };
        let (ours, uncheck, unguided) = (of(Variant::Ours), of(Variant::UnCheck), of(Variant::UnGuided));
        let (mut strict, mut tie, mut broken) = (Vec::new(), Vec::new(), Vec::new());
        for &n in n_aero {
            let median = |rs: &[&Run]| cell(rs, n, |r| &r.success).map(|(m, _)| m);
            let (Some(o), Some(c), Some(g)) = (median(&ours), median(&uncheck), median(&unguided)) else { continue };
            match (cmp(o, c), cmp(c, g)) {
                (Greater, Greater) => strict.push(n),
                (Less, _) | (_, Less) => broken.push(n),
                _ => tie.push(n),
            }
        }
        if strict.is_empty() && tie.is_empty() && broken.is_empty() {
            continue;
        }
        let idle = !ours.is_empty() && ours.iter().all(|r| r.replaced.iter().all(|&k| k == 0));
        let mut line = format!(
            "- {v}: Ours > UnCheck > UnGuided at N_aero = {}",
            if strict.is_empty() { "none".into() } else { list(&strict) }
        );
        if !tie.is_empty() {
            line.push_str(&format!("; ties (≥ holds) at {}", list(&tie)));
            if idle {
                line.push_str(" — the coarse check replaced no track of Ours in any seed here, so Ours and UnCheck are the same runs");
            }
        }
        if !broken.is_empty() {
            line.push_str(&format!("; **order broken** at {}", list(&broken)));
        }
        s.push_str(&line);
        s.push_str(".\n");
    }
    s
}

/// Per venue and variant: seconds per run, tracks replaced per primitive, primitives without
/// a free sample.
pub fn details(runs: &[Run]) -> BTreeMap<(String, Variant), (f64, f64, usize)> {
    let mut m: BTreeMap<(String, Variant), Vec<&Run>> = BTreeMap::new();
    for r in runs {
        m.entry((r.venue.clone(), r.variant)).or_default().push(r);
    }
    m.into_iter()
        .map(|(k, rs)| {
            let secs = rs.iter().map(|r| r.seconds).sum::<f64>() / rs.len() as f64;
            let prims: usize = rs.iter().map(|r| r.replaced.len()).sum();
            let repl = rs.iter().flat_map(|r| r.replaced.iter()).sum::<usize>() as f64 / prims.max(1) as f64;
            (k, (secs, repl, rs.iter().map(|r| r.no_free.len()).sum()))
        })
        .collect()
}

/// The Table I report (Markdown): the protocol, the success table of every variant, the paper's
/// order, the point-drone series, the per-run details and the seams of Ours.
pub fn report(
    runs: &[Run],
    n_aero: &[usize],
    venues: &[String],
    model: &Model,
    dir: &std::path::Path,
    batch: usize,
    g: &GuidanceConfig,
    coarse: &Venue<'_>,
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
    s.push_str(&ordering(runs, n_aero, venues));
    s.push_str("\n**The same runs with the drone as a point** (the centre's interpolated path against the exact geometry, no radius): what is left when near-misses within the drone radius are not counted — the reading of the paper's precise check in which only the path itself must stay out of the obstacles.\n\n");
    s.push_str(&render_series(runs, n_aero, venues, |r| &r.success_centre));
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

#[cfg(test)]
mod tests {
    use super::*;

    fn run(venue: &str, variant: Variant, seed: u64, success: &[f64], replaced: usize) -> Run {
        Run {
            venue: venue.into(),
            variant,
            seed,
            batch: 500,
            success: success.to_vec(),
            success_centre: success.to_vec(),
            replaced: vec![replaced; success.len()],
            no_free: Vec::new(),
            target_error: Vec::new(),
            hits: BTreeMap::new(),
            seams: Seams::default(),
            targets: Vec::new(),
            seconds: 1.0,
            protocol: String::new(),
            weights: String::new(),
        }
    }

    #[test]
    fn the_order_of_the_variants_is_read_from_the_medians() {
        let mut runs = Vec::new();
        for seed in 0..3 {
            // "a": strict at 1, Ours = UnCheck at 2 with the check idle, UnCheck above Ours at 3.
            runs.push(run("a", Variant::Ours, seed, &[1.0, 1.0, 0.9], 0));
            runs.push(run("a", Variant::UnCheck, seed, &[0.9, 1.0, 0.95], 0));
            runs.push(run("a", Variant::UnGuided, seed, &[0.5, 0.1, 0.0], 40));
            // "b": the check fires, so a tie is not the same runs; UnGuided above UnCheck at 2.
            runs.push(run("b", Variant::Ours, seed, &[1.0, 0.99], 3));
            runs.push(run("b", Variant::UnCheck, seed, &[1.0, 0.2], 0));
            runs.push(run("b", Variant::UnGuided, seed, &[0.6, 0.3], 40));
        }
        // One seed of "a" off the others: the median, not the mean, decides.
        runs.push(run("a", Variant::UnCheck, 3, &[1.0, 0.0, 0.0], 0));
        runs.push(run("a", Variant::UnCheck, 4, &[1.0, 0.0, 0.0], 0));
        let s = ordering(&runs, &[1, 2, 3], &["a".into(), "b".into(), "c".into()]);
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines.len(), 2, "{s}");
        assert!(
            lines[0].starts_with(
                "- a: Ours > UnCheck > UnGuided at N_aero = 1; ties (≥ holds) at 2 — the coarse check replaced no track"
            ),
            "{s}"
        );
        assert!(lines[0].ends_with("**order broken** at 3."), "{s}");
        assert_eq!(
            lines[1], "- b: Ours > UnCheck > UnGuided at N_aero = none; ties (≥ holds) at 1; **order broken** at 2.",
            "{s}"
        );
    }
}
