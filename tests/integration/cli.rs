//! The `aerodm optimize` command line: a good problem round-trips through files, and every kind
//! of bad input gets an error that names the field, a non-zero exit and no panic.

use std::path::Path;
use std::process::Command;

use aerodm::optim::TrajectoryFile;

fn aerodm(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_aerodm")).args(args).output().expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "no panic: {stderr}");
    (out.status.code().unwrap_or(-1), stderr)
}

fn optimize_text(dir: &Path, name: &str, text: &str) -> (i32, String) {
    let p = dir.join(format!("{name}.json"));
    std::fs::write(&p, text).unwrap();
    let o = dir.join(format!("{name}.out.json"));
    aerodm(&["optimize", p.to_str().unwrap(), "-o", o.to_str().unwrap()])
}

const GOOD: &str =
    r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [2, 0, 1.5], "time": 1.0 }, { "pos": [4, 1, 1] } ] }"#;

#[test]
fn good_problem_writes_a_trajectory_and_report() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("p.json");
    std::fs::write(&p, GOOD).unwrap();
    let o = dir.path().join("t.json");
    let r = dir.path().join("r.json");
    let (code, err) =
        aerodm(&["optimize", p.to_str().unwrap(), "-o", o.to_str().unwrap(), "--report", r.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let file: TrajectoryFile = serde_json::from_str(&std::fs::read_to_string(&o).unwrap()).unwrap();
    assert!(file.report.passed);
    assert_eq!(file.trajectory.pieces.len(), 2);
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&r).unwrap()).unwrap();
    for key in ["duration", "stages", "max_speed", "thrust_min", "thrust_max", "max_omega_xy", "max_omega_z", "passed"]
    {
        assert!(report.get(key).is_some(), "report has {key}");
    }
    // The output is not replaced unless asked.
    let (code, err) = aerodm(&["optimize", p.to_str().unwrap(), "-o", o.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains("already exists"), "{err}");
    let (code, err) =
        aerodm(&["optimize", p.to_str().unwrap(), "-o", o.to_str().unwrap(), "--overwrite", "--v-max", "3"]);
    assert_eq!(code, 0, "{err}");
    let file: TrajectoryFile = serde_json::from_str(&std::fs::read_to_string(&o).unwrap()).unwrap();
    assert_eq!(file.vehicle.v_max, 3.0);
    assert!(file.report.max_speed <= 3.0 * 1.05);
}

