//! The training losses: the paper's reconstruction + velocity loss and the optional terms in
//! physical units, with the scales that bring normalized frames back to metres and `g`.

use candle_core::{Device, Tensor};

use super::super::schedule::Schedule;
use super::Normalizer;
use crate::base::FRAME_DIM;

/// Reconstruction MSE plus `w` × the velocity MSE over the position and rotation channels,
/// the latter only between real frames.
pub fn loss(pred: &Tensor, x0: &Tensor, vel_mask: &Tensor, w: f64) -> candle_core::Result<Tensor> {
    let rec = (pred - x0)?.sqr()?.mean_all()?;
    let n = pred.dim(1)?;
    let dp = (pred.narrow(1, 1, n - 1)? - pred.narrow(1, 0, n - 1)?)?.narrow(2, 1, FRAME_DIM - 1)?;
    let dx = (x0.narrow(1, 1, n - 1)? - x0.narrow(1, 0, n - 1)?)?.narrow(2, 1, FRAME_DIM - 1)?;
    let se = (dp - dx)?.sqr()?.broadcast_mul(vel_mask)?.sum_all()?;
    let count = (vel_mask.sum_all()? * (FRAME_DIM - 1) as f64)?.maximum(1.0)?;
    rec + ((se / count)? * w)?
}

/// The acceleration loss: the squared error of the positions' second differences (the
/// acceleration the frames imply, `Δ²p / Δt²`) in physical units of `g`, over the frames whose
/// neighbours are both real, each sample weighted by `signal` (`[B, 1, 1]`; training gives
/// [`snr_weight`]), averaged over the real entries.
///
/// Why: the thrust direction of a frame is `a + g` (differential flatness), so the attitude the
/// model generates only agrees with its positions if their curvature is right to a few
/// centimetres; in normalized units a 6 m/s² error at 0.1 s is 0.011 (positions' std 5.4 m), a
/// share of the reconstruction loss too small to learn from. `scale` is
/// `std_c / (Δt² g)` for the three position channels (`[1, 1, 3]`).
pub fn acceleration_loss(
    pred: &Tensor,
    x0: &Tensor,
    vel_mask: &Tensor,
    scale: &Tensor,
    signal: &Tensor,
) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    let d2 = |t: &Tensor| -> candle_core::Result<Tensor> {
        let p = t.narrow(2, 1, 3)?;
        let a = ((p.narrow(1, 2, n - 2)? - p.narrow(1, 1, n - 2)?.affine(2.0, 0.0)?)? + p.narrow(1, 0, n - 2)?)?;
        a.broadcast_mul(scale)
    };
    // Frame i+2 real ⇔ the velocity mask at i+1 (real frames are a prefix).
    let mask = vel_mask.narrow(1, 1, n - 2)?;
    let se = (d2(pred)? - d2(x0)?)?.sqr()?.broadcast_mul(&mask)?.broadcast_mul(signal)?.sum_all()?;
    let count = (mask.sum_all()? * 3.0)?.maximum(1.0)?;
    se / count
}

/// The anchor loss: the squared distance in metres between the predicted and the true
/// position at the frames `mask` marks (`[B, 60, 1]`, at most one per sample), each sample
/// weighted by `signal` (`[B, 1, 1]`), averaged over the marked frames. Training uses it at the
/// last real frame of samples whose target is given (the terminal loss) and at the first
/// frame of samples that see their history (the start loss).
///
/// Why: the target is the last real frame's position and the history fixes where the first
/// frame must be, so the terminal error and the transition jump the model is judged by are
/// one frame's three position entries among 600 of the reconstruction loss, in units of the
/// positions' 5.4 m std: a 0.3 m miss is 0.003 of a loss near 0.03, diluted 600 times.
/// `scale` is `std_c` (metres per normalized unit) for the three position channels
/// ([`position_scale`]).
pub fn anchor_loss(
    pred: &Tensor,
    x0: &Tensor,
    mask: &Tensor,
    scale: &Tensor,
    signal: &Tensor,
) -> candle_core::Result<Tensor> {
    let d = (pred.narrow(2, 1, 3)? - x0.narrow(2, 1, 3)?)?.broadcast_mul(scale)?;
    let se = d.sqr()?.broadcast_mul(mask)?.broadcast_mul(signal)?.sum_all()?;
    se / mask.sum_all()?.maximum(1.0)?
}

