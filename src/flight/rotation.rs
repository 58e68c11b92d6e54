//! Rotations: rotation matrix, quaternion, Euler angles and the continuous 6-D representation.
//!
//! Conventions: `R = R_wb` maps body to world coordinates; its columns are the body axes in the
//! world frame. Quaternions are nalgebra's `Quaternion` (stored `[i, j, k, w]`, built with
//! `Quaternion::new(w, i, j, k)`); files and exports state their order explicitly. Euler angles
//! are intrinsic Z-Y-X (yaw ψ, pitch θ, roll φ): `R = Rz(ψ) Ry(θ) Rx(φ)`. The 6-D representation
//! of Zhou et al. (CVPR 2019) is the first two columns of `R`, `[x_b; y_b]`, as the paper's
//! frames use; it maps back by Gram–Schmidt, with the body z-axis `x_b × y_b`.

use nalgebra::{Matrix3, Quaternion, Vector3};

/// The angle `a` wrapped into `[−π, π)`: the one wrap of every angle difference.
pub fn wrap_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The angle `x` plus the multiple of 2π that brings it nearest `near` (unwrapping a sequence).
pub fn unwrap_near(x: f64, near: f64) -> f64 {
    x + std::f64::consts::TAU * ((near - x) / std::f64::consts::TAU).round()
}

/// Rotation matrix from a quaternion (normalized first; a zero quaternion gives the identity).
pub fn quat_to_matrix(q: &Quaternion<f64>) -> Matrix3<f64> {
    let n = q.norm();
    if n <= f64::MIN_POSITIVE {
        return Matrix3::identity();
    }
    let (w, x, y, z) = (q.w / n, q.i / n, q.j / n, q.k / n);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// One branch of Shepperd's method: which component is computed from the square root, the signs
/// of the diagonal in its radicand, and for each other component `(index, (r, c, sign), (r, c,
/// sign))` meaning `q[index] = (sign·R[r][c] + sign·R[r'][c']) / s`. Indices are w = 0, x, y, z.
struct ShepperdBranch {
    big: usize,
    diag: [f64; 3],
    others: [(usize, (usize, usize, f64), (usize, usize, f64)); 3],
}

const SHEPPERD: [ShepperdBranch; 4] = [
    ShepperdBranch {
        big: 0,
        diag: [1.0, 1.0, 1.0],
        others: [(1, (2, 1, 1.0), (1, 2, -1.0)), (2, (0, 2, 1.0), (2, 0, -1.0)), (3, (1, 0, 1.0), (0, 1, -1.0))],
    },
    ShepperdBranch {
        big: 1,
        diag: [1.0, -1.0, -1.0],
        others: [(0, (2, 1, 1.0), (1, 2, -1.0)), (2, (0, 1, 1.0), (1, 0, 1.0)), (3, (0, 2, 1.0), (2, 0, 1.0))],
    },
    ShepperdBranch {
        big: 2,
        diag: [-1.0, 1.0, -1.0],
        others: [(0, (0, 2, 1.0), (2, 0, -1.0)), (1, (0, 1, 1.0), (1, 0, 1.0)), (3, (1, 2, 1.0), (2, 1, 1.0))],
    },
    ShepperdBranch {
        big: 3,
        diag: [-1.0, -1.0, 1.0],
        others: [(0, (1, 0, 1.0), (0, 1, -1.0)), (1, (0, 2, 1.0), (2, 0, 1.0)), (2, (1, 2, 1.0), (2, 1, 1.0))],
    },
];

fn shepperd_branch(r: &Matrix3<f64>) -> &'static ShepperdBranch {
    let cand = [r.trace(), r[(0, 0)], r[(1, 1)], r[(2, 2)]];
    let mut best = 0;
    for k in 1..4 {
        if cand[k] > cand[best] {
            best = k;
        }
    }
    &SHEPPERD[best]
}

