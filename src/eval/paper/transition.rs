//! Part 4, transition smoothness: primitives sampled from the same previous trajectories
//! (the histories of held-out expert primitives) by the shipped model, which sees the history,
//! and by the no-history ablation (and its twin with history, trained alike), measured across
//! the junction.
//!
//! A junction jump is what the first generated frame adds to the motion the history already
//! has: in position, its distance from where the history's last step puts it
//! (`‖p₀ − 2h₄ + h₃‖`, the adjacent-frame δp's change); in attitude, its rotation angle from
//! where the history's last rotation puts it (`∠(R₀, R₄ R₃ᵀ R₄)`, the same for the body rate).
//! A drone at 10 m/s moves 1 m per frame, so a jump measures the change of δp and δθ, not
//! δp and δθ themselves. The paper's Euler angles are also given (`δθ_Euler`, the largest
//! change over the Z-Y-X angles), though they are singular where a maneuver pitches through 90°.

use std::ops::ControlFlow;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::{Saved, provenance, quantile as q, table, verdict};
use crate::base::{Frame, departure, frame_rot};
use crate::dataset::Primitive;
use crate::diffusion::sampler::{Conditions, Model, SampleError, truncate};
use crate::flight::rotation::rotation_angle;
use crate::io::FileError;
use crate::plot::{BoxGroup, Canvas, Series, box_plot, colors, line_chart};

/// Frames before the junction (history) and after it shown in the series.
pub const SERIES: std::ops::RangeInclusive<i64> = -2..=10;

/// Junction measures of one set of flights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Flights {
    /// What made them.
    pub label: String,
    /// The model's directory (none: the expert).
    pub model: Option<String>,
    /// Its fingerprint.
    pub weights: Option<String>,
    /// Position jump at the junction (m), per flight.
    pub position: Vec<f32>,
    /// Attitude jump (rad).
    pub attitude: Vec<f32>,
    /// Euler-angle jump (rad, largest over the three).
    pub euler: Vec<f32>,
    /// Rotation from the last history attitude to the first frame (rad): the raw δθ.
    pub raw_attitude: Vec<f32>,
    /// Median position and attitude jump at each frame of [`SERIES`] (0: the junction).
    pub series: Vec<[f64; 2]>,
}

/// The part's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TransitionResult {
    /// Previous trajectories (held-out primitives, all maneuvers).
    pub n: usize,
    /// Seed.
    pub seed: u64,
    /// The expert's own first frames, then each model's samples.
    pub flights: Vec<Flights>,
    /// Each previous trajectory's maneuver (the held-out primitive's), in the flights' order.
    #[serde(default)]
    pub maneuvers: Vec<String>,
}

