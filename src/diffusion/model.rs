//! The denoiser network in candle, written plainly from candle's differentiable operations
//! (composite layer norm and softmax, which have backward rules).

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Embedding, Linear, VarBuilder, embedding, linear};
use serde::{Deserialize, Serialize};

use crate::dataset::{FRAME_DIM, HISTORY, HORIZON};

/// Size of the network (the paper's values by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Latent width `d`.
    pub d_model: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Attention heads (must divide `d_model`).
    pub heads: usize,
    /// Width of the feed-forward layer.
    pub ff: usize,
    /// Number of maneuvers (the action embedding has one more row: "none").
    pub actions: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config { d_model: 256, layers: 4, heads: 4, ff: 1024, actions: 5 }
    }
}

/// A two-layer MLP with SiLU, `i → d → d`.
#[derive(Debug, Clone)]
struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    fn new(vb: VarBuilder, i: usize, d: usize) -> Result<Self> {
        Ok(Mlp { fc1: linear(i, d, vb.pp("fc1"))?, fc2: linear(d, d, vb.pp("fc2"))? })
    }
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&candle_nn::ops::silu(&self.fc1.forward(x)?)?)
    }
}

/// Layer norm over the last dimension from differentiable operations.
#[derive(Debug, Clone)]
struct Norm {
    weight: Tensor,
    bias: Tensor,
}

impl Norm {
    fn new(vb: VarBuilder, d: usize) -> Result<Self> {
        Ok(Norm { weight: vb.get_with_hints(d, "weight", candle_nn::Init::Const(1.0))?, bias: vb.get_with_hints(d, "bias", candle_nn::Init::Const(0.0))? })
    }
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let xn = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
        xn.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

#[derive(Debug, Clone)]
struct Block {
    heads: usize,
    ln1: Norm,
    ln2: Norm,
    ln3: Norm,
    qkv: Linear,
    out: Linear,
    cq: Linear,
    ckv: Linear,
    cout: Linear,
    fc1: Linear,
    fc2: Linear,
}

/// `[B, n, d]` → `[B, h, n, d/h]`, contiguous.
fn split_heads(x: &Tensor, h: usize) -> Result<Tensor> {
    let (b, n, d) = x.dims3()?;
    x.reshape((b, n, h, d / h))?.transpose(1, 2)?.contiguous()
}

fn attend(q: &Tensor, k: &Tensor, v: &Tensor, h: usize) -> Result<Tensor> {
    let (b, n, d) = q.dims3()?;
    let (q, k, v) = (split_heads(q, h)?, split_heads(k, h)?, split_heads(v, h)?);
    let scale = 1.0 / ((d / h) as f64).sqrt();
    let w = (q.matmul(&k.t()?.contiguous()?)? * scale)?;
    let w = candle_nn::ops::softmax(&w, D::Minus1)?;
    w.matmul(&v)?.transpose(1, 2)?.reshape((b, n, d))
}

impl Block {
    fn new(vb: VarBuilder, c: &Config) -> Result<Self> {
        let d = c.d_model;
        Ok(Block {
            heads: c.heads,
            ln1: Norm::new(vb.pp("ln1"), d)?,
            ln2: Norm::new(vb.pp("ln2"), d)?,
            ln3: Norm::new(vb.pp("ln3"), d)?,
            qkv: linear(d, 3 * d, vb.pp("qkv"))?,
            out: linear(d, d, vb.pp("out"))?,
            cq: linear(d, d, vb.pp("cq"))?,
            ckv: linear(d, 2 * d, vb.pp("ckv"))?,
            cout: linear(d, d, vb.pp("cout"))?,
            fc1: linear(d, c.ff, vb.pp("fc1"))?,
            fc2: linear(c.ff, d, vb.pp("fc2"))?,
        })
    }

    fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let qkv = self.qkv.forward(&self.ln1.forward(x)?)?;
        let d = x.dim(D::Minus1)?;
        let (q, k, v) = (qkv.narrow(D::Minus1, 0, d)?, qkv.narrow(D::Minus1, d, d)?, qkv.narrow(D::Minus1, 2 * d, d)?);
        let x = (x + self.out.forward(&attend(&q, &k, &v, self.heads)?)?)?;
        let kv = self.ckv.forward(cond)?;
        let (ck, cv) = (kv.narrow(D::Minus1, 0, d)?, kv.narrow(D::Minus1, d, d)?);
        let q = self.cq.forward(&self.ln2.forward(&x)?)?;
        let x = (&x + self.cout.forward(&attend(&q, &ck, &cv, self.heads)?)?)?;
        let h = self.fc1.forward(&self.ln3.forward(&x)?)?.gelu_erf()?;
        &x + self.fc2.forward(&h)?
    }
}

/// The denoiser.
#[derive(Debug, Clone)]
pub struct Denoiser {
    cfg: Config,
    input: Linear,
    pos: Tensor,
    time: Mlp,
    target: Mlp,
    target_none: Tensor,
    action_embed: Embedding,
    action: Mlp,
    layers: Vec<Block>,
    final_ln: Norm,
    output: Linear,
}

/// Sinusoidal features of the step: `[cos(t f_i), sin(t f_i)]`, `f_i = 10000^(−i/half)`.
pub fn sinusoid(t: &Tensor, d: usize) -> Result<Tensor> {
    let half = d / 2;
    let freqs: Vec<f32> = (0..half).map(|i| (-(10000f64.ln()) * i as f64 / half as f64).exp() as f32).collect();
    let freqs = Tensor::from_vec(freqs, (1, half), t.device())?;
    let a = t.to_dtype(DType::F32)?.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[a.cos()?, a.sin()?], 1)
}

