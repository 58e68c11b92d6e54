//! CPU kernels of the fast denoiser: GEMM through the `gemm` crate (strided, so transposes
//! are free), and layer norm, softmax, GELU and their backward passes written as plain loops
//! that are compiled three times — AVX-512, AVX2 + FMA and the portable baseline — and
//! chosen at run time ([`Kernels::detect`]); `AERODM_KERNELS=portable` (or
//! [`Kernels::portable`]) forces the baseline loops.
//!
//! The `gemm` crate dispatches its own microkernels at run time (AVX-512 when the CPU has it,
//! compiled in by this package turning on its `x86-v4` feature; AVX2/FMA or scalar otherwise).

use rayon::prelude::*;

/// Which compilation of the elementwise kernels runs. Only [`Kernels::detect`] can select a
/// SIMD level, after checking that the CPU has it, so holding a value is the proof that its
/// instructions are available (what makes the `unsafe` calls in `multiversion!` sound).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kernels(Level);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Kernels {
    /// The best level this CPU supports, unless `AERODM_KERNELS=portable` forces the baseline.
    pub fn detect() -> Kernels {
        if std::env::var("AERODM_KERNELS").is_ok_and(|v| v.eq_ignore_ascii_case("portable")) {
            return Kernels::portable();
        }
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Kernels(Level::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Kernels(Level::Avx2);
            }
        }
        Kernels::portable()
    }

    /// The baseline loops (any CPU).
    pub fn portable() -> Kernels {
        Kernels(Level::Portable)
    }

    /// The level's name.
    pub fn name(&self) -> &'static str {
        match self.0 {
            Level::Portable => "portable",
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => "avx2",
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => "avx512",
        }
    }
}

/// Defines `pub fn $name(k: Kernels, args…)` that runs the `#[inline(always)]` body `$inner`
/// compiled for the level `k` selects.
macro_rules! multiversion {
    ($(#[$m:meta])* $name:ident => $inner:ident ( $($arg:ident : $ty:ty),* $(,)? )) => {
        $(#[$m])*
        #[allow(unsafe_code)]
        pub fn $name(k: Kernels, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                fn v4($($arg: $ty),*) { $inner($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                fn v3($($arg: $ty),*) { $inner($($arg),*) }
                match k.0 {
                    // SAFETY: a `Kernels` holding `Avx512` is only made by `Kernels::detect`
                    // after `is_x86_feature_detected!` confirmed avx512f, avx512vl and fma.
                    Level::Avx512 => return unsafe { v4($($arg),*) },
                    // SAFETY: as above, `Avx2` only after avx2 and fma were detected.
                    Level::Avx2 => return unsafe { v3($($arg),*) },
                    Level::Portable => {}
                }
            }
            let _ = k;
            $inner($($arg),*)
        }
    };
}

/// Lanes of the multi-accumulator reductions (so the adds can be vectorized without
/// reassociating the floating-point sum).
const LANES: usize = 16;

#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for i in 0..LANES {
            acc[i] += c[i];
        }
    }
    let mut s: f32 = chunks.remainder().iter().sum();
    for a in acc {
        s += a;
    }
    s
}

#[inline(always)]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let mut cx = x.chunks_exact(LANES);
    let mut cy = y.chunks_exact(LANES);
    for (a, b) in (&mut cx).zip(&mut cy) {
        for i in 0..LANES {
            acc[i] += a[i] * b[i];
        }
    }
    let mut s: f32 = cx.remainder().iter().zip(cy.remainder()).map(|(a, b)| a * b).sum();
    for a in acc {
        s += a;
    }
    s
}