#[test]
fn bad_input_names_the_field_and_exits_nonzero() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&str, &str, &[&str])] = &[
        ("malformed", r#"{ "waypoints": [ { "pos": [0, 0, 1] }, } "#, &["malformed JSON", "line 1"]),
        ("truncated", r#"{ "waypoints": [ { "pos": [0, 0"#, &["truncated JSON"]),
        ("nan", r#"{ "waypoints": [ { "pos": [NaN, 0, 1] }, { "pos": [1, 0, 1] } ] }"#, &["malformed JSON"]),
        (
            "infinite",
            r#"{ "waypoints": [ { "pos": [1e999, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["number out of range"],
        ),
        ("no waypoints", r#"{ "waypoints": [] }"#, &["`waypoints`", "at least two"]),
        ("one waypoint", r#"{ "waypoints": [ { "pos": [0, 0, 1] } ] }"#, &["`waypoints`", "1 waypoint"]),
        (
            "zero time",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1], "time": 0 } ] }"#,
            &["`waypoints[1].time`", "> 0"],
        ),
        (
            "negative time",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1], "time": -2 } ] }"#,
            &["`waypoints[1].time`"],
        ),
        (
            "time on first",
            r#"{ "waypoints": [ { "pos": [0, 0, 1], "time": 1 }, { "pos": [1, 0, 1] } ] }"#,
            &["`waypoints[0].time`"],
        ),
        (
            "missing pos",
            r#"{ "waypoints": [ { "body_z": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["missing field `pos`"],
        ),
        (
            "unknown field",
            r#"{ "waypoints": [ { "pos": [0, 0, 1], "speed": 3 }, { "pos": [1, 0, 1] } ] }"#,
            &["unknown field `speed`"],
        ),
        (
            "zero body z",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1], "body_z": [0, 0, 0] }, { "pos": [2, 0, 1] } ] }"#,
            &["`waypoints[1].body_z`", "nonzero"],
        ),
        (
            "cannot hover",
            r#"{ "vehicle": { "thrust_max": 9.0 }, "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`vehicle.thrust_max`", "hover"],
        ),
        (
            "thrust range inverted",
            r#"{ "vehicle": { "thrust_min": 15, "thrust_max": 12 }, "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`vehicle.thrust_min`"],
        ),
        (
            "negative speed limit",
            r#"{ "vehicle": { "v_max": -1 }, "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`vehicle.v_max`"],
        ),
        (
            "start too fast",
            r#"{ "start": { "vel": [20, 0, 0] }, "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`start.vel`", "v_max"],
        ),
        (
            "start thrust",
            r#"{ "start": { "acc": [0, 0, 30] }, "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`start.acc`", "thrust"],
        ),
        (
            "start key vs acc",
            r#"{ "waypoints": [ { "pos": [0, 0, 1], "body_z": [0, 0, -1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`waypoints[0].body_z`", "start.acc"],
        ),
        (
            "empty polytope",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ], "polytopes": [ { "a": [], "b": [] } ] }"#,
            &["`polytopes[0].a`", "at least one face"],
        ),
        (
            "polytope count",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] }, { "pos": [2, 0, 1] } ], "polytopes": [ { "a": [[1, 0, 0]], "b": [5] } ] }"#,
            &["`polytopes`", "one per piece (2)"],
        ),
        (
            "polytope offsets",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ], "polytopes": [ { "a": [[1, 0, 0], [-1, 0, 0]], "b": [5] } ] }"#,
            &["`polytopes[0].b`", "one offset per face"],
        ),
        (
            "polytope zero normal",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ], "polytopes": [ { "a": [[0, 0, 0]], "b": [5] } ] }"#,
            &["`polytopes[0].a[0]`", "nonzero"],
        ),
        (
            "polytope misses path",
            r#"{ "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ], "polytopes": [ { "a": [[1, 0, 0]], "b": [0.5] } ] }"#,
            &["`polytopes[0]`", "waypoints[1]"],
        ),
        (
            "bad order",
            r#"{ "settings": { "order": 7 }, "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [1, 0, 1] } ] }"#,
            &["`settings.order`"],
        ),
    ];
    for (name, text, needles) in cases {
        let (code, err) = optimize_text(dir.path(), &name.replace(' ', "_"), text);
        assert_ne!(code, 0, "{name}: must fail");
        assert!(err.contains(".json"), "{name}: the error names the file: {err}");
        for n in *needles {
            assert!(err.contains(n), "{name}: error should mention {n:?}: {err}");
        }
    }
    // A vehicle file with a bad field, and a missing problem file.
    let v = dir.path().join("vehicle.json");
    std::fs::write(&v, r#"{ "omega_xy_max": 0 }"#).unwrap();
    let p = dir.path().join("ok.json");
    std::fs::write(&p, GOOD).unwrap();
    let (code, err) =
        aerodm(&["optimize", p.to_str().unwrap(), "-o", "/nonexistent/x.json", "--vehicle", v.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains("vehicle.json") && err.contains("omega_xy_max"), "{err}");
    let (code, err) = aerodm(&["optimize", "/nonexistent/problem.json", "-o", "x.json"]);
    assert_ne!(code, 0);
    assert!(err.contains("/nonexistent/problem.json") && err.contains("cannot read"), "{err}");
}

#[test]
fn unmeetable_problem_is_reported_not_written() {
    // A key attitude flipped upside down within 0.1 s at 1 rad/s body rate cannot be met.
    let dir = tempfile::tempdir().unwrap();
    let text = r#"{ "vehicle": { "omega_xy_max": 1.0 }, "settings": { "max_retries": 1 },
        "waypoints": [ { "pos": [0, 0, 1] }, { "pos": [0.5, 0, 1], "body_z": [0, 0, -1], "time": 0.1, "radius": 0 }, { "pos": [1, 0, 1], "time": 0.1 } ] }"#;
    let (code, err) = optimize_text(dir.path(), "unmeetable", text);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("post-check failed"), "{err}");
    assert!(!dir.path().join("unmeetable.out.json").exists());
}

