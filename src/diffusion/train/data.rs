//! The training data in normalized space, its batches, and each step's random draws (seeded by
//! the step, so a resumed run draws what an uninterrupted one would).

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::super::model::seeded_normal;
use super::super::schedule::Schedule;
use super::{Normalizer, TrainConfig};
use crate::base::FRAME_DIM;
use crate::dataset::store::Records;
use crate::dataset::{HISTORY, HORIZON, NO_ACTION};

/// One batch of training inputs in normalized space.
pub(super) struct TrainBatch {
    pub(super) history: Tensor,
    pub(super) x0: Tensor,
    /// 1 where frame `i+1` is real (the velocity loss's mask), `[B, 59, 1]`.
    pub(super) vel_mask: Tensor,
    /// 1 at the last real frame of each sample whose target is given, `[B, 60, 1]`.
    pub(super) end_mask: Tensor,
    /// 1 at the first frame of each sample that sees its history, `[B, 60, 1]`.
    pub(super) start_mask: Tensor,
    pub(super) target: Tensor,
    pub(super) target_mask: Tensor,
    pub(super) action: Tensor,
}

/// The training data: the records in normalized space, by split.
pub struct TrainData {
    pub(super) records: Records,
    pub(super) norm: Normalizer,
    pub(super) train: Vec<usize>,
    pub(super) validation: Vec<usize>,
    pub(super) actions: usize,
}

impl TrainData {
    /// Normalizes `records` with `norm`.
    pub fn new(mut records: Records, norm: Normalizer, actions: usize) -> TrainData {
        norm.frames_to_unit(&mut records.history);
        norm.frames_to_unit(&mut records.frames);
        norm.targets_to_unit(&mut records.target);
        let train = (0..records.len()).filter(|&i| records.split[i] == 0).collect();
        let validation = (0..records.len()).filter(|&i| records.split[i] != 0).collect();
        TrainData { records, norm, train, validation, actions }
    }

    /// The cumulative sampling weights of the training rows under `weights` (by action id;
    /// rows without an action weigh 1), or `None` for uniform sampling (no weights). An error
    /// names the field when no training row has any weight.
    pub(super) fn cumulative_weights(&self, weights: &[f64]) -> Result<Option<Vec<f64>>, String> {
        if weights.is_empty() {
            return Ok(None);
        }
        let mut acc = 0.0;
        let cum: Vec<f64> = self
            .train
            .iter()
            .map(|&i| {
                acc += weights.get(self.records.action[i] as usize).copied().unwrap_or(1.0);
                acc
            })
            .collect();
        if acc <= 0.0 {
            return Err("action_weights: every training primitive has weight 0".into());
        }
        Ok(Some(cum))
    }

    /// Training and validation rows.
    pub fn sizes(&self) -> (usize, usize) {
        (self.train.len(), self.validation.len())
    }

    /// The normalizer.
    pub fn normalizer(&self) -> &Normalizer {
        &self.norm
    }

