//! The model's quality bars (issue "The AeroDM model and its training"), measured on held-out
//! data with a trained model: target conditioning (in distribution, near out of distribution,
//! unconditional), action conditioning (the dataset's maneuver classifier on the samples),
//! transitions (the first frame against the history), lengths (the flag), and dynamics
//! (proper rotations; the thrust direction implied by the positions against the generated
//! body z).
//!
//! **Held out** = the validation split: primitives of grid targets never seen in training.
//! **Near out of distribution** = those targets pushed 15–50 % further out horizontally, the
//! same relative reach as the paper's `[9, 12] × [−9, 9]` beyond its `[0, 8] × [−6, 6]` grid.

use std::collections::BTreeMap;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::sampler::{Conditions, Model, SampleError, truncate};
use crate::base::{DT, ErrorStats, Frame, frame_body_z, frame_pos, stats};
use crate::dataset::Primitive;
use crate::dataset::store::Records;
use crate::flight::rotation::r6_to_matrix;
use crate::maneuver::classify::{Classifier, Features};

/// Transition metrics.
#[derive(Debug, Clone, Serialize)]
pub struct Transition {
    /// Distance (m) of the first generated frame from where the history's last velocity
    /// puts it.
    pub position_jump: ErrorStats,
    /// Share of samples with a jump ≤ 0.15 m.
    pub share_position_within_0_15: f64,
    /// Rotation angle (rad) between the last history attitude and the first generated one.
    pub attitude_jump: ErrorStats,
    /// Share with ≤ 0.3 rad.
    pub share_attitude_within_0_3: f64,
}

/// Length of the generated primitives against the expert's, per maneuver.
#[derive(Debug, Clone, Serialize)]
pub struct Lengths {
    /// Median generated length (frames).
    pub generated_median: f64,
    /// Median expert length of the same held-out primitives.
    pub expert_median: f64,
    /// Generated / expert.
    pub ratio: f64,
}

/// The classifier's features of the samples against the expert's, per maneuver (medians):
/// where a maneuver is misnamed, which feature is off.
#[derive(Debug, Clone, Serialize)]
pub struct Shape {
    /// Largest tilt from upright (deg): generated, expert.
    pub max_tilt_deg: [f64; 2],
    /// Longest hold near 90° bank (s): generated, expert.
    pub bank_hold_s: [f64; 2],
    /// Share of samples inverted somewhere: generated, expert.
    pub inverted: [f64; 2],
}

/// One held-out primitive of a maneuver against the sample conditioned on its history,
/// target and action: what the classifier measured on each, what it named the sample, and
/// both flights' frames.
#[derive(Debug, Clone, Serialize)]
pub struct Pair {
    /// The requested maneuver (the expert's).
    pub maneuver: String,
    /// Index among the held-out primitives.
    pub index: usize,
    /// The target (m, relative to the start).
    pub target: [f32; 3],
    /// Real frames: generated (by the flag), expert.
    pub length: [usize; 2],
    /// Terminal error (m).
    pub terminal_error: f64,
    /// The classifier's name for the sample.
    pub named: String,
    /// Features of the generated flight (history + real frames).
    pub generated: Features,
    /// Features of the expert flight.
    pub expert: Features,
    /// The history frames (`[s, x, y, z, r6]`, relative to the start).
    pub history: Vec<Frame>,
    /// The sample's real frames.
    pub generated_frames: Vec<Frame>,
    /// The expert's real frames.
    pub expert_frames: Vec<Frame>,
}

