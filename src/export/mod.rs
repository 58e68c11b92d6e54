//! Exports that real consumers load, each written from the optimized [`Trajectory`]'s
//! polynomials (`docs/reference/formats.md` gives each format as its consumer parses it):
//!
//! * [`state_csv`]: full-state CSV at a chosen rate, RPG/agilicious column names;
//! * [`crazyflie`]: `uav_trajectories` / Crazyswarm polynomial CSV, exact for degree ≤ 7;
//! * [`skyc`]: Skybrush compiled show, cubic Bézier segments fitted to a tolerance;
//! * aerodm JSON: the [`TrajectoryFile`] itself (trajectory, the problem it came from, vehicle,
//!   report, version).
//!
//! [`gate`] says whether a trajectory may go to a drone: every limit re-checked and its simulated
//! flight tracked.
//!
//! [`Trajectory`]: crate::minco::Trajectory

pub mod crazyflie;
pub mod gate;
pub mod skyc;
pub mod state_csv;

use std::path::Path;

use crate::io::{FileError, write_atomic};
use crate::optim::TrajectoryFile;

/// Export formats (`aerodm export --format`; a routine's last export names one in lowercase).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Full-state CSV.
    Csv,
    /// Crazyflie polynomial CSV.
    Crazyflie,
    /// Skybrush `.skyc`.
    Skyc,
    /// aerodm JSON.
    Json,
}

impl Format {
    /// Every format, in menu order.
    pub const ALL: [Format; 4] = [Format::Csv, Format::Crazyflie, Format::Skyc, Format::Json];

    /// The file-name ending of the format (after the dot).
    pub fn extension(self) -> &'static str {
        match self {
            Format::Csv => "csv",
            Format::Crazyflie => "cf.csv",
            Format::Skyc => "skyc",
            Format::Json => "traj.json",
        }
    }

    /// What a person calls it.
    pub fn label(self) -> &'static str {
        match self {
            Format::Csv => "Full-state CSV",
            Format::Crazyflie => "Crazyflie polynomial CSV",
            Format::Skyc => "Skybrush show (.skyc)",
            Format::Json => "aerodm trajectory JSON",
        }
    }

    /// `name` with the format's ending in place of any export ending it has (`show.cf.csv` →
    /// `show.skyc`); a name with no ending gets one.
    pub fn file_name(self, name: &str) -> String {
        let mut stem = name;
        // The longest known ending first (`cf.csv` before `csv`).
        let mut ends: Vec<&str> = Format::ALL.iter().map(|f| f.extension()).collect();
        ends.push("json");
        ends.sort_by_key(|e| std::cmp::Reverse(e.len()));
        for e in ends {
            if let Some(s) = stem.strip_suffix(e).and_then(|s| s.strip_suffix('.'))
                && !s.is_empty()
            {
                stem = s;
                break;
            }
        }
        format!("{stem}.{}", self.extension())
    }
}

/// Options of the writers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Full-state CSV sample rate (Hz).
    pub rate_hz: f64,
    /// Skybrush Bézier fit tolerance (m).
    pub tolerance: f64,
    /// Longest Crazyflie piece (s); longer pieces are split exactly.
    pub max_piece_duration: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options { rate_hz: 100.0, tolerance: 1e-3, max_piece_duration: 60.0 }
    }
}

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The input is not a trajectory this version can export.
    #[error("{path}: `{field}`: expected {expected}, got {got}")]
    Input {
        /// The trajectory file.
        path: String,
        /// The field.
        field: String,
        /// What was expected.
        expected: String,
        /// What was found.
        got: String,
    },
    /// An option is out of range.
    #[error("`{0}`")]
    Option(String),
    /// Writing failed.
    #[error(transparent)]
    File(#[from] FileError),
    /// Building the archive failed.
    #[error("building the archive: {0}")]
    Archive(String),
}

/// What an export did, for the user.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Rows, pieces or segments written.
    pub items: usize,
    /// Largest position error of the written representation against the trajectory (m).
    pub max_error: f64,
    /// Notes (splits, firmware limits).
    pub notes: Vec<String>,
}

/// Checks that a trajectory file can be exported ([`TrajectoryFile::validate`]).
pub fn validate(file: &TrajectoryFile, origin: &str) -> Result<(), ExportError> {
    file.validate().map_err(|e| ExportError::Input {
        path: origin.to_string(),
        field: e.field,
        expected: e.expected,
        got: e.got,
    })
}

/// Writes `file` in `format` to `out` atomically (refusing to replace an existing file unless
/// `overwrite`); `origin` names the input in errors.
pub fn export(
    file: &TrajectoryFile,
    origin: &str,
    format: Format,
    out: &Path,
    options: &Options,
    overwrite: bool,
) -> Result<Summary, ExportError> {
    validate(file, origin)?;
    if !(options.rate_hz.is_finite() && options.rate_hz > 0.0 && options.rate_hz <= 10_000.0) {
        return Err(ExportError::Option(format!("--rate: expected a rate in (0, 10000] Hz, got {}", options.rate_hz)));
    }
    if !(options.tolerance.is_finite() && options.tolerance >= 1e-6) {
        return Err(ExportError::Option(format!("--tolerance: expected at least 1e-6 m, got {}", options.tolerance)));
    }
    if !(options.max_piece_duration.is_finite() && options.max_piece_duration > 0.0) {
        return Err(ExportError::Option(format!(
            "--max-piece-duration: expected > 0 s, got {}",
            options.max_piece_duration
        )));
    }
    if !overwrite && out.exists() {
        return Err(FileError::Exists { path: out.to_path_buf() }.into());
    }
    let sidecar = state_csv::sidecar_path(out);
    if format == Format::Csv && !overwrite && sidecar.exists() {
        return Err(FileError::Exists { path: sidecar }.into());
    }
    let (bytes, summary) = match format {
        Format::Csv => {
            let (csv, meta, summary) = state_csv::write(file, options.rate_hz);
            write_atomic(&sidecar, &meta, overwrite)?;
            (csv, summary)
        }
        Format::Crazyflie => crazyflie::write(file, options.max_piece_duration),
        Format::Skyc => skyc::write(file, options.tolerance)?,
        Format::Json => {
            let text = serde_json::to_string_pretty(file).map_err(|e| ExportError::Archive(e.to_string()))?;
            (text.into_bytes(), Summary { items: file.trajectory.pieces.len(), max_error: 0.0, notes: vec![] })
        }
    };
    write_atomic(out, &bytes, overwrite)?;
    let mut summary = summary;
    let traj = &file.trajectory;
    let end_speed = traj.eval(traj.duration(), 1).norm();
    if end_speed >= state_csv::AT_REST && format != Format::Csv {
        summary.notes.push(format!(
            "the trajectory ends moving at {end_speed:.2} m/s: a drone flying the file must be stopped by other means"
        ));
    }
    Ok(summary)
}
