//! The trajectory file written by `aerodm optimize` and read by later stages (export, editor).

use serde::{Deserialize, Serialize};

use super::report::Report;
use crate::flight::Quadrotor;
use crate::minco::Trajectory;

/// Format tag of [`TrajectoryFile`].
pub const TRAJECTORY_FORMAT: &str = "aerodm.trajectory";

/// An optimized trajectory with the vehicle it was made for and its post-check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryFile {
    /// Always [`TRAJECTORY_FORMAT`].
    pub format: String,
    /// Version of this layout.
    pub version: u32,
    /// aerodm version that wrote it.
    pub aerodm: String,
    /// The vehicle and limits.
    pub vehicle: Quadrotor,
    /// The trajectory: pieces with durations and ascending-power coefficients (x, y, z).
    pub trajectory: Trajectory,
    /// The post-check.
    pub report: Report,
    /// The problem it was optimized from (with its settings), to reproduce it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub problem: Option<super::Problem>,
    /// The seed of the randomness that produced it. The optimizer itself is deterministic
    /// (`null`); routines sampled by the diffusion model record their sampler seed here.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl TrajectoryFile {
    /// Wraps a solved trajectory.
    pub fn new(vehicle: Quadrotor, trajectory: Trajectory, report: Report) -> Self {
        TrajectoryFile {
            format: TRAJECTORY_FORMAT.to_string(),
            version: 1,
            aerodm: env!("CARGO_PKG_VERSION").to_string(),
            vehicle,
            trajectory,
            report,
            problem: None,
            seed: None,
        }
    }

    /// Records the problem the trajectory came from.
    pub fn with_problem(mut self, problem: super::Problem) -> Self {
        self.problem = Some(problem);
        self
    }

    /// Checks what every reader of the file relies on: its format and version, at least one
    /// piece, each piece's duration finite and > 0 with between 1 and [`MAX_COEFFS`]
    /// coefficients, each term `c_k τ^k` within [`MAX_TERM`] m over its piece (so every
    /// position and derivative is finite), the whole flight at most [`MAX_DURATION`] s, the yaw
    /// knots finite, and the vehicle valid. The first field that fails is named.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad =
            |field: String, expected: &str, got: String| Err(FieldError { field, expected: expected.into(), got });
        if self.format != TRAJECTORY_FORMAT {
            return bad("format".into(), &format!("\"{TRAJECTORY_FORMAT}\""), format!("{:?}", self.format));
        }
        if self.version != 1 {
            return bad("version".into(), "1 (this aerodm writes and reads version 1)", self.version.to_string());
        }
        if self.trajectory.pieces.is_empty() {
            return bad("trajectory.pieces".into(), "at least one piece", "none".into());
        }
        for (i, p) in self.trajectory.pieces.iter().enumerate() {
            if !(p.duration.is_finite() && p.duration > 0.0 && p.duration <= MAX_DURATION) {
                return bad(
                    format!("trajectory.pieces[{i}].duration"),
                    &format!("a duration in (0, {MAX_DURATION}] s"),
                    p.duration.to_string(),
                );
            }
            if p.coeffs.is_empty() || p.coeffs.len() > MAX_COEFFS {
                return bad(
                    format!("trajectory.pieces[{i}].coeffs"),
                    &format!("1 to {MAX_COEFFS} coefficients (a polynomial of degree < {MAX_COEFFS})"),
                    p.coeffs.len().to_string(),
                );
            }
            for (k, c) in p.coeffs.iter().enumerate() {
                if !c.iter().all(|x| x.is_finite()) {
                    return bad(format!("trajectory.pieces[{i}].coeffs[{k}]"), "finite numbers", format!("{c:?}"));
                }
                if c.amax() * p.duration.powi(k as i32) > MAX_TERM {
                    return bad(
                        format!("trajectory.pieces[{i}].coeffs[{k}]"),
                        &format!("a term within {MAX_TERM:e} m over the piece (|c| · duration^{k})"),
                        format!("{c:?}"),
                    );
                }
            }
        }
        let duration = self.trajectory.duration();
        if duration > MAX_DURATION {
            return bad(
                "trajectory.pieces".into(),
                &format!("a flight of at most {MAX_DURATION} s (an hour: longer than any battery)"),
                format!("{duration} s"),
            );
        }
        let knots = self.trajectory.pieces.len() + 1;
        if !self.trajectory.yaw.is_empty() && self.trajectory.yaw.len() != knots {
            return bad(
                "trajectory.yaw".into(),
                &format!("no knots or one per piece boundary ({knots})"),
                self.trajectory.yaw.len().to_string(),
            );
        }
        if let Some((k, y)) = self.trajectory.yaw.iter().enumerate().find(|(_, y)| !y.is_finite()) {
            return bad(format!("trajectory.yaw[{k}]"), "a finite angle", y.to_string());
        }
        self.vehicle.validate().map_err(|e| FieldError {
            field: format!("vehicle.{}", e.field),
            expected: e.expected.into(),
            got: e.value.to_string(),
        })
    }

    /// Reads and [validates](Self::validate) a trajectory file; errors name the file and field.
    pub fn read(path: &std::path::Path) -> Result<TrajectoryFile, crate::io::FileError> {
        Self::parse(
            path,
            &std::fs::read_to_string(path)
                .map_err(|source| crate::io::FileError::Read { path: path.to_path_buf(), source })?,
        )
    }

    /// Parses and [validates](Self::validate) the text of a trajectory file from `path`.
    pub fn parse(path: &std::path::Path, text: &str) -> Result<TrajectoryFile, crate::io::FileError> {
        let file: TrajectoryFile = crate::io::parse_json(path, text)?;
        file.validate()
            .map_err(|e| crate::io::FileError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        Ok(file)
    }
}

/// The longest flight a trajectory file may hold (s).
pub const MAX_DURATION: f64 = 3600.0;
/// The most coefficients of a piece (MINCO's pieces have 6 or 8).
pub const MAX_COEFFS: usize = 16;
/// The largest term `|c_k| τ^k` of a piece's polynomial over its duration (m).
pub const MAX_TERM: f64 = 1e6;

/// A field of a file that is out of its valid range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: expected {expected}, got {got}")]
pub struct FieldError {
    /// The field's path in the file.
    pub field: String,
    /// What was expected.
    pub expected: String,
    /// What was found.
    pub got: String,
}