/// Dynamics metrics.
#[derive(Debug, Clone, Serialize)]
pub struct Dynamics {
    /// Largest deviation of a generated 6-D rotation from two orthonormal columns.
    pub max_r6_orthonormality_error: f64,
    /// Median of that deviation.
    pub median_r6_orthonormality_error: f64,
    /// Share of decoded rotations with determinant +1 (within 1e-4).
    pub share_proper: f64,
    /// Angle (deg) between the acceleration plus gravity from second differences of the
    /// positions and the generated body z, over frames where that acceleration exceeds
    /// 2 m/s² (below, the direction is undefined).
    pub thrust_angle_deg: ErrorStats,
    /// Share of those frames within 25°.
    pub share_thrust_within_25deg: f64,
    /// The same share on the expert frames (the finite differences' own error at 0.1 s).
    pub expert_share_thrust_within_25deg: f64,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Held-out primitives used per maneuver.
    pub per_maneuver: usize,
    /// Terminal error (m) with target and action.
    pub target_in_distribution: ErrorStats,
    /// Diagnostic: distance of the closest real frame to the target (in distribution).
    pub target_closest: ErrorStats,
    /// Diagnostic: distance of the first padding frame (which repeats the last real state in
    /// the data) to the target, over samples that have padding.
    pub target_padding: ErrorStats,
    /// Diagnostic: generated minus expert length (frames), in distribution.
    pub length_error: ErrorStats,
    /// Terminal error with the targets pushed out.
    pub target_near_ood: ErrorStats,
    /// Terminal error with the target dropped (action kept).
    pub target_unconditional: ErrorStats,
    /// Share of samples the classifier names as the requested maneuver.
    pub action_accuracy: BTreeMap<String, f64>,
    /// What the classifier named the samples of each requested maneuver (name → count).
    pub action_confusion: BTreeMap<String, BTreeMap<String, usize>>,
    /// Why the misnamed samples of each requested maneuver were not named it: how many failed
    /// each check of its signature (a sample may fail several; `named_earlier`: it passed
    /// them all but an earlier maneuver's signature held first).
    pub action_misses: BTreeMap<String, BTreeMap<String, usize>>,
    /// The classifier's features, generated against expert.
    pub shapes: BTreeMap<String, Shape>,
    /// Transitions.
    pub transition: Transition,
    /// Lengths.
    pub lengths: BTreeMap<String, Lengths>,
    /// Dynamics.
    pub dynamics: Dynamics,
    /// Every action-conditioned pair, for a closer look (`eval-model --pairs`); not part of
    /// the report's JSON.
    #[serde(skip)]
    pub pairs: Vec<Pair>,
}

/// The held-out maneuver primitives: up to `per` of each maneuver, spread evenly.
pub fn held_out(r: &Records, actions: usize, per: usize) -> Vec<Primitive> {
    let mut out = Vec::new();
    for a in 0..actions as u32 {
        let idx: Vec<usize> = (0..r.len()).filter(|&i| r.split[i] != 0 && r.action[i] == a).collect();
        let step = (idx.len() / per.max(1)).max(1);
        out.extend(idx.iter().step_by(step).take(per).map(|&i| r.get(i)));
    }
    out
}

fn terminal_error(frames: &[Frame], target: [f32; 3]) -> f64 {
    let last = frame_pos(truncate(frames).last().unwrap_or(&frames[0]));
    (last - Vector3::new(target[0] as f64, target[1] as f64, target[2] as f64)).norm()
}

/// Samples every condition in batches of `batch`.
fn run(m: &Model, conds: &[Conditions], seed: u64, batch: usize) -> Result<Vec<Vec<Frame>>, SampleError> {
    let mut out = Vec::with_capacity(conds.len());
    for (i, c) in conds.chunks(batch.max(1)).enumerate() {
        out.extend(m.sample_each(c, seed.wrapping_add(i as u64 * 7919), |_, _| std::ops::ControlFlow::Continue(()))?);
    }
    Ok(out)
}

/// Transition metrics of samples against their histories.
pub fn transitions(prims: &[Primitive], samples: &[Vec<Frame>]) -> Transition {
    let (mut dp, mut da) = (Vec::new(), Vec::new());
    for (p, s) in prims.iter().zip(samples) {
        let h4 = frame_pos(&p.history[4]);
        let h3 = frame_pos(&p.history[3]);
        let predicted = h4 + (h4 - h3);
        dp.push((frame_pos(&s[0]) - predicted).norm());
        let r0 = crate::base::frame_rot(&p.history[4]);
        let r1 = crate::base::frame_rot(&s[0]);
        da.push(crate::flight::rotation::rotation_angle(&r0, &r1));
    }
    let share = |v: &[f64], t: f64| v.iter().filter(|x| **x <= t).count() as f64 / v.len().max(1) as f64;
    Transition {
        share_position_within_0_15: share(&dp, 0.15),
        share_attitude_within_0_3: share(&da, 0.3),
        position_jump: stats(dp),
        attitude_jump: stats(da),
    }
}

/// Angles (deg) between finite-difference thrust and body z over real frames.
pub fn thrust_angles(frames: &[Frame]) -> Vec<f64> {
    let g = Vector3::new(0.0, 0.0, crate::flight::Quadrotor::default().gravity);
    let mut out = Vec::new();
    for w in frames.windows(3) {
        let (a, b, c) = (frame_pos(&w[0]), frame_pos(&w[1]), frame_pos(&w[2]));
        let acc = (c - 2.0 * b + a) / (DT * DT) + g;
        if acc.norm() < 2.0 {
            continue;
        }
        let z = frame_body_z(&w[1]);
        out.push(crate::flight::rotation::angle_between(&acc.normalize(), &z).to_degrees());
    }
    out
}

