//! The routine document against real venues: target issues found by the exact geometry, and a
//! routine planned end to end without the model (each primitive laid out and optimized, the
//! chain post-processed), checked independently.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use aerodm::flight::Quadrotor;
use aerodm::maneuver::Library;
use aerodm::plan::preview::{PreviewSettings, frames, plan_primitives, post_process};
use aerodm::routine::{IssueKind, Primitive, Reach, Routine};
use aerodm::world::World;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn factory() -> World {
    World::load(&root().join("scenes/factory.json")).unwrap()
}

#[test]
fn targets_in_obstacles_out_of_bounds_or_out_of_reach_are_flagged_with_the_reason() {
    let world = factory();
    let mut r = Routine::new("factory", &world);
    let good = [6.0, -1.5, 2.0];
    let in_tank = [6.0, 10.79, 2.0]; // tank 0: a 1.6 m cylinder at (6.0, 10.79)
    let outside = [6.0, -1.5, 40.0];
    let far = [30.0, -1.5, 2.0];
    for t in [good, in_tank, outside, far] {
        r.primitives.push(Primitive::new(t, "any"));
    }
    let issues = r.issues(&world, &Reach::default());
    assert!(!issues.iter().any(|i| i.primitive == Some(0)), "{issues:?}");
    assert!(
        issues
            .iter()
            .any(|i| i.primitive == Some(1)
                && matches!(i.kind, IssueKind::InObstacle { clearance, .. } if clearance < 0.0)),
        "{issues:?}"
    );
    assert!(issues.iter().any(|i| i.primitive == Some(2) && i.kind == IssueKind::OutOfBounds), "{issues:?}");
    // The last is 24 m from the one before it (the out-of-bounds target) — far beyond a primitive.
    assert!(
        issues.iter().any(|i| i.primitive == Some(3) && matches!(i.kind, IssueKind::OutOfReach { .. })),
        "{issues:?}"
    );
    // Independently of the routine's own check: the flagged target really is inside the tank.
    assert!(world.signed_distance(&in_tank.into()) < 0.0);
    let text = issues.iter().map(|i| i.to_string()).collect::<Vec<_>>().join("\n");
    assert!(text.contains("primitive 2: inside an obstacle") && text.contains("out of reach"), "{text}");
}

#[test]
fn a_routine_plans_into_a_flyable_collision_free_trajectory() {
    let world = factory();
    let library = Library::builtin().unwrap();
    let routine = Routine::load(&root().join("tests/data/routines/factory5.json"), &library).unwrap();
    assert!(routine.issues(&world, &Reach::default()).is_empty());
    let quad = Quadrotor::default();
    let settings = PreviewSettings::default();
    let mut seen = Vec::new();
    let plans = plan_primitives(
        &routine,
        Vec::new(),
        &library,
        &world,
        &quad,
        &settings,
        &AtomicBool::new(false),
        &mut |i, _| seen.push(i),
    )
    .unwrap();
    assert_eq!(seen, (0..routine.primitives.len()).collect::<Vec<_>>());
    // Each primitive ends at its target (within the target radius) and starts where the
    // previous ended.
    for (i, p) in plans.iter().enumerate() {
        let end = p.trajectory.eval(p.trajectory.duration(), 0);
        assert!(
            (end - nalgebra::Vector3::from(routine.primitives[i].target)).norm()
                <= settings.layout.target_radius + 0.06,
            "primitive {i} ends at {end:?}"
        );
        if i > 0 {
            assert!((p.trajectory.eval(0.0, 0) - plans[i - 1].end_pos).norm() < 1e-9);
        }
    }
    let f = frames(&plans, &quad, &routine, &world.scene.name).unwrap();
    let tags = f.primitive.as_ref().unwrap();
    assert_eq!(*tags.last().unwrap() as usize, routine.primitives.len() - 1);
    assert!(tags.windows(2).all(|w| w[1] == w[0] || w[1] == w[0] + 1));
    let post = post_process(&plans, &world, &quad, &settings, &routine).unwrap();
    assert!(post.report.passed, "{:?}", post.report.failures);
    let check = world.check_trajectory(&post.trajectory, 0.005, world.scene.drone_radius);
    assert!(check.collision.is_none(), "{:?}", check.collision);
    // Rest to rest: from a hover at the start to a hover after the last target (the braking
    // planned with the rest: the clearance and limits above cover it).
    let traj = &post.trajectory;
    let end = traj.duration();
    for d in 1..=3 {
        assert!(traj.eval(0.0, d).norm() < 1e-6, "derivative {d} at the start: {:?}", traj.eval(0.0, d));
        assert!(traj.eval(end, d).norm() < 1e-6, "derivative {d} at the end: {:?}", traj.eval(end, d));
    }
    let last = nalgebra::Vector3::from(*f.positions.last().unwrap());
    let v_last = plans.last().unwrap().trajectory.eval(plans.last().unwrap().trajectory.duration(), 1);
    assert!(
        (traj.eval(end, 0) - last).dot(&v_last) > 0.0,
        "the hover is beyond the last target, where the flight was heading"
    );
}

