//! One pure penalty per constraint of the spatial-temporal optimizer, each with its gradient
//! with respect to its own inputs: [`SpatialTemporal::cost`](super::SpatialTemporal::cost)
//! integrates them along the pieces and carries the gradients through the flatness map and
//! MINCO's adjoint. All but the keyframe pull are smoothed-L1 ([`smoothed_l1`]) penalties on the
//! excess over a limit (in m, m/s, m/s², rad/s), so the gradient stays bounded far from
//! feasibility. `mu` is the smoothing width, `chi` the weight.

use nalgebra::Vector3;

use super::penalty::smoothed_l1;

/// Position `p` outside a corridor polytope's faces (`n·p ≤ d` inside): the sum over the faces
/// it lies beyond, and `∂/∂p`.
pub fn corridor(faces: &[(Vector3<f64>, f64)], p: &Vector3<f64>, mu: f64, chi: f64) -> (f64, Vector3<f64>) {
    let (mut pen, mut gp) = (0.0, Vector3::zeros());
    for (nrm, d) in faces {
        let viol = nrm.dot(p) - d;
        if viol > 0.0 {
            let (f, df) = smoothed_l1(viol, mu);
            pen += chi * f;
            gp += nrm * (chi * df);
        }
    }
    (pen, gp)
}

/// A signed distance `d` (with gradient `grad_d` at the position) closer than `distance`: the
/// penalty and `∂/∂p`.
pub fn clearance(d: f64, grad_d: &Vector3<f64>, distance: f64, mu: f64, chi: f64) -> (f64, Vector3<f64>) {
    let viol = distance - d;
    if viol > 0.0 {
        let (f, df) = smoothed_l1(viol, mu);
        (chi * f, -grad_d * (chi * df))
    } else {
        (0.0, Vector3::zeros())
    }
}

/// Speed `|v|` over `v_max`: the penalty and `∂/∂v`.
pub fn speed(v: &Vector3<f64>, v_max: f64, mu: f64, chi: f64) -> (f64, Vector3<f64>) {
    let speed = v.norm();
    let viol = speed - v_max;
    if viol > 0.0 {
        let (f, df) = smoothed_l1(viol, mu);
        (chi * f, v * (chi * df / speed))
    } else {
        (0.0, Vector3::zeros())
    }
}

/// Collective thrust `f` outside `[mean − radius, mean + radius]`: the penalty and `∂/∂f`.
pub fn thrust(f: f64, mean: f64, radius: f64, mu: f64, chi: f64) -> (f64, f64) {
    let viol = (f - mean).abs() - radius;
    if viol > 0.0 {
        let (p, dp) = smoothed_l1(viol, mu);
        (chi * p, chi * dp * (f - mean).signum())
    } else {
        (0.0, 0.0)
    }
}

/// Roll/pitch rate `|(ω_x, ω_y)|` over its limit: the penalty and `∂/∂ω` (zero along z).
pub fn omega_xy(om: &Vector3<f64>, max: f64, mu: f64, chi: f64) -> (f64, Vector3<f64>) {
    let wxy = (om.x * om.x + om.y * om.y).sqrt();
    let viol = wxy - max;
    if viol > 0.0 {
        let (f, df) = smoothed_l1(viol, mu);
        (chi * f, Vector3::new(chi * df * om.x / wxy, chi * df * om.y / wxy, 0.0))
    } else {
        (0.0, Vector3::zeros())
    }
}

/// Yaw rate `|ω_z|` over its limit: the penalty and `∂/∂ω_z`.
pub fn omega_z(wz: f64, max: f64, mu: f64, chi: f64) -> (f64, f64) {
    let viol = wz.abs() - max;
    if viol > 0.0 {
        let (f, df) = smoothed_l1(viol, mu);
        (chi * f, chi * df * wz.signum())
    } else {
        (0.0, 0.0)
    }
}

