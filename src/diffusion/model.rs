//! The denoiser network in candle. Two implementations of the same function share the
//! weights: the *plain* one written from candle's differentiable operations (composite
//! layer norm and softmax, which have backward rules) — the reference and the fallback —
//! and the *fast* one ([`super::fast`]) that runs each block as one custom op with a
//! hand-written backward. [`Backend`] selects; `AERODM_DENOISER=plain` forces the plain one.

use std::collections::HashMap;

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Embedding, Linear, VarBuilder, embedding, linear};
use serde::{Deserialize, Serialize};

use super::fast::{BlockOp, BlockParams, LayerNormOp};
use super::kernels::Kernels;
use crate::base::FRAME_DIM;
use crate::dataset::{HISTORY, HORIZON};

/// Which implementation of the blocks runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// candle's composite operations (the reference, and the fallback).
    Plain,
    /// One custom op per block with the given kernels.
    Fast(Kernels),
}

impl Backend {
    /// `AERODM_DENOISER=plain` gives [`Backend::Plain`]; otherwise the fast path with the best
    /// kernels the CPU supports (see [`Kernels::detect`]).
    pub fn from_env() -> Backend {
        if std::env::var("AERODM_DENOISER").is_ok_and(|v| v.eq_ignore_ascii_case("plain")) {
            Backend::Plain
        } else {
            Backend::Fast(Kernels::detect())
        }
    }

    /// A short name for reports.
    pub fn name(&self) -> String {
        match self {
            Backend::Plain => "plain".into(),
            Backend::Fast(k) => format!("fast-{}", k.name()),
        }
    }
}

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

/// The most weights a network may have (2²⁸, 1 GiB of f32; the shipped one has 3.2 M): a
/// configuration of a few bytes must not ask for terabytes before its weights file is opened.
pub const MAX_PARAMETERS: u64 = 1 << 28;

/// The most denoising steps a model may take (the shipped one takes 30; each is a network pass
/// per sample).
pub const MAX_DIFFUSION_STEPS: usize = 10_000;

impl Config {
    /// Checks the sizes (each at least 1, the heads dividing the width, at most
    /// [`MAX_PARAMETERS`] weights in all), naming the field (under `model.`).
    pub fn validate(&self) -> std::result::Result<(), String> {
        for (f, v) in [
            ("d_model", self.d_model),
            ("layers", self.layers),
            ("heads", self.heads),
            ("ff", self.ff),
            ("actions", self.actions),
        ] {
            if v == 0 {
                return Err(format!("model.{f}: expected at least 1, found 0"));
            }
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return Err(format!(
                "model.heads: expected a divisor of model.d_model = {}, found {}",
                self.d_model, self.heads
            ));
        }
        // Per block about 4 d² (attention) + 2 d ff (feed-forward) + 6 d² (the conditioning's
        // modulation); the embeddings and the conditioning MLPs a few d² more.
        let (d, ff, l, a) = (self.d_model as u64, self.ff as u64, self.layers as u64, self.actions as u64);
        let params = d
            .checked_mul(d)
            .and_then(|dd| dd.checked_mul(10))
            .and_then(|x| d.checked_mul(ff).and_then(|y| y.checked_mul(2)).and_then(|y| x.checked_add(y)))
            .and_then(|per| per.checked_mul(l))
            .and_then(|x| d.checked_mul(d.checked_mul(8)?).and_then(|y| x.checked_add(y)))
            .and_then(|x| d.checked_mul(a.checked_add(1)?).and_then(|y| x.checked_add(y)));
        match params {
            Some(p) if p <= MAX_PARAMETERS => Ok(()),
            p => Err(format!(
                "model: about {} weights; the most a network may have is {MAX_PARAMETERS} (d_model, layers, ff too large?)",
                p.map_or("more than 2^64".to_string(), |p| p.to_string())
            )),
        }
    }
}

/// A two-layer MLP with SiLU, `i → d → d`.
#[derive(Debug, Clone)]
struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

fn detach_linear(l: &Linear) -> Linear {
    Linear::new(l.weight().detach(), l.bias().map(|b| b.detach()))
}

