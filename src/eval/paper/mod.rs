//! `aerodm eval paper`: the paper's Sec. V experiments in one report. Each part runs alone
//! and keeps its result as `<dir>/<part>.json` (with how it was made: the command, seeds,
//! weights, version, run time); a rerun skips a part whose kept result was made the same way
//! and resumes a part that was stopped (each keeps what it finished). The report
//! (`<dir>/README.md`) and its PNG figures are rendered from the kept results alone, so they
//! can be remade at any time and say which parts are missing.
//!
//! Parts: [`target`] (terminal error by target region, the paper's box plots), [`action`]
//! (with and without the maneuver: trajectories and the classifier's confusion), [`fidelity`]
//! (the kept sample's maneuver in routines, by batch size; the wall ride's bank depth),
//! [`transition`] (the junction with and without history), Table I ([`crate::eval::collision`]),
//! [`room`] (the real-flight experiment's analogue in the simulator) and [`cost`] (time per
//! stage, by batch size and routine length).

pub mod action;
pub mod cost;
pub mod fidelity;
pub mod room;
pub mod table1;
pub mod target;
pub mod transition;

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Vector3};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::base::{Frame, frame_pos, frame_rot};
use crate::io::{FileError, read_json};

/// The parts, in the report's order.
pub const PARTS: [&str; 7] = ["target", "action", "fidelity", "transition", "collision", "room", "cost"];

/// How a part's result was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// The command that makes it (from a clean checkout).
    pub command: String,
    /// Its seeds, in words.
    pub seeds: String,
    /// The weights' fingerprint ([`crate::diffusion::sampler::Model::fingerprint`]).
    pub weights: String,
    /// The settings the result depends on besides the weights (a rerun with others redoes the part).
    pub protocol: String,
    /// `aerodm` version and commit.
    pub version: String,
    /// Wall time of the work kept (s, summed over resumed runs).
    pub seconds: f64,
    /// Whether every piece of the part is done.
    pub complete: bool,
    /// When it was last written (UTC, RFC 3339).
    pub written: String,
}

/// A part's kept result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Saved<T> {
    /// How it was made.
    pub meta: Meta,
    /// What it measured.
    pub result: T,
}

/// Where part `part`'s result is kept.
pub fn path(dir: &Path, part: &str) -> PathBuf {
    dir.join(format!("{part}.json"))
}

/// Part `part`'s kept result, if there is one (a file that does not read is an error naming it).
pub fn load<T: DeserializeOwned>(dir: &Path, part: &str) -> Result<Option<Saved<T>>, FileError> {
    let p = path(dir, part);
    if !p.exists() {
        return Ok(None);
    }
    read_json(&p).map(Some)
}

/// Keeps part `part`'s result (atomically: a stop never leaves half a file), as compact JSON:
/// the results hold tens of thousands of numbers.
pub fn save<T: Serialize>(dir: &Path, part: &str, s: &Saved<T>) -> Result<(), FileError> {
    let p = path(dir, part);
    let mut text =
        serde_json::to_string(s).map_err(|e| FileError::Write { path: p.clone(), source: std::io::Error::other(e) })?;
    text.push('\n');
    crate::io::write_atomic(&p, text.as_bytes(), true)
}

/// The current time, RFC 3339 (UTC, seconds).
pub fn now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// The heading (rad) a history flies: the direction of its horizontal travel over its frames,
/// or, where it hardly moves (< 0.2 m), the direction its body x axis points.
pub fn history_heading(history: &[Frame]) -> f64 {
    let (a, b) = (frame_pos(&history[0]), frame_pos(&history[history.len() - 1]));
    let d = b - a;
    if d.x.hypot(d.y) >= 0.2 {
        return d.y.atan2(d.x);
    }
    let x = frame_rot(&history[history.len() - 1]) * Vector3::x();
    x.y.atan2(x.x)
}

/// `v` (in a frame heading `psi`) in world axes.
pub fn turn(psi: f64, v: Vector3<f64>) -> Vector3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), psi) * v
}

/// A Markdown table from a header and rows.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = format!("| {} |\n|{}\n", header.join(" | "), " --- |".repeat(header.len()));
    for r in rows {
        s += &format!("| {} |\n", r.join(" | "));
    }
    s
}