/// The yaw-acceleration penalty of one pair of quadrature nodes `h` apart, with yaw rates and
/// thrusts `(ω₀, f₀)`, `(ω₁, f₁)`: `h χ L1(|ω₁ − ω₀|/h − gain (f₀ + f₁)/2)`, the yaw torque the
/// change needs beyond a share of what the mean thrust leaves (`gain = share κ m / J_z`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawAcc {
    /// The penalty.
    pub cost: f64,
    /// `∂/∂ω₁` (`∂/∂ω₀` is its negative).
    pub d_omega: f64,
    /// `∂/∂f₀ = ∂/∂f₁`.
    pub d_thrust: f64,
    /// `∂/∂h`.
    pub d_h: f64,
}

/// [`YawAcc`] of a node pair, `None` where the limit holds.
pub fn yaw_acc(w0: f64, f0: f64, w1: f64, f1: f64, h: f64, gain: f64, mu: f64, chi: f64) -> Option<YawAcc> {
    let r = (w1 - w0) / h;
    let viol = r.abs() - gain * 0.5 * (f0 + f1);
    if viol <= 0.0 {
        return None;
    }
    let (fv, dfv) = smoothed_l1(viol, mu);
    Some(YawAcc {
        cost: h * chi * fv,
        d_omega: chi * dfv * r.signum(),
        d_thrust: -h * chi * dfv * gain * 0.5,
        // ∂/∂h of h·χ·F(|Δω|/h − lim).
        d_h: chi * (fv - dfv * r.abs()),
    })
}

/// The roll/pitch angular acceleration the thrust axis needs, `h = |P z̈|` (`z = τ/|τ|`, `P = I −
/// z zᵀ`, `z̈` from `(τ, j, s)` = (thrust vector, jerk, snap)), and its gradients `∂h/∂τ`,
/// `∂h/∂j`, `∂h/∂s`. Every heading gives `|α_xy| = h` up to the yaw-rate terms `ω_z ω`
/// (`minco::AttitudeTrack::angular_acceleration`). `None` at zero thrust or `h = 0`.
pub fn tilt_acceleration(tau: &Vector3<f64>, j: &Vector3<f64>, s: &Vector3<f64>) -> Option<(f64, [Vector3<f64>; 3])> {
    let f = tau.norm();
    if f < 1e-9 {
        return None;
    }
    let z = tau / f;
    let (zj, zs) = (z.dot(j), z.dot(s));
    let zd = (j - z * zj) / f;
    // r = P z̈ = (P s − 2 ż (z·j)) / f.
    let r = (s - z * zs - zd * (2.0 * zj)) / f;
    let h = r.norm();
    if h < 1e-12 {
        return None;
    }
    let gr = r / h;
    let grzd = gr.dot(&zd);
    let g_s = gr / f;
    let g_j = (gr * (zj / f) + z * grzd) * (-2.0 / f);
    let g_tau = (gr * (2.0 * zj * zj / f - zs) + z * (2.0 * zj * grzd) - zd * (2.0 * f * grzd)) / (f * f) - z * (h / f);
    Some((h, [g_tau, g_j, g_s]))
}

/// Rotor authority: the roll/pitch torque the thrust axis needs, as the thrust difference it
/// asks of the rotors, `c · h` with `h` the [`tilt_acceleration`] and `c = √2 J_xy / (4 l/√2)`
/// (the worst body direction of the torque), beyond `share` of what the rotors leave at
/// collective thrust `m |τ|`: `min(m|τ|/4, u_max − m|τ|/4)` (each rotor within `[0, u_max]`).
/// The rest of the margin is left to the yaw and gyroscopic torques and to feedback. Returns
/// the penalty `χ L1(excess)` (N) and `∂/∂(τ, j, s)`; `None` where the rotors suffice.
#[allow(clippy::too_many_arguments)]
pub fn rotor_authority(
    tau: &Vector3<f64>,
    j: &Vector3<f64>,
    s: &Vector3<f64>,
    c: f64,
    mass: f64,
    u_max: f64,
    share: f64,
    mu: f64,
    chi: f64,
) -> Option<(f64, [Vector3<f64>; 3])> {
    let (h, [gt, gj, gs]) = tilt_acceleration(tau, j, s)?;
    let f = tau.norm();
    let quarter = 0.25 * mass * f;
    let (room, d_room) =
        if quarter <= u_max - quarter { (quarter, 0.25 * mass) } else { (u_max - quarter, -0.25 * mass) };
    let viol = c * h - share * room;
    if viol <= 0.0 {
        return None;
    }
    let (p, dp) = smoothed_l1(viol, mu);
    let k = chi * dp;
    let z = tau / f;
    Some((chi * p, [(gt * c - z * (share * d_room)) * k, gj * (c * k), gs * (c * k)]))
}

