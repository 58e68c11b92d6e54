//! A full disk: a training run and a dataset generation on a small tmpfs whose room runs out
//! part-way. Each stops with an error that names the file and says the disk is full, leaves
//! the files it had written whole (a checkpoint, the chunks so far), and once room is made the
//! same command resumes and ends with what an uninterrupted run makes.
//!
//! Needs root (it mounts a tmpfs), as CI and the development machines have.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use aerodm::diffusion::train::TrainConfig;

/// A tmpfs of `kib` KiB mounted on a fresh folder, unmounted when dropped.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn new(kib: usize) -> Tmpfs {
        let dir = tempfile::tempdir().unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(dir.path())
            .output()
            .expect("mount runs");
        assert!(
            out.status.success(),
            "mounting a tmpfs failed (this test needs root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs { dir }
    }
    fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

/// Fills the disk of `dir` with a file until it is full, then gives back `keep` bytes.
fn fill(dir: &Path, keep: u64) -> PathBuf {
    use std::io::Write;
    let p = dir.join("filler");
    let mut f = std::fs::File::create(&p).unwrap();
    let block = vec![0u8; 4096];
    while f.write_all(&block).is_ok() {}
    let _ = f.flush();
    let len = f.metadata().unwrap().len();
    f.set_len(len.saturating_sub(keep)).unwrap();
    f.sync_all().unwrap();
    p
}

fn aerodm(args: &[&str], cache: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aerodm"))
        .args(args)
        .env("XDG_CACHE_HOME", cache)
        .env("XDG_CONFIG_HOME", cache)
        .output()
        .expect("runs")
}

fn ok(out: &Output) {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// Says the disk is full and names a file in `dir`.
fn full_disk_error(out: &Output, dir: &Path) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "ran on a full disk without an error:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("No space left on device"), "says the disk is full: {err}");
    assert!(err.contains(&dir.display().to_string()), "names the file: {err}");
}

/// No temporary file of a failed write is left beside the files.
fn no_temporaries(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        assert!(!n.ends_with(".tmp"), "{n}: a failed write's temporary was left");
    }
}

#[test]
fn training_on_a_full_disk_stops_cleanly_and_resumes_to_the_uninterrupted_result() {
    let home = tempfile::tempdir().unwrap();
    let cfg = TrainConfig {
        diffusion_steps: 4,
        steps: 6,
        batch: 4,
        warmup: 1,
        log_every: 1,
        validate_every: 3,
        validation_samples: 8,
        checkpoint_every: 1,
        ..Default::default()
    };
    let train = |run: &Path, chunk: Option<usize>| {
        let args = crate::common::tiny_train_command(home.path(), 16, cfg.clone(), run, chunk);
        aerodm(&args.iter().map(String::as_str).collect::<Vec<_>>(), home.path())
    };
    let reference = home.path().join("reference");
    ok(&train(&reference, None));
    let (want, want_info) =
        aerodm::diffusion::train::checkpoint_ema(&reference.join("checkpoint.safetensors")).unwrap();
    assert_eq!(want_info.step, 6);

    let disk = Tmpfs::new(2048);
    let run = disk.path().join("run");
    ok(&train(&run, Some(3)));
    let ckpt = run.join("checkpoint.safetensors");
    let before = std::fs::read(&ckpt).unwrap();
    // Room for less than a checkpoint: the next one cannot be written.
    let filler = fill(disk.path(), (before.len() / 3) as u64);
    let out = train(&run, None);
    full_disk_error(&out, &run);
    assert_eq!(std::fs::read(&ckpt).unwrap(), before, "the old checkpoint is left as it was");
    no_temporaries(&run);
    assert_eq!(aerodm::diffusion::train::read_checkpoint(&ckpt).unwrap().step, 3);

    std::fs::remove_file(filler).unwrap();
    ok(&train(&run, None));
    let (got, info) = aerodm::diffusion::train::checkpoint_ema(&ckpt).unwrap();
    assert_eq!(info.step, 6, "resumed to the end");
    assert_eq!(got.len(), want.len());
    for (name, t) in &want {
        let a = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = got[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a, b, "{name}: the resumed run's EMA weights are the uninterrupted run's");
    }
}

#[test]
fn dataset_generation_on_a_full_disk_stops_cleanly_and_resumes_to_the_uninterrupted_dataset() {
    use aerodm::dataset::store::read_chunk;
    let home = tempfile::tempdir().unwrap();
    let generate = |out: &Path| {
        aerodm(&["dataset", "generate", "--out", out.to_str().unwrap(), "--limit", "4", "--seed", "3"], home.path())
    };
    let reference = home.path().join("reference");
    ok(&generate(&reference));
    let chunks = crate::common::chunk_names;
    let want = chunks(&reference);
    assert!(want.len() >= 2, "the test needs a dataset of several chunks: {want:?}");
    let records = |p: &Path| read_chunk(p).unwrap().0;
    let size = |n: &str| std::fs::metadata(reference.join(n)).unwrap().len();

    let disk = Tmpfs::new(16 * 1024);
    let out = disk.path().join("data");
    std::fs::create_dir_all(&out).unwrap();
    // Room for the generator file and the first chunk, not the second.
    let filler = fill(disk.path(), size(&want[0]) + size(&want[1]) / 2 + 64 * 1024);
    let res = generate(&out);
    full_disk_error(&res, &out);
    no_temporaries(&out);
    let written = chunks(&out);
    assert!(!written.is_empty() && written.len() < want.len(), "stopped part-way: {written:?}");
    for n in &written {
        assert!(records(&out.join(n)) == records(&reference.join(n)), "{n}: whole, as the uninterrupted run's");
    }
    assert!(!out.join("manifest.json").exists(), "no manifest for an unfinished dataset");

    std::fs::remove_file(filler).unwrap();
    ok(&generate(&out));
    assert_eq!(chunks(&out), want);
    for n in &want {
        assert!(records(&out.join(n)) == records(&reference.join(n)), "{n}");
    }
    aerodm::dataset::manifest::Dataset::open(&out).expect("the resumed dataset opens");
}
