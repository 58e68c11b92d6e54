//! A show's exports, in one folder: `show.skyc` with every drone (its trajectory and its colour
//! as a light program) and, per drone, named by it, its full-state CSV (with the CSV's
//! `.meta.json`), its Crazyflie polynomial CSV and its aerodm trajectory JSON.

use std::path::{Path, PathBuf};

use super::Colour;
use crate::export::skyc::{ShowDrone, write_show};
use crate::export::{ExportError, Format, Options, export};
use crate::io::{FileError, write_atomic};
use crate::optim::TrajectoryFile;

/// The name of the show archive in the export folder.
pub const SKYC_NAME: &str = "show.skyc";

/// One drone to export.
#[derive(Debug, Clone)]
pub struct DroneExport {
    /// Its name.
    pub name: String,
    /// Its colour.
    pub colour: Colour,
    /// Its flight, from the show's start.
    pub file: TrajectoryFile,
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The files, the archive first.
    pub files: Vec<PathBuf>,
    /// Each drone's file stem, in order.
    pub stems: Vec<String>,
    /// What the writers noted.
    pub notes: Vec<String>,
}

/// A file-name stem for each drone: its name with anything but letters, digits, `-` and `_`
/// made `_`, and a number added where two would be the same.
pub fn stems(names: &[&str]) -> Vec<String> {
    let mut out: Vec<String> = Vec::with_capacity(names.len());
    for (i, n) in names.iter().enumerate() {
        let mut s: String =
            n.chars().map(|c| if c.is_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
        if s.is_empty() || s.starts_with('.') {
            s = format!("drone_{}", i + 1);
        }
        let taken = |s: &str| out.iter().any(|o| o.eq_ignore_ascii_case(s));
        if taken(&s) {
            let base = s.clone();
            let mut k = 2;
            while taken(&format!("{base}_{k}")) {
                k += 1;
            }
            s = format!("{base}_{k}");
        }
        out.push(s);
    }
    out
}

/// The files an export of drones with these stems writes into `dir`, the archive first.
pub fn files(dir: &Path, stems: &[String]) -> Vec<PathBuf> {
    let mut out = vec![dir.join(SKYC_NAME)];
    for s in stems {
        for f in [Format::Json, Format::Csv, Format::Crazyflie] {
            out.push(dir.join(format!("{s}.{}", f.extension())));
        }
        out.push(crate::export::state_csv::sidecar_path(&dir.join(format!("{s}.{}", Format::Csv.extension()))));
    }
    out
}

/// Writes every export of `drones` into `dir` (made if missing). Nothing is written when one
/// of the files exists and `overwrite` is not set; `min_distance` (m, centre to centre) goes
/// into the archive's validation settings.
pub fn export_show(
    drones: &[DroneExport],
    title: &str,
    min_distance: f64,
    dir: &Path,
    options: &Options,
    overwrite: bool,
) -> Result<Written, ExportError> {
    let names: Vec<&str> = drones.iter().map(|d| d.name.as_str()).collect();
    let stems = stems(&names);
    let all = files(dir, &stems);
    if !overwrite && let Some(p) = all.iter().find(|p| p.exists()) {
        return Err(FileError::Exists { path: p.clone() }.into());
    }
    for d in drones {
        crate::export::validate(&d.file, &format!("drone {:?}", d.name))?;
    }
    std::fs::create_dir_all(dir).map_err(|source| FileError::Write { path: dir.to_path_buf(), source })?;
    let mut notes = Vec::new();
    for (d, stem) in drones.iter().zip(&stems) {
        for f in [Format::Json, Format::Csv, Format::Crazyflie] {
            let out = dir.join(format!("{stem}.{}", f.extension()));
            let s = export(&d.file, &format!("drone {:?}", d.name), f, &out, options, true)?;
            notes.extend(s.notes.into_iter().map(|n| format!("{}: {n}", out.display())));
        }
    }
    let skyc: Vec<ShowDrone<'_>> =
        drones.iter().map(|d| ShowDrone { name: &d.name, file: &d.file, colour: Some(d.colour.0) }).collect();
    let (bytes, summary) = write_show(&skyc, options.tolerance, min_distance, title)?;
    write_atomic(&all[0], &bytes, true)?;
    notes.extend(summary.notes.into_iter().map(|n| format!("{}: {n}", all[0].display())));
    Ok(Written { files: all, stems, notes })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stems_are_file_names_and_distinct() {
        let s = stems(&["lead", "left wing", "left_wing", "../x", "", "Show", "LEAD"]);
        assert_eq!(s, ["lead", "left_wing", "left_wing_2", "___x", "drone_5", "Show", "LEAD_2"]);
    }
}
