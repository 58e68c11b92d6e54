//! Guided long-horizon generation: the guide's step in the model's normalized space, samples of
//! the shipped model bending around an obstacle with guidance and not without, determinism,
//! cancellation within one denoising step, and the errors found before any sampling.

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::Arc;

use aerodm::base::{DT, FRAME_DIM, frame_pos};
use aerodm::dataset::{HISTORY, HORIZON};
use aerodm::diffusion::guidance::{Collision, Cost, GuidanceConfig, Guide, GuideFrames, Placement, Traffic};
use aerodm::diffusion::sampler::{Conditions, Model, hover_history, truncate};
use aerodm::diffusion::train::Normalizer;
use aerodm::eval::collision::{Seams, seams};
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;
use aerodm::plan::generate::{Event, FrameChain, GenerateError, GenerateSettings, Generated, generate, generate_from};
use aerodm::routine::{Primitive, Routine};
use aerodm::world::{Scene, World};
use nalgebra::Vector3;

use crate::common;

fn world(json: serde_json::Value) -> World {
    let scene: Scene = serde_json::from_value(json).unwrap();
    World::new(scene, Path::new("."), "test").unwrap()
}

/// An open venue with one ball.
fn ball_world(center: [f64; 3], radius: f64, lo: [f64; 3], hi: [f64; 3]) -> World {
    world(serde_json::json!({
        "format": "aerodm.scene", "version": 1, "name": "ball",
        "bounds": { "min": lo, "max": hi },
        "drone_radius": 0.25, "safety_margin": 0.15,
        "start": { "pos": [0.0, 0.0, 2.0], "yaw": 0.0 },
        "target_region": { "min": lo, "max": hi },
        "obstacles": [{ "name": "ball", "shape": { "type": "sphere", "center": center, "radius": radius } }]
    }))
}

