//! Every kind of file a user (or another tool, or a crash) hands aerodm, driven through its real
//! load path to the point of use: a scene is loaded *and* its distance field built, a model
//! directory loaded *and* sampled, a trajectory validated *and* exported in every format. The
//! fuzz targets (`fuzz/`, cargo-fuzz) call [`drive`] with their inputs, and the corpus test
//! (`tests/integration/fuzz_corpus.rs`) replays every committed input through the same calls.
//!
//! [`drive`] returns `Err` with the program's own message for a file it refuses; a panic, an
//! abort on allocation or an input that runs for long is what the fuzzer reports. The files are
//! written under a fresh temporary folder, with the names the program's commands give them, and
//! read from there by the same functions the commands call.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use crate::maneuver::Library;
use crate::world::World;

/// The kinds of input, one fuzz target each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A routine file (also what the editor's recovery copy holds).
    Routine,
    /// A scene file, with a mesh beside it that obstacles may name (`block.obj`).
    Scene,
    /// A venue mesh (glTF, GLB or OBJ, told apart by content as a file's extension would).
    Mesh,
    /// An optimized trajectory file.
    Trajectory,
    /// A frames file (the sampler's output, post-processing's input).
    Frames,
    /// An optimization problem.
    Problem,
    /// The small settings files: a vehicle, simulator, post-processing, guidance and training
    /// settings and a maneuver file (each input is read as every one of them).
    Settings,
    /// A model directory's `config.json` (beside a small model's weights).
    ModelConfig,
    /// A model directory's weights (beside that small model's configuration).
    ModelWeights,
    /// A dataset chunk.
    Chunk,
    /// A dataset's manifest (beside the sample dataset's generator file and chunks).
    Manifest,
    /// A training checkpoint.
    Checkpoint,
    /// A cached distance field.
    SdfCache,
    /// The editor's recent-files list and recovery copy (each input is read as both).
    EditorState,
    /// A show file (or a routine file, which opens as a one-drone show).
    Show,
}

impl Kind {
    /// Every kind.
    pub const ALL: [Kind; 15] = [
        Kind::Routine,
        Kind::Scene,
        Kind::Mesh,
        Kind::Trajectory,
        Kind::Frames,
        Kind::Problem,
        Kind::Settings,
        Kind::ModelConfig,
        Kind::ModelWeights,
        Kind::Chunk,
        Kind::Manifest,
        Kind::Checkpoint,
        Kind::SdfCache,
        Kind::EditorState,
        Kind::Show,
    ];

    /// The fuzz target's (and the corpus folder's) name.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Routine => "routine",
            Kind::Scene => "scene",
            Kind::Mesh => "mesh",
            Kind::Trajectory => "trajectory",
            Kind::Frames => "frames",
            Kind::Problem => "problem",
            Kind::Settings => "settings",
            Kind::ModelConfig => "model_config",
            Kind::ModelWeights => "model_weights",
            Kind::Chunk => "chunk",
            Kind::Manifest => "manifest",
            Kind::Checkpoint => "checkpoint",
            Kind::SdfCache => "sdf_cache",
            Kind::EditorState => "editor_state",
            Kind::Show => "show",
        }
    }

    /// The kind of a target name.
    pub fn from_name(name: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// What the inputs are read beside: the shipped room venue and maneuvers, a small model and the
/// sample dataset of the tests. Made once per process.
pub struct Fixtures {
    /// The repository (or installed) root the fixtures are read from.
    pub root: PathBuf,
    /// The room venue (`scenes/room.json`).
    pub room: World,
    /// The maneuver library (`assets/maneuvers`).
    pub library: Library,
}

/// The tiny model every model input is read beside (`tests/data/tiny_model`; made by
/// `scripts/fuzz_seeds.sh` with `aerodm train` and `aerodm export-model`).
pub const TINY_MODEL: &str = "tests/data/tiny_model";

/// The sample dataset (`tests/data/dataset_sample`).
pub const SAMPLE_DATASET: &str = "tests/data/dataset_sample";

/// The key the distance-field cache inputs are read with (a cache file names its own key; the
/// fuzzer's inputs carry this one to get past the check).
pub const SDF_KEY: [u8; 32] = *b"aerodm fuzz distance-field key!!";

/// Work one input may start before it is stopped, where the program has a way to stop (the
/// optimizer's and post-processing's cancel): an input that asks for a long but bounded
/// computation is not a hang.
pub const WORK_LIMIT: Duration = Duration::from_millis(300);

/// The fixtures, loaded on first use from the repository root.
pub fn fixtures() -> &'static Fixtures {
    static F: OnceLock<Fixtures> = OnceLock::new();
    F.get_or_init(|| {
        let root = crate::io::shipped("scenes").parent().map(Path::to_path_buf).unwrap_or_default();
        let room = World::load(&root.join("scenes/room.json")).expect("scenes/room.json loads");
        let library = Library::load(&root.join("assets/maneuvers")).expect("assets/maneuvers loads");
        Fixtures { root, room, library }
    })
}