/// A count with thousands separated: `500,732`.
pub fn thousands(n: u64) -> String {
    let d = n.to_string();
    let mut out = String::new();
    for (i, c) in d.chars().enumerate() {
        if i > 0 && (d.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The `p` quantile (nearest rank) of the finite values of `v`; NaN for none.
pub fn quantile<T: Copy + Into<f64>>(v: &[T], p: f64) -> f64 {
    let mut v: Vec<f64> = v.iter().map(|x| (*x).into()).filter(|x: &f64| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() { f64::NAN } else { v[((v.len() - 1) as f64 * p).round() as usize] }
}

/// "met" / "**missed**" for a bar.
pub fn verdict(ok: bool) -> &'static str {
    if ok { "met" } else { "**missed**" }
}

/// The line under a part's heading: how it was made.
pub fn provenance(m: &Meta) -> String {
    format!(
        "*{}* `{}` — seeds: {}; weights `{}`; {}; {} of compute, written {}.\n",
        if m.complete { "Made by" } else { "Partly made (resumable) by" },
        m.command,
        m.seeds,
        m.weights.chars().take(16).collect::<String>(),
        m.version,
        fmt_duration(m.seconds),
        m.written
    )
}

/// Seconds as `1 h 02 min`, `3 min 05 s` or `12.3 s`.
pub fn fmt_duration(s: f64) -> String {
    if s >= 3600.0 {
        format!("{} h {:02} min", (s / 3600.0) as u64, ((s % 3600.0) / 60.0) as u64)
    } else if s >= 60.0 {
        format!("{} min {:02} s", (s / 60.0) as u64, (s % 60.0) as u64)
    } else {
        format!("{s:.1} s")
    }
}

/// What the report is assembled from besides the parts' files.
pub struct Context<'a> {
    /// The report's directory.
    pub dir: &'a Path,
    /// Lines under the title: the weights, version, dataset.
    pub header: String,
    /// The kept Table I runs made with the current weights and protocol.
    pub collision: Vec<crate::eval::collision::Run>,
    /// How many runs the whole table has.
    pub collision_expected: usize,
    /// The command that makes (or continues) them.
    pub collision_command: String,
    /// Their batch.
    pub collision_batch: usize,
    /// Their venues.
    pub venues: Vec<String>,
    /// The command for a part (to name it where the part is missing).
    pub command: &'a dyn Fn(&str) -> String,
}

fn missing(ctx: &Context<'_>, n: usize, title: &str, part: &str) -> String {
    format!("## {n}. {title}\n\n*Not run yet*: `{}`.\n\n", (ctx.command)(part))
}

/// Renders `README.md`'s text and every figure from the kept results in `ctx.dir`.
pub fn readme(ctx: &Context<'_>) -> Result<String, FileError> {
    let dir = ctx.dir;
    let tg: Option<Saved<target::TargetResult>> = load(dir, "target")?;
    let ac: Option<Saved<action::ActionResult>> = load(dir, "action")?;
    let fi: Option<Saved<fidelity::FidelityResult>> = load(dir, "fidelity")?;
    let tr: Option<Saved<transition::TransitionResult>> = load(dir, "transition")?;
    let rm: Option<Saved<room::RoomResult>> = load(dir, "room")?;
    let co: Option<Saved<cost::CostResult>> = load(dir, "cost")?;
    let mut body = String::new();
    body += &match &tg {
        Some(s) => target::render(s, dir)?,
        None => missing(ctx, 1, "Target conditioning", "target"),
    };
    body += &match &ac {
        Some(s) => action::render(s, dir)?,
        None => missing(ctx, 2, "Action conditioning", "action"),
    };
    let order: Vec<String> = ac.as_ref().map_or_else(
        || ["power_loop", "barrel_roll", "split_s", "immelmann", "wall_ride"].iter().map(|s| s.to_string()).collect(),
        |a| a.result.examples.iter().map(|e| e.maneuver.clone()).collect(),
    );
    body += &match &fi {
        Some(s) => {
            let raw = ac.as_ref().and_then(|a| a.result.tilt.get("wall_ride"));
            fidelity::render(s, raw, &order, dir)?
        }
        None => missing(ctx, 3, "Maneuver fidelity in a routine", "fidelity"),
    };
    let routine_jumps: Vec<(usize, (Vec<f32>, Vec<f32>))> = fi.as_ref().map_or(Vec::new(), |f| {
        let mut b: Vec<usize> = f.result.runs.iter().map(|r| r.batch).collect();
        b.sort_unstable();
        b.dedup();
        b.into_iter().map(|b| (b, fidelity::jumps_at(&f.result, b))).collect()
    });
    let in_routines: Vec<transition::InRoutines<'_>> = routine_jumps
        .iter()
        .map(|(b, (p, a))| transition::InRoutines {
            label: format!("kept in routines, B = {b} (part 3)"),
            position: p,
            attitude: a,
        })
        .collect();
    body += &match &tr {
        Some(s) => transition::render(s, &in_routines, dir)?,
        None => missing(ctx, 4, "Transition smoothness", "transition"),
    };
    body += &if ctx.collision.is_empty() {
        missing(ctx, 5, "Collision avoidance (Table I)", "collision")
    } else {
        table1::render_section(
            &ctx.collision,
            &ctx.venues,
            ctx.collision_expected,
            &ctx.collision_command,
            ctx.collision_batch,
        )
    };
    body += &match &rm {
        Some(s) => room::render(s, dir)?,
        None => missing(ctx, 6, "The real-flight experiment's analogue", "room"),
    };
    body += &match &co {
        Some(s) => cost::render(s, dir)?,
        None => missing(ctx, 7, "Cost", "cost"),
    };
    let mut out = "# AeroDM's experiments (Sec. V of the paper), reproduced with the shipped weights\n\n".to_string();
    out += &ctx.header;
    out += "\n## Against the paper, row by row\n\n";
    let seeds = ctx.collision_expected / (3 * ctx.venues.len()).max(1);
    out += &summary(&tg, &tr, &routine_jumps, (&ctx.collision, &ctx.venues, seeds), &rm);
    out += "\n";
    out += &body;
    Ok(out)
}

/// Junction jumps (position, attitude) of the samples kept in part 3's routines, by batch.
type RoutineJumps = [(usize, (Vec<f32>, Vec<f32>))];

fn summary(
    tg: &Option<Saved<target::TargetResult>>,
    tr: &Option<Saved<transition::TransitionResult>>,
    kept: &RoutineJumps,
    (runs, venues, seeds): (&[crate::eval::collision::Run], &[String], usize),
    rm: &Option<Saved<room::RoomResult>>,
) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    let med = |v: &[f32]| quantile(v, 0.5);
    let max = |v: &[f32]| v.iter().map(|x| *x as f64).fold(0.0, f64::max);
    match tg {
        Some(t) => {
            let m = |name: &str| t.result.regions.iter().find(|g| g.region.name == name).map(|g| med(&g.errors));
            let ids = m("IDS");
            for (name, paper, bar) in [
                ("IDS", "ends near the target", Some(0.25)),
                ("N-OODS", "generalizes near the boundary", Some(0.6)),
                ("F-OODS", "degrades", None),
                ("UncondS", "scatters (no target)", None),
            ] {
                let Some(v) = m(name) else {
                    rows.push(vec![format!("terminal error, {name}"), paper.into(), "not run yet".into(), "—".into()]);
                    continue;
                };
                let verdict_s = match (name, bar) {
                    (_, Some(b)) => format!("{} (median ≤ {b} m)", verdict(v <= b)),
                    ("UncondS", _) => {
                        format!("{} (clearly worse: ≥ 5× IDS)", verdict(ids.is_some_and(|i| v >= 5.0 * i)))
                    }
                    _ => match ids {
                        Some(i) if v < 2.0 * i => {
                            format!("reported: {:.1}× IDS, not degraded (§1 says why)", v / i.max(1e-9))
                        }
                        Some(i) => format!("reported: {:.1}× IDS, degraded", v / i.max(1e-9)),
                        None => "reported".into(),
                    },
                };
                rows.push(vec![
                    format!("terminal error, {name} (median)"),
                    paper.into(),
                    format!("{v:.3} m"),
                    verdict_s,
                ]);
            }
        }
        None => {
            rows.push(vec!["terminal error by region".into(), "box plots".into(), "not run yet".into(), "—".into()])
        }
    }
    match tr {
        Some(t) => {
            let f = |needle: &str| t.result.flights.iter().find(|f| f.label.contains(needle));
            if let Some(w) = f("shipped") {
                let (p, a) = (max(&w.position), max(&w.attitude));
                rows.push(vec![
                    "junction jump with history, one sample per history (largest)".into(),
                    "smooth".into(),
                    format!("{p:.2} m, {a:.2} rad (median {:.3} m, {:.3} rad)", med(&w.position), med(&w.attitude)),
                    format!("{} (none above 0.3 m or 0.3 rad)", verdict(p <= 0.3 && a <= 0.3)),
                ]);
            }
            for (b, (p, a)) in kept {
                let (mp, ma) = (max(p), max(a));
                rows.push(vec![
                    format!("junction jump of the samples kept in routines, B = {b} (largest)"),
                    "—".into(),
                    format!("{mp:.2} m, {ma:.2} rad over {} primitives (part 3)", p.len()),
                    format!("{} (none above 0.3 m or 0.3 rad)", verdict(mp <= 0.3 && ma <= 0.3)),
                ]);
            }
            if let Some(n) = f("no history") {
                let over = |v: &[f32], t: f64| {
                    100.0 * v.iter().filter(|x| **x as f64 > t).count() as f64 / v.len().max(1) as f64
                };
                let (p, a) = (over(&n.position, 0.5), over(&n.attitude, 1.0));
                rows.push(vec![
                    "junction jump without history".into(),
                    "> 0.5 m and > 1 rad".into(),
                    format!(
                        "{p:.0} % of samples > 0.5 m, {a:.0} % > 1 rad (median {:.2} m, {:.2} rad)",
                        med(&n.position),
                        med(&n.attitude)
                    ),
                    format!("{} (the paper's failure shows)", verdict(p > 0.0 || a > 0.0)),
                ]);
            }
        }
        None => rows.push(vec![
            "junction jumps".into(),
            "> 0.5 m, > 1 rad without history".into(),
            "not run yet".into(),
            "—".into(),
        ]),
    }
    for v in venues {
        match table1::bar(runs, v) {
            Some((ok, m, n)) => rows.push(vec![
                format!("Table I, {v}, Ours"),
                table1::PAPER
                    .iter()
                    .find(|p| p.0 == v && p.2 == crate::eval::collision::Variant::Ours)
                    .map_or("—".into(), |p| {
                        p.3.iter().map(|c| format!("{:.1}", c.0)).collect::<Vec<_>>().join(" / ")
                    }),
                format!(
                    "{}{}",
                    m.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>().join(" / "),
                    if n < seeds { format!(" ({n} of {seeds} seeds so far)") } else { String::new() }
                ),
                if n < seeds {
                    "not complete yet".into()
                } else {
                    format!("{} (≥ 99 % at 1–5, ≥ 97 % at 10)", verdict(ok))
                },
            ]),
            None => rows.push(vec![
                format!("Table I, {v}, Ours"),
                "see part 5".into(),
                "not complete yet".into(),
                "—".into(),
            ]),
        }
    }
    match rm {
        Some(r) => {
            let a = r.result.after.as_ref();
            rows.push(vec![
                "room routine: limits and tracking after post-processing".into(),
                "< 15°, < 0.15 m (real flight)".into(),
                a.map_or("diverged".into(), |a| {
                    format!(
                        "{}; {:.1}°, {:.3} m ({} of {} primitives named as asked)",
                        if r.result.report.passed { "within every limit" } else { "a limit broken" },
                        a.max_attitude_deg,
                        a.max_position,
                        r.result.primitives.iter().filter(|p| p.0 == p.1).count(),
                        r.result.primitives.len()
                    )
                }),
                format!(
                    "{} (within limits, < 10°, < 0.10 m)",
                    verdict(
                        r.result.report.passed && a.is_some_and(|a| a.max_attitude_deg < 10.0 && a.max_position < 0.10)
                    )
                ),
            ]);
        }
        None => rows.push(vec!["room routine".into(), "< 15°, < 0.15 m".into(), "not run yet".into(), "—".into()]),
    }
    table(&["row", "the paper", "ours", "verdict"], &rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::make_frame;

    #[test]
    fn a_history_heads_where_it_travels_or_where_its_nose_points() {
        let level = nalgebra::Matrix3::identity();
        let moving: Vec<Frame> =
            (0..5).map(|i| make_frame(false, &Vector3::new(0.0, i as f64 * 0.3, 0.0), &level)).collect();
        assert!((history_heading(&moving) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let yawed = *Rotation3::from_axis_angle(&Vector3::z_axis(), -2.0).matrix();
        let still: Vec<Frame> = (0..5).map(|_| make_frame(false, &Vector3::zeros(), &yawed)).collect();
        assert!((history_heading(&still) + 2.0).abs() < 1e-6);
        assert!((turn(1.0, Vector3::x()) - Vector3::new(1f64.cos(), 1f64.sin(), 0.0)).norm() < 1e-12);
    }

    #[test]
    fn counts_group_their_thousands() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(500_732), "500,732");
        assert_eq!(thousands(12_345_678), "12,345,678");
    }

    #[test]
    fn dates_are_civil() {
        let n = now();
        assert_eq!(n.len(), 20, "{n}");
        assert!(n.starts_with("20"), "{n}");
    }
}