/// An experiment with nothing to measure is refused with the reason, not reported as 0 of 0.
#[test]
fn the_postprocess_experiment_refuses_a_dataset_without_validation_primitives() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report.md");
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/dataset_sample");
    let (code, err) = aerodm(&["eval", "postprocess", "--data", data, "--per", "2", "-o", out.to_str().unwrap()]);
    assert_ne!(code, 0, "{err}");
    assert!(err.contains("dataset_sample") && err.contains("validation"), "{err}");
    assert!(!out.exists(), "no report written");
}

/// `eval paper` refuses a part it does not know, naming the ones it does, and renders the
/// report from whatever is kept: nothing run yet is said part by part, with its command.
#[test]
fn the_paper_report_names_unknown_parts_and_what_is_not_run_yet() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper");
    let (code, err) = aerodm(&["eval", "paper", "--parts", "target,bogus", "-o", out.to_str().unwrap()]);
    assert_ne!(code, 0, "{err}");
    assert!(err.contains("--parts") && err.contains("\"bogus\"") && err.contains("transition"), "{err}");
    let (code, err) = aerodm(&["eval", "paper", "--report-only", "-o", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let md = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert_eq!(md.matches("*Not run yet*").count(), 7, "{md}");
    for part in ["target", "action", "fidelity", "transition", "collision", "room", "cost"] {
        assert!(md.contains(&format!("--parts {part}")), "{part}: {md}");
    }
    assert!(md.contains("## Against the paper, row by row"), "{md}");
}

/// One part run for real (the room flight, at a small batch): its result, figure and section
/// are written; run again it is kept; a kept result made with other settings is set aside
/// and the part is made again.
#[test]
fn a_paper_part_runs_is_kept_and_is_remade_when_its_settings_change() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper");
    let o = out.to_str().unwrap();
    let routine = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/routines/room5.json");
    let run = || aerodm(&["eval", "paper", "--parts", "room", "--room-batch", "4", "--room-routine", routine, "-o", o]);
    let (code, err) = run();
    assert_eq!(code, 0, "{err}");
    let md = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert!(md.contains("## 6. The real-flight experiment's analogue"), "{md}");
    assert!(md.contains("*What it shows.*") && md.contains("| speed |"), "{md}");
    assert_eq!(md.matches("*Not run yet*").count(), 6, "the room part done, and Table I's runs absent: {md}");
    assert!(out.join("room_flight.png").exists());
    let kept = std::fs::read_to_string(out.join("room.json")).unwrap();
    let (code, err) = run();
    assert_eq!(code, 0, "{err}");
    assert_eq!(std::fs::read_to_string(out.join("room.json")).unwrap(), kept, "kept, not remade");
    let mut v: serde_json::Value = serde_json::from_str(&kept).unwrap();
    v["meta"]["protocol"] = serde_json::Value::String("made otherwise".into());
    std::fs::write(out.join("room.json"), v.to_string()).unwrap();
    let (code, err) = run();
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("set aside"), "{err}");
    assert!(out.join("room.old.json").exists());
    let remade: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("room.json")).unwrap()).unwrap();
    assert_ne!(remade["meta"]["protocol"], "made otherwise");
}