/// Drives one input of `kind` through its load path to the point of use. `Err` is the
/// program's message for an input it refuses.
pub fn drive(kind: Kind, bytes: &[u8]) -> Result<(), String> {
    drive_within(kind, bytes, WORK_LIMIT)
}

/// [`drive`] with the optimizer and post-processing stopped after `limit` (the corpus test
/// replays thousands of inputs in a few seconds of CI).
pub fn drive_within(kind: Kind, bytes: &[u8], limit: Duration) -> Result<(), String> {
    let fx = fixtures();
    let dir = tempfile::tempdir().map_err(|e| format!("temporary folder: {e}"))?;
    let d = dir.path();
    let put = |name: &str, b: &[u8]| -> Result<PathBuf, String> {
        let p = d.join(name);
        std::fs::write(&p, b).map_err(|e| format!("{}: {e}", p.display()))?;
        Ok(p)
    };
    match kind {
        Kind::Routine => routine(fx, &put("routine.json", bytes)?),
        Kind::Show => show(fx, &put("show.json", bytes)?),
        Kind::Scene => {
            std::fs::copy(fx.root.join("tests/data/block.obj"), d.join("block.obj")).map_err(|e| e.to_string())?;
            scene(&put("scene.json", bytes)?)
        }
        Kind::Mesh => mesh(d, bytes),
        Kind::Trajectory => trajectory(&put("trajectory.json", bytes)?),
        Kind::Frames => frames(fx, &put("frames.json", bytes)?, limit),
        Kind::Problem => problem(&put("problem.json", bytes)?, limit),
        Kind::Settings => settings(&put("settings.json", bytes)?),
        Kind::ModelConfig => {
            let tiny = fx.root.join(TINY_MODEL);
            std::fs::copy(
                tiny.join(crate::diffusion::sampler::WEIGHTS_FILE),
                d.join(crate::diffusion::sampler::WEIGHTS_FILE),
            )
            .map_err(|e| e.to_string())?;
            put("config.json", bytes)?;
            model(d)
        }
        Kind::ModelWeights => {
            std::fs::copy(fx.root.join(TINY_MODEL).join("config.json"), d.join("config.json"))
                .map_err(|e| e.to_string())?;
            put(crate::diffusion::sampler::WEIGHTS_FILE, bytes)?;
            model(d)
        }
        Kind::Chunk => chunk(&put("chunk_00000.safetensors", bytes)?),
        Kind::Manifest => {
            let sample = fx.root.join(SAMPLE_DATASET);
            for f in ["generator.json", "chunk_00000.safetensors", "chunk_00001.safetensors"] {
                std::fs::copy(sample.join(f), d.join(f)).map_err(|e| e.to_string())?;
            }
            put("manifest.json", bytes)?;
            crate::dataset::manifest::Dataset::open(d).map(|_| ()).map_err(|e| e.to_string())
        }
        Kind::Checkpoint => crate::diffusion::train::read_checkpoint(&put("checkpoint.safetensors", bytes)?)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        Kind::SdfCache => sdf_cache(&put("cache.sdf", bytes)?),
        Kind::EditorState => {
            let recent = put("recent.json", bytes)?;
            let recovery = put("recovery.json", bytes)?;
            let s = crate::routine::SessionFiles::read(Some(recent), Some(recovery.clone()));
            // What the editor does next with a recovery copy it offers: opens it.
            match s.recovery {
                Some(p) => routine(fx, &p),
                None if s.notes.is_empty() => Err("neither a recent list nor a routine, and not set aside".into()),
                None => Ok(()),
            }
        }
    }
}

fn deadline(limit: Duration) -> impl Fn() -> bool + Sync {
    let end = Instant::now() + limit;
    move || Instant::now() > end
}

/// Loaded, validated, judged against the room (what the editor lists as issues), saved and read
/// back unchanged.
fn routine(fx: &Fixtures, path: &Path) -> Result<(), String> {
    use crate::routine::{Reach, Routine};
    let r = Routine::load(path, &fx.library).map_err(|e| e.to_string())?;
    let _ = r.issues(&fx.room, &Reach::default());
    let again = path.with_extension("saved.json");
    crate::io::write_json(&again, &r, true).map_err(|e| e.to_string())?;
    let back = Routine::load(&again, &fx.library).map_err(|e| format!("saved routine does not load: {e}"))?;
    if back != r {
        panic!("a routine changed on saving and reading back: {r:?} became {back:?}");
    }
    Ok(())
}

