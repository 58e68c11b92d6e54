//! Training and sampling without the shipped weights: a short overfit on a few primitives,
//! exact resume after an interruption, the model directory's checks, and the sampler's
//! determinism and cancellation. Small networks, seconds each.

use std::ops::ControlFlow;
use std::path::Path;

use aerodm::dataset::manifest::Dataset;
use aerodm::diffusion::Config;
use aerodm::diffusion::sampler::{Model, ModelFile, Request, SampleError, hover_history};
use aerodm::diffusion::train::{Normalizer, RunFiles, TrainConfig, TrainData, checkpoint_ema, read_log, train};

use crate::common::{ACTIONS, data, sample_records, tiny, trained_model};

#[test]
fn overfits_a_few_primitives() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny(300);
    let d = data(4);
    train(dir.path(), &cfg, &d, "test", None, true).unwrap();
    let log = read_log(&RunFiles::new(dir.path()).log);
    let (first, last) = (log.first().unwrap().1, log.last().unwrap().1);
    assert!(first / last >= 10.0, "training loss {first} → {last}");
    assert!(RunFiles::new(dir.path()).plot.exists());
}

#[test]
fn resuming_after_an_interruption_gives_the_same_weights() {
    let cfg = tiny(30);
    let d = data(12);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    train(a.path(), &cfg, &d, "test", None, true).unwrap();
    // The second run stops after 15 steps (as if killed after its checkpoint), then resumes.
    train(b.path(), &cfg, &d, "test", Some(15), true).unwrap();
    let mid = read_log(&RunFiles::new(b.path()).log);
    assert_eq!(mid.last().unwrap().0, 10, "rows only at multiples of log_every");
    assert_eq!(checkpoint_ema(&RunFiles::new(b.path()).checkpoint).unwrap().1.step, 15);
    train(b.path(), &cfg, &d, "test", None, true).unwrap();
    let (wa, _) = checkpoint_ema(&RunFiles::new(a.path()).checkpoint).unwrap();
    let (wb, ib) = checkpoint_ema(&RunFiles::new(b.path()).checkpoint).unwrap();
    assert_eq!(ib.step, 30);
    for (k, t) in &wa {
        let diff =
            (t - &wb[k]).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0, "{k}");
    }
    let la: Vec<_> = read_log(&RunFiles::new(a.path()).log).iter().map(|r| (r.0, r.1.to_bits())).collect();
    let lb: Vec<_> = read_log(&RunFiles::new(b.path()).log).iter().map(|r| (r.0, r.1.to_bits())).collect();
    assert_eq!(la, lb, "the logs agree too");
    // Another configuration in the same directory is refused.
    let other = TrainConfig { lr: 1e-3, ..cfg };
    let e = train(b.path(), &other, &d, "test", None, true).unwrap_err().to_string();
    assert!(e.contains("checkpoint.safetensors") && e.contains("another configuration"), "{e}");
}

#[test]
fn a_warm_restart_carries_on_the_earlier_run() {
    // Constant learning rate: 15 steps, then 15 more in a new run started from that checkpoint,
    // are 30 steps of one run (batches, AdamW moments and bias correction, EMA) — bit for bit.
    let flat = TrainConfig { warmup: 0, lr_final_fraction: 1.0, ..tiny(30) };
    let d = data(12);
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    train(a.path(), &flat, &d, "test", None, true).unwrap();
    train(b.path(), &TrainConfig { steps: 15, ..flat.clone() }, &d, "test", None, true).unwrap();
    let from = RunFiles::new(b.path()).checkpoint;
    let warm = TrainConfig { steps: 15, init: Some(from.clone()), ..flat.clone() };
    train(c.path(), &warm, &d, "test", None, true).unwrap();
    let (wa, _) = checkpoint_ema(&RunFiles::new(a.path()).checkpoint).unwrap();
    let (wc, ic) = checkpoint_ema(&RunFiles::new(c.path()).checkpoint).unwrap();
    assert_eq!((ic.step, ic.init_step), (15, 15));
    for (k, t) in &wa {
        let diff =
            (t - &wc[k]).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0, "{k}");
    }
    // A checkpoint of another network or other data is refused, naming it.
    let wider = TrainConfig { model: Config { d_model: 64, ..flat.model }, ..warm.clone() };
    let e = train(&c.path().join("w"), &wider, &d, "test", None, true).unwrap_err().to_string();
    assert!(e.contains("checkpoint.safetensors") && e.contains("init") && e.contains("another network"), "{e}");
    let e = train(&c.path().join("d"), &warm, &d, "other-data", None, true).unwrap_err().to_string();
    assert!(e.contains("init") && e.contains("other-data"), "{e}");
    let missing = TrainConfig { init: Some(c.path().join("none.safetensors")), ..warm };
    let e = train(&c.path().join("m"), &missing, &d, "test", None, true).unwrap_err().to_string();
    assert!(e.contains("none.safetensors"), "{e}");
}

