//! Penalty building blocks: the smoothed-L1 function and the time diffeomorphism of GCOPTER.

/// Smoothed L1 (C¹, cubic near 0): 0 for `x ≤ 0`, `(μ − x/2)(x/μ)³` on `[0, μ]`, `x − μ/2`
/// beyond. Returns `(f, f′)`.
#[inline]
pub fn smoothed_l1(x: f64, mu: f64) -> (f64, f64) {
    if x <= 0.0 {
        (0.0, 0.0)
    } else if x < mu {
        let xm = x / mu;
        let xm2 = xm * xm;
        ((mu - 0.5 * x) * xm2 * xm, xm2 * (3.0 - 2.0 * xm))
    } else {
        (x - 0.5 * mu, 1.0)
    }
}

/// Unconstrained `τ` to a duration `T > 0` (C¹, quadratic growth for `τ > 0`, rational decay
/// for `τ ≤ 0`), as GCOPTER's `forwardT`.
#[inline]
pub fn forward_t(tau: f64) -> f64 {
    if tau > 0.0 { (0.5 * tau + 1.0) * tau + 1.0 } else { 1.0 / ((0.5 * tau - 1.0) * tau + 1.0) }
}

/// `dT/dτ` of [`forward_t`].
#[inline]
pub fn forward_t_grad(tau: f64) -> f64 {
    if tau > 0.0 {
        tau + 1.0
    } else {
        let den = (0.5 * tau - 1.0) * tau + 1.0;
        (1.0 - tau) / (den * den)
    }
}

/// Inverse of [`forward_t`].
#[inline]
pub fn backward_t(t: f64) -> f64 {
    if t > 1.0 { (2.0 * t - 1.0).sqrt() - 1.0 } else { 1.0 - (2.0 / t - 1.0).sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothed_l1_is_c1_and_its_derivative_is_right() {
        let mu = 1e-2;
        for &x in &[-0.5, 1e-4, 3e-3, 7e-3, 0.0099, 0.0101, 0.5, 3.0] {
            let h = 1e-8;
            let fd = (smoothed_l1(x + h, mu).0 - smoothed_l1(x - h, mu).0) / (2.0 * h);
            let (_, d) = smoothed_l1(x, mu);
            assert!((fd - d).abs() < 1e-6, "x={x}: {fd} vs {d}");
        }
        // Continuity of value and slope at μ.
        let (a, da) = smoothed_l1(mu * (1.0 - 1e-12), mu);
        let (b, db) = smoothed_l1(mu * (1.0 + 1e-12), mu);
        assert!((a - b).abs() < 1e-12 && (da - db).abs() < 1e-9);
    }

    #[test]
    fn time_map_inverts_and_differentiates() {
        for &tau in &[-5.0, -1.0, -0.1, 0.0, 0.1, 1.0, 7.0] {
            let t = forward_t(tau);
            assert!(t > 0.0);
            assert!((backward_t(t) - tau).abs() < 1e-12);
            let h = 1e-7;
            let fd = (forward_t(tau + h) - forward_t(tau - h)) / (2.0 * h);
            assert!((fd - forward_t_grad(tau)).abs() < 1e-6);
        }
    }
}
