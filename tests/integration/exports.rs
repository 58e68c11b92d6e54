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
        let py = Command::new("python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/consumers/check_exports.py"))
            .args([s(&traj), s(&outs[0]), s(&outs[1]), s(&outs[2])])
            .output()
            .expect("python3 is installed (.ci/run installs it)");
        let stdout = String::from_utf8_lossy(&py.stdout);
        assert!(
            py.status.success(),
            "{name}: consumer checks failed:\n{stdout}\n{}",
            String::from_utf8_lossy(&py.stderr)
        );
        assert!(stdout.contains("consumers: 3 passed, 0 failed"), "{stdout}");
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
