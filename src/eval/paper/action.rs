//! Part 2, action conditioning: for each maneuver, 10 samples for one held-out primitive's
//! history and target with the maneuver given and without it (the paper's Power Loop figure,
//! drawn for all five), and the maneuver classifier's confusion over `per` held-out primitives
//! of each maneuver, with the maneuver given and without it (the target given in both).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::{Saved, provenance, table};
use crate::base::{Frame, frame_pos};
use crate::dataset::Primitive;
use crate::diffusion::sampler::{Conditions, Model, SampleError, truncate};
use crate::io::FileError;
use crate::maneuver::classify::{Classifier, NONE};
use crate::plot::{Canvas, View, colors};

/// Ten samples for one condition, with the maneuver and without.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Example {
    /// The maneuver.
    pub maneuver: String,
    /// History positions (m, relative to the start).
    pub history: Vec<[f64; 3]>,
    /// The target.
    pub target: [f64; 3],
    /// The expert's positions for these conditions.
    pub expert: Vec<[f64; 3]>,
    /// Samples with the maneuver given: positions, and the classifier's name.
    pub with: Vec<(Vec<[f64; 3]>, String)>,
    /// Samples without it.
    pub without: Vec<(Vec<[f64; 3]>, String)>,
}

/// Requested maneuver → name the classifier gave → count.
pub type Confusion = BTreeMap<String, BTreeMap<String, usize>>;

/// The part's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ActionResult {
    /// Held-out primitives per maneuver in the confusion matrices.
    pub per: usize,
    /// Seed.
    pub seed: u64,
    /// One example per maneuver.
    pub examples: Vec<Example>,
    /// With the maneuver given.
    pub with: Confusion,
    /// Without it (target only).
    pub without: Confusion,
    /// The classifier on the held-out expert primitives themselves.
    pub expert: Confusion,
    /// Largest tilt from upright (deg) of every sample with the maneuver given, by maneuver;
    /// and of the expert primitives.
    pub tilt: BTreeMap<String, [Vec<f64>; 2]>,
}

/// Positions rounded to the millimetre (for the figure).
fn positions(frames: &[Frame]) -> Vec<[f64; 3]> {
    frames.iter().map(|f| frame_pos(f).map(|x| (x * 1e3).round() / 1e3).into()).collect()
}

fn flown(p: &Primitive, s: &[Frame]) -> Vec<Frame> {
    let mut f = p.history.to_vec();
    f.extend_from_slice(truncate(s));
    f
}