/// `eˣ` to about 2 ulp over the whole f32 range, branch-free so it vectorizes: `x = k ln 2 + r`
/// with `k` rounded by the 1.5·2²³ trick, a degree-6 polynomial for `eʳ`, `2ᵏ` built in the
/// exponent bits.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND;
    let k = shifted - ROUND;
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // The integer k sits in the low mantissa bits of `shifted` (|k| ≤ 127 ≪ 2²²): reading it
    // from the bits instead of `k as i32` keeps the loop free of saturating conversions,
    // which do not vectorize.
    let k_int = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let two_k = f32::from_bits(k_int.wrapping_add(127) << 23);
    p * two_k
}

/// `erf(x)`, absolute error below 5e-7 in f32 (Abramowitz & Stegun 7.1.26, 1.5e-7 in exact
/// arithmetic, with the vectorizable [`exp`]).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    const P: f32 = 0.327_591_1;
    const A: [f32; 5] = [0.254_829_6, -0.284_496_74, 1.421_413_7, -1.453_152_1, 1.061_405_4];
    let ax = x.abs();
    let t = 1.0 / (1.0 + P * ax);
    let poly = t * (A[0] + t * (A[1] + t * (A[2] + t * (A[3] + t * A[4]))));
    let y = 1.0 - poly * exp(-ax * ax);
    if x < 0.0 { -y } else { y }
}

const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// `1/√(2π)`.
const INV_SQRT_2PI: f32 = 0.398_942_3;

#[inline(always)]
fn gelu_rows(x: &[f32], y: &mut [f32]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = 0.5 * v * (1.0 + erf(v * SQRT_HALF));
    }
}

#[inline(always)]
fn gelu_bwd_rows(x: &[f32], gy: &[f32], gx: &mut [f32]) {
    for ((o, &v), &g) in gx.iter_mut().zip(x).zip(gy) {
        let cdf = 0.5 * (1.0 + erf(v * SQRT_HALF));
        let pdf = INV_SQRT_2PI * exp(-0.5 * v * v);
        *o = g * (cdf + v * pdf);
    }
}

multiversion!(
    /// `y = GELU(x)` (exact, erf form), elementwise.
    gelu_slice => gelu_rows(x: &[f32], y: &mut [f32])
);
multiversion!(
    /// `gx = gy · GELU'(x)`, elementwise.
    gelu_bwd_slice => gelu_bwd_rows(x: &[f32], gy: &[f32], gx: &mut [f32])
);

/// Elements per parallel task of the elementwise kernels.
const GRAIN: usize = 1 << 15;

/// `y = GELU(x)` in parallel.
pub fn gelu(k: Kernels, x: &[f32], y: &mut [f32]) {
    y.par_chunks_mut(GRAIN).zip(x.par_chunks(GRAIN)).for_each(|(y, x)| gelu_slice(k, x, y));
}

/// `gx = gy · GELU'(x)` in parallel.
pub fn gelu_bwd(k: Kernels, x: &[f32], gy: &[f32], gx: &mut [f32]) {
    gx.par_chunks_mut(GRAIN)
        .zip(x.par_chunks(GRAIN).zip(gy.par_chunks(GRAIN)))
        .for_each(|(gx, (x, gy))| gelu_bwd_slice(k, x, gy, gx));
}

/// Epsilon of every layer norm (PyTorch's default).
pub const LN_EPS: f32 = 1e-5;

#[inline(always)]
fn ln_rows(x: &[f32], d: usize, w: &[f32], b: &[f32], y: &mut [f32], mean: &mut [f32], rstd: &mut [f32]) {
    for (((xr, yr), m), r) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)).zip(mean.iter_mut()).zip(rstd.iter_mut()) {
        let mu = sum(xr) / d as f32;
        for (o, &v) in yr.iter_mut().zip(xr) {
            *o = v - mu;
        }
        let var = dot(yr, yr) / d as f32;
        let rs = 1.0 / (var + LN_EPS).sqrt();
        for ((o, &wi), &bi) in yr.iter_mut().zip(w).zip(b) {
            *o = *o * rs * wi + bi;
        }
        *m = mu;
        *r = rs;
    }
}

