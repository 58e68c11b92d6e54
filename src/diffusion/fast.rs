//! The fast path of the denoiser: each transformer block, and the final layer norm, as one
//! candle custom op with a hand-written backward pass over the [`super::kernels`].
//!
//! Why a whole block: candle's CPU backend runs every elementwise op as a separate pass
//! through memory with its own thread hand-off, its composite layer norm and softmax take
//! five to eight passes each, the erf of GELU is scalar libm, and its backward materializes
//! the transposes. Here a block is: three fused layer norms, six GEMMs on the whole batch
//! (`[B·n, d]` rows, strided views instead of transposes), attention per sample with the
//! softmax fused, and the activations the backward needs kept by the op itself (no graph
//! nodes, no copies). The op sits in candle's graph like any other: its inputs are the
//! block's input `[B, n, d]`, the condition tokens `[B, c, d]` and the block's parameters
//! flattened into one vector (a `Tensor::cat` of the named weights, so gradients reach the
//! `VarMap`'s variables through candle's own `cat` backward).
//!
//! The layout of the flat parameters is [`BlockParams`]; the math is the plain model's
//! (`model::Block::forward`), and the tests check outputs and gradients against it.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use super::kernels::{self, Kernels, Mat, MatMut, Par};

/// Offsets of one block's parameters in its flat vector, in the order
/// `ln1.{weight,bias}, qkv.{weight,bias}, out, ln2, cq, ckv, cout, ln3, fc1, fc2` with
/// every linear's weight stored *transposed* — `[in, out]` row-major, the layout that
/// `gemm` multiplies without a strided repacking (measured at B = 1: 123 GFLOP/s against
/// 76 for the `[out, in]` layout on the 65×256·256×768 product) — followed by its bias.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockParams {
    /// Width.
    pub d: usize,
    /// Feed-forward width.
    pub f: usize,
}

/// The parameter tensors of a block in flat order: `(name, [rows, cols])` of the variable
/// (a vector has `rows = 1`; a weight `[out, in]` is stored as its transpose).
pub fn block_param_shapes(d: usize, f: usize) -> [(&'static str, [usize; 2]); 20] {
    [
        ("ln1.weight", [1, d]),
        ("ln1.bias", [1, d]),
        ("qkv.weight", [3 * d, d]),
        ("qkv.bias", [1, 3 * d]),
        ("out.weight", [d, d]),
        ("out.bias", [1, d]),
        ("ln2.weight", [1, d]),
        ("ln2.bias", [1, d]),
        ("cq.weight", [d, d]),
        ("cq.bias", [1, d]),
        ("ckv.weight", [2 * d, d]),
        ("ckv.bias", [1, 2 * d]),
        ("cout.weight", [d, d]),
        ("cout.bias", [1, d]),
        ("ln3.weight", [1, d]),
        ("ln3.bias", [1, d]),
        ("fc1.weight", [f, d]),
        ("fc1.bias", [1, f]),
        ("fc2.weight", [d, f]),
        ("fc2.bias", [1, d]),
    ]
}

impl BlockParams {
    fn offsets(&self) -> [usize; 21] {
        let mut o = [0usize; 21];
        for (i, (_, [r, c])) in block_param_shapes(self.d, self.f).iter().enumerate() {
            o[i + 1] = o[i] + r * c;
        }
        o
    }
    /// Number of floats.
    pub fn len(&self) -> usize {
        self.offsets()[20]
    }
    /// Whether there are none (never, for a real block).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn split<'a>(&self, p: &'a [f32]) -> [&'a [f32]; 20] {
        let o = self.offsets();
        std::array::from_fn(|i| &p[o[i]..o[i + 1]])
    }
    fn split_mut<'a>(&self, p: &'a mut [f32]) -> [&'a mut [f32]; 20] {
        let o = self.offsets();
        let mut rest = p;
        let mut out: Vec<&'a mut [f32]> = Vec::with_capacity(20);
        for i in 0..20 {
            let (a, b) = rest.split_at_mut(o[i + 1] - o[i]);
            out.push(a);
            rest = b;
        }
        out.try_into().unwrap_or_else(|_| unreachable!("20 slices"))
    }
}

