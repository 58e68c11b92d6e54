//! FIRI corridors in the real venues, post-processing of noisy maneuver frames, and its bad
//! input. Every property is checked independently of the code under test: containment by the
//! H-representation, freedom by the exact geometry (parry), limits by the flatness map.

use std::path::Path;

use aerodm::base::FramesFile;
use aerodm::corridor::{CorridorBuilder, CorridorSettings};
use aerodm::eval::postprocess::{Source, place};
use aerodm::flight::{FlatnessMap, Heading, Quadrotor};
use aerodm::minco::AttitudeTrack;
use aerodm::plan::{LabeledFrames, PostError, PostProcessor, PostSettings};
use aerodm::sim::{SimSettings, fly_frames, fly_trajectory};
use aerodm::world::World;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn venue(name: &str) -> World {
    World::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes").join(format!("{name}.json"))).unwrap()
}

#[test]
fn firi_polytopes_in_the_venues_hold_their_seed_and_no_obstacle() {
    for name in ["forest", "factory", "workshop"] {
        let world = venue(name);
        let b = CorridorBuilder::new(&world, CorridorSettings::default());
        let need = b.inflate() + 0.05;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (lo, hi) = b.flyable();
        let mut tested = 0;
        while tested < 12 {
            let a = Vector3::from_fn(|k, _| rng.random_range(lo[k]..hi[k]));
            let c = a + Vector3::from_fn(|_, _| rng.random_range(-0.8..0.8));
            if world.signed_distance(&a) < need
                || world.signed_distance(&c) < need
                || world.sweep(&a, &c, need).is_some()
                || !(0..3).all(|k| c[k] > lo[k] && c[k] < hi[k])
            {
                continue;
            }
            tested += 1;
            let p = b.polytope(&a, &c).unwrap();
            assert!(p.contains(&a, 1e-7) && p.contains(&c, 1e-7), "{name}: seed outside its polytope");
            assert!(p.vertices().len() >= 4, "{name}: degenerate polytope");
            // Independent check: points drawn inside are free by the exact geometry, with the
            // drone radius and the margin to spare.
            for x in p.sample_inside(400, &mut rng).iter().chain(p.vertices().iter()) {
                let d = world.signed_distance(x);
                assert!(
                    d >= world.scene.drone_radius + b.settings.margin - 1e-6,
                    "{name}: a point of the polytope is {d:.3} m from an obstacle"
                );
            }
        }
    }
}

/// The optimized example of a maneuver sampled at 0.1 s.
fn example_source(name: &str) -> Source {
    let (mut s, errors) = aerodm::eval::postprocess::example_sources(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/problems"),
        &[name],
    );
    assert!(errors.is_empty(), "{errors:?}");
    s.remove(0)
}

fn noisy(pos: &[Vector3<f64>], rot: &[nalgebra::Matrix3<f64>], rng: &mut ChaCha8Rng) -> LabeledFrames {
    aerodm::eval::postprocess::noisy_frames(pos, rot, &aerodm::eval::postprocess::ExperimentSettings::default(), rng)
}