/// A normalizer far from identity: the position channels scaled and shifted differently.
fn skewed_normalizer() -> Normalizer {
    Normalizer {
        frame_mean: [0.3, 1.0, -2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        frame_std: [0.5, 3.0, 0.5, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        frame_box: [[-10.0, 10.0]; FRAME_DIM],
        target_mean: [0.0; 3],
        target_std: [1.0; 3],
    }
}

#[test]
fn a_guide_step_moves_frames_in_metres_along_the_world_normal_whatever_the_normalization() {
    let c = Vector3::new(5.0, 0.0, 2.0);
    let w = ball_world([c.x, c.y, c.z], 1.0, [-2.0, -6.0, 0.0], [14.0, 6.0, 6.0]);
    let field = w.field().unwrap();
    let norm = skewed_normalizer();
    let origin = Vector3::new(1.0, 0.3, 2.1);
    // Frames along x through the ball, in physical units relative to the origin.
    let phys: Vec<[f32; FRAME_DIM]> =
        (0..HORIZON).map(|i| [0.0, 0.12 * i as f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]).collect();
    let mut x: Vec<f32> = phys.iter().flatten().copied().collect();
    norm.frames_to_unit(&mut x);
    let before = x.clone();
    let config = GuidanceConfig {
        steps: 1,
        smooth_weight: 0.0,
        target_weight: 0.0,
        continuity_weight: 0.0,
        step_size: 0.05,
        margin: 0.3,
        ..Default::default()
    };
    let guide = Guide::collision(config, field.clone(), 0.25);
    let at =
        Placement { origins: vec![origin], histories: vec![[origin; HISTORY]], targets: vec![None], times: vec![] };
    guide.apply(&mut x, &norm, &at);
    let mut moved = 0;
    for i in 0..HORIZON {
        let (a, b) = (&before[i * FRAME_DIM..(i + 1) * FRAME_DIM], &x[i * FRAME_DIM..(i + 1) * FRAME_DIM]);
        for ch in [0, 4, 5, 6, 7, 8, 9] {
            assert_eq!(a[ch], b[ch], "frame {i}: channel {ch} is not a position and must not move");
        }
        let dp = Vector3::from_fn(|k, _| (b[1 + k] - a[1 + k]) as f64 * norm.frame_std[1 + k] as f64);
        let p = origin + Vector3::from_fn(|k, _| phys[i][1 + k] as f64);
        let clearance = (p - c).norm() - 1.0 - 0.25;
        if clearance > 0.3 + 0.05 {
            assert!(dp.norm() < 1e-9, "frame {i} is {clearance:.2} m clear and moved {:.4} m", dp.norm());
        } else if clearance < 0.3 - 0.05 && (p - c).norm() > 0.2 {
            moved += 1;
            let normal = (p - c).normalize();
            assert!(
                (dp.norm() - 0.05).abs() < 0.004,
                "frame {i}: moved {:.4} m, expected the step size 0.05 m",
                dp.norm()
            );
            assert!(
                dp.normalize().dot(&normal) > 0.97,
                "frame {i}: moved along {dp:?}, not the outward normal {normal:?}"
            );
        }
    }
    assert!(moved >= 10, "only {moved} frames were inside the margin");
}

#[test]
fn the_target_pull_moves_the_end_onto_the_target_and_ramps_in_from_the_start() {
    let w = ball_world([30.0, 20.0, 5.0], 0.5, [-10.0, -10.0, -10.0], [40.0, 30.0, 20.0]);
    let norm = skewed_normalizer();
    // 30 real frames along x, then padding repeating the last one.
    let phys: Vec<[f32; FRAME_DIM]> = (0..HORIZON)
        .map(|i| [if i < 30 { 0.0 } else { 1.0 }, 0.2 * i.min(29) as f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        .collect();
    let mut x: Vec<f32> = phys.iter().flatten().copied().collect();
    norm.frames_to_unit(&mut x);
    let before = x.clone();
    let origin = Vector3::new(0.0, 0.0, 2.0);
    let target = origin + Vector3::new(5.8, 2.0, 0.0);
    let config = GuidanceConfig {
        steps: 1,
        smooth_weight: 0.0,
        collision_weight: 0.0,
        target_weight: 1.0,
        continuity_weight: 0.0,
        step_size: 0.1,
        ..Default::default()
    };
    let guide = Guide::collision(config, w.field().unwrap(), 0.25);
    let at = Placement {
        origins: vec![origin],
        histories: vec![[origin; HISTORY]],
        targets: vec![Some(target)],
        times: vec![],
    };
    guide.apply(&mut x, &norm, &at);
    let dp = |i: usize| -> Vector3<f64> {
        Vector3::from_fn(|k, _| {
            (x[i * FRAME_DIM + 1 + k] - before[i * FRAME_DIM + 1 + k]) as f64 * norm.frame_std[1 + k] as f64
        })
    };
    // The end moves 0.1 m (the clipped step) straight at the target; frame 0 a thirtieth of it.
    let toward = Vector3::new(0.0, 1.0, 0.0);
    assert!((dp(29) - toward * 0.1).norm() < 1e-5, "end moved {:?}", dp(29));
    assert!((dp(0) - toward * (0.1 / 30.0)).norm() < 1e-5, "first frame moved {:?}", dp(0));
    assert!((dp(14) - toward * (0.1 * 15.0 / 30.0)).norm() < 1e-5, "middle moved {:?}", dp(14));
    assert!((dp(45) - toward * 0.1).norm() < 1e-5, "padding moved {:?}", dp(45));
    // Without a target nothing moves.
    let mut y = before.clone();
    guide.apply(&mut y, &norm, &Placement { targets: vec![None], ..at });
    assert_eq!(y, before);
}

#[test]
fn the_continuity_term_pulls_the_first_frame_onto_the_historys_velocity_and_fades_out() {
    let w = ball_world([30.0, 20.0, 5.0], 0.5, [-10.0, -10.0, -10.0], [40.0, 30.0, 20.0]);
    let norm = skewed_normalizer();
    // The history flies +x at 0.2 m per frame; the sample starts 0.3 m to the side (+y) of
    // where that velocity leads and goes on along x.
    let phys: Vec<[f32; FRAME_DIM]> = (0..HORIZON)
        .map(|i| [if i < 30 { 0.0 } else { 1.0 }, 0.2 * (i.min(29) + 1) as f32, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        .collect();
    let mut x: Vec<f32> = phys.iter().flatten().copied().collect();
    norm.frames_to_unit(&mut x);
    let before = x.clone();
    let origin = Vector3::new(0.0, 0.0, 2.0);
    let history: [Vector3<f64>; HISTORY] =
        std::array::from_fn(|i| origin - Vector3::new(0.2 * (4 - i) as f64, 0.0, 0.0));
    let config = GuidanceConfig {
        steps: 1,
        smooth_weight: 0.0,
        collision_weight: 0.0,
        target_weight: 0.0,
        continuity_weight: 1.0,
        continuity_frames: 10,
        step_size: 0.1,
        ..Default::default()
    };
    let guide = Guide::collision(config, w.field().unwrap(), 0.25);
    let at = Placement { origins: vec![origin], histories: vec![history], targets: vec![None], times: vec![] };
    guide.apply(&mut x, &norm, &at);
    let dp = |i: usize| -> Vector3<f64> {
        Vector3::from_fn(|k, _| {
            (x[i * FRAME_DIM + 1 + k] - before[i * FRAME_DIM + 1 + k]) as f64 * norm.frame_std[1 + k] as f64
        })
    };
    // The error is (0, 0.3, 0): the first frame moves 0.1 × 0.3 m towards −y, frame 5 half
    // of that, frames from 10 on not at all.
    let back = Vector3::new(0.0, -1.0, 0.0);
    assert!((dp(0) - back * 0.03).norm() < 1e-5, "first frame moved {:?}", dp(0));
    assert!((dp(5) - back * 0.015).norm() < 1e-5, "frame 5 moved {:?}", dp(5));
    for i in 10..HORIZON {
        assert!(dp(i).norm() < 1e-7, "frame {i} moved {:?}", dp(i));
    }
    // Repeated steps close the seam.
    let mut y = before.clone();
    let many = Guide::collision(GuidanceConfig { steps: 60, ..config }, w.field().unwrap(), 0.25);
    many.apply(&mut y, &norm, &at);
    let first = Vector3::from_fn(|k, _| y[1 + k] as f64 * norm.frame_std[1 + k] as f64 + norm.frame_mean[1 + k] as f64);
    assert!((first - Vector3::new(0.2, 0.0, 0.0)).norm() < 0.01, "first frame at {first:?} after 60 steps");
}

/// The timed world flight of frames (physical units, relative to `origin`) flown from `origin`.
fn flight<'a>(
    origin: Vector3<f64>,
    frames: impl IntoIterator<Item = &'a [f32; FRAME_DIM]>,
) -> Vec<(f64, Vector3<f64>)> {
    std::iter::once(origin)
        .chain(frames.into_iter().map(|f| origin + frame_pos(f)))
        .enumerate()
        .map(|(i, p)| (i as f64 * DT, p))
        .collect()
}

/// The timed world flight of normalized frames flown from `origin`.
fn world_frames(x: &[f32], norm: &Normalizer, origin: Vector3<f64>) -> Vec<(f64, Vector3<f64>)> {
    let mut y = x.to_vec();
    norm.frames_from_unit(&mut y);
    let frames: Vec<[f32; FRAME_DIM]> = y.chunks(FRAME_DIM).map(|f| std::array::from_fn(|j| f[j])).collect();
    flight(origin, &frames)
}

/// A level flight along +x at `step` m per frame from `origin`: the history arriving at that
/// speed, and 20 real frames (then padding) as the model's normalized sample.
fn straight_flight(origin: Vector3<f64>, step: f64, norm: &Normalizer) -> ([Vector3<f64>; HISTORY], Vec<f32>) {
    let history = std::array::from_fn(|i| origin - Vector3::new(step * (HISTORY - 1 - i) as f64, 0.0, 0.0));
    let phys: Vec<[f32; FRAME_DIM]> = (0..HORIZON)
        .map(|i| {
            [
                if i < 20 { 0.0 } else { 1.0 },
                (step * (i.min(19) + 1) as f64) as f32,
                0.0,
                0.0,
                1.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
            ]
        })
        .collect();
    let mut x: Vec<f32> = phys.iter().flatten().copied().collect();
    norm.frames_to_unit(&mut x);
    (history, x)
}

#[test]
fn guidance_keeps_a_sample_clear_of_another_drone_where_it_is_then_and_not_where_it_was() {
    // A level flight at 6 m/s along x; another drone hovers 0.5 m beside its path at x = 6 m for
    // the first 5 s, then is gone (far to the side). The venue's one ball is far away.
    let w = ball_world([30.0, 8.0, 6.0], 0.3, [-4.0, -10.0, -2.0], [40.0, 10.0, 8.0]);
    let norm = skewed_normalizer();
    let origin = Vector3::new(0.0, 0.0, 2.0);
    let (history, x) = straight_flight(origin, 0.6, &norm);
    let (beside, away) = (Vector3::new(6.0, 0.5, 2.0), Vector3::new(6.0, 9.0, 2.0));
    let traffic = Arc::new(Traffic::from_timed(&[vec![(0.0, beside), (5.0, beside), (6.0, away)]], 0.05, 1.5));
    let config = GuidanceConfig {
        steps: 30,
        smooth_weight: 0.5,
        target_weight: 0.0,
        continuity_weight: 0.0,
        ..Default::default()
    };
    let guide = Guide::collision(config, w.field().unwrap(), 0.25).with_traffic(Some(traffic.clone()));
    let at = |time: f64| Placement {
        origins: vec![origin],
        histories: vec![history],
        targets: vec![None],
        times: vec![time],
    };
    // The least distance to the drone along the whole path, densely, at the times it is flown.
    let closest = |x: &[f32], time: f64| {
        world_frames(x, &norm, origin)
            .windows(2)
            .flat_map(|s| {
                (0..=50).map(move |q| {
                    let u = q as f64 / 50.0;
                    (s[0].0 + (s[1].0 - s[0].0) * u, s[0].1 + (s[1].1 - s[0].1) * u)
                })
            })
            .map(|(t, p)| traffic.nearest(&p, time + t))
            .fold(f64::INFINITY, f64::min)
    };
    assert!(closest(&x, 0.0) < 0.6, "the straight path passes within 0.5 m of the drone");
    let mut y = x.clone();
    guide.apply(&mut y, &norm, &at(0.0));
    assert!(closest(&y, 0.0) >= 1.5, "guided: {:.2} m from the drone, limit 1.5 m", closest(&y, 0.0));
    assert!(w.check_frames(&world_frames(&y, &norm, origin), 0.25).collision.is_none());
    // The same sample departing at t = 10 s, when the drone has left: nothing moves.
    let mut z = x.clone();
    guide.apply(&mut z, &norm, &at(10.0));
    assert_eq!(z, x, "pushed off a drone that was there 10 s before");
    // And with no traffic at all the guide is the venue's alone.
    let plain = Guide::collision(config, w.field().unwrap(), 0.25).with_traffic(None);
    assert_eq!(plain.costs.len(), guide.costs.len() - 1);
}

#[test]
fn the_final_pass_clears_a_sample_the_per_step_guide_leaves_inside_the_radius_and_spares_clear_ones() {
    // A straight flight at 1.2 m per frame passing 0.2 m beside the centre of a 1 m ball: the
    // drone sphere is ~1 m deep inside it, more than `steps` (10) guide steps of 0.1 m can undo.
    let c = Vector3::new(12.0, 0.2, 2.0);
    let w = ball_world([c.x, c.y, c.z], 1.0, [-4.0, -10.0, -2.0], [40.0, 10.0, 8.0]);
    let field = w.field().unwrap();
    let norm = skewed_normalizer();
    let origin = Vector3::new(0.0, 0.0, 2.0);
    let (history, mut x) = straight_flight(origin, 1.2, &norm);
    let start = x.clone();
    let guide = Guide::collision(GuidanceConfig::default(), field.clone(), 0.25);
    let at = Placement {
        origins: vec![origin],
        histories: vec![history],
        targets: vec![Some(origin + Vector3::new(24.0, 0.0, 0.0))],
        times: vec![],
    };
    assert!(
        w.check_frames(&world_frames(&x, &norm, origin), 0.25).collision.is_some(),
        "the straight path must hit the ball"
    );
    // The per-step guide (what each guided denoising step runs) leaves it colliding…
    guide.apply(&mut x, &norm, &at);
    let after_step = world_frames(&x, &norm, origin);
    assert!(w.check_frames(&after_step, 0.25).collision.is_some(), "10 guide steps should not be enough here");
    // …the final pass clears it, checked on the exact sphere along the whole path, and it
    // keeps its end near where it was.
    let mut y = start.clone();
    guide.finish(&mut y, &norm, &at);
    let fin = world_frames(&y, &norm, origin);
    let report = w.check_frames(&fin, 0.25);
    assert!(report.collision.is_none(), "the final pass left a collision: {:?}", report.collision);
    let exact = fin
        .windows(2)
        .flat_map(|s| (0..=20).map(move |q| s[0].1 + (s[1].1 - s[0].1) * (q as f64 / 20.0)))
        .map(|p| (p - c).norm() - 1.0 - 0.25)
        .fold(f64::INFINITY, f64::min);
    assert!(exact > 0.0, "closest approach to the ball {exact:.3} m beyond the drone radius");
    assert!(
        (fin.last().unwrap().1 - (origin + Vector3::new(24.0, 0.0, 0.0))).norm() < 0.5,
        "the end wandered to {:?}",
        fin.last().unwrap().1
    );
    // It moves the frames across the path (x), not along it: their timing stays.
    // (A quarter of the frame spacing: as the path bends the local tangent turns off x.)
    for (i, (_, p)) in fin.iter().enumerate().take(21) {
        assert!((p.x - (origin.x + 1.2 * i as f64)).abs() < 0.3, "frame {i} moved along the path to x = {:.2}", p.x);
    }
    // A sample already clear of the margin is left exactly as it is (the target pull alone
    // would move it: its end is 1 m off the target).
    let far = Placement {
        origins: vec![origin + Vector3::new(0.0, 6.0, 0.0)],
        histories: vec![history.map(|h| h + Vector3::new(0.0, 6.0, 0.0))],
        targets: vec![Some(origin + Vector3::new(25.0, 6.0, 0.0))],
        times: vec![],
    };
    let mut z = start.clone();
    guide.finish(&mut z, &norm, &far);
    assert_eq!(z, start, "a clear sample must not move in the final pass");
}

#[test]
fn the_closest_approach_of_a_segment_is_found_and_pushed_across_it() {
    // A 2 m segment along x passing a 0.5 m ball 0.7 m off its axis at 65 % of its length:
    // the drone sphere dips 0.05 m into it there; the ends (and the history) are clear.
    let c = Vector3::new(5.3, 0.7, 2.0);
    let w = ball_world([c.x, c.y, c.z], 0.5, [-2.0, -6.0, 0.0], [14.0, 6.0, 6.0]);
    let frames = [Vector3::new(4.0, 0.0, 2.0), Vector3::new(6.0, 0.0, 2.0)];
    let history = [Vector3::new(2.0, 0.0, 2.0); HISTORY];
    let at = GuideFrames { history: &history, reference: &frames, frames: &frames, target: None, end: 1, time: 0.0 };
    let cost = Collision { field: w.field().unwrap(), radius: 0.25, margin: 0.1, interpolate: 15, closest: true };
    let mut g = vec![Vector3::zeros(); 2];
    let v = cost.add_gradient(&at, &mut g);
    // The hinge at the closest point: 0.1 − (0.7 − 0.5 − 0.25) = 0.15.
    assert!((v - 0.15).abs() < 0.02, "cost {v:.4}, expected the hinge at the closest approach, 0.15");
    // Its gradient is the outward normal there, across the segment (+y: the step moves −y,
    // away from the ball), split between the ends as the point divides the segment. (The
    // field is trilinear on a 0.1 m grid: its gradient is the exact normal within ~0.1.)
    let total = g[0] + g[1];
    assert!(
        total.x.abs() < 0.1 && total.z.abs() < 0.1 && (total.y - 1.0).abs() < 0.05,
        "gradient {total:?}, expected (0, 1, 0)"
    );
    let s = g[1].y / total.y;
    assert!((s - 0.65).abs() < 0.02, "the closest approach found at {s:.3} of the segment, expected 0.65");
    // Clear of the margin everywhere: no cost, no push.
    let far = [frames[0] - Vector3::new(0.0, 1.0, 0.0), frames[1] - Vector3::new(0.0, 1.0, 0.0)];
    let mut g = vec![Vector3::zeros(); 2];
    assert_eq!(cost.add_gradient(&GuideFrames { frames: &far, reference: &far, ..at }, &mut g), 0.0);
    assert!(g.iter().all(|g| g.norm() == 0.0));
}

#[test]
fn the_final_pass_lifts_a_fast_segment_off_a_partition_top_under_a_low_ceiling() {
    // The workshop's trap: a 0.2 m partition up to 3.15 m, the ceiling at 4 m (0.85 m between,
    // less than the drone's body plus twice the guidance margin). A straight flight at 3.35 m,
    // 1.5 m per frame, has its frames 0.4 m clear of the drone radius on both sides of the
    // partition and the segment between them 0.05 m into it: the centre never enters the
    // partition, the drone's body does.
    let w = world(serde_json::json!({
        "format": "aerodm.scene", "version": 1, "name": "partition",
        "bounds": { "min": [-4.0, -6.0, 0.0], "max": [40.0, 6.0, 4.0] },
        "drone_radius": 0.25, "safety_margin": 0.15,
        "start": { "pos": [0.0, 0.0, 2.0], "yaw": 0.0 },
        "target_region": { "min": [-4.0, -6.0, 0.0], "max": [40.0, 6.0, 4.0] },
        "obstacles": [{ "name": "partition", "shape": { "type": "box", "center": [12.0, 0.0, 1.575], "half_extents": [0.1, 6.0, 1.575], "yaw": 0.0 } }]
    }));
    let field = w.field().unwrap();
    let norm = skewed_normalizer();
    let origin = Vector3::new(0.75, 0.0, 3.35);
    let (history, x) = straight_flight(origin, 1.5, &norm);
    let at = Placement {
        origins: vec![origin],
        histories: vec![history],
        targets: vec![Some(origin + Vector3::new(30.0, 0.0, 0.0))],
        times: vec![],
    };
    let hit = w.check_frames(&world_frames(&x, &norm, origin), 0.25).collision;
    assert!(
        hit.as_ref().is_some_and(|c| c.obstacle == "partition" && c.kind == "segment"),
        "the straight path must clip the partition between two frames: {hit:?}"
    );
    // With the guidance margin the final pass holds the segment on the partition: the frames'
    // pushes off the ceiling (0.4 m < 0.5 m) outweigh the segment's push off the partition.
    let mut y = x.clone();
    Guide::collision(GuidanceConfig { final_margin: 0.5, ..Default::default() }, field.clone(), 0.25)
        .finish(&mut y, &norm, &at);
    assert!(
        w.check_frames(&world_frames(&y, &norm, origin), 0.25).collision.is_some(),
        "with the full margin the pass was expected to stay stuck"
    );
    // The shipped final margin clears the body under the ceiling, on the exact geometry…
    let mut z = x.clone();
    Guide::collision(GuidanceConfig::default(), field.clone(), 0.25).finish(&mut z, &norm, &at);
    let fin = world_frames(&z, &norm, origin);
    let report = w.check_frames(&fin, 0.25);
    assert!(report.collision.is_none(), "the final pass left a collision: {:?}", report.collision);
    // …by lifting the segment across the path, not by sliding frames along it.
    for (i, (_, p)) in fin.iter().enumerate().take(21) {
        assert!((p.x - (origin.x + 1.5 * i as f64)).abs() < 0.2, "frame {i} moved along the path to x = {:.2}", p.x);
    }
}

fn shipped_model() -> Model {
    Model::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("weights")).expect("the shipped weights load")
}

#[test]
fn guided_samples_of_the_shipped_model_bend_around_a_ball_on_their_path() {
    let m = shipped_model();
    let target = [6.0f32, 0.0, 0.0];
    let cond = Conditions { history: hover_history(), target: Some(target), action: None };
    let b = 24;
    let plain = m.sample_each(&vec![cond.clone(); b], 11, |_, _| ControlFlow::Continue(())).unwrap();
    // The ball sits where the unguided samples pass halfway (their median frame there).
    let mids: Vec<Vector3<f64>> = plain.iter().map(|s| frame_pos(&truncate(s)[truncate(s).len() / 2])).collect();
    let mut xs: Vec<f64> = mids.iter().map(|p| p.x).collect();
    let mut zs: Vec<f64> = mids.iter().map(|p| p.z).collect();
    xs.sort_by(f64::total_cmp);
    zs.sort_by(f64::total_cmp);
    let origin = Vector3::new(4.0, 0.0, 4.0);
    let center = origin + Vector3::new(xs[b / 2], 0.0, zs[b / 2]);
    let w = ball_world([center.x, center.y, center.z], 0.6, [-4.0, -10.0, -2.0], [20.0, 10.0, 12.0]);
    let hits = |samples: &[Vec<[f32; FRAME_DIM]>]| {
        samples.iter().filter(|s| w.check_frames(&flight(origin, truncate(s)), 0.25).collision.is_some()).count()
    };
    let guide = Guide::collision(GuidanceConfig::default(), w.field().unwrap(), 0.25);
    let at = Placement {
        origins: vec![origin; b],
        histories: vec![[origin; HISTORY]; b],
        targets: vec![None; b],
        times: vec![],
    };
    let guided = m.sample_guided(&vec![cond; b], 11, Some((&guide, &at)), |_, _| ControlFlow::Continue(())).unwrap();
    let (hp, hg) = (hits(&plain), hits(&guided));
    eprintln!("ball at {center:?}: {hp}/{b} unguided samples hit it, {hg}/{b} guided");
    assert!(hp * 2 >= b, "the ball should be on the unguided path: only {hp}/{b} hit it");
    assert!(hg * 10 <= b, "guided samples should bend around it: {hg}/{b} hit it");
    // They still go where they were asked.
    let err = |s: &[Vec<[f32; FRAME_DIM]>]| {
        let mut e: Vec<f64> =
            s.iter().map(|s| (frame_pos(truncate(s).last().unwrap()) - Vector3::new(6.0, 0.0, 0.0)).norm()).collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    };
    assert!(
        err(&guided) < err(&plain) + 1.0,
        "guided median terminal error {:.2} m vs unguided {:.2} m",
        err(&guided),
        err(&plain)
    );
}

/// A tiny, freshly trained model (garbage flights, but a real network) and an open venue.
fn tiny_setup(dir: &Path) -> (Model, World, Routine) {
    let (_, out) = common::trained_model(dir);
    let m = Model::load(&out).unwrap();
    let w = ball_world([30.0, 20.0, 5.0], 1.0, [-60.0, -60.0, -30.0], [60.0, 60.0, 30.0]);
    let mut r = Routine::new("ball", &w);
    r.primitives = vec![
        Primitive { target: [5.0, 1.0, 2.0], maneuver: "power_loop".into(), mirrored: None, seed: 0, hold: 0.0 },
        Primitive { target: [10.0, -1.0, 2.5], maneuver: "any".into(), mirrored: None, seed: 0, hold: 0.0 },
    ];
    r.seed = 4;
    (m, w, r)
}

#[test]
fn generation_is_seeded_and_cancels_within_one_denoising_step() {
    let dir = tempfile::tempdir().unwrap();
    let (m, w, r) = tiny_setup(dir.path());
    let lib = Library::builtin().unwrap();
    let c = Classifier::new(&lib);
    let s = GenerateSettings { batch: 6, ..Default::default() };
    let (mut steps_seen, mut done) = (0, Vec::new());
    let a = generate(&m, &w, &r, &s, &lib, &c, |e| {
        match e {
            Event::Step { .. } => steps_seen += 1,
            Event::Primitive { primitive, track, .. } => done.push((primitive, track.primitives())),
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    let steps = m.schedule.steps() + s.guidance.unwrap().extra_steps;
    assert_eq!(steps_seen, 2 * steps, "a step event per network pass and primitive");
    assert_eq!(done, vec![(0, 1), (1, 2)], "each finished primitive with the flight so far");
    let b = generate(&m, &w, &r, &s, &lib, &c, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(a.frames, b.frames, "the same seed gives the same routine");
    assert_eq!(a.track.primitives(), 2);
    let other =
        generate(&m, &w, &Routine { seed: 5, ..r.clone() }, &s, &lib, &c, |_| ControlFlow::Continue(())).unwrap();
    assert_ne!(a.frames.positions, other.frames.positions, "another seed, another routine");
    // Cancel at the 7th denoising step of the second primitive: nothing runs after it.
    let mut after = 0;
    let mut cancelled = false;
    let e = generate(&m, &w, &r, &s, &lib, &c, |e| {
        if cancelled {
            after += 1;
        }
        match e {
            Event::Step { primitive: 1, k, .. } if k == m.schedule.steps() - 7 => {
                cancelled = true;
                ControlFlow::Break(())
            }
            _ => ControlFlow::Continue(()),
        }
    })
    .unwrap_err();
    assert!(matches!(e, GenerateError::Cancelled), "{e}");
    assert_eq!(after, 0, "no denoising step ran after the cancel");
    // The frames file is what post-processing reads.
    let f = &a.frames;
    assert_eq!(f.positions.len(), a.track.pos.len() - (HISTORY - 1));
    assert_eq!(f.positions[0], r.start.pos);
    assert_eq!(f.primitive.as_ref().unwrap().last(), Some(&1));
}

#[test]
fn bad_routines_are_refused_before_any_sampling() {
    let dir = tempfile::tempdir().unwrap();
    let (m, w, r) = tiny_setup(dir.path());
    let lib = Library::builtin().unwrap();
    let c = Classifier::new(&lib);
    let s = GenerateSettings { batch: 4, ..Default::default() };
    let run = |r: &Routine, w: &World| {
        let mut sampled = 0;
        let e = generate(&m, w, r, &s, &lib, &c, |_| {
            sampled += 1;
            ControlFlow::Continue(())
        })
        .unwrap_err()
        .to_string();
        assert_eq!(sampled, 0, "{e}: sampling ran");
        e
    };
    let e = run(&Routine { primitives: vec![], ..r.clone() }, &w);
    assert!(e.contains("`primitives`") && e.contains("no primitives"), "{e}");
    let mut inside = r.clone();
    inside.primitives[1].target = [30.0, 20.0, 5.5];
    let e = run(&inside, &w);
    assert!(e.contains("primitives[1].target") && e.contains("nearest obstacle"), "{e}");
    let mut outside = r.clone();
    outside.primitives[0].target = [5.0, 1.0, 40.0];
    let e = run(&outside, &w);
    assert!(e.contains("primitives[0].target") && e.contains("outside the flyable box"), "{e}");
    let mut unknown = r.clone();
    unknown.primitives[0].maneuver = "cobra".into();
    let e = run(&unknown, &w);
    assert!(e.contains("primitives[0].maneuver") && e.contains("cobra") && e.contains("power_loop"), "{e}");
    // A venue whose field cannot be built (far too large for memory).
    let huge = ball_world([30.0, 20.0, 5.0], 1.0, [-1.0e5, -1.0e5, -1.0e4], [1.0e5, 1.0e5, 1.0e4]);
    let e = run(&r, &huge);
    assert!(e.contains("`scene`") && e.contains("signed distance field"), "{e}");
}

/// The coarse check looks at the field at the frames and between them, against its threshold:
/// the paper's `sdf < 0` (the centre inside) by default, the drone's body with the radius.
#[test]
fn the_coarse_check_sees_centres_inside_and_with_the_radius_near_misses() {
    let w = ball_world([5.0, 0.0, 2.0], 1.0, [-2.0, -6.0, 0.0], [14.0, 6.0, 6.0]);
    let venue = aerodm::plan::generate::Venue::new(&w).unwrap();
    assert_eq!(venue.coarse_threshold, 0.0);
    // A level frame at (x, y) from the origin; straight lines along x, frames 0.8 m apart, at
    // distance |y| from the ball's centre line.
    let at = |x: f32, y: f32| -> [f32; FRAME_DIM] { [0.0, x, y, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] };
    let line = |y: f32| -> Vec<[f32; FRAME_DIM]> { (1..=12).map(|i| at(0.8 * i as f32, y)).collect() };
    let o = Vector3::new(0.0, 0.0, 2.0);
    let body = aerodm::plan::generate::Venue { coarse_threshold: venue.radius, ..venue.clone() };
    // Through the ball: both see it.
    assert!(venue.coarse_collides(&o, &line(0.5)) && body.coarse_collides(&o, &line(0.5)));
    // 0.1 m past its surface: the centre is out, the drone's body is not.
    assert!(!venue.coarse_collides(&o, &line(1.1)) && body.coarse_collides(&o, &line(1.1)));
    // 0.5 m past: clear for both.
    assert!(!venue.coarse_collides(&o, &line(1.5)) && !body.coarse_collides(&o, &line(1.5)));
    // A thin crossing between two frames is seen through the points between them: frames
    // 1.6 m apart straddling the ball's cap at y = 0.9 (no frame inside).
    let straddle = vec![at(4.2, 0.9), at(5.8, 0.9)];
    let no_between = aerodm::plan::generate::Venue { coarse_interpolate: 0, ..venue.clone() };
    assert!(!no_between.coarse_collides(&o, &straddle) && venue.coarse_collides(&o, &straddle));
}

#[test]
fn seams_compare_junction_jumps_with_the_steps_inside_primitives() {
    let mut t = FrameChain::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let prim = |x0: f32, n: usize| -> Vec<[f32; FRAME_DIM]> {
        (1..=n).map(|i| [0.0, x0 + 0.2 * i as f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]).collect()
    };
    t.push(&prim(0.0, 10));
    t.push(&prim(0.0, 10));
    let s: Seams = seams(&[&t]);
    assert_eq!((s.junctions, s.position_within, s.attitude_within), (1, 1, 1));
    // A second primitive that starts 1 m away: a seam.
    t.push(&prim(1.0, 10));
    let s = seams(&[&t]);
    assert_eq!((s.junctions, s.position_within), (2, 1));
    assert!((s.max_position_ratio - 1.2 / 0.2).abs() < 1e-5, "{}", s.max_position_ratio);
}

/// Table I's runs: a point drone fails no more often than the drone sphere, the targets are
/// clear by 1 m on the exact geometry, and a kept run says how it was made (so a rerun with
/// other settings does not reuse it).
#[test]
fn table_one_runs_are_consistent_and_say_how_they_were_made() {
    use aerodm::eval::collision::{TargetRule, Variant, run, targets};
    let m = shipped_model();
    let w = aerodm::world::World::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/workshop.json")).unwrap();
    let st = &w.scene.start;
    let tg = targets(&w, st.pos.into(), st.yaw, 2, &TargetRule::default(), 3);
    assert_eq!(tg.len(), 2);
    let venue = aerodm::plan::generate::Venue::new(&w).unwrap();
    for v in [Variant::Ours, Variant::UnGuided] {
        let r = run(&m, &venue, &tg, v, &GuidanceConfig::default(), 12, 3, |_, _| ControlFlow::Continue(())).unwrap();
        assert_eq!((r.success.len(), r.success_centre.len(), r.replaced.len()), (2, 2, 2));
        for (s, c) in r.success.iter().zip(&r.success_centre) {
            assert!((0.0..=1.0).contains(s) && c >= s, "{v:?}: sphere {s}, point {c}");
        }
        assert_eq!(r.weights, m.fingerprint, "the run names the weights that made it");
        assert!(
            r.protocol.contains("coarse sdf < 0")
                && r.protocol.contains(if v == Variant::Ours { "start_fraction" } else { "guidance off" }),
            "{}",
            r.protocol
        );
        for t in &r.targets {
            assert!(w.signed_distance(&Vector3::from(*t)) >= 1.0, "target {t:?} is not clear by 1 m");
        }
    }
    // The run names its coarse check, so runs with another threshold are not reused.
    let body_venue = aerodm::plan::generate::Venue { coarse_threshold: venue.radius, ..venue.clone() };
    assert!(aerodm::eval::collision::protocol(None, &body_venue).contains(&format!("coarse sdf < {}", venue.radius)));
    assert_ne!(aerodm::eval::collision::protocol(None, &body_venue), aerodm::eval::collision::protocol(None, &venue));
}

#[test]
fn the_shipped_no_history_model_starts_worse_than_its_twin() {
    // The transition ablation's pair (weights/no_history, weights/no_history_twin): the same
    // network and training but for the history, and without it the first frame's attitude
    // is far from the history's. Histories from the committed expert sample (another seed's
    // data than the training set's), 8 per maneuver.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let blind = Model::load(&root.join("weights/no_history")).expect("the no-history model loads");
    let twin = Model::load(&root.join("weights/no_history_twin")).expect("its twin loads");
    assert!(!blind.file.history && twin.file.history);
    assert_eq!(blind.file.model, twin.file.model);
    assert_eq!(
        (&blind.file.trained["steps"], &blind.file.trained["data"]),
        (&twin.file.trained["steps"], &twin.file.trained["data"])
    );
    let ds = aerodm::dataset::manifest::Dataset::open(&root.join("tests/data/dataset_sample")).unwrap();
    let r = &ds.records;
    let prims: Vec<_> =
        (0..5u32).flat_map(|a| (0..r.len()).filter(move |&i| r.action[i] == a).take(8)).map(|i| r.get(i)).collect();
    assert_eq!(prims.len(), 40);
    let conds: Vec<Conditions> = prims
        .iter()
        .map(|p| Conditions { history: p.history, target: Some(p.target), action: Some(p.action) })
        .collect();
    let jumps = |m: &Model| {
        let s = m.sample_each(&conds, 3, |_, _| ControlFlow::Continue(())).unwrap();
        aerodm::diffusion::quality::transitions(&prims, &s).attitude_jump.median
    };
    let (b, t) = (jumps(&blind), jumps(&twin));
    eprintln!("attitude jump, median: no history {b:.3} rad, twin {t:.3} rad");
    assert!(b > 2.0 * t && b > 0.5, "attitude jump at the first frame: no history {b:.3} rad, twin {t:.3} rad");
}

/// A primitive that asks for a side of a mirrored maneuver gets a sample on that side: the
/// wall ride with its wall on the right (as designed) or on the left (mirrored), judged by
/// the kept frames' positions alone (their acceleration plus gravity against the direction of
/// travel, where it first leans sideways), not by the attitudes the selection looked at.
#[test]
fn the_shipped_model_flies_the_wall_ride_on_the_side_asked() {
    let m = shipped_model();
    let lib = Library::builtin().unwrap();
    let c = Classifier::new(&lib);
    let w = ball_world([30.0, 20.0, 5.0], 1.0, [-60.0, -60.0, -30.0], [60.0, 60.0, 30.0]);
    let s = GenerateSettings { batch: 16, ..Default::default() };
    let lean = |pos: &[[f64; 3]]| -> Option<f64> {
        let p: Vec<Vector3<f64>> = pos.iter().map(|q| Vector3::from(*q)).collect();
        (1..p.len() - 1).find_map(|k| {
            let v = (p[k + 1] - p[k - 1]) / (2.0 * DT);
            let thrust = ((p[k + 1] - 2.0 * p[k] + p[k - 1]) / (DT * DT) + Vector3::new(0.0, 0.0, 9.81)).normalize();
            let left = Vector3::new(-v.y, v.x, 0.0).try_normalize(1.0)?;
            let d = thrust.dot(&left);
            (d.abs() > 0.5).then_some(d)
        })
    };
    for mirrored in [false, true] {
        let mut r = Routine::new("ball", &w);
        r.primitives = vec![Primitive {
            target: [14.0, 0.0, 2.0],
            maneuver: "wall_ride".into(),
            mirrored: Some(mirrored),
            seed: 0,
            hold: 0.0,
        }];
        r.seed = 2;
        let g = generate(&m, &w, &r, &s, &lib, &c, |_| ControlFlow::Continue(())).unwrap();
        assert_eq!(g.outcomes[0].classified, "wall_ride");
        let d = lean(&g.frames.positions).expect("the kept wall ride leans sideways");
        assert_eq!(d < 0.0, mirrored, "mirrored {mirrored}: first sideways lean {d:.2} (left of travel > 0)");
    }
}

#[test]
fn resuming_after_an_edit_keeps_the_prefix_and_equals_a_fresh_generation() {
    let dir = tempfile::tempdir().unwrap();
    let (m, w, mut r) = tiny_setup(dir.path());
    r.primitives.push(Primitive {
        target: [14.0, 2.0, 2.0],
        maneuver: "any".into(),
        mirrored: None,
        seed: 0,
        hold: 0.0,
    });
    let lib = Library::builtin().unwrap();
    let c = Classifier::new(&lib);
    let s = GenerateSettings { batch: 6, ..Default::default() };
    let go = |r: &Routine, resume: Option<(&Generated, usize)>| {
        let mut sampled = Vec::new();
        let g = generate_from(&m, &w, r, &s, &lib, &c, resume, None, |e| {
            if let Event::Step { primitive, .. } = e
                && !sampled.contains(&primitive)
            {
                sampled.push(primitive);
            }
            ControlFlow::Continue(())
        })
        .unwrap();
        (g, sampled)
    };
    let (a, _) = go(&r, None);
    // The second primitive's target moves: the first is kept, the second and third regenerate.
    let mut edited = r.clone();
    edited.primitives[1].target = [11.0, -1.5, 2.5];
    let (fresh, _) = go(&edited, None);
    let (resumed, sampled) = go(&edited, Some((&a, 1)));
    assert_eq!(sampled, vec![1, 2], "only the edited primitive and those after it are sampled");
    assert_eq!(resumed.frames, fresh.frames, "resumed = a fresh generation of the edited routine");
    assert_eq!(resumed.outcomes, fresh.outcomes);
    let first = a.track.starts[1];
    assert_eq!(resumed.track.pos[..first], a.track.pos[..first], "the first primitive bit-identical");
    assert_ne!(resumed.track.pos[first..], a.track.pos[first..], "the edited ones regenerated");
    // Resuming from everything of an unchanged routine samples nothing and changes nothing.
    let (same, sampled) = go(&r, Some((&a, 99)));
    assert!(sampled.is_empty(), "{sampled:?}");
    assert_eq!(same.frames, a.frames);
    // Undo: the original routine resumed from the edited generation's first primitive is the
    // original generation again.
    let (undone, _) = go(&r, Some((&resumed, 1)));
    assert_eq!(undone.frames, a.frames);
}