/// Runs the part on `prims` (held-out primitives, `per` of each maneuver, in maneuver order).
pub fn run(
    model: &Model,
    prims: &[Primitive],
    classifier: &Classifier,
    seed: u64,
    mut on_batch: impl FnMut(&str),
) -> Result<ActionResult, SampleError> {
    let names = &model.file.actions;
    let cond = |p: &Primitive, action: bool| Conditions {
        history: p.history,
        target: Some(p.target),
        action: action.then_some(p.action),
    };
    let mut examples = Vec::new();
    for (a, name) in names.iter().enumerate() {
        let Some(p) = prims.iter().find(|p| p.action == a as u32) else { continue };
        let draw = |action: bool, s: u64| -> Result<Vec<(Vec<[f64; 3]>, String)>, SampleError> {
            let out = model.sample_each(&vec![cond(p, action); 10], s, |_, _| ControlFlow::Continue(()))?;
            Ok(out.iter().map(|o| (positions(truncate(o)), classifier.classify(&flown(p, o)).to_string())).collect())
        };
        let with = draw(true, seed.wrapping_add(a as u64 * 31 + 1))?;
        let without = draw(false, seed.wrapping_add(a as u64 * 31 + 2))?;
        examples.push(Example {
            maneuver: name.clone(),
            history: positions(&p.history),
            target: [p.target[0] as f64, p.target[1] as f64, p.target[2] as f64],
            expert: positions(p.real_frames()),
            with,
            without,
        });
        on_batch(&format!("example {name}"));
    }
    let mut matrices = [Confusion::new(), Confusion::new()];
    let mut tilt: BTreeMap<String, [Vec<f64>; 2]> = BTreeMap::new();
    let tilt_of = |f: &[Frame]| classifier.features(f).min_up.clamp(-1.0, 1.0).acos().to_degrees();
    for (k, action) in [true, false].into_iter().enumerate() {
        for (i, chunk) in prims.chunks(250).enumerate() {
            let conds: Vec<Conditions> = chunk.iter().map(|p| cond(p, action)).collect();
            let out = model.sample_each(&conds, seed.wrapping_add(1000 + 97 * i as u64 + k as u64), |_, _| {
                ControlFlow::Continue(())
            })?;
            for (p, o) in chunk.iter().zip(&out) {
                let f = flown(p, o);
                let asked = names[p.action as usize].clone();
                *matrices[k]
                    .entry(asked.clone())
                    .or_default()
                    .entry(classifier.classify(&f).to_string())
                    .or_insert(0) += 1;
                if action {
                    tilt.entry(asked).or_insert_with(|| [Vec::new(), Vec::new()])[0].push(tilt_of(&f));
                }
            }
            on_batch(if action { "confusion with the maneuver" } else { "confusion without" });
        }
    }
    let mut expert = Confusion::new();
    for p in prims {
        let asked = names[p.action as usize].clone();
        let f = p.flown_frames();
        *expert.entry(asked.clone()).or_default().entry(classifier.classify(&f).to_string()).or_insert(0) += 1;
        tilt.entry(asked).or_insert_with(|| [Vec::new(), Vec::new()])[1].push(tilt_of(&f));
    }
    let [with, without] = matrices;
    Ok(ActionResult { per: prims.len() / names.len().max(1), seed, examples, with, without, expert, tilt })
}

/// The share of `m`'s samples of each maneuver named as asked.
pub fn accuracy(m: &Confusion) -> BTreeMap<String, f64> {
    m.iter()
        .map(|(asked, named)| {
            let n: usize = named.values().sum();
            (asked.clone(), *named.get(asked).unwrap_or(&0) as f64 / n.max(1) as f64)
        })
        .collect()
}

fn matrix(m: &Confusion, order: &[String]) -> String {
    let cols: Vec<String> = order.iter().cloned().chain(std::iter::once(NONE.to_string())).collect();
    let header: Vec<String> = std::iter::once("asked ↓ / named →".to_string())
        .chain(cols.iter().cloned())
        .chain(std::iter::once("right".into()))
        .collect();
    let rows: Vec<Vec<String>> = order
        .iter()
        .filter_map(|asked| {
            let named = m.get(asked)?;
            let n: usize = named.values().sum();
            let mut row = vec![asked.clone()];
            for c in &cols {
                let k = *named.get(c).unwrap_or(&0);
                row.push(if c == asked { format!("**{k}**") } else { k.to_string() });
            }
            row.push(format!("{:.0} %", 100.0 * *named.get(asked).unwrap_or(&0) as f64 / n.max(1) as f64));
            Some(row)
        })
        .collect();
    table(&header.iter().map(String::as_str).collect::<Vec<_>>(), &rows)
}

fn panel(cv: &mut Canvas, rect: (f64, f64, f64, f64), e: &Example, with: bool) {
    let samples = if with { &e.with } else { &e.without };
    let v3 = |p: &[f64; 3]| Vector3::new(p[0], p[1], p[2]);
    let pts: Vec<Vector3<f64>> = samples
        .iter()
        .flat_map(|(s, _)| s.iter().map(v3))
        .chain(e.history.iter().map(v3))
        .chain(std::iter::once(v3(&e.target)))
        .collect();
    let view = View::fit(&pts, (rect.0, rect.1 + 16.0, rect.2, rect.3 - 16.0), -2.2, 0.45);
    let right = samples.iter().filter(|(_, n)| *n == e.maneuver).count();
    cv.text(
        rect.0 as i64 + 6,
        rect.1 as i64 + 4,
        &format!("{} {}: {right}/{} named so", e.maneuver, if with { "given" } else { "not given" }, samples.len()),
        1,
        colors::BLACK,
    );
    for (s, named) in samples {
        let c = if *named == e.maneuver { colors::BLUE } else { colors::RED };
        for w in s.windows(2) {
            cv.line(view.project(&v3(&w[0])), view.project(&v3(&w[1])), c, 1);
        }
    }
    for w in e.history.windows(2) {
        cv.line(view.project(&v3(&w[0])), view.project(&v3(&w[1])), colors::ORANGE, 3);
    }
    cv.dot(view.project(&v3(&e.target)), 4.0, colors::BLACK);
}