#[test]
fn noisy_maneuvers_post_process_into_flyable_collision_free_trajectories() {
    let world = venue("factory");
    let settings = PostSettings::default();
    let corridors = CorridorBuilder::new(&world, settings.corridor);
    let quad = Quadrotor::default();
    let pp = PostProcessor::new(&corridors, quad, settings);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut passed = 0;
    let names = ["power_loop", "barrel_roll", "split_s", "immelmann", "wall_ride"];
    for name in names {
        let src = example_source(name);
        let (pos, rot) = place(&world, &src, world.scene.drone_radius + world.scene.safety_margin, 3000, &mut rng)
            .expect("fits in the factory");
        let frames = noisy(&pos, &rot, &mut rng);
        let res = pp.run(&frames).unwrap();
        let r = &res.report;
        let raw = fly_frames(&quad, &SimSettings::default(), 0.1, &frames.pos, &frames.rot);
        eprintln!(
            "{name}: passed {} ({:?}), attempts {}, keys ≤ {:.1}°, raw frames tilt {:?}",
            r.passed,
            r.failures,
            r.attempts.len(),
            r.whole.max_key_error_deg,
            raw.map(|s| s.max_tilt_error_deg)
        );
        if !r.passed {
            continue;
        }
        passed += 1;
        let traj = &res.trajectory;
        // Independently: collision-free by the precise check, limits by the flatness map,
        // key attitudes against the noisy frames' body z.
        let check = world.check_trajectory(traj, 0.005, world.scene.drone_radius);
        assert!(check.collision.is_none(), "{name}: {:?}", check.collision);
        // Thrust and |ω_xy| do not depend on the heading: the velocity heading's map checks them.
        let mut map = FlatnessMap::new(&quad);
        let vehicle = res.problem.vehicle;
        let Heading::Transported { follow_rate: follow } = vehicle.heading else {
            panic!("{name}: flown heading {:?}", vehicle.heading)
        };
        let mut flown = AttitudeTrack::new(traj, &vehicle);
        let tol = 1.0 + settings.optim.limit_tolerance;
        for k in 0..=(traj.duration() / 0.005) as usize {
            let t = (k as f64 * 0.005).min(traj.duration());
            let fo = traj.flat_output_with(&mut map, t).unwrap();
            assert!(traj.state(t).vel.norm() <= quad.v_max * tol);
            assert!(
                fo.thrust <= quad.thrust_max * tol && fo.thrust >= quad.thrust_min * (2.0 - tol),
                "{name}: thrust {} at {t}",
                fo.thrust
            );
            assert!(fo.omega.xy().norm() <= quad.omega_xy_max * tol * 1.01, "{name}: rates {} at {t}", fo.omega);
            // The flown (transported) heading turns at no more than its follow rate.
            let flown = flown.flat_output(t).unwrap();
            assert!((flown.body_z() - fo.body_z()).norm() < 1e-9);
            assert!(flown.omega.z.abs() <= follow + 1e-3, "{name}: flown yaw rate {} at {t}", flown.omega.z);
        }
        let starts = traj.piece_starts();
        let keys = aerodm::plan::keyframes(&frames, settings.alpha_deg);
        for (i, &f) in res.waypoint_frames.iter().enumerate() {
            if i == 0 || i + 1 == res.waypoint_frames.len() || !keys.contains(&f) {
                continue;
            }
            let thrust = traj.eval(starts[i], 2) + Vector3::new(0.0, 0.0, quad.gravity);
            let ang = thrust.normalize().dot(&frames.rot[f].column(2)).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(ang <= 20.0 + 1e-9, "{name}: key frame {f} is {ang:.1}° off");
        }
        // Simulated tracking of the result.
        let sim = fly_trajectory(&vehicle, traj, &SimSettings::default()).unwrap();
        eprintln!(
            "{name}: tracking attitude {:.1}° (tilt {:.1}°), position {:.3} m",
            sim.max_att_error_deg, sim.max_tilt_error_deg, sim.max_pos_error
        );
        assert!(
            sim.max_att_error_deg < 10.0 && sim.max_pos_error < 0.10,
            "{name}: tracking {:.1}° {:.3} m",
            sim.max_att_error_deg,
            sim.max_pos_error
        );
    }
    assert!(passed >= 4, "{passed} of {} noisy maneuvers post-processed", names.len());
}

/// The thrust floor is a margin the plan keeps where it can, not a limit: a result that dips
/// under the floor but stays within what the vehicle can do passes, and a thrust failure is
/// judged against the vehicle's own limits (the report's `limits`).
#[test]
fn the_report_judges_the_vehicles_thrust_not_the_planning_floor() {
    let world = venue("factory");
    let floor = 9.0;
    // Stopped early, the plan has not yet lifted its thrust above the floor everywhere.
    let mut settings = PostSettings { thrust_floor: floor, fallbacks: false, ..PostSettings::default() };
    (settings.optim.max_iterations, settings.optim.max_retries) = (40, 0);
    let corridors = CorridorBuilder::new(&world, settings.corridor);
    let quad = Quadrotor::default();
    let pp = PostProcessor::new(&corridors, quad, settings);
    assert_eq!(pp.planning_vehicle().thrust_min, floor);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let src = example_source("power_loop");
    let (pos, rot) =
        place(&world, &src, world.scene.drone_radius + world.scene.safety_margin, 3000, &mut rng).expect("fits");
    let res = pp.run(&noisy(&pos, &rot, &mut rng)).unwrap();
    let r = &res.report;
    assert_eq!(r.limits.thrust, [quad.thrust_min, quad.thrust_max]);
    // The least thrust flown, by the flatness map every 5 ms.
    let mut map = FlatnessMap::new(&quad);
    let traj = &res.trajectory;
    let low = (0..=(traj.duration() / 0.005) as usize)
        .map(|k| traj.flat_output_with(&mut map, (k as f64 * 0.005).min(traj.duration())).unwrap().thrust)
        .fold(f64::INFINITY, f64::min);
    let tol = settings.optim.limit_tolerance;
    assert!(low < floor * (1.0 - tol), "the loop undercuts its floor somewhere (else this tests nothing): {low}");
    assert!(low > quad.thrust_min, "and stays within the vehicle's limit (else this tests nothing): {low}");
    let under = r.failures.iter().filter(|f| f.constraint == "thrust" && f.value < quad.thrust_max).collect::<Vec<_>>();
    assert_eq!(!under.is_empty(), low < quad.thrust_min * (1.0 - tol), "least thrust {low}: {under:?}");
    for f in &under {
        assert!((f.limit - quad.thrust_min * (1.0 - tol)).abs() < 1e-9, "judged against {} m/s²", f.limit);
    }
}

