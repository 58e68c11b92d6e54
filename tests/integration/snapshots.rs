//! Snapshot tests of the editor rendered offscreen (`aerodm::editor::render`): fixed routines
//! in fixed venues, compared with `screenshots/snapshot_*.png` within a tolerance — a pixel
//! differs when a channel is off by more than 24 of 255, and at most 0.5 % may differ. On a
//! failure the actual image and a diff (differing pixels red) are written to
//! `target/snapshots/`. `AERODM_UPDATE_SNAPSHOTS=1 cargo test --release --test integration snapshots`
//! rewrites the references. Needs a Vulkan driver (lavapipe on machines without a GPU: see
//! `.ci/run`).
#![cfg(feature = "editor")]

use std::path::PathBuf;

use aerodm::editor::camera::Preset;
use aerodm::editor::{RenderOptions, render};
use image::{Rgba, RgbaImage};

const CHANNEL_TOLERANCE: i32 = 24;
const MAX_DIFFERING_SHARE: f64 = 0.005;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// (share of differing pixels, diff image).
fn compare(a: &RgbaImage, b: &RgbaImage) -> (f64, RgbaImage) {
    let mut diff = RgbaImage::new(a.width(), a.height());
    let mut n = 0usize;
    for (x, y, pa) in a.enumerate_pixels() {
        let pb = b.get_pixel(x, y);
        let off = (0..3).any(|c| (pa[c] as i32 - pb[c] as i32).abs() > CHANNEL_TOLERANCE);
        if off {
            n += 1;
            diff.put_pixel(x, y, Rgba([255, 0, 0, 255]));
        } else {
            let g = (pa[0] as u32 + pa[1] as u32 + pa[2] as u32) / 6;
            diff.put_pixel(x, y, Rgba([g as u8, g as u8, g as u8, 255]));
        }
    }
    (n as f64 / (a.width() * a.height()) as f64, diff)
}

fn check(name: &str, opts: RenderOptions) -> Result<(), String> {
    let actual = render(&opts).map_err(|e| format!("{name}: render failed: {e:#}"))?;
    let reference = root().join("screenshots").join(format!("snapshot_{name}.png"));
    if std::env::var_os("AERODM_UPDATE_SNAPSHOTS").is_some() {
        actual.save(&reference).map_err(|e| e.to_string())?;
        eprintln!("{name}: reference written to {}", reference.display());
        return Ok(());
    }
    let expected = image::open(&reference)
        .map_err(|e| format!("{name}: {}: {e} (make it with AERODM_UPDATE_SNAPSHOTS=1)", reference.display()))?
        .to_rgba8();
    let out = root().join("target").join("snapshots");
    let _ = std::fs::create_dir_all(&out);
    if expected.dimensions() != actual.dimensions() {
        let _ = actual.save(out.join(format!("{name}.actual.png")));
        return Err(format!("{name}: size {:?}, reference {:?}", actual.dimensions(), expected.dimensions()));
    }
    let (share, diff) = compare(&actual, &expected);
    eprintln!("{name}: {:.3} % of pixels differ", share * 100.0);
    if share > MAX_DIFFERING_SHARE {
        let _ = actual.save(out.join(format!("{name}.actual.png")));
        let _ = diff.save(out.join(format!("{name}.diff.png")));
        return Err(format!(
            "{name}: {:.2} % of pixels differ (allowed {:.2} %); see {}",
            share * 100.0,
            MAX_DIFFERING_SHARE * 100.0,
            out.display()
        ));
    }
    Ok(())
}

fn routine(name: &str) -> PathBuf {
    root().join("tests/data/routines").join(name)
}

#[test]
fn the_editor_renders_like_its_snapshots() {
    // One after another: each is a whole app (and planning runs inside it).
    let cases = [
        (
            "factory_perspective",
            RenderOptions {
                routine: routine("factory5.json"),
                scene: None,
                size: (640, 400),
                camera: Preset::Perspective,
                time: 6.0,
                select: Some(1),
                model: None,
            },
        ),
        (
            "factory_top",
            RenderOptions {
                routine: routine("factory5.json"),
                scene: None,
                size: (640, 400),
                camera: Preset::Top,
                time: 0.0,
                select: None,
                model: None,
            },
        ),
        (
            "workshop_side",
            RenderOptions {
                routine: routine("workshop3.json"),
                scene: None,
                size: (640, 400),
                camera: Preset::Side,
                time: 3.0,
                select: Some(0),
                model: None,
            },
        ),
        (
            "forest_perspective",
            RenderOptions {
                routine: routine("forest3.json"),
                scene: None,
                size: (640, 400),
                camera: Preset::Perspective,
                time: 4.0,
                select: Some(0),
                model: None,
            },
        ),
        (
            "room_perspective",
            RenderOptions {
                routine: routine("room3.json"),
                scene: None,
                size: (640, 400),
                camera: Preset::Perspective,
                time: 5.0,
                select: Some(1),
                model: None,
            },
        ),
        // Generated by the shipped model (the routine's seed, B = 64 as `aerodm generate`),
        // post-processed primitive by primitive as the editor does. The model's kernels are
        // chosen per CPU (AVX2 or AVX-512 GEMM tiles), whose sums round differently; if a kept
        // sample ever flips on another machine, the diff in `target/snapshots/` shows it.
        (
            "room_model",
            RenderOptions {
                routine: routine("room3.json"),
                scene: None,
                size: (640, 400),
                camera: Preset::Perspective,
                time: 5.0,
                select: Some(1),
                model: Some(root().join("weights")),
            },
        ),
    ];
    let errors: Vec<String> = cases.into_iter().filter_map(|(n, o)| check(n, o).err()).collect();
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

#[test]
fn the_diff_catches_a_changed_picture() {
    // The comparison itself: an image against itself is equal; a moved square is not.
    let mut a = RgbaImage::from_pixel(100, 100, Rgba([20, 20, 20, 255]));
    let b = a.clone();
    assert_eq!(compare(&a, &b).0, 0.0);
    for x in 10..20 {
        for y in 10..20 {
            a.put_pixel(x, y, Rgba([200, 200, 200, 255]));
        }
    }
    assert!(compare(&a, &b).0 > MAX_DIFFERING_SHARE);
}
