//! Helpers shared by the test files: the (tiny, freshly trained) model, running the binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use aerodm::dataset::manifest::Dataset;
use aerodm::dataset::store::Records;
use aerodm::diffusion::Config;
use aerodm::diffusion::sampler::{Model, ModelFile};
use aerodm::diffusion::train::{Normalizer, RunFiles, TrainConfig, TrainData, checkpoint_ema, train};

pub const ACTIONS: [&str; 5] = ["power_loop", "barrel_roll", "split_s", "immelmann", "wall_ride"];

pub fn sample_records(n: usize) -> Records {
    let ds = Dataset::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample")).unwrap();
    let mut r = Records::default();
    // Every 37th primitive: several maneuvers and transits.
    for i in (0..ds.records.len()).step_by(37).take(n) {
        r.push(&ds.records.get(i), 0, i as u32);
    }
    r
}

pub fn tiny(steps: usize) -> TrainConfig {
    TrainConfig {
        model: Config { d_model: 32, layers: 2, heads: 4, ff: 64, actions: 5 },
        steps,
        batch: 8,
        lr: 3e-3,
        warmup: 10,
        lr_final_fraction: 0.1,
        drop_target: 0.0,
        drop_action: 0.0,
        log_every: 10,
        validate_every: 1_000_000,
        checkpoint_every: 10,
        ..Default::default()
    }
}

/// A tiny configuration for `aerodm train --config` (the smallest network of `d_model`,
/// one layer, two heads), written as `dir/tiny.json`; and the command-line arguments of a run
/// of it on the sample dataset into `run` (`--chunk` steps at a time where given).
pub fn tiny_train_command(
    dir: &Path,
    d_model: usize,
    cfg: TrainConfig,
    run: &Path,
    chunk: Option<usize>,
) -> Vec<String> {
    let cfg = TrainConfig { model: Config { d_model, layers: 1, heads: 2, ff: 2 * d_model, actions: 5 }, ..cfg };
    let config = dir.join("tiny.json");
    if !config.exists() {
        std::fs::write(&config, serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    }
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample");
    let mut args: Vec<String> = ["train", "--data", data.to_str().unwrap(), "--out", run.to_str().unwrap()]
        .into_iter()
        .map(String::from)
        .collect();
    args.extend(["--config".into(), config.to_str().unwrap().into()]);
    if let Some(c) = chunk {
        args.extend(["--chunk".into(), c.to_string()]);
    }
    args
}

/// The chunk files of a dataset folder, sorted.
pub fn chunk_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".safetensors"))
        .collect();
    v.sort();
    v
}

pub fn data(n: usize) -> TrainData {
    let r = sample_records(n);
    let norm = Normalizer::fit(&r);
    TrainData::new(r, norm, 5)
}

/// A tiny model trained for 20 steps on 8 primitives, as a training run in `dir` (its checkpoint,
/// log and plot) with the model directory `dir/model`: its description and that directory. The
/// model is trained once per test run (the first call) and copied into each caller's `dir`, so
/// a test may change or delete its copy.
pub fn trained_model(dir: &Path) -> (ModelFile, PathBuf) {
    static TRAINED: OnceLock<(ModelFile, PathBuf)> = OnceLock::new();
    let (file, run) = TRAINED.get_or_init(|| {
        let run = Path::new(env!("CARGO_TARGET_TMPDIR")).join("tiny-model");
        // Left by an earlier run (the binary may have changed since): trained again.
        let _ = std::fs::remove_dir_all(&run);
        train(&run, &tiny(20), &data(8), "test", None, true).unwrap();
        let (ema, info) = checkpoint_ema(&RunFiles::new(&run).checkpoint).unwrap();
        let file = ModelFile::from_checkpoint(&info, ACTIONS.map(String::from).to_vec());
        Model::save(&run.join("model"), &file, &ema).unwrap();
        (file, run)
    });
    copy_dir(run, dir);
    (file.clone(), dir.join("model"))
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

/// Runs the aerodm binary with `args` (its caches in a shared temporary folder): exit code,
/// stdout, stderr; fails the test on a panic.
pub fn aerodm(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_aerodm"))
        .args(args)
        .env("XDG_CACHE_HOME", std::env::temp_dir().join("aerodm-test-cache"))
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "no panic: {stderr}");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into_owned(), stderr)
}