#[test]
fn a_run_can_start_from_a_model_directory() {
    // When a run's checkpoint is gone, its exported model starts a new run: the weights and
    // the EMA from the model, AdamW's moments from zero. Fresh moments mean the first update
    // is lr·g/|g| (bias correction from step 1), so every weight moves by lr: had the bias
    // correction counted the model's 20 steps, they would move by about half of it.
    let dir = tempfile::tempdir().unwrap();
    let (file, out) = trained_model(dir.path());
    let d = data(8);
    let lr = 1e-3;
    let cfg =
        TrainConfig { lr, warmup: 0, lr_final_fraction: 1.0, weight_decay: 0.0, init: Some(out.clone()), ..tiny(1) };
    let run = dir.path().join("from_model");
    train(&run, &cfg, &d, "test", None, true).unwrap();
    let ckpt = RunFiles::new(&run).checkpoint;
    let all = candle_core::safetensors::load(&ckpt, &candle_core::Device::Cpu).unwrap();
    let start = candle_core::safetensors::load(out.join("aerodm.safetensors"), &candle_core::Device::Cpu).unwrap();
    let (mut moved, mut total) = (0usize, 0usize);
    for (n, w0) in &start {
        let w0 = w0.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let w1 = all[&format!("w/{n}")].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (a, b) in w0.iter().zip(&w1) {
            let dw = (b - a).abs() as f64;
            assert!(dw <= lr * 1.001 + 1e-7, "{n}: moved {dw}, more than lr");
            moved += usize::from(dw >= lr * 0.99);
            total += 1;
        }
    }
    assert!(moved as f64 >= 0.9 * total as f64, "{moved} of {total} weights moved by lr");
    let (_, info) = checkpoint_ema(&ckpt).unwrap();
    assert_eq!((info.step, info.init_step, info.init_moment_steps), (1, 20, Some(0)));
    assert_eq!(ModelFile::from_checkpoint(&info, file.actions.clone()).trained["steps"], 21);
    // Another network or other data is refused, naming the model's config.json.
    let wider = TrainConfig { model: Config { d_model: 64, ..cfg.model }, ..cfg.clone() };
    let e = train(&dir.path().join("w"), &wider, &d, "test", None, true).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("init") && e.contains("another network"), "{e}");
    let e = train(&dir.path().join("o"), &cfg, &d, "other-data", None, true).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("other-data"), "{e}");
}