impl Mlp {
    fn detached(&self) -> Mlp {
        Mlp { fc1: detach_linear(&self.fc1), fc2: detach_linear(&self.fc2) }
    }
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
    fn detached(&self) -> Norm {
        Norm { weight: self.weight.detach(), bias: self.bias.detach() }
    }
    fn new(vb: VarBuilder, d: usize) -> Result<Self> {
        Ok(Norm {
            weight: vb.get_with_hints(d, "weight", candle_nn::Init::Const(1.0))?,
            bias: vb.get_with_hints(d, "bias", candle_nn::Init::Const(0.0))?,
        })
    }
    fn forward_with(&self, x: &Tensor, path: Backend) -> Result<Tensor> {
        match path {
            Backend::Plain => self.forward(x),
            Backend::Fast(kernels) => x.contiguous()?.apply_op3(&self.weight, &self.bias, LayerNormOp { kernels }),
        }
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
    fn detached(&self) -> Block {
        Block {
            heads: self.heads,
            ln1: self.ln1.detached(),
            ln2: self.ln2.detached(),
            ln3: self.ln3.detached(),
            qkv: detach_linear(&self.qkv),
            out: detach_linear(&self.out),
            cq: detach_linear(&self.cq),
            ckv: detach_linear(&self.ckv),
            cout: detach_linear(&self.cout),
            fc1: detach_linear(&self.fc1),
            fc2: detach_linear(&self.fc2),
        }
    }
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

    /// The parameters flattened in [`super::fast::block_param_shapes`] order, weights
    /// transposed (differentiable: a `cat` of the variables' transposes).
    fn flat(&self) -> Result<Tensor> {
        let lin = |l: &Linear| -> Result<[Tensor; 2]> {
            let b = l.bias().ok_or_else(|| candle_core::Error::Msg("linear without bias".into()))?;
            Ok([l.weight().t()?.contiguous()?.flatten_all()?, b.clone()])
        };
        let norm = |n: &Norm| [n.weight.clone(), n.bias.clone()];
        let mut parts = Vec::with_capacity(20);
        parts.extend(norm(&self.ln1));
        parts.extend(lin(&self.qkv)?);
        parts.extend(lin(&self.out)?);
        parts.extend(norm(&self.ln2));
        parts.extend(lin(&self.cq)?);
        parts.extend(lin(&self.ckv)?);
        parts.extend(lin(&self.cout)?);
        parts.extend(norm(&self.ln3));
        parts.extend(lin(&self.fc1)?);
        parts.extend(lin(&self.fc2)?);
        Tensor::cat(&parts, 0)
    }

    fn forward_fast(&self, x: &Tensor, cond: &Tensor, flat: &Tensor, kernels: Kernels, ff: usize) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        let c = cond.dim(1)?;
        let save = x.track_op() || cond.track_op() || flat.track_op();
        let op = BlockOp::new(b, n, c, self.heads, BlockParams { d, f: ff }, kernels, save);
        x.contiguous()?.apply_op3(&cond.contiguous()?, flat, op)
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

/// Each block's parameters flattened for the fast path ([`Denoiser::block_weights`]).
#[derive(Debug, Clone)]
pub struct BlockWeights(Vec<Tensor>);

/// The denoiser.
#[derive(Debug, Clone)]
pub struct Denoiser {
    cfg: Config,
    path: Backend,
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
            path: Backend::from_env(),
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

    /// The implementation that runs (by default [`Backend::from_env`]).
    pub fn backend(&self) -> Backend {
        self.path
    }

    /// Selects the implementation (the weights are shared).
    pub fn with_backend(mut self, path: Backend) -> Self {
        self.path = path;
        self
    }

    /// The same network with every weight detached from its variable: for inference and
    /// guidance, where no weight gradient is wanted, so the graph tracks only what depends
    /// on a tracked input and the fast blocks keep no activations unless one is. (The
    /// weights are shared, not copied; an optimizer step on the variables does not reach a
    /// detached model made before it.)
    pub fn detached(&self) -> Denoiser {
        Denoiser {
            cfg: self.cfg,
            path: self.path,
            input: detach_linear(&self.input),
            pos: self.pos.detach(),
            time: self.time.detached(),
            target: self.target.detached(),
            target_none: self.target_none.detach(),
            action_embed: Embedding::new(self.action_embed.embeddings().detach(), self.cfg.d_model),
            action: self.action.detached(),
            layers: self.layers.iter().map(Block::detached).collect(),
            final_ln: self.final_ln.detached(),
            output: detach_linear(&self.output),
        }
    }

    /// Every block's parameters flattened for the fast path: `trainable` keeps them in the
    /// graph (gradients reach the variables; build them anew after each optimizer step),
    /// otherwise they are detached copies for inference, built once per use of fixed
    /// weights (the copy costs about as much as a B = 1 block).
    pub fn block_weights(&self, trainable: bool) -> Result<BlockWeights> {
        let mut v = Vec::with_capacity(self.layers.len());
        for b in &self.layers {
            let f = b.flat()?;
            v.push(if trainable { f } else { f.detach() });
        }
        Ok(BlockWeights(v))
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
    pub fn forward(
        &self,
        history: &Tensor,
        noisy: &Tensor,
        t: &Tensor,
        target: &Tensor,
        target_mask: &Tensor,
        action: &Tensor,
    ) -> Result<Tensor> {
        let cond = self.conditions(t, target, target_mask, action)?;
        self.forward_with(history, noisy, &cond)
    }

    /// As [`forward`](Self::forward) with precomputed condition tokens.
    pub fn forward_with(&self, history: &Tensor, noisy: &Tensor, cond: &Tensor) -> Result<Tensor> {
        self.forward_weights(history, noisy, cond, None)
    }

    /// As [`forward_with`](Self::forward_with) with the fast path's flattened weights built
    /// by the caller (ignored on the plain path; built here, trainable, when not given).
    pub fn forward_weights(
        &self,
        history: &Tensor,
        noisy: &Tensor,
        cond: &Tensor,
        weights: Option<&BlockWeights>,
    ) -> Result<Tensor> {
        let built;
        let weights = match (self.path, weights) {
            (Backend::Fast(_), None) => {
                built = self.block_weights(true)?;
                Some(&built)
            }
            (_, w) => w,
        };
        let mut x = self.input.forward(&Tensor::cat(&[history, noisy], 1)?)?.broadcast_add(&self.pos)?;
        match (self.path, weights) {
            (Backend::Fast(kernels), Some(w)) => {
                if w.0.len() != self.layers.len() {
                    candle_core::bail!("block weights for {} blocks, the model has {}", w.0.len(), self.layers.len());
                }
                for (b, flat) in self.layers.iter().zip(&w.0) {
                    x = b.forward_fast(&x, cond, flat, kernels, self.cfg.ff)?;
                }
            }
            (Backend::Fast(_), None) | (Backend::Plain, _) => {
                for b in &self.layers {
                    x = b.forward(&x, cond)?;
                }
            }
        }
        self.output.forward(&self.final_ln.forward_with(&x.narrow(1, HISTORY, HORIZON)?, self.path)?)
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

/// `n` standard normal values from a seeded generator (Box–Muller), deterministic on every
/// machine.
pub fn seeded_normal(n: usize, seed: u64) -> Vec<f32> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let u: f64 = rng.random_range(f64::EPSILON..1.0);
            let v: f64 = rng.random();
            ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
        })
        .collect()
}

/// A fresh run's starting value of the variable `name` of shape `dims`, from `seed`: matrices
/// `N(0, 1/fan_in)` (candle's own initializers are not seeded), layer-norm gains 1, biases
/// and other vectors 0, and the learned position embedding the sinusoidal table (MDM's fixed
/// encoding, amplitude 1: with the usual N(0, 0.02) start it is 50× weaker than the frame
/// embeddings, and a first run's samples were one position repeated over all 60 frames after
/// 500 steps).
pub fn initial_value(name: &str, dims: &[usize], seed: u64) -> Result<Tensor> {
    let dev = candle_core::Device::Cpu;
    Ok(match dims {
        [rows, cols] if name == "pos" => {
            let table: Vec<f32> = (0..*rows)
                .flat_map(|p| {
                    (0..*cols).map(move |i| {
                        let f = (-(10000f64.ln()) * (2 * (i / 2)) as f64 / *cols as f64).exp();
                        let a = p as f64 * f;
                        (if i % 2 == 0 { a.sin() } else { a.cos() }) as f32
                    })
                })
                .collect();
            Tensor::from_vec(table, (*rows, *cols), &dev)?
        }
        [_, cols] => {
            (Tensor::from_vec(seeded_normal(dims.iter().product(), seed), dims, &dev)? / (*cols as f64).sqrt())?
        }
        _ if name.ends_with("weight") && name.contains("ln") => Tensor::ones(dims, DType::F32, &dev)?,
        _ => Tensor::zeros(dims, DType::F32, &dev)?,
    })
}

/// The weights of a deeper network made from `tensors` (a network of `from`): blocks
/// `0..from.layers` are copied and `layers − from.layers` new blocks are appended before the
/// final norm, each an identity at first — its three residual branches' output projections
/// (`out`, `cout`, `fc2`) zero, the rest of it seeded as a fresh run's ([`initial_value`]) so
/// that training can grow it. The network's function is
/// unchanged; only its capacity is. Returns the grown weights and their [`Config`].
pub fn grow_layers(
    tensors: &HashMap<String, Tensor>,
    from: &Config,
    layers: usize,
    seed: u64,
) -> Result<(HashMap<String, Tensor>, Config)> {
    if layers <= from.layers {
        candle_core::bail!("layers: expected more than the model's {} blocks, got {layers}", from.layers);
    }
    let to = Config { layers, ..*from };
    let dev = candle_core::Device::Cpu;
    let mut out = HashMap::new();
    for (i, (name, shape)) in super::sampler::expected_tensors(&to)?.into_iter().enumerate() {
        let block =
            name.strip_prefix("layers.").and_then(|r| r.split('.').next()).and_then(|b| b.parse::<usize>().ok());
        let t = match block {
            Some(b) if b >= from.layers => {
                if [".out.", ".cout.", ".fc2."].iter().any(|p| name.contains(p)) {
                    Tensor::zeros(shape.as_slice(), DType::F32, &dev)?
                } else {
                    initial_value(&name, &shape, seed.wrapping_mul(7919).wrapping_add(i as u64))?
                }
            }
            _ => {
                let t = tensors
                    .get(&name)
                    .ok_or_else(|| candle_core::Error::Msg(format!("tensor {name}: missing from the model to grow")))?;
                if t.dims() != shape.as_slice() {
                    candle_core::bail!("tensor {name}: shape {:?}, the model's config says {shape:?}", t.dims());
                }
                t.clone()
            }
        };
        out.insert(name, t);
    }
    Ok((out, to))
}

/// How one axis of a weight is widened by [`widen`].
#[derive(Debug, Clone, Copy)]
enum Axis {
    /// Not widened (a frame channel, a target coordinate, a position or action row).
    Keep,
    /// The latent width `d` → `2d`, as many times over as the tensor holds (`qkv`: 3, `ckv`:
    /// 2), each head's channels twice in a row, so head `h` of the wide model is head `h` of
    /// the narrow one seen twice.
    Latent,
    /// The feed-forward width `f` → `2f`: the units twice over.
    Ff,
    /// The time MLP's input, the sinusoidal features of [`sinusoid`] at `d` → `2d`: the
    /// narrow model's frequencies are every second one of the wide model's.
    Sinusoid,
}

/// The narrow index a wide index `j` of `axis` copies (`None`: a new sinusoid feature), and
/// whether it is the second copy of it.
fn narrow_index(axis: Axis, j: usize, c: &Config) -> (Option<usize>, bool) {
    let (d, dh) = (c.d_model, c.d_model / c.heads);
    match axis {
        Axis::Keep => (Some(j), false),
        Axis::Latent => {
            let (part, r) = (j / (2 * d), j % (2 * d));
            let (head, k) = (r / (2 * dh), r % (2 * dh));
            (Some(part * d + head * dh + k % dh), k >= dh)
        }
        Axis::Ff => (Some(j % c.ff), j >= c.ff),
        Axis::Sinusoid => {
            let (cos, k) = if j < d { (true, j) } else { (false, j - d) };
            if k % 2 == 1 { (None, false) } else { (Some(if cos { k / 2 } else { d / 2 + k / 2 }), false) }
        }
    }
}

/// How [`widen`] treats each tensor: its row (or only) axis and its column axis, and whether
/// the columns are a linear layer's input (then each of a twin pair carries half of the
/// narrow weight, so the sum over the twins is the narrow one) or a vector's entries (copied).
fn widen_rule(name: &str) -> (Axis, Axis, bool) {
    let layer = name.rsplit('.').nth(1).unwrap_or("");
    let out = match layer {
        "output" => Axis::Keep,
        "fc1" if name.starts_with("layers.") => Axis::Ff,
        _ => Axis::Latent,
    };
    let input = match layer {
        "input" => Axis::Keep,
        _ if name.starts_with("target.fc1") => Axis::Keep,
        _ if name.starts_with("time.fc1") => Axis::Sinusoid,
        "fc2" if name.starts_with("layers.") => Axis::Ff,
        _ => Axis::Latent,
    };
    match name {
        "pos" | "action_embed.weight" => (Axis::Keep, Axis::Latent, false),
        _ => (out, input, true),
    }
}

/// A copy of a model twice as wide (`d_model` and `ff` doubled, the heads kept, so each head
/// twice as wide), computing the same function (Net2Net's widening, Chen et al. 2016): each
/// latent channel and feed-forward unit is there twice, a layer reading them gives each twin
/// half of the narrow weight, the queries are scaled by `1/√2` so the attention logits keep
/// their scale (`1/√(d/h)` doubles its `d/h`), and the time MLP reads the narrow model's
/// frequencies among the wide sinusoid's (the others start at zero weight). Layer norms see
/// the same mean and variance over twins. So that the twins can learn apart, each pair's two
/// input weights get the same small seeded noise with opposite signs (N(0, (0.1 · rms/2)²) of
/// the matrix): it cancels while the twins' inputs are equal, as they are in the copy.
/// Returns the wide weights and their [`Config`].
pub fn widen(tensors: &HashMap<String, Tensor>, from: &Config, seed: u64) -> Result<(HashMap<String, Tensor>, Config)> {
    let to = Config { d_model: 2 * from.d_model, ff: 2 * from.ff, ..*from };
    let dev = candle_core::Device::Cpu;
    let q_scale = std::f32::consts::FRAC_1_SQRT_2;
    let mut out = HashMap::new();
    for (i, (name, shape)) in super::sampler::expected_tensors(&to)?.into_iter().enumerate() {
        let t = tensors
            .get(&name)
            .ok_or_else(|| candle_core::Error::Msg(format!("tensor {name}: missing from the model to widen")))?;
        let (rows_axis, cols_axis, linear_input) = widen_rule(&name);
        let is_query = |r: usize| {
            (name.ends_with("qkv.weight") || name.ends_with("qkv.bias")) && r < to.d_model || name.contains(".cq.")
        };
        let narrow_len = |axis: Axis, n: usize| if matches!(axis, Axis::Keep) { n } else { n / 2 };
        // A vector is a matrix of one column that is not widened.
        let (rows, cols, cols_axis) = match shape.as_slice() {
            [n] => (*n, 1, Axis::Keep),
            [r, c] => (*r, *c, cols_axis),
            other => candle_core::bail!("tensor {name}: unexpected shape {other:?}"),
        };
        let narrow_cols = narrow_len(cols_axis, cols);
        let narrow: Vec<usize> = [narrow_len(rows_axis, rows), narrow_cols].into_iter().take(shape.len()).collect();
        if t.dims() != narrow.as_slice() {
            candle_core::bail!("tensor {name}: shape {:?}, the model's config says {narrow:?}", t.dims());
        }
        let v = t.flatten_all()?.to_vec1::<f32>()?;
        let twins = linear_input && matches!(cols_axis, Axis::Latent | Axis::Ff);
        let rms = (v.iter().map(|x| x * x).sum::<f32>() / v.len().max(1) as f32).sqrt();
        let noise = if twins {
            seeded_normal(rows * narrow_cols, seed.wrapping_mul(7919).wrapping_add(i as u64))
        } else {
            Vec::new()
        };
        let sigma = 0.1 * rms / 2.0;
        let mut wide = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            let sr = narrow_index(rows_axis, r, from).0.unwrap_or(0);
            let scale = if is_query(r) { q_scale } else { 1.0 };
            for c in 0..cols {
                let (sc, second) = narrow_index(cols_axis, c, from);
                let x = match sc {
                    None => 0.0,
                    Some(sc) if twins => {
                        let e = sigma * noise[r * narrow_cols + sc];
                        0.5 * v[sr * narrow_cols + sc] + if second { -e } else { e }
                    }
                    Some(sc) => v[sr * narrow_cols + sc],
                };
                wide.push(x * scale);
            }
        }
        out.insert(name, Tensor::from_vec(wide, shape.as_slice(), &dev)?);
    }
    Ok((out, to))
}

impl Batch {
    /// Random frames and targets with every step, action (none included) and a dropped
    /// target every third sample: what benchmarks and equality checks feed the network.
    /// Deterministic (seed 0).
    pub fn random(b: usize, dev: &candle_core::Device) -> Result<Batch> {
        Self::seeded(b, 0, dev)
    }

