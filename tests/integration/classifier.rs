//! The maneuver classifier against the committed expert sample (`tests/data/dataset_sample`,
//! made by `aerodm dataset generate --out tests/data/dataset_sample --seed 11 --limit 4
//! --variants 1 --windows 3`) and its plain-transit negatives. It reads frames only.

use std::collections::BTreeMap;
use std::path::Path;

use aerodm::dataset::NO_ACTION;
use aerodm::dataset::manifest::Dataset;
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::{Classifier, NONE};

#[test]
fn names_every_expert_maneuver_and_no_maneuver_in_transits() {
    let ds = Dataset::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample")).unwrap();
    let lib = Library::builtin().unwrap();
    let c = Classifier::new(&lib);
    let r = &ds.records;
    let mut tally: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for i in 0..r.len() {
        let p = r.get(i);
        let truth =
            if p.action == NO_ACTION { NONE.to_string() } else { lib.maneuvers[p.action as usize].name.clone() };
        let e = tally.entry(truth.clone()).or_default();
        e.0 += 1;
        e.1 += usize::from(c.classify(&p.flown_frames()) == truth);
    }
    assert_eq!(tally.len(), 6, "all five maneuvers and the transits are in the sample: {tally:?}");
    for (name, (n, right)) in &tally {
        let acc = *right as f64 / *n as f64;
        let bar = if name == NONE { 0.95 } else { 0.99 };
        assert!(acc >= bar, "{name}: {right}/{n} = {acc:.3} below {bar}");
    }
}

#[test]
fn labels_are_never_read() {
    // Relabelling a primitive does not change what the classifier says.
    let ds = Dataset::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample")).unwrap();
    let c = Classifier::new(&Library::builtin().unwrap());
    for i in (0..ds.records.len()).step_by(7) {
        let mut p = ds.records.get(i);
        let said = c.classify(&p.flown_frames()).to_string();
        p.action = (p.action.wrapping_add(1)) % 5;
        assert_eq!(c.classify(&p.flown_frames()), said);
    }
}