impl Denoiser {
    /// Builds (or loads, with a loading `VarBuilder`) the network.
    pub fn new(vb: VarBuilder, cfg: Config) -> Result<Self> {
        let d = cfg.d_model;
        if cfg.heads == 0 || !d.is_multiple_of(cfg.heads) || !d.is_multiple_of(2) {
            candle_core::bail!("d_model {d} must be even and divisible by heads {}", cfg.heads);
        }
        Ok(Denoiser {
            cfg,
            input: linear(FRAME_DIM, d, vb.pp("input"))?,
            pos: vb.get_with_hints((HISTORY + HORIZON, d), "pos", candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 })?,
            time: Mlp::new(vb.pp("time"), d, d)?,
            target: Mlp::new(vb.pp("target"), 3, d)?,
            target_none: vb.get_with_hints(d, "target_none", candle_nn::Init::Const(0.0))?,
            action_embed: embedding(cfg.actions + 1, d, vb.pp("action_embed"))?,
            action: Mlp::new(vb.pp("action"), d, d)?,
            layers: (0..cfg.layers).map(|i| Block::new(vb.pp(format!("layers.{i}")), &cfg)).collect::<Result<_>>()?,
            final_ln: Norm::new(vb.pp("final_ln"), d)?,
            output: linear(d, FRAME_DIM, vb.pp("output"))?,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The three condition tokens `[B, 3, d]`: step `t` `[B]` (u32), target `[B, 3]`, target
    /// mask `[B]` (1 keeps the target, 0 drops it for the learned "none"), action `[B]` (u32,
    /// `actions` = none).
    pub fn conditions(&self, t: &Tensor, target: &Tensor, target_mask: &Tensor, action: &Tensor) -> Result<Tensor> {
        let d = self.cfg.d_model;
        let pt = self.target.forward(target)?;
        let m = target_mask.to_dtype(DType::F32)?.unsqueeze(1)?;
        let none = self.target_none.unsqueeze(0)?;
        let pt = (pt.broadcast_mul(&m)? + none.broadcast_mul(&(1.0 - &m)?)?)?;
        let tt = self.time.forward(&sinusoid(t, d)?)?;
        let at = self.action.forward(&self.action_embed.forward(action)?)?;
        Tensor::stack(&[tt, pt, at], 1)
    }

    /// The predicted clean primitive `[B, 60, 10]` from the history `[B, 5, 10]`, the noisy
    /// primitive `[B, 60, 10]` and the conditions (see [`conditions`](Self::conditions)).
    pub fn forward(&self, history: &Tensor, noisy: &Tensor, t: &Tensor, target: &Tensor, target_mask: &Tensor, action: &Tensor) -> Result<Tensor> {
        let cond = self.conditions(t, target, target_mask, action)?;
        self.forward_with(history, noisy, &cond)
    }

    /// As [`forward`](Self::forward) with precomputed condition tokens.
    pub fn forward_with(&self, history: &Tensor, noisy: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let x = self.input.forward(&Tensor::cat(&[history, noisy], 1)?)?.broadcast_add(&self.pos)?;
        let mut x = x;
        for b in &self.layers {
            x = b.forward(&x, cond)?;
        }
        let y = self.output.forward(&self.final_ln.forward(&x.narrow(1, HISTORY, HORIZON)?)?)?;
        Ok(y)
    }
}


/// One batch of the denoiser's inputs.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, 5, 10]`.
    pub history: Tensor,
    /// `[B, 60, 10]`.
    pub noisy: Tensor,
    /// `[B]` steps (u32).
    pub t: Tensor,
    /// `[B, 3]`.
    pub target: Tensor,
    /// `[B]` target mask (f32).
    pub target_mask: Tensor,
    /// `[B]` actions (u32).
    pub action: Tensor,
}

impl Batch {
    /// Random frames and targets with every step, action (none included) and a dropped
    /// target every third sample: what benchmarks and equality checks feed the network.
    pub fn random(b: usize, dev: &candle_core::Device) -> Result<Batch> {
        Ok(Batch {
            history: Tensor::randn(0f32, 1.0, (b, HISTORY, FRAME_DIM), dev)?,
            noisy: Tensor::randn(0f32, 1.0, (b, HORIZON, FRAME_DIM), dev)?,
            t: Tensor::from_vec((0..b as u32).map(|i| (7 * i) % 30).collect::<Vec<_>>(), b, dev)?,
            target: Tensor::randn(0f32, 1.0, (b, 3), dev)?,
            target_mask: Tensor::from_vec((0..b).map(|i| if i % 3 == 2 { 0f32 } else { 1.0 }).collect::<Vec<_>>(), b, dev)?,
            action: Tensor::from_vec((0..b as u32).map(|i| i % 6).collect::<Vec<_>>(), b, dev)?,
        })
    }
}

impl Denoiser {
    /// The forward pass on a [`Batch`] with `noisy` in place of the batch's own.
    pub fn forward_batch(&self, b: &Batch, noisy: &Tensor) -> Result<Tensor> {
        self.forward(&b.history, noisy, &b.t, &b.target, &b.target_mask, &b.action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::VarMap;

    #[test]
    fn shapes_and_determinism() -> Result<()> {
        let dev = Device::Cpu;
        let cfg = Config { d_model: 32, layers: 2, heads: 4, ff: 64, actions: 5 };
        let vm = VarMap::new();
        let m = Denoiser::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), cfg)?;
        let b = Batch::random(3, &dev)?;
        let y1 = m.forward_batch(&b, &b.noisy)?;
        let y2 = m.forward_batch(&b, &b.noisy)?;
        assert_eq!(y1.dims(), &[3, HORIZON, FRAME_DIM]);
        assert_eq!((y1 - y2)?.abs()?.max_all()?.to_scalar::<f32>()?, 0.0);
        let z = Denoiser::new(VarBuilder::zeros(DType::F32, &dev), cfg)?.forward_batch(&b, &b.noisy)?;
        assert_eq!(z.abs()?.max_all()?.to_scalar::<f32>()?, 0.0, "all-zero weights give zero output");
        Ok(())
    }
}