    /// As [`random`](Self::random) from `seed`.
    pub fn seeded(b: usize, seed: u64, dev: &candle_core::Device) -> Result<Batch> {
        Ok(Batch {
            history: Tensor::from_vec(seeded_normal(b * HISTORY * FRAME_DIM, seed), (b, HISTORY, FRAME_DIM), dev)?,
            noisy: Tensor::from_vec(seeded_normal(b * HORIZON * FRAME_DIM, seed + 1), (b, HORIZON, FRAME_DIM), dev)?,
            t: Tensor::from_vec((0..b as u32).map(|i| (7 * i) % 30).collect::<Vec<_>>(), b, dev)?,
            target: Tensor::from_vec(seeded_normal(b * 3, seed + 2), (b, 3), dev)?,
            target_mask: Tensor::from_vec(
                (0..b).map(|i| if i % 3 == 2 { 0f32 } else { 1.0 }).collect::<Vec<_>>(),
                b,
                dev,
            )?,
            action: Tensor::from_vec((0..b as u32).map(|i| i % 6).collect::<Vec<_>>(), b, dev)?,
        })
    }
}

impl Denoiser {
    /// The forward pass on a [`Batch`] with `noisy` in place of the batch's own.
    pub fn forward_batch(&self, b: &Batch, noisy: &Tensor) -> Result<Tensor> {
        self.forward(&b.history, noisy, &b.t, &b.target, &b.target_mask, &b.action)
    }