fn orthonormality_error(f: &Frame) -> f64 {
    let a = Vector3::new(f[4] as f64, f[5] as f64, f[6] as f64);
    let b = Vector3::new(f[7] as f64, f[8] as f64, f[9] as f64);
    (a.norm() - 1.0).abs().max((b.norm() - 1.0).abs()).max(a.dot(&b).abs())
}

/// Evaluates `m` on `per` held-out primitives of each maneuver of `r`.
pub fn evaluate(
    m: &Model,
    r: &Records,
    classifier: &Classifier,
    per: usize,
    seed: u64,
    batch: usize,
) -> Result<Report, SampleError> {
    let actions = m.file.actions.len();
    let prims = held_out(r, actions, per);
    let cond =
        |p: &Primitive, target: Option<[f32; 3]>| Conditions { history: p.history, target, action: Some(p.action) };
    let full: Vec<Conditions> = prims.iter().map(|p| cond(p, Some(p.target))).collect();
    let samples = run(m, &full, seed, batch)?;
    let terminal: Vec<f64> = prims.iter().zip(&samples).map(|(p, s)| terminal_error(s, p.target)).collect();
    let target_in_distribution = stats(terminal.clone());
    let tv = |t: [f32; 3]| Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64);
    let target_closest = stats(
        prims
            .iter()
            .zip(&samples)
            .map(|(p, s)| {
                truncate(s).iter().map(|f| (frame_pos(f) - tv(p.target)).norm()).fold(f64::INFINITY, f64::min)
            })
            .collect(),
    );
    let target_padding = stats(
        prims
            .iter()
            .zip(&samples)
            .filter_map(|(p, s)| {
                let n = truncate(s).len();
                s.get(n).map(|f| (frame_pos(f) - tv(p.target)).norm())
            })
            .collect(),
    );
    let length_error =
        stats(prims.iter().zip(&samples).map(|(p, s)| truncate(s).len() as f64 - p.length as f64).collect());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00d);
    let pushed: Vec<[f32; 3]> = prims
        .iter()
        .map(|p| {
            let k = rng.random_range(1.15f32..1.5);
            [p.target[0] * k, p.target[1] * k, p.target[2]]
        })
        .collect();
    let ood: Vec<Conditions> = prims.iter().zip(&pushed).map(|(p, t)| cond(p, Some(*t))).collect();
    let ood_samples = run(m, &ood, seed + 1, batch)?;
    let target_near_ood = stats(pushed.iter().zip(&ood_samples).map(|(t, s)| terminal_error(s, *t)).collect());
    let unc: Vec<Conditions> = prims.iter().map(|p| cond(p, None)).collect();
    let unc_samples = run(m, &unc, seed + 2, batch)?;
    let target_unconditional =
        stats(prims.iter().zip(&unc_samples).map(|(p, s)| terminal_error(s, p.target)).collect());

    let mut action_accuracy = BTreeMap::new();
    let mut action_confusion: BTreeMap<String, BTreeMap<String, usize>> = BTreeMap::new();
    let mut action_misses: BTreeMap<String, BTreeMap<String, usize>> = BTreeMap::new();
    let mut shapes = BTreeMap::new();
    let mut lengths = BTreeMap::new();
    let mut detail = Vec::new();
    for (a, name) in m.file.actions.iter().enumerate() {
        let pairs: Vec<(usize, &Primitive, &Vec<Frame>)> = prims
            .iter()
            .zip(&samples)
            .enumerate()
            .filter(|(_, (p, _))| p.action == a as u32)
            .map(|(i, (p, s))| (i, p, s))
            .collect();
        if pairs.is_empty() {
            continue;
        }
        // One feature pass per pair: the generated flight (history + truncated sample) and the
        // expert's; the classifier's name comes from the same features.
        let (gen_f, exp_f): (Vec<Features>, Vec<Features>) = pairs
            .iter()
            .map(|(_, p, s)| {
                let mut flown: Vec<Frame> = p.history.to_vec();
                flown.extend_from_slice(truncate(s));
                (classifier.features(&flown), classifier.features(&p.flown_frames()))
            })
            .unzip();
        let named: Vec<&str> = gen_f.iter().map(|f| classifier.name(f)).collect();
        for (((i, p, s), (g, e)), n) in pairs.iter().zip(gen_f.iter().zip(&exp_f)).zip(&named) {
            detail.push(Pair {
                maneuver: name.clone(),
                index: *i,
                target: p.target,
                length: [truncate(s).len(), p.length as usize],
                terminal_error: terminal[*i],
                named: n.to_string(),
                generated: g.clone(),
                expert: e.clone(),
                history: p.history.to_vec(),
                generated_frames: truncate(s).to_vec(),
                expert_frames: p.real_frames().to_vec(),
            });
        }
        let right = named.iter().filter(|n| **n == name.as_str()).count();
        action_accuracy.insert(name.clone(), right as f64 / pairs.len() as f64);
        let med = |v: &[Features], f: &dyn Fn(&Features) -> f64| stats(v.iter().map(f).collect()).median;
        let tilt = |f: &Features| f.min_up.clamp(-1.0, 1.0).acos().to_degrees();
        let hold = |f: &Features| f.bank_hold_s;
        let share_inv = |v: &[Features]| v.iter().filter(|f| f.apex.is_some()).count() as f64 / v.len().max(1) as f64;
        shapes.insert(
            name.clone(),
            Shape {
                max_tilt_deg: [med(&gen_f, &tilt), med(&exp_f, &tilt)],
                bank_hold_s: [med(&gen_f, &hold), med(&exp_f, &hold)],
                inverted: [share_inv(&gen_f), share_inv(&exp_f)],
            },
        );
        let misses = action_misses.entry(name.clone()).or_default();
        for (f, _) in gen_f.iter().zip(&named).filter(|(_, n)| **n != name.as_str()) {
            let failed = match classifier.misses(name, f) {
                None => vec!["no_signature"],
                Some(v) if v.is_empty() => vec!["named_earlier"],
                Some(v) => v,
            };
            for check in failed {
                *misses.entry(check.to_string()).or_insert(0) += 1;
            }
        }
        let counts = action_confusion.entry(name.clone()).or_default();
        for n in named {
            *counts.entry(n.to_string()).or_insert(0) += 1;
        }
        let generated = stats(pairs.iter().map(|(_, _, s)| truncate(s).len() as f64).collect()).median;
        let exp = stats(pairs.iter().map(|(_, p, _)| p.length as f64).collect()).median;
        lengths
            .insert(name.clone(), Lengths { generated_median: generated, expert_median: exp, ratio: generated / exp });
    }
    let transition = transitions(&prims, &samples);

    let mut ortho = Vec::new();
    let mut proper = 0usize;
    let mut total = 0usize;
    let mut angles = Vec::new();
    let mut expert_angles = Vec::new();
    for (p, s) in prims.iter().zip(&samples) {
        let real = truncate(s);
        for f in real {
            ortho.push(orthonormality_error(f));
            let r6: [f64; 6] = std::array::from_fn(|j| f[4 + j] as f64);
            total += 1;
            proper += usize::from((r6_to_matrix(&r6).determinant() - 1.0).abs() < 1e-4);
        }
        angles.extend(thrust_angles(real));
        expert_angles.extend(thrust_angles(p.real_frames()));
    }
    let share25 = |v: &[f64]| v.iter().filter(|x| **x <= 25.0).count() as f64 / v.len().max(1) as f64;
    let ortho_stats = stats(ortho.clone());
    let dynamics = Dynamics {
        max_r6_orthonormality_error: ortho.iter().copied().fold(0.0, f64::max),
        median_r6_orthonormality_error: ortho_stats.median,
        share_proper: proper as f64 / total.max(1) as f64,
        share_thrust_within_25deg: share25(&angles),
        expert_share_thrust_within_25deg: share25(&expert_angles),
        thrust_angle_deg: stats(angles),
    };
    Ok(Report {
        per_maneuver: per,
        target_in_distribution,
        target_closest,
        target_padding,
        length_error,
        target_near_ood,
        target_unconditional,
        action_accuracy,
        action_confusion,
        action_misses,
        shapes,
        transition,
        lengths,
        dynamics,
        pairs: detail,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::FRAME_DIM;

    #[test]
    fn percentiles_and_thrust_angles() {
        let s = stats((1..=10).map(|x| x as f64).collect());
        assert_eq!((s.n, s.median, s.p90), (10, 6.0, 9.0));
        // Hovering frames (no acceleration): thrust = gravity, body z up → 0°.
        let mut f = [0f32; FRAME_DIM];
        f[4] = 1.0;
        f[8] = 1.0;
        let a = thrust_angles(&[f, f, f]);
        assert_eq!(a.len(), 1);
        assert!(a[0] < 1e-6);
    }
}
