//! A small raster canvas for the reports the command line writes as PNG (dataset figures,
//! loss curves): anti-aliasing-free lines, dots, rectangles, a 5×7 bitmap font, line charts
//! with axes, and a 3-D projection. No fonts or system libraries needed.

use image::{Rgb, RgbImage};
use nalgebra::Vector3;

/// Colours used across the reports.
pub mod colors {
    use image::Rgb;
    /// Page background.
    pub const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
    /// Text and axes.
    pub const BLACK: Rgb<u8> = Rgb([20, 20, 20]);
    /// Grid lines.
    pub const GRID: Rgb<u8> = Rgb([225, 225, 225]);
    /// Body x-axis.
    pub const RED: Rgb<u8> = Rgb([215, 40, 40]);
    /// Body y-axis.
    pub const GREEN: Rgb<u8> = Rgb([30, 150, 60]);
    /// Body z-axis (thrust).
    pub const BLUE: Rgb<u8> = Rgb([40, 80, 220]);
    /// Path.
    pub const GREY: Rgb<u8> = Rgb([110, 110, 110]);
    /// History.
    pub const ORANGE: Rgb<u8> = Rgb([240, 140, 20]);
    /// A palette for several series.
    pub const SERIES: [Rgb<u8>; 6] = [
        Rgb([40, 80, 220]),
        Rgb([215, 40, 40]),
        Rgb([30, 150, 60]),
        Rgb([240, 140, 20]),
        Rgb([140, 60, 180]),
        Rgb([20, 160, 170]),
    ];
}

/// 5×7 glyphs, one byte per row (bit 4 = leftmost column), for the characters of
/// [`GLYPH_CHARS`]; lowercase letters are drawn as uppercase.
const GLYPHS: [[u8; 7]; 52] = [
    [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E], // 0
    [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E], // 1
    [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F], // 2
    [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E], // 3
    [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02], // 4
    [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E], // 5
    [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E], // 6
    [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08], // 7
    [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E], // 8
    [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C], // 9
    [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11], // A
    [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E], // B
    [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E], // C
    [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C], // D
    [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F], // E
    [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10], // F
    [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F], // G
    [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11], // H
    [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E], // I
    [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C], // J
    [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11], // K
    [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F], // L
    [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11], // M
    [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11], // N
    [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E], // O
    [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10], // P
    [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D], // Q
    [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11], // R
    [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E], // S
    [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04], // T
    [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E], // U
    [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04], // V
    [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A], // W
    [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11], // X
    [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04], // Y
    [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F], // Z
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00], // space
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C], // .
    [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08], // ,
    [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00], // -
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F], // _
    [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00], // :
    [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00], // /
    [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02], // (
    [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08], // )
    [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03], // %
    [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00], // +
    [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00], // =
    [0x06, 0x09, 0x09, 0x06, 0x00, 0x00, 0x00], // °
    [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04], // ?
    [0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x00], // ×
    [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E], // [
];

/// The characters [`GLYPHS`] draws, in order.
const GLYPH_CHARS: &str = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ .,-_:/()%+=°?×[";

fn glyph(c: char) -> &'static [u8; 7] {
    let c = if c == ']' { '[' } else { c.to_ascii_uppercase() };
    let i = GLYPH_CHARS.chars().position(|g| g == c).unwrap_or(GLYPH_CHARS.chars().position(|g| g == '?').unwrap_or(0));
    &GLYPHS[i]
}

/// An image to draw on.
pub struct Canvas {
    /// The pixels.
    pub img: RgbImage,
}

impl Canvas {
    /// A white canvas.
    pub fn new(w: u32, h: u32) -> Self {
        Canvas { img: RgbImage::from_pixel(w, h, colors::WHITE) }
    }