/// What the backward pass needs from the forward pass of one block.
#[derive(Debug)]
struct Saved {
    a1: Vec<f32>,
    s1: (Vec<f32>, Vec<f32>),
    qkv: Vec<f32>,
    p1: Vec<f32>,
    o1: Vec<f32>,
    x2: Vec<f32>,
    a2: Vec<f32>,
    s2: (Vec<f32>, Vec<f32>),
    q2: Vec<f32>,
    ckv: Vec<f32>,
    p2: Vec<f32>,
    o2: Vec<f32>,
    x3: Vec<f32>,
    a3: Vec<f32>,
    s3: (Vec<f32>, Vec<f32>),
    hpre: Vec<f32>,
    hact: Vec<f32>,
}

impl Saved {
    fn into_buffers(self) -> [Vec<f32>; 20] {
        let Saved { a1, s1, qkv, p1, o1, x2, a2, s2, q2, ckv, p2, o2, x3, a3, s3, hpre, hact } = self;
        [a1, s1.0, s1.1, qkv, p1, o1, x2, a2, s2.0, s2.1, q2, ckv, p2, o2, x3, a3, s3.0, s3.1, hpre, hact]
    }
}

/// One transformer block as a custom op (see the module docs).
#[derive(Debug)]
pub struct BlockOp {
    /// Batch.
    pub b: usize,
    /// Tokens.
    pub n: usize,
    /// Condition tokens.
    pub c: usize,
    /// Heads.
    pub h: usize,
    /// Parameter layout.
    pub params: BlockParams,
    /// Which compilation of the elementwise kernels runs.
    pub kernels: Kernels,
    /// Keep the activations for a backward pass (set when an input is tracked).
    pub save: bool,
    saved: Mutex<Option<Saved>>,
}

fn cpu_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else { bail!("{what}: expected f32") };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("{what}: expected a contiguous tensor"),
    }
}

/// Runs `f` on the f32 contents of contiguous tensors without copying them.
fn with_f32<R, const N: usize>(ts: [&Tensor; N], f: impl FnOnce([&[f32]; N]) -> R) -> Result<R> {
    let guards: Vec<_> = ts.iter().map(|t| t.storage_and_layout()).collect();
    let mut slices: Vec<&[f32]> = Vec::with_capacity(N);
    for (g, t) in guards.iter().zip(ts) {
        let candle_core::Storage::Cpu(s) = &*g.0 else { bail!("the fast denoiser runs on the CPU") };
        slices.push(cpu_f32(s, g.1, "tensor").map_err(|e| e.context(format!("shape {:?}", t.dims())))?);
    }
    let arr: [&[f32]; N] = slices.try_into().unwrap_or_else(|_| unreachable!("N slices"));
    Ok(f(arr))
}

/// Reused buffers. The block's intermediates are tens to hundreds of MB at B = 500; fresh
/// ones would be new `mmap`s every call (glibc maps blocks over 32 MB directly) whose every
/// page faults on first touch — measured as a tenth of the forward time. Buffers keep their
/// length when returned, so taking one never reads uninitialized memory; every user
/// overwrites the whole buffer.
static POOL: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());
/// Most bytes the pool keeps.
const POOL_MAX_BYTES: usize = 6 << 30;

fn take(len: usize) -> Vec<f32> {
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    // Only a close fit: handing a much larger buffer to a small request would leave the next
    // large request to a fresh allocation (the block's output leaves the pool every call).
    let best = pool
        .iter()
        .enumerate()
        .filter(|(_, v)| v.capacity() >= len && v.capacity() <= len + len / 4)
        .min_by_key(|(_, v)| v.capacity())
        .map(|(i, _)| i);
    match best {
        Some(i) => {
            let mut v = pool.swap_remove(i);
            drop(pool);
            if v.len() >= len {
                v.truncate(len);
            } else {
                v.resize(len, 0.0);
            }
            v
        }
        None => {
            drop(pool);
            vec![0f32; len]
        }
    }
}

fn give(bufs: impl IntoIterator<Item = Vec<f32>>) {
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let mut bytes: usize = pool.iter().map(|v| v.capacity() * 4).sum();
    for v in bufs {
        if bytes + v.capacity() * 4 <= POOL_MAX_BYTES {
            bytes += v.capacity() * 4;
            pool.push(v);
        }
    }
}

/// `y = x Wᵀ + b` over `m` rows, `wt` = `Wᵀ` (`[i, o]` row-major).
fn linear(k: Kernels, x: &[f32], m: usize, i: usize, wt: &[f32], b: &[f32], o: usize) -> Vec<f32> {
    let mut y = take(m * o);
    kernels::matmul(MatMut::new(&mut y, m, o, o), Mat::new(x, m, i, i), Mat::new(wt, i, o, o), false, Par::Pool);
    kernels::add_bias(k, &mut y, b);
    y
}

