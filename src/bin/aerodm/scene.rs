//! `aerodm scene …`: generate, import, inspect, plot a venue, check a flight against it.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

use aerodm::io::write_json;
use aerodm::optim::TrajectoryFile;

#[derive(Subcommand)]
pub enum SceneCommand {
    /// Generate a venue (seeded, reproducible): its scene file and render mesh.
    Generate {
        /// forest, factory, workshop or room.
        venue: String,
        /// Seed of the generator.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file to write (default scenes/VENUE.json).
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Render mesh to write (default assets/venues/VENUE.glb).
        #[arg(long)]
        mesh: Option<PathBuf>,
        /// Replace existing files.
        #[arg(long)]
        overwrite: bool,
    },
    /// Make a scene from a user's mesh (glTF or OBJ), bounds from the mesh.
    Import {
        /// The mesh file.
        mesh: PathBuf,
        /// Scene file to write.
        #[arg(short, long)]
        output: PathBuf,
        /// Uniform scale applied to the mesh.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// The file is z-up already (glTF is y-up by its spec; OBJ is read as z-up by default).
        #[arg(long)]
        z_up: Option<bool>,
        /// What the inside of the mesh's open parts is: `auto` (a thin surface, with a warning),
        /// `hull` (each open part solid as its convex hull) or `surface` (no warning).
        #[arg(long, value_enum, default_value = "auto")]
        inside: aerodm::world::scene::MeshInside,
        /// Replace an existing file.
        #[arg(long)]
        overwrite: bool,
    },
    /// Bounds, obstacle counts, free-volume fraction, SDF build time (JSON).
    Info {
        /// The scene file.
        scene: PathBuf,
        /// SDF resolution (m).
        #[arg(long, default_value_t = 0.1)]
        resolution: f64,
    },
    /// Precise collision check of a trajectory file or a frames file against a scene (JSON;
    /// exit 3 on a collision).
    Check {
        /// The scene file.
        scene: PathBuf,
        /// A trajectory (`aerodm optimize` output) or frames file.
        path: PathBuf,
        /// Sampling period of a trajectory (s).
        #[arg(long, default_value_t = 0.01)]
        dt: f64,
    },
    /// PNG of the SDF: top view at start height, top view of the minimum over flying heights,
    /// side view through the start.
    Plot {
        /// The scene file.
        scene: PathBuf,
        /// PNG to write.
        #[arg(short, long)]
        output: PathBuf,
        /// SDF resolution (m).
        #[arg(long, default_value_t = 0.1)]
        resolution: f64,
        /// Pixels per metre.
        #[arg(long, default_value_t = 25.0)]
        scale: f64,
        /// Replace an existing file.
        #[arg(long)]
        overwrite: bool,
    },
}

/// The most samples `scene check` takes of a trajectory (a 1 h flight at 0.4 ms; each sample
/// is 32 bytes).
const MAX_CHECK_SAMPLES: f64 = 1e7;