#[test]
fn replanning_from_an_edited_primitive_keeps_the_ones_before_it() {
    let world = factory();
    let library = Library::builtin().unwrap();
    let mut routine = Routine::load(&root().join("tests/data/routines/factory5.json"), &library).unwrap();
    routine.primitives.truncate(3);
    let (quad, settings, stop) = (Quadrotor::default(), PreviewSettings::default(), AtomicBool::new(false));
    let all = plan_primitives(&routine, Vec::new(), &library, &world, &quad, &settings, &stop, &mut |_, _| {}).unwrap();
    routine.primitives[2].target[2] += 0.5;
    let mut redone = Vec::new();
    let again = plan_primitives(&routine, all[..2].to_vec(), &library, &world, &quad, &settings, &stop, &mut |i, _| {
        redone.push(i)
    })
    .unwrap();
    assert_eq!(redone, vec![2]);
    assert_eq!(again[1].trajectory, all[1].trajectory);
    assert!((again[2].end_pos - all[2].end_pos).norm() > 0.2);
    // Cancellation stops before the next primitive.
    let cancelled = plan_primitives(
        &routine,
        Vec::new(),
        &library,
        &world,
        &quad,
        &settings,
        &AtomicBool::new(true),
        &mut |_, _| {},
    );
    assert!(matches!(cancelled, Err(aerodm::plan::preview::PreviewError::Cancelled)));
}