    pub(super) fn batch(
        &self,
        rows: &[usize],
        drops: &[(bool, bool)],
        with_history: bool,
        dev: &Device,
    ) -> candle_core::Result<TrainBatch> {
        let b = rows.len();
        let r = &self.records;
        let mut h = Vec::with_capacity(b * HISTORY * FRAME_DIM);
        let mut x = Vec::with_capacity(b * HORIZON * FRAME_DIM);
        let mut vm = Vec::with_capacity(b * (HORIZON - 1));
        let mut em = Vec::with_capacity(b * HORIZON);
        let mut sm = Vec::with_capacity(b * HORIZON);
        let mut tg = Vec::with_capacity(b * 3);
        let mut tm = Vec::with_capacity(b);
        let mut ac = Vec::with_capacity(b);
        for (&i, &(drop_t, drop_a)) in rows.iter().zip(drops) {
            if with_history {
                h.extend_from_slice(&r.history[i * HISTORY * FRAME_DIM..(i + 1) * HISTORY * FRAME_DIM]);
            } else {
                h.extend(std::iter::repeat_n(0f32, HISTORY * FRAME_DIM));
            }
            x.extend_from_slice(&r.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM]);
            let len = r.length[i] as usize;
            vm.extend((1..HORIZON).map(|k| if k < len { 1f32 } else { 0.0 }));
            em.extend((0..HORIZON).map(|k| if !drop_t && k + 1 == len.clamp(1, HORIZON) { 1f32 } else { 0.0 }));
            sm.extend((0..HORIZON).map(|k| if with_history && k == 0 { 1f32 } else { 0.0 }));
            tg.extend_from_slice(&r.target[i * 3..i * 3 + 3]);
            tm.push(if drop_t { 0f32 } else { 1.0 });
            let a = r.action[i];
            ac.push(if drop_a || a == NO_ACTION || a as usize >= self.actions { self.actions as u32 } else { a });
        }
        Ok(TrainBatch {
            history: Tensor::from_vec(h, (b, HISTORY, FRAME_DIM), dev)?,
            x0: Tensor::from_vec(x, (b, HORIZON, FRAME_DIM), dev)?,
            vel_mask: Tensor::from_vec(vm, (b, HORIZON - 1, 1), dev)?,
            end_mask: Tensor::from_vec(em, (b, HORIZON, 1), dev)?,
            start_mask: Tensor::from_vec(sm, (b, HORIZON, 1), dev)?,
            target: Tensor::from_vec(tg, (b, 3), dev)?,
            target_mask: Tensor::from_vec(tm, b, dev)?,
            action: Tensor::from_vec(ac, b, dev)?,
        })
    }
}

/// The step's random draws.
pub(super) struct Draws {
    pub(super) rows: Vec<usize>,
    pub(super) k: Vec<u32>,
    pub(super) drops: Vec<(bool, bool)>,
    pub(super) noise: Vec<f32>,
}

/// The step's draws: rows of `pool`, uniformly or, with `cum` (the pool's cumulative weights,
/// [`TrainData::cumulative_weights`]), in proportion to their weights.
pub(super) fn draws(cfg: &TrainConfig, step: usize, pool: &[usize], cum: Option<&[f64]>) -> Draws {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step as u64);
    let rows = (0..cfg.batch)
        .map(|_| match cum {
            None => pool[rng.random_range(0..pool.len())],
            Some(c) => {
                let u = rng.random_range(0.0..c[c.len() - 1]);
                pool[c.partition_point(|&x| x <= u).min(pool.len() - 1)]
            }
        })
        .collect();
    let k = (0..cfg.batch).map(|_| rng.random_range(0..cfg.diffusion_steps as u32)).collect();
    let drops = (0..cfg.batch).map(|_| (rng.random_bool(cfg.drop_target), rng.random_bool(cfg.drop_action))).collect();
    let noise = seeded_normal(cfg.batch * HORIZON * FRAME_DIM, rng.random());
    Draws { rows, k, drops, noise }
}