multiversion!(
    /// Layer norm of rows of width `d`, saving each row's mean and 1/std.
    ln_slice => ln_rows(x: &[f32], d: usize, w: &[f32], b: &[f32], y: &mut [f32], mean: &mut [f32], rstd: &mut [f32])
);

/// Rows per parallel task of the row kernels.
fn row_grain(d: usize) -> usize {
    (GRAIN / d.max(1)).max(1)
}

/// Layer norm over rows of width `d` in parallel (see [`ln_slice`]).
pub fn layer_norm(
    k: Kernels,
    x: &[f32],
    d: usize,
    w: &[f32],
    b: &[f32],
    y: &mut [f32],
    mean: &mut [f32],
    rstd: &mut [f32],
) {
    let g = row_grain(d);
    y.par_chunks_mut(g * d)
        .zip(x.par_chunks(g * d))
        .zip(mean.par_chunks_mut(g).zip(rstd.par_chunks_mut(g)))
        .for_each(|((y, x), (m, r))| ln_slice(k, x, d, w, b, y, m, r));
}

/// Backward of layer norm on a block of rows: `gx` gets the input gradient (added to what it
/// holds when `accumulate`), `gw` and `gb` the block's parameter gradients (added).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn ln_bwd_rows(
    gy: &[f32],
    x: &[f32],
    d: usize,
    mean: &[f32],
    rstd: &[f32],
    w: &[f32],
    gx: &mut [f32],
    accumulate: bool,
    gw: &mut [f32],
    gb: &mut [f32],
    tmp: &mut [f32],
) {
    for ((((gyr, xr), gxr), &mu), &rs) in
        gy.chunks_exact(d).zip(x.chunks_exact(d)).zip(gx.chunks_exact_mut(d)).zip(mean).zip(rstd)
    {
        // tmp = x̂; gxhat = gy·w accumulated with x̂ for the two means.
        for (t, &v) in tmp.iter_mut().zip(xr) {
            *t = (v - mu) * rs;
        }
        let mut a = [0f32; LANES];
        let mut c = [0f32; LANES];
        for (i, ((&g, &wi), &xh)) in gyr.iter().zip(w).zip(tmp.iter()).enumerate() {
            let gh = g * wi;
            a[i % LANES] += gh;
            c[i % LANES] += gh * xh;
        }
        for ((gwv, gbv), (&g, &xh)) in gw.iter_mut().zip(gb.iter_mut()).zip(gyr.iter().zip(tmp.iter())) {
            *gwv += g * xh;
            *gbv += g;
        }
        let mean_g = a.iter().sum::<f32>() / d as f32;
        let mean_gx = c.iter().sum::<f32>() / d as f32;
        for (((o, &g), &wi), &xh) in gxr.iter_mut().zip(gyr).zip(w).zip(tmp.iter()) {
            let v = rs * (g * wi - mean_g - xh * mean_gx);
            *o = if accumulate { *o + v } else { v };
        }
    }
}

multiversion!(
    #[allow(clippy::too_many_arguments)]
    /// See `ln_bwd_rows`.
    ln_bwd_slice => ln_bwd_rows(gy: &[f32], x: &[f32], d: usize, mean: &[f32], rstd: &[f32], w: &[f32], gx: &mut [f32], accumulate: bool, gw: &mut [f32], gb: &mut [f32], tmp: &mut [f32])
);

