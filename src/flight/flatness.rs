//! Differential flatness of the quadrotor, forward and reverse mode.
//!
//! Model (mass-normalized, no drag): `v̇ = f z_b − g e3`. From the flat outputs
//! `(v, a, j, ψ, ψ̇)` (position derivatives of the trajectory and a yaw reference):
//!
//! * thrust vector `τ = a + g e3`, collective thrust `f = |τ|`, body z-axis `z = τ / f`,
//!   `ż = (I − z zᵀ) j / f`;
//! * a *lateral reference* `m = c_v (z × v) + k ℓ` with `ℓ = (−sin ψ, cos ψ, 0)` the yaw's
//!   left-hand direction, `(c_v, k) = (1, blend_speed)` for [`Heading::Velocity`] and `(0, 1)`
//!   for [`Heading::Yaw`]; its rate `ṁ = c_v (ż × v + z × a) + k ℓ̇`;
//! * body y-axis `y = u / |u|` with `u = m − (m·z) z`, body x-axis `x = y × z`, `R = [x y z]`;
//! * body rates from `Ṙ = R [ω]×`: `ω_x = −ż·y`, `ω_y = ż·x` and
//!   `ω_z = −(x·ṁ − (m·z) ω_y) / |u|`.
//!
//! `z × v` is the lateral axis of a body flying along its velocity, so when the drone moves
//! across its thrust axis the nose follows the velocity; when it is slow the yaw reference takes
//! over. Nothing divides by `1 + z₂`, so the map is regular through inverted flight (`z = −e3`),
//! unlike the tilt ⊗ yaw construction of GCOPTER. A loop flown in the vertical plane of the yaw
//! keeps `z × v` along `+ℓ` all the way round (inside loop), so even a slow pass over the top —
//! what a thrust-limited power loop does — has no heading flip. `|ω_xy| = |ż|` whatever the
//! heading. The map is singular only where `u = 0` (`m ∥ z`) or `f = 0` (free fall);
//! [`FlatnessMap::forward`] reports those as `None`.

use nalgebra::{Matrix3, Quaternion, Vector3};

use super::params::{Heading, Quadrotor};
use super::rotation::{matrix_to_quat, matrix_to_quat_backward};

/// Below this |u| (heading parallel to thrust) or thrust, the map is treated as singular.
const SINGULAR_EPS: f64 = 1e-9;

/// What the vehicle does along the trajectory at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatOutput {
    /// Mass-normalized collective thrust `f` (m/s²).
    pub thrust: f64,
    /// Attitude `R_wb` (columns: body axes in world coordinates).
    pub rotation: Matrix3<f64>,
    /// Attitude as a unit quaternion with `w >= 0` (nalgebra order `[i, j, k, w]`).
    pub quat: Quaternion<f64>,
    /// Body rates `(ω_x, ω_y, ω_z)` in the body frame (rad/s).
    pub omega: Vector3<f64>,
}

impl FlatOutput {
    /// Body z-axis (thrust direction) in the world frame.
    pub fn body_z(&self) -> Vector3<f64> {
        self.rotation.column(2).into_owned()
    }
}

/// Gradients of a scalar with respect to the flat outputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FlatGrad {
    /// ∂/∂v.
    pub vel: Vector3<f64>,
    /// ∂/∂a.
    pub acc: Vector3<f64>,
    /// ∂/∂j.
    pub jerk: Vector3<f64>,
    /// ∂/∂ψ.
    pub yaw: f64,
    /// ∂/∂ψ̇.
    pub yaw_rate: f64,
}

/// Intermediates of the last forward evaluation, needed by the backward pass.
#[derive(Debug, Clone, Copy, Default)]
struct Cache {
    f: f64,
    z: Vector3<f64>,
    zd: Vector3<f64>,
    v: Vector3<f64>,
    a: Vector3<f64>,
    j: Vector3<f64>,
    m: Vector3<f64>,
    md: Vector3<f64>,
    mz: f64,
    n: f64,
    x: Vector3<f64>,
    y: Vector3<f64>,
    omega: Vector3<f64>,
    rot: Matrix3<f64>,
    psi: f64,
    dpsi: f64,
}

/// The flatness map with the cache of its last forward evaluation (as GCOPTER's
/// `FlatnessMap`): call [`forward`](Self::forward), then [`backward`](Self::backward) with the
/// gradient of any scalar of the outputs.
#[derive(Debug, Clone)]
pub struct FlatnessMap {
    gravity: f64,
    vel_weight: f64,
    yaw_weight: f64,
    cache: Cache,
}