pub fn run(what: SceneCommand) -> Result<ExitCode> {
    use aerodm::world::{SdfGrid, mesh, sdf, venues};
    match what {
        SceneCommand::Generate { venue, seed, output, mesh: mesh_path, overwrite } => {
            let scene = venues::generate(&venue, seed)
                .with_context(|| format!("unknown venue `{venue}` (expected one of {})", venues::VENUES.join(", ")))?;
            let out = output.unwrap_or_else(|| PathBuf::from(format!("scenes/{venue}.json")));
            let mesh_out = mesh_path.unwrap_or_else(|| PathBuf::from(format!("assets/venues/{venue}.glb")));
            let mut scene = scene;
            // The render mesh path is stored relative to the scene file.
            scene.render_mesh =
                Some(aerodm::io::relative_path(&mesh_out, out.parent().unwrap_or(std::path::Path::new("."))));
            for p in [&out, &mesh_out] {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
                }
            }
            write_json(&out, &scene, overwrite)?;
            aerodm::io::write_atomic(&mesh_out, &mesh::write_glb(&venues::render_parts(&scene)), overwrite)?;
            eprintln!("{}: {} obstacles; render mesh {}", out.display(), scene.obstacles.len(), mesh_out.display());
            Ok(ExitCode::SUCCESS)
        }
        SceneCommand::Import { mesh: mesh_path, output, scale, z_up, inside, overwrite } => {
            let scene = aerodm::world::import::scene_from_mesh(&mesh_path, &output, scale, z_up, inside)?;
            write_json(&output, &scene.0, overwrite)?;
            for w in &scene.1 {
                eprintln!("warning: {w}");
            }
            eprintln!("{}: bounds {:?} .. {:?}", output.display(), scene.0.bounds.min, scene.0.bounds.max);
            Ok(ExitCode::SUCCESS)
        }
        SceneCommand::Info { scene, resolution } => {
            let world = crate::load_world(&scene)?;
            let start = std::time::Instant::now();
            let (grid, cached) =
                sdf::load_or_build(&scene, &world, resolution, aerodm::world::geometry::FIELD_PADDING)?;
            let seconds = start.elapsed().as_secs_f64();
            let info = aerodm::world::info::scene_info(&world, &grid, seconds, cached);
            println!("{}", serde_json::to_string_pretty(&info)?);
            Ok(ExitCode::SUCCESS)
        }
        SceneCommand::Check { scene, path, dt } => {
            if !(dt.is_finite() && dt > 0.0) {
                bail!("--dt: expected a finite number > 0, got {dt}");
            }
            let world = crate::load_world(&scene)?;
            let text = std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
            let radius = world.scene.drone_radius;
            let format = serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .and_then(|v| v.get("format").and_then(|f| f.as_str().map(str::to_string)));
            let report = if format.as_deref() == Some(aerodm::optim::TRAJECTORY_FORMAT) {
                let traj = TrajectoryFile::parse(&path, &text)?;
                let samples = traj.trajectory.duration() / dt;
                if samples > MAX_CHECK_SAMPLES {
                    bail!(
                        "--dt: {dt} s makes {samples:.1e} samples of this {:.1} s flight; the most is {MAX_CHECK_SAMPLES:e} (a step of {:.1e} s or more)",
                        traj.trajectory.duration(),
                        traj.trajectory.duration() / MAX_CHECK_SAMPLES
                    );
                }
                world.check_trajectory(&traj.trajectory, dt, radius)
            } else {
                let frames: aerodm::base::FramesFile = aerodm::io::parse_json(&path, &text)
                    .map_err(|e| anyhow::anyhow!("{e} (expected an aerodm trajectory or frames file)"))?;
                if frames.format != aerodm::base::FRAMES_FORMAT || !(frames.dt.is_finite() && frames.dt > 0.0) {
                    bail!(
                        "{}: `format` must be {:?} and `dt` a finite number > 0",
                        path.display(),
                        aerodm::base::FRAMES_FORMAT
                    );
                }
                let timed: Vec<_> = frames
                    .positions
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (k as f64 * frames.dt, nalgebra::Vector3::from(*p)))
                    .collect();
                world.check_frames(&timed, radius)
            };
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(if report.collision.is_some() { ExitCode::from(3) } else { ExitCode::SUCCESS })
        }
        SceneCommand::Plot { scene, output, resolution, scale, overwrite } => {
            if !(scale.is_finite() && scale > 0.0 && scale <= 400.0) {
                bail!("--scale: expected pixels per metre in (0, 400], got {scale}");
            }
            let world = crate::load_world(&scene)?;
            let (lo, hi) = (world.scene.bounds.lo(), world.scene.bounds.hi());
            let pixels = (hi.x - lo.x) * scale * (2.0 * (hi.y - lo.y) + (hi.z - lo.z)) * scale;
            if pixels > 40e6 {
                bail!(
                    "--scale: {scale} px/m makes a {:.0} Mpixel image of this venue; use a smaller scale",
                    pixels / 1e6
                );
            }
            let (grid, _): (SdfGrid, bool) =
                sdf::load_or_build(&scene, &world, resolution, aerodm::world::geometry::FIELD_PADDING)?;
            let img = aerodm::world::sdf_figure::plot(&world.scene, &grid, scale);
            let mut png = std::io::Cursor::new(Vec::new());
            img.write_to(&mut png, image::ImageFormat::Png).context("encoding the PNG")?;
            aerodm::io::write_atomic(&output, png.get_ref(), overwrite)?;
            eprintln!("{}: {}×{} px", output.display(), img.width(), img.height());
            Ok(ExitCode::SUCCESS)
        }
    }
}