/// Backward of [`linear`]: `gWᵀ = xᵀ gy` (the stored layout), `gb = Σ gy`, and
/// `gx = gy W` (accumulated into `gx` when `accumulate`).
#[allow(clippy::too_many_arguments)]
fn linear_bwd(
    k: Kernels,
    gy: &[f32],
    x: &[f32],
    m: usize,
    i: usize,
    wt: &[f32],
    o: usize,
    gx: Option<(&mut [f32], bool)>,
    gwb: Option<(&mut [f32], &mut [f32])>,
) {
    if let Some((gw, gb)) = gwb {
        kernels::matmul(MatMut::new(gw, i, o, o), Mat::new(x, m, i, i).t(), Mat::new(gy, m, o, o), false, Par::Pool);
        kernels::col_sum(k, gy, gb);
    }
    if let Some((gx, acc)) = gx {
        kernels::matmul(MatMut::new(gx, m, i, i), Mat::new(gy, m, o, o), Mat::new(wt, i, o, o).t(), acc, Par::Pool);
    }
}

fn norm(k: Kernels, x: &[f32], d: usize, w: &[f32], b: &[f32]) -> (Vec<f32>, (Vec<f32>, Vec<f32>)) {
    let rows = x.len() / d;
    let (mut y, mut m, mut r) = (take(x.len()), take(rows), take(rows));
    kernels::layer_norm(k, x, d, w, b, &mut y, &mut m, &mut r);
    (y, (m, r))
}

/// Multi-head attention for one sample: `q` rows `n` (row stride `qs`), `kv` keys and values
/// `nk` rows (strides `ks`, values at column offset `voff`), into `out` (`n × d`, stride `d`),
/// probabilities into `p` (`h × n × nk`).
#[allow(clippy::too_many_arguments)]
fn attend_one(
    k: Kernels,
    q: &[f32],
    qs: usize,
    kv: &[f32],
    ks: usize,
    voff: usize,
    n: usize,
    nk: usize,
    h: usize,
    d: usize,
    out: &mut [f32],
    p: &mut [f32],
) {
    let dh = d / h;
    let scale = 1.0 / (dh as f32).sqrt();
    for hd in 0..h {
        let ph = &mut p[hd * n * nk..(hd + 1) * n * nk];
        kernels::matmul(
            MatMut::new(ph, n, nk, nk),
            Mat::new(&q[hd * dh..], n, dh, qs),
            Mat::new(&kv[hd * dh..], nk, dh, ks).t(),
            false,
            Par::Serial,
        );
        for v in ph.iter_mut() {
            *v *= scale;
        }
        kernels::softmax_rows(k, ph, nk);
        kernels::matmul(
            MatMut::new(&mut out[hd * dh..], n, dh, d),
            Mat::new(ph, n, nk, nk),
            Mat::new(&kv[voff + hd * dh..], nk, dh, ks),
            false,
            Par::Serial,
        );
    }
}

/// Backward of [`attend_one`] given `go` (`n × d`): gradients of queries into `gq` (row
/// stride `gqs`, overwritten), of keys and values into `gkv` (stride `gks`, values at
/// `voff` as in `kv`, overwritten).
#[allow(clippy::too_many_arguments)]
fn attend_one_bwd(
    k: Kernels,
    go: &[f32],
    q: &[f32],
    qs: usize,
    kv: &[f32],
    ks: usize,
    voff: usize,
    n: usize,
    nk: usize,
    h: usize,
    d: usize,
    p: &[f32],
    gq: &mut [f32],
    gqs: usize,
    gkv: &mut [f32],
    gks: usize,
    tmp: &mut [f32],
) {
    let dh = d / h;
    let scale = 1.0 / (dh as f32).sqrt();
    for hd in 0..h {
        let ph = &p[hd * n * nk..(hd + 1) * n * nk];
        let go_h = Mat::new(&go[hd * dh..], n, dh, d);
        // dV = Pᵀ dO
        kernels::matmul(
            MatMut::new(&mut gkv[voff + hd * dh..], nk, dh, gks),
            Mat::new(ph, n, nk, nk).t(),
            go_h,
            false,
            Par::Serial,
        );
        // dP = dO Vᵀ, then dS = scale · P ∘ (dP − rowsum(dP ∘ P))
        let dp = &mut tmp[..n * nk];
        kernels::matmul(
            MatMut::new(dp, n, nk, nk),
            go_h,
            Mat::new(&kv[voff + hd * dh..], nk, dh, ks).t(),
            false,
            Par::Serial,
        );
        kernels::softmax_bwd_rows(k, ph, dp, nk, scale);
        // dQ = dS K, dK = dSᵀ Q
        kernels::matmul(
            MatMut::new(&mut gq[hd * dh..], n, dh, gqs),
            Mat::new(dp, n, nk, nk),
            Mat::new(&kv[hd * dh..], nk, dh, ks),
            false,
            Par::Serial,
        );
        kernels::matmul(
            MatMut::new(&mut gkv[hd * dh..], nk, dh, gks),
            Mat::new(dp, n, nk, nk).t(),
            Mat::new(&q[hd * dh..], n, dh, qs),
            false,
            Par::Serial,
        );
    }
}

