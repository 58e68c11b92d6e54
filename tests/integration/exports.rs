//! Exports loaded by consumer-side code that shares nothing with aerodm
//! (`tests/consumers/check_exports.py`, Python standard library), and bad input.

use std::path::Path;
use std::process::Command;

use aerodm::bench::{EXAMPLE_PROBLEMS, example_problem};
use aerodm::export::{Format, Options, export};
use aerodm::optim::{TrajectoryFile, solve};

fn aerodm(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_aerodm")).args(args).output().expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "no panic: {stderr}");
    (out.status.code().unwrap_or(-1), stderr)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `tests/consumers/check_exports.py` on a trajectory and its full-state CSV, Crazyflie CSV and
/// .skyc (`outs`, in that order): all three pass.
fn consumers_pass(what: &str, traj: &Path, outs: &[std::path::PathBuf]) {
    let py = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/consumers/check_exports.py"))
        .args([s(traj), s(&outs[0]), s(&outs[1]), s(&outs[2])])
        .output()
        .expect("python3 is installed (.ci/run installs it)");
    let stdout = String::from_utf8_lossy(&py.stdout);
    assert!(py.status.success(), "{what}: consumer checks failed:\n{stdout}\n{}", String::from_utf8_lossy(&py.stderr));
    assert!(stdout.contains("consumers: 3 passed, 0 failed"), "{what}: {stdout}");
}

fn solved(name: &str) -> TrajectoryFile {
    let problem = example_problem(name).unwrap();
    let sol = solve(&problem).unwrap();
    assert!(sol.report.passed, "{name}");
    TrajectoryFile::new(problem.vehicle, sol.trajectory, sol.report).with_problem(problem)
}

#[test]
fn every_export_of_every_example_loads_in_the_consumer_checks() {
    let dir = tempfile::tempdir().unwrap();
    for (name, _) in EXAMPLE_PROBLEMS {
        let traj = dir.path().join(format!("{name}.json"));
        aerodm::io::write_json(&traj, &solved(name), true).unwrap();
        let mut outs = Vec::new();
        for (format, ext) in [("csv", "csv"), ("crazyflie", "cf.csv"), ("skyc", "skyc"), ("json", "export.json")] {
            let out = dir.path().join(format!("{name}.{ext}"));
            let (code, err) = aerodm(&["export", s(&traj), "--format", format, "-o", s(&out)]);
            assert_eq!(code, 0, "{name} {format}: {err}");
            outs.push(out);
        }
        // The aerodm JSON export reads back as the same trajectory file.
        let back: TrajectoryFile = aerodm::io::read_json(&outs[3]).unwrap();
        let orig: TrajectoryFile = aerodm::io::read_json(&traj).unwrap();
        assert_eq!(back, orig);
        assert!(back.problem.is_some(), "the source problem travels with the trajectory");
        consumers_pass(name, &traj, &outs);
    }
}

/// The full-state CSV as common readers take it: its first line the header, rows on a fixed
/// grid, the sidecar saying how the flight ends — a hover held to the grid, or moving (a
/// trajectory cut before its last pieces) with the rows stopping before the end.
#[test]
fn the_state_csv_reads_with_its_header_first_on_a_fixed_grid_and_says_how_it_ends() {
    let dir = tempfile::tempdir().unwrap();
    let rest = solved("split_s");
    let mut moving = rest.clone();
    let n = moving.trajectory.pieces.len();
    moving.trajectory.pieces.truncate(n - 2);
    moving.trajectory.yaw.truncate(n - 1);
    for (name, file, hover) in [("rest", &rest, true), ("moving", &moving, false)] {
        let out = dir.path().join(format!("{name}.csv"));
        let summary =
            export(file, name, Format::Csv, &out, &Options { rate_hz: 30.0, ..Options::default() }, false).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        assert!(text.starts_with("t,p_x,p_y,p_z,"), "{name}: the header is the first line");
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join(format!("{name}.meta.json"))).unwrap())
                .unwrap();
        assert_eq!(meta["ends"] == "hover", hover, "{name}: {}", meta["ends"]);
        assert_eq!(meta["rows"].as_u64().unwrap() as usize, text.lines().count() - 1);
        assert_eq!(summary.notes.is_empty(), hover, "{name}: {:?}", summary.notes);
        let traj = dir.path().join(format!("{name}.json"));
        aerodm::io::write_json(&traj, file, true).unwrap();
        let cf = dir.path().join(format!("{name}.cf.csv"));
        let skyc = dir.path().join(format!("{name}.skyc"));
        for (format, path) in [(Format::Crazyflie, &cf), (Format::Skyc, &skyc)] {
            let summary = export(file, name, format, path, &Options::default(), false).unwrap();
            let says = summary.notes.iter().any(|n| n.contains("ends moving"));
            assert_eq!(says, !hover, "{name} {format:?}: {:?}", summary.notes);
        }
        let py = Command::new("python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/consumers/check_exports.py"))
            .args([s(&traj), s(&out), s(&cf), s(&skyc)])
            .output()
            .unwrap();
        assert!(py.status.success(), "{name}: {}", String::from_utf8_lossy(&py.stdout));
        // The sidecar is not replaced without --overwrite either (the CSV itself gone).
        std::fs::remove_file(&out).unwrap();
        let again = export(file, name, Format::Csv, &out, &Options::default(), false).unwrap_err().to_string();
        assert!(again.contains(&format!("{name}.meta.json")), "{again}");
        assert!(!out.exists());
    }
}