/// Backward of [`layer_norm`] in parallel; `gx` is overwritten or accumulated into, `gw`
/// and `gb` (length `d`) are overwritten.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_bwd(
    k: Kernels,
    gy: &[f32],
    x: &[f32],
    d: usize,
    mean: &[f32],
    rstd: &[f32],
    w: &[f32],
    gx: &mut [f32],
    accumulate: bool,
    gw: &mut [f32],
    gb: &mut [f32],
) {
    let g = row_grain(d);
    let partial: Vec<Vec<f32>> = gx
        .par_chunks_mut(g * d)
        .zip(gy.par_chunks(g * d).zip(x.par_chunks(g * d)))
        .zip(mean.par_chunks(g).zip(rstd.par_chunks(g)))
        .map(|((gx, (gy, x)), (m, r))| {
            let mut acc = vec![0f32; 3 * d];
            let (pw, rest) = acc.split_at_mut(d);
            let (pb, tmp) = rest.split_at_mut(d);
            ln_bwd_slice(k, gy, x, d, m, r, w, gx, accumulate, pw, pb, tmp);
            acc.truncate(2 * d);
            acc
        })
        .collect();
    gw.fill(0.0);
    gb.fill(0.0);
    for p in partial {
        for i in 0..d {
            gw[i] += p[i];
            gb[i] += p[d + i];
        }
    }
}

#[inline(always)]
fn softmax_rows_inner(x: &mut [f32], n: usize) {
    for row in x.chunks_exact_mut(n) {
        let mut m = f32::NEG_INFINITY;
        for &v in row.iter() {
            m = m.max(v);
        }
        for v in row.iter_mut() {
            *v = exp(*v - m);
        }
        let s = 1.0 / sum(row);
        for v in row.iter_mut() {
            *v *= s;
        }
    }
}

multiversion!(
    /// Softmax of each row of width `n`, in place.
    softmax_rows => softmax_rows_inner(x: &mut [f32], n: usize)
);

#[inline(always)]
fn softmax_bwd_rows_inner(p: &[f32], g: &mut [f32], n: usize, scale: f32) {
    for (pr, gr) in p.chunks_exact(n).zip(g.chunks_exact_mut(n)) {
        let s = dot(pr, gr);
        for (o, &pv) in gr.iter_mut().zip(pr) {
            *o = scale * pv * (*o - s);
        }
    }
}

multiversion!(
    /// Backward of [`softmax_rows`] in place: `g ← scale · p ∘ (g − rowsum(g ∘ p))`.
    softmax_bwd_rows => softmax_bwd_rows_inner(p: &[f32], g: &mut [f32], n: usize, scale: f32)
);

#[inline(always)]
fn add_bias_inner(y: &mut [f32], b: &[f32]) {
    for row in y.chunks_exact_mut(b.len()) {
        for (o, &v) in row.iter_mut().zip(b) {
            *o += v;
        }
    }
}

multiversion!(
    /// Adds `b` to every row of `y`.
    add_bias_rows => add_bias_inner(y: &mut [f32], b: &[f32])
);

/// Adds `b` to every row of `y` in parallel.
pub fn add_bias(k: Kernels, y: &mut [f32], b: &[f32]) {
    let g = row_grain(b.len()) * b.len();
    y.par_chunks_mut(g).for_each(|y| add_bias_rows(k, y, b));
}

#[inline(always)]
fn add_inner(y: &mut [f32], x: &[f32]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o += v;
    }
}

multiversion!(
    /// `y += x`.
    add_slice => add_inner(y: &mut [f32], x: &[f32])
);

/// `y += x` in parallel.
pub fn add(k: Kernels, y: &mut [f32], x: &[f32]) {
    y.par_chunks_mut(GRAIN).zip(x.par_chunks(GRAIN)).for_each(|(y, x)| add_slice(k, y, x));
}

