//! Finite-difference checks of the whole objective and of each term inside it, and solves.

use super::*;
use crate::optim::problem::Waypoint;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn wp(p: [f64; 3], z: Option<[f64; 3]>) -> Waypoint {
    Waypoint { pos: p, body_z: z, time: None, radius: Some(0.3), yaw: None }
}

/// ∂cost/∂x_i by the fourth-order central stencil (step 1e-6).
fn fd_partial(opt: &mut SpatialTemporal, x: &[f64], i: usize) -> f64 {
    fd_partial_step(opt, x, i, 1e-6)
}

/// ∂cost/∂x_i by the fourth-order central stencil with step `h`.
fn fd_partial_step(opt: &mut SpatialTemporal, x: &[f64], i: usize, h: f64) -> f64 {
    let mut scratch = vec![0.0; x.len()];
    let mut at = |d: f64| {
        let mut xx = x.to_vec();
        xx[i] += d;
        opt.cost(&xx, &mut scratch)
    };
    (-at(2.0 * h) + 8.0 * at(h) - 8.0 * at(-h) + at(-2.0 * h)) / (12.0 * h)
}

/// A problem where every penalty is active at the starting point.
fn busy_problem(order: usize) -> Problem {
    let box_around = |lo: [f64; 3], hi: [f64; 3]| crate::base::Aabb { min: lo, max: hi }.polytope();
    Problem {
        description: None,
        vehicle: Quadrotor {
            v_max: 3.0,
            thrust_max: 14.0,
            omega_xy_max: 1.0,
            omega_z_max: 0.3,
            ..Quadrotor::default()
        },
        start: Default::default(),
        end: Default::default(),
        soft_start: None,
        soft_end: None,
        waypoints: vec![
            wp([0.0, 0.0, 1.0], None),
            Waypoint { time: Some(0.6), ..wp([2.0, 0.5, 1.6], Some([-1.0, 0.2, 0.3])) },
            Waypoint { time: Some(0.5), ..wp([3.0, -0.5, 2.5], Some([0.1, 0.3, -1.0])) },
            wp([5.0, 0.0, 1.0], None),
        ],
        bounds: Some(crate::base::Aabb { min: [-1.0, -2.0, 0.6], max: [5.4, 2.0, 2.6] }),
        polytopes: vec![
            box_around([-0.5, -0.3, 0.5], [2.2, 0.6, 1.7]),
            box_around([1.5, -0.6, 1.2], [3.2, 0.7, 2.6]),
            box_around([2.5, -0.6, 0.8], [5.5, 0.4, 2.7]),
        ],
        yaw: None,
        settings: Settings { order, ..Settings::default() },
    }
}

#[test]
fn whole_objective_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for order in [3, 4] {
        let problem = busy_problem(order);
        let mut opt = SpatialTemporal::new(&problem).unwrap();
        let x0 = opt.initial(&problem);
        opt.update_quadrature(&x0);
        for trial in 0..4 {
            let x: Vec<f64> = x0.iter().map(|v| v + rng.random_range(-0.05..0.05) * (trial as f64)).collect();
            let mut g = vec![0.0; x.len()];
            let f0 = opt.cost(&x, &mut g);
            assert!(f0.is_finite() && f0 > 0.0);
            for i in 0..x.len() {
                let fd = fd_partial(&mut opt, &x, i);
                let rel = (fd - g[i]).abs() / (1.0 + fd.abs().max(g[i].abs()));
                assert!(rel < 1e-5, "order {order} var {i}: fd {fd} vs {}, rel {rel}", g[i]);
            }
        }
    }
}