impl BlockOp {
    /// A block op for `b` samples of `n` tokens with `c` condition tokens and `h` heads.
    pub fn new(b: usize, n: usize, c: usize, h: usize, params: BlockParams, kernels: Kernels, save: bool) -> BlockOp {
        BlockOp { b, n, c, h, params, kernels, save, saved: Mutex::new(None) }
    }

    fn forward_impl(&self, x: &[f32], cond: &[f32], p: &[f32]) -> (Vec<f32>, Saved) {
        let (k, b, n, c, h) = (self.kernels, self.b, self.n, self.c, self.h);
        let (d, f) = (self.params.d, self.params.f);
        let m = b * n;
        let [
            ln1w,
            ln1b,
            wqkv,
            bqkv,
            wout,
            bout,
            ln2w,
            ln2b,
            wcq,
            bcq,
            wckv,
            bckv,
            wcout,
            bcout,
            ln3w,
            ln3b,
            w1,
            b1,
            w2,
            b2,
        ] = self.params.split(p);
        // Self-attention.
        let (a1, s1) = norm(k, x, d, ln1w, ln1b);
        let qkv = linear(k, &a1, m, d, wqkv, bqkv, 3 * d);
        let mut o1 = take(m * d);
        let mut p1 = take(b * h * n * n);
        o1.par_chunks_mut(n * d).zip(p1.par_chunks_mut(h * n * n)).zip(qkv.par_chunks(n * 3 * d)).for_each(
            |((o, p), qkv)| {
                attend_one(k, qkv, 3 * d, &qkv[d..], 3 * d, d, n, n, h, d, o, p);
            },
        );
        let mut x2 = linear(k, &o1, m, d, wout, bout, d);
        kernels::add(k, &mut x2, x);
        // Cross-attention to the condition tokens.
        let (a2, s2) = norm(k, &x2, d, ln2w, ln2b);
        let q2 = linear(k, &a2, m, d, wcq, bcq, d);
        let ckv = linear(k, cond, b * c, d, wckv, bckv, 2 * d);
        let mut o2 = take(m * d);
        let mut p2 = take(b * h * n * c);
        o2.par_chunks_mut(n * d)
            .zip(p2.par_chunks_mut(h * n * c))
            .zip(q2.par_chunks(n * d).zip(ckv.par_chunks(c * 2 * d)))
            .for_each(|((o, p), (q, kv))| {
                attend_one(k, q, d, kv, 2 * d, d, n, c, h, d, o, p);
            });
        let mut x3 = linear(k, &o2, m, d, wcout, bcout, d);
        kernels::add(k, &mut x3, &x2);
        // Feed-forward.
        let (a3, s3) = norm(k, &x3, d, ln3w, ln3b);
        let hpre = linear(k, &a3, m, d, w1, b1, f);
        let mut hact = take(m * f);
        kernels::gelu(k, &hpre, &mut hact);
        let mut y = linear(k, &hact, m, f, w2, b2, d);
        kernels::add(k, &mut y, &x3);
        (y, Saved { a1, s1, qkv, p1, o1, x2, a2, s2, q2, ckv, p2, o2, x3, a3, s3, hpre, hact })
    }