/// Loaded, every drone's routine resolved (copies of copies, mirrors, offsets) and judged in
/// the room, then saved and read back unchanged.
fn show(fx: &Fixtures, path: &Path) -> Result<(), String> {
    use crate::routine::Reach;
    use crate::show::Show;
    let s = Show::load(path, &fx.library).map_err(|e| e.to_string())?;
    for r in s.routines() {
        let _ = r.issues(&fx.room, &Reach::default());
    }
    let again = path.with_extension("saved.json");
    crate::io::write_json(&again, &s, true).map_err(|e| e.to_string())?;
    let back = Show::load(&again, &fx.library).map_err(|e| format!("saved show does not load: {e}"))?;
    if back != s {
        panic!("a show changed on saving and reading back: {s:?} became {back:?}");
    }
    Ok(())
}

/// Loaded (with its meshes) and its distance field built at a resolution capped to about 32
/// nodes along the longest side, then asked for distances.
fn scene(path: &Path) -> Result<(), String> {
    let w = World::load(path).map_err(|e| e.to_string())?;
    let (lo, hi) = (w.scene.bounds.lo(), w.scene.bounds.hi());
    let extent = (hi - lo).max();
    let res = (extent / 32.0).max(1e-3);
    let g = crate::world::sdf::SdfGrid::build(&w, res, 0.2).map_err(|e| e.to_string())?;
    let mid = (lo + hi) / 2.0;
    let _ = (g.value_grad(&mid), w.nearest(&mid), w.signed_distance(&mid), w.sweep(&lo, &hi, 0.1));
    Ok(())
}

/// Loaded as the extension its content has, welded, split and judged closed, then used as a
/// venue's one obstacle (loaded by the scene path and its field built).
fn mesh(dir: &Path, bytes: &[u8]) -> Result<(), String> {
    let ext = if bytes.starts_with(b"glTF") {
        "glb"
    } else if bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
        "gltf"
    } else {
        "obj"
    };
    let path = dir.join(format!("mesh.{ext}"));
    std::fs::write(&path, bytes).map_err(|e| e.to_string())?;
    let m = crate::world::mesh::load_mesh(&path, None).map_err(|e| e.to_string())?;
    let welded = m.welded(crate::world::scene::DEFAULT_WELD);
    let _ = (welded.components(), welded.is_closed_manifold());
    let venue = serde_json::json!({
        "format": "aerodm.scene", "version": 1, "name": "fuzz",
        "bounds": { "min": [-50.0, -50.0, -50.0], "max": [50.0, 50.0, 50.0] },
        "drone_radius": 0.25, "safety_margin": 0.15,
        "target_region": { "min": [-40.0, -40.0, -40.0], "max": [40.0, 40.0, 40.0] },
        "start": { "pos": [0.0, 0.0, 0.0] },
        "obstacles": [{ "shape": { "type": "mesh", "path": format!("mesh.{ext}") } }]
    });
    let sp = dir.join("scene.json");
    std::fs::write(&sp, venue.to_string()).map_err(|e| e.to_string())?;
    scene(&sp)
}

/// Read and validated as `export` and `scene check` read it, then exported in every format
/// (flights of at most a minute: an hour's export is bounded work, not a hang) and re-checked
/// by the export gate.
fn trajectory(path: &Path) -> Result<(), String> {
    let file = crate::optim::TrajectoryFile::read(path).map_err(|e| e.to_string())?;
    crate::export::validate(&file, &path.display().to_string()).map_err(|e| e.to_string())?;
    if file.trajectory.duration() <= 60.0 {
        let _ = crate::export::crazyflie::write(&file, 1.0);
        let _ = crate::export::state_csv::write(&file, 100.0);
        crate::export::skyc::write(&file, 0.02).map_err(|e| e.to_string())?;
        let _ = crate::export::gate::check(&file, &crate::sim::SimSettings::default());
    }
    Ok(())
}