#[test]
fn soft_ends_gradient_matches_finite_differences() {
    use crate::optim::problem::SoftEnd;
    for order in [3, 4] {
        let mut problem = busy_problem(order);
        problem.start =
            crate::base::BoundaryState { vel: [1.0, 0.5, 0.0], acc: [0.0, 2.0, 1.0], jerk: [3.0, 0.0, 0.0] };
        problem.end =
            crate::base::BoundaryState { vel: [0.5, -1.0, 0.3], acc: [1.0, 0.0, -2.0], jerk: [0.0, 1.0, 0.0] };
        problem.soft_start = Some(SoftEnd { vel: 3.0, acc: 0.5, jerk: 0.1 });
        problem.soft_end = Some(SoftEnd { vel: 2.0, acc: 0.7, jerk: 0.2 });
        let mut opt = SpatialTemporal::new(&problem).unwrap();
        let mut x = opt.initial(&problem);
        assert_eq!(x.len(), opt.dim());
        let k0 = problem.pieces() + 3 * (problem.pieces() - 1);
        assert_eq!(x.len() - k0, 2 * 3 * (order - 1));
        // Move the boundary derivatives off their given values so the tie is active.
        for (i, v) in x[k0..].iter_mut().enumerate() {
            *v += 0.3 * ((i as f64) * 1.7).sin();
        }
        opt.update_quadrature(&x);
        let mut g = vec![0.0; x.len()];
        let f0 = opt.cost(&x, &mut g);
        assert!(f0.is_finite());
        for i in 0..x.len() {
            let fd = fd_partial(&mut opt, &x, i);
            let rel = (fd - g[i]).abs() / (1.0 + fd.abs().max(g[i].abs()));
            assert!(rel < 1e-5, "order {order} var {i}: fd {fd} vs {}, rel {rel}", g[i]);
        }
        // The trajectory starts with the variables' derivatives.
        let traj = opt.trajectory(&x).unwrap();
        let v0 = traj.eval(0.0, 1);
        assert!((v0 - Vector3::new(x[k0], x[k0 + 1], x[k0 + 2])).norm() < 1e-9);
    }
}

#[test]
fn each_penalty_term_alone_matches_finite_differences() {
    // Switch all but one term off (weights to ~0), so a cancellation between terms cannot
    // hide a wrong gradient.
    let cases: Vec<(&str, Problem)> = vec![
        ("energy", only(&|s| s.weight_energy = 1.0)),
        ("time", only(&|s| s.weight_time = 1.0)),
        ("attitude", only(&|s| s.weight_attitude = 1.0)),
        ("attitude funnel", only(&|s| s.chi_attitude = 1.0)),
        ("corridor", only(&|s| s.chi_corridor = 1.0)),
        ("speed", only(&|s| s.chi_speed = 1.0)),
        ("thrust", only(&|s| s.chi_thrust = 1.0)),
        ("omega_xy", only(&|s| s.chi_omega_xy = 1.0)),
        ("omega_z", only(&|s| s.chi_omega_z = 1.0)),
        ("waypoint radius", only(&|s| s.chi_waypoint = 1.0)),
        ("yaw acceleration", only(&|s| s.chi_yaw_acc = 1.0)),
        (
            "rotor authority",
            only(&|s| {
                s.chi_rotor = 1.0;
                s.rotor_share = 0.05;
            }),
        ),
        (
            "yaw acceleration, tight",
            only(&|s| {
                s.chi_yaw_acc = 1.0;
                s.yaw_acc_share = 0.01;
            }),
        ),
    ];
    for (name, problem) in cases {
        let mut opt = SpatialTemporal::new(&problem).unwrap();
        // Move the inner waypoints off their anchors so the waypoint term is active too.
        assert_gradient(name, &mut opt, &problem, 0.5);
    }
}

/// The busy problem with every term weighted ~0, then `f` applied (to switch one on).
fn only(f: &dyn Fn(&mut Settings)) -> Problem {
    let mut p = busy_problem(4);
    let tiny = 1e-30;
    let s = &mut p.settings;
    s.weight_energy = tiny;
    s.weight_time = tiny;
    s.weight_attitude = 0.0;
    s.chi_attitude = tiny;
    s.chi_corridor = tiny;
    s.chi_speed = tiny;
    s.chi_thrust = tiny;
    s.chi_omega_xy = tiny;
    s.chi_omega_z = tiny;
    s.chi_waypoint = tiny;
    s.chi_rotor = tiny;
    f(s);
    p
}

/// The cost at the problem's initial point (its first inner-waypoint coordinate moved by
/// `shift`) is active and its gradient matches finite differences in every variable.
fn assert_gradient(name: &str, opt: &mut SpatialTemporal, problem: &Problem, shift: f64) {
    assert_gradient_step(name, opt, problem, shift, 1e-6)
}