/// The keyframe pull of the seed stage: `w |τ − f_ref z_ref|²` between the thrust vector
/// `τ = a + g e₃` and the key body z scaled to the mean thrust; the cost and `∂/∂τ`.
pub fn keyframe_seed(tau: &Vector3<f64>, z_ref: &Vector3<f64>, f_ref: f64, w: f64) -> (f64, Vector3<f64>) {
    let d = tau - z_ref * f_ref;
    (w * d.norm_squared(), d * (2.0 * w))
}

/// The keyframe attitude term: `w (1 − cos θ)` for the angle `θ` between the thrust vector `τ`
/// and the key body z, plus `χ L1(cos θ_f − cos θ)` beyond the funnel `θ_f`: the two costs
/// (alignment, funnel) and `∂/∂τ` of their sum. `None` at zero thrust (no direction).
pub fn keyframe_attitude(
    tau: &Vector3<f64>,
    z_ref: &Vector3<f64>,
    cos_funnel: f64,
    w: f64,
    mu: f64,
    chi: f64,
) -> Option<([f64; 2], Vector3<f64>)> {
    let nt = tau.norm();
    if nt < 1e-9 {
        return None;
    }
    let cosv = tau.dot(z_ref) / nt;
    let dcos = (z_ref - tau * (cosv / nt)) / nt;
    let mut cost = [w * (1.0 - cosv), 0.0];
    let mut g = -dcos * w;
    let viol = cos_funnel - cosv;
    if viol > 0.0 {
        let (f, df) = smoothed_l1(viol, mu);
        cost[1] = chi * f;
        g -= dcos * (chi * df);
    }
    Some((cost, g))
}