fn shepperd_eval(r: &Matrix3<f64>, b: &ShepperdBranch) -> ([f64; 4], f64, f64) {
    let t = 1.0 + b.diag[0] * r[(0, 0)] + b.diag[1] * r[(1, 1)] + b.diag[2] * r[(2, 2)];
    let s = 2.0 * t.max(0.0).sqrt();
    let mut q = [0.0; 4];
    q[b.big] = 0.25 * s;
    for &(k, (r1, c1, s1), (r2, c2, s2)) in &b.others {
        q[k] = (s1 * r[(r1, c1)] + s2 * r[(r2, c2)]) / s;
    }
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    (q, s, sign)
}

/// Unit quaternion of a rotation matrix (Shepperd's method, numerically stable everywhere),
/// with `w >= 0`.
pub fn matrix_to_quat(r: &Matrix3<f64>) -> Quaternion<f64> {
    let (q, _, sign) = shepperd_eval(r, shepperd_branch(r));
    Quaternion::new(sign * q[0], sign * q[1], sign * q[2], sign * q[3])
}

/// Reverse mode of [`matrix_to_quat`]: the gradient with respect to `R` of a scalar whose
/// gradient with respect to the quaternion is `gq`.
pub fn matrix_to_quat_backward(r: &Matrix3<f64>, gq: &Quaternion<f64>) -> Matrix3<f64> {
    let b = shepperd_branch(r);
    let (q, s, sign) = shepperd_eval(r, b);
    let g = [sign * gq.w, sign * gq.i, sign * gq.j, sign * gq.k];
    let mut gr = Matrix3::zeros();
    let mut gs = 0.25 * g[b.big];
    for &(k, (r1, c1, s1), (r2, c2, s2)) in &b.others {
        gs -= g[k] * q[k] / s;
        gr[(r1, c1)] += s1 * g[k] / s;
        gr[(r2, c2)] += s2 * g[k] / s;
    }
    // s = 2 √t, ds/dt = 2 / s.
    let gt = if s > 0.0 { gs * 2.0 / s } else { 0.0 };
    for d in 0..3 {
        gr[(d, d)] += b.diag[d] * gt;
    }
    gr
}

