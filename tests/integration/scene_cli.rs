//! `aerodm scene …` on the command line: generation, info, check, plot, import, and bad input.

use std::path::Path;

use crate::common::aerodm;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn generate_info_check_plot_and_import_work_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scenes/room.json");
    let mesh = dir.path().join("assets/venues/room.glb");
    let (code, _, err) = aerodm(&["scene", "generate", "room", "--seed", "2", "-o", s(&scene), "--mesh", s(&mesh)]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&scene).unwrap();
    assert!(text.contains("\"render_mesh\": \"../assets/venues/room.glb\""), "{text}");
    // Generating again refuses to overwrite.
    let (code, _, err) = aerodm(&["scene", "generate", "room", "--seed", "2", "-o", s(&scene), "--mesh", s(&mesh)]);
    assert_ne!(code, 0);
    assert!(err.contains("already exists"));
    let (code, out, err) = aerodm(&["scene", "info", s(&scene), "--resolution", "0.2"]);
    assert_eq!(code, 0, "{err}");
    let info: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(info["name"], "room");
    assert!(info["free_fraction"].as_f64().unwrap() > 0.9);
    let (_, out, _) = aerodm(&["scene", "info", s(&scene), "--resolution", "0.2"]);
    let info: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(info["sdf_cached"], true, "the second open uses the cache");
    // A frames file crossing the whole room hits something; one hovering at the start does not.
    let frames = dir.path().join("frames.json");
    std::fs::write(
        &frames,
        r#"{ "format": "aerodm.frames", "dt": 0.1, "positions": [[1, 0, 1.2], [6, 0, 1.2], [13, 0, 1.2]] }"#,
    )
    .unwrap();
    let (code, out, _) = aerodm(&["scene", "check", s(&scene), s(&frames)]);
    assert_eq!(code, 3, "{out}");
    assert!(out.contains("\"collision\""));
    std::fs::write(&frames, r#"{ "format": "aerodm.frames", "dt": 0.1, "positions": [[1, 0, 1.2], [1.05, 0, 1.2]] }"#)
        .unwrap();
    let (code, out, _) = aerodm(&["scene", "check", s(&scene), s(&frames)]);
    assert_eq!(code, 0, "{out}");
    // A trajectory file from the optimizer: a hop in the free corner by the start, then one
    // straight through the room's first column.
    let problem = dir.path().join("hop.json");
    // (Flown with the post-processing heading: the default velocity heading swings the nose as
    // the hop stops, more yaw torque than the rotors give, which the report rightly fails.)
    std::fs::write(&problem, r#"{ "vehicle": { "heading": { "mode": "transported", "follow_rate": 0.5 } }, "waypoints": [ { "pos": [0.8, 0.0, 1.2] }, { "pos": [1.4, 0.3, 1.6], "time": 0.8 }, { "pos": [1.8, 0.0, 1.2] } ] }"#).unwrap();
    let traj = dir.path().join("hop.traj.json");
    let (code, _, err) = aerodm(&["optimize", s(&problem), "-o", s(&traj)]);
    assert_eq!(code, 0, "{err}");
    let (code, out, _) = aerodm(&["scene", "check", s(&scene), s(&traj)]);
    assert_eq!(code, 0, "{out}");
    let report: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(report["frames"].as_u64().unwrap() > 100, "sampled every 10 ms");
    let room = aerodm::world::venues::generate("room", 2).unwrap();
    let aerodm::world::Shape::Cylinder { base, .. } = room.obstacles[0].shape else { panic!("column first") };
    std::fs::write(
        &problem,
        format!(
            r#"{{ "waypoints": [ {{ "pos": [0.8, {y}, 1.2] }}, {{ "pos": [{x2}, {y}, 1.2] }} ] }}"#,
            y = base[1],
            x2 = base[0] + 1.5
        ),
    )
    .unwrap();
    let (code, _, err) = aerodm(&["optimize", s(&problem), "-o", s(&traj), "--overwrite"]);
    assert_eq!(code, 0, "{err}");
    let (code, out, _) = aerodm(&["scene", "check", s(&scene), s(&traj)]);
    assert_eq!(code, 3, "{out}");
    assert!(out.contains("column 0"), "{out}");
    let png = dir.path().join("room.png");
    let (code, _, err) = aerodm(&["scene", "plot", s(&scene), "-o", s(&png), "--resolution", "0.2"]);
    assert_eq!(code, 0, "{err}");
    let img = image::open(&png).unwrap();
    assert!(img.width() > 100 && img.height() > 100);
    // Import the render mesh as a venue of its own: bounds from the mesh.
    let imported = dir.path().join("scenes/imported.json");
    let (code, _, err) = aerodm(&["scene", "import", s(&mesh), "-o", s(&imported)]);
    assert_eq!(code, 0, "{err}");
    // The render mesh is a soup of separate parts plus an open ground quad: a thin surface.
    assert!(err.contains("thin surface"), "{err}");
    let (code, out, err) = aerodm(&["scene", "info", s(&imported), "--resolution", "0.25"]);
    assert_eq!(code, 0, "{err}");
    let info: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(info["obstacles"]["mesh"], 1);
    let b = &info["bounds"];
    assert!(
        (b["max"][0].as_f64().unwrap() - 12.0).abs() < 1e-3 && (b["min"][1].as_f64().unwrap() + 3.0).abs() < 1e-3,
        "{b}"
    );
}

#[test]
fn bad_scenes_name_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let good = serde_json::to_value(aerodm::world::venues::generate("room", 1).unwrap()).unwrap();
    let with = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = good.clone();
        f(&mut v);
        v.to_string()
    };
    std::fs::write(dir.path().join("corrupt.glb"), b"glTF\x02\x00\x00\x00garbage").unwrap();
    std::fs::write(dir.path().join("empty.obj"), "v 0 0 0\nv 1 0 0\n").unwrap();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("malformed", "{ \"format\": \"aerodm.scene\", ".into(), vec!["truncated JSON"]),
        (
            "unknown shape",
            with(&|v| v["obstacles"][0]["shape"] = serde_json::json!({"type": "cone", "radius": 1.0})),
            vec!["unknown variant `cone`"],
        ),
        (
            "negative radius",
            with(&|v| v["obstacles"][0]["shape"]["radius"] = serde_json::json!(-0.2)),
            vec!["`obstacles[0].shape.radius`", "> 0"],
        ),
        (
            "negative extent",
            with(&|v| v["obstacles"][4]["shape"]["half_extents"][1] = serde_json::json!(-1.0)),
            vec!["`obstacles[4].shape.half_extents[1]`"],
        ),
        ("inverted bounds", with(&|v| v["bounds"]["min"][2] = serde_json::json!(9.0)), vec!["`bounds.min[2]`"]),
        ("bad version", with(&|v| v["version"] = serde_json::json!(7)), vec!["`version`"]),
        ("start outside", with(&|v| v["start"]["pos"] = serde_json::json!([50.0, 0.0, 1.0])), vec!["`start.pos`"]),
        (
            "missing mesh",
            with(&|v| v["obstacles"][0]["shape"] = serde_json::json!({"type": "mesh", "path": "nowhere.glb"})),
            vec!["nowhere.glb", "`obstacles[0].shape.path`"],
        ),
        (
            "corrupt mesh",
            with(&|v| v["obstacles"][0]["shape"] = serde_json::json!({"type": "mesh", "path": "corrupt.glb"})),
            vec!["corrupt.glb", "`obstacles[0].shape.path`"],
        ),
        (
            "mesh without triangles",
            with(&|v| v["obstacles"][0]["shape"] = serde_json::json!({"type": "mesh", "path": "empty.obj"})),
            vec!["empty.obj", "no triangles"],
        ),
        (
            "unknown mesh format",
            with(&|v| v["obstacles"][0]["shape"] = serde_json::json!({"type": "mesh", "path": "empty.stl"})),
            vec!["unsupported mesh format"],
        ),
    ];
    for (name, text, needles) in &cases {
        let p = dir.path().join(format!("{}.json", name.replace(' ', "_")));
        std::fs::write(&p, text).unwrap();
        let (code, _, err) = aerodm(&["scene", "info", s(&p), "--resolution", "0.3"]);
        assert_ne!(code, 0, "{name}: must fail");
        assert!(err.contains(&*p.file_name().unwrap().to_string_lossy()), "{name}: names the scene file: {err}");
        for n in needles {
            assert!(err.contains(n), "{name}: expected {n:?} in {err}");
        }
    }
    // A resolution that needs more memory than the machine has.
    let p = dir.path().join("room.json");
    std::fs::write(&p, good.to_string()).unwrap();
    let (code, _, err) = aerodm(&["scene", "info", s(&p), "--resolution", "0.0005"]);
    assert_ne!(code, 0);
    assert!(err.contains("`resolution`") && err.contains("GiB"), "{err}");
    let (code, _, err) = aerodm(&["scene", "info", s(&p), "--resolution=-1"]);
    assert_ne!(code, 0);
    assert!(err.contains("`resolution`"), "{err}");
    let (code, _, err) = aerodm(&["scene", "generate", "moon"]);
    assert_ne!(code, 0);
    assert!(err.contains("unknown venue `moon`"), "{err}");
    // The sampler's flags are checked against the model before anything runs.
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights");
    let (code, _, err) =
        aerodm(&["eval-model", "--model", s(&weights), "--data", "/nonexistent", "--cfg-steps", "5,40"]);
    assert_ne!(code, 0);
    assert!(err.contains("--cfg-steps: expected [lo, hi] with lo ≤ hi < diffusion_steps = 30, found [5, 40]"), "{err}");
    let (code, _, err) = aerodm(&["eval-model", "--model", s(&weights), "--data", "/nonexistent", "--cfg-steps", "5"]);
    assert_ne!(code, 0);
    assert!(err.contains("expected two step numbers LO,HI"), "{err}");
    let (code, _, err) = aerodm(&["eval-model", "--model", s(&weights), "--data", "/nonexistent", "--cfg-scale=-1"]);
    assert_ne!(code, 0);
    assert!(err.contains("--cfg-scale: expected a finite number ≥ 0, found -1"), "{err}");
    let (code, _, err) = aerodm(&["scene", "import", "/nonexistent/x.glb", "-o", s(&dir.path().join("x.json"))]);
    assert_ne!(code, 0);
    assert!(err.contains("/nonexistent/x.glb"), "{err}");
}
