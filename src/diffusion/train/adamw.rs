//! AdamW (Loshchilov & Hutter 2019) with gradient clipping by global norm and an EMA of the
//! weights, over candle variables by name.
//!
//! One pass per variable over plain slices does the clipping, the moments, the decoupled weight
//! decay, the update and the EMA: candle's elementwise ops would take ~17 passes with a thread
//! hand-off each (measured as a third of a B = 128 training step).

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};

/// The settings of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSettings {
    /// Learning rate.
    pub lr: f64,
    /// `β₁`, `β₂`.
    pub betas: [f64; 2],
    /// `ε`.
    pub eps: f64,
    /// Decoupled weight decay (per unit learning rate).
    pub weight_decay: f64,
    /// The gradient's global norm is clipped to this.
    pub grad_clip: f64,
    /// Steps the moments have seen, this one included (bias correction `1 − βᵗ`).
    pub t: usize,
    /// EMA decay of this step.
    pub ema_decay: f64,
}

/// The moments and the EMA of every variable, by name.
#[derive(Debug, Clone)]
pub struct AdamW {
    pub(super) m: HashMap<String, Tensor>,
    pub(super) v: HashMap<String, Tensor>,
    pub(super) ema: HashMap<String, Tensor>,
}

impl AdamW {
    /// Zero moments and an EMA equal to the current weights.
    pub fn new(vars: &[(String, Var)]) -> candle_core::Result<AdamW> {
        let zeros = |v: &Var| Tensor::zeros(v.shape(), DType::F32, &Device::Cpu);
        let mut st = AdamW { m: HashMap::new(), v: HashMap::new(), ema: HashMap::new() };
        for (n, v) in vars {
            st.m.insert(n.clone(), zeros(v)?);
            st.v.insert(n.clone(), zeros(v)?);
            st.ema.insert(n.clone(), v.as_tensor().copy()?);
        }
        Ok(st)
    }

    /// The EMA weights, by variable name.
    pub fn ema(&self) -> &HashMap<String, Tensor> {
        &self.ema
    }

    /// The first and second moments of a variable.
    pub fn moments(&self, name: &str) -> Option<(&Tensor, &Tensor)> {
        Some((self.m.get(name)?, self.v.get(name)?))
    }

