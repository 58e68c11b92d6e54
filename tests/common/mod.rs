//! Helpers shared by the test files that need a (tiny, freshly trained) model.
#![allow(dead_code)]

use std::path::Path;

use aerodm::dataset::stats::Dataset;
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

pub fn data(n: usize) -> TrainData {
    let r = sample_records(n);
    let norm = Normalizer::fit(&r);
    TrainData::new(r, norm, 5)
}

pub fn trained_model(dir: &Path) -> (ModelFile, std::path::PathBuf) {
    let cfg = tiny(20);
    let d = data(8);
    train(dir, &cfg, &d, "test", None, true).unwrap();
    let (ema, info) = checkpoint_ema(&RunFiles::new(dir).checkpoint).unwrap();
    let file = ModelFile::from_checkpoint(&info, ACTIONS.map(String::from).to_vec());
    let out = dir.join("model");
    Model::save(&out, &file, &ema).unwrap();
    (file, out)
}