    /// As [`forward_batch`](Self::forward_batch) with prebuilt block weights.
    pub fn forward_batch_weights(&self, b: &Batch, noisy: &Tensor, w: Option<&BlockWeights>) -> Result<Tensor> {
        let cond = self.conditions(&b.t, &b.target, &b.target_mask, &b.action)?;
        self.forward_weights(&b.history, noisy, &cond, w)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_configuration_of_a_few_bytes_cannot_ask_for_terabytes() {
        assert!(Config::default().validate().is_ok());
        let huge = Config { d_model: 1 << 20, ..Config::default() };
        let e = huge.validate().unwrap_err();
        assert!(e.contains("weights") && e.contains(&MAX_PARAMETERS.to_string()), "{e}");
        let overflow = Config { d_model: 1 << 62, ..Config::default() };
        assert!(overflow.validate().unwrap_err().contains("2^64"));
        assert!(Config { heads: 0, ..Config::default() }.validate().unwrap_err().contains("model.heads"));
        assert!(Config { heads: 3, ..Config::default() }.validate().unwrap_err().contains("divisor"));
        assert!(Config { layers: 0, ..Config::default() }.validate().unwrap_err().contains("model.layers"));
    }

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

    /// A small model with every variable randomized (layer norms too, so their gradients
    /// are exercised away from the identity).
    fn small_model(path: Backend) -> Result<(Denoiser, VarMap)> {
        small_model_seeded(path, 7)
    }

    /// A small model with every variable set from `seed`: weights N(0, 1/fan-in), layer-norm
    /// gains 1 ± 0.1, biases and the rest N(0, 0.1) — so layer-norm and bias gradients are
    /// exercised away from the identity, and every run sees the same numbers.
    fn small_model_seeded(path: Backend, seed: u64) -> Result<(Denoiser, VarMap)> {
        let dev = Device::Cpu;
        let cfg = Config { d_model: 32, layers: 2, heads: 4, ff: 48, actions: 5 };
        let vm = VarMap::new();
        let m = Denoiser::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), cfg)?.with_backend(path);
        let data = vm.data().lock().unwrap();
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for (i, name) in names.into_iter().enumerate() {
            let v = &data[name];
            let z = Tensor::from_vec(seeded_normal(v.elem_count(), seed * 1000 + i as u64), v.shape(), &dev)?;
            let val = match v.dims() {
                [_, cols] => (z / (*cols as f64).sqrt())?,
                _ if name.contains("ln") && name.ends_with("weight") => ((z * 0.1)? + 1.0)?,
                _ => (z * 0.1)?,
            };
            v.set(&val)?;
        }
        drop(data);
        Ok((m, vm))
    }