#[inline(always)]
fn col_sum_inner(x: &[f32], out: &mut [f32]) {
    for row in x.chunks_exact(out.len()) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

multiversion!(
    /// `out += Σ rows of x`.
    col_sum_rows => col_sum_inner(x: &[f32], out: &mut [f32])
);

/// Column sums of `x` (rows of width `out.len()`) into `out` (overwritten): bias gradients.
pub fn col_sum(k: Kernels, x: &[f32], out: &mut [f32]) {
    let n = out.len();
    let g = row_grain(n) * n;
    let parts: Vec<Vec<f32>> = x
        .par_chunks(g)
        .map(|x| {
            let mut p = vec![0f32; n];
            col_sum_rows(k, x, &mut p);
            p
        })
        .collect();
    out.fill(0.0);
    for p in parts {
        add_slice(k, out, &p);
    }
}

/// A strided read-only matrix view: element `(i, j)` is `data[i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// A row-major `rows × cols` matrix with row stride `rs` starting at `data[0]`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize, rs: usize) -> Mat<'a> {
        Mat { data, rows, cols, rs, cs: 1 }
    }
    /// The transpose (no copy).
    pub fn t(self) -> Mat<'a> {
        Mat { data: self.data, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }
    fn fits(&self) -> bool {
        self.rows == 0 || self.cols == 0 || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// A strided mutable row-major matrix view.
#[derive(Debug)]
pub struct MatMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
    rs: usize,
}

impl<'a> MatMut<'a> {
    /// A row-major `rows × cols` matrix with row stride `rs` starting at `data[0]`.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize, rs: usize) -> MatMut<'a> {
        MatMut { data, rows, cols, rs }
    }
}

/// Whether GEMMs may use the rayon pool (off inside tasks that are already parallel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Par {
    /// Split across the rayon pool when large enough.
    Pool,
    /// On the calling thread.
    Serial,
}

/// Fewest output rows for which a [`Par::Pool`] GEMM uses the rayon pool.
const POOL_MIN_ROWS: usize = 128;