/// `mirrored`: the optimizer's layouts fly a maneuver's mirror image, judged from the planned
/// flight's own thrust (its acceleration plus gravity against the direction of travel), and
/// the side detector the model's generation uses agrees with it.
#[test]
fn a_mirrored_primitive_banks_and_rolls_the_other_way() {
    use aerodm::maneuver::design::{flies_mirrored, layout_heading};
    use nalgebra::Vector3;
    let world = factory();
    let library = Library::builtin().unwrap();
    let mut routine = Routine::load(&root().join("tests/data/routines/factory5.json"), &library).unwrap();
    routine.primitives.truncate(2); // a power loop, then a barrel roll
    routine.primitives.push(Primitive {
        target: [27.0, 6.5, 2.0],
        maneuver: "wall_ride".into(),
        mirrored: None,
        seed: 0,
        hold: 0.0,
    });
    let (quad, settings, stop) = (Quadrotor::default(), PreviewSettings::default(), AtomicBool::new(false));
    // The lateral thrust (towards the left of travel) where the flight first leans sideways.
    let lean = |t: &aerodm::minco::Trajectory| -> f64 {
        let n = (t.duration() / 0.01) as usize;
        (0..n)
            .map(|k| k as f64 * 0.01)
            .filter_map(|s| {
                let thrust = (t.eval(s, 2) + Vector3::new(0.0, 0.0, 9.81)).normalize();
                let v = t.eval(s, 1);
                // Where the flight has a horizontal direction (not while it turns back).
                let left = Vector3::new(-v.y, v.x, 0.0).try_normalize(1.0)?;
                Some(thrust.dot(&left))
            })
            .find(|d| d.abs() > 0.5)
            .expect("the maneuver leans sideways")
    };
    let mut sides = Vec::new();
    for mirrored in [None, Some(false), Some(true)] {
        for i in [1, 2] {
            routine.primitives[i].mirrored = mirrored;
        }
        let plans =
            plan_primitives(&routine, Vec::new(), &library, &world, &quad, &settings, &stop, &mut |_, _| {}).unwrap();
        let f = frames(&plans, &quad, &routine, &world.scene.name).unwrap();
        let tags = f.primitive.as_ref().unwrap();
        let mut side = Vec::new();
        for i in [1, 2] {
            let l = lean(&plans[i].trajectory);
            // The detector on the primitive's frames, in the layout's local frame.
            let start = plans[i - 1].end_pos;
            let psi = layout_heading(
                library.get(&routine.primitives[i].maneuver).unwrap(),
                start,
                Vector3::from(routine.primitives[i].target),
            );
            let r6 = f.r6.as_ref().unwrap();
            let own: Vec<aerodm::base::Frame> = (0..f.positions.len())
                .filter(|&k| tags[k] as usize == i)
                .map(|k| {
                    let (p, r) = (f.positions[k], r6[k]);
                    [
                        0.0,
                        p[0] as f32,
                        p[1] as f32,
                        p[2] as f32,
                        r[0] as f32,
                        r[1] as f32,
                        r[2] as f32,
                        r[3] as f32,
                        r[4] as f32,
                        r[5] as f32,
                    ]
                })
                .collect();
            assert_eq!(
                flies_mirrored(&own, &Vector3::new(-psi.sin(), psi.cos(), 0.0)),
                Some(l < 0.0),
                "primitive {i}, mirrored {mirrored:?}: lean {l:.2}"
            );
            side.push(l > 0.0);
        }
        sides.push(side);
    }
    // As designed, both lean left first (the roll through +y, the wall on the right); absent
    // is as designed; mirrored, both lean right.
    assert_eq!(sides, vec![vec![true, true], vec![true, true], vec![false, false]]);
    // The choice survives a save and a load, and is left out of files that make none.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.json");
    std::fs::write(&p, serde_json::to_string_pretty(&routine).unwrap()).unwrap();
    assert_eq!(Routine::load(&p, &library).unwrap(), routine);
    routine.primitives[1].mirrored = None;
    routine.primitives[2].mirrored = None;
    assert!(!serde_json::to_string(&routine).unwrap().contains("mirrored"));
}