/// `x_k = √ᾱ_k x⁰ + √(1−ᾱ_k) ε` per sample.
pub(super) fn noised(x0: &Tensor, k: &[u32], noise: Vec<f32>, s: &Schedule) -> candle_core::Result<Tensor> {
    let b = k.len();
    let dev = x0.device();
    let (a, c): (Vec<f32>, Vec<f32>) =
        k.iter().map(|&k| s.q_coefficients(k as usize)).map(|(a, c)| (a as f32, c as f32)).unzip();
    let a = Tensor::from_vec(a, (b, 1, 1), dev)?;
    let c = Tensor::from_vec(c, (b, 1, 1), dev)?;
    let eps = Tensor::from_vec(noise, x0.shape(), dev)?;
    x0.broadcast_mul(&a)? + eps.broadcast_mul(&c)?
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_anchor_masks_mark_the_last_real_frame_of_targeted_samples_and_the_first_with_history()
    -> candle_core::Result<()> {
        let mut r = Records::default();
        for (length, action) in [(3u32, 0u32), (HORIZON as u32, 1)] {
            let p = crate::dataset::Primitive {
                history: [[0.0; FRAME_DIM]; HISTORY],
                frames: [[0.0; FRAME_DIM]; HORIZON],
                target: [1.0, 2.0, 3.0],
                action,
                length,
            };
            r.push(&p, 0, 0);
        }
        let norm = Normalizer::fit(&r);
        let data = TrainData::new(r, norm, 5);
        let b = data.batch(&[0, 1, 0], &[(false, false), (false, true), (true, false)], true, &Device::Cpu)?;
        let m = b.end_mask.squeeze(2)?.to_vec2::<f32>()?;
        let ones = |row: &[f32]| row.iter().enumerate().filter(|(_, v)| **v == 1.0).map(|(i, _)| i).collect::<Vec<_>>();
        assert_eq!(ones(&m[0]), vec![2]);
        assert_eq!(ones(&m[1]), vec![HORIZON - 1]);
        assert!(ones(&m[2]).is_empty(), "a dropped target has no terminal term");
        let s = b.start_mask.squeeze(2)?.to_vec2::<f32>()?;
        assert!(s.iter().all(|row| ones(row) == vec![0]));
        let b = data.batch(&[0], &[(false, false)], false, &Device::Cpu)?;
        assert_eq!(b.start_mask.sum_all()?.to_scalar::<f32>()?, 0.0, "no history, no start term");
        Ok(())
    }

    #[test]
    fn action_weights_draw_each_maneuver_in_proportion() {
        let mut r = Records::default();
        // 400 primitives of each of 5 maneuvers, and 400 without an action.
        for i in 0..2400u32 {
            let action = if i % 6 == 5 { NO_ACTION } else { i % 6 };
            let p = crate::dataset::Primitive {
                history: [[0.0; FRAME_DIM]; HISTORY],
                frames: [[0.0; FRAME_DIM]; HORIZON],
                target: [1.0, 2.0, 3.0],
                action,
                length: 10,
            };
            r.push(&p, 0, 0);
        }
        let norm = Normalizer::fit(&r);
        let data = TrainData::new(r, norm, 5);
        let cfg = TrainConfig { batch: 4000, action_weights: vec![1.0, 2.0, 0.0, 1.0, 4.0], ..Default::default() };
        assert!(cfg.validate().is_ok());
        let cum = data.cumulative_weights(&cfg.action_weights).unwrap();
        let d = draws(&cfg, 3, &data.train, cum.as_deref());
        let share =
            |a: u32| d.rows.iter().filter(|&&i| data.records.action[i] == a).count() as f64 / d.rows.len() as f64;
        // Weights 1, 2, 0, 1, 4 and 1 (no action): shares 1/9, 2/9, 0, 1/9, 4/9, 1/9.
        for (a, want) in
            [(0, 1.0 / 9.0), (1, 2.0 / 9.0), (2, 0.0), (3, 1.0 / 9.0), (4, 4.0 / 9.0), (NO_ACTION, 1.0 / 9.0)]
        {
            assert!((share(a) - want).abs() < 0.025, "action {a}: share {} vs {want}", share(a));
        }
        // Reproducible, and no weights is uniform sampling as before.
        assert_eq!(draws(&cfg, 3, &data.train, cum.as_deref()).rows, d.rows);
        assert!(data.cumulative_weights(&[]).unwrap().is_none());
        // Bad weights name the field.
        let e = TrainConfig { action_weights: vec![1.0; 3], ..Default::default() }.validate().unwrap_err();
        assert!(e.starts_with("action_weights:"), "{e}");
        let e = TrainConfig { action_weights: vec![1.0, f64::NAN, 1.0, 1.0, 1.0], ..Default::default() }
            .validate()
            .unwrap_err();
        assert!(e.starts_with("action_weights[1]"), "{e}");
        assert!(data.cumulative_weights(&[0.0; 5]).is_ok(), "the primitives without an action still weigh 1");
    }
}
