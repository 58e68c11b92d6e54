//! Several drones in one show: planned, checked and exported as a user does it (`aerodm show`),
//! the exports read back by the consumer checks, a copy that meets the venue flagged, drones
//! too close reported, and a routine file opened as a one-drone show unchanged.

use std::path::{Path, PathBuf};
use std::process::Command;

use aerodm::maneuver::Library;
use aerodm::routine::{IssueKind, Routine};
use aerodm::show::plan::{Proposer, plan_show};
use aerodm::show::{Colour, Copy, Drone, Show};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn aerodm(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_aerodm"))
        .args(args)
        .env("XDG_CACHE_HOME", std::env::temp_dir().join("aerodm-test-cache"))
        .output()
        .expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_three_drone_factory_show_is_checked_exported_and_read_back_by_its_consumers() {
    let show_path = root().join("assets/shows/factory3.json");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("export");
    let (code, stdout, stderr) =
        aerodm(&["show", "export", show_path.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(stdout.contains("show passed every check"), "{stdout}");
    for name in ["lead", "mirror", "wing"] {
        assert!(stdout.contains(&format!("{name}: passed")), "{stdout}");
    }
    // The consumers' reading of every drone: its trajectory in the archive over the whole show,
    // its light program's colour, its full-state and Crazyflie CSVs.
    let show = Show::load(&show_path, &Library::builtin().unwrap()).unwrap();
    let mut check = Command::new("python3");
    check.arg(root().join("tests/consumers/check_exports.py")).arg("--show").arg(out.join("show.skyc"));
    for d in &show.drones {
        for ext in ["traj.json", "csv", "cf.csv"] {
            check.arg(out.join(format!("{}.{ext}", d.name)));
        }
        check.arg(d.colour.hex());
    }
    let res = check.output().unwrap();
    let text = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{text}{}", String::from_utf8_lossy(&res.stderr));
    assert!(text.contains("3 drones with their light programs") && text.contains("consumers: 9 passed"), "{text}");
    // Exported again without --overwrite: refused before anything is planned over.
    let (code, _, stderr) = aerodm(&["show", "export", show_path.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(stderr.contains("exists"), "{stderr}");
}

/// A leader flying one power loop in the factory, as a one-drone show.
fn one_loop() -> Show {
    let r: Routine = serde_json::from_value(serde_json::json!({
        "format": "aerodm.routine", "version": 1, "scene": "factory",
        "start": { "pos": [2.0, 6.5, 1.5], "yaw": 0.0 },
        "primitives": [ { "target": [7.0, 6.5, 1.5], "maneuver": "power_loop" } ]
    }))
    .unwrap();
    Show::from_routine(r)
}

fn copy(name: &str, c: Copy) -> Drone {
    Drone { name: name.into(), colour: Colour::palette(1), routine: None, copy: Some(c) }
}

#[test]
fn a_copy_that_would_meet_the_venue_is_flagged_not_shifted() {
    let lib = Library::builtin().unwrap();
    let world = aerodm::world::World::load(&root().join("scenes/factory.json")).unwrap();
    // The nearest offset that puts the copy's target well inside an obstacle.
    let target = nalgebra::Vector3::new(7.0, 6.5, 1.5);
    let offset = (0..=40)
        .flat_map(|i| (0..=40).map(move |j| nalgebra::Vector3::new(0.5 * (i - 20) as f64, 0.5 * (j - 20) as f64, 0.0)))
        .filter(|o| world.signed_distance(&(target + o)) < -0.2)
        .min_by(|a, b| a.norm().total_cmp(&b.norm()))
        .expect("an obstacle near the loop");
    let mut show = one_loop();
    show.drones.push(copy("wing", Copy { of: "drone 1".into(), offset: offset.into(), mirror: None, delay: 2.0 }));
    show.validate(Path::new("show.json"), &lib).unwrap();
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let plan = plan_show(
        &show,
        &lib,
        &world,
        &aerodm::flight::Quadrotor::default(),
        &Default::default(),
        Proposer::Layouts,
        &cancel,
        &|_, _| {},
    );
    assert!(plan.drones[0].passed(), "{:?}", plan.drones[0].problems());
    let wing = &plan.drones[1];
    assert!(!wing.passed(), "the copy flies into an obstacle and passes");
    assert!(!plan.passed());
    assert!(
        wing.unreachable.iter().any(|i| i.primitive == Some(0) && matches!(i.kind, IssueKind::InObstacle { .. })),
        "{:?}",
        wing.unreachable
    );
    assert!(wing.problems().iter().any(|p| p.contains("inside an obstacle")), "{:?}", wing.problems());
    // Planned in its own place, not the leader's flight shifted: where it has a flight, that
    // flight keeps clear of the venue (it is re-planned around the obstacle) and ends near its
    // own target, not at the leader's target moved by the offset through the obstacle.
    if let Ok(r) = &wing.result {
        assert!(r.report.whole.min_clearance >= world.scene.drone_radius - 1e-6, "{}", r.report.whole.min_clearance);
        let leader = plan.drones[0].trajectory().unwrap();
        let shifted_min = (0..=200)
            .map(|k| world.signed_distance(&(leader.eval(leader.duration() * k as f64 / 200.0, 0) + offset)))
            .fold(f64::INFINITY, f64::min);
        assert!(shifted_min < 0.0, "the leader's flight shifted would be inside the obstacle: {shifted_min}");
    }
}

#[test]
fn drones_too_close_fail_the_check_with_the_pair_time_and_place() {
    let dir = tempfile::tempdir().unwrap();
    let mut show = one_loop();
    // An echo half a second behind in the same place: the loop brings them together.
    show.drones.push(copy("echo", Copy { of: "drone 1".into(), offset: [0.0; 3], mirror: None, delay: 0.5 }));
    let path = dir.path().join("close.json");
    std::fs::write(&path, serde_json::to_string_pretty(&show).unwrap()).unwrap();
    let report = dir.path().join("report.json");
    let (code, stdout, stderr) =
        aerodm(&["show", "check", path.to_str().unwrap(), "--report", report.to_str().unwrap()]);
    assert_eq!(code, 2, "{stdout}\n{stderr}");
    assert!(stdout.contains("TOO CLOSE drone 1 and echo"), "{stdout}");
    assert!(stdout.contains("drone 1: passed") && stdout.contains("echo: passed"), "{stdout}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["passed"], false);
    let v = &r["separation"]["violations"][0];
    assert!(v["closest"]["distance"].as_f64().unwrap() < r["separation"]["limit"].as_f64().unwrap());
    assert!(v["from"].as_f64().unwrap() <= v["closest"]["t"].as_f64().unwrap());
    assert_eq!(v["closest"]["place"].as_array().unwrap().len(), 3);
}

#[test]
fn a_routine_file_opens_as_a_one_drone_show_unchanged() {
    let lib = Library::builtin().unwrap();
    for name in ["factory5", "forest10", "room5"] {
        let path = root().join(format!("assets/routines/{name}.json"));
        let routine = Routine::load(&path, &lib).unwrap();
        let show = Show::load(&path, &lib).unwrap();
        assert_eq!(show.drones.len(), 1);
        assert_eq!(show.as_routine().as_ref(), Some(&routine), "{name}");
        let mut flown = show.routine(0).unwrap();
        flown.name = routine.name.clone();
        assert_eq!(flown, Routine { export: None, ..routine.clone() });
    }
    // And `aerodm show check` takes one.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("one.json");
    std::fs::write(&path, serde_json::to_string(&one_loop().as_routine().unwrap()).unwrap()).unwrap();
    let (code, stdout, stderr) = aerodm(&["show", "check", path.to_str().unwrap()]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(stdout.contains("separation: one drone") && stdout.contains("show passed"), "{stdout}");
}
