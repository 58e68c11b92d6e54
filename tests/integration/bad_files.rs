//! Every subcommand fed every kind of bad file: empty, truncated, the wrong JSON type, a field of
//! the wrong type, numbers at 1e308 or beyond `f64`, `NaN`, a directory where a file belongs, a
//! file where a directory belongs, a missing path, and an output that cannot be written. Each run
//! must exit non-zero with a message that names the file (or its folder), without a panic, and
//! within a minute.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs aerodm with `args`; `(exit code, stderr)`, killed (and failed) after 60 s.
fn run(args: &[String]) -> (i32, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aerodm"))
        .args(args)
        .env("XDG_CACHE_HOME", std::env::temp_dir().join("aerodm-test-cache"))
        .env("XDG_CONFIG_HOME", std::env::temp_dir().join("aerodm-test-config"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("runs");
    let start = Instant::now();
    loop {
        if child.try_wait().expect("waits").is_some() {
            break;
        }
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("aerodm {args:?} still running after 60 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = child.wait_with_output().expect("output");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// One bad version of an input.
enum Bad {
    /// A file with these bytes.
    File(Vec<u8>),
    /// A directory where a file is expected (or an empty one where a folder is).
    Dir,
    /// Nothing at the path.
    Missing,
}

/// Every number of a JSON value replaced by the text `with`.
fn numbers(v: &serde_json::Value, with: &str) -> String {
    fn mark(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Number(_) => *v = serde_json::Value::String("@@NUM@@".into()),
            serde_json::Value::Array(a) => a.iter_mut().for_each(mark),
            serde_json::Value::Object(o) => o.values_mut().for_each(mark),
            _ => {}
        }
    }
    let mut v = v.clone();
    mark(&mut v);
    serde_json::to_string(&v).unwrap().replace("\"@@NUM@@\"", with)
}

/// The bad versions of a valid JSON file.
fn json_variants(valid: &str) -> Vec<(&'static str, Bad)> {
    let v: serde_json::Value = serde_json::from_str(valid).expect("the fixture is JSON");
    // The first field (of an object) or element (of an array) of the wrong type.
    let mut first_field = v.clone();
    match &mut first_field {
        serde_json::Value::Object(o) => {
            if let Some((_, x)) = o.iter_mut().next() {
                *x = serde_json::json!([[{}]]);
            }
        }
        serde_json::Value::Array(a) if !a.is_empty() => a[0] = serde_json::json!({ "x": [[{}]] }),
        _ => {}
    }
    let nan = numbers(&v, "NaN");
    vec![
        ("empty", Bad::File(Vec::new())),
        ("truncated", Bad::File(valid.as_bytes()[..valid.len() / 2].to_vec())),
        ("array", Bad::File(b"[1, 2, 3]".to_vec())),
        ("string", Bad::File(b"\"text\"".to_vec())),
        ("field-type", Bad::File(serde_json::to_vec(&first_field).unwrap())),
        ("huge", Bad::File(numbers(&v, "1e308").into_bytes())),
        ("beyond-f64", Bad::File(numbers(&v, "1e999").into_bytes())),
        ("negative-huge", Bad::File(numbers(&v, "-1e308").into_bytes())),
        ("nan", Bad::File(nan.into_bytes())),
        ("binary", Bad::File((0..=255u8).cycle().take(4096).collect())),
        ("dir", Bad::Dir),
        ("missing", Bad::Missing),
    ]
}

/// The bad versions of a safetensors file.
fn safetensors_variants(valid: &[u8]) -> Vec<(&'static str, Bad)> {
    let header = |len: u64, json: &str| {
        let mut b = len.to_le_bytes().to_vec();
        b.extend_from_slice(json.as_bytes());
        b
    };
    let huge_shape = r#"{"w":{"dtype":"F32","shape":[1000000000,1000000000],"data_offsets":[0,8]}}"#;
    vec![
        ("empty", Bad::File(Vec::new())),
        ("truncated", Bad::File(valid[..valid.len() / 2].to_vec())),
        ("garbage", Bad::File((0..=255u8).rev().cycle().take(4096).collect())),
        ("huge-header", Bad::File(header(1 << 60, "{}"))),
        ("huge-shape", Bad::File(header(huge_shape.len() as u64, huge_shape))),
        ("dir", Bad::Dir),
    ]
}

/// Writes `bad` at `path` (a fresh path in its own folder).
fn place(path: &Path, bad: &Bad) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    match bad {
        Bad::File(bytes) => std::fs::write(path, bytes).unwrap(),
        Bad::Dir => std::fs::create_dir_all(path).unwrap(),
        Bad::Missing => {}
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// A command line with `{}` where the bad input goes and `{o}` where a fresh output path goes.
struct Case {
    /// What the input is, for the messages.
    what: &'static str,
    args: Vec<String>,
}

fn case(what: &'static str, args: &[&str]) -> Case {
    Case { what, args: args.iter().map(|s| s.to_string()).collect() }
}

/// The valid inputs the cases start from, made once.
struct Fixtures {
    dir: tempfile::TempDir,
    problem: PathBuf,
    trajectory: PathBuf,
    routine: PathBuf,
    frames: PathBuf,
    scene: PathBuf,
    dataset: PathBuf,
}

impl Fixtures {
    fn new() -> Fixtures {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let problem = d.join("problem.json");
        std::fs::write(
            &problem,
            r#"{ "waypoints": [ { "pos": [1, 0, 1] }, { "pos": [3, 0, 1.5] }, { "pos": [5, 1, 1] } ] }"#,
        )
        .unwrap();
        let trajectory = d.join("trajectory.json");
        let (code, err) = run(&["optimize".into(), s(&problem), "-o".into(), s(&trajectory)]);
        assert_eq!(code, 0, "{err}");
        let scene = root().join("scenes/room.json");
        let routine = d.join("routine.json");
        let text = serde_json::json!({
            "format": "aerodm.routine", "version": 1, "scene": scene.to_str().unwrap(),
            "start": { "pos": [1.0, 0.0, 1.2], "yaw": 0.0 },
            "primitives": [ { "target": [6.0, 0.3, 1.0], "maneuver": "power_loop" } ]
        });
        std::fs::write(&routine, text.to_string()).unwrap();
        let frames = d.join("frames.json");
        let (code, err) =
            run(&["plan".into(), s(&routine), "-o".into(), s(&d.join("planned.json")), "--frames".into(), s(&frames)]);
        assert_eq!(code, 0, "{err}");
        Fixtures { problem, trajectory, routine, frames, scene, dataset: root().join("tests/data/dataset_sample"), dir }
    }
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Runs every case of `cases` with every variant of its input; returns the failures.
fn sweep(
    f: &Fixtures,
    kind: &str,
    cases: &[Case],
    variants: &[(&'static str, Bad)],
    file_name: &str,
    prepare: &dyn Fn(&Path),
) -> Vec<String> {
    let mut failures = Vec::new();
    for (k, c) in cases.iter().enumerate() {
        for (name, bad) in variants {
            // The input's own folder names the case, so a message naming the file names it.
            let home = f.dir.path().join(format!("{kind}-{k}-{name}"));
            prepare(&home);
            let input = home.join(file_name);
            place(&input, bad);
            let named = home.file_name().unwrap().to_string_lossy().into_owned();
            let out = f.dir.path().join(format!("out-{kind}-{k}-{name}"));
            let args: Vec<String> = c
                .args
                .iter()
                .map(|a| a.replace("{}", &s(&prepared_input(&home, &input, file_name))).replace("{o}", &s(&out)))
                .collect();
            let (code, err) = run(&args);
            if let Some(log) = std::env::var_os("AERODM_BAD_FILES_LOG") {
                use std::io::Write;
                let mut f = std::fs::OpenOptions::new().create(true).append(true).open(log).unwrap();
                writeln!(f, "{} ({kind}, {name}): exit {code}\n{}\n", c.what, err.trim()).unwrap();
            }
            if code == 0 || err.contains("panicked") || !err.contains(&named) || !err.contains("error: ") {
                failures.push(format!("{} ({kind}, {name}): exit {code}: {}", c.what, err.trim()));
            }
        }
    }
    failures
}

/// What the command line names: the file, or for a file inside a folder input, the folder.
fn prepared_input(home: &Path, input: &Path, file_name: &str) -> PathBuf {
    if file_name.contains('/') { home.join(file_name.split('/').next().unwrap()) } else { input.to_path_buf() }
}

#[test]
fn every_command_refuses_every_kind_of_bad_file_naming_it() {
    let f = Fixtures::new();
    let (problem, trajectory, routine, frames, scene, dataset) =
        (s(&f.problem), s(&f.trajectory), s(&f.routine), s(&f.frames), s(&f.scene), s(&f.dataset));
    let text = |p: &Path| std::fs::read_to_string(p).unwrap();
    let json = |v: serde_json::Value| v.to_string();
    let nothing = |_: &Path| {};
    let mut failures = Vec::new();

    let cases = [case("optimize", &["optimize", "{}", "-o", "{o}"])];
    failures.extend(sweep(&f, "problem", &cases, &json_variants(&text(&f.problem)), "p.json", &nothing));

    let cases = [
        case("scene info", &["scene", "info", "{}", "--resolution", "0.5"]),
        case("scene check", &["scene", "check", "{}", &trajectory]),
        case("scene plot", &["scene", "plot", "{}", "-o", "{o}.png"]),
        case("postprocess --scene", &["postprocess", &frames, "--scene", "{}", "-o", "{o}"]),
        case("export --scene", &["export", &trajectory, "--format", "csv", "--scene", "{}", "-o", "{o}"]),
    ];
    failures.extend(sweep(&f, "scene", &cases, &json_variants(&text(&f.scene)), "s.json", &nothing));

    let cases = [
        case("scene check", &["scene", "check", &scene, "{}"]),
        case("simulate", &["simulate", "{}", "-o", "{o}"]),
        case("export csv", &["export", "{}", "--format", "csv", "-o", "{o}"]),
        case("export skyc", &["export", "{}", "--format", "skyc", "-o", "{o}"]),
        case("export crazyflie", &["export", "{}", "--format", "crazyflie", "-o", "{o}"]),
    ];
    failures.extend(sweep(&f, "trajectory", &cases, &json_variants(&text(&f.trajectory)), "t.json", &nothing));

    let cases = [
        case("plan", &["plan", "{}", "-o", "{o}"]),
        case("generate", &["generate", "{}", "-o", "{o}", "--batch", "4"]),
        case("export routine", &["export", "{}", "--format", "json", "-o", "{o}"]),
        case("show check routine", &["show", "check", "{}"]),
    ];
    failures.extend(sweep(&f, "routine", &cases, &json_variants(&text(&f.routine)), "r.json", &nothing));

    let show = json(serde_json::json!({
        "format": "aerodm.show", "version": 1, "scene": scene, "separation": 1.0,
        "drones": [
            { "name": "lead", "colour": "#ff0000", "routine": {
                "start": { "pos": [1.0, 0.0, 1.2], "yaw": 0.0 },
                "primitives": [ { "target": [6.0, 0.3, 1.0], "maneuver": "power_loop" } ] } },
            { "name": "wing", "copy": { "of": "lead", "offset": [0.0, 1.5, 0.0], "delay": 1.0,
                "mirror": { "point": [0.0, 0.0, 0.0], "normal": [0.0, 1.0, 0.0] } } }
        ]
    }));
    let cases =
        [case("show check", &["show", "check", "{}"]), case("show export", &["show", "export", "{}", "--out", "{o}"])];
    failures.extend(sweep(&f, "show", &cases, &json_variants(&show), "show.json", &nothing));

    let cases = [case("postprocess", &["postprocess", "{}", "--scene", &scene, "-o", "{o}"])];
    failures.extend(sweep(&f, "frames", &cases, &json_variants(&text(&f.frames)), "f.json", &nothing));

    let vehicle = json(serde_json::to_value(aerodm::flight::Quadrotor::default()).unwrap());
    let cases = [
        case("optimize --vehicle", &["optimize", &problem, "-o", "{o}", "--vehicle", "{}"]),
        case("plan --vehicle", &["plan", &routine, "-o", "{o}", "--vehicle", "{}"]),
    ];
    failures.extend(sweep(&f, "vehicle", &cases, &json_variants(&vehicle), "v.json", &nothing));

    let sim = json(serde_json::to_value(aerodm::sim::SimSettings::default()).unwrap());
    let cases = [case("simulate --settings", &["simulate", &trajectory, "-o", "{o}", "--settings", "{}"])];
    failures.extend(sweep(&f, "sim-settings", &cases, &json_variants(&sim), "sim.json", &nothing));

    let post = json(serde_json::to_value(aerodm::plan::PostSettings::default()).unwrap());
    let cases =
        [case("postprocess --settings", &["postprocess", &frames, "--scene", &scene, "-o", "{o}", "--settings", "{}"])];
    failures.extend(sweep(&f, "post-settings", &cases, &json_variants(&post), "post.json", &nothing));

    let guidance = json(serde_json::to_value(aerodm::diffusion::guidance::GuidanceConfig::default()).unwrap());
    let cases = [case("generate --guidance", &["generate", &routine, "-o", "{o}", "--batch", "4", "--guidance", "{}"])];
    failures.extend(sweep(&f, "guidance", &cases, &json_variants(&guidance), "g.json", &nothing));

    let history = json(serde_json::to_value([[0.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]; 5]).unwrap());
    let cases = [case("sample --history", &["sample", "--history", "{}", "-o", "{o}", "--target", "3,0,0"])];
    failures.extend(sweep(&f, "history", &cases, &json_variants(&history), "h.json", &nothing));

    let train = json(serde_json::to_value(aerodm::diffusion::train::TrainConfig::default()).unwrap());
    let cases = [case("train --config", &["train", "--data", &dataset, "--out", "{o}", "--config", "{}"])];
    failures.extend(sweep(&f, "train-config", &cases, &json_variants(&train), "c.json", &nothing));

    // A model directory with a bad config or bad weights.
    let model_cases = || {
        [
            case("sample --model", &["sample", "--model", "{}", "-o", "{o}", "--target", "3,0,0"]),
            case("generate --model", &["generate", &routine, "-o", "{o}", "--batch", "4", "--model", "{}"]),
            case("eval-model --model", &["eval-model", "--model", "{}", "--data", &dataset, "--per", "1"]),
            case("grow-model --model", &["grow-model", "--model", "{}", "--out", "{o}", "--layers", "12"]),
        ]
    };
    let weights = root().join("weights");
    let with_weights = |home: &Path| {
        let m = home.join("model");
        std::fs::create_dir_all(&m).unwrap();
        std::fs::copy(weights.join("aerodm.safetensors"), m.join("aerodm.safetensors")).unwrap();
    };
    failures.extend(sweep(
        &f,
        "model-config",
        &model_cases(),
        &json_variants(&text(&weights.join("config.json"))),
        "model/config.json",
        &with_weights,
    ));
    let with_config = |home: &Path| {
        let m = home.join("model");
        std::fs::create_dir_all(&m).unwrap();
        std::fs::copy(weights.join("config.json"), m.join("config.json")).unwrap();
    };
    failures.extend(sweep(
        &f,
        "model-weights",
        &model_cases(),
        &safetensors_variants(&std::fs::read(weights.join("aerodm.safetensors")).unwrap()),
        "model/aerodm.safetensors",
        &with_config,
    ));
    // Where a folder is expected: nothing, a file, an empty folder.
    let folder_variants =
        || vec![("missing", Bad::Missing), ("a-file", Bad::File(b"{}".to_vec())), ("empty-dir", Bad::Dir)];
    failures.extend(sweep(&f, "model-dir", &model_cases(), &folder_variants(), "model", &nothing));

    // A dataset with a bad manifest or a bad chunk.
    let dataset_cases = || {
        [
            case("dataset stats", &["dataset", "stats", "{}"]),
            case("dataset features", &["dataset", "features", "{}"]),
            case("eval-model --data", &["eval-model", "--data", "{}", "--per", "1"]),
            case("train --data", &["train", "--data", "{}", "--out", "{o}"]),
        ]
    };
    let with_dataset_but = |file: &'static str| {
        move |home: &Path| {
            copy_dir(&root().join("tests/data/dataset_sample"), &home.join("data"));
            std::fs::remove_file(home.join("data").join(file)).unwrap();
        }
    };
    failures.extend(sweep(
        &f,
        "manifest",
        &dataset_cases(),
        &json_variants(&text(&f.dataset.join("manifest.json"))),
        "data/manifest.json",
        &with_dataset_but("manifest.json"),
    ));
    failures.extend(sweep(
        &f,
        "chunk",
        &dataset_cases(),
        &safetensors_variants(&std::fs::read(f.dataset.join("chunk_00000.safetensors")).unwrap()),
        "data/chunk_00000.safetensors",
        &with_dataset_but("chunk_00000.safetensors"),
    ));
    failures.extend(sweep(&f, "dataset-dir", &dataset_cases(), &folder_variants(), "data", &nothing));

    // A training run to export or start from, with a bad checkpoint.
    let cases = [
        case("export-model --run", &["export-model", "--run", "{}", "--data", &dataset, "--out", "{o}"]),
        case("train --init", &["train", "--data", &dataset, "--out", "{o}", "--init", "{}/checkpoint.safetensors"]),
    ];
    let bad_checkpoints = vec![
        ("empty", Bad::File(Vec::new())),
        ("garbage", Bad::File((0..=255u8).cycle().take(10000).collect())),
        ("model-weights", Bad::File(std::fs::read(weights.join("aerodm.safetensors")).unwrap())),
    ];
    failures.extend(sweep(&f, "checkpoint", &cases, &bad_checkpoints, "run/checkpoint.safetensors", &nothing));

    // An output that cannot be written: under a file.
    let blocker = f.dir.path().join("a-file");
    std::fs::write(&blocker, "x").unwrap();
    let unwritable = s(&blocker.join("unwritable-out.json"));
    for args in [
        vec!["optimize", &problem, "-o", &unwritable],
        vec!["simulate", &trajectory, "-o", &unwritable],
        vec!["export", &trajectory, "--format", "csv", "-o", &unwritable],
        vec!["scene", "plot", &scene, "-o", &unwritable],
    ] {
        let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        let (code, err) = run(&args);
        if code == 0 || err.contains("panicked") || !err.contains("unwritable-out") {
            failures.push(format!("{args:?}: exit {code}: {}", err.trim()));
        }
    }

    assert!(failures.is_empty(), "{} bad inputs not refused cleanly:\n{}", failures.len(), failures.join("\n\n"));
}