    /// Gradients of the block's input, condition tokens and (if `want_params`) parameters.
    fn backward_impl(
        &self,
        s: &Saved,
        x: &[f32],
        cond: &[f32],
        p: &[f32],
        gy: &[f32],
        want_params: bool,
    ) -> (Vec<f32>, Vec<f32>, Option<Vec<f32>>) {
        let (k, b, n, c, h) = (self.kernels, self.b, self.n, self.c, self.h);
        let (d, f) = (self.params.d, self.params.f);
        let m = b * n;
        let [ln1w, _, wqkv, _, wout, _, ln2w, _, wcq, _, wckv, _, wcout, _, ln3w, _, w1, _, w2, _] =
            self.params.split(p);
        let mut gp = if want_params { vec![0f32; self.params.len()] } else { Vec::new() };
        let mut gs: Option<[&mut [f32]; 20]> = if want_params { Some(self.params.split_mut(&mut gp)) } else { None };
        macro_rules! wb {
            ($i:expr) => {
                match gs.as_mut() {
                    Some(g) => {
                        let (a, bb) = g.split_at_mut($i + 1);
                        Some((&mut *a[$i], &mut *bb[0]))
                    }
                    None => None,
                }
            };
        }
        // Feed-forward: y = x3 + fc2(gelu(fc1(ln3(x3)))).
        let mut g_hact = take(m * f);
        linear_bwd(k, gy, &s.hact, m, f, w2, d, Some((&mut g_hact, false)), wb!(18));
        let mut g_hpre = take(m * f);
        kernels::gelu_bwd(k, &s.hpre, &g_hact, &mut g_hpre);
        let mut g_a = take(m * d);
        linear_bwd(k, &g_hpre, &s.a3, m, d, w1, f, Some((&mut g_a, false)), wb!(16));
        give([g_hact, g_hpre]);
        let mut gx3 = take(m * d);
        gx3.copy_from_slice(gy);
        let (mut gw, mut gb) = (vec![0f32; d], vec![0f32; d]);
        kernels::layer_norm_bwd(k, &g_a, &s.x3, d, &s.s3.0, &s.s3.1, ln3w, &mut gx3, true, &mut gw, &mut gb);
        if let Some((w, bb)) = wb!(14) {
            w.copy_from_slice(&gw);
            bb.copy_from_slice(&gb);
        }
        // Cross-attention: x3 = x2 + cout(attn(cq(ln2(x2)), ckv(cond))).
        let mut g_o = take(m * d);
        linear_bwd(k, &gx3, &s.o2, m, d, wcout, d, Some((&mut g_o, false)), wb!(12));
        let mut g_q = take(m * d);
        let mut g_ckv = take(b * c * 2 * d);
        g_q.par_chunks_mut(n * d)
            .zip(g_ckv.par_chunks_mut(c * 2 * d))
            .zip(g_o.par_chunks(n * d).zip(s.q2.par_chunks(n * d)))
            .zip(s.ckv.par_chunks(c * 2 * d).zip(s.p2.par_chunks(h * n * c)))
            .for_each(|(((gq, gkv), (go, q)), (kv, p))| {
                let mut tmp = vec![0f32; n * c];
                attend_one_bwd(k, go, q, d, kv, 2 * d, d, n, c, h, d, p, gq, d, gkv, 2 * d, &mut tmp);
            });
        let mut g_cond = vec![0f32; b * c * d];
        linear_bwd(k, &g_ckv, cond, b * c, d, wckv, 2 * d, Some((&mut g_cond, false)), wb!(10));
        linear_bwd(k, &g_q, &s.a2, m, d, wcq, d, Some((&mut g_a, false)), wb!(8));
        let mut gx2 = gx3;
        kernels::layer_norm_bwd(k, &g_a, &s.x2, d, &s.s2.0, &s.s2.1, ln2w, &mut gx2, true, &mut gw, &mut gb);
        if let Some((w, bb)) = wb!(6) {
            w.copy_from_slice(&gw);
            bb.copy_from_slice(&gb);
        }
        // Self-attention: x2 = x + out(attn(qkv(ln1(x)))).
        linear_bwd(k, &gx2, &s.o1, m, d, wout, d, Some((&mut g_o, false)), wb!(4));
        let mut g_qkv = take(m * 3 * d);
        g_qkv
            .par_chunks_mut(n * 3 * d)
            .zip(g_o.par_chunks(n * d))
            .zip(s.qkv.par_chunks(n * 3 * d).zip(s.p1.par_chunks(h * n * n)))
            .for_each(|((gqkv, go), (qkv, p))| {
                let mut tmp = vec![0f32; n * n];
                // Queries and keys/values share a row of `qkv`: their gradients go to two buffers
                // that are then interleaved back into the row layout.
                let mut gq = vec![0f32; n * d];
                let mut gkv = vec![0f32; n * 2 * d];
                attend_one_bwd(
                    k,
                    go,
                    qkv,
                    3 * d,
                    &qkv[d..],
                    3 * d,
                    d,
                    n,
                    n,
                    h,
                    d,
                    p,
                    &mut gq,
                    d,
                    &mut gkv,
                    2 * d,
                    &mut tmp,
                );
                for i in 0..n {
                    gqkv[i * 3 * d..i * 3 * d + d].copy_from_slice(&gq[i * d..(i + 1) * d]);
                    gqkv[i * 3 * d + d..(i + 1) * 3 * d].copy_from_slice(&gkv[i * 2 * d..(i + 1) * 2 * d]);
                }
            });
        linear_bwd(k, &g_qkv, &s.a1, m, d, wqkv, 3 * d, Some((&mut g_a, false)), wb!(2));
        let mut gx = gx2;
        kernels::layer_norm_bwd(k, &g_a, x, d, &s.s1.0, &s.s1.1, ln1w, &mut gx, true, &mut gw, &mut gb);
        if let Some((w, bb)) = wb!(0) {
            w.copy_from_slice(&gw);
            bb.copy_from_slice(&gb);
        }
        give([g_a, g_o, g_q, g_ckv, g_qkv]);
        (gx, g_cond, want_params.then_some(gp))
    }
}