    /// One step on `vars` with their gradients in `grads` (variables without one are left as
    /// they are). Returns the gradient's global norm before clipping.
    pub fn step(&mut self, vars: &[(String, Var)], grads: &GradStore, s: &StepSettings) -> candle_core::Result<f64> {
        let mut gs: Vec<Option<Vec<f32>>> = Vec::with_capacity(vars.len());
        let mut sq = 0f64;
        for (_, v) in vars {
            let g = match grads.get(v.as_tensor()) {
                Some(g) => Some(g.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            if let Some(g) = &g {
                sq += g.iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>();
            }
            gs.push(g);
        }
        let norm = sq.sqrt();
        let scale = if norm > s.grad_clip { (s.grad_clip / norm) as f32 } else { 1.0 };
        let t = s.t as i32;
        let (b1, b2) = (s.betas[0] as f32, s.betas[1] as f32);
        let (c1, c2) = ((1.0 - s.betas[0].powi(t)) as f32, (1.0 - s.betas[1].powi(t)) as f32);
        let ema_d = s.ema_decay as f32;
        let (lr, decay, eps) = (s.lr as f32, (1.0 - s.lr * s.weight_decay) as f32, s.eps as f32);
        let dev = Device::Cpu;
        for ((n, v), g) in vars.iter().zip(gs) {
            let Some(g) = g else { continue };
            let mut w = v.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let mut m = self.m[n].flatten_all()?.to_vec1::<f32>()?;
            let mut vv = self.v[n].flatten_all()?.to_vec1::<f32>()?;
            let mut e = self.ema[n].flatten_all()?.to_vec1::<f32>()?;
            for i in 0..w.len() {
                let gi = g[i] * scale;
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                vv[i] = b2 * vv[i] + (1.0 - b2) * gi * gi;
                w[i] = w[i] * decay - lr * (m[i] / c1) / ((vv[i] / c2).sqrt() + eps);
                e[i] = ema_d * e[i] + (1.0 - ema_d) * w[i];
            }
            let shape = v.shape().clone();
            v.set(&Tensor::from_vec(w, shape.clone(), &dev)?)?;
            self.m.insert(n.clone(), Tensor::from_vec(m, shape.clone(), &dev)?);
            self.v.insert(n.clone(), Tensor::from_vec(vv, shape.clone(), &dev)?);
            self.ema.insert(n.clone(), Tensor::from_vec(e, shape, &dev)?);
        }
        Ok(norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `w` and the gradient of `Σ cᵢ wᵢ` (that is, `c`) as a candle gradient store.
    fn setup(w: &[f32], c: &[f32]) -> candle_core::Result<(Vec<(String, Var)>, GradStore)> {
        let var = Var::from_vec(w.to_vec(), w.len(), &Device::Cpu)?;
        let loss = (var.as_tensor() * Tensor::from_vec(c.to_vec(), c.len(), &Device::Cpu)?)?.sum_all()?;
        let grads = loss.backward()?;
        Ok((vec![("w".into(), var)], grads))
    }

    fn settings(t: usize) -> StepSettings {
        StepSettings { lr: 0.01, betas: [0.9, 0.999], eps: 1e-8, weight_decay: 0.1, grad_clip: 1e9, t, ema_decay: 0.5 }
    }

    #[test]
    fn the_first_steps_move_each_weight_by_the_learning_rate_against_its_gradient() -> candle_core::Result<()> {
        // With bias correction, m̂/√v̂ = sign(g) for a constant gradient, whatever its size: each
        // weight moves by lr (after the decoupled decay), the EMA halfway towards it.
        let w0 = [1.0f32, -2.0, 0.5];
        let c = [3.0f32, -0.001, 40.0];
        let (vars, grads) = setup(&w0, &c)?;
        let mut opt = AdamW::new(&vars)?;
        let mut want = w0;
        let mut ema = w0;
        for t in 1..=3 {
            let s = settings(t);
            opt.step(&vars, &grads, &s)?;
            for i in 0..3 {
                want[i] = want[i] * (1.0 - 0.01 * 0.1) - 0.01 * c[i].signum();
                ema[i] = 0.5 * ema[i] + 0.5 * want[i];
            }
            let got = vars[0].1.as_tensor().to_vec1::<f32>()?;
            let got_ema = opt.ema()["w"].to_vec1::<f32>()?;
            for i in 0..3 {
                assert!((got[i] - want[i]).abs() < 2e-6, "step {t}, w[{i}]: {} vs {}", got[i], want[i]);
                assert!((got_ema[i] - ema[i]).abs() < 2e-6, "step {t}, ema[{i}]");
            }
        }
        Ok(())
    }

    #[test]
    fn clipping_scales_the_gradient_to_the_global_norm() -> candle_core::Result<()> {
        let (vars, grads) = setup(&[0.0, 0.0], &[3.0, 4.0])?;
        let mut opt = AdamW::new(&vars)?;
        let norm = opt.step(&vars, &grads, &StepSettings { grad_clip: 1.0, ..settings(1) })?;
        assert!((norm - 5.0).abs() < 1e-6);
        let (m, v) = opt.moments("w").unwrap();
        let (m, v) = (m.to_vec1::<f32>()?, v.to_vec1::<f32>()?);
        // m = (1 − β₁) g/5, v = (1 − β₂) (g/5)².
        assert!((m[0] - 0.1 * 0.6).abs() < 1e-7 && (m[1] - 0.1 * 0.8).abs() < 1e-7, "{m:?}");
        assert!((v[0] - 0.001 * 0.36).abs() < 1e-8 && (v[1] - 0.001 * 0.64).abs() < 1e-8, "{v:?}");
        Ok(())
    }
}