/// `c = a·b` (or `c += a·b` when `accumulate`).
///
/// # Panics
/// If the shapes do not agree or a view does not fit in its slice (a programming error).
pub fn matmul(c: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, accumulate: bool, par: Par) {
    assert!(
        a.rows == c.rows && b.cols == c.cols && a.cols == b.rows,
        "matmul shapes {}x{} · {}x{} → {}x{}",
        a.rows,
        a.cols,
        b.rows,
        b.cols,
        c.rows,
        c.cols
    );
    assert!(a.fits() && b.fits(), "matmul operand view outside its slice");
    assert!(
        c.rows == 0 || c.cols == 0 || (c.rows - 1) * c.rs + c.cols - 1 < c.data.len(),
        "matmul output view outside its slice"
    );
    assert!(c.cols <= c.rs || c.rows <= 1, "matmul output rows overlap");
    if c.rows == 0 || c.cols == 0 {
        return;
    }
    if a.cols == 0 {
        if !accumulate {
            for i in 0..c.rows {
                c.data[i * c.rs..i * c.rs + c.cols].fill(0.0);
            }
        }
        return;
    }
    // gemm's own threading pays from a few hundred rows; below that (B = 1: 65 rows) the
    // hand-off costs more than the second core gives (measured: 65×256·256×768 runs at 62
    // GFLOP/s serial, 49 split over 2 threads, also when split by rows).
    let threads = rayon::current_num_threads();
    if par == Par::Pool
        && c.rows < POOL_MIN_ROWS
        && threads > 1
        && c.cols >= 64 * threads
        && c.rows * c.cols * a.cols >= 1 << 20
    {
        // Few rows (B = 1): split the *columns* of `b` instead, so each thread packs only its
        // share of the weights (packing dominates at this size); each part is computed into
        // its own buffer and copied into place.
        let per = c.cols.div_ceil(threads).next_multiple_of(16);
        let parts: Vec<(usize, usize)> = (0..c.cols).step_by(per).map(|j| (j, per.min(c.cols - j))).collect();
        let outs: Vec<Vec<f32>> = parts
            .par_iter()
            .map(|&(j, w)| {
                let mut out = vec![0f32; c.rows * w];
                let bj = Mat { data: &b.data[j * b.cs..], cols: w, ..b };
                matmul(MatMut::new(&mut out, c.rows, w, w), a, bj, false, Par::Serial);
                out
            })
            .collect();
        for (&(j, w), out) in parts.iter().zip(&outs) {
            for i in 0..c.rows {
                let dst = &mut c.data[i * c.rs + j..i * c.rs + j + w];
                let src = &out[i * w..(i + 1) * w];
                if accumulate {
                    for (d, s) in dst.iter_mut().zip(src) {
                        *d += s;
                    }
                } else {
                    dst.copy_from_slice(src);
                }
            }
        }
        return;
    }
    let parallelism =
        if par == Par::Pool && c.rows >= POOL_MIN_ROWS { gemm::Parallelism::Rayon(0) } else { gemm::Parallelism::None };
    // SAFETY: the asserts above keep every element the strides address inside its slice; `c`
    // is borrowed mutably and `a`, `b` shared, so the output does not alias the operands,
    // and distinct output elements are distinct memory (columns within a row are contiguous
    // and `cols ≤ rs`). gemm reads `dst` only when `read_dst` (`accumulate`) is set.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            c.rows,
            c.cols,
            a.cols,
            c.data.as_mut_ptr(),
            1,
            c.rs as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn levels() -> Vec<Kernels> {
        let mut v = vec![Kernels::portable()];
        if Kernels::detect() != Kernels::portable() {
            v.push(Kernels::detect());
        }
        v
    }

    #[test]
    fn exp_and_erf_match_libm() {
        let mut worst_exp = 0f64;
        let mut worst_erf = 0f64;
        for i in -20000..20000 {
            let x = i as f32 * 0.004;
            let e = exp(x) as f64;
            let r = (x as f64).exp();
            worst_exp = worst_exp.max(((e - r) / r).abs());
            worst_erf = worst_erf.max((erf(x) as f64 - libm::erf(x as f64)).abs());
        }
        assert!(worst_exp < 1e-6, "exp relative error {worst_exp}");
        assert!(worst_erf < 5e-7, "erf absolute error {worst_erf}");
        assert_eq!(exp(-1000.0), exp(-87.0));
        assert!(exp(1000.0).is_finite());
    }

    #[test]
    fn gemm_views_multiply_and_transpose() {
        let a: Vec<f32> = (0..6).map(|i| i as f32).collect(); // 2×3
        let b: Vec<f32> = (0..12).map(|i| (i as f32) * 0.5 - 1.0).collect(); // 3×4
        let mut c = vec![0f32; 8];
        matmul(MatMut::new(&mut c, 2, 4, 4), Mat::new(&a, 2, 3, 3), Mat::new(&b, 3, 4, 4), false, Par::Serial);
        for i in 0..2 {
            for j in 0..4 {
                let r: f32 = (0..3).map(|k| a[i * 3 + k] * b[k * 4 + j]).sum();
                assert!((c[i * 4 + j] - r).abs() < 1e-5);
            }
        }
        // cᵀ = bᵀ aᵀ, accumulated onto a copy.
        let mut ct = vec![1f32; 8];
        matmul(MatMut::new(&mut ct, 4, 2, 2), Mat::new(&b, 3, 4, 4).t(), Mat::new(&a, 2, 3, 3).t(), true, Par::Pool);
        for i in 0..2 {
            for j in 0..4 {
                assert!((ct[j * 2 + i] - 1.0 - c[i * 4 + j]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn layer_norm_backward_matches_finite_differences() {
        let d = 37;
        let rows = 5;
        let x: Vec<f32> = (0..rows * d).map(|i| ((i * 7919 % 101) as f32 / 50.0 - 1.0) * 2.0).collect();
        let w: Vec<f32> = (0..d).map(|i| 0.5 + (i as f32) / d as f32).collect();
        let b: Vec<f32> = (0..d).map(|i| (i as f32) * 0.01).collect();
        let r: Vec<f32> = (0..rows * d).map(|i| ((i * 31 % 17) as f32) / 17.0 - 0.5).collect();
        for k in levels() {
            let loss = |x: &[f32], w: &[f32], b: &[f32]| -> f64 {
                let (mut y, mut m, mut s) = (vec![0f32; rows * d], vec![0f32; rows], vec![0f32; rows]);
                layer_norm(k, x, d, w, b, &mut y, &mut m, &mut s);
                y.iter().zip(&r).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
            };
            let (mut y, mut m, mut s) = (vec![0f32; rows * d], vec![0f32; rows], vec![0f32; rows]);
            layer_norm(k, &x, d, &w, &b, &mut y, &mut m, &mut s);
            let (mut gx, mut gw, mut gb) = (vec![0f32; rows * d], vec![0f32; d], vec![0f32; d]);
            layer_norm_bwd(k, &r, &x, d, &m, &s, &w, &mut gx, false, &mut gw, &mut gb);
            let h = 1e-2f32;
            for i in [0, 5, 36, 80, 184] {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i] += h;
                xm[i] -= h;
                let fd = (loss(&xp, &w, &b) - loss(&xm, &w, &b)) / (2.0 * h as f64);
                assert!(
                    (fd - gx[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                    "{} x[{i}]: fd {fd} vs {}",
                    k.name(),
                    gx[i]
                );
            }
            for i in [0, 9, 36] {
                let (mut wp, mut wm) = (w.clone(), w.clone());
                wp[i] += h;
                wm[i] -= h;
                let fd = (loss(&x, &wp, &b) - loss(&x, &wm, &b)) / (2.0 * h as f64);
                assert!((fd - gw[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "w[{i}]");
                let (mut bp, mut bm) = (b.clone(), b.clone());
                bp[i] += h;
                bm[i] -= h;
                let fd = (loss(&x, &w, &bp) - loss(&x, &w, &bm)) / (2.0 * h as f64);
                assert!((fd - gb[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "b[{i}]");
            }
        }
    }

    #[test]
    fn gelu_and_softmax_backward_match_finite_differences() {
        for k in levels() {
            let x: Vec<f32> = (0..40).map(|i| i as f32 * 0.2 - 4.0).collect();
            let mut gx = vec![0f32; 40];
            gelu_bwd(k, &x, &[1.0; 40], &mut gx);
            for i in 0..40 {
                let f = |v: f64| 0.5 * v * (1.0 + libm::erf(v / 2f64.sqrt()));
                let fd = (f(x[i] as f64 + 1e-4) - f(x[i] as f64 - 1e-4)) / 2e-4;
                assert!((fd - gx[i] as f64).abs() < 1e-5, "{} gelu' at {}", k.name(), x[i]);
                let mut y = [0f32];
                gelu(k, &x[i..i + 1], &mut y);
                assert!((y[0] as f64 - f(x[i] as f64)).abs() < 1e-6);
            }
            let n = 7;
            let s: Vec<f32> = (0..2 * n).map(|i| (i as f32 * 1.3).sin() * 3.0).collect();
            let r: Vec<f32> = (0..2 * n).map(|i| (i as f32 * 0.7).cos()).collect();
            let loss = |s: &[f32]| -> f64 {
                let mut p = s.to_vec();
                softmax_rows(k, &mut p, n);
                p.iter().zip(&r).map(|(a, b)| (*a * *b) as f64).sum()
            };
            let mut p = s.clone();
            softmax_rows(k, &mut p, n);
            let mut g = r.clone();
            softmax_bwd_rows(k, &p, &mut g, n, 1.0);
            for i in 0..2 * n {
                let (mut sp, mut sm) = (s.clone(), s.clone());
                sp[i] += 1e-2;
                sm[i] -= 1e-2;
                let fd = (loss(&sp) - loss(&sm)) / 2e-2;
                assert!((fd - g[i] as f64).abs() < 1e-3, "softmax grad {i}: {fd} vs {}", g[i]);
            }
        }
    }
}