#[test]
fn bad_frames_get_errors_that_name_the_problem() {
    let world = venue("factory");
    let corridors = CorridorBuilder::new(&world, CorridorSettings::default());
    let pp = PostProcessor::new(&corridors, Quadrotor::default(), PostSettings::default());
    let up = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let good = || {
        let mut f = FramesFile::new(0.1, (0..10).map(|k| [5.0 + 0.3 * k as f64, 0.0, 3.0]).collect());
        f.r6 = Some(vec![up; 10]);
        f
    };
    let err = |f: &FramesFile| LabeledFrames::from_file(f, "factory").map(|_| ()).unwrap_err().to_string();
    let mut f = good();
    f.positions[3][1] = f64::NAN;
    assert!(err(&f).contains("positions[3]"), "{}", err(&f));
    let mut f = good();
    f.positions.truncate(1);
    f.r6 = Some(vec![up]);
    assert!(err(&f).contains("at least 2 frames"), "{}", err(&f));
    let mut f = good();
    f.r6 = None;
    assert!(err(&f).contains("r6"), "{}", err(&f));
    let mut f = good();
    f.r6.as_mut().unwrap()[2] = [0.0; 6];
    assert!(err(&f).contains("r6[2]"), "{}", err(&f));
    let mut f = good();
    f.scene = Some("forest".into());
    assert!(err(&f).contains("forest") && err(&f).contains("factory"), "{}", err(&f));
    let mut f = good();
    f.dt = 0.0;
    assert!(err(&f).contains("dt"), "{}", err(&f));
    // Holds: only at frame 0 or a primitive's last frame, in order, each for a time > 0.
    use aerodm::base::Hold;
    let two = |mut f: FramesFile| {
        f.primitive = Some((0..10).map(|k| u32::from(k >= 5)).collect());
        f
    };
    let mut f = two(good());
    f.holds = vec![Hold { frame: 0, seconds: 1.0 }, Hold { frame: 4, seconds: 2.0 }, Hold { frame: 9, seconds: 1.0 }];
    assert!(LabeledFrames::from_file(&f, "factory").is_ok());
    f.holds[1].frame = 3;
    assert!(err(&f).contains("holds[1].frame") && err(&f).contains("last frame of a primitive"), "{}", err(&f));
    f.holds[1] = Hold { frame: 4, seconds: -1.0 };
    assert!(err(&f).contains("holds[1].seconds"), "{}", err(&f));
    f.holds = vec![Hold { frame: 4, seconds: 1.0 }, Hold { frame: 0, seconds: 1.0 }];
    assert!(err(&f).contains("holds[1].frame") && err(&f).contains("increasing"), "{}", err(&f));
    // A frame inside an obstacle: named with its index, time and the obstacle.
    let body = &world.bodies[0];
    let inside = 0.5 * (body.aabb.0 + body.aabb.1);
    assert!(world.signed_distance(&inside) < world.scene.drone_radius);
    let mut f = good();
    f.positions[4] = inside.into();
    let frames = LabeledFrames::from_file(&f, "factory").unwrap();
    match pp.run(&frames) {
        Err(e @ PostError::FrameInObstacle { frame: 4, .. }) => assert!(e.to_string().contains(&body.name), "{e}"),
        other => panic!("expected a frame-in-obstacle error, got {:?}", other.map(|r| r.report.passed)),
    }
}