/// The thrust-consistency loss: how far the thrust direction the predicted positions imply
/// (their acceleration `Δ²p / Δt²` plus gravity, in units of `g`: `t = a/g + e₃`) is from the
/// predicted body z `ẑ` of the same frame, as `|t| − t·ẑ` (= `|t| (1 − cos θ)`: zero when they
/// agree, smooth, and small where `|t|` is, near free fall, where the direction says little),
/// over the frames whose neighbours are both real, each sample weighted by `signal`
/// (`[B, 1, 1]`), averaged over those frames. The body z is taken as it is (no gradient), so
/// the term moves the positions towards the attitude the model generates, never the attitude
/// towards the positions.
///
/// Why: differential flatness ties the two (the thrust is along `a + g`), and the sampler's
/// attitude is only flyable if its positions carry it. [`acceleration_loss`] ties the
/// positions' curvature to the expert's instead, which at the small width cost the wall rides
/// their bank (`assets/train/probes/README.md`); this term asks for the same agreement the
/// evaluation measures (`eval::thrust_angles`) from the generated frames alone, whatever
/// maneuver they make. `acc_scale` is [`acceleration_scale`]; `rot` is [`rotation_affine`].
pub fn thrust_loss(
    pred: &Tensor,
    vel_mask: &Tensor,
    acc_scale: &Tensor,
    rot: &(Tensor, Tensor),
    signal: &Tensor,
) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    let dev = pred.device();
    let p = pred.narrow(2, 1, 3)?;
    let acc = ((p.narrow(1, 2, n - 2)? - p.narrow(1, 1, n - 2)?.affine(2.0, 0.0)?)? + p.narrow(1, 0, n - 2)?)?
        .broadcast_mul(acc_scale)?;
    let up = Tensor::from_vec(vec![0f32, 0.0, 1.0], (1, 1, 3), dev)?;
    let t = acc.broadcast_add(&up)?;
    // Body z of the middle frames: the unit cross product of the two 6-D columns (the third
    // column of their Gram–Schmidt rotation), in physical units.
    let r6 = pred.narrow(1, 1, n - 2)?.narrow(2, 4, 6)?.detach().broadcast_mul(&rot.0)?.broadcast_add(&rot.1)?;
    let c = |t: &Tensor, i: usize| t.narrow(2, i, 1);
    let (a, b) = (r6.narrow(2, 0, 3)?, r6.narrow(2, 3, 3)?);
    let z = Tensor::cat(
        &[
            (c(&a, 1)?.mul(&c(&b, 2)?)? - c(&a, 2)?.mul(&c(&b, 1)?)?)?,
            (c(&a, 2)?.mul(&c(&b, 0)?)? - c(&a, 0)?.mul(&c(&b, 2)?)?)?,
            (c(&a, 0)?.mul(&c(&b, 1)?)? - c(&a, 1)?.mul(&c(&b, 0)?)?)?,
        ],
        2,
    )?;
    let z = z.broadcast_div(&(z.sqr()?.sum_keepdim(2)? + 1e-12)?.sqrt()?)?;
    // √(|t|² + ε): the norm's gradient stays finite at t = 0.
    let norm = (t.sqr()?.sum_keepdim(2)? + 1e-6)?.sqrt()?;
    let miss = (norm - t.mul(&z)?.sum_keepdim(2)?)?;
    let mask = vel_mask.narrow(1, 1, n - 2)?;
    let se = miss.broadcast_mul(&mask)?.broadcast_mul(signal)?.sum_all()?;
    se / mask.sum_all()?.maximum(1.0)?
}

