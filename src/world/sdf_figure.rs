//! `aerodm scene plot`: a PNG of a venue's signed distance field — a top view sliced at the
//! start height, a top view of the minimum over the target region's heights (everything that
//! blocks at some flying height), and a side view sliced through the start — with the zero
//! level in black, the drone-radius level in grey, the target region outlined and the start
//! marked.

use image::{Rgb, RgbImage};
use nalgebra::Vector3;

use super::scene::Scene;
use super::sdf::SdfGrid;

/// Colour of a signed distance: inside dark red, free space from pale (near) to blue (far).
fn color(d: f64) -> Rgb<u8> {
    if d < 0.0 {
        let t = (-d / 0.5).min(1.0);
        Rgb([(170.0 - 70.0 * t) as u8, (40.0 - 20.0 * t) as u8, (40.0 - 20.0 * t) as u8])
    } else {
        let t = (d / 3.0).min(1.0);
        Rgb([(245.0 - 190.0 * t) as u8, (240.0 - 130.0 * t) as u8, (225.0 - 15.0 * t) as u8])
    }
}

struct Panel {
    /// World coordinates of the panel's (u, v) axes.
    u_range: (f64, f64),
    v_range: (f64, f64),
    /// Value at (u, v).
    sample: Box<dyn Fn(f64, f64) -> f64>,
    /// Rectangles (u0, v0, u1, v1) to outline and points to mark.
    outline: (f64, f64, f64, f64),
    mark: (f64, f64),
}

fn draw(img: &mut RgbImage, y0: u32, px_per_m: f64, panel: &Panel, radius: f64) -> u32 {
    let w = ((panel.u_range.1 - panel.u_range.0) * px_per_m).ceil() as u32;
    let h = ((panel.v_range.1 - panel.v_range.0) * px_per_m).ceil() as u32;
    let to_world = |px: u32, py: u32| {
        (panel.u_range.0 + (px as f64 + 0.5) / px_per_m, panel.v_range.1 - (py as f64 + 0.5) / px_per_m)
    };
    let mut vals = vec![0.0; (w * h) as usize];
    for py in 0..h {
        for px in 0..w {
            let (u, v) = to_world(px, py);
            vals[(py * w + px) as usize] = (panel.sample)(u, v);
        }
    }
    for py in 0..h {
        for px in 0..w {
            let d = vals[(py * w + px) as usize];
            let mut c = color(d);
            // Level sets: a sign change to a neighbour marks the contour.
            let crosses = |level: f64| {
                let s = d >= level;
                [(1i32, 0i32), (0, 1)].iter().any(|&(dx, dy)| {
                    let (nx, ny) = (px as i32 + dx, py as i32 + dy);
                    nx < w as i32 && ny < h as i32 && (vals[(ny as u32 * w + nx as u32) as usize] >= level) != s
                })
            };
            if crosses(0.0) {
                c = Rgb([0, 0, 0]);
            } else if crosses(radius) {
                c = Rgb([120, 120, 120]);
            }
            if y0 + py < img.height() && px < img.width() {
                img.put_pixel(px, y0 + py, c);
            }
        }
    }
    let to_px = |u: f64, v: f64| (((u - panel.u_range.0) * px_per_m) as i64, ((panel.v_range.1 - v) * px_per_m) as i64);
    let (a, b) = (to_px(panel.outline.0, panel.outline.1), to_px(panel.outline.2, panel.outline.3));
    let mut put = |x: i64, y: i64, c: Rgb<u8>| {
        if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
            img.put_pixel(x as u32, y0 + y as u32, c);
        }
    };
    let green = Rgb([20, 150, 60]);
    for x in a.0.min(b.0)..=a.0.max(b.0) {
        put(x, a.1, green);
        put(x, b.1, green);
    }
    for y in a.1.min(b.1)..=a.1.max(b.1) {
        put(a.0, y, green);
        put(b.0, y, green);
    }
    let m = to_px(panel.mark.0, panel.mark.1);
    for d in -6..=6 {
        put(m.0 + d, m.1, Rgb([230, 20, 200]));
        put(m.0, m.1 + d, Rgb([230, 20, 200]));
    }
    h
}

/// Renders the three views into one image, `px_per_m` pixels per metre.
pub fn plot(scene: &Scene, sdf: &SdfGrid, px_per_m: f64) -> RgbImage {
    let (lo, hi) = (scene.bounds.lo(), scene.bounds.hi());
    let s = Vector3::from(scene.start.pos);
    let tr = &scene.target_region;
    let g1 = sdf.clone();
    let g2 = sdf.clone();
    let g3 = sdf.clone();
    let (zlo, zhi) = (tr.min[2], tr.max[2]);
    let zs: Vec<f64> = (0..=((zhi - zlo) / sdf.resolution).ceil() as usize)
        .map(|k| (zlo + k as f64 * sdf.resolution).min(zhi))
        .collect();
    let panels = [
        Panel {
            u_range: (lo.x, hi.x),
            v_range: (lo.y, hi.y),
            sample: Box::new(move |u, v| g1.value(&Vector3::new(u, v, s.z))),
            outline: (tr.min[0], tr.min[1], tr.max[0], tr.max[1]),
            mark: (s.x, s.y),
        },
        Panel {
            u_range: (lo.x, hi.x),
            v_range: (lo.y, hi.y),
            sample: Box::new(move |u, v| {
                zs.iter().map(|&z| g2.value(&Vector3::new(u, v, z))).fold(f64::INFINITY, f64::min)
            }),
            outline: (tr.min[0], tr.min[1], tr.max[0], tr.max[1]),
            mark: (s.x, s.y),
        },
        Panel {
            u_range: (lo.x, hi.x),
            v_range: (lo.z, hi.z),
            sample: Box::new(move |u, v| g3.value(&Vector3::new(u, s.y, v))),
            outline: (tr.min[0], tr.min[2], tr.max[0], tr.max[2]),
            mark: (s.x, s.z),
        },
    ];
    let gap = 8u32;
    let width = ((hi.x - lo.x) * px_per_m).ceil() as u32;
    let height: u32 = panels.iter().map(|p| ((p.v_range.1 - p.v_range.0) * px_per_m).ceil() as u32 + gap).sum();
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let mut y = 0;
    for p in &panels {
        y += draw(&mut img, y, px_per_m, p, scene.drone_radius) + gap;
    }
    img
}