#[test]
fn cli_post_processes_frames_and_simulates_the_result() {
    let world = venue("factory");
    let src = example_source("power_loop");
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (pos, rot) = place(&world, &src, 0.4, 3000, &mut rng).unwrap();
    let frames = noisy(&pos, &rot, &mut rng);
    let mut f = FramesFile::new(0.1, frames.pos.iter().map(|p| (*p).into()).collect());
    f.r6 = Some(frames.rot.iter().map(aerodm::flight::rotation::matrix_to_r6).collect());
    f.scene = Some("factory".into());
    let dir = tempfile::tempdir().unwrap();
    let (fp, tp, rp, sp, png) = (
        dir.path().join("f.json"),
        dir.path().join("t.json"),
        dir.path().join("r.json"),
        dir.path().join("s.json"),
        dir.path().join("s.png"),
    );
    std::fs::write(&fp, serde_json::to_string(&f).unwrap()).unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/factory.json");
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_aerodm")).args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!err.contains("panicked"), "{err}");
        (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into_owned(), err)
    };
    let (code, _, err) = run(&[
        "postprocess",
        fp.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "-o",
        tp.to_str().unwrap(),
        "--report",
        rp.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&rp).unwrap()).unwrap();
    assert_eq!(report["passed"], true);
    for key in ["limits", "whole", "primitives", "failures", "attempts", "optimizer"] {
        assert!(report.get(key).is_some(), "report has {key}");
    }
    // The trajectory file is what the other tools read: the scene check agrees it is free.
    let (code, out, err) = run(&["scene", "check", scene.to_str().unwrap(), tp.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\"collision\": null"), "{out}");
    let (code, _, err) =
        run(&["simulate", tp.to_str().unwrap(), "-o", sp.to_str().unwrap(), "--plot", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let sim: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&sp).unwrap()).unwrap();
    assert!(sim["result"]["max_pos_error"].as_f64().unwrap() < 0.1);
    assert!(image::open(&png).unwrap().width() > 100);
    // Existing outputs are kept unless asked; a scene mismatch is named.
    let (code, _, err) =
        run(&["postprocess", fp.to_str().unwrap(), "--scene", scene.to_str().unwrap(), "-o", tp.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains("already exists"), "{err}");
    let forest = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/forest.json");
    let (code, _, err) = run(&[
        "postprocess",
        fp.to_str().unwrap(),
        "--scene",
        forest.to_str().unwrap(),
        "-o",
        dir.path().join("x.json").to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("scene") && err.contains("factory"), "{err}");
}

#[test]
fn corridors_along_maneuvers_cover_every_frame_and_consecutive_polytopes_intersect() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for name in ["forest", "factory"] {
        let world = venue(name);
        let b = CorridorBuilder::new(&world, CorridorSettings::default());
        for m in ["power_loop", "barrel_roll", "wall_ride"] {
            let src = example_source(m);
            let (pos, _) = place(&world, &src, world.scene.drone_radius + world.scene.safety_margin, 3000, &mut rng)
                .expect("fits");
            let c = b.along(&pos).unwrap();
            assert_eq!(c.polytopes.len(), c.spans.len());
            assert_eq!(c.spans.first().unwrap().0, 0);
            assert_eq!(c.spans.last().unwrap().1, pos.len() - 1);
            for (j, (p, &(s, e))) in c.polytopes.iter().zip(&c.spans).enumerate() {
                for (k, f) in pos.iter().enumerate().take(e + 1).skip(s) {
                    assert!(p.contains(f, 1e-7), "{name} {m}: frame {k} outside polytope {j}");
                }
                if j + 1 < c.polytopes.len() {
                    assert_eq!(e, c.spans[j + 1].0, "{name} {m}: spans share their boundary frame");
                    let (x, _) = p
                        .intersection_ball(&c.polytopes[j + 1], &pos[e], 20.0)
                        .unwrap_or_else(|| panic!("{name} {m}: polytopes {j} and {} do not intersect", j + 1));
                    assert!(p.contains(&x, 1e-7) && c.polytopes[j + 1].contains(&x, 1e-7));
                }
            }
        }
    }
}
