//! The noise schedule: MPD's `exponential_beta_schedule` (the "exponential-noise scheduler" the
//! paper names, as AeroDM follows Carvalho et al.'s Motion Planning Diffusion):
//! `β_k = β_start · exp(a · x_k)`, `x_k = k T/(T−1)`, `a = ln(β_end/β_start)/T`, so `β` grows
//! geometrically from `β_start` to `β_end`, most of the noise arrives in the last ~8 of 30 steps
//! (fine steps near the data, where trajectories need precision) and `ᾱ_{T−1} = 0`: the last
//! step is pure noise, which x⁰-prediction handles (no division by `√ᾱ`). `ᾱ` is floored at
//! 1e-12 so every coefficient is finite.

use serde::{Deserialize, Serialize};

/// The schedule's constants for `steps` denoising steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// `β_k`, `k = 0 … T−1`.
    pub beta: Vec<f64>,
    /// `ᾱ_k = Π_{i ≤ k} (1 − β_i)`.
    pub alpha_bar: Vec<f64>,
}

impl Schedule {
    /// MPD's exponential schedule with `β_start = 1e-4`, `β_end = 1`.
    pub fn exponential(steps: usize) -> Schedule {
        Self::exponential_with(steps, 1e-4, 1.0)
    }

    /// The exponential schedule between `beta_start` and `beta_end`.
    pub fn exponential_with(steps: usize, beta_start: f64, beta_end: f64) -> Schedule {
        let t = steps.max(1) as f64;
        let a = (beta_end / beta_start).ln() / t;
        let beta: Vec<f64> = (0..steps)
            .map(|k| if steps == 1 { beta_end } else { (beta_start * (a * k as f64 * t / (t - 1.0)).exp()).min(1.0) })
            .collect();
        let mut alpha_bar = Vec::with_capacity(steps);
        let mut acc = 1.0;
        for b in &beta {
            acc *= 1.0 - b;
            alpha_bar.push(acc.max(1e-12));
        }
        Schedule { beta, alpha_bar }
    }

    /// Number of steps `T`.
    pub fn steps(&self) -> usize {
        self.beta.len()
    }

    /// `(√ᾱ_k, √(1−ᾱ_k))`: `x_k = √ᾱ_k x⁰ + √(1−ᾱ_k) ε`.
    pub fn q_coefficients(&self, k: usize) -> (f64, f64) {
        (self.alpha_bar[k].sqrt(), (1.0 - self.alpha_bar[k]).sqrt())
    }

    /// The posterior `q(x_{k−1} | x_k, x⁰)`: mean `c₁ x⁰ + c₂ x_k` and variance `σ²`
    /// (`c₁ = β_k √ᾱ_{k−1}/(1−ᾱ_k)`, `c₂ = (1−ᾱ_{k−1}) √α_k/(1−ᾱ_k)`, `σ² = β_k (1−ᾱ_{k−1})/(1−ᾱ_k)`;
    /// at `k = 0` the mean is `x⁰` and the variance 0).
    pub fn posterior(&self, k: usize) -> (f64, f64, f64) {
        if k == 0 {
            return (1.0, 0.0, 0.0);
        }
        let (ab, ab_prev, b) = (self.alpha_bar[k], self.alpha_bar[k - 1], self.beta[k]);
        let denom = (1.0 - ab).max(1e-12);
        (b * ab_prev.sqrt() / denom, (1.0 - ab_prev) * (1.0 - b).max(0.0).sqrt() / denom, b * (1.0 - ab_prev) / denom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exponential_schedule_matches_mpd_values() {
        let s = Schedule::exponential(30);
        assert!((s.beta[0] - 1e-4).abs() < 1e-12);
        assert!((s.beta[29] - 1.0).abs() < 1e-12);
        // MPD's printed values for T = 30 (docs/reference/algorithms.md §4.1).
        assert!((s.beta[28] - 0.728).abs() < 2e-3, "{}", s.beta[28]);
        assert!((s.alpha_bar[15] - 0.958).abs() < 2e-3, "{}", s.alpha_bar[15]);
        assert!((s.alpha_bar[23] - 0.564).abs() < 2e-3, "{}", s.alpha_bar[23]);
        assert!((s.alpha_bar[27] - 0.093).abs() < 2e-3, "{}", s.alpha_bar[27]);
        assert!(s.alpha_bar[29] <= 1e-11 && s.alpha_bar[29] > 0.0);
        // Monotone: β up, ᾱ down.
        assert!(s.beta.windows(2).all(|w| w[1] > w[0]));
        assert!(s.alpha_bar.windows(2).all(|w| w[1] <= w[0]));
    }

    #[test]
    fn posterior_is_consistent_with_the_forward_process() {
        // The posterior mean of x_{k−1} given x_k and x⁰ has, in expectation over the noise,
        // the x⁰ coefficient of x_{k−1}: c₁ + c₂ √ᾱ_k = √ᾱ_{k−1}.
        let s = Schedule::exponential(30);
        for k in 1..30 {
            let (c1, c2, var) = s.posterior(k);
            let lhs = c1 + c2 * s.alpha_bar[k].sqrt();
            assert!((lhs - s.alpha_bar[k - 1].sqrt()).abs() < 1e-9, "k {k}: {lhs}");
            assert!(var >= 0.0 && var <= s.beta[k] + 1e-12);
            // And the noise variances add up: c₂²(1−ᾱ_k) + σ² = 1 − ᾱ_{k−1}.
            let tot = c2 * c2 * (1.0 - s.alpha_bar[k]) + var;
            assert!((tot - (1.0 - s.alpha_bar[k - 1])).abs() < 1e-9, "k {k}: {tot}");
        }
        assert_eq!(s.posterior(0), (1.0, 0.0, 0.0));
    }
}
