//! `aerodm bench model`: the denoiser's forward pass (B = 1, 64, 500), its gradient with
//! respect to the noisy input (guidance, B = 500) and a training step (forward, loss,
//! backward, AdamW) for the paper's size and a smaller one, on the fast path (and the plain
//! one on request), with the PyTorch reference (`bench/torch_reference.py`) run in the same
//! command for the ratios, and achieved GFLOP/s against this machine's measured GEMM peak.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use serde::Serialize;

use crate::base::FRAME_DIM;
use crate::dataset::{HISTORY, HORIZON};
use crate::diffusion::kernels::{self, Mat, MatMut, Par};
use crate::diffusion::{Backend, Batch, Config, Denoiser};

/// What to run.
#[derive(Debug, Clone)]
pub struct ModelBenchOptions {
    /// Batches of the forward timings.
    pub forward_batches: Vec<usize>,
    /// Batch of the input gradient.
    pub gradient_batch: usize,
    /// Batch of the training step.
    pub train_batch: usize,
    /// Also time the plain candle path.
    pub plain: bool,
    /// The PyTorch reference's interpreter, if it is to run.
    pub torch_python: Option<PathBuf>,
    /// The sizes: (name, config).
    pub sizes: Vec<(String, Config)>,
    /// Minimum seconds of each measurement (after a warm-up run).
    pub min_seconds: f64,
}

impl ModelBenchOptions {
    /// The full benchmark: the paper's size and a quarter-width one.
    pub fn full() -> Self {
        ModelBenchOptions {
            forward_batches: vec![1, 64, 500],
            gradient_batch: 500,
            train_batch: 256,
            plain: false,
            torch_python: None,
            sizes: vec![
                ("paper".into(), Config::default()),
                ("small".into(), Config { d_model: 128, layers: 4, heads: 4, ff: 512, actions: 5 }),
            ],
            min_seconds: 1.0,
        }
    }
    /// A smoke run: small batches, the small size only.
    pub fn quick() -> Self {
        ModelBenchOptions {
            forward_batches: vec![1, 8],
            gradient_batch: 8,
            train_batch: 8,
            sizes: vec![("small".into(), Config { d_model: 128, layers: 4, heads: 4, ff: 512, actions: 5 })],
            min_seconds: 0.05,
            ..Self::full()
        }
    }
}

/// One measurement.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Batch.
    pub batch: usize,
    /// Seconds per call (mean over the timed runs, as the PyTorch script measures).
    pub seconds: f64,
    /// Samples per second.
    pub samples_per_second: f64,
    /// Achieved GFLOP/s (the analytic count of [`forward_flops`], ×2 for the input gradient
    /// without weight gradients, ×3 for a training step).
    pub gflops: f64,
}

/// One implementation at one size.
#[derive(Debug, Clone, Serialize)]
pub struct PathReport {
    /// `plain`, `fast-avx512`, …
    pub path: String,
    /// Forward passes.
    pub forward: Vec<Row>,
    /// Gradient of `Σ y²` with respect to the noisy input.
    pub input_gradient: Row,
    /// Forward + loss + backward + AdamW.
    pub train_step: Row,
}