    fn paths() -> Vec<Backend> {
        let mut v = vec![Backend::Fast(Kernels::portable())];
        if Kernels::detect() != Kernels::portable() {
            v.push(Backend::Fast(Kernels::detect()));
        }
        v
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
    }

    #[test]
    fn fast_path_equals_plain_outputs_and_gradients() -> Result<()> {
        let (plain, vm) = small_model(Backend::Plain)?;
        let b = Batch::random(3, &Device::Cpu)?;
        let noisy = candle_core::Var::from_tensor(&b.noisy)?;
        let r = Tensor::from_vec(seeded_normal(3 * HORIZON * FRAME_DIM, 99), (3, HORIZON, FRAME_DIM), &Device::Cpu)?;
        let run = |m: &Denoiser| -> Result<(Tensor, candle_core::backprop::GradStore)> {
            let y = m.forward_batch(&b, noisy.as_tensor())?;
            let g = (&y * &r)?.sum_all()?.backward()?;
            Ok((y, g))
        };
        let (y0, g0) = run(&plain)?;
        for path in paths() {
            let fast = plain.clone().with_backend(path);
            let (y1, g1) = run(&fast)?;
            let dy = max_diff(&y0, &y1)?;
            assert!(dy < 1e-4, "{}: outputs differ by {dy}", path.name());
            let gi = (g0.get(noisy.as_tensor()).unwrap(), g1.get(noisy.as_tensor()).expect("input gradient"));
            let scale = gi.0.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?.max(1.0);
            assert!(
                max_diff(gi.0, gi.1)? < 1e-4 * scale,
                "{}: input gradients differ by {} (scale {scale})",
                path.name(),
                max_diff(gi.0, gi.1)?
            );
            for (name, v) in vm.data().lock().unwrap().iter() {
                let (a, c) = (
                    g0.get(v.as_tensor()).expect("plain gradient"),
                    g1.get(v.as_tensor()).unwrap_or_else(|| panic!("{}: no gradient for {name}", path.name())),
                );
                let scale = a.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?.max(1.0);
                let diff = max_diff(a, c)?;
                assert!(diff < 2e-4 * scale, "{}: gradient of {name} differs by {diff} (scale {scale})", path.name());
            }
            // Detached block weights: the same output, the input gradient still flows.
            let w = fast.block_weights(false)?;
            let y2 = fast.forward_batch_weights(&b, noisy.as_tensor(), Some(&w))?;
            assert!(max_diff(&y1, &y2)? == 0.0);
            let g2 = (&y2 * &r)?.sum_all()?.backward()?;
            assert!(max_diff(g2.get(noisy.as_tensor()).unwrap(), gi.1)? < 1e-5);
        }
        Ok(())
    }