    /// Sets one pixel (outside: ignored).
    pub fn put(&mut self, x: i64, y: i64, c: Rgb<u8>) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, c);
        }
    }

    /// A line of width `w` pixels (Bresenham with a square pen).
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), c: Rgb<u8>, w: i64) {
        if !(a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()) {
            return;
        }
        let (mut x0, mut y0, x1, y1) = (a.0.round() as i64, a.1.round() as i64, b.0.round() as i64, b.1.round() as i64);
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        let lo = -(w - 1) / 2;
        let mut steps = 0;
        loop {
            for ox in lo..lo + w {
                for oy in lo..lo + w {
                    self.put(x0 + ox, y0 + oy, c);
                }
            }
            if (x0 == x1 && y0 == y1) || steps > 20_000 {
                break;
            }
            steps += 1;
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    /// A filled disc.
    pub fn dot(&mut self, p: (f64, f64), r: f64, c: Rgb<u8>) {
        let ri = r.ceil() as i64;
        let (cx, cy) = (p.0.round() as i64, p.1.round() as i64);
        for dx in -ri..=ri {
            for dy in -ri..=ri {
                if ((dx * dx + dy * dy) as f64) <= r * r {
                    self.put(cx + dx, cy + dy, c);
                }
            }
        }
    }

    /// A filled rectangle `[x0, x1) × [y0, y1)`.
    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
        for x in x0.min(x1)..x0.max(x1) {
            for y in y0.min(y1)..y0.max(y1) {
                self.put(x, y, c);
            }
        }
    }

    /// Text with its top-left corner at `(x, y)`, each font pixel `scale` pixels.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: Rgb<u8>) {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            let ox = x + i as i64 * 6 * scale;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        self.rect(
                            ox + col * scale,
                            y + row as i64 * scale,
                            ox + (col + 1) * scale,
                            y + (row as i64 + 1) * scale,
                            c,
                        );
                    }
                }
            }
        }
    }

    /// Width in pixels of `s` at `scale`.
    pub fn text_width(s: &str, scale: i64) -> i64 {
        s.chars().count() as i64 * 6 * scale
    }

    /// Writes the PNG.
    pub fn save(&self, path: &std::path::Path) -> Result<(), crate::io::FileError> {
        let mut bytes = Vec::new();
        self.img
            .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
            .map_err(|e| crate::io::FileError::Write { path: path.to_path_buf(), source: std::io::Error::other(e) })?;
        crate::io::write_atomic(path, &bytes, true)
    }
}

/// "Nice" tick values covering `[lo, hi]`.
pub fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * step {
        // Rounded to the step's decimals so labels and tests see 0.3, not 0.30000000000000004.
        let decimals = (-step.log10().floor()).max(0.0) as i32;
        let r = 10f64.powi(decimals);
        out.push(if t.abs() < 1e-12 * step { 0.0 } else { (t * r).round() / r });
        t += step;
    }
    out
}

fn tick_label(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 1e-3) {
        format!("{v:.0e}")
    } else {
        format!("{}", (v * 1e6).round() / 1e6)
    }
}

/// `v` rounded to `digits` significant digits.
fn round_sig(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// Ticks of a log axis (in log10 units) at 1, 2 and 5 times the powers of ten inside
/// `[lo, hi]`; evenly spaced ticks where the span holds fewer than two of those.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    for e in (lo.floor() as i32 - 1)..=(hi.ceil() as i32) {
        for m in [1.0f64, 2.0, 5.0] {
            let t = (m * 10f64.powi(e)).log10();
            if t >= lo && t <= hi {
                out.push(t);
            }
        }
    }
    if out.len() < 2 { ticks(lo, hi, 5) } else { out }
}

/// One series of a line chart.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points `(x, y)`.
    pub points: &'a [(f64, f64)],
    /// Colour.
    pub color: Rgb<u8>,
}

