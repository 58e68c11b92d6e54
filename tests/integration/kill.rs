//! Kill-tested writes: each writer is killed with SIGKILL at random points while it writes, at
//! least 200 times (`AERODM_KILLS` sets how many), and after every kill the file is its old
//! version or its new one, never torn, and the next run goes on without a manual step.
//!
//! Not run by CI (minutes each); run them with
//! `cargo test --release --test integration -- --ignored kill:: --test-threads 1`; to rebuild
//! while they run, copy the test binary and `aerodm` elsewhere and set `AERODM_KILL_BIN`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn kills() -> usize {
    std::env::var("AERODM_KILLS").ok().and_then(|s| s.parse().ok()).unwrap_or(200)
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The program under test; `AERODM_KILL_BIN` names a copy, so that a long kill run is not
/// disturbed by a rebuild of the target directory.
fn aerodm(args: &[&str], cache: &Path) -> Command {
    let bin = std::env::var_os("AERODM_KILL_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_aerodm").into());
    let mut c = Command::new(bin);
    c.args(args).env("XDG_CACHE_HOME", cache).env("XDG_CONFIG_HOME", cache).stdout(Stdio::null()).stderr(Stdio::null());
    c
}

/// Runs to the end; panics on failure.
fn finish(mut c: Command) -> Duration {
    let t = Instant::now();
    let status = c.status().expect("runs");
    assert!(status.success(), "{c:?}: {status}");
    t.elapsed()
}

/// Starts `c` and kills it (SIGKILL) after `delay`, or lets it end first; whether it was killed.
fn kill_after(c: &mut Command, delay: Duration) -> bool {
    let mut child: Child = c.spawn().expect("starts");
    let t = Instant::now();
    loop {
        if child.try_wait().expect("waits").is_some() {
            return false;
        }
        if t.elapsed() >= delay {
            child.kill().expect("kills");
            child.wait().expect("reaped");
            return true;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// What the kills of one writer gave: how many found the old file, the new one, none yet.
#[derive(Debug, Default)]
struct Tally {
    killed: usize,
    finished: usize,
    old: usize,
    new: usize,
    absent: usize,
}

impl Tally {
    fn see(&mut self, bytes: Option<Vec<u8>>, old: Option<&[u8]>, new: &[u8], what: &str) {
        match bytes {
            None => {
                assert!(old.is_none(), "{what}: the old file vanished");
                self.absent += 1;
            }
            Some(b) if b == new => self.new += 1,
            Some(b) if Some(&b[..]) == old => self.old += 1,
            Some(b) => panic!("{what}: torn ({} bytes; old {:?}, new {})", b.len(), old.map(<[u8]>::len), new.len()),
        }
    }

    fn report(&self, writer: &str) {
        // The numbers reports/reliability.md quotes.
        eprintln!(
            "kill {writer}: {} killed, {} finished first; afterwards old {}, new {}, not yet written {}",
            self.killed, self.finished, self.old, self.new, self.absent
        );
    }
}

/// No temporary file of a killed writer is left once the next write has run.
fn no_strays(dir: &Path) {
    let strays: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && n.ends_with(".tmp"))
        .collect();
    assert!(strays.len() <= 1, "temporary files of killed writers pile up: {strays:?}");
}

/// Each export format: the old export of one flight is replaced by the export of another, and
/// a kill at any point leaves each file it writes (the data and its `.meta.json`) whole.
#[test]
#[ignore = "minutes: run with --ignored"]
fn kill_exports() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut trajectories = Vec::new();
    for (k, y) in [0.0, 1.0].iter().enumerate() {
        let p = d.join(format!("p{k}.json"));
        let text = format!(
            r#"{{ "waypoints": [ {{ "pos": [1, {y}, 1] }}, {{ "pos": [3, 0, 1.5] }}, {{ "pos": [5, 1, 1] }}, {{ "pos": [7, -1, 2] }} ] }}"#
        );
        std::fs::write(&p, text).unwrap();
        let t = d.join(format!("t{k}.json"));
        finish(aerodm(&["optimize", p.to_str().unwrap(), "-o", t.to_str().unwrap()], d));
        trajectories.push(t);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(40);
    for format in ["csv", "skyc", "crazyflie", "json"] {
        let out_dir = d.join(format!("out-{format}"));
        std::fs::create_dir_all(&out_dir).unwrap();
        let out = out_dir.join(format!("show.{format}"));
        let export = |t: &Path| {
            aerodm(
                &[
                    "export",
                    t.to_str().unwrap(),
                    "--format",
                    format,
                    "-o",
                    out.to_str().unwrap(),
                    "--overwrite",
                    "--force",
                ],
                d,
            )
        };
        let read_all = || {
            let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&out_dir)
                .unwrap()
                .flatten()
                .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
                .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap()))
                .collect();
            files.sort();
            files
        };
        finish(export(&trajectories[1]));
        let new = read_all();
        finish(export(&trajectories[0]));
        let old = read_all();
        let full = finish(export(&trajectories[0]));
        let mut tally = Tally::default();
        while tally.killed < kills() {
            assert!(tally.finished < 10 * kills(), "the writer is never caught: {tally:?}");
            // The old version in place, then killed somewhere in writing the new one.
            finish(export(&trajectories[0]));
            let delay = Duration::from_secs_f64(rng.random_range(0.0..1.0) * full.as_secs_f64());
            if kill_after(&mut export(&trajectories[1]), delay) {
                tally.killed += 1;
            } else {
                tally.finished += 1;
            }
            let now = read_all();
            assert_eq!(now.len(), old.len(), "{format}: files {:?}", now.iter().map(|f| &f.0).collect::<Vec<_>>());
            for ((name, bytes), ((_, o), (_, n))) in now.into_iter().zip(old.iter().zip(&new)) {
                tally.see(Some(bytes), Some(o), n, &format!("{format}: {name}"));
            }
            no_strays(&out_dir);
        }
        tally.report(&format!("export {format}"));
    }
}