/// Read and labelled for the room as `postprocess --scene scenes/room.json` does, then
/// post-processed (stopped after [`WORK_LIMIT`]).
fn frames(fx: &Fixtures, path: &Path, limit: Duration) -> Result<(), String> {
    use crate::plan::postprocess::{LabeledFrames, PostProcessor, PostSettings};
    let file: crate::base::FramesFile = crate::io::read_json(path).map_err(|e| e.to_string())?;
    let frames = LabeledFrames::from_file(&file, &fx.room.scene.name).map_err(|e| e.to_string())?;
    let settings = PostSettings::default();
    let corridors = crate::corridor::CorridorBuilder::new(&fx.room, settings.corridor);
    let stop = deadline(limit);
    let pp = PostProcessor::new(&corridors, crate::flight::Quadrotor::default(), settings).with_stop(&stop);
    match pp.run(&frames) {
        // Stopped at the work limit: bounded work, cut short.
        Err(_) if stop() => Ok(()),
        r => r.map(|_| ()).map_err(|e| e.to_string()),
    }
}

/// Read as `optimize` reads it and solved (stopped after [`WORK_LIMIT`]).
fn problem(path: &Path, limit: Duration) -> Result<(), String> {
    let p: crate::optim::Problem = crate::io::read_json(path).map_err(|e| e.to_string())?;
    let stop = deadline(limit);
    crate::optim::solve_until(&p, None, &stop).map(|_| ()).map_err(|e| e.to_string())
}

/// Read as each of the small settings files and validated as its command does; a maneuver file
/// loaded by the library's loader. `Ok` if any of them accepts it.
fn settings(path: &Path) -> Result<(), String> {
    use crate::io::read_json;
    let mut errors = Vec::new();
    let mut ok = false;
    let mut note = |r: Result<(), String>| match r {
        Ok(()) => ok = true,
        Err(e) => errors.push(e),
    };
    note(
        read_json::<crate::flight::Quadrotor>(path)
            .map_err(|e| e.to_string())
            .and_then(|q| q.validate().map_err(|e| e.to_string())),
    );
    note(
        read_json::<crate::sim::SimSettings>(path)
            .map_err(|e| e.to_string())
            .and_then(|s| s.validate().map_err(|e| e.to_string())),
    );
    note(
        read_json::<crate::plan::postprocess::PostSettings>(path)
            .map_err(|e| e.to_string())
            .and_then(|s| s.validate().map_err(|e| e.to_string())),
    );
    note(
        read_json::<crate::diffusion::guidance::GuidanceConfig>(path)
            .map_err(|e| e.to_string())
            .and_then(|g| g.validate()),
    );
    note(read_json::<crate::diffusion::train::TrainConfig>(path).map_err(|e| e.to_string()).and_then(|c| c.validate()));
    note(crate::maneuver::Maneuver::load(path).map(|_| ()).map_err(|e| e.to_string()));
    if ok { Ok(()) } else { Err(errors.join("\n")) }
}

/// Loaded as the sampler loads a model directory and sampled once (one primitive, unguided).
fn model(dir: &Path) -> Result<(), String> {
    use crate::diffusion::sampler::{Conditions, Model, hover_history};
    let m = Model::load(dir).map_err(|e| e.to_string())?;
    let c = Conditions { history: hover_history(), target: Some([3.0, 0.0, 0.0]), action: m.action_id("power_loop") };
    m.sample_each(&[c], 1, |_, _| std::ops::ControlFlow::Continue(())).map(|_| ()).map_err(|e| e.to_string())
}

/// Read as a resumed generation reads it, every record taken out, written back and read again
/// unchanged.
fn chunk(path: &Path) -> Result<(), String> {
    use crate::dataset::store::{Records, read_chunk, write_chunk};
    let (records, info) = read_chunk(path).map_err(|e| e.to_string())?;
    let mut copy = Records::default();
    for i in 0..records.len() {
        let p = records.get(i);
        copy.push(&p, records.split[i], records.trajectory[i]);
    }
    let again = path.with_extension("again.safetensors");
    write_chunk(&again, &copy, &info).map_err(|e| e.to_string())?;
    let (back, _) = read_chunk(&again).map_err(|e| format!("rewritten chunk does not read: {e}"))?;
    if back != records {
        panic!("a chunk's records changed on being taken out and written again");
    }
    Ok(())
}

/// Loaded as `load_or_build` loads a cache file, then asked for distances everywhere in it.
fn sdf_cache(path: &Path) -> Result<(), String> {
    let g = crate::world::sdf::SdfGrid::load(path, &SDF_KEY).ok_or("not a cache file of this key")?;
    let o = g.origin;
    let e = g.extent();
    for k in 0..27 {
        let f = nalgebra::Vector3::new((k % 3) as f64 / 2.0, ((k / 3) % 3) as f64 / 2.0, (k / 9) as f64 / 2.0);
        let p = o + e.component_mul(&f);
        let _ = g.value_grad(&p);
        let _ = g.value(&(p * 2.0));
    }
    Ok(())
}