/// A waypoint `d` away from its anchor beyond `radius`, on `|d|² − r²`: the penalty and `∂/∂d`.
pub fn waypoint_radius(d: &Vector3<f64>, radius: f64, mu: f64, chi: f64) -> (f64, Vector3<f64>) {
    let viol = d.norm_squared() - radius * radius;
    if viol > 0.0 {
        let (f, df) = smoothed_l1(viol, mu);
        (chi * f, d * (2.0 * chi * df))
    } else {
        (0.0, Vector3::zeros())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MU: f64 = 0.05;

    /// Central difference of `f` along each axis at `x`.
    fn fd3(f: &dyn Fn(&Vector3<f64>) -> f64, x: &Vector3<f64>) -> Vector3<f64> {
        let h = 1e-6;
        Vector3::from_fn(|i, _| {
            let mut a = *x;
            let mut b = *x;
            a[i] += h;
            b[i] -= h;
            (f(&a) - f(&b)) / (2.0 * h)
        })
    }

    fn fd1(f: &dyn Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-6;
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    fn close3(a: &Vector3<f64>, b: &Vector3<f64>, what: &str) {
        assert!((a - b).norm() < 1e-5 * (1.0 + b.norm()), "{what}: {a:?} vs finite differences {b:?}");
    }

    fn close(a: f64, b: f64, what: &str) {
        assert!((a - b).abs() < 1e-5 * (1.0 + b.abs()), "{what}: {a} vs finite differences {b}");
    }

    /// Points in the smoothing band, past it, and inside the limit (where all must be zero).
    fn points() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(1.02, 0.3, -0.2),
            Vector3::new(1.5, -0.7, 0.4),
            Vector3::new(0.2, 0.1, 0.05),
            Vector3::new(-3.0, 2.0, 1.0),
        ]
    }

    #[test]
    fn corridor_clearance_speed_and_waypoint_gradients_match_finite_differences() {
        let faces = vec![(Vector3::new(1.0, 0.0, 0.0), 1.0), (Vector3::new(0.0, 0.6, 0.8), 0.2)];
        let field = |p: &Vector3<f64>| (p.norm() - 1.0, p / p.norm());
        for p in points() {
            let (_, g) = corridor(&faces, &p, MU, 3.0);
            close3(&g, &fd3(&|q| corridor(&faces, q, MU, 3.0).0, &p), "corridor");
            let (d, gd) = field(&p);
            let (_, g) = clearance(d, &gd, 1.5, MU, 2.0);
            close3(&g, &fd3(&|q| clearance(field(q).0, &field(q).1, 1.5, MU, 2.0).0, &p), "clearance");
            let (_, g) = speed(&p, 1.0, MU, 4.0);
            close3(&g, &fd3(&|q| speed(q, 1.0, MU, 4.0).0, &p), "speed");
            let (_, g) = waypoint_radius(&p, 1.0, MU, 5.0);
            close3(&g, &fd3(&|q| waypoint_radius(q, 1.0, MU, 5.0).0, &p), "waypoint radius");
            let (_, g) = omega_xy(&p, 1.0, MU, 6.0);
            close3(&g, &fd3(&|q| omega_xy(q, 1.0, MU, 6.0).0, &p), "omega_xy");
        }
        // Inside every limit: nothing.
        let inside = Vector3::new(0.1, 0.0, 0.0);
        assert_eq!(corridor(&faces, &inside, MU, 3.0).0, 0.0);
        assert_eq!(speed(&inside, 1.0, MU, 4.0).0, 0.0);
        assert_eq!(waypoint_radius(&inside, 1.0, MU, 5.0).0, 0.0);
        assert_eq!(clearance(2.0, &Vector3::x(), 1.5, MU, 2.0).0, 0.0);
    }

    #[test]
    fn tilt_acceleration_is_the_thrust_axis_acceleration_and_its_gradients_match() {
        // h = |P z̈| against the second difference of z(t) = τ(t)/|τ(t)| along a polynomial
        // τ(t) = τ + j t + s t²/2, then ∂h/∂(τ, j, s) against finite differences.
        let cases = [
            (Vector3::new(0.3, -0.2, 9.81), Vector3::new(2.0, 1.0, -0.5), Vector3::new(-3.0, 4.0, 1.0)),
            (Vector3::new(-4.0, 1.0, -2.0), Vector3::new(-1.0, 6.0, 2.0), Vector3::new(20.0, -5.0, 8.0)),
            (Vector3::new(0.0, 7.0, 0.5), Vector3::new(0.5, 0.0, -3.0), Vector3::new(1.0, 1.0, -40.0)),
        ];
        for (tau, j, s) in cases {
            let z = |t: f64| {
                let v = tau + j * t + s * (0.5 * t * t);
                v / v.norm()
            };
            let dt = 1e-4;
            let zdd = (z(dt) - z(0.0) * 2.0 + z(-dt)) / (dt * dt);
            let z0 = z(0.0);
            let want = (zdd - z0 * z0.dot(&zdd)).norm();
            let (h, [gt, gj, gs]) = tilt_acceleration(&tau, &j, &s).unwrap();
            assert!((h - want).abs() < 1e-4 * (1.0 + want), "{h} vs {want}");
            let hv = |t: &Vector3<f64>, jj: &Vector3<f64>, ss: &Vector3<f64>| tilt_acceleration(t, jj, ss).unwrap().0;
            close3(&gt, &fd3(&|x| hv(x, &j, &s), &tau), "∂h/∂τ");
            close3(&gj, &fd3(&|x| hv(&tau, x, &s), &j), "∂h/∂j");
            close3(&gs, &fd3(&|x| hv(&tau, &j, x), &s), "∂h/∂s");
            // The rotor penalty, active (a small share) on both sides of the authority's kink
            // (low and high collective thrust).
            for (mass, share) in [(1.0, 0.05), (1.0, 0.001), (3.0, 0.02)] {
                let pen = |t: &Vector3<f64>, jj: &Vector3<f64>, ss: &Vector3<f64>| {
                    rotor_authority(t, jj, ss, 1.0, mass, 10.0, share, MU, 3.0).map_or(0.0, |r| r.0)
                };
                let Some((_, [gt, gj, gs])) = rotor_authority(&tau, &j, &s, 1.0, mass, 10.0, share, MU, 3.0) else {
                    panic!("active at share {share}");
                };
                close3(&gt, &fd3(&|x| pen(x, &j, &s), &tau), "rotor ∂/∂τ");
                close3(&gj, &fd3(&|x| pen(&tau, x, &s), &j), "rotor ∂/∂j");
                close3(&gs, &fd3(&|x| pen(&tau, &j, x), &s), "rotor ∂/∂s");
            }
            assert!(rotor_authority(&tau, &j, &s, 1.0, 1.0, 10.0, 1e3, MU, 3.0).is_none(), "inside: nothing");
        }
    }

    #[test]
    fn thrust_and_yaw_rate_gradients_match_finite_differences_on_both_sides() {
        for f in [0.5, 1.99, 2.02, 9.0, 19.98, 20.03, 25.0] {
            let (_, g) = thrust(f, 10.0, 10.0 - 0.5 * 2.0, MU, 3.0);
            close(g, fd1(&|x| thrust(x, 10.0, 9.0, MU, 3.0).0, f), "thrust");
        }
        for w in [-4.0, -2.03, -1.0, 0.5, 2.01, 3.0] {
            let (_, g) = omega_z(w, 2.0, MU, 7.0);
            close(g, fd1(&|x| omega_z(x, 2.0, MU, 7.0).0, w), "omega_z");
        }
        assert_eq!(thrust(10.0, 10.0, 9.0, MU, 3.0), (0.0, 0.0));
    }

    #[test]
    fn yaw_acceleration_gradients_match_finite_differences() {
        let (gain, chi) = (0.3, 2.0);
        let c = |w0: f64, f0: f64, w1: f64, f1: f64, h: f64| {
            yaw_acc(w0, f0, w1, f1, h, gain, MU, chi).map_or(0.0, |y| y.cost)
        };
        for (w0, f0, w1, f1, h) in
            [(0.0, 9.0, 0.5, 10.0, 0.05), (1.0, 5.0, -0.2, 6.0, 0.1), (0.0, 9.0, 0.14, 9.0, 0.05)]
        {
            let y = yaw_acc(w0, f0, w1, f1, h, gain, MU, chi).expect("over the limit");
            close(y.d_omega, fd1(&|x| c(w0, f0, x, f1, h), w1), "∂/∂ω₁");
            close(-y.d_omega, fd1(&|x| c(x, f0, w1, f1, h), w0), "∂/∂ω₀");
            close(y.d_thrust, fd1(&|x| c(w0, x, w1, f1, h), f0), "∂/∂f₀");
            close(y.d_thrust, fd1(&|x| c(w0, f0, w1, x, h), f1), "∂/∂f₁");
            close(y.d_h, fd1(&|x| c(w0, f0, w1, f1, x), h), "∂/∂h");
        }
        assert!(yaw_acc(0.0, 9.0, 0.1, 9.0, 0.05, gain, MU, chi).is_none());
    }

    #[test]
    fn keyframe_gradients_match_finite_differences() {
        let z = Vector3::new(0.3, -0.2, 0.9).normalize();
        let cos_funnel = 20f64.to_radians().cos();
        for tau in points() {
            let (_, g) = keyframe_seed(&tau, &z, 9.0, 0.7);
            close3(&g, &fd3(&|t| keyframe_seed(t, &z, 9.0, 0.7).0, &tau), "keyframe (seed)");
            let (_, g) = keyframe_attitude(&tau, &z, cos_funnel, 0.7, MU, 4.0).unwrap();
            let fd =
                fd3(&|t| keyframe_attitude(t, &z, cos_funnel, 0.7, MU, 4.0).map(|(c, _)| c[0] + c[1]).unwrap(), &tau);
            close3(&g, &fd, "keyframe attitude");
        }
        // Aligned: no cost at all; at zero thrust no direction.
        let (c, _) = keyframe_attitude(&(z * 5.0), &z, cos_funnel, 0.7, MU, 4.0).unwrap();
        assert!(c[0].abs() < 1e-12 && c[1] == 0.0);
        assert!(keyframe_attitude(&Vector3::zeros(), &z, cos_funnel, 0.7, MU, 4.0).is_none());
    }
}
