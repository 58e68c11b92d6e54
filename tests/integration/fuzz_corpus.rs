//! The fuzz corpus as a test: every input the fuzz targets kept (`fuzz/corpus/NAME/`) and every
//! input that once crashed, hung or ran out of memory (`fuzz/regressions/NAME/`) is driven
//! through the same load paths as in the fuzzer ([`aerodm::inputs::drive`]). None may panic;
//! the seeds (`seed-*`, the project's own valid files) must also be accepted, so that a loader
//! that refused everything would fail here too.

use std::path::PathBuf;

use aerodm::inputs::{Kind, drive_within};

fn inputs(folder: &str, kind: Kind) -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz").join(folder).join(kind.name());
    let mut v: Vec<PathBuf> =
        std::fs::read_dir(&dir).map(|d| d.flatten().map(|e| e.path()).collect()).unwrap_or_default();
    v.sort();
    v
}

#[test]
fn every_corpus_and_regression_input_is_handled_without_a_panic() {
    let mut failures = Vec::new();
    let mut counts = Vec::new();
    for kind in Kind::ALL {
        let corpus = inputs("corpus", kind);
        let regressions = inputs("regressions", kind);
        assert!(
            corpus.iter().any(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("seed-"))),
            "fuzz/corpus/{}: no seed inputs (run scripts/fuzz_seeds.py)",
            kind.name()
        );
        for p in corpus.iter().chain(&regressions) {
            let bytes = std::fs::read(p).unwrap();
            let seed = p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("seed-"));
            match std::panic::catch_unwind(|| drive_within(kind, &bytes, std::time::Duration::from_millis(20))) {
                Err(_) => failures.push(format!("{}: panicked", p.display())),
                Ok(Err(e)) if seed => failures.push(format!("{}: a seed (a valid file) was refused: {e}", p.display())),
                Ok(_) => {}
            }
        }
        counts.push(format!("{} {}+{}", kind.name(), corpus.len(), regressions.len()));
    }
    eprintln!("inputs (corpus+regressions): {}", counts.join(", "));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