/// The editor's save and autosave (`io::write_json` of the routine, the same call as
/// `editor::files`): this test binary, as a child, saves two versions of a 1,000-primitive
/// routine in turn until it is killed.
#[test]
#[ignore = "minutes: run with --ignored"]
fn kill_routine_saves() {
    if let Ok(path) = std::env::var("AERODM_KILL_SAVE_CHILD") {
        let (a, b) = routines();
        for k in 0.. {
            aerodm::io::write_json(Path::new(&path), if k % 2 == 0 { &b } else { &a }, true).unwrap();
        }
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("show.json");
    let (a, b) = routines();
    let bytes = |r: &aerodm::routine::Routine| serde_json::to_vec_pretty(r).unwrap();
    let (old, new) = (bytes(&a), bytes(&b));
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let mut tally = Tally::default();
    for _ in 0..kills() {
        aerodm::io::write_json(&path, &a, true).unwrap();
        let mut child = Command::new(std::env::current_exe().unwrap());
        child
            .args(["--exact", "kill::kill_routine_saves", "--ignored", "--nocapture"])
            .env("AERODM_KILL_SAVE_CHILD", &path)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        let delay = Duration::from_secs_f64(rng.random_range(0.005..0.4));
        assert!(kill_after(&mut child, delay), "the child saves until it is killed");
        tally.killed += 1;
        let now = std::fs::read(&path).ok();
        tally.see(now.clone(), Some(&old), &new, "routine save");
        // And the editor reads it back as a routine.
        let lib = aerodm::maneuver::Library::builtin().unwrap();
        aerodm::routine::Routine::load(&path, &lib).unwrap();
        no_strays(dir.path());
    }
    tally.report("routine save");
}

/// Two routines of 1,000 primitives that differ in every target.
fn routines() -> (aerodm::routine::Routine, aerodm::routine::Routine) {
    let text = std::fs::read_to_string(root().join("tests/data/routines/room3.json")).unwrap();
    let mut a: aerodm::routine::Routine = serde_json::from_str(&text).unwrap();
    let p = a.primitives[0].clone();
    a.primitives = (0..1000)
        .map(|i| {
            let mut q = p.clone();
            q.target = [1.0 + (i % 9) as f64, (i % 5) as f64 - 2.0, 1.0 + (i % 3) as f64 * 0.5];
            q
        })
        .collect();
    let mut b = a.clone();
    for q in &mut b.primitives {
        q.target[2] += 0.25;
    }
    (a, b)
}

/// The venue's distance-field cache: `scene info` killed while it builds and writes the
/// field; the cache is then absent or whole, and the next run uses or rebuilds it.
#[test]
#[ignore = "minutes: run with --ignored"]
fn kill_sdf_cache() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let scene = root().join("scenes/factory.json");
    let info = || aerodm(&["scene", "info", scene.to_str().unwrap(), "--resolution", "0.1"], &cache);
    let sdf_dir = cache.join("aerodm/sdf");
    let full = finish(info());
    let files: Vec<PathBuf> = std::fs::read_dir(&sdf_dir).unwrap().flatten().map(|e| e.path()).collect();
    assert_eq!(files.len(), 1);
    let (file, whole) = (files[0].clone(), std::fs::read(&files[0]).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut tally = Tally::default();
    while tally.killed < kills() {
        assert!(tally.finished < 10 * kills(), "the writer is never caught: {tally:?}");
        let _ = std::fs::remove_file(&file);
        let delay = Duration::from_secs_f64(rng.random_range(0.0..1.0) * full.as_secs_f64());
        if kill_after(&mut info(), delay) {
            tally.killed += 1;
        } else {
            tally.finished += 1;
        }
        tally.see(std::fs::read(&file).ok(), None, &whole, "sdf cache");
        no_strays(&sdf_dir);
    }
    // The next run goes on without a word about a torn cache.
    let out = info().stderr(Stdio::piped()).output().unwrap();
    assert!(out.status.success() && !String::from_utf8_lossy(&out.stderr).contains("set aside"));
    tally.report("sdf cache");
}

/// A chunk's content: its records and what it says of them, less the seconds it took.
fn chunk_content(path: &Path) -> (aerodm::dataset::store::Records, aerodm::dataset::store::ChunkInfo) {
    let (records, mut info) = aerodm::dataset::store::read_chunk(path).expect("a chunk reads whole");
    info.seconds = 0.0;
    for t in &mut info.trajectories {
        t.seconds = 0.0;
    }
    (records, info)
}

/// Dataset generation killed at random points, again and again, each run resuming the last:
/// after every kill the manifest (where there is one) parses and every chunk file reads whole
/// with the content the uninterrupted run gives it; in the end the dataset is the one an
/// uninterrupted run makes (but for the seconds each part took).
#[test]
#[ignore = "an hour at 200 kills: run with --ignored"]
fn kill_dataset_generation() {
    let dir = tempfile::tempdir().unwrap();
    let generate = |out: &Path| {
        aerodm(&["dataset", "generate", "--out", out.to_str().unwrap(), "--limit", "4", "--seed", "3"], dir.path())
    };
    let reference = dir.path().join("reference");
    let full = finish(generate(&reference));
    let names = crate::common::chunk_names;
    let want = names(&reference);
    let content: std::collections::HashMap<String, _> =
        want.iter().map(|n| (n.clone(), chunk_content(&reference.join(n)))).collect();
    let out = dir.path().join("killed");
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let mut tally = Tally::default();
    let mut runs = 0;
    while tally.killed < kills() {
        runs += 1;
        // Each run is killed within 1.2× of what the whole generation takes; once one has
        // finished, the next starts over from nothing.
        if out.join("manifest.json").exists() {
            let status = generate(&out).status().unwrap();
            assert!(status.success(), "a finished dataset is found finished");
            std::fs::remove_dir_all(&out).unwrap();
        }
        let delay = Duration::from_secs_f64(rng.random_range(0.0..1.2) * full.as_secs_f64());
        if kill_after(&mut generate(&out), delay) {
            tally.killed += 1;
        } else {
            tally.finished += 1;
        }
        if out.join("manifest.json").exists() {
            serde_json::from_slice::<serde_json::Value>(&std::fs::read(out.join("manifest.json")).unwrap())
                .expect("the manifest parses");
            aerodm::dataset::manifest::Dataset::open(&out).expect("a dataset with a manifest opens");
        }
        if !out.exists() {
            tally.absent += 1;
            continue;
        }
        for name in names(&out) {
            assert!(content[&name] == chunk_content(&out.join(&name)), "{name}: the content of the uninterrupted run");
            tally.new += 1;
        }
    }
    // Resumed to the end: the same dataset as the uninterrupted run.
    if out.join("manifest.json").exists() {
        std::fs::remove_dir_all(&out).unwrap();
        kill_after(&mut generate(&out), Duration::from_secs_f64(0.5 * full.as_secs_f64()));
    }
    finish(generate(&out));
    assert_eq!(names(&out), want);
    for n in &want {
        assert!(content[n] == chunk_content(&out.join(n)), "{n}");
    }
    aerodm::dataset::manifest::Dataset::open(&out).unwrap();
    tally.report(&format!("dataset ({runs} runs; chunks seen whole after a kill: {})", tally.new));
}

/// Training killed at random points and resumed: the checkpoint always loads (its EMA weights
/// and step), the log parses, and the resumed run reaches its last step.
#[test]
#[ignore = "tens of minutes at 200 kills: run with --ignored"]
fn kill_training() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = aerodm::diffusion::train::TrainConfig {
        diffusion_steps: 10,
        steps: 400,
        batch: 16,
        warmup: 10,
        log_every: 10,
        validate_every: 100,
        validation_samples: 32,
        checkpoint_every: 20,
        ..Default::default()
    };
    let run = dir.path().join("run");
    let args = crate::common::tiny_train_command(dir.path(), 32, cfg, &run, Some(60));
    let train = || aerodm(&args.iter().map(String::as_str).collect::<Vec<_>>(), dir.path());
    let full = finish(train());
    let mut rng = ChaCha8Rng::seed_from_u64(44);
    let mut tally = Tally::default();
    let ckpt = run.join("checkpoint.safetensors");
    let mut last_step = 0;
    while tally.killed < kills() {
        let delay = Duration::from_secs_f64(rng.random_range(0.0..1.2) * full.as_secs_f64());
        if kill_after(&mut train(), delay) {
            tally.killed += 1;
        } else {
            tally.finished += 1;
        }
        let (_, info) = aerodm::diffusion::train::checkpoint_ema(&ckpt).expect("the checkpoint loads");
        assert!(info.step >= last_step, "the checkpoint never goes back ({} after {last_step})", info.step);
        last_step = info.step;
        let rows = aerodm::diffusion::train::read_log(&run.join("log.csv"));
        assert!(rows.iter().all(|r| r.0 <= 400), "the log parses");
        if last_step >= 400 {
            std::fs::remove_dir_all(&run).unwrap();
            finish(train());
            last_step = 0;
        }
        tally.new += 1;
    }
    tally.report("training");
}