/// One size.
#[derive(Debug, Clone, Serialize)]
pub struct SizeReport {
    /// Name of the size.
    pub name: String,
    /// Its configuration.
    pub config: Config,
    /// Parameters.
    pub params: usize,
    /// Forward FLOPs per sample.
    pub forward_gflop_per_sample: f64,
    /// Max abs difference of the fast path's outputs from the plain path's on one random
    /// batch of 4 with random weights.
    pub fast_vs_plain_max_abs: f32,
    /// Per implementation.
    pub candle: Vec<PathReport>,
    /// The PyTorch reference's own JSON, or why it did not run.
    pub torch: serde_json::Value,
    /// candle fast path / PyTorch time for each measurement torch reports.
    pub ratio_to_torch: serde_json::Map<String, serde_json::Value>,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct ModelBench {
    /// Threads of the rayon pool.
    pub threads: usize,
    /// Measured fp32 GEMM peak (2048² · 2048, all threads), GFLOP/s.
    pub gemm_peak_gflops: f64,
    /// Per size.
    pub sizes: Vec<SizeReport>,
}

/// Forward FLOPs of one sample (multiply-adds × 2 of every matrix product; the elementwise
/// work is not counted).
pub fn forward_flops(c: &Config) -> f64 {
    let (n, m, k, d, f) = ((HISTORY + HORIZON) as f64, HORIZON as f64, 3.0, c.d_model as f64, c.ff as f64);
    let block =
        2.0 * n * d * (3.0 * d + d + d + d + 2.0 * f) + 2.0 * k * d * 2.0 * d + 4.0 * n * n * d + 4.0 * n * k * d;
    let embed = 2.0 * n * FRAME_DIM as f64 * d + 2.0 * m * d * FRAME_DIM as f64 + 2.0 * 3.0 * 2.0 * d * d;
    c.layers as f64 * block + embed
}

fn timed(mut f: impl FnMut() -> Result<()>, min_s: f64, min_runs: usize) -> Result<f64> {
    f()?;
    let start = Instant::now();
    let mut runs = 0;
    while runs < min_runs || start.elapsed().as_secs_f64() < min_s {
        f()?;
        runs += 1;
    }
    Ok(start.elapsed().as_secs_f64() / runs as f64)
}

/// The fp32 GEMM rate of this machine at 2048³ through the same `gemm` calls the model uses.
pub fn gemm_peak_gflops() -> f64 {
    let n = 2048;
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0f32; n * n];
    let mut best = f64::INFINITY;
    for _ in 0..4 {
        let s = Instant::now();
        kernels::matmul(MatMut::new(&mut c, n, n, n), Mat::new(&a, n, n, n), Mat::new(&b, n, n, n), false, Par::Pool);
        best = best.min(s.elapsed().as_secs_f64());
    }
    std::hint::black_box(&c);
    2.0 * (n as f64).powi(3) / best / 1e9
}

fn random_model(cfg: Config, path: Backend) -> Result<(Denoiser, VarMap)> {
    let vm = VarMap::new();
    let m = Denoiser::new(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu), cfg)?.with_backend(path);
    Ok((m, vm))
}

/// The training loss of the benchmark (the same as the PyTorch script's): mean squared
/// error plus mean squared error of the frame differences.
fn loss(y: &Tensor, clean: &Tensor) -> Result<Tensor> {
    let d = (y - clean)?.sqr()?.mean_all()?;
    let n = y.dim(1)?;
    let dy = (y.narrow(1, 1, n - 1)? - y.narrow(1, 0, n - 1)?)?;
    let dc = (clean.narrow(1, 1, n - 1)? - clean.narrow(1, 0, n - 1)?)?;
    d + (dy - dc)?.sqr()?.mean_all()?
}

fn row(batch: usize, seconds: f64, flops_per_sample: f64) -> Row {
    Row {
        batch,
        seconds,
        samples_per_second: batch as f64 / seconds,
        gflops: flops_per_sample * batch as f64 / seconds / 1e9,
    }
}