/// The body frame and rates from the thrust axis `z`, its rate `ż`, the lateral reference `m`
/// and its rate `ṁ`: `(R, ω, m·z, |u|)`, or `None` where `m ∥ z`.
fn frame(
    z: &Vector3<f64>,
    zd: &Vector3<f64>,
    m: &Vector3<f64>,
    md: &Vector3<f64>,
) -> Option<(Matrix3<f64>, Vector3<f64>, f64, f64)> {
    let mz = m.dot(z);
    let u = m - z * mz;
    let n = u.norm();
    if n.is_nan() || n <= SINGULAR_EPS {
        return None;
    }
    let y = u / n;
    let x = y.cross(z);
    let wx = -zd.dot(&y);
    let wy = zd.dot(&x);
    let wz = -(x.dot(md) - mz * wy) / n;
    let omega = Vector3::new(wx, wy, wz);
    if !omega.iter().all(|c| c.is_finite()) {
        return None;
    }
    Some((Matrix3::from_columns(&[x, y, *z]), omega, mz, n))
}

impl FlatnessMap {
    /// A map for the given vehicle.
    pub fn new(quad: &Quadrotor) -> Self {
        let (vel_weight, yaw_weight) = match quad.heading {
            Heading::Velocity { blend_speed } => (1.0, blend_speed),
            Heading::Yaw => (0.0, 1.0),
            // The frame the transported heading turns towards (see `minco::AttitudeTrack`);
            // everything but ω_z is the same for every heading.
            Heading::Transported { .. } => (1.0, Heading::TRANSPORTED_BLEND_SPEED),
        };
        FlatnessMap { gravity: quad.gravity, vel_weight, yaw_weight, cache: Cache::default() }
    }

    /// The gravitational acceleration of the map's vehicle (m/s²).
    pub fn gravity(&self) -> f64 {
        self.gravity
    }

    /// Thrust, attitude and body rates, or `None` where the map is singular (zero thrust, or a
    /// heading vector parallel to the thrust axis).
    pub fn forward(
        &mut self,
        vel: &Vector3<f64>,
        acc: &Vector3<f64>,
        jerk: &Vector3<f64>,
        psi: f64,
        dpsi: f64,
    ) -> Option<FlatOutput> {
        let (thrust, rotation, omega) = self.forward_rates(vel, acc, jerk, psi, dpsi)?;
        let quat = matrix_to_quat(&rotation);
        if !quat.coords.iter().all(|c| c.is_finite()) {
            return None;
        }
        Some(FlatOutput { thrust, rotation, quat, omega })
    }

    /// As [`forward`](Self::forward) without the quaternion: `(thrust, R, ω)`. The optimizer's
    /// inner loop uses this; [`backward`](Self::backward) works after either.
    pub fn forward_rates(
        &mut self,
        vel: &Vector3<f64>,
        acc: &Vector3<f64>,
        jerk: &Vector3<f64>,
        psi: f64,
        dpsi: f64,
    ) -> Option<(f64, Matrix3<f64>, Vector3<f64>)> {
        let tau = acc + Vector3::new(0.0, 0.0, self.gravity);
        let f = tau.norm();
        if f.is_nan() || f <= SINGULAR_EPS {
            return None;
        }
        let z = tau / f;
        let zd = (jerk - z * z.dot(jerk)) / f;
        let (sp, cp) = psi.sin_cos();
        let l = Vector3::new(-sp, cp, 0.0);
        let ld = Vector3::new(-cp, -sp, 0.0) * dpsi;
        let m = z.cross(vel) * self.vel_weight + l * self.yaw_weight;
        let md = (zd.cross(vel) + z.cross(acc)) * self.vel_weight + ld * self.yaw_weight;
        let (rot, omega, mz, n) = frame(&z, &zd, &m, &md)?;
        let (x, y) = (rot.column(0).into_owned(), rot.column(1).into_owned());
        self.cache = Cache { f, z, zd, v: *vel, a: *acc, j: *jerk, m, md, mz, n, x, y, omega, rot, psi, dpsi };
        Some((f, rot, omega))
    }