#[test]
fn model_directories_are_checked_on_load() {
    let dir = tempfile::tempdir().unwrap();
    let (file, out) = trained_model(dir.path());
    let m = Model::load(&out).unwrap();
    // The fingerprint names these weights and this description: the same on a reload, another
    // when one weight's lowest mantissa bit or the description changes.
    assert_eq!(m.fingerprint.len(), 16);
    assert_eq!(Model::load(&out).unwrap().fingerprint, m.fingerprint);
    let mut flipped = std::fs::read(out.join("aerodm.safetensors")).unwrap();
    let n = flipped.len();
    flipped[n - 4] ^= 1;
    let other = dir.path().join("flipped.safetensors");
    std::fs::write(&other, &flipped).unwrap();
    assert_ne!(Model::from_parts(file.clone(), &other).unwrap().fingerprint, m.fingerprint);
    let blended = ModelFile { cfg_scale: 2.0, ..file.clone() };
    assert_ne!(Model::from_parts(blended, &out.join("aerodm.safetensors")).unwrap().fingerprint, m.fingerprint);
    // A configuration that does not match the weights.
    let wider = ModelFile { model: Config { d_model: 64, ..file.model }, ..file.clone() };
    let e = Model::from_parts(wider, &out.join("aerodm.safetensors")).unwrap_err().to_string();
    assert!(e.contains("aerodm.safetensors") && e.contains("expected shape"), "{e}");
    // A truncated weights file.
    let bytes = std::fs::read(out.join("aerodm.safetensors")).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = Model::from_parts(file.clone(), &cut).unwrap_err().to_string();
    assert!(e.contains("cut.safetensors") && e.contains("truncated or corrupt"), "{e}");
    // A config.json of another format.
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::copy(out.join("aerodm.safetensors"), bad.join("aerodm.safetensors")).unwrap();
    std::fs::write(
        bad.join("config.json"),
        serde_json::to_string(&ModelFile { format: "other".into(), ..file.clone() }).unwrap(),
    )
    .unwrap();
    let e = Model::load(&bad).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("aerodm.model"), "{e}");
    // A guidance scale below 0 (the check also turns away a NaN or infinite one).
    std::fs::write(bad.join("config.json"), serde_json::to_string(&ModelFile { cfg_scale: -1.0, ..file }).unwrap())
        .unwrap();
    let e = Model::load(&bad).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("cfg_scale"), "{e}");
}

#[test]
fn sampling_is_seeded_cancellable_and_checks_its_request() {
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = trained_model(dir.path());
    let m = Model::load(&out).unwrap();
    let req = Request { history: hover_history(), target: Some([3.0, 1.0, 0.0]), action: Some(0), batch: 3, seed: 5 };
    let mut steps = Vec::new();
    let a = m
        .sample(&req, |k, _| {
            steps.push(k);
            ControlFlow::Continue(())
        })
        .unwrap();
    assert_eq!(steps, (0..30).rev().collect::<Vec<_>>());
    let b = m.sample(&req, |_, _| ControlFlow::Continue(())).unwrap();
    assert_eq!(a, b, "same seed, same samples");
    let c = m.sample(&Request { seed: 6, ..req.clone() }, |_, _| ControlFlow::Continue(())).unwrap();
    assert_ne!(a, c);
    assert!(a.iter().all(|s| s.len() == 60) && a[0] != a[1], "a batch of different samples");
    let r = m.sample(&req, |k, _| if k == 20 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) });
    assert!(matches!(r, Err(SampleError::Cancelled)));
    let e = m
        .sample(&Request { target: Some([f32::NAN, 0.0, 0.0]), ..req.clone() }, |_, _| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(e.to_string().contains("target"), "{e}");
    let e = m.sample(&Request { action: Some(9), ..req }, |_, _| ControlFlow::Continue(())).unwrap_err();
    assert!(e.to_string().contains("action"), "{e}");
}

/// Classifier-free guidance: at scale 0 the sampler follows the "none" conditions exactly (the
/// same samples as an unconditional request), at 1 it is the plain conditional sampler, and
/// at 2 it differs from both.
#[test]
fn classifier_free_guidance_blends_the_conditional_and_none_predictions() {
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = trained_model(dir.path());
    let mut m = Model::load(&out).unwrap();
    assert_eq!(m.file.cfg_scale, 1.0, "a model file without cfg_scale samples plainly");
    let go = |m: &Model, req: &Request| m.sample(req, |_, _| ControlFlow::Continue(())).unwrap();
    let req = Request { history: hover_history(), target: Some([3.0, 1.0, 0.0]), action: Some(0), batch: 3, seed: 5 };
    let none = Request { target: None, action: None, ..req.clone() };
    let plain = go(&m, &req);
    let unconditional = go(&m, &none);
    m.file.cfg_scale = 0.0;
    let zero = go(&m, &req);
    let max_diff = |a: &[Vec<[f32; 10]>], b: &[Vec<[f32; 10]>]| {
        a.iter().flatten().flatten().zip(b.iter().flatten().flatten()).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max)
    };
    assert!(
        max_diff(&zero, &unconditional) < 1e-4,
        "w = 0 is the none-conditioned chain: {}",
        max_diff(&zero, &unconditional)
    );
    assert!(max_diff(&plain, &unconditional) > 1e-2, "the conditions matter in this model");
    m.file.cfg_scale = 2.0;
    let two = go(&m, &req);
    assert!(max_diff(&two, &plain) > 1e-3 && max_diff(&two, &unconditional) > 1e-2);
    // Guiding the action alone: "none" keeps the target, so w = 0 is the target-only chain,
    // and a request without an action is sampled plainly at any w.
    m.file.cfg_keeps_target = true;
    m.file.cfg_scale = 0.0;
    let target_only = Request { action: None, ..req.clone() };
    let zero_action = go(&m, &req);
    m.file.cfg_scale = 1.0;
    let plain_target_only = go(&m, &target_only);
    assert!(
        max_diff(&zero_action, &plain_target_only) < 1e-4,
        "w = 0 keeps the target: {}",
        max_diff(&zero_action, &plain_target_only)
    );
    assert!(max_diff(&zero_action, &unconditional) > 1e-2, "and differs from the fully unconditional chain");
    m.file.cfg_scale = 2.0;
    assert_eq!(go(&m, &target_only), plain_target_only, "no action, nothing to guide");
    let two_action = go(&m, &req);
    assert!(max_diff(&two_action, &plain) > 1e-3 && max_diff(&two_action, &two) > 1e-3);
}

