//! `aerodm dataset plot`: one PNG per maneuver (examples in a 3-D oblique view, body axes
//! every few frames, history in orange) and a PNG of the primitive length histograms.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::manifest::Dataset;
use super::{NO_ACTION, Primitive};
use crate::base::{frame_pos, frame_rot};
use crate::io::FileError;
use crate::maneuver::classify::Classifier;
use crate::plot::{Canvas, View, colors};

/// Draws one primitive into a panel of the canvas.
pub fn draw_primitive(cv: &mut Canvas, rect: (f64, f64, f64, f64), p: &Primitive, title: &str, axis_every: usize) {
    let hist: Vec<Vector3<f64>> = p.history.iter().map(frame_pos).collect();
    let real: Vec<Vector3<f64>> = p.real_frames().iter().map(frame_pos).collect();
    let mut all = hist.clone();
    all.extend(&real);
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for q in &all {
        lo = lo.inf(q);
        hi = hi.sup(q);
    }
    let mut with_axes = all.clone();
    with_axes.push(lo - Vector3::repeat(0.6));
    with_axes.push(hi + Vector3::repeat(0.6));
    let inner = (rect.0, rect.1 + 24.0, rect.2, rect.3 - 24.0);
    let view = View::fit(&with_axes, inner, -1.1, 0.35);
    view.ground(cv, lo - Vector3::repeat(0.5), hi + Vector3::repeat(0.5), lo.z - 0.5, 1.0);
    // Drop lines to the ground every few frames give the depth cue.
    for q in real.iter().step_by(axis_every) {
        cv.line(view.project(q), view.project(&Vector3::new(q.x, q.y, lo.z - 0.5)), colors::GRID, 1);
    }
    for w in hist.windows(2) {
        cv.line(view.project(&w[0]), view.project(&w[1]), colors::ORANGE, 3);
    }
    // The path coloured by attitude: grey upright, purple banked beyond 60°, red inverted
    // (thrust below the horizon), so a maneuver's attitude signature is visible in print.
    let mut prev = hist.last().copied();
    for (q, f) in real.iter().zip(p.real_frames()) {
        let up = frame_rot(f)[(2, 2)];
        let c = if up < -0.1 {
            colors::RED
        } else if up < 0.5 {
            colors::SERIES[4]
        } else {
            colors::GREY
        };
        if let Some(a) = prev {
            cv.line(view.project(&a), view.project(q), c, 3);
        }
        prev = Some(*q);
    }
    for f in p.real_frames().iter().step_by(axis_every) {
        let (q, r) = (frame_pos(f), frame_rot(f));
        for (axis, c, len) in [(0, colors::RED, 0.35), (1, colors::GREEN, 0.35), (2, colors::BLUE, 0.55)] {
            let tip = q + r.column(axis) * len;
            cv.line(view.project(&q), view.project(&tip), c, 2);
        }
    }
    cv.dot(view.project(&Vector3::zeros()), 4.0, colors::BLACK);
    if let Some(t) = real.last() {
        cv.dot(view.project(t), 5.0, colors::SERIES[4]);
    }
    cv.text(rect.0 as i64 + 8, rect.1 as i64 + 6, title, 1, colors::BLACK);
}

/// Writes the figures into `out`; returns the files written.
pub fn plot(ds: &Dataset, classifier: &Classifier, out: &Path) -> Result<Vec<PathBuf>, FileError> {
    std::fs::create_dir_all(out).map_err(|e| FileError::Write { path: out.to_path_buf(), source: e })?;
    let r = &ds.records;
    // The first record of each trajectory is its designed window, unrotated.
    let mut firsts: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    let mut seen = std::collections::HashSet::new();
    for i in 0..r.len() {
        if seen.insert(r.trajectory[i]) {
            firsts.entry(r.action[i]).or_default().push(i);
        }
    }
    let mut written = Vec::new();
    let (cols, rows, pw, ph) = (3usize, 2usize, 520.0, 440.0);
    for m in &ds.config.maneuvers {
        let Some(idx) = firsts.get(&m.id) else { continue };
        let mut cv = Canvas::new((cols as f64 * pw) as u32, (rows as f64 * ph + 40.0) as u32);
        cv.text(12, 10, &format!("{} - history orange, path grey upright, purple banked over 60°, red inverted, body x red, y green, z blue", m.title), 2, colors::BLACK);
        let step = (idx.len() / (cols * rows)).max(1);
        for (slot, &i) in idx.iter().step_by(step).take(cols * rows).enumerate() {
            let p = r.get(i);
            let (cx, cy) = ((slot % cols) as f64 * pw, 40.0 + (slot / cols) as f64 * ph);
            let t = p.target;
            let title = format!(
                "target ({:.1}, {:.1}, {:.1}) m, {} frames, classified: {}",
                t[0],
                t[1],
                t[2],
                p.length,
                classifier.classify(&p.flown_frames())
            );
            draw_primitive(&mut cv, (cx, cy, pw, ph), &p, &title, 3);
        }
        let path = out.join(format!("{}.png", m.name));
        cv.save(&path)?;
        written.push(path);
    }
    // Length histograms, one row per class.
    let mut classes: Vec<(String, u32)> = ds.config.maneuvers.iter().map(|m| (m.title.clone(), m.id)).collect();
    classes.push(("Transit (negatives)".into(), NO_ACTION));
    let (w, row_h) = (900i64, 150i64);
    let mut cv = Canvas::new(w as u32, (row_h * classes.len() as i64 + 50) as u32);
    cv.text(12, 10, "primitive length (frames of 0.1 s), all primitives", 2, colors::BLACK);
    for (row, (name, id)) in classes.iter().enumerate() {
        let mut h = [0u64; 60];
        for i in 0..r.len() {
            if r.action[i] == *id {
                h[(r.length[i].clamp(1, 60) - 1) as usize] += 1;
            }
        }
        let top = 45 + row as i64 * row_h;
        let max = h.iter().copied().max().unwrap_or(0).max(1);
        let (x0, bw, bh) = (200i64, 11i64, row_h - 40);
        cv.text(12, top + bh / 2, name, 1, colors::BLACK);
        for (k, &c) in h.iter().enumerate() {
            let hh = (c as f64 / max as f64 * bh as f64).round() as i64;
            cv.rect(x0 + k as i64 * bw, top + bh - hh, x0 + k as i64 * bw + bw - 1, top + bh, colors::BLUE);
        }
        cv.line(((x0) as f64, (top + bh) as f64), ((x0 + 60 * bw) as f64, (top + bh) as f64), colors::BLACK, 1);
        for l in [1, 10, 20, 30, 40, 50, 60] {
            let x = x0 + (l - 1) * bw + bw / 2;
            cv.text(x - 6, top + bh + 5, &l.to_string(), 1, colors::BLACK);
        }
        cv.text(x0 + 60 * bw + 8, top, &format!("max {max}"), 1, colors::GREY);
    }
    let path = out.join("lengths.png");
    cv.save(&path)?;
    written.push(path);
    Ok(written)
}
