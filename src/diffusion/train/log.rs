//! A run directory's files and its CSV log with the loss-curve plot.

use std::path::{Path, PathBuf};

/// Files of a run directory.
pub struct RunFiles {
    /// `checkpoint.safetensors`.
    pub checkpoint: PathBuf,
    /// `log.csv`.
    pub log: PathBuf,
    /// `loss.png`.
    pub plot: PathBuf,
    /// `config.json` (the run's configuration).
    pub config: PathBuf,
}

impl RunFiles {
    /// The files under `dir`.
    pub fn new(dir: &Path) -> RunFiles {
        RunFiles {
            checkpoint: dir.join("checkpoint.safetensors"),
            log: dir.join("log.csv"),
            plot: dir.join("loss.png"),
            config: dir.join("config.json"),
        }
    }
}

pub(super) const LOG_HEADER: &str = "step,lr,train_loss,validation_loss,samples_per_second,train_seconds";

/// Reads the CSV log's rows `(step, train_loss, validation_loss)`.
pub fn read_log(path: &Path) -> Vec<(usize, f64, f64)> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.first()?.parse().ok()?,
                f.get(2)?.parse().unwrap_or(f64::NAN),
                f.get(3)?.parse().unwrap_or(f64::NAN),
            ))
        })
        .collect()
}

/// Draws the loss curves of a log.
pub fn plot_log(log: &Path, png: &Path, title: &str) -> Result<(), crate::io::FileError> {
    let rows = read_log(log);
    let train: Vec<(f64, f64)> = rows.iter().filter(|r| r.1.is_finite()).map(|r| (r.0 as f64, r.1)).collect();
    let val: Vec<(f64, f64)> = rows.iter().filter(|r| r.2.is_finite()).map(|r| (r.0 as f64, r.2)).collect();
    let mut cv = crate::plot::Canvas::new(900, 500);
    let series = [
        crate::plot::Series { label: "training loss", points: &train, color: crate::plot::colors::SERIES[0] },
        crate::plot::Series { label: "validation loss (EMA)", points: &val, color: crate::plot::colors::SERIES[1] },
    ];
    crate::plot::line_chart(&mut cv, (0, 0, 900, 500), title, "step", &series, true);
    cv.save(png)
}
