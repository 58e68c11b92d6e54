//! Inputs no one meant to give: contradictory flags, absurd numbers, sizes that would ask for
//! terabytes, two outputs in one file — each refused with a message that names the flag or the
//! field, a non-zero exit and no panic (issue 40's first sweep, each case as found).

use std::path::{Path, PathBuf};
use std::process::Command;

fn aerodm(args: &[&str]) -> (i32, String) {
    let (code, _, stderr) = crate::common::aerodm(args);
    (code, stderr)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A short flight optimized from a three-waypoint problem.
fn trajectory(dir: &Path) -> PathBuf {
    let p = dir.join("p.json");
    std::fs::write(&p, r#"{ "waypoints": [ { "pos": [1, 0, 1] }, { "pos": [3, 0, 1.5] }, { "pos": [5, 1, 1] } ] }"#)
        .unwrap();
    let t = dir.join("t.json");
    let (code, err) = aerodm(&["optimize", s(&p), "-o", s(&t)]);
    assert_eq!(code, 0, "{err}");
    t
}

#[test]
fn contradictory_vehicle_flags_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let routine = root().join("tests/data/routines/room3.json");
    let out = dir.path().join("o.json");
    let flags = ["--thrust-min", "30", "--thrust-max", "2"];
    let frames = dir.path().join("frames.json");
    let room = root().join("scenes/room.json");
    for args in
        [vec!["plan", s(&routine), "-o", s(&out)], vec!["postprocess", s(&frames), "--scene", s(&room), "-o", s(&out)]]
    {
        let (code, err) = aerodm(&[&args[..], &flags[..]].concat());
        assert_ne!(code, 0, "{args:?}");
        assert!(err.contains("--thrust-min 30") && err.contains("thrust_min") && err.contains("thrust_max"), "{err}");
    }
    assert!(!out.exists());
}

#[test]
fn a_trajectory_of_huge_numbers_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let t = trajectory(dir.path());
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    fn huge(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Number(_) => *v = serde_json::json!(1e308),
            serde_json::Value::Array(a) => a.iter_mut().for_each(huge),
            serde_json::Value::Object(o) => o.values_mut().for_each(huge),
            _ => {}
        }
    }
    huge(&mut v["trajectory"]);
    let bad = dir.path().join("huge.json");
    std::fs::write(&bad, serde_json::to_string(&v).unwrap()).unwrap();
    let room = root().join("scenes/room.json");
    let sim = dir.path().join("sim.json");
    let csv = dir.path().join("x.csv");
    for args in [
        vec!["scene", "check", s(&room), s(&bad)],
        vec!["simulate", s(&bad), "-o", s(&sim)],
        vec!["export", s(&bad), "--format", "csv", "-o", s(&csv)],
    ] {
        let (code, err) = aerodm(&args);
        assert_ne!(code, 0, "{args:?}");
        assert!(err.contains("huge.json") && err.contains("trajectory.pieces[0].duration"), "{args:?}: {err}");
    }
}

#[test]
fn a_check_step_that_would_ask_for_terabytes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let t = trajectory(dir.path());
    let room = root().join("scenes/room.json");
    let (code, err) = aerodm(&["scene", "check", s(&room), s(&t), "--dt", "1e-9"]);
    assert_ne!(code, 0);
    assert!(err.contains("--dt") && err.contains("the most is 1e7"), "{err}");
    // At a sane step it checks (exit 3: this flight clips a gate post of the room).
    let (code, err) = aerodm(&["scene", "check", s(&room), s(&t), "--dt", "0.01"]);
    assert!(code == 0 || code == 3, "{err}");
}

#[test]
fn a_batch_beyond_the_sampler_limit_is_refused_before_sampling() {
    let dir = tempfile::tempdir().unwrap();
    let routine = root().join("tests/data/routines/room3.json");
    let out = dir.path().join("f.json");
    for (flag, value, expected) in
        [("--batch", "10000000", "expected 1 to 4096 samples"), ("--retries", "100", "at most 8 retries")]
    {
        let (code, err) = aerodm(&["generate", s(&routine), "-o", s(&out), flag, value]);
        assert_ne!(code, 0);
        assert!(err.contains(expected), "{flag}: {err}");
    }
    assert!(!out.exists());
}

#[test]
fn two_outputs_naming_one_file_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let routine = root().join("tests/data/routines/room3.json");
    let out = dir.path().join("x.json");
    let same = dir.path().join(".").join("x.json");
    let (code, err) = aerodm(&["plan", s(&routine), "-o", s(&out), "--report", s(&same)]);
    assert_ne!(code, 0);
    assert!(err.contains("--output and --report both name"), "{err}");
    assert!(!out.exists());
}