    #[test]
    fn fast_path_input_gradient_matches_finite_differences() -> Result<()> {
        for path in paths().into_iter().chain([Backend::Plain]) {
            let (m, _) = small_model(path)?;
            let b = Batch::random(2, &Device::Cpu)?;
            let r =
                Tensor::from_vec(seeded_normal(2 * HORIZON * FRAME_DIM, 98), (2, HORIZON, FRAME_DIM), &Device::Cpu)?;
            let loss = |noisy: &Tensor| -> Result<f64> {
                Ok((m.forward_batch(&b, noisy)? * &r)?.sum_all()?.to_scalar::<f32>()? as f64)
            };
            let noisy = candle_core::Var::from_tensor(&b.noisy)?;
            let g = (m.forward_batch(&b, noisy.as_tensor())? * &r)?.sum_all()?.backward()?;
            let g = g.get(noisy.as_tensor()).unwrap().flatten_all()?.to_vec1::<f32>()?;
            // Directional derivatives along random directions: every input moves at once, so
            // the difference quotient is far above f32 round-off.
            let g = Tensor::from_vec(g, b.noisy.shape(), &Device::Cpu)?;
            // Richardson extrapolation of two central differences cancels the h² term of
            // this strongly nonlinear function (the plain central difference is off by ~2 %
            // for the plain path as much as for the fast one).
            let h = 2e-3;
            for dir in 0..3 {
                let v = Tensor::from_vec(seeded_normal(b.noisy.elem_count(), 50 + dir), b.noisy.shape(), &Device::Cpu)?;
                let cd = |h: f64| -> Result<f64> {
                    Ok((loss(&(&b.noisy + (&v * h)?)?)? - loss(&(&b.noisy - (&v * h)?)?)?) / (2.0 * h))
                };
                let fd = (4.0 * cd(h / 2.0)? - cd(h)?) / 3.0;
                let an = (&g * &v)?.sum_all()?.to_scalar::<f32>()? as f64;
                // 2 %: what f32 forward passes resolve on this function (the exact check is the
                // 1e-4 equality with candle's own autograd above); a missing or wrong term is
                // off by far more.
                assert!(
                    (fd - an).abs() < 2e-2 * (1.0 + an.abs()),
                    "{}: directional derivative fd {fd} vs {an}",
                    path.name()
                );
            }
        }
        Ok(())
    }

