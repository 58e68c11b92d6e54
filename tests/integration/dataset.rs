//! The expert dataset: augmentation round trip, frame validity, determinism, resume, and the
//! errors for directories and chunks that must not be mixed.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use aerodm::base::FRAME_DIM;
use aerodm::dataset::expert::{GenerateConfig, GenerateError, chunk_name, demonstrate, generate};
use aerodm::dataset::manifest::Dataset;
use aerodm::dataset::store::{StoreError, read_chunk};
use aerodm::dataset::{HISTORY, HORIZON, quarter_turn};
use aerodm::maneuver::Library;
use aerodm::maneuver::design::{Placement3, design};

fn small_config(seed: u64) -> GenerateConfig {
    let lib = Library::builtin().unwrap();
    let mut cfg = GenerateConfig::new(seed, &lib);
    cfg.limit = Some(1);
    cfg.variants = 1;
    cfg.max_attempts = 2;
    cfg.windows = 3;
    cfg.transits = 1;
    cfg.units_per_chunk = 2;
    cfg
}

#[test]
fn rotation_augmentation_equals_generating_from_the_rotated_start() {
    let lib = Library::builtin().unwrap();
    let cfg = small_config(3);
    let m = lib.get("power_loop").unwrap();
    let g = Vector3::new(3.0, 1.0, 0.0);
    let run = |seed: u64, heading: f64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let place = Placement3 { origin: Vector3::new(1.0, -2.0, 10.0), heading };
        let d = design(m, g, &cfg.rules, &place, &mut rng);
        demonstrate(&d, m.id, &m.name, 0, 0, &cfg, &mut rng)
    };
    // The first of a few seeds whose design passes and gives primitives.
    let (seed, base) = (40..50)
        .map(|s| (s, run(s, 0.0)))
        .find(|(_, d)| d.record.passed && !d.primitives.is_empty())
        .expect("a design of ten passes");
    for k in 1..4u32 {
        let turned = run(seed, k as f64 * std::f64::consts::FRAC_PI_2);
        assert_eq!(turned.primitives.len(), base.primitives.len(), "quarter turn {k}: same windows");
        for (a, b) in base.primitives.iter().zip(&turned.primitives) {
            let a = a.rotated(k);
            assert_eq!(a.length, b.length);
            let (mut worst, mut at) = (0.0f32, (0, 0));
            for (i, (x, y)) in a.history.iter().chain(&a.frames).zip(b.history.iter().chain(&b.frames)).enumerate() {
                for j in 0..FRAME_DIM {
                    if (x[j] - y[j]).abs() > worst {
                        (worst, at) = ((x[j] - y[j]).abs(), (i, j));
                    }
                }
            }
            assert!(
                worst < 2e-3,
                "quarter turn {k}: augmented and regenerated frames differ by {worst} at frame {} value {}",
                at.0,
                at.1
            );
        }
    }
    // The augmentation's own rotation is the world rotation by the same angle.
    let p = &base.primitives[0];
    let q = p.rotated(1);
    let t = quarter_turn(1) * Vector3::from(p.target.map(|x| x as f64));
    assert!((t - Vector3::from(q.target.map(|x| x as f64))).norm() < 1e-5);
}

#[test]
fn generation_is_deterministic_resumes_and_refuses_to_mix() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_config(7);
    let m = generate(dir.path(), &cfg).unwrap();
    assert!(m.primitives > 0, "a small dataset has primitives");
    assert_eq!(m.chunks.len(), cfg.chunks());
    let ds = Dataset::open(dir.path()).unwrap();
    let r = &ds.records;
    // Frames: proper 6-D rotations as stored (orthonormal columns), padding after the end.
    for i in 0..r.len() {
        let p = r.get(i);
        for f in p.history.iter().chain(&p.frames) {
            let a = Vector3::new(f[4], f[5], f[6]).map(|x| x as f64);
            let b = Vector3::new(f[7], f[8], f[9]).map(|x| x as f64);
            assert!(
                (a.norm() - 1.0).abs() < 1e-5 && (b.norm() - 1.0).abs() < 1e-5 && a.dot(&b).abs() < 1e-5,
                "record {i}: r6 not orthonormal"
            );
        }
        assert!(p.history.iter().all(|f| f[0] == 0.0));
        assert_eq!(&p.history[HISTORY - 1][1..4], &[0.0, 0.0, 0.0], "positions are relative to the last history frame");
        let l = p.length as usize;
        assert!((1..=HORIZON).contains(&l));
        for f in &p.frames[l..] {
            assert_eq!(f[0], 1.0);
            assert_eq!(&f[1..], &p.frames[l - 1][1..], "padding repeats the last real state");
        }
        let t = p.target;
        assert_eq!([p.frames[l - 1][1], p.frames[l - 1][2], p.frames[l - 1][3]], t, "target is the last real position");
    }
    assert_eq!(r.frames.len(), r.len() * HORIZON * FRAME_DIM);

    // Remove a chunk and resume: the same bytes come back.
    let victim = dir.path().join(chunk_name(1));
    let before = std::fs::read(&victim).unwrap();
    std::fs::remove_file(&victim).unwrap();
    generate(dir.path(), &cfg).unwrap();
    let (r1, _) = read_chunk(&victim).unwrap();
    let (r0, _) = aerodm::dataset::store::Records::from_safetensors(&victim, &before).unwrap();
    assert_eq!(r0, r1, "a regenerated chunk equals the original");

    // Another seed in the same directory is refused, naming the seeds.
    let e = generate(dir.path(), &small_config(8)).unwrap_err();
    assert!(matches!(e, GenerateError::Foreign { .. }), "{e}");
    assert!(e.to_string().contains("seed 7") && e.to_string().contains("generator.json"), "{e}");

    // Other settings with the same seed are refused too.
    let mut other = small_config(7);
    other.windows = 4;
    assert!(matches!(generate(dir.path(), &other), Err(GenerateError::Foreign { .. })));

    // A corrupt chunk is named, never silently used or replaced.
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let e = generate(dir.path(), &cfg).unwrap_err();
    assert!(matches!(e, GenerateError::Store(StoreError::Corrupt { .. })), "{e}");
    assert!(e.to_string().contains(&chunk_name(1)), "{e}");
    assert!(Dataset::open(dir.path()).is_err());
}