fn bench_path(cfg: Config, path: Backend, o: &ModelBenchOptions) -> Result<PathReport> {
    let (trained, vm) = random_model(cfg, path)?;
    let m = trained.detached();
    let fl = forward_flops(&cfg);
    let dev = Device::Cpu;
    let w = m.block_weights(false)?;
    let mut forward = Vec::new();
    for &b in &o.forward_batches {
        let x = Batch::random(b, &dev)?;
        let s = timed(
            || {
                m.forward_batch_weights(&x, &x.noisy, Some(&w))?;
                Ok(())
            },
            o.min_seconds,
            3,
        )?;
        forward.push(row(b, s, fl));
    }
    let x = Batch::random(o.gradient_batch, &dev)?;
    let s = timed(
        || {
            let noisy = Var::from_tensor(&x.noisy)?;
            let y = m.forward_batch_weights(&x, noisy.as_tensor(), Some(&w))?;
            let g = y.sqr()?.sum_all()?.backward()?;
            if g.get(noisy.as_tensor()).is_none() {
                candle_core::bail!("no gradient reached the input");
            }
            Ok(())
        },
        o.min_seconds,
        3,
    )?;
    let input_gradient = row(o.gradient_batch, s, 2.0 * fl);
    let mut opt = AdamW::new(vm.all_vars(), ParamsAdamW { lr: 1e-4, ..Default::default() })?;
    let x = Batch::random(o.train_batch, &dev)?;
    let clean = Tensor::randn(0f32, 1.0, (o.train_batch, HORIZON, FRAME_DIM), &dev)?;
    let s = timed(
        || {
            let y = trained.forward_batch(&x, &x.noisy)?;
            opt.backward_step(&loss(&y, &clean)?)
        },
        o.min_seconds,
        3,
    )?;
    let train_step = row(o.train_batch, s, 3.0 * fl);
    Ok(PathReport { path: path.name(), forward, input_gradient, train_step })
}

/// Where `bench/torch_reference.py` is: under the working directory, else the source tree.
fn torch_script() -> PathBuf {
    let here = Path::new("bench/torch_reference.py");
    if here.exists() {
        here.to_path_buf()
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/torch_reference.py")
    }
}

fn run_torch(python: &Path, cfg: &Config, o: &ModelBenchOptions) -> serde_json::Value {
    let out = std::process::Command::new(python)
        .arg(torch_script())
        .arg("time")
        .args([
            "--d",
            &cfg.d_model.to_string(),
            "--layers",
            &cfg.layers.to_string(),
            "--heads",
            &cfg.heads.to_string(),
            "--ff",
            &cfg.ff.to_string(),
        ])
        .args(["--threads", &rayon::current_num_threads().to_string(), "--train-batch", &o.train_batch.to_string()])
        .args([
            "--batches",
            &o.forward_batches.iter().map(|b| b.to_string()).collect::<Vec<_>>().join(","),
            "--grad-batch",
            &o.gradient_batch.to_string(),
        ])
        .args(["--min-seconds", &o.min_seconds.to_string()])
        .output();
    match out {
        Err(e) => serde_json::json!({ "error": format!("{}: {e}", python.display()) }),
        Ok(o) if !o.status.success() => {
            serde_json::json!({ "error": String::from_utf8_lossy(&o.stderr).trim().to_string() })
        }
        Ok(o) => serde_json::from_slice(&o.stdout).unwrap_or_else(
            |e| serde_json::json!({ "error": format!("unreadable output of the PyTorch script: {e}") }),
        ),
    }
}

/// Runs the benchmark.
pub fn run(o: &ModelBenchOptions) -> Result<ModelBench> {
    let mut sizes = Vec::new();
    let fast = Backend::Fast(kernels::Kernels::detect());
    for (name, cfg) in &o.sizes {
        let (plain, vm) = random_model(*cfg, Backend::Plain)?;
        let params = vm.all_vars().iter().map(|v| v.elem_count()).sum();
        let x = Batch::random(4, &Device::Cpu)?;
        let y0 = plain.forward_batch(&x, &x.noisy)?;
        let y1 = plain.clone().with_backend(fast).forward_batch(&x, &x.noisy)?;
        let diff = (y0 - y1)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        let mut candle = vec![bench_path(*cfg, fast, o)?];
        if o.plain {
            candle.push(bench_path(*cfg, Backend::Plain, o)?);
        }
        let torch = match &o.torch_python {
            Some(p) => run_torch(p, cfg, o),
            None => {
                serde_json::json!({ "error": "not run (pass --torch PYTHON, e.g. the interpreter bench/setup_torch.sh prints)" })
            }
        };
        let mut ratio = serde_json::Map::new();
        let f = &candle[0];
        let mut put = |key: String, ours: f64| {
            if let Some(t) = torch.get(&key).and_then(|v| v.as_f64()) {
                ratio.insert(key, serde_json::json!(ours / t));
            }
        };
        for r in &f.forward {
            put(format!("forward_b{}_s", r.batch), r.seconds);
        }
        put(format!("input_grad_b{}_s", f.input_gradient.batch), f.input_gradient.seconds);
        put(format!("train_step_b{}_s", f.train_step.batch), f.train_step.seconds);
        sizes.push(SizeReport {
            name: name.clone(),
            config: *cfg,
            params,
            forward_gflop_per_sample: forward_flops(cfg) / 1e9,
            fast_vs_plain_max_abs: diff,
            candle,
            torch,
            ratio_to_torch: ratio,
        });
    }
    Ok(ModelBench { threads: rayon::current_num_threads(), gemm_peak_gflops: gemm_peak_gflops(), sizes })
}