/// A line chart in the rectangle `(x, y, w, h)` of the canvas, with axes, ticks, title and
/// legend; `log_y` plots `log10(y)` (non-positive values skipped).
pub fn line_chart(
    cv: &mut Canvas,
    rect: (i64, i64, i64, i64),
    title: &str,
    x_label: &str,
    series: &[Series<'_>],
    log_y: bool,
) {
    let (x, y, w, h) = rect;
    let (left, bottom, top, right) = (70, 40, 28, 12);
    let (px0, py0, pw, ph) = (x + left, y + top, w - left - right, h - top - bottom);
    let fy = |v: f64| if log_y { if v > 0.0 { v.log10() } else { f64::NAN } } else { v };
    let pts = series.iter().flat_map(|s| s.points.iter()).filter(|p| p.0.is_finite() && fy(p.1).is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for p in pts {
        x0 = x0.min(p.0);
        x1 = x1.max(p.0);
        y0 = y0.min(fy(p.1));
        y1 = y1.max(fy(p.1));
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
        y0 -= 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let to_px = |p: (f64, f64)| {
        (px0 as f64 + (p.0 - x0) / (x1 - x0) * pw as f64, (py0 + ph) as f64 - (fy(p.1) - y0) / (y1 - y0) * ph as f64)
    };
    cv.text(x + left, y + 6, title, 2, colors::BLACK);
    for t in ticks(x0, x1, 6) {
        let (tx, _) = to_px((t, 1.0));
        cv.line((tx, py0 as f64), (tx, (py0 + ph) as f64), colors::GRID, 1);
        let l = tick_label(t);
        cv.text(tx as i64 - Canvas::text_width(&l, 1) / 2, py0 + ph + 6, &l, 1, colors::BLACK);
    }
    let yticks = if log_y { log_ticks(y0, y1) } else { ticks(y0, y1, 5) };
    for t in yticks {
        let ty = (py0 + ph) as f64 - (t - y0) / (y1 - y0) * ph as f64;
        cv.line((px0 as f64, ty), ((px0 + pw) as f64, ty), colors::GRID, 1);
        let l = if log_y { tick_label(round_sig(10f64.powf(t), 3)) } else { tick_label(t) };
        cv.text(px0 - 6 - Canvas::text_width(&l, 1), ty as i64 - 3, &l, 1, colors::BLACK);
    }
    cv.line((px0 as f64, (py0 + ph) as f64), ((px0 + pw) as f64, (py0 + ph) as f64), colors::BLACK, 1);
    cv.line((px0 as f64, py0 as f64), (px0 as f64, (py0 + ph) as f64), colors::BLACK, 1);
    cv.text(px0 + pw / 2 - Canvas::text_width(x_label, 1) / 2, py0 + ph + 20, x_label, 1, colors::BLACK);
    for (i, s) in series.iter().enumerate() {
        let mut prev: Option<(f64, f64)> = None;
        for p in s.points {
            let q = to_px(*p);
            if q.1.is_finite() {
                if let Some(a) = prev {
                    cv.line(a, q, s.color, 2);
                } else if s.points.len() == 1 {
                    cv.dot(q, 2.0, s.color);
                }
                prev = Some(q);
            }
        }
        let ly = py0 + 6 + 12 * i as i64;
        cv.rect(px0 + pw - 150, ly, px0 + pw - 138, ly + 7, s.color);
        cv.text(px0 + pw - 132, ly, s.label, 1, colors::BLACK);
    }
}

/// One box of a [`box_plot`].
pub struct BoxGroup<'a> {
    /// Label under the box.
    pub label: &'a str,
    /// The values.
    pub values: &'a [f64],
    /// Colour.
    pub color: Rgb<u8>,
}

/// Quartiles, whiskers and outliers of `v` (in the plotted units): the box from the first to
/// the third quartile with the median, the whiskers at the most extreme values within 1.5 box
/// lengths of it (Tukey's rule), the values beyond them.
pub fn box_stats(v: &[f64]) -> Option<([f64; 5], Vec<f64>)> {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let (q1, med, q3) = (q(0.25), q(0.5), q(0.75));
    let iqr = q3 - q1;
    let lo = v.iter().copied().find(|x| *x >= q1 - 1.5 * iqr).unwrap_or(q1);
    let hi = v.iter().rev().copied().find(|x| *x <= q3 + 1.5 * iqr).unwrap_or(q3);
    let out = v.iter().copied().filter(|x| *x < lo || *x > hi).collect();
    Some(([lo, q1, med, q3, hi], out))
}

/// Box plots of `groups` side by side in the rectangle `(x, y, w, h)`, with title, y axis
/// (`log_y`: log10 of the values, non-positive ones dropped) and horizontal reference lines
/// `(value, label)`; up to 150 outliers per box drawn as dots (evenly among them).
pub fn box_plot(
    cv: &mut Canvas,
    rect: (i64, i64, i64, i64),
    title: &str,
    y_label: &str,
    groups: &[BoxGroup<'_>],
    log_y: bool,
    references: &[(f64, &str)],
) {
    let (x, y, w, h) = rect;
    // The reference lines' labels go in the right margin, clear of the boxes.
    let right = 12 + references.iter().map(|r| Canvas::text_width(r.1, 1) + 8).max().unwrap_or(0);
    let (left, bottom, top) = (70, 40, 44);
    let (px0, py0, pw, ph) = (x + left, y + top, w - left - right, h - top - bottom);
    let fy = |v: f64| if log_y { if v > 0.0 { v.log10() } else { f64::NAN } } else { v };
    let plotted: Vec<Vec<f64>> = groups.iter().map(|g| g.values.iter().map(|v| fy(*v)).collect()).collect();
    let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in plotted.iter().flatten().chain(references.iter().map(|r| fy(r.0)).collect::<Vec<_>>().iter()) {
        if v.is_finite() {
            y0 = y0.min(*v);
            y1 = y1.max(*v);
        }
    }
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
        y0 -= 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let to_py = |v: f64| (py0 + ph) as f64 - (v - y0) / (y1 - y0) * ph as f64;
    cv.text(x + left, y + 6, title, 2, colors::BLACK);
    let yticks = if log_y { log_ticks(y0, y1) } else { ticks(y0, y1, 5) };
    for t in yticks {
        let ty = to_py(t);
        cv.line((px0 as f64, ty), ((px0 + pw) as f64, ty), colors::GRID, 1);
        let l = if log_y { tick_label(round_sig(10f64.powf(t), 3)) } else { tick_label(t) };
        cv.text(px0 - 6 - Canvas::text_width(&l, 1), ty as i64 - 3, &l, 1, colors::BLACK);
    }
    cv.line((px0 as f64, (py0 + ph) as f64), ((px0 + pw) as f64, (py0 + ph) as f64), colors::BLACK, 1);
    cv.line((px0 as f64, py0 as f64), (px0 as f64, (py0 + ph) as f64), colors::BLACK, 1);
    cv.text(x + left, y + 28, y_label, 1, colors::BLACK);
    for (value, label) in references {
        let ty = to_py(fy(*value));
        let mut sx = px0 as f64;
        while sx < (px0 + pw) as f64 {
            cv.line((sx, ty), ((sx + 6.0).min((px0 + pw) as f64), ty), colors::GREY, 1);
            sx += 12.0;
        }
        cv.text(px0 + pw + 6, ty as i64 - 3, label, 1, colors::GREY);
    }
    let n = groups.len().max(1) as f64;
    let slot = pw as f64 / n;
    for (i, (g, v)) in groups.iter().zip(&plotted).enumerate() {
        let cx = px0 as f64 + slot * (i as f64 + 0.5);
        let half = (slot * 0.25).min(40.0);
        let l = g.label;
        cv.text(cx as i64 - Canvas::text_width(l, 1) / 2, py0 + ph + 8, l, 1, colors::BLACK);
        let Some(([lo, q1, med, q3, hi], out)) = box_stats(v) else { continue };
        let (ylo, yq1, ymed, yq3, yhi) = (to_py(lo), to_py(q1), to_py(med), to_py(q3), to_py(hi));
        cv.line((cx, yhi), (cx, yq3), g.color, 1);
        cv.line((cx, yq1), (cx, ylo), g.color, 1);
        cv.line((cx - half / 2.0, yhi), (cx + half / 2.0, yhi), g.color, 1);
        cv.line((cx - half / 2.0, ylo), (cx + half / 2.0, ylo), g.color, 1);
        for (a, b) in
            [((-1.0, yq1), (1.0, yq1)), ((-1.0, yq3), (1.0, yq3)), ((-1.0, yq1), (-1.0, yq3)), ((1.0, yq1), (1.0, yq3))]
        {
            cv.line((cx + a.0 * half, a.1), (cx + b.0 * half, b.1), g.color, 2);
        }
        cv.line((cx - half, ymed), (cx + half, ymed), colors::BLACK, 2);
        let step = (out.len() / 150).max(1);
        for o in out.iter().step_by(step) {
            cv.dot((cx, to_py(*o)), 1.5, g.color);
        }
    }
}

/// An oblique view for 3-D drawings: azimuth and elevation (rad), pixels per metre and the
/// pixel position of a world point.
#[derive(Debug, Clone, Copy)]
pub struct View {
    /// Azimuth of the viewer about z.
    pub azimuth: f64,
    /// Elevation of the viewer above the horizon.
    pub elevation: f64,
    /// Pixels per metre.
    pub scale: f64,
    /// Pixel position of `center`.
    pub origin: (f64, f64),
    /// The world point drawn at `origin`.
    pub center: Vector3<f64>,
}

impl View {
    /// Screen coordinates of `p` (x right, y down) and its depth (larger: farther).
    pub fn project(&self, p: &Vector3<f64>) -> (f64, f64) {
        let d = p - self.center;
        let (sa, ca) = self.azimuth.sin_cos();
        let (se, ce) = self.elevation.sin_cos();
        let right = Vector3::new(-sa, ca, 0.0);
        let up = Vector3::new(-ca * se, -sa * se, ce);
        (self.origin.0 + self.scale * d.dot(&right), self.origin.1 - self.scale * d.dot(&up))
    }

    /// A view fitting the points into the rectangle `(x, y, w, h)`.
    pub fn fit(points: &[Vector3<f64>], rect: (f64, f64, f64, f64), azimuth: f64, elevation: f64) -> View {
        let mut v = View { azimuth, elevation, scale: 1.0, origin: (0.0, 0.0), center: Vector3::zeros() };
        if points.is_empty() {
            return v;
        }
        let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
        for p in points {
            let q = v.project(p);
            lo = (lo.0.min(q.0), lo.1.min(q.1));
            hi = (hi.0.max(q.0), hi.1.max(q.1));
        }
        let s = ((rect.2 * 0.9) / (hi.0 - lo.0).max(1e-6)).min((rect.3 * 0.9) / (hi.1 - lo.1).max(1e-6));
        v.scale = s;
        let mid = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
        v.origin = (rect.0 + rect.2 / 2.0 - s * mid.0, rect.1 + rect.3 / 2.0 - s * mid.1);
        v
    }

    /// Draws a world-space ground grid (z = `z0`) over the x–y box, every `step` metres.
    pub fn ground(&self, cv: &mut Canvas, lo: Vector3<f64>, hi: Vector3<f64>, z0: f64, step: f64) {
        let (x0, x1) = ((lo.x / step).floor() * step, (hi.x / step).ceil() * step);
        let (y0, y1) = ((lo.y / step).floor() * step, (hi.y / step).ceil() * step);
        let mut x = x0;
        while x <= x1 + 1e-9 {
            cv.line(self.project(&Vector3::new(x, y0, z0)), self.project(&Vector3::new(x, y1, z0)), colors::GRID, 1);
            x += step;
        }
        let mut y = y0;
        while y <= y1 + 1e-9 {
            cv.line(self.project(&Vector3::new(x0, y, z0)), self.project(&Vector3::new(x1, y, z0)), colors::GRID, 1);
            y += step;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_axis_ticks_fall_on_1_2_5_and_read_plainly() {
        let t: Vec<f64> =
            log_ticks(0.15f64.log10(), 1.3f64.log10()).iter().map(|t| round_sig(10f64.powf(*t), 3)).collect();
        assert_eq!(t, vec![0.2, 0.5, 1.0]);
        assert_eq!(round_sig(0.630957, 3), 0.631);
        // A span without two 1-2-5 values falls back to even ticks.
        assert!(log_ticks(0.3f64.log10(), 0.45f64.log10()).len() >= 2);
    }

    #[test]
    fn box_whiskers_follow_tukey_and_outliers_lie_beyond() {
        let mut v: Vec<f64> = (1..=9).map(f64::from).collect();
        v.push(100.0);
        v.push(f64::NAN);
        let ([lo, q1, med, q3, hi], out) = box_stats(&v).expect("values");
        // Ten finite values, nearest rank: q1 = v[2], median = v[5] (round(4.5)), q3 = v[7].
        assert_eq!((q1, med, q3), (3.0, 6.0, 8.0));
        assert_eq!((lo, hi), (1.0, 9.0), "100 is past q3 + 1.5 IQR = 15.5");
        assert_eq!(out, vec![100.0]);
        assert!(box_stats(&[f64::NAN]).is_none());
    }

    #[test]
    fn every_glyph_char_has_a_glyph_and_ticks_are_nice() {
        assert_eq!(GLYPH_CHARS.chars().count(), GLYPHS.len());
        assert_eq!(ticks(0.0, 10.0, 5), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(ticks(0.13, 0.61, 4), vec![0.2, 0.4, 0.6]);
        assert_eq!(ticks(0.13, 0.61, 8), vec![0.2, 0.3, 0.4, 0.5, 0.6]);
    }

    #[test]
    fn text_and_lines_land_where_asked() {
        let mut cv = Canvas::new(40, 20);
        cv.text(1, 1, "1", 1, colors::BLACK);
        // "1" has its top row at column 2 only.
        assert_eq!(cv.img.get_pixel(3, 1), &colors::BLACK);
        assert_eq!(cv.img.get_pixel(1, 1), &colors::WHITE);
        cv.line((10.0, 15.0), (30.0, 15.0), colors::RED, 1);
        assert!((10..=30).all(|x| cv.img.get_pixel(x, 15) == &colors::RED));
    }
}
