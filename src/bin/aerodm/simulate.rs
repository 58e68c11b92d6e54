//! `aerodm simulate`: a trajectory flown by the simulated vehicle and its controller.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

use aerodm::flight::Quadrotor;
use aerodm::io::{read_json, write_json};
use aerodm::optim::TrajectoryFile;
use aerodm::sim::{SimResult, SimSettings, fly_trajectory};

#[derive(Args)]
pub struct SimulateArgs {
    /// Trajectory file.
    trajectory: PathBuf,
    /// Output: tracking errors, thrust and rates over time (JSON).
    #[arg(short, long)]
    output: PathBuf,
    /// Also plot errors, thrust and body rates against the limits.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Simulation settings (JSON, fields of `SimSettings`).
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Replace existing output files.
    #[arg(long)]
    overwrite: bool,
}

pub fn run(a: &SimulateArgs) -> Result<ExitCode> {
    aerodm::io::distinct_outputs(&[("--output", Some(&a.output)), ("--plot", a.plot.as_deref())])
        .map_err(anyhow::Error::msg)?;
    let tf = TrajectoryFile::read(&a.trajectory)?;
    let s: SimSettings = match &a.settings {
        Some(p) => read_json(p)?,
        None => SimSettings::default(),
    };
    if let Err(e) = s.validate() {
        bail!("{}: {e}", a.settings.as_ref().map_or("--settings".into(), |p| p.display().to_string()));
    }
    let quad = tf.vehicle;
    let r = fly_trajectory(&quad, &tf.trajectory, &s).with_context(|| {
        format!("{}: the flight diverged or the trajectory's attitude is singular somewhere", a.trajectory.display())
    })?;
    write_json(
        &a.output,
        &serde_json::json!({ "format": "aerodm.sim", "version": 1, "settings": s, "vehicle": quad, "result": r }),
        a.overwrite,
    )?;
    eprintln!(
        "{:.2} s flown: max position error {:.3} m (RMS {:.3}), max tilt error {:.1}°, max attitude error {:.1}°",
        tf.trajectory.duration(),
        r.max_pos_error,
        r.rms_pos_error,
        r.max_tilt_error_deg,
        r.max_att_error_deg
    );
    if let Some(p) = &a.plot {
        plot_sim(&r, &quad, p)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Three charts (rects are x, y, w, h): errors, thrust with its limits, body rates with their
/// limits. The bitmap font has ASCII only.
fn plot_sim(r: &SimResult, q: &Quadrotor, path: &Path) -> Result<()> {
    use aerodm::plot::{Canvas, Series, colors::SERIES, line_chart};
    let col = |f: &dyn Fn(&aerodm::sim::SimSample) -> f64| -> Vec<(f64, f64)> {
        r.samples.iter().map(|s| (s.t, f(s))).collect()
    };
    let t1 = r.samples.last().map_or(1.0, |s| s.t);
    let flat = |v: f64| vec![(0.0, v), (t1, v)];
    let mut cv = Canvas::new(900, 1050);
    let pos = col(&|s| s.pos_error * 100.0);
    let tilt = col(&|s| s.tilt_error_deg);
    let att = col(&|s| s.att_error_deg);
    line_chart(
        &mut cv,
        (0, 0, 900, 350),
        "tracking error",
        "t (s)",
        &[
            Series { label: "position (cm)", points: &pos, color: SERIES[0] },
            Series { label: "tilt (deg)", points: &tilt, color: SERIES[1] },
            Series { label: "attitude (deg)", points: &att, color: SERIES[2] },
        ],
        false,
    );
    let thrust = col(&|s| s.thrust);
    let (lo, hi) = (flat(q.thrust_min), flat(q.thrust_max));
    line_chart(
        &mut cv,
        (0, 350, 900, 350),
        "collective thrust (m/s/s)",
        "t (s)",
        &[
            Series { label: "thrust", points: &thrust, color: SERIES[0] },
            Series { label: "min", points: &lo, color: SERIES[3] },
            Series { label: "max", points: &hi, color: SERIES[3] },
        ],
        false,
    );
    let wxy = col(&|s| (s.omega[0] * s.omega[0] + s.omega[1] * s.omega[1]).sqrt());
    let wz = col(&|s| s.omega[2].abs());
    let (lxy, lz) = (flat(q.omega_xy_max), flat(q.omega_z_max));
    line_chart(
        &mut cv,
        (0, 700, 900, 350),
        "body rates (rad/s)",
        "t (s)",
        &[
            Series { label: "w_xy", points: &wxy, color: SERIES[0] },
            Series { label: "w_z (abs)", points: &wz, color: SERIES[1] },
            Series { label: "w_xy limit", points: &lxy, color: SERIES[3] },
            Series { label: "w_z limit", points: &lz, color: SERIES[4] },
        ],
        false,
    );
    cv.save(path)?;
    Ok(())
}