impl CustomOp3 for BlockOp {
    fn name(&self) -> &'static str {
        "aerodm-block"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, n, c, d) = (self.b, self.n, self.c, self.params.d);
        let x = cpu_f32(s1, l1, "block input")?;
        let cond = cpu_f32(s2, l2, "condition tokens")?;
        let p = cpu_f32(s3, l3, "block parameters")?;
        if x.len() != b * n * d || cond.len() != b * c * d || p.len() != self.params.len() {
            bail!(
                "block op: sizes {} / {} / {} do not match b={b} n={n} c={c} d={d} params={}",
                x.len(),
                cond.len(),
                p.len(),
                self.params.len()
            );
        }
        let (y, saved) = self.forward_impl(x, cond, p);
        if self.save {
            *self.saved.lock().unwrap_or_else(|e| e.into_inner()) = Some(saved);
        } else {
            give(saved.into_buffers());
        }
        Ok((CpuStorage::F32(y), Shape::from((b, n, d))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        cond: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        gy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner()).take();
        let gy = gy.contiguous()?;
        let (gx, gc, gp) = with_f32([x, cond, p, &gy], |[xv, cv, pv, gv]| {
            // A second backward through the same graph (or a forward that did not save)
            // recomputes the activations.
            let saved = match saved {
                Some(s) => s,
                None => self.forward_impl(xv, cv, pv).1,
            };
            let out = self.backward_impl(&saved, xv, cv, pv, gv, p.track_op());
            give(saved.into_buffers());
            out
        })?;
        let dev = x.device();
        let gx = Tensor::from_vec(gx, x.shape(), dev)?;
        let gc = if cond.track_op() { Some(Tensor::from_vec(gc, cond.shape(), dev)?) } else { None };
        let gp = match gp {
            Some(g) => Some(Tensor::from_vec(g, p.shape(), dev)?),
            None => None,
        };
        Ok((Some(gx), gc, gp))
    }
}

/// Layer norm over the last dimension as one custom op (inputs: `x`, weight, bias).
#[derive(Debug, Clone, Copy)]
pub struct LayerNormOp {
    /// Which compilation of the kernels runs.
    pub kernels: Kernels,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "aerodm-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = cpu_f32(s1, l1, "layer norm input")?;
        let w = cpu_f32(s2, l2, "layer norm weight")?;
        let b = cpu_f32(s3, l3, "layer norm bias")?;
        let d = w.len();
        if d == 0 || b.len() != d || l1.dims().last() != Some(&d) {
            bail!("layer norm: weight {d}, bias {}, input {:?}", b.len(), l1.dims());
        }
        let (y, _) = norm(self.kernels, x, d, w, b);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        gy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let gy = gy.contiguous()?;
        let k = self.kernels;
        let (gx, gw, gb) = with_f32([x, w, b, &gy], |[xv, wv, bv, gv]| {
            let d = wv.len();
            let (y, (m, r)) = norm(k, xv, d, wv, bv);
            let (mut gx, mut gw, mut gb) = (vec![0f32; xv.len()], vec![0f32; d], vec![0f32; d]);
            kernels::layer_norm_bwd(k, gv, xv, d, &m, &r, wv, &mut gx, false, &mut gw, &mut gb);
            give([y, m, r]);
            (gx, gw, gb)
        })?;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(gx, x.shape(), dev)?),
            Some(Tensor::from_vec(gw, w.shape(), dev)?),
            Some(Tensor::from_vec(gb, b.shape(), dev)?),
        ))
    }
}