/// Post-processing primitive by primitive (what the editor does after an edit): the flight is
/// continuous in position, velocity, acceleration and jerk across every seam (evaluated on
/// either side of it), its whole-flight report agrees with an independent sampling of the
/// flatness map and the exact geometry, and resuming after an edit of the last primitive from
/// the segments before it gives bit for bit what a fresh run gives.
#[test]
fn post_processing_primitive_by_primitive_is_continuous_checked_whole_and_resumable() {
    use aerodm::corridor::CorridorBuilder;
    use aerodm::plan::{LabeledFrames, PostProcessor, PostSettings};
    let world = factory();
    let library = Library::builtin().unwrap();
    let mut routine = Routine::load(&root().join("tests/data/routines/factory5.json"), &library).unwrap();
    routine.primitives.truncate(4);
    let (quad, settings, stop) = (Quadrotor::default(), PreviewSettings::default(), AtomicBool::new(false));
    let plans =
        plan_primitives(&routine, Vec::new(), &library, &world, &quad, &settings, &stop, &mut |_, _| {}).unwrap();
    let labeled = |plans: &[aerodm::plan::preview::PrimitivePlan], routine: &Routine| {
        LabeledFrames::from_file(&frames(plans, &quad, routine, "factory").unwrap(), "factory").unwrap()
    };
    let f = labeled(&plans, &routine);
    let corridors = CorridorBuilder::new(&world, PostSettings::default().corridor);
    let pp = PostProcessor::new(&corridors, quad, settings.post);
    let mut made = Vec::new();
    let (segments, post) = pp
        .run_incremental(&f, &[], &mut |s| {
            made.push(s.primitive);
            true
        })
        .unwrap()
        .unwrap();
    assert_eq!(made, vec![0, 1, 2, 3]);
    let traj = &post.trajectory;
    let pieces: usize = segments.iter().map(|s| s.result.trajectory.pieces.len()).sum();
    assert_eq!(traj.pieces.len(), pieces);
    assert!((traj.eval(0.0, 0) - f.pos[0]).norm() < 1e-9);
    assert!((traj.eval(traj.duration(), 0) - f.pos[f.pos.len() - 1]).norm() < 1e-9);
    // Continuity at each seam, from either side.
    let mut t = 0.0;
    for s in &segments[..segments.len() - 1] {
        t += s.result.trajectory.duration();
        for d in 0..4 {
            let (a, b) = (traj.eval(t - 1e-7, d), traj.eval(t + 1e-7, d));
            let scale = 1.0 + a.norm();
            assert!((a - b).norm() < 1e-3 * scale, "derivative {d} jumps at the seam t = {t:.3}: {a:?} vs {b:?}");
        }
    }
    // The report, checked independently: speed and collective thrust (|a + g|) from the
    // derivatives every 10 ms, the clearance by the exact geometry.
    assert!(post.report.passed, "{:?}", post.report.failures);
    let (mut worst_v, mut worst_f) = (0.0f64, (f64::INFINITY, 0.0f64));
    let n = (traj.duration() / 0.01) as usize;
    for k in 0..=n {
        let s = (k as f64 * 0.01).min(traj.duration());
        worst_v = worst_v.max(traj.eval(s, 1).norm());
        let thrust = (traj.eval(s, 2) + nalgebra::Vector3::new(0.0, 0.0, quad.gravity)).norm();
        worst_f = (worst_f.0.min(thrust), worst_f.1.max(thrust));
    }
    let tol = 1.0 + post.report.limits.tolerance;
    assert!(worst_v <= quad.v_max * tol, "speed {worst_v}");
    assert!(worst_f.0 >= quad.thrust_min / tol && worst_f.1 <= quad.thrust_max * tol, "thrust {worst_f:?}");
    let check = world.check_trajectory(traj, 0.005, world.scene.drone_radius);
    assert!(check.collision.is_none(), "{:?}", check.collision);
    // An edit of the last primitive: its layout is planned again, the frames before it stay.
    routine.primitives[3].target[2] += 0.5;
    let again =
        plan_primitives(&routine, plans[..3].to_vec(), &library, &world, &quad, &settings, &stop, &mut |_, _| {})
            .unwrap();
    let g = labeled(&again, &routine);
    // The seam before the edited primitive reads three of its frames: segments 0..=1 still hold.
    let mut resumed_made = Vec::new();
    let (resumed, resumed_post) = pp
        .run_incremental(&g, &segments[..2], &mut |s| {
            resumed_made.push(s.primitive);
            true
        })
        .unwrap()
        .unwrap();
    assert_eq!(resumed_made, vec![2, 3], "only the edited primitive and the one before it are optimized again");
    let (fresh, fresh_post) = pp.run_incremental(&g, &[], &mut |_| true).unwrap().unwrap();
    for (a, b) in resumed.iter().zip(&fresh) {
        assert_eq!(a.result.trajectory, b.result.trajectory, "segment {} differs from a fresh run", a.primitive);
    }
    assert_eq!(resumed_post.trajectory, fresh_post.trajectory);
    assert_eq!(resumed_post.report.passed, fresh_post.report.passed);
    assert_ne!(resumed[3].result.trajectory, segments[3].result.trajectory);
    // Stopped part-way, as the editor's worker stops when an edit supersedes the frames: no
    // flight, and no optimizer iteration once the stop test has said so (each solve under way
    // asks once more, then ends).
    use std::sync::atomic::{AtomicUsize, Ordering};
    let asked = AtomicUsize::new(0);
    let stop = || asked.fetch_add(1, Ordering::Relaxed) >= 300;
    let stopping = PostProcessor::new(&corridors, quad, settings.post).with_stop(&stop);
    let mut reported = Vec::new();
    let stopped = stopping
        .run_incremental(&g, &[], &mut |s| {
            reported.push(s.primitive);
            true
        })
        .unwrap();
    assert!(stopped.is_none(), "a stopped run gives no flight");
    assert!(reported.len() < 4, "segments reported after the stop: {reported:?}");
    let n = asked.load(Ordering::Relaxed);
    assert!(n <= 300 + 8, "the stop test was asked {n} times: solves went on after it said stop");
    assert!(matches!(stopping.run(&g), Err(aerodm::plan::PostError::Stopped)));
}