/// The guidance interval (`cfg_steps`): guided steps are the guided chain's, the others the
/// plain chain's, step for step; the whole range is no interval at all; one out of range is
/// turned away on load.
#[test]
fn the_guidance_interval_guides_only_its_steps() {
    let dir = tempfile::tempdir().unwrap();
    let (file, out) = trained_model(dir.path());
    let mut m = Model::load(&out).unwrap();
    let req = Request { history: hover_history(), target: Some([3.0, 1.0, 0.0]), action: Some(0), batch: 2, seed: 5 };
    // The x⁰ prediction of every step, noisiest first.
    let chain = |m: &Model| {
        let mut x0s = Vec::new();
        m.sample(&req, |_, x0| {
            x0s.push(x0.flatten_all().unwrap().to_vec1::<f32>().unwrap());
            ControlFlow::Continue(())
        })
        .unwrap();
        x0s
    };
    let plain = chain(&m);
    m.file.cfg_scale = 2.0;
    let guided = chain(&m);
    m.file.cfg_steps = Some([0, 29]);
    assert_eq!(chain(&m), guided, "the whole range is every step");
    // Guided from step 19 down: steps 29..20 are the plain chain's, step 19 is not.
    m.file.cfg_steps = Some([0, 19]);
    let late = chain(&m);
    assert_eq!(late[..10], plain[..10]);
    assert_ne!(late[10], plain[10]);
    // Guided at 29..20 only: those steps are the guided chain's, then the plain network takes over.
    m.file.cfg_steps = Some([20, 29]);
    let early = chain(&m);
    assert_eq!(early[..10], guided[..10]);
    assert_ne!(early[10], guided[10]);
    // Out of range in a config.json: the file and the field are named.
    let bad = dir.path().join("bad_interval");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::copy(out.join("aerodm.safetensors"), bad.join("aerodm.safetensors")).unwrap();
    std::fs::write(
        bad.join("config.json"),
        serde_json::to_string(&ModelFile { cfg_steps: Some([5, 30]), ..file }).unwrap(),
    )
    .unwrap();
    let e = Model::load(&bad).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("cfg_steps") && e.contains("diffusion_steps = 30"), "{e}");
}

/// The quality metrics pass on the expert data itself (so a model that reproduces it would
/// pass them): finite-difference thrust agrees with the body z, and the first frame continues
/// the history.
#[test]
fn quality_metrics_accept_the_expert_data() {
    use aerodm::diffusion::quality::{thrust_angles, transitions};
    let ds = Dataset::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample")).unwrap();
    let prims: Vec<_> = (0..ds.records.len()).map(|i| ds.records.get(i)).collect();
    let angles: Vec<f64> = prims.iter().flat_map(|p| thrust_angles(p.real_frames())).collect();
    let within = angles.iter().filter(|a| **a <= 25.0).count() as f64 / angles.len() as f64;
    assert!(within >= 0.95, "expert thrust within 25°: {within}");
    let samples: Vec<Vec<_>> = prims.iter().map(|p| p.frames.to_vec()).collect();
    let t = transitions(&prims, &samples);
    assert!(t.share_position_within_0_15 >= 0.95 && t.share_attitude_within_0_3 >= 0.95, "{t:?}");
}