/// [`assert_gradient`] with finite differences of step `h`.
fn assert_gradient_step(name: &str, opt: &mut SpatialTemporal, problem: &Problem, shift: f64, h: f64) {
    let mut x = opt.initial(problem);
    x[problem.pieces()] += shift;
    opt.update_quadrature(&x);
    let mut g = vec![0.0; x.len()];
    let f0 = opt.cost(&x, &mut g);
    assert!(f0 > 1e-6, "{name}: the term must be active (cost {f0})");
    for i in 0..x.len() {
        let fd = fd_partial_step(opt, &x, i, h);
        let rel = (fd - g[i]).abs() / (1e-3 * f0.abs() + fd.abs().max(g[i].abs()));
        assert!(rel < 1e-5, "{name} var {i}: fd {fd} vs {}, rel {rel}", g[i]);
    }
}

/// A field given by its formula and its gradient's.
struct Analytic<F>(F);

impl<F> std::fmt::Debug for Analytic<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Analytic")
    }
}

impl<F: Fn(&Vector3<f64>) -> (f64, Vector3<f64>) + Send + Sync> DistanceField for Analytic<F> {
    fn value_grad(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        (self.0)(p)
    }
}

#[test]
fn clearance_term_alone_matches_finite_differences_and_pushes_the_flight_away() {
    // Every other term off.
    let problem = only(&|_| {});
    // A bilinear field (smooth, so nothing puts a kink under the finite differences), below
    // the keep-away distance over part of the flight.
    let bilinear = std::sync::Arc::new(Analytic(|p: &Vector3<f64>| {
        let v = 0.2 + 0.5 * (p.z - 1.6) + 0.3 * (p.x - 2.0) * (p.y - 0.5);
        (v, Vector3::new(0.3 * (p.y - 0.5), 0.3 * (p.x - 2.0), 0.5))
    }));
    let mut opt = SpatialTemporal::new(&problem).unwrap();
    opt.clearance = Some(Clearance { field: bilinear, distance: 0.3, weight: 1.0 });
    // Step 1e-4: this cost sums to ~1 over many quadrature nodes, and at 1e-6 the stencil's
    // round-off (±5e-7 on a partial of 0.047, measured) is the tolerance's size; at 1e-4 the
    // differences agree with the gradient to 1e-8 (the field is smooth, no kink nearby).
    assert_gradient_step("clearance", &mut opt, &problem, 0.05, 1e-4);
    // Solved with it, a straight flight through a ball keeps its distance from it (checked
    // on the exact sphere, not the grid); solved without, it flies through it.
    let center = Vector3::new(3.0, 0.0, 1.5);
    let free = Problem {
        waypoints: vec![
            wp([0.0, 0.0, 1.5], None),
            Waypoint { radius: Some(2.0), ..wp([3.0, 0.0, 1.5], None) },
            wp([6.0, 0.0, 1.5], None),
        ],
        bounds: None,
        polytopes: Vec::new(),
        ..busy_problem(4)
    };
    let free = Problem { vehicle: Quadrotor::default(), settings: Settings::default(), ..free };
    let ball = |traj: &Trajectory| {
        (0..=400)
            .map(|k| (traj.eval(traj.duration() * k as f64 / 400.0, 0) - center).norm() - 0.4)
            .fold(f64::INFINITY, f64::min)
    };
    let without = solve(&free).unwrap();
    assert!(ball(&without.trajectory) < 0.0, "the plain solve passes through the ball ({})", ball(&without.trajectory));
    let ball_field = std::sync::Arc::new(Analytic(move |p: &Vector3<f64>| {
        let d = p - center;
        (d.norm() - 0.4, d / d.norm().max(1e-12))
    }));
    let with = solve_with(&free, Some(&Clearance::new(ball_field, 0.3))).unwrap();
    assert!(ball(&with.trajectory) > 0.28, "kept {} m from the ball", ball(&with.trajectory));
    assert!(!with.report.violations.iter().any(|v| v.constraint == "clearance"), "{:?}", with.report.violations);
}