#[test]
fn frames_of_a_routine_that_names_its_venue_by_path_post_process_in_it() {
    let dir = tempfile::tempdir().unwrap();
    let room = root().join("scenes/room.json");
    let routine = dir.path().join("r.json");
    let text = serde_json::json!({
        "format": "aerodm.routine", "version": 1, "scene": room.to_str().unwrap(),
        "start": { "pos": [1.0, 0.0, 1.2], "yaw": 0.0 },
        "primitives": [ { "target": [6.0, 0.3, 1.0], "maneuver": "power_loop" } ]
    });
    std::fs::write(&routine, text.to_string()).unwrap();
    let (frames, planned, post) = (dir.path().join("f.json"), dir.path().join("p.json"), dir.path().join("q.json"));
    let (code, err) = aerodm(&["plan", s(&routine), "-o", s(&planned), "--frames", s(&frames)]);
    assert_eq!(code, 0, "{err}");
    let f: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&frames).unwrap()).unwrap();
    assert_eq!(f["scene"], "room", "the frames name the venue, not the path");
    let (code, err) = aerodm(&["postprocess", s(&frames), "--scene", s(&room), "-o", s(&post)]);
    assert_eq!(code, 0, "{err}");
    // Another venue is still refused.
    let (code, err) = aerodm(&[
        "postprocess",
        s(&frames),
        "--scene",
        s(&root().join("scenes/factory.json")),
        "-o",
        s(&dir.path().join("w.json")),
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("made for the venue \"room\""), "{err}");
}

#[test]
fn a_few_bytes_do_not_ask_for_gigabytes() {
    let dir = tempfile::tempdir().unwrap();
    // A venue 10 km wide: at the field's resolution, 10¹² nodes.
    let mut scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("scenes/room.json")).unwrap()).unwrap();
    scene["bounds"] = serde_json::json!({ "min": [-5000.0, -5000.0, 0.0], "max": [5000.0, 5000.0, 100.0] });
    scene.as_object_mut().unwrap().remove("render_mesh");
    let big = dir.path().join("big.json");
    std::fs::write(&big, scene.to_string()).unwrap();
    let (code, err) = aerodm(&["scene", "info", s(&big)]);
    assert_ne!(code, 0);
    assert!(err.contains("`resolution`") && err.contains("the most is 1073741824 nodes"), "{err}");
    // A routine of 10⁵ primitives.
    let routine = dir.path().join("long.json");
    let prims: Vec<_> = (0..100_000)
        .map(|i| serde_json::json!({ "target": [1.0 + (i % 8) as f64, 0.0, 1.2], "maneuver": "any" }))
        .collect();
    let text = serde_json::json!({
        "format": "aerodm.routine", "version": 1, "scene": "room",
        "start": { "pos": [1.0, 0.0, 1.2], "yaw": 0.0 }, "primitives": prims
    });
    std::fs::write(&routine, text.to_string()).unwrap();
    let (code, err) = aerodm(&["plan", s(&routine), "-o", s(&dir.path().join("o.json"))]);
    assert_ne!(code, 0);
    assert!(err.contains("long.json") && err.contains("`primitives`") && err.contains("at most 1000"), "{err}");
}

#[test]
fn a_torn_distance_field_cache_is_set_aside_and_rebuilt() {
    let cache = tempfile::tempdir().unwrap();
    let room = root().join("scenes/room.json");
    let info = || {
        let out = Command::new(env!("CARGO_BIN_EXE_aerodm"))
            .args(["scene", "info", s(&room), "--resolution", "0.25"])
            .env("XDG_CACHE_HOME", cache.path())
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        (out.status.code(), v["sdf_cached"].clone(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, cached, err) = info();
    assert_eq!(code, Some(0), "{err}");
    let files: Vec<_> =
        std::fs::read_dir(cache.path().join("aerodm/sdf")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?} ({cached})");
    // Torn as a crash mid-write of another tool would leave it.
    let bytes = std::fs::read(&files[0]).unwrap();
    std::fs::write(&files[0], &bytes[..bytes.len() / 3]).unwrap();
    let (code, _, err) = info();
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("note:") && err.contains("set aside"), "{err}");
    let (code, _, err) = info();
    assert_eq!(code, Some(0), "{err}");
    assert!(!err.contains("set aside"), "{err}");
    assert_eq!(std::fs::read(&files[0]).unwrap(), bytes, "rebuilt as it was");
}