/// The report's section; writes `action_examples.png` into `dir`.
pub fn render(s: &Saved<ActionResult>, dir: &Path) -> Result<String, FileError> {
    let r = &s.result;
    let order: Vec<String> = r.examples.iter().map(|e| e.maneuver.clone()).collect();
    let mut out = "## 2. Action conditioning\n\n".to_string();
    out += &provenance(&s.meta);
    let (w, h) = (520.0, 300.0);
    let mut cv = Canvas::new((2.0 * w) as u32, (h * r.examples.len().max(1) as f64) as u32);
    for (i, e) in r.examples.iter().enumerate() {
        for (k, with) in [true, false].into_iter().enumerate() {
            let rect = (k as f64 * w, i as f64 * h, w, h);
            panel(&mut cv, rect, e, with);
            cv.line((rect.0, rect.1), (rect.0 + w, rect.1), colors::GRID, 1);
            cv.line((rect.0, rect.1), (rect.0, rect.1 + h), colors::GRID, 1);
        }
    }
    cv.save(&dir.join("action_examples.png"))?;
    let line = |e: &Example, with: bool| {
        let v = if with { &e.with } else { &e.without };
        v.iter().filter(|(_, n)| *n == e.maneuver).count()
    };
    out += "\nTen samples for one held-out primitive's history and target per maneuver, the maneuver given (left) and not (right): blue where the classifier names the sample as the maneuver, red where not; orange the history, black the target.\n\n";
    out += &table(
        &["maneuver", "given: named so", "not given: named so", "not given: named instead"],
        &r.examples
            .iter()
            .map(|e| {
                let mut other: BTreeMap<&str, usize> = BTreeMap::new();
                for (_, n) in e.without.iter().filter(|(_, n)| *n != e.maneuver) {
                    *other.entry(n).or_insert(0) += 1;
                }
                vec![
                    e.maneuver.clone(),
                    format!("{} / {}", line(e, true), e.with.len()),
                    format!("{} / {}", line(e, false), e.without.len()),
                    other.iter().map(|(n, k)| format!("{n} {k}")).collect::<Vec<_>>().join(", "),
                ]
            })
            .collect::<Vec<_>>(),
    );
    out += "\n![Ten samples per maneuver, given and not](action_examples.png)\n\n";
    {
        let total: usize = r.examples.iter().map(|e| e.with.len()).sum();
        let (given, not): (usize, usize) =
            r.examples.iter().map(|e| (line(e, true), line(e, false))).fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let mut instead: BTreeMap<&str, usize> = BTreeMap::new();
        for e in &r.examples {
            for (_, n) in e.without.iter().filter(|(_, n)| *n != e.maneuver) {
                *instead.entry(n).or_insert(0) += 1;
            }
        }
        let top = instead
            .iter()
            .max_by_key(|(_, k)| **k)
            .map(|(n, k)| format!(" ({n} most often, {k} times)"))
            .unwrap_or_default();
        out += &format!(
            "*What it shows.* Each row one maneuver's conditions: with the maneuver given (left), {given} of the {total} samples in all are named as asked and follow one shape; without it (right), {not} of {total} — the model flies whatever the history and target suit{top}, so the action, not the target, chooses the maneuver.\n\n"
        );
    }
    out += &format!(
        "The classifier's names for {} held-out primitives' conditions per maneuver, **with the maneuver given**:\n\n",
        r.per
    );
    out += &matrix(&r.with, &order);
    out += "\n**Without it** (target and history only):\n\n";
    out += &matrix(&r.without, &order);
    out += "\nThe classifier on the held-out expert primitives themselves (its own ceiling):\n\n";
    out += &matrix(&r.expert, &order);
    out += "\n";
    Ok(out)
}
