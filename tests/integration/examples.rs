//! The example problems in `assets/problems/` optimize to trajectories that pass the post-check,
//! meet every key attitude within 15°, really fly inverted, and have no NaN anywhere.

use aerodm::bench::{EXAMPLE_PROBLEMS, example_problem};
use aerodm::flight::FlatnessMap;
use aerodm::optim::solve;
use nalgebra::Vector3;

#[test]
fn example_problems_optimize_to_flyable_inverted_trajectories() {
    for (name, _) in EXAMPLE_PROBLEMS {
        let problem = example_problem(name).unwrap_or_else(|| panic!("{name} parses"));
        let sol = solve(&problem).unwrap_or_else(|e| panic!("{name}: {e}"));
        let r = &sol.report;
        assert!(r.passed, "{name}: post-check failed: {:?}", r.violations);

        // Independently of the report: thrust direction at each keyframe time.
        let traj = &sol.trajectory;
        let mut t = 0.0;
        let mut keys = 0;
        for (i, w) in problem.waypoints.iter().enumerate() {
            if i > 0 {
                t += traj.pieces[i - 1].duration;
            }
            if let Some(z) = w.body_z {
                let thrust = traj.eval(t, 2) + Vector3::new(0.0, 0.0, problem.vehicle.gravity);
                let ang = thrust.normalize().dot(&Vector3::from(z).normalize()).clamp(-1.0, 1.0).acos().to_degrees();
                assert!(ang < 15.0, "{name}: keyframe {i} is {ang:.1}° off its reference");
                keys += 1;
            }
        }
        assert!(keys >= 4, "{name}: a maneuver given by its key attitudes");

        // A 1 ms sampling: no NaN, no singular attitude, and inverted flight.
        let mut map = FlatnessMap::new(&problem.vehicle);
        let mut min_z = 1.0_f64;
        let steps = (traj.duration() / 1e-3).ceil() as usize;
        for k in 0..=steps {
            let s = traj.state((k as f64 * 1e-3).min(traj.duration()));
            for v in [s.pos, s.vel, s.acc, s.jerk, s.snap] {
                assert!(v.iter().all(|x| x.is_finite()), "{name}: NaN at t = {}", s.t);
            }
            let out = traj.flat_output_with(&mut map, s.t).unwrap_or_else(|| panic!("{name}: singular at t = {}", s.t));
            assert!(
                out.thrust.is_finite()
                    && out.omega.iter().all(|x| x.is_finite())
                    && out.quat.coords.iter().all(|x| x.is_finite())
            );
            min_z = min_z.min(out.body_z().z);
        }
        assert!(min_z < -0.95, "{name}: must fly inverted, min body-z·e3 = {min_z}");
    }
}

#[test]
fn immelmann_and_wall_ride_problems_optimize() {
    // The two maneuvers the reference gives no key sequence for, derived here (see the
    // problems' descriptions): Immelmann = half loop up + half roll to upright; wall ride =
    // a bank of ~90° held over three keys.
    for (name, text) in [
        ("immelmann", include_str!("../../assets/problems/immelmann.json")),
        ("wall_ride", include_str!("../../assets/problems/wall_ride.json")),
    ] {
        let problem: aerodm::optim::Problem = serde_json::from_str(text).unwrap();
        let sol = solve(&problem).unwrap();
        assert!(sol.report.passed, "{name}: {:?}", sol.report.violations);
        let traj = &sol.trajectory;
        let start = traj.eval(0.0, 0);
        let end = traj.eval(traj.duration(), 0);
        if name == "immelmann" {
            assert!(sol.report.min_body_z < -0.95, "inverted at the top");
            assert!(end.z > start.z + 2.0 && end.x < start.x, "ends higher, heading reversed");
        } else {
            // Banked near 90°: thrust nearly horizontal at every wall key.
            assert!(sol.report.keyframe_errors_deg.iter().all(|(_, e)| *e < 15.0));
            assert!(end.x > start.x + 10.0, "advances along the wall");
        }
    }
}

/// The optimized example maneuvers are tracked in simulation by the geometric controller:
/// thrust direction within 10° and position within 0.10 m (the post-processing issue's bars;
/// the full attitude, yaw included, is reported: at low thrust the rotors' drag torque gives
/// little yaw authority, which this vehicle model keeps).
#[test]
fn optimized_examples_are_tracked_in_simulation() {
    for (name, _) in aerodm::bench::EXAMPLE_PROBLEMS {
        let p = aerodm::bench::example_problem(name).unwrap();
        let quad = p.vehicle;
        let sol = aerodm::optim::solve(&p).unwrap();
        assert!(sol.report.passed, "{name} passes its post-check");
        let r =
            aerodm::sim::fly_trajectory(&quad, &sol.trajectory, &aerodm::sim::SimSettings::default()).expect("flies");
        eprintln!(
            "{name}: tilt {:.2}°, attitude {:.2}°, position {:.3} m",
            r.max_tilt_error_deg, r.max_att_error_deg, r.max_pos_error
        );
        assert!(
            r.max_tilt_error_deg < 10.0 && r.max_pos_error < 0.10,
            "{name}: tilt {:.2}°, attitude {:.2}°, position {:.3} m",
            r.max_tilt_error_deg,
            r.max_att_error_deg,
            r.max_pos_error
        );
    }
}
