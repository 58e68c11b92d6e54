//! Crazyflie / `uav_trajectories` polynomial CSV (`docs/reference/formats.md` §2.4, §2.9): a header line, then
//! one row per piece — `Duration`, then 8 ascending-power coefficients each for x, y, z and yaw
//! in local piece time. Pieces of degree ≤ 7 (MINCO s = 3 and 4 give 5 and 7) are written
//! exactly; a higher-degree piece is refitted by least squares on 64 Chebyshev nodes and the
//! error reported. The yaw row is the trajectory's yaw reference, a cubic per piece.

use std::fmt::Write;

use nalgebra::{DMatrix, DVector, Vector3};

use super::Summary;
use crate::minco::Piece;
use crate::optim::TrajectoryFile;

/// Uncompressed pieces the firmware's trajectory memory holds (4 KB / 132 B).
pub const FIRMWARE_PIECES: usize = 31;

/// The header the readers skip.
pub fn header() -> String {
    let mut h = String::from("Duration");
    for axis in ["x", "y", "z", "yaw"] {
        for k in 0..8 {
            let _ = write!(h, ",{axis}^{k}");
        }
    }
    h
}

/// Coefficients of `q(s) = p(tau + s)` for a 1-D polynomial (ascending).
fn shift_1d(c: &[f64], tau: f64) -> Vec<f64> {
    let n = c.len();
    (0..n)
        .map(|k| {
            (k..n)
                .map(|j| {
                    let binom = (0..k).fold(1.0, |b, i| b * (j - i) as f64 / (i + 1) as f64);
                    binom * c[j] * tau.powi((j - k) as i32)
                })
                .sum()
        })
        .collect()
}

/// Eight coefficients per axis for a piece: exact when its degree is ≤ 7, else a
/// least-squares fit; returns them and the fit's max position error.
fn eight(piece: &Piece) -> ([[f64; 8]; 3], f64) {
    let mut out = [[0.0; 8]; 3];
    if piece.coeffs.len() <= 8 {
        for (k, c) in piece.coeffs.iter().enumerate() {
            for a in 0..3 {
                out[a][k] = c[a];
            }
        }
        return (out, 0.0);
    }
    let nodes: Vec<f64> = (0..64)
        .map(|i| 0.5 * piece.duration * (1.0 - (std::f64::consts::PI * (i as f64 + 0.5) / 64.0).cos()))
        .collect();
    let a = DMatrix::from_fn(nodes.len(), 8, |r, k| nodes[r].powi(k as i32));
    let svd = a.clone().svd(true, true);
    let mut err = 0.0_f64;
    for axis in 0..3 {
        let b = DVector::from_iterator(nodes.len(), nodes.iter().map(|&t| piece.eval(t, 0)[axis]));
        if let Ok(x) = svd.solve(&b, 1e-12) {
            for k in 0..8 {
                out[axis][k] = x[k];
            }
            err = err.max((a.clone() * x - b).amax());
        }
    }
    (out, err)
}

/// Writes the CSV, splitting pieces longer than `max_piece` (and a lone piece, which one
/// reader cannot load) exactly in time.
pub fn write(file: &TrajectoryFile, max_piece: f64) -> (Vec<u8>, Summary) {
    let traj = &file.trajectory;
    let mut notes = Vec::new();
    // (piece, yaw coefficients in its local time)
    let mut rows: Vec<(Piece, Vec<f64>)> = Vec::new();
    let single = traj.pieces.len() == 1;
    for (i, p) in traj.pieces.iter().enumerate() {
        let (a, b) = (
            traj.yaw.get(i).copied().unwrap_or(0.0),
            traj.yaw.get(i + 1).copied().unwrap_or(traj.yaw.get(i).copied().unwrap_or(0.0)),
        );
        let d = b - a;
        let t = p.duration;
        let yaw = vec![a, 0.0, 3.0 * d / (t * t), -2.0 * d / (t * t * t)];
        let parts = ((t / max_piece).ceil() as usize).max(if single { 2 } else { 1 });
        if parts > 1 {
            notes.push(format!("piece {i} ({t:.3} s) split into {parts} exact parts"));
        }
        let h = t / parts as f64;
        for k in 0..parts {
            let tau = k as f64 * h;
            let mut q = p.shifted(tau);
            q.duration = h;
            rows.push((q, shift_1d(&yaw, tau)));
        }
    }
    if rows.len() > FIRMWARE_PIECES {
        notes.push(format!("{} pieces exceed the firmware's ~{FIRMWARE_PIECES}-piece (4 KB) trajectory memory: upload in parts or use the compressed format", rows.len()));
    }
    let mut out = header();
    out.push('\n');
    let mut max_fit = 0.0_f64;
    let mut max_err = 0.0_f64;
    let mut t0 = 0.0;
    for (piece, yaw) in &rows {
        let (c, fit) = eight(piece);
        max_fit = max_fit.max(fit);
        let mut line = format!("{}", piece.duration);
        for axis in c.iter() {
            for v in axis {
                let _ = write!(line, ",{v}");
            }
        }
        for k in 0..8 {
            let _ = write!(line, ",{}", yaw.get(k).copied().unwrap_or(0.0));
        }
        out.push_str(&line);
        out.push('\n');
        // Evaluate what was written against the trajectory.
        for s in 0..=50 {
            let tl = piece.duration * s as f64 / 50.0;
            let w = Vector3::from_fn(|a, _| c[a].iter().rev().fold(0.0, |acc, &x| acc * tl + x));
            max_err = max_err.max((w - traj.eval(t0 + tl, 0)).norm());
        }
        t0 += piece.duration;
    }
    if max_fit > 0.0 {
        notes.push(format!("pieces of degree > 7 refitted by least squares, max error {max_fit:.2e} m"));
    }
    (out.into_bytes(), Summary { items: rows.len(), max_error: max_err, notes })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn low_degree_is_exact_and_high_degree_is_refitted_with_its_error() {
        let exact = Piece { duration: 1.5, coeffs: (0..8).map(|k| Vector3::new(0.1 * k as f64, 1.0, -0.2)).collect() };
        let (c, err) = eight(&exact);
        assert_eq!(err, 0.0);
        assert_eq!(c[0][7], exact.coeffs[7].x, "copied, not refitted");
        // Degree 9: cannot be written exactly; the refit's error is measured, small for a
        // smooth piece, and what is reported matches an independent evaluation.
        let high = Piece {
            duration: 1.0,
            coeffs: (0..10).map(|k| Vector3::new(1.0 / (k + 1) as f64, 0.0, if k == 9 { 0.5 } else { 0.0 })).collect(),
        };
        let (c, err) = eight(&high);
        assert!(err > 0.0 && err < 1e-2, "{err}");
        let mut worst = 0.0_f64;
        for s in 0..=200 {
            let t = s as f64 / 200.0;
            let w = Vector3::from_fn(|a, _| c[a].iter().rev().fold(0.0, |acc, &x| acc * t + x));
            worst = worst.max((w - high.eval(t, 0)).amax());
        }
        assert!(worst <= 2.0 * err + 1e-12, "{worst} vs reported {err}");
        let shifted = shift_1d(&[1.0, 2.0, 3.0], 0.5);
        let p = |t: f64| 1.0 + 2.0 * t + 3.0 * t * t;
        assert!((shifted[0] + shifted[1] * 0.25 + shifted[2] * 0.0625 - p(0.75)).abs() < 1e-12);
    }
}
