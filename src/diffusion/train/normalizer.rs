//! The per-channel standardization of frames and targets the network is trained and sampled in.

use serde::{Deserialize, Serialize};

use crate::base::FRAME_DIM;
use crate::dataset::store::Records;
use crate::dataset::{HISTORY, HORIZON};

/// Per-channel standardization of frames and targets (z-scores over the training frames), and
/// the box the normalized training data fills, per channel, to which the sampler clamps its x⁰
/// predictions (MPD clamps to its limits box the same way).
///
/// Why not MPD's min/max map to `[−1, 1]`: a few primitives reach 27 m from their start while
/// the positions' standard deviation is 4.2 m, so min/max would squeeze the positions into a
/// sixth of the range and the loss would all but ignore a 0.3 m error next to the rotation
/// channels (measured: a first run's samples sat at a constant position after 500 steps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Per frame channel mean.
    pub frame_mean: [f32; FRAME_DIM],
    /// Per frame channel standard deviation.
    pub frame_std: [f32; FRAME_DIM],
    /// Per frame channel `[min, max]` of the normalized training frames and histories.
    pub frame_box: [[f32; 2]; FRAME_DIM],
    /// Per target coordinate mean.
    pub target_mean: [f32; 3],
    /// Per target coordinate standard deviation.
    pub target_std: [f32; 3],
}

impl Normalizer {
    /// The statistics of the given records' training rows.
    pub fn fit(r: &Records) -> Normalizer {
        let mut sum = [0f64; FRAME_DIM];
        let mut sq = [0f64; FRAME_DIM];
        let mut n = 0f64;
        let mut tsum = [0f64; 3];
        let mut tsq = [0f64; 3];
        let mut tn = 0f64;
        let train = || (0..r.len()).filter(|&i| r.split[i] == 0);
        for i in train() {
            for row in r.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM].chunks(FRAME_DIM) {
                for c in 0..FRAME_DIM {
                    sum[c] += row[c] as f64;
                    sq[c] += (row[c] as f64).powi(2);
                }
                n += 1.0;
            }
            for c in 0..3 {
                let v = r.target[i * 3 + c] as f64;
                tsum[c] += v;
                tsq[c] += v * v;
            }
            tn += 1.0;
        }
        let stat = |s: f64, q: f64, n: f64| {
            let m = if n > 0.0 { s / n } else { 0.0 };
            let sd = if n > 0.0 { (q / n - m * m).max(0.0).sqrt() } else { 1.0 };
            (m as f32, if sd > 1e-6 { sd as f32 } else { 1.0 })
        };
        let mut frame_mean = [0f32; FRAME_DIM];
        let mut frame_std = [1f32; FRAME_DIM];
        for c in 0..FRAME_DIM {
            (frame_mean[c], frame_std[c]) = stat(sum[c], sq[c], n);
        }
        let mut target_mean = [0f32; 3];
        let mut target_std = [1f32; 3];
        for c in 0..3 {
            (target_mean[c], target_std[c]) = stat(tsum[c], tsq[c], tn);
        }
        let mut frame_box = [[f32::INFINITY, f32::NEG_INFINITY]; FRAME_DIM];
        for i in train() {
            let rows = r.history[i * HISTORY * FRAME_DIM..(i + 1) * HISTORY * FRAME_DIM]
                .chunks(FRAME_DIM)
                .chain(r.frames[i * HORIZON * FRAME_DIM..(i + 1) * HORIZON * FRAME_DIM].chunks(FRAME_DIM));
            for row in rows {
                for c in 0..FRAME_DIM {
                    let u = (row[c] - frame_mean[c]) / frame_std[c];
                    frame_box[c][0] = frame_box[c][0].min(u);
                    frame_box[c][1] = frame_box[c][1].max(u);
                }
            }
        }
        for b in frame_box.iter_mut() {
            if !(b[0].is_finite() && b[1].is_finite()) || b[0] > b[1] {
                *b = [-1.0, 1.0];
            }
        }
        Normalizer { frame_mean, frame_std, frame_box, target_mean, target_std }
    }
    /// Frames (rows of `FRAME_DIM`) to normalized units, in place.
    pub fn frames_to_unit(&self, x: &mut [f32]) {
        for row in x.chunks_mut(FRAME_DIM) {
            for c in 0..row.len() {
                row[c] = (row[c] - self.frame_mean[c]) / self.frame_std[c];
            }
        }
    }
    /// Frames back to physical units, in place.
    pub fn frames_from_unit(&self, x: &mut [f32]) {
        for row in x.chunks_mut(FRAME_DIM) {
            for c in 0..row.len() {
                row[c] = row[c] * self.frame_std[c] + self.frame_mean[c];
            }
        }
    }
    /// Targets (rows of 3) to normalized units, in place.
    pub fn targets_to_unit(&self, x: &mut [f32]) {
        for row in x.chunks_mut(3) {
            for c in 0..row.len() {
                row[c] = (row[c] - self.target_mean[c]) / self.target_std[c];
            }
        }
    }
}