/// Rotation matrix from intrinsic Z-Y-X Euler angles (roll φ, pitch θ, yaw ψ).
pub fn euler_to_matrix(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// Intrinsic Z-Y-X Euler angles `(roll, pitch, yaw)` of a rotation matrix; pitch in
/// [-π/2, π/2]. At gimbal lock (|pitch| = π/2) roll is set to 0 and yaw absorbs the rest.
pub fn matrix_to_euler(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let sp = (-r[(2, 0)]).clamp(-1.0, 1.0);
    let pitch = sp.asin();
    if sp.abs() > 1.0 - 1e-12 {
        let yaw = (-r[(0, 1)]).atan2(r[(1, 1)]);
        return (0.0, pitch, yaw);
    }
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    (roll, pitch, yaw)
}

/// The heading of an attitude: the yaw of its intrinsic Z-Y-X Euler angles, `atan2(R₁₀, R₀₀)`,
/// the direction of the body x-axis projected on the ground (what `scipy`'s `as_euler("ZYX")`
/// and ROS's `getYaw` give), with its time derivative at body rates `omega`:
/// `ψ̇ = (R₀₀ Ṙ₁₀ − R₁₀ Ṙ₀₀) / (R₀₀² + R₁₀²)`, `Ṙ e₁ = ω_z y − ω_y z`. Undefined where the body x-axis
/// is vertical (the nose straight up or down, as mid-loop): there the angle jumps and the
/// rate is large; exactly there it is reported as 0.
pub fn heading(r: &Matrix3<f64>, omega: &Vector3<f64>) -> (f64, f64) {
    let (c, s) = (r[(0, 0)], r[(1, 0)]);
    let (dc, ds) = (omega.z * r[(0, 1)] - omega.y * r[(0, 2)], omega.z * r[(1, 1)] - omega.y * r[(1, 2)]);
    let n = c * c + s * s;
    let rate = if n > 1e-24 { (c * ds - s * dc) / n } else { 0.0 };
    (if n > 0.0 { s.atan2(c) } else { matrix_to_euler(r).2 }, rate)
}

/// The yaw that the Crazyflie's trajectory reader and controller (`uav_trajectory.py`,
/// Mellinger's controller) turn into this attitude: they build `y_b = z_b × (cos ψ, sin ψ, 0)`,
/// so `(cos ψ, sin ψ, 0) = sign(z₂) · (y × e₃) / |y × e₃|`. Returns `(ψ, |z₂|)`; the second is how
/// well the convention carries the heading (the attitude moves by about `1 / |z₂|` per radian
/// of ψ; at `z₂ = 0`, thrust horizontal, it cannot: every ψ gives a vertical `y_b`).
pub fn crazyflie_yaw(r: &Matrix3<f64>) -> (f64, f64) {
    let (y, z) = (r.column(1), r.column(2));
    let sign = if z.z < 0.0 { -1.0 } else { 1.0 };
    // y × e3 = (y_y, −y_x, 0).
    let (cx, cy) = (sign * y.y, -sign * y.x);
    (cy.atan2(cx), z.z.abs())
}

/// The continuous 6-D representation: the first two columns of `R`, `[x_b; y_b]`.
pub fn matrix_to_r6(r: &Matrix3<f64>) -> [f64; 6] {
    [r[(0, 0)], r[(1, 0)], r[(2, 0)], r[(0, 1)], r[(1, 1)], r[(2, 1)]]
}

/// Rotation matrix from a 6-D representation by Gram–Schmidt: `b1 = a1/|a1|`,
/// `b2 = normalize(a2 - (b1·a2) b1)`, `b3 = b1 × b2`. Degenerate input (a zero or parallel pair,
/// as an untrained network may emit) falls back to a valid rotation rather than NaN.
pub fn r6_to_matrix(r6: &[f64; 6]) -> Matrix3<f64> {
    let a1 = Vector3::new(r6[0], r6[1], r6[2]);
    let a2 = Vector3::new(r6[3], r6[4], r6[5]);
    let b1 = a1.try_normalize(1e-12).unwrap_or_else(Vector3::x);
    let mut b2 = a2 - b1 * b1.dot(&a2);
    if b2.norm() < 1e-12 {
        // Any unit vector orthogonal to b1.
        let helper = if b1.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        b2 = helper - b1 * b1.dot(&helper);
    }
    let b2 = b2.normalize();
    let b3 = b1.cross(&b2);
    Matrix3::from_columns(&[b1, b2, b3])
}

/// Body z-axis (thrust direction) encoded by a 6-D representation.
pub fn r6_body_z(r6: &[f64; 6]) -> Vector3<f64> {
    r6_to_matrix(r6).column(2).into_owned()
}

/// The angle (rad, in [0, π]) of the rotation that takes `a` to `b`: the geodesic distance on
/// SO(3), `acos((tr(aᵀb) − 1) / 2)`.
pub fn rotation_angle(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    (((a.transpose() * b).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// The angle (rad, in [0, π]) between two unit vectors, `acos(a · b)` with the dot product
/// clamped against rounding.
pub fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_rotation(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
        let q = Quaternion::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        quat_to_matrix(&q)
    }

    #[test]
    fn quaternion_round_trip_on_every_branch() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut branches = [0usize; 4];
        for _ in 0..2000 {
            let r = random_rotation(&mut rng);
            branches[shepperd_branch(&r).big] += 1;
            let q = matrix_to_quat(&r);
            assert!((q.norm() - 1.0).abs() < 1e-12);
            assert!(q.w >= 0.0);
            assert!((quat_to_matrix(&q) - r).norm() < 1e-12);
        }
        assert!(branches.iter().all(|&n| n > 0), "every branch exercised: {branches:?}");
    }

    #[test]
    fn quaternion_backward_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..200 {
            let r = random_rotation(&mut rng);
            let gq = Quaternion::new(0.3, -1.1, 0.7, 0.2);
            let gr = matrix_to_quat_backward(&r, &gq);
            let f = |m: &Matrix3<f64>| {
                let q = matrix_to_quat(m);
                q.w * gq.w + q.i * gq.i + q.j * gq.j + q.k * gq.k
            };
            for rr in 0..3 {
                for cc in 0..3 {
                    let h = 1e-6;
                    let mut p = r;
                    p[(rr, cc)] += h;
                    let mut m = r;
                    m[(rr, cc)] -= h;
                    // Branch switches are measure zero; skip the rare sample straddling one.
                    if shepperd_branch(&p).big != shepperd_branch(&m).big {
                        continue;
                    }
                    let fd = (f(&p) - f(&m)) / (2.0 * h);
                    assert!((fd - gr[(rr, cc)]).abs() < 1e-6 * (1.0 + fd.abs()), "{fd} vs {}", gr[(rr, cc)]);
                }
            }
        }
    }

    #[test]
    fn euler_round_trip_and_convention() {
        let r = euler_to_matrix(0.3, -0.4, 1.2);
        let (ro, pi, ya) = matrix_to_euler(&r);
        assert!((ro - 0.3).abs() < 1e-12 && (pi + 0.4).abs() < 1e-12 && (ya - 1.2).abs() < 1e-12);
        // Pure yaw of 90° maps body x onto world y.
        let r = euler_to_matrix(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-12);
        // Positive pitch tilts the nose down (body x gets a negative z component).
        let r = euler_to_matrix(0.0, 0.2, 0.0);
        assert!((r * Vector3::x()).z < 0.0);
    }

    #[test]
    fn heading_is_the_euler_yaw_and_its_rate_the_derivative() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..300 {
            let r = random_rotation(&mut rng);
            let w = Vector3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
            let (psi, rate) = heading(&r, &w);
            assert!((psi - matrix_to_euler(&r).2).abs() < 1e-9);
            // R(t + h) = R exp([ω]× h).
            let h = 1e-6;
            let step = |s: f64| {
                let a = w * (s * h);
                r * nalgebra::Rotation3::new(a).into_inner()
            };
            let (p1, p0) = (heading(&step(1.0), &w).0, heading(&step(-1.0), &w).0);
            let d = wrap_angle(p1 - p0);
            let fd = d / (2.0 * h);
            assert!((fd - rate).abs() < 1e-4 * (1.0 + rate.abs()), "{fd} vs {rate}");
        }
    }

    #[test]
    fn the_crazyflie_yaw_rebuilds_the_attitude_as_its_reader_does() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..300 {
            let r = random_rotation(&mut rng);
            let (psi, weight) = crazyflie_yaw(&r);
            let z: Vector3<f64> = r.column(2).into_owned();
            if weight < 0.05 {
                continue;
            }
            // uav_trajectory.py: y_body = normalize(z × x_world), x_body = y_body × z.
            let xw = Vector3::new(psi.cos(), psi.sin(), 0.0);
            let y = z.cross(&xw).normalize();
            let x = y.cross(&z);
            assert!((Matrix3::from_columns(&[x, y, z]) - r).norm() < 1e-9);
        }
    }

    #[test]
    fn r6_round_trip_and_gram_schmidt() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..500 {
            let r = random_rotation(&mut rng);
            let r6 = matrix_to_r6(&r);
            assert!((r6_to_matrix(&r6) - r).norm() < 1e-12);
            assert!((r6_body_z(&r6) - r.column(2)).norm() < 1e-12);
            // Perturbed (non-orthonormal) input still gives a rotation.
            let noisy: [f64; 6] = std::array::from_fn(|i| r6[i] + rng.random_range(-0.2..0.2));
            let m = r6_to_matrix(&noisy);
            assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
            assert!((m.determinant() - 1.0).abs() < 1e-12);
        }
        let degenerate = r6_to_matrix(&[0.0; 6]);
        assert!((degenerate.determinant() - 1.0).abs() < 1e-12);
    }
}