/// `(std_c, mean_c)` of the six rotation channels, each `[1, 1, 6]`: normalized 6-D rotations
/// back to physical units ([`thrust_loss`]).
pub fn rotation_affine(norm: &Normalizer, dev: &Device) -> candle_core::Result<(Tensor, Tensor)> {
    Ok((
        Tensor::from_vec(norm.frame_std[4..10].to_vec(), (1, 1, 6), dev)?,
        Tensor::from_vec(norm.frame_mean[4..10].to_vec(), (1, 1, 6), dev)?,
    ))
}

/// `std_c` (metres per normalized unit) for the position channels: [`anchor_loss`]'s scale.
pub fn position_scale(norm: &Normalizer, dev: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_vec((1..4).map(|c| norm.frame_std[c]).collect::<Vec<f32>>(), (1, 1, 3), dev)
}

/// `std_c / (Δt² g)` for the position channels: [`acceleration_loss`]'s scale.
pub fn acceleration_scale(norm: &Normalizer, dev: &Device) -> candle_core::Result<Tensor> {
    let g = crate::flight::Quadrotor::default().gravity;
    position_scale(norm, dev)?.affine(1.0 / (crate::base::DT * crate::base::DT * g), 0.0)
}

/// `min(1, SNR_k / γ)` per sample, `[B, 1, 1]`: the weight at step `k` of the loss terms in
/// physical units ([`acceleration_loss`], [`anchor_loss`]).
pub fn snr_weight(k: &[u32], s: &Schedule, gamma: f64, dev: &Device) -> candle_core::Result<Tensor> {
    let w = |k: u32| {
        let a = s.alpha_bar[k as usize];
        ((a / (1.0 - a).max(1e-12)) / gamma).min(1.0) as f32
    };
    Tensor::from_vec(k.iter().map(|&k| w(k)).collect::<Vec<_>>(), (k.len(), 1, 1), dev)
}
#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Var};

    #[test]
    fn velocity_loss_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Two frames, one sample: x0 all zeros, prediction moves channel 1 by 1 and channel 0
        // (the flag, excluded from the velocity term) by 2 at the second frame.
        let mut p = vec![0f32; 2 * FRAME_DIM];
        p[FRAME_DIM] = 2.0;
        p[FRAME_DIM + 1] = 1.0;
        let pred = Tensor::from_vec(p, (1, 2, FRAME_DIM), &dev)?;
        let x0 = Tensor::zeros((1, 2, FRAME_DIM), DType::F32, &dev)?;
        let mask = Tensor::ones((1, 1, 1), DType::F32, &dev)?;
        // Reconstruction: (4 + 1) / 20. Velocity: Δ = 1 on one of 9 channels → 1/9.
        let l = loss(&pred, &x0, &mask, 1.0)?.to_scalar::<f32>()?;
        assert!((l - (5.0 / 20.0 + 1.0 / 9.0)).abs() < 1e-6, "{l}");
        // A masked (padded) next frame removes the velocity term.
        let l0 = loss(&pred, &x0, &Tensor::zeros((1, 1, 1), DType::F32, &dev)?, 1.0)?.to_scalar::<f32>()?;
        assert!((l0 - 5.0 / 20.0).abs() < 1e-6, "{l0}");
        Ok(())
    }

    #[test]
    fn acceleration_loss_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Three frames, one sample: x0 all zeros, the prediction's middle frame moved by δ in
        // x (channel 1): Δ²x = −2δ, in units of g: −2δ·s_x; one of three channels, weight ½.
        let d = 0.01f32;
        let mut p = vec![0f32; 3 * FRAME_DIM];
        p[FRAME_DIM + 1] = d;
        // The flag and the rotation channels do not enter.
        p[FRAME_DIM] = 3.0;
        p[FRAME_DIM + 5] = -2.0;
        let pred = Tensor::from_vec(p, (1, 3, FRAME_DIM), &dev)?;
        let x0 = Tensor::zeros((1, 3, FRAME_DIM), DType::F32, &dev)?;
        let mut norm = Normalizer {
            frame_mean: [0.0; FRAME_DIM],
            frame_std: [1.0; FRAME_DIM],
            frame_box: [[-1.0, 1.0]; FRAME_DIM],
            target_mean: [0.0; 3],
            target_std: [1.0; 3],
        };
        norm.frame_std[1] = 5.0;
        let scale = acceleration_scale(&norm, &dev)?;
        let sx = 5.0 / (crate::base::DT * crate::base::DT * crate::flight::Quadrotor::default().gravity);
        let signal = Tensor::from_vec(vec![0.5f32], (1, 1, 1), &dev)?;
        let real = Tensor::ones((1, 2, 1), DType::F32, &dev)?;
        let l = acceleration_loss(&pred, &x0, &real, &scale, &signal)?.to_scalar::<f32>()? as f64;
        let want = 0.5 * (2.0 * d as f64 * sx).powi(2) / 3.0;
        assert!((l - want).abs() < 1e-6 * want.max(1.0), "{l} vs {want}");
        // The same offset on x0 too: no error. The third frame padded: no term.
        assert!(acceleration_loss(&pred, &pred, &real, &scale, &signal)?.to_scalar::<f32>()?.abs() < 1e-9);
        let padded = Tensor::from_vec(vec![1f32, 0.0], (1, 2, 1), &dev)?;
        assert_eq!(acceleration_loss(&pred, &x0, &padded, &scale, &signal)?.to_scalar::<f32>()?, 0.0);
        Ok(())
    }

    #[test]
    fn anchor_loss_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Two samples of three frames. Sample 0 ends at frame 1 (target given), sample 1 has
        // its target dropped. The prediction is off by δ in y (channel 2) at every frame of
        // both, and by 7 in the flag and a rotation channel, which do not enter.
        let d = 0.02f32;
        let mut p = vec![0f32; 2 * 3 * FRAME_DIM];
        for f in 0..6 {
            p[f * FRAME_DIM + 2] = d;
            p[f * FRAME_DIM] = 7.0;
            p[f * FRAME_DIM + 6] = 7.0;
        }
        let pred = Tensor::from_vec(p, (2, 3, FRAME_DIM), &dev)?;
        let x0 = Tensor::zeros((2, 3, FRAME_DIM), DType::F32, &dev)?;
        let mut norm = Normalizer {
            frame_mean: [0.0; FRAME_DIM],
            frame_std: [1.0; FRAME_DIM],
            frame_box: [[-1.0, 1.0]; FRAME_DIM],
            target_mean: [0.0; 3],
            target_std: [1.0; 3],
        };
        norm.frame_std[2] = 4.0;
        let scale = position_scale(&norm, &dev)?;
        let end = Tensor::from_vec(vec![0f32, 1.0, 0.0, 0.0, 0.0, 0.0], (2, 3, 1), &dev)?;
        let signal = Tensor::from_vec(vec![0.5f32, 1.0], (2, 1, 1), &dev)?;
        let l = anchor_loss(&pred, &x0, &end, &scale, &signal)?.to_scalar::<f32>()? as f64;
        // One masked frame: ½ (4 δ)² metres².
        let want = 0.5 * (4.0 * d as f64).powi(2);
        assert!((l - want).abs() < 1e-6 * want, "{l} vs {want}");
        assert_eq!(
            anchor_loss(&pred, &x0, &Tensor::zeros((2, 3, 1), DType::F32, &dev)?, &scale, &signal)?
                .to_scalar::<f32>()?,
            0.0
        );
        Ok(())
    }

    #[test]
    fn thrust_loss_matches_a_hand_computation_and_moves_only_the_positions() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let g = crate::flight::Quadrotor::default().gravity;
        let dt = crate::base::DT;
        // Rotation channel 4 (the first column's x) is stored as (v − 0.5) / 2: the loss must
        // read rotations in physical units.
        let mut norm = Normalizer {
            frame_mean: [0.0; FRAME_DIM],
            frame_std: [1.0; FRAME_DIM],
            frame_box: [[-1.0, 1.0]; FRAME_DIM],
            target_mean: [0.0; 3],
            target_std: [1.0; 3],
        };
        norm.frame_mean[4] = 0.5;
        norm.frame_std[4] = 2.0;
        norm.frame_std[1] = 3.0;
        let acc = acceleration_scale(&norm, &dev)?;
        let rot = rotation_affine(&norm, &dev)?;
        // Three frames; the third frame's x (3 m per unit) is chosen so that a/g = (1, 0, 0)
        // at the middle frame: t = (1, 0, 1), |t| = √2. A level attitude (columns x, y) at
        // the middle frame: ẑ = e₃, t·ẑ = 1, so the loss is √2 − 1 (× signal ½).
        let frames = |x2: f32, col1: [f32; 3]| {
            let mut p = vec![0f32; 3 * FRAME_DIM];
            for f in 0..3 {
                p[f * FRAME_DIM + 4] = (col1[0] - 0.5) / 2.0;
                p[f * FRAME_DIM + 5] = col1[1];
                p[f * FRAME_DIM + 6] = col1[2];
                p[f * FRAME_DIM + 8] = 1.0;
            }
            p[2 * FRAME_DIM + 1] = x2;
            p
        };
        let x2 = (dt * dt * g / 3.0) as f32;
        let signal = Tensor::from_vec(vec![0.5f32], (1, 1, 1), &dev)?;
        let real = Tensor::ones((1, 2, 1), DType::F32, &dev)?;
        let level = Tensor::from_vec(frames(x2, [1.0, 0.0, 0.0]), (1, 3, FRAME_DIM), &dev)?;
        let l = thrust_loss(&level, &real, &acc, &rot, &signal)?.to_scalar::<f32>()? as f64;
        let want = 0.5 * (2f64.sqrt() - 1.0);
        assert!((l - want).abs() < 1e-5, "{l} vs {want}");
        // Tilted along t (first column (1, 0, −1)/√2 × second (0, 1, 0) = (1, 0, 1)/√2): no loss.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let along = Tensor::from_vec(frames(x2, [h, 0.0, -h]), (1, 3, FRAME_DIM), &dev)?;
        assert!(thrust_loss(&along, &real, &acc, &rot, &signal)?.to_scalar::<f32>()?.abs() < 1e-5);
        // The third frame padded: no term.
        let padded = Tensor::from_vec(vec![1f32, 0.0], (1, 2, 1), &dev)?;
        assert_eq!(thrust_loss(&level, &padded, &acc, &rot, &signal)?.to_scalar::<f32>()?, 0.0);
        // The gradient: on the positions it is the finite difference's, on the rotations zero.
        let var = Var::from_tensor(&level)?;
        let grads = thrust_loss(var.as_tensor(), &real, &acc, &rot, &signal)?.backward()?;
        let grad = grads.get(var.as_tensor()).expect("a gradient").flatten_all()?.to_vec1::<f32>()?;
        let base = frames(x2, [1.0, 0.0, 0.0]);
        for (i, &gi) in grad.iter().enumerate() {
            let ch = i % FRAME_DIM;
            if ch >= 4 {
                assert_eq!(gi, 0.0, "rotation entry {i} got a gradient");
                continue;
            }
            let e = 1e-3f32;
            let at = |d: f32| -> candle_core::Result<f64> {
                let mut p = base.clone();
                p[i] += d;
                Ok(thrust_loss(&Tensor::from_vec(p, (1, 3, FRAME_DIM), &dev)?, &real, &acc, &rot, &signal)?
                    .to_scalar::<f32>()? as f64)
            };
            let fd = (at(e)? - at(-e)?) / (2.0 * e as f64);
            assert!(
                (gi as f64 - fd).abs() < 2e-2 * fd.abs().max(1.0),
                "entry {i}: gradient {gi} vs finite difference {fd}"
            );
        }
        assert!(grad[FRAME_DIM + 1].abs() > 1.0, "the middle frame's x pulls the loss");
        Ok(())
    }
}
