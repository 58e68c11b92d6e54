//! The vehicle-limit flags several commands share.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use aerodm::flight::Quadrotor;
use aerodm::io::read_json;

/// Vehicle limits from a file and/or flags (flags win over the file, the file over the
/// problem's own `vehicle`).
#[derive(Args, Default)]
pub struct VehicleArgs {
    /// JSON file with vehicle parameters (fields of `vehicle` in a problem file).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Maximum speed (m/s).
    #[arg(long)]
    v_max: Option<f64>,
    /// Minimum mass-normalized thrust (m/s²).
    #[arg(long)]
    thrust_min: Option<f64>,
    /// Maximum mass-normalized thrust (m/s²).
    #[arg(long)]
    thrust_max: Option<f64>,
    /// Maximum roll/pitch rate (rad/s).
    #[arg(long)]
    omega_xy_max: Option<f64>,
    /// Maximum yaw rate (rad/s).
    #[arg(long)]
    omega_z_max: Option<f64>,
    /// Largest single-rotor thrust (N).
    #[arg(long)]
    rotor_thrust_max: Option<f64>,
}

impl VehicleArgs {
    /// Whether any vehicle flag or file was given.
    pub fn is_set(&self) -> bool {
        self.vehicle.is_some()
            || [
                self.v_max,
                self.thrust_min,
                self.thrust_max,
                self.omega_xy_max,
                self.omega_z_max,
                self.rotor_thrust_max,
            ]
            .iter()
            .any(Option::is_some)
    }

    /// `base` with the file and the flags applied. When any was given the result is checked here
    /// and an invalid one is refused naming the flags and file it came from (a vehicle from a
    /// problem file alone is checked with its problem, which names `vehicle.<field>`).
    pub fn apply(&self, base: Quadrotor) -> Result<Quadrotor> {
        let mut q = match &self.vehicle {
            Some(path) => {
                let q = read_json::<Quadrotor>(path)?;
                q.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                q
            }
            None => base,
        };
        let mut given = Vec::new();
        for (name, flag, field) in [
            ("--v-max", self.v_max, &mut q.v_max),
            ("--thrust-min", self.thrust_min, &mut q.thrust_min),
            ("--thrust-max", self.thrust_max, &mut q.thrust_max),
            ("--omega-xy-max", self.omega_xy_max, &mut q.omega_xy_max),
            ("--omega-z-max", self.omega_z_max, &mut q.omega_z_max),
            ("--rotor-thrust-max", self.rotor_thrust_max, &mut q.rotor_thrust_max),
        ] {
            if let Some(v) = flag {
                *field = v;
                given.push(format!("{name} {v}"));
            }
        }
        if !given.is_empty()
            && let Err(e) = q.validate()
        {
            let from = match &self.vehicle {
                Some(path) => format!("{} with {}", path.display(), given.join(", ")),
                None => given.join(", "),
            };
            bail!("the vehicle limits ({from}) are invalid: {e}");
        }
        Ok(q)
    }
}