#[test]
fn skyc_fit_error_is_reported_and_within_tolerance() {
    let file = solved("barrel_roll");
    let dir = tempfile::tempdir().unwrap();
    for tol in [1e-2, 1e-3, 1e-4] {
        let out = dir.path().join(format!("{tol}.skyc"));
        let summary =
            export(&file, "test", Format::Skyc, &out, &Options { tolerance: tol, ..Options::default() }, false)
                .unwrap();
        assert!(summary.max_error <= tol, "{tol}: {}", summary.max_error);
        // Independent check of the fit: sample the trajectory against the segments.
        let (segs, worst) = aerodm::export::skyc::fit(&file, tol);
        assert!((worst - summary.max_error).abs() < 1e-15);
        for k in 0..=2000 {
            let t = file.trajectory.duration() * k as f64 / 2000.0;
            let seg = segs.iter().find(|s| t <= s.t1 + 1e-12).unwrap();
            assert!((seg.eval(t) - file.trajectory.eval(t, 0)).norm() <= 1.01 * tol, "t={t}");
        }
    }
}

#[test]
fn bad_input_is_refused_and_leaves_the_previous_file_intact() {
    let dir = tempfile::tempdir().unwrap();
    let file = solved("power_loop");
    let traj = dir.path().join("t.json");
    aerodm::io::write_json(&traj, &file, true).unwrap();
    let out = dir.path().join("out.csv");
    std::fs::write(&out, "previous").unwrap();
    // An existing file without --overwrite.
    let (code, err) = aerodm(&["export", s(&traj), "--format", "csv", "-o", s(&out)]);
    assert_ne!(code, 0);
    assert!(err.contains("already exists"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
    // A file from another version.
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&traj).unwrap()).unwrap();
    v["version"] = serde_json::json!(2);
    let other = dir.path().join("v2.json");
    std::fs::write(&other, v.to_string()).unwrap();
    let (code, err) = aerodm(&["export", s(&other), "--format", "csv", "-o", s(&out), "--overwrite"]);
    assert_ne!(code, 0);
    assert!(err.contains("v2.json") && err.contains("`version`"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
    // A NaN coefficient: not valid JSON, and refused in memory too.
    let text = std::fs::read_to_string(&traj).unwrap();
    let first_coeff = text.find("\"coeffs\"").unwrap();
    let open = first_coeff + text[first_coeff..].find("[\n").unwrap() + 1;
    let num_start = open + text[open..].find(|c: char| c == '-' || c.is_ascii_digit()).unwrap();
    let num_end = num_start + text[num_start..].find([',', '\n']).unwrap();
    let nan = format!("{}NaN{}", &text[..num_start], &text[num_end..]);
    let bad = dir.path().join("nan.json");
    std::fs::write(&bad, nan).unwrap();
    let (code, err) = aerodm(&["export", s(&bad), "--format", "crazyflie", "-o", s(&out), "--overwrite"]);
    assert_ne!(code, 0);
    assert!(err.contains("nan.json") && err.contains("malformed JSON"), "{err}");
    let mut f2 = file.clone();
    f2.trajectory.pieces[1].coeffs[2].y = f64::NAN;
    let e = export(&f2, "mem", Format::Crazyflie, &out, &Options::default(), true).unwrap_err().to_string();
    assert!(e.contains("`trajectory.pieces[1].coeffs[2]`"), "{e}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
    // An unwritable path.
    let (code, err) = aerodm(&["export", s(&traj), "--format", "skyc", "-o", "/nonexistent/dir/show.skyc"]);
    assert_ne!(code, 0);
    assert!(err.contains("/nonexistent/dir/show.skyc") && err.contains("cannot write"), "{err}");
    // Options out of range.
    let (code, err) = aerodm(&["export", s(&traj), "--format", "csv", "-o", s(&out), "--overwrite", "--rate", "0"]);
    assert_ne!(code, 0);
    assert!(err.contains("--rate"), "{err}");
    let (code, err) = aerodm(&["export", s(&traj), "--format", "mp4", "-o", s(&out)]);
    assert_ne!(code, 0);
    // clap names the option, the value and every accepted one.
    assert!(err.contains("'mp4'") && err.contains("--format") && err.contains("csv, crazyflie, skyc, json"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
}

/// The export gate: a trajectory that breaks a limit of the vehicle its file names is not
/// written (exit 2, what fails and when on stderr, an existing file untouched) unless
/// `--force`; one that passes is written without a word about the gate failing.
#[test]
fn the_export_gate_refuses_what_fails_unless_forced_and_says_what_and_when() {
    let dir = tempfile::tempdir().unwrap();
    let mut file = solved("power_loop");
    let top = file.report.max_speed;
    file.vehicle.v_max = top / 2.0;
    let traj = dir.path().join("slow.json");
    aerodm::io::write_json(&traj, &file, true).unwrap();
    let out = dir.path().join("show.skyc");
    std::fs::write(&out, "previous").unwrap();
    let (code, err) = aerodm(&["export", s(&traj), "--format", "skyc", "-o", s(&out), "--overwrite"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("GATE speed") && err.contains("at t = ") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
    let (code, err) = aerodm(&["export", s(&traj), "--format", "skyc", "-o", s(&out), "--overwrite", "--force"]);
    assert_eq!(code, 0, "{err}");
    assert!(std::fs::read(&out).unwrap().starts_with(b"PK"), "a .skyc (zip) archive");
    // The same trajectory for the vehicle it was made for passes.
    file.vehicle.v_max = top * 2.0;
    aerodm::io::write_json(&traj, &file, true).unwrap();
    let (code, err) = aerodm(&["export", s(&traj), "--format", "skyc", "-o", s(&out), "--overwrite"]);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("GATE") && err.contains("simulated flight"), "{err}");
}

/// The gate's simulated flight: a vehicle whose motors lag far behind (0.3 s) cannot track an
/// aerobatic trajectory, and the gate says so with the attitude error and its time; the
/// default simulation tracks every example within the gate's 10° and 0.10 m.
#[test]
fn the_export_gate_flies_the_trajectory_in_the_simulator() {
    use aerodm::export::gate::{TRACK_ATTITUDE_DEG, TRACK_POSITION_M, check};
    use aerodm::sim::SimSettings;
    for (name, _) in EXAMPLE_PROBLEMS {
        let file = solved(name);
        let g = check(&file, &SimSettings::default());
        assert!(g.passed(), "{name}: {}", g.describe());
        let r = g.flight.as_ref().unwrap();
        assert!(r.max_att_error_deg < TRACK_ATTITUDE_DEG && r.max_pos_error < TRACK_POSITION_M);
        assert!(g.with_problem, "the file's own problem is checked");
    }
    let file = solved("power_loop");
    let laggy = SimSettings { motor_tau: 0.3, ..SimSettings::default() };
    let g = check(&file, &laggy);
    assert!(!g.passed());
    let f = g.failures.iter().find(|f| f.what.starts_with("simulated")).expect("a tracking failure");
    let r = g.flight.as_ref();
    assert!(r.is_none() || f.value > f.limit, "{f:?}");
    assert!(f.t >= 0.0 && f.t <= file.trajectory.duration());
}

/// `aerodm export ROUTINE` plans the routine as `aerodm plan` does and exports it: the same
/// bytes as the two commands one after the other.
#[test]
fn the_one_step_export_of_a_routine_equals_plan_then_export() {
    let dir = tempfile::tempdir().unwrap();
    let routine = dir.path().join("hop.json");
    std::fs::write(
        &routine,
        serde_json::json!({
            "format": "aerodm.routine", "version": 1, "name": "one loop", "scene": "room",
            "start": { "pos": [1.0, 0.0, 1.2], "yaw": 0.0, "delay": 0.5 },
            "primitives": [ { "target": [6.0, 0.3, 1.2], "maneuver": "power_loop", "hold": 1.5 } ],
            "seed": 3
        })
        .to_string(),
    )
    .unwrap();
    let traj = dir.path().join("hop.traj.json");
    let (code, err) = aerodm(&["plan", s(&routine), "-o", s(&traj)]);
    assert_eq!(code, 0, "{err}");
    for (format, ext) in [("csv", "csv"), ("crazyflie", "cf.csv"), ("skyc", "skyc"), ("json", "json")] {
        let (a, b) = (dir.path().join(format!("a.{ext}")), dir.path().join(format!("b.{ext}")));
        let (code, err) = aerodm(&["export", s(&traj), "--format", format, "-o", s(&a)]);
        assert_eq!(code, 0, "{format}: {err}");
        let (code, err) = aerodm(&["export", s(&routine), "--format", format, "-o", s(&b)]);
        assert_eq!(code, 0, "{format}: {err}");
        if format == "json" {
            // The report records the optimizer's wall times, which differ between any two runs.
            let (a, b): (serde_json::Value, serde_json::Value) =
                (aerodm::io::read_json(&a).unwrap(), aerodm::io::read_json(&b).unwrap());
            assert_eq!(without_timings(a), without_timings(b), "json: the one-step export differs");
        } else {
            assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "{format}: the one-step export differs");
        }
    }
    // Not a trajectory nor a routine: the field and both accepted values are named.
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/room.json");
    let (code, err) = aerodm(&["export", scene, "--format", "csv", "-o", s(&dir.path().join("x.csv"))]);
    assert_ne!(code, 0);
    assert!(err.contains("`format`") && err.contains("aerodm.routine") && err.contains("aerodm.scene"), "{err}");
}

/// A JSON value without its wall-time fields (`seconds`, `*_seconds`).
fn without_timings(v: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Object(m) => Value::Object(
            m.into_iter()
                .filter(|(k, _)| !(k == "seconds" || k.ends_with("_seconds")))
                .map(|(k, v)| (k, without_timings(v)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.into_iter().map(without_timings).collect()),
        other => other,
    }
}

/// A routine's start delay and a hold between its primitives are part of the flight: exact
/// constant pieces of their length in the trajectory (at the start, and at the held target,
/// where the layouts stop), and in every export — the full-state CSV still with zero velocity
/// for their whole length, the Crazyflie and Skybrush files matching that trajectory as their
/// consumers read them.
#[test]
fn a_hold_and_a_start_delay_are_in_every_export_as_an_exact_hover() {
    let dir = tempfile::tempdir().unwrap();
    let routine = dir.path().join("held.json");
    let (delay, hold) = (1.5, 2.0);
    std::fs::write(
        &routine,
        serde_json::json!({
            "format": "aerodm.routine", "version": 1, "name": "loop, hold, on", "scene": "room",
            "start": { "pos": [1.0, 0.0, 1.2], "yaw": 0.0, "delay": delay },
            "primitives": [
                { "target": [6.0, 0.3, 1.2], "maneuver": "power_loop", "hold": hold },
                { "target": [10.0, -0.6, 2.7], "maneuver": "any" }
            ]
        })
        .to_string(),
    )
    .unwrap();
    let traj = dir.path().join("held.traj.json");
    let report = dir.path().join("held.report.json");
    let (code, err) = aerodm(&["plan", s(&routine), "-o", s(&traj), "--report", s(&report)]);
    assert_eq!(code, 0, "{err}");
    let file: TrajectoryFile = aerodm::io::read_json(&traj).unwrap();
    let t = &file.trajectory;
    // The hovers: constant pieces of exactly their length, at the start and at the target.
    let still: Vec<(f64, f64, nalgebra::Vector3<f64>)> = {
        let mut at = 0.0;
        let mut out = Vec::new();
        for p in &t.pieces {
            if p.coeffs.iter().skip(1).all(|c| c.norm() == 0.0) {
                out.push((at, p.duration, p.coeffs[0]));
            }
            at += p.duration;
        }
        out
    };
    assert_eq!(still.len(), 2, "two constant pieces: {still:?}");
    assert_eq!((still[0].0, still[0].1), (0.0, delay));
    assert!((still[0].2 - nalgebra::Vector3::new(1.0, 0.0, 1.2)).norm() < 1e-12);
    let (h0, h_len, h_pos) = still[1];
    assert_eq!(h_len, hold);
    assert!((h_pos - nalgebra::Vector3::new(6.0, 0.3, 1.2)).norm() < 0.06, "the layouts stop at the target: {h_pos}");
    // Continuous into and out of the hold: at rest at both of its ends.
    for tt in [h0, h0 + hold] {
        for d in 1..=3 {
            assert!(t.eval(tt - 1e-9, d).norm() < 1e-5 && t.eval(tt + 1e-9, d).norm() < 1e-5, "d{d} at {tt}");
        }
        assert!((t.eval(tt - 1e-9, 0) - h_pos).norm() < 1e-6 && (t.eval(tt + 1e-9, 0) - h_pos).norm() < 1e-6);
    }
    assert!(file.report.passed, "{:?}", file.report.violations);
    // The report's per-primitive times (the timeline's): the delay and the hold are the first
    // primitive's, the second starts when the hold ends.
    let report: serde_json::Value = aerodm::io::read_json(&report).unwrap();
    let span = |i: usize| -> [f64; 2] { serde_json::from_value(report["primitives"][i]["t"].clone()).unwrap() };
    let dt = 0.011;
    assert!(span(0)[0] == 0.0 && (span(0)[1] - (h0 + hold)).abs() < dt, "{:?} {h0}", span(0));
    assert!((span(1)[0] - (h0 + hold)).abs() < dt, "{:?}", span(1));
    let mut outs = Vec::new();
    for (format, ext) in [("csv", "csv"), ("crazyflie", "cf.csv"), ("skyc", "skyc")] {
        let out = dir.path().join(format!("held.{ext}"));
        let (code, err) = aerodm(&["export", s(&traj), "--format", format, "-o", s(&out)]);
        assert_eq!(code, 0, "{format}: {err}");
        outs.push(out);
    }
    // Every row of the full-state CSV in a hover: the same position, zero velocity.
    let text = std::fs::read_to_string(&outs[0]).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (ct, cp, cv) = (col("t"), col("p_x"), col("v_x"));
    let mut in_hold = [0usize; 2];
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        for (j, (a, len, pos)) in still.iter().enumerate() {
            if v[ct] >= *a && v[ct] <= a + len {
                in_hold[j] += 1;
                let p = nalgebra::Vector3::new(v[cp], v[cp + 1], v[cp + 2]);
                assert!((p - pos).norm() < 1e-8, "t = {}: {p} in the hover at {pos}", v[ct]);
                assert!((0..3).all(|k| v[cv + k] == 0.0), "t = {}: moving in the hover", v[ct]);
            }
        }
    }
    assert!(in_hold[0] >= 150 && in_hold[1] >= 200, "rows in the hovers: {in_hold:?}");
    consumers_pass("held", &traj, &outs);
}

/// A flight whose Crazyflie heading turns 6 rad within 38 ms beside an inversion (the mirrored
/// drone of `assets/shows/factory3.json` as the shipped model planned it in the editor): its
/// Crazyflie CSV splits that row finely enough that the consumer checks find the yaw rate
/// within tolerance wherever the convention is regular (with rows of at least 20 ms it missed
/// by 6 rad/s at t = 7.85 s).
#[test]
fn a_heading_that_spins_beside_an_inversion_still_exports_within_the_crazyflie_tolerances() {
    let dir = tempfile::tempdir().unwrap();
    let traj = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/flights/factory3_mirror_model.traj.json");
    let mut outs = Vec::new();
    for (format, ext) in [("csv", "csv"), ("crazyflie", "cf.csv"), ("skyc", "skyc")] {
        let out = dir.path().join(format!("mirror.{ext}"));
        let (code, err) = aerodm(&["export", s(&traj), "--format", format, "-o", s(&out)]);
        assert_eq!(code, 0, "{format}: {err}");
        outs.push(out);
    }
    consumers_pass("the mirrored factory flight", &traj, &outs);
}