/// A model overfit on one primitive samples it back: the whole chain (normalization, noising,
/// schedule, sampler, un-normalization) agrees with itself.
#[test]
fn a_model_overfit_on_one_primitive_samples_it_back() {
    let dir = tempfile::tempdir().unwrap();
    let r = sample_records(1);
    let norm = Normalizer::fit(&r);
    let prim = r.get(0);
    let d = TrainData::new(r, norm, 5);
    let cfg = TrainConfig { steps: 1500, lr: 2e-3, ema_decay: 0.9, ..tiny(1500) };
    train(dir.path(), &cfg, &d, "test", None, true).unwrap();
    let (ema, info) = checkpoint_ema(&RunFiles::new(dir.path()).checkpoint).unwrap();
    let file = ModelFile::from_checkpoint(&info, ACTIONS.map(String::from).to_vec());
    Model::save(&dir.path().join("m"), &file, &ema).unwrap();
    let m = Model::load(&dir.path().join("m")).unwrap();
    let action = (prim.action != aerodm::dataset::NO_ACTION).then_some(prim.action);
    let out = m
        .sample(&Request { history: prim.history, target: Some(prim.target), action, batch: 4, seed: 3 }, |_, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
    for s in &out {
        let err: f64 = s
            .iter()
            .zip(&prim.frames)
            .map(|(a, b)| (aerodm::base::frame_pos(a) - aerodm::base::frame_pos(b)).norm())
            .fold(0.0, f64::max);
        eprintln!("max position error {err:.3} m over {} frames", s.len());
        assert!(err < 0.5, "max position error {err} m");
    }
}

/// `evaluate` on a small held-out split: each action-conditioned pair it reports is the
/// held-out primitive and a sample the classifier, run again on the written frames, names as
/// reported; the accuracies, misses and lengths are what the pairs add up to.
#[test]
fn the_model_evaluation_adds_up_to_its_pairs() {
    use aerodm::dataset::store::Records;
    use aerodm::diffusion::quality::{evaluate, held_out};
    use aerodm::diffusion::sampler::truncate;
    use aerodm::maneuver::{Library, classify::Classifier};
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = trained_model(dir.path());
    let m = Model::load(&out).unwrap();
    let ds = Dataset::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample")).unwrap();
    // Every third primitive held out.
    let mut r = Records::default();
    for i in 0..ds.records.len() {
        r.push(&ds.records.get(i), u8::from(i % 3 == 0), i as u32);
    }
    let c = Classifier::new(&Library::builtin().unwrap());
    let rep = evaluate(&m, &r, &c, 2, 5, 4).unwrap();
    let prims = held_out(&r, ACTIONS.len(), 2);
    assert_eq!(rep.pairs.len(), prims.len(), "one pair per held-out maneuver primitive");
    assert!(ACTIONS.iter().all(|a| rep.pairs.iter().filter(|p| p.maneuver == *a).count() == 2), "two of each maneuver");
    for p in &rep.pairs {
        let prim = &prims[p.index];
        assert_eq!(ACTIONS[prim.action as usize], p.maneuver);
        assert_eq!(p.history, prim.history.to_vec());
        assert_eq!(p.expert_frames, prim.real_frames().to_vec());
        assert_eq!(p.length, [p.generated_frames.len(), prim.length as usize]);
        let mut flown = p.history.clone();
        flown.extend_from_slice(&p.generated_frames);
        assert_eq!(c.classify(&flown), p.named, "the classifier on the written frames");
        assert_eq!(c.features(&flown), p.generated);
        assert_eq!(c.features(&prim.flown_frames()), p.expert);
        assert_eq!(truncate(&p.generated_frames).len(), p.generated_frames.len(), "only real frames are written");
        let last = aerodm::base::frame_pos(p.generated_frames.last().unwrap());
        let t = nalgebra::Vector3::new(p.target[0] as f64, p.target[1] as f64, p.target[2] as f64);
        assert!(((last - t).norm() - p.terminal_error).abs() < 1e-9);
    }
    for a in ACTIONS {
        let of: Vec<_> = rep.pairs.iter().filter(|p| p.maneuver == a).collect();
        let right = of.iter().filter(|p| p.named == a).count();
        assert_eq!(rep.action_accuracy[a], right as f64 / of.len() as f64, "{a}");
        assert_eq!(rep.action_confusion[a].values().sum::<usize>(), of.len(), "{a}");
        let misses = &rep.action_misses[a];
        for p in of.iter().filter(|p| p.named != a) {
            let failed = c.misses(a, &p.generated).unwrap();
            assert!(
                failed.is_empty() || failed.iter().all(|f| misses.get(*f).is_some_and(|n| *n >= 1)),
                "{a}: {failed:?} in {misses:?}"
            );
        }
        let mut g: Vec<f64> = of.iter().map(|p| p.length[0] as f64).collect();
        g.sort_by(f64::total_cmp);
        assert_eq!(rep.lengths[a].generated_median, g[1], "{a}: the nearest-rank median of two is the upper");
    }
}

/// `fine_tune`: a model trained on other data (here fewer primitives: another normalization,
/// another data id) starts a run on this data, keeping its normalization; without the flag it
/// is refused, and `aerodm train` normalizes the data as the model does.
#[test]
fn fine_tuning_starts_from_a_model_of_other_data_and_keeps_its_normalization() {
    let dir = tempfile::tempdir().unwrap();
    let (file, out) = trained_model(dir.path());
    let other = sample_records(16);
    let fitted = Normalizer::fit(&other);
    assert!(fitted != file.normalizer, "the other data normalizes otherwise");
    let cfg = TrainConfig {
        lr: 1e-9,
        warmup: 0,
        lr_final_fraction: 1.0,
        weight_decay: 0.0,
        init: Some(out.clone()),
        ..tiny(2)
    };
    let e = train(&dir.path().join("a"), &cfg, &TrainData::new(other.clone(), fitted.clone(), 5), "other", None, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.json") && e.contains("other") && e.contains("fine_tune"), "{e}");
    let ft = TrainConfig { fine_tune: true, ..cfg.clone() };
    let e = train(&dir.path().join("b"), &ft, &TrainData::new(other.clone(), fitted, 5), "other", None, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.json") && e.contains("fine_tune") && e.contains("normalized"), "{e}");
    let run = dir.path().join("c");
    train(&run, &ft, &TrainData::new(other, file.normalizer.clone(), 5), "other", None, true).unwrap();
    let (ema, info) = checkpoint_ema(&RunFiles::new(&run).checkpoint).unwrap();
    assert_eq!(info.data, "other");
    assert!(info.normalizer == file.normalizer);
    // It started from the model: at lr 1e-9 its weights are still the model's.
    let start = candle_core::safetensors::load(out.join("aerodm.safetensors"), &candle_core::Device::Cpu).unwrap();
    for (n, w0) in &start {
        let d =
            (w0 - &ema[n]).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        assert!(d < 1e-6, "{n}: {d} from the model's weights");
    }
    // A checkpoint file carries its own run's data: only a model directory is fine-tuned.
    let ckpt = RunFiles::new(dir.path()).checkpoint;
    let e = train(
        &dir.path().join("d"),
        &TrainConfig { init: Some(ckpt.clone()), ..ft.clone() },
        &data(8),
        "other",
        None,
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("fine_tune") && e.contains("model directory") && e.contains(&ckpt.display().to_string()), "{e}");
    assert!(TrainConfig { init: None, ..ft.clone() }.validate().unwrap_err().contains("fine_tune"));
    // The command line: the committed sample (336 primitives) against the model fit on 8.
    let config = dir.path().join("ft.json");
    std::fs::write(&config, serde_json::to_string(&TrainConfig { steps: 1, ..ft }).unwrap()).unwrap();
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample");
    let train_cli = || {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_aerodm"))
            .args([
                "train",
                "--data",
                sample.to_str().unwrap(),
                "--config",
                config.to_str().unwrap(),
                "--out",
                dir.path().join("e").to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    train_cli();
    let (_, info) = checkpoint_ema(&RunFiles::new(&dir.path().join("e")).checkpoint).unwrap();
    assert!(info.normalizer == file.normalizer, "aerodm train keeps the model's normalization");
    // Resumed after the model directory is gone, it keeps the checkpoint's.
    std::fs::remove_dir_all(&out).unwrap();
    train_cli();
}