/// Where the shipped model's attitude jumps above 0.3 rad come from: per maneuver, how many,
/// and how far the expert's own continuation of the same histories departs.
fn attitude_cause(r: &TransitionResult) -> Option<String> {
    let find = |needle: &str| r.flights.iter().find(|f| f.label.contains(needle));
    let (w, e) = (find("shipped")?, find("expert")?);
    if r.maneuvers.len() != w.attitude.len() || e.attitude.len() != w.attitude.len() {
        return None;
    }
    let over: Vec<usize> = (0..w.attitude.len()).filter(|&i| w.attitude[i] as f64 > 0.3).collect();
    if over.is_empty() {
        return None;
    }
    let mut names: Vec<&str> = over.iter().map(|&i| r.maneuvers[i].as_str()).collect();
    names.sort_unstable();
    names.dedup();
    let by: Vec<String> = names
        .iter()
        .map(|n| {
            let all: Vec<usize> = (0..r.maneuvers.len()).filter(|&i| r.maneuvers[i] == *n).collect();
            let k = over.iter().filter(|&&i| r.maneuvers[i] == *n).count();
            let exp: Vec<f32> = all.iter().map(|&i| e.attitude[i]).collect();
            let model: Vec<f32> = all.iter().map(|&i| w.attitude[i]).collect();
            format!(
                "{k} of {} {n} histories (the model's p90 there {:.2} rad, max {:.2}; the expert's own continuations p90 {:.2} rad, max {:.2}, {:.0} % above 0.3 rad)",
                all.len(),
                q(&model, 0.9),
                q(&model, 1.0),
                q(&exp, 0.9),
                q(&exp, 1.0),
                100.0 * share_over(&exp, 0.3)
            )
        })
        .collect();
    Some(format!(
        "
Where the attitude jumps above 0.3 rad come from: {}. The expert data itself turns that fast at these junctions (the measure is the departure from the last turn, which a fast roll's angular acceleration makes large); the model follows a roll's rate less exactly than the expert. What a user gets is the kept sample of a batch, whose selection weighs the attitude's seam (`plan::generate`): the table's rows *kept in routines* above.\n",
        by.join("; ")
    ))
}

fn euler_zyx(r: &Matrix3<f64>) -> Vector3<f64> {
    let (roll, pitch, yaw) = nalgebra::Rotation3::from_matrix_unchecked(*r).euler_angles();
    Vector3::new(roll, pitch, yaw)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The jumps at frame `j` of `frames` (j ≥ 2): position, attitude, Euler.
pub fn jumps(frames: &[Frame], j: usize) -> [f64; 3] {
    let (position, attitude) = departure(&frames[j - 2], &frames[j - 1], &frames[j]);
    let (e0, e1, e2) = (
        euler_zyx(&frame_rot(&frames[j - 2])),
        euler_zyx(&frame_rot(&frames[j - 1])),
        euler_zyx(&frame_rot(&frames[j])),
    );
    let euler = (0..3).map(|k| wrap(wrap(e2[k] - e1[k]) - wrap(e1[k] - e0[k])).abs()).fold(0.0, f64::max);
    [position, attitude, euler]
}

fn median(v: Vec<f64>) -> f64 {
    q(&v, 0.5)
}

/// The measures of flights `history + real frames`.
pub fn measure(label: &str, model: Option<(&str, &str)>, flights: &[Vec<Frame>]) -> Flights {
    let h = crate::dataset::HISTORY;
    let at = |j: usize| flights.iter().filter(|f| f.len() > j).map(|f| jumps(f, j)).collect::<Vec<_>>();
    let junction = at(h);
    let series = SERIES
        .map(|k| {
            let v = at((h as i64 + k) as usize);
            [median(v.iter().map(|x| x[0]).collect()), median(v.iter().map(|x| x[1]).collect())]
        })
        .collect();
    Flights {
        label: label.to_string(),
        model: model.map(|m| m.0.to_string()),
        weights: model.map(|m| m.1.to_string()),
        position: junction.iter().map(|x| x[0] as f32).collect(),
        attitude: junction.iter().map(|x| x[1] as f32).collect(),
        euler: junction.iter().map(|x| x[2] as f32).collect(),
        raw_attitude: flights
            .iter()
            .filter(|f| f.len() > h)
            .map(|f| rotation_angle(&frame_rot(&f[h - 1]), &frame_rot(&f[h])) as f32)
            .collect(),
        series,
    }
}

/// The expert's own flights through the junction (history + its real frames).
pub fn expert(prims: &[Primitive]) -> Flights {
    measure("expert (the data)", None, &prims.iter().map(Primitive::flown_frames).collect::<Vec<_>>())
}

/// One sample per previous trajectory by `model` (its own conditions: the history, the
/// primitive's target and maneuver), in batches of 250.
pub fn sample(model: &Model, label: &str, dir: &str, prims: &[Primitive], seed: u64) -> Result<Flights, SampleError> {
    let mut flights = Vec::new();
    for (i, chunk) in prims.chunks(250).enumerate() {
        let conds: Vec<Conditions> = chunk
            .iter()
            .map(|p| Conditions { history: p.history, target: Some(p.target), action: Some(p.action) })
            .collect();
        let out = model.sample_each(&conds, seed.wrapping_add(31 * i as u64), |_, _| ControlFlow::Continue(()))?;
        for (p, o) in chunk.iter().zip(&out) {
            let mut f = p.history.to_vec();
            f.extend_from_slice(truncate(o));
            flights.push(f);
        }
    }
    Ok(measure(label, Some((dir, &model.fingerprint)), &flights))
}

fn share_over(v: &[f32], t: f64) -> f64 {
    v.iter().filter(|x| **x as f64 > t).count() as f64 / v.len().max(1) as f64
}

/// Junction jumps of routines (what batch selection keeps), if measured elsewhere: label,
/// position and attitude jumps.
pub struct InRoutines<'a> {
    /// Where they come from.
    pub label: String,
    /// Position jumps (m).
    pub position: &'a [f32],
    /// Attitude jumps (rad).
    pub attitude: &'a [f32],
}

/// The report's section; writes `transitions.png` into `dir`.
pub fn render(s: &Saved<TransitionResult>, routines: &[InRoutines<'_>], dir: &Path) -> Result<String, FileError> {
    let r = &s.result;
    let mut out = "## 4. Transition smoothness\n\n".to_string();
    out += &provenance(&s.meta);
    out += &format!(
        "\nThe same {} previous trajectories (the histories of held-out expert primitives, all five maneuvers) continued by each model; the jump is the change the first generated frame makes to the history's last step (module docs of `eval::paper::transition`). The paper: without history, jumps of more than 0.5 m and more than 1 rad; the issue's bar: with history none above 0.3 m or 0.3 rad.\n\n",
        r.n
    );
    let mut rows = Vec::new();
    let mut row = |label: &str, p: &[f32], a: &[f32], e: Option<&[f32]>, raw: Option<&[f32]>| {
        rows.push(vec![
            label.to_string(),
            p.len().to_string(),
            format!("{:.3} / {:.3} / {:.3} / {:.2}", q(p, 0.5), q(p, 0.9), q(p, 0.99), q(p, 1.0)),
            format!("{:.1} %", 100.0 * share_over(p, 0.3)),
            format!("{:.3} / {:.3} / {:.3} / {:.2}", q(a, 0.5), q(a, 0.9), q(a, 0.99), q(a, 1.0)),
            format!("{:.1} %", 100.0 * share_over(a, 0.3)),
            e.map_or("—".into(), |e| format!("{:.3} / {:.2}", q(e, 0.5), q(e, 0.9))),
            raw.map_or("—".into(), |e| format!("{:.3} / {:.2}", q(e, 0.5), q(e, 0.9))),
        ]);
    };
    for f in &r.flights {
        row(&f.label, &f.position, &f.attitude, Some(&f.euler), Some(&f.raw_attitude));
    }
    for t in routines {
        row(&t.label, t.position, t.attitude, None, None);
    }
    out += &table(
        &[
            "flights",
            "n",
            "position jump (m): median / p90 / p99 / max",
            "> 0.3 m",
            "attitude jump (rad): median / p90 / p99 / max",
            "> 0.3 rad",
            "δθ_Euler (rad): median / p90",
            "raw δθ (rad): median / p90",
        ],
        &rows,
    );
    let find = |needle: &str| r.flights.iter().find(|f| f.label.contains(needle));
    if let (Some(w), Some(n)) = (find("shipped"), find("no history")) {
        let with_ok = q(&w.position, 1.0) <= 0.3 && q(&w.attitude, 1.0) <= 0.3;
        let fails = share_over(&n.position, 0.5) + share_over(&n.attitude, 1.0) > 0.0;
        out += &format!(
            "\nAgainst the issue: with history, the largest jump is {:.2} m and {:.2} rad ({} for \"none above 0.3 m or 0.3 rad\": {:.1} % and {:.1} % of the samples are above); without, {:.1} % of the samples jump more than 0.5 m and {:.1} % more than 1 rad ({} the paper's failure).\n",
            q(&w.position, 1.0),
            q(&w.attitude, 1.0),
            verdict(with_ok),
            100.0 * share_over(&w.position, 0.3),
            100.0 * share_over(&w.attitude, 0.3),
            100.0 * share_over(&n.position, 0.5),
            100.0 * share_over(&n.attitude, 1.0),
            if fails { "shows" } else { "**does not show**" }
        );
        if let Some(c) = attitude_cause(r) {
            out += &c;
        }
    }
    let mut cv = Canvas::new(1200, 900);
    let pos: Vec<Vec<f64>> = r.flights.iter().map(|f| f.position.iter().map(|x| *x as f64).collect()).collect();
    let att: Vec<Vec<f64>> = r.flights.iter().map(|f| f.attitude.iter().map(|x| *x as f64).collect()).collect();
    let color = |i: usize| colors::SERIES[i % colors::SERIES.len()];
    let groups_p: Vec<BoxGroup<'_>> = r
        .flights
        .iter()
        .zip(&pos)
        .enumerate()
        .map(|(i, (f, v))| BoxGroup { label: &f.label, values: v, color: color(i) })
        .collect();
    let groups_a: Vec<BoxGroup<'_>> = r
        .flights
        .iter()
        .zip(&att)
        .enumerate()
        .map(|(i, (f, v))| BoxGroup { label: &f.label, values: v, color: color(i) })
        .collect();
    box_plot(
        &mut cv,
        (0, 0, 600, 450),
        "Position jump at the junction",
        "m, log scale",
        &groups_p,
        true,
        &[(0.3, "0.3 m"), (0.5, "0.5 m")],
    );
    box_plot(
        &mut cv,
        (600, 0, 600, 450),
        "Attitude jump at the junction",
        "rad, log scale",
        &groups_a,
        true,
        &[(0.3, "0.3 rad"), (1.0, "1 rad")],
    );
    let xs: Vec<f64> = SERIES.map(|k| k as f64).collect();
    let series_pts: Vec<[Vec<(f64, f64)>; 2]> =
        r.flights.iter().map(|f| [0, 1].map(|c| xs.iter().zip(&f.series).map(|(x, s)| (*x, s[c])).collect())).collect();
    for c in 0..2 {
        let ss: Vec<Series<'_>> = r
            .flights
            .iter()
            .zip(&series_pts)
            .enumerate()
            .map(|(i, (f, p))| Series {
                label: &f.label,
                points: &p[c],
                color: colors::SERIES[i % colors::SERIES.len()],
            })
            .collect();
        line_chart(
            &mut cv,
            (600 * c as i64, 450, 600, 450),
            if c == 0 { "Median position jump by frame (m)" } else { "Median attitude jump by frame (rad)" },
            "frame (0 = the first generated, -2 and -1 inside the history)",
            &ss,
            true,
        );
    }
    cv.save(&dir.join("transitions.png"))?;
    out += "\n![Junction jumps with and without history](transitions.png)\n\n";
    let at = |f: &Flights, k: i64, c: usize| {
        SERIES.clone().position(|x| x == k).and_then(|i| f.series.get(i)).map_or(f64::NAN, |s| s[c])
    };
    let said: Vec<String> = r
        .flights
        .iter()
        .map(|f| {
            format!(
                "{} {:.3} m and {:.3} rad at the junction (frame 0), {:.3} m and {:.3} rad by frame {}",
                f.label,
                at(f, 0, 0),
                at(f, 0, 1),
                at(f, *SERIES.end(), 0),
                at(f, *SERIES.end(), 1),
                SERIES.end()
            )
        })
        .collect();
    out += &format!(
        "*What it shows.* Top: the junction's jumps per flight set (log scale; the lines are the issue's 0.3 and the paper's 0.5 m and 1 rad). Bottom: the median jump frame by frame, two frames inside the history and then the generated ones — {}.\n\n",
        said.join("; ")
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::make_frame;
    use nalgebra::Rotation3;

    /// Frames at constant velocity and constant body rate jump by nothing; a kink of the
    /// velocity by `d` jumps by `|d|` (times the step), a kink of the rate by its angle.
    #[test]
    fn a_jump_is_the_change_of_the_step_not_the_step() {
        let rz = |a: f64| *Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), a).matrix();
        let rx = |a: f64| *Rotation3::from_axis_angle(&nalgebra::Vector3::x_axis(), a).matrix();
        // 1 m per frame (10 m/s), rolling 0.4 rad per frame about the body x, yawed 0.3.
        let smooth: Vec<Frame> = (0..6)
            .map(|i| make_frame(false, &Vector3::new(i as f64, 0.0, 0.0), &(rz(0.3) * rx(0.4 * i as f64))))
            .collect();
        for j in 2..6 {
            let [p, a, _] = jumps(&smooth, j);
            assert!(p < 1e-6 && a < 1e-3, "frame {j}: {p} m, {a} rad");
        }
        let mut kinked = smooth.clone();
        kinked[5] = make_frame(false, &Vector3::new(5.0, 0.25, 0.0), &(rz(0.3) * rx(0.4 * 4.0 + 0.4 + 0.5)));
        let [p, a, e] = jumps(&kinked, 5);
        assert!((p - 0.25).abs() < 1e-6, "{p}");
        assert!((a - 0.5).abs() < 1e-3, "{a}");
        assert!(e > 0.4, "the Euler angles see the roll's kink too: {e}");
        assert_eq!(measure("x", None, &[kinked.clone(), smooth.clone()]).position.len(), 2);
    }
}