/// The report as a Markdown table (one row per measurement; torch and the ratio where the
/// reference ran).
pub fn table(r: &ModelBench) -> String {
    let mut s = format!("GEMM peak (fp32 2048³, {} threads): {:.0} GFLOP/s\n\n", r.threads, r.gemm_peak_gflops);
    s += "| size | work | batch | candle path | candle s | samples/s | GFLOP/s (% of peak) | PyTorch s | candle / torch |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
    for z in &r.sizes {
        for p in &z.candle {
            let rows = p.forward.iter().map(|x| ("forward", x, format!("forward_b{}_s", x.batch))).chain([
                ("input gradient", &p.input_gradient, format!("input_grad_b{}_s", p.input_gradient.batch)),
                ("training step", &p.train_step, format!("train_step_b{}_s", p.train_step.batch)),
            ]);
            for (work, x, key) in rows {
                let t = z.torch.get(&key).and_then(|v| v.as_f64());
                s += &format!(
                    "| {} | {} | {} | {} | {:.4} | {:.0} | {:.0} ({:.0} %) | {} | {} |\n",
                    z.name,
                    work,
                    x.batch,
                    p.path,
                    x.seconds,
                    x.samples_per_second,
                    x.gflops,
                    100.0 * x.gflops / r.gemm_peak_gflops,
                    t.map(|t| format!("{t:.4}")).unwrap_or_else(|| "–".into()),
                    t.map(|t| format!("{:.2}×", x.seconds / t)).unwrap_or_else(|| "–".into()),
                );
            }
        }
    }
    s
}

/// Writes random weights (`weights.safetensors`), a batch of inputs (`inputs.safetensors`)
/// and the candle model's outputs on them (`outputs.safetensors`, the path
/// [`Backend::from_env`] selects: the fast one unless `AERODM_DENOISER=plain`) into `dir`, for
/// the PyTorch reference to check equality on the same weights.
pub fn export_check(cfg: Config, batch: usize, dir: &Path) -> Result<()> {
    let (m, vm) = random_model(cfg, Backend::from_env())?;
    let x = Batch::random(batch, &Device::Cpu)?;
    let y = m.forward_batch(&x, &x.noisy)?;
    std::fs::create_dir_all(dir).map_err(candle_core::Error::wrap)?;
    vm.save(dir.join("weights.safetensors"))?;
    let inputs: std::collections::HashMap<String, Tensor> = [
        ("history", x.history),
        ("noisy", x.noisy),
        ("t", x.t),
        ("target", x.target),
        ("target_mask", x.target_mask),
        ("action", x.action),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    candle_core::safetensors::save(&inputs, dir.join("inputs.safetensors"))?;
    candle_core::safetensors::save(
        &std::collections::HashMap::from([("output".to_string(), y)]),
        dir.join("outputs.safetensors"),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flop_count_of_the_paper_size_is_about_half_a_gigaflop() {
        let g = forward_flops(&Config::default()) / 1e9;
        assert!((0.45..0.6).contains(&g), "{g}");
    }
}