    /// As [`forward`](Self::forward) with the lateral reference `m` and its rate `ṁ` given
    /// instead of built from the velocity and yaw: how a heading that is not a function of the
    /// instant (the [`Heading::Transported`] frame, integrated along the trajectory) reuses the
    /// one map. [`backward`](Self::backward) does not apply after it (the optimizer never
    /// differentiates through such a heading: its yaw rate is bounded by construction).
    pub fn forward_lateral(
        &mut self,
        acc: &Vector3<f64>,
        jerk: &Vector3<f64>,
        m: &Vector3<f64>,
        md: &Vector3<f64>,
    ) -> Option<FlatOutput> {
        let tau = acc + Vector3::new(0.0, 0.0, self.gravity);
        let f = tau.norm();
        if f.is_nan() || f <= SINGULAR_EPS {
            return None;
        }
        let z = tau / f;
        let zd = (jerk - z * z.dot(jerk)) / f;
        let (rotation, omega, _, _) = frame(&z, &zd, m, md)?;
        let quat = matrix_to_quat(&rotation);
        if !quat.coords.iter().all(|c| c.is_finite()) {
            return None;
        }
        Some(FlatOutput { thrust: f, rotation, quat, omega })
    }

    /// Reverse mode at the last successful forward point: given ∂L/∂f, ∂L/∂q and ∂L/∂ω, returns
    /// ∂L/∂(v, a, j, ψ, ψ̇).
    pub fn backward(&self, g_thrust: f64, g_quat: &Quaternion<f64>, g_omega: &Vector3<f64>) -> FlatGrad {
        let c = &self.cache;
        let g_rot = if g_quat.coords == nalgebra::Vector4::zeros() {
            Matrix3::zeros()
        } else {
            matrix_to_quat_backward(&c.rot, g_quat)
        };
        let mut gx: Vector3<f64> = g_rot.column(0).into_owned();
        let mut gy: Vector3<f64> = g_rot.column(1).into_owned();
        let mut gz: Vector3<f64> = g_rot.column(2).into_owned();
        let mut gzd = Vector3::zeros();
        let mut gf = g_thrust;

        // ω_z = −q / n, q = x·ṁ − mz ω_y.
        let q = c.x.dot(&c.md) - c.mz * c.omega.y;
        let g_q = -g_omega.z / c.n;
        let g_n = g_omega.z * q / (c.n * c.n);
        gx += c.md * g_q;
        let g_md = c.x * g_q;
        let mut g_mz = -g_q * c.omega.y;
        let g_wy = g_omega.y - g_q * c.mz;
        // ω_y = ż·x, ω_x = −ż·y.
        gzd += c.x * g_wy;
        gx += c.zd * g_wy;
        gzd -= c.y * g_omega.x;
        gy -= c.zd * g_omega.x;
        // x = y × z.
        gy += c.z.cross(&gx);
        gz += gx.cross(&c.y);
        // y = u / n with n = |u|.
        let gu = (gy - c.y * gy.dot(&c.y)) / c.n + c.y * g_n;
        // u = m − mz z, mz = m·z.
        let mut gm = gu;
        g_mz -= gu.dot(&c.z);
        gz -= gu * c.mz;
        gm += c.z * g_mz;
        gz += c.m * g_mz;
        // m = c_v (z × v) + k ℓ, ṁ = c_v (ż × v + z × a) + k ℓ̇.
        let gw = gm * self.vel_weight;
        let gl = gm * self.yaw_weight;
        let gwd = g_md * self.vel_weight;
        let gld = g_md * self.yaw_weight;
        gz += c.v.cross(&gw);
        let mut g_vel = gw.cross(&c.z);
        gzd += c.v.cross(&gwd);
        g_vel += gwd.cross(&c.zd);
        gz += c.a.cross(&gwd);
        let mut g_acc = gwd.cross(&c.z);
        let (sp, cp) = c.psi.sin_cos();
        let g_yaw = gl.dot(&Vector3::new(-cp, -sp, 0.0)) + c.dpsi * gld.dot(&Vector3::new(sp, -cp, 0.0));
        let g_yaw_rate = gld.dot(&Vector3::new(-cp, -sp, 0.0));
        // ż = (j − (z·j) z) / f.
        let g_jerk = (gzd - c.z * gzd.dot(&c.z)) / c.f;
        let zj = c.z.dot(&c.j);
        gz -= (c.j * gzd.dot(&c.z) + gzd * zj) / c.f;
        gf -= gzd.dot(&c.zd) / c.f;
        // z = τ / f, f = |τ|, τ = a + g e3.
        g_acc += (gz - c.z * gz.dot(&c.z)) / c.f + c.z * gf;
        FlatGrad { vel: g_vel, acc: g_acc, jerk: g_jerk, yaw: g_yaw, yaw_rate: g_yaw_rate }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rvec(rng: &mut ChaCha8Rng, s: f64) -> Vector3<f64> {
        Vector3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s))
    }

    /// A random scalar of the outputs and its gradient weights.
    struct Probe {
        gf: f64,
        gq: Quaternion<f64>,
        gw: Vector3<f64>,
    }

    impl Probe {
        fn value(&self, o: &FlatOutput) -> f64 {
            // A nonlinear scalar: weights on q and ω plus a square in thrust.
            self.gf * o.thrust
                + self.gq.w * o.quat.w
                + self.gq.i * o.quat.i
                + self.gq.j * o.quat.j
                + self.gq.k * o.quat.k
                + self.gw.dot(&o.omega)
                + 0.5 * o.omega.norm_squared()
        }
    }

    fn check_state(
        map_quad: &Quadrotor,
        v: Vector3<f64>,
        a: Vector3<f64>,
        j: Vector3<f64>,
        psi: f64,
        dpsi: f64,
        probe: &Probe,
    ) {
        let mut map = FlatnessMap::new(map_quad);
        let out = map.forward(&v, &a, &j, psi, dpsi).expect("regular state");
        let grad = map.backward(probe.gf, &probe.gq, &(probe.gw + out.omega));
        let eval = |v: Vector3<f64>, a: Vector3<f64>, j: Vector3<f64>, psi: f64, dpsi: f64| {
            let mut m = FlatnessMap::new(map_quad);
            let o = m.forward(&v, &a, &j, psi, dpsi).expect("regular state");
            // Keep the quaternion in the hemisphere of the base point (sign flips are not a
            // change of attitude).
            let mut o2 = o;
            let d = o.quat.coords.dot(&out.quat.coords);
            if d < 0.0 {
                o2.quat = -o.quat;
            }
            probe.value(&o2)
        };
        let h = 1e-6;
        let check = |analytic: f64, plus: f64, minus: f64, what: &str| {
            let fd = (plus - minus) / (2.0 * h);
            let err = (fd - analytic).abs() / (1.0 + fd.abs().max(analytic.abs()));
            assert!(err < 1e-5, "{what}: fd {fd} vs analytic {analytic} (rel {err})");
        };
        for k in 0..3 {
            let e = Vector3::ith(k, h);
            check(grad.vel[k], eval(v + e, a, j, psi, dpsi), eval(v - e, a, j, psi, dpsi), "vel");
            check(grad.acc[k], eval(v, a + e, j, psi, dpsi), eval(v, a - e, j, psi, dpsi), "acc");
            check(grad.jerk[k], eval(v, a, j + e, psi, dpsi), eval(v, a, j - e, psi, dpsi), "jerk");
        }
        check(grad.yaw, eval(v, a, j, psi + h, dpsi), eval(v, a, j, psi - h, dpsi), "yaw");
        check(grad.yaw_rate, eval(v, a, j, psi, dpsi + h), eval(v, a, j, psi, dpsi - h), "yaw rate");
    }

    fn probe(rng: &mut ChaCha8Rng) -> Probe {
        Probe {
            gf: rng.random_range(-1.0..1.0),
            gq: Quaternion::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ),
            gw: rvec(rng, 1.0),
        }
    }

    #[test]
    fn backward_matches_finite_differences_at_random_states() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for heading in [Heading::Velocity { blend_speed: 1.0 }, Heading::Yaw] {
            let quad = Quadrotor { heading, ..Quadrotor::default() };
            for _ in 0..300 {
                let v = rvec(&mut rng, 6.0);
                let a = rvec(&mut rng, 15.0);
                let j = rvec(&mut rng, 40.0);
                let psi = rng.random_range(-3.0..3.0);
                let dpsi = rng.random_range(-2.0..2.0);
                let p = probe(&mut rng);
                check_state(&quad, v, a, j, psi, dpsi, &p);
            }
        }
    }

    #[test]
    fn backward_matches_finite_differences_within_5_degrees_of_inverted() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let quad = Quadrotor::default();
        for _ in 0..300 {
            // Thrust axis within 5° of −e3: a = −g e3 + f z with z near −e3.
            let tilt = rng.random_range(0.0..5f64.to_radians());
            let az: f64 = rng.random_range(-3.2..3.2);
            let z = Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), -tilt.cos());
            let f = rng.random_range(2.0..20.0);
            let a = z * f - Vector3::new(0.0, 0.0, 9.81);
            let v = Vector3::new(rng.random_range(-6.0..6.0), rng.random_range(-6.0..6.0), rng.random_range(-1.0..1.0));
            let j = rvec(&mut rng, 40.0);
            let p = probe(&mut rng);
            check_state(&quad, v, a, j, rng.random_range(-3.0..3.0), rng.random_range(-1.0..1.0), &p);
        }
        // Exactly inverted as well.
        let a = Vector3::new(0.0, 0.0, -9.81 - 5.0);
        check_state(&quad, Vector3::new(-4.0, 0.3, 0.0), a, Vector3::new(2.0, -1.0, 3.0), 0.0, 0.0, &probe(&mut rng));
    }

    #[test]
    fn hover_is_identity_attitude_with_gravity_thrust() {
        let quad = Quadrotor::default();
        let mut map = FlatnessMap::new(&quad);
        let o = map.forward(&Vector3::zeros(), &Vector3::zeros(), &Vector3::zeros(), 0.0, 0.0).unwrap();
        assert!((o.thrust - 9.81).abs() < 1e-12);
        assert!((o.rotation - Matrix3::identity()).norm() < 1e-12);
        assert!(o.omega.norm() < 1e-12);
        // Yaw reference rotates the hover attitude about z, with rate ψ̇.
        let o = map.forward(&Vector3::zeros(), &Vector3::zeros(), &Vector3::zeros(), 1.0, 0.5).unwrap();
        assert!((o.rotation * Vector3::x() - Vector3::new(1.0_f64.cos(), 1.0_f64.sin(), 0.0)).norm() < 1e-12);
        assert!((o.omega - Vector3::new(0.0, 0.0, 0.5)).norm() < 1e-12);
    }

    #[test]
    fn body_rates_are_the_derivative_of_the_attitude() {
        // Along a circle trajectory, R(t+h) ≈ R(t) exp([ω]× h): check ω against finite
        // differences of R, which ties the closed form to its definition.
        let quad = Quadrotor::default();
        let (r, w) = (2.0_f64, 2.5_f64);
        let state = |t: f64| {
            let (s, c) = (w * t).sin_cos();
            (
                Vector3::new(-r * w * s, 0.5, r * w * c),
                Vector3::new(-r * w * w * c, 0.0, -r * w * w * s),
                Vector3::new(r * w * w * w * s, 0.0, -r * w * w * w * c),
            )
        };
        let mut map = FlatnessMap::new(&quad);
        for k in 0..50 {
            let t = k as f64 * 0.05;
            let h = 1e-6;
            let (v0, a0, j0) = state(t - h);
            let (v1, a1, j1) = state(t + h);
            let (v, a, j) = state(t);
            let r0 = map.forward(&v0, &a0, &j0, 0.0, 0.0).unwrap().rotation;
            let r1 = map.forward(&v1, &a1, &j1, 0.0, 0.0).unwrap().rotation;
            let o = map.forward(&v, &a, &j, 0.0, 0.0).unwrap();
            let skew = o.rotation.transpose() * (r1 - r0) / (2.0 * h);
            let fd = Vector3::new(skew[(2, 1)], skew[(0, 2)], skew[(1, 0)]);
            assert!((fd - o.omega).norm() < 1e-5 * (1.0 + o.omega.norm()), "t={t}: {fd} vs {}", o.omega);
        }
    }

    #[test]
    fn full_loop_stays_finite_and_continuous_through_inverted() {
        // A vertical loop flown along +x with the yaw reference +x: the thrust axis passes
        // through −e3 at the top, where the tilt ⊗ yaw construction breaks down.
        let quad = Quadrotor::default();
        let mut map = FlatnessMap::new(&quad);
        let (r, w) = (1.5_f64, 3.5_f64);
        let mut prev: Option<FlatOutput> = None;
        let mut min_z = 1.0_f64;
        let steps = 20_000;
        for k in 0..=steps {
            let th = 2.0 * std::f64::consts::PI * k as f64 / steps as f64;
            let (s, c) = th.sin_cos();
            // p = (r sin θ, 0, r (1 − cos θ)), θ = w t.
            let v = Vector3::new(r * w * c, 0.0, r * w * s);
            let a = Vector3::new(-r * w * w * s, 0.0, r * w * w * c);
            let j = Vector3::new(-r * w * w * w * c, 0.0, -r * w * w * w * s);
            let o = map.forward(&v, &a, &j, 0.0, 0.0).expect("loop is regular everywhere");
            min_z = min_z.min(o.body_z().z);
            assert!(o.omega.iter().all(|x| x.is_finite()));
            if let Some(p) = prev {
                assert!((o.rotation - p.rotation).norm() < 5e-3, "attitude jumps at θ = {th}");
                assert!((o.omega - p.omega).norm() < 5e-2, "body rate jumps at θ = {th}");
            }
            prev = Some(o);
        }
        assert!(min_z < -0.99, "the loop flies inverted: min body-z·e3 = {min_z}");
    }
}