    #[test]
    fn flat_block_weights_follow_the_documented_layout() -> Result<()> {
        let (m, vm) = small_model(Backend::Fast(Kernels::portable()))?;
        let w = m.block_weights(false)?;
        let data = vm.data().lock().unwrap();
        for (l, flat) in w.0.iter().enumerate() {
            let mut off = 0;
            for (name, [r, c]) in super::super::fast::block_param_shapes(32, 48) {
                let v =
                    data.get(&format!("layers.{l}.{name}")).unwrap_or_else(|| panic!("no variable layers.{l}.{name}"));
                let seg = flat.narrow(0, off, r * c)?;
                // Weights are stored transposed, vectors as they are.
                let want = if r > 1 {
                    v.as_tensor().t()?.contiguous()?.flatten_all()?
                } else {
                    v.as_tensor().flatten_all()?
                };
                assert_eq!(max_diff(&seg, &want)?, 0.0, "layers.{l}.{name}");
                off += r * c;
            }
            assert_eq!(off, flat.dim(0)?);
        }
        Ok(())
    }

    /// The network of `cfg` with `weights`, checked to give `m`'s outputs on `b` within `tol`
    /// on the plain path and every fast one.
    fn same_function(
        m: &Denoiser,
        weights: &HashMap<String, Tensor>,
        cfg: Config,
        b: &Batch,
        tol: f32,
    ) -> Result<(Denoiser, VarMap)> {
        let vm = VarMap::new();
        let g = Denoiser::new(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu), cfg)?;
        for (name, var) in vm.data().lock().unwrap().iter() {
            var.set(&weights[name])?;
        }
        let y = m.forward_batch(b, &b.noisy)?;
        for path in std::iter::once(Backend::Plain).chain(paths()) {
            let yg = g.clone().with_backend(path).forward_batch(b, &b.noisy)?;
            assert!(max_diff(&y, &yg)? < tol, "{}: outputs differ by {}", path.name(), max_diff(&y, &yg)?);
        }
        Ok((g, vm))
    }

    #[test]
    fn grown_model_computes_the_same_function_and_its_new_blocks_can_learn() -> Result<()> {
        let dev = Device::Cpu;
        let (m, vm) = small_model_seeded(Backend::Plain, 3)?;
        let cfg = Config { d_model: 32, layers: 2, heads: 4, ff: 48, actions: 5 };
        let tensors: HashMap<String, Tensor> =
            vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap())).collect();
        let (grown, to) = grow_layers(&tensors, &cfg, 4, 7)?;
        assert_eq!(to, Config { layers: 4, ..cfg });
        let want = super::super::sampler::expected_tensors(&to)?;
        assert_eq!(grown.len(), want.len());
        for (name, shape) in &want {
            assert_eq!(grown[name].dims(), shape.as_slice(), "{name}");
        }
        // The new blocks: zero residual outputs, seeded (non-zero) inner weights, unit norms.
        let abs_max =
            |n: &str| grown[n].abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        for n in ["layers.2.out.weight", "layers.3.cout.weight", "layers.3.fc2.bias"] {
            assert_eq!(abs_max(n), 0.0, "{n}");
        }
        assert!(abs_max("layers.2.qkv.weight") > 0.1 && abs_max("layers.3.fc1.weight") > 0.1);
        assert_eq!(max_diff(&grown["layers.3.ln2.weight"], &Tensor::ones(32, DType::F32, &dev)?)?, 0.0);
        // The old ones are copied.
        assert_eq!(max_diff(&grown["layers.1.out.weight"], &tensors["layers.1.out.weight"])?, 0.0);
        // The same outputs, on the plain path and the fast ones.
        let b = Batch::random(3, &dev)?;
        let (g, gvm) = same_function(&m, &grown, to, &b, 1e-5)?;
        // Training reaches the new blocks: their output projections get a gradient.
        let r = Tensor::from_vec(seeded_normal(3 * HORIZON * FRAME_DIM, 5), (3, HORIZON, FRAME_DIM), &dev)?;
        let grads = (g.forward_batch(&b, &b.noisy)? * &r)?.sum_all()?.backward()?;
        let gvars = gvm.data().lock().unwrap();
        let gw = grads.get(gvars["layers.3.fc2.weight"].as_tensor()).expect("a gradient for the new block");
        assert!(gw.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()? > 0.0);
        // Not deeper: an error naming the field.
        let e = grow_layers(&tensors, &cfg, 2, 0).unwrap_err().to_string();
        assert!(e.contains("layers") && e.contains("more than"), "{e}");
        Ok(())
    }

    #[test]
    fn widened_model_computes_the_same_function_and_its_twins_can_learn_apart() -> Result<()> {
        let dev = Device::Cpu;
        let (m, vm) = small_model_seeded(Backend::Plain, 4)?;
        let cfg = Config { d_model: 32, layers: 2, heads: 4, ff: 48, actions: 5 };
        let tensors: HashMap<String, Tensor> =
            vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap())).collect();
        let (wide, to) = widen(&tensors, &cfg, 3)?;
        assert_eq!(to, Config { d_model: 64, ff: 96, ..cfg });
        let want = super::super::sampler::expected_tensors(&to)?;
        assert_eq!(wide.len(), want.len());
        for (name, shape) in &want {
            assert_eq!(wide[name].dims(), shape.as_slice(), "{name}");
        }
        // The same outputs on the plain path and the fast ones (batch steps 0..29: every
        // frequency of the time features is exercised).
        let b = Batch::random(4, &dev)?;
        let (w, wvm) = same_function(&m, &wide, to, &b, 1e-4)?;
        // Twins start apart in their input weights (the cancelling noise), so their gradients
        // differ: the feed-forward units 0 and 48 of block 0, the latent channels 0 and 8 (head
        // 0's first channel and its twin).
        let col = |t: &Tensor, c: usize| t.narrow(1, c, 1).unwrap();
        let fc2 = &wide["layers.0.fc2.weight"];
        assert!(max_diff(&col(fc2, 0), &col(fc2, 48))? > 0.0);
        let r = Tensor::from_vec(seeded_normal(4 * HORIZON * FRAME_DIM, 9), (4, HORIZON, FRAME_DIM), &dev)?;
        let grads = (w.forward_batch(&b, &b.noisy)? * &r)?.sum_all()?.backward()?;
        let vars = wvm.data().lock().unwrap();
        let g = grads.get(vars["layers.0.fc1.weight"].as_tensor()).expect("a gradient");
        assert!(max_diff(&g.narrow(0, 0, 1)?, &g.narrow(0, 48, 1)?)? > 1e-6, "twin units get different gradients");
        let g = grads.get(vars["layers.1.out.weight"].as_tensor()).expect("a gradient");
        assert!(max_diff(&g.narrow(0, 0, 1)?, &g.narrow(0, 8, 1)?)? > 1e-6, "twin channels get different gradients");
        // A model of another shape than its config says: an error naming the tensor.
        let mut bad = tensors.clone();
        bad.insert("output.weight".into(), Tensor::zeros((10, 16), DType::F32, &dev)?);
        let e = widen(&bad, &cfg, 0).unwrap_err().to_string();
        assert!(e.contains("output.weight") && e.contains("shape"), "{e}");
        Ok(())
    }
}
