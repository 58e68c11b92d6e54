//! Limited-memory BFGS with the Lewis–Overton line search (as LBFGS-Lite, used by GCOPTER and
//! Aerobatic-Planner).
//!
//! The line search needs only the weak Wolfe conditions, so it tolerates the kinks of the
//! smoothed-L1 penalties and of piecewise-defined costs where a strong-Wolfe search (More–
//! Thuente, argmin's default) stalls. The update is Li–Fukushima's cautious one, which keeps
//! the inverse-Hessian approximation positive definite on nonconvex problems. A non-finite cost
//! during the line search counts as "too far" and makes it backtrack, so a cost may return
//! `f64::INFINITY` as a barrier (e.g. for durations outside a sane range).

/// Parameters; defaults are LBFGS-Lite's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsParams {
    /// Number of correction pairs kept.
    pub mem_size: usize,
    /// Stop when `‖g‖∞ / max(1, ‖x‖∞) < g_epsilon`.
    pub g_epsilon: f64,
    /// Distance (iterations) for the relative-decrease test; 0 disables it.
    pub past: usize,
    /// Stop when `|f_{k−past} − f_k| / max(1, |f_k|) < delta`.
    pub delta: f64,
    /// Maximum iterations; 0 means unlimited.
    pub max_iterations: usize,
    /// Maximum trials per line search.
    pub max_linesearch: usize,
    /// Smallest step.
    pub min_step: f64,
    /// Largest step.
    pub max_step: f64,
    /// Armijo coefficient c1.
    pub f_dec_coeff: f64,
    /// Weak-Wolfe curvature coefficient c2.
    pub s_curv_coeff: f64,
    /// Cautious-update factor.
    pub cautious_factor: f64,
    /// Relative bracket width below which the search gives up.
    pub machine_prec: f64,
}

impl Default for LbfgsParams {
    fn default() -> Self {
        LbfgsParams {
            mem_size: 8,
            g_epsilon: 1e-5,
            past: 3,
            delta: 1e-6,
            max_iterations: 0,
            max_linesearch: 64,
            min_step: 1e-20,
            max_step: 1e20,
            f_dec_coeff: 1e-4,
            s_curv_coeff: 0.9,
            cautious_factor: 1e-6,
            machine_prec: 1e-16,
        }
    }
}

/// How a minimization ended. All but [`LbfgsStatus::InvalidStart`] leave `x` at the best point
/// found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LbfgsStatus {
    /// The gradient test passed.
    Converged,
    /// The relative-decrease test passed.
    Stalled,
    /// The iteration limit was reached.
    MaxIterations,
    /// The line search could not find an acceptable step (common at the kinks of a penalty
    /// near the optimum; `x` is the last accepted point).
    LineSearchFailed,
    /// The search direction was not a descent direction.
    NotDescent,
    /// The cost or gradient at the starting point was not finite.
    InvalidStart,
    /// The caller's stop test asked to stop ([`minimize_until`]); `x` is the last accepted point.
    Stopped,
}

/// Outcome of [`minimize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsResult {
    /// Cost at the returned point.
    pub cost: f64,
    /// Iterations done.
    pub iterations: usize,
    /// Cost evaluations done.
    pub evaluations: usize,
    /// Why it stopped.
    pub status: LbfgsStatus,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn inf_norm(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Minimizes `cost(x, grad) -> f` from the given `x`, which holds the result on return.
pub fn minimize<F>(x: &mut [f64], cost: F, params: &LbfgsParams) -> LbfgsResult
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    minimize_until(x, cost, params, &|| false)
}

/// [`minimize`] that asks `stop` before every iteration and ends with
/// [`LbfgsStatus::Stopped`] when it says so (an interactive caller whose input changed).
pub fn minimize_until<F>(x: &mut [f64], mut cost: F, params: &LbfgsParams, stop: &dyn Fn() -> bool) -> LbfgsResult
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    let n = x.len();
    let m = params.mem_size.max(1);
    let mut g = vec![0.0; n];
    let mut evaluations = 1;
    let mut fx = cost(x, &mut g);
    if !fx.is_finite() || g.iter().any(|v| !v.is_finite()) {
        return LbfgsResult { cost: fx, iterations: 0, evaluations, status: LbfgsStatus::InvalidStart };
    }
    let mut pf = vec![0.0; params.past.max(1)];
    pf[0] = fx;
    let mut d: Vec<f64> = g.iter().map(|v| -v).collect();
    if inf_norm(&g) / inf_norm(x).max(1.0) < params.g_epsilon {
        return LbfgsResult { cost: fx, iterations: 0, evaluations, status: LbfgsStatus::Converged };
    }
    let mut s_mem = vec![vec![0.0; n]; m];
    let mut y_mem = vec![vec![0.0; n]; m];
    let mut rho = vec![0.0; m];
    let mut alpha = vec![0.0; m];
    let mut xp = vec![0.0; n];
    let mut gp = vec![0.0; n];
    let mut step = 1.0 / dot(&d, &d).sqrt().max(f64::MIN_POSITIVE);
    let (mut k, mut end, mut bound) = (1usize, 0usize, 0usize);
    loop {
        if stop() {
            return LbfgsResult { cost: fx, iterations: k - 1, evaluations, status: LbfgsStatus::Stopped };
        }
        xp.copy_from_slice(x);
        gp.copy_from_slice(&g);
        let fp = fx;
        let ls = line_search(x, &mut fx, &mut g, &mut step, &d, &xp, &gp, &mut cost, params);
        evaluations += ls.evaluations;
        if let Err(status) = ls.result {
            x.copy_from_slice(&xp);
            g.copy_from_slice(&gp);
            fx = fp;
            return LbfgsResult { cost: fx, iterations: k, evaluations, status };
        }
        if inf_norm(&g) / inf_norm(x).max(1.0) < params.g_epsilon {
            return LbfgsResult { cost: fx, iterations: k, evaluations, status: LbfgsStatus::Converged };
        }
        if params.past > 0 {
            if k >= params.past {
                let rate = (pf[k % params.past] - fx).abs() / fx.abs().max(1.0);
                if rate < params.delta {
                    return LbfgsResult { cost: fx, iterations: k, evaluations, status: LbfgsStatus::Stalled };
                }
            }
            pf[k % params.past] = fx;
        }
        if params.max_iterations != 0 && k >= params.max_iterations {
            return LbfgsResult { cost: fx, iterations: k, evaluations, status: LbfgsStatus::MaxIterations };
        }
        k += 1;
        // Cautious update with the new pair.
        for i in 0..n {
            s_mem[end][i] = x[i] - xp[i];
            y_mem[end][i] = g[i] - gp[i];
        }
        let ys = dot(&y_mem[end], &s_mem[end]);
        let cautious = dot(&s_mem[end], &s_mem[end]) * dot(&gp, &gp).sqrt() * params.cautious_factor;
        if ys > cautious {
            rho[end] = 1.0 / ys;
            bound = (bound + 1).min(m);
            end = (end + 1) % m;
        }
        // Two-loop recursion (H0 scaled by the latest accepted pair).
        for i in 0..n {
            d[i] = -g[i];
        }
        let mut j = end;
        for _ in 0..bound {
            j = (j + m - 1) % m;
            alpha[j] = rho[j] * dot(&s_mem[j], &d);
            for i in 0..n {
                d[i] -= alpha[j] * y_mem[j][i];
            }
        }
        if bound > 0 {
            let last = (end + m - 1) % m;
            let yy_last = dot(&y_mem[last], &y_mem[last]);
            let scale = if yy_last > 0.0 { 1.0 / (rho[last] * yy_last) } else { 1.0 };
            d.iter_mut().for_each(|v| *v *= scale);
        }
        for _ in 0..bound {
            let beta = rho[j] * dot(&y_mem[j], &d);
            for i in 0..n {
                d[i] += s_mem[j][i] * (alpha[j] - beta);
            }
            j = (j + 1) % m;
        }
        step = 1.0;
    }
}

struct LineSearch {
    evaluations: usize,
    result: Result<(), LbfgsStatus>,
}

#[allow(clippy::too_many_arguments)]
fn line_search<F>(
    x: &mut [f64],
    f: &mut f64,
    g: &mut [f64],
    stp: &mut f64,
    d: &[f64],
    xp: &[f64],
    gp: &[f64],
    cost: &mut F,
    p: &LbfgsParams,
) -> LineSearch
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    let finit = *f;
    let dginit = dot(gp, d);
    if dginit.is_nan() || dginit >= 0.0 {
        return LineSearch { evaluations: 0, result: Err(LbfgsStatus::NotDescent) };
    }
    let dgtest = p.f_dec_coeff * dginit;
    let dgwolfe = p.s_curv_coeff * dginit;
    let (mut mu, mut nu) = (0.0, p.max_step);
    let (mut brackt, mut touched) = (false, false);
    let mut count = 0;
    loop {
        for i in 0..x.len() {
            x[i] = xp[i] + *stp * d[i];
        }
        *f = cost(x, g);
        count += 1;
        let finite = f.is_finite() && g.iter().all(|v| v.is_finite());
        if !finite || *f > finit + *stp * dgtest {
            nu = *stp;
            brackt = true;
        } else if dot(g, d) < dgwolfe {
            mu = *stp;
        } else {
            return LineSearch { evaluations: count, result: Ok(()) };
        }
        if count >= p.max_linesearch {
            return LineSearch { evaluations: count, result: Err(LbfgsStatus::LineSearchFailed) };
        }
        if brackt && (nu - mu) < p.machine_prec * nu {
            return LineSearch { evaluations: count, result: Err(LbfgsStatus::LineSearchFailed) };
        }
        *stp = if brackt { 0.5 * (mu + nu) } else { *stp * 2.0 };
        if *stp < p.min_step {
            return LineSearch { evaluations: count, result: Err(LbfgsStatus::LineSearchFailed) };
        }
        if *stp > p.max_step {
            if touched {
                return LineSearch { evaluations: count, result: Err(LbfgsStatus::LineSearchFailed) };
            }
            touched = true;
            *stp = p.max_step;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        let mut f = 0.0;
        g.iter_mut().for_each(|v| *v = 0.0);
        for i in (0..x.len()).step_by(2) {
            let t1 = 1.0 - x[i];
            let t2 = 10.0 * (x[i + 1] - x[i] * x[i]);
            g[i + 1] = 20.0 * t2;
            g[i] = -2.0 * (x[i] * g[i + 1] + t1);
            f += t1 * t1 + t2 * t2;
        }
        f
    }

    #[test]
    fn solves_rosenbrock_in_many_dimensions() {
        let mut x: Vec<f64> = (0..200).map(|i| if i % 2 == 0 { -1.2 } else { 1.0 }).collect();
        let r = minimize(&mut x, rosenbrock, &LbfgsParams { g_epsilon: 1e-8, past: 0, ..Default::default() });
        assert_eq!(r.status, LbfgsStatus::Converged, "{r:?}");
        assert!(x.iter().all(|v| (v - 1.0).abs() < 1e-5));
    }

    #[test]
    fn handles_a_kink_and_a_barrier() {
        // A smoothed-L1 valley (C¹ with a sharp bend, like the penalties) plus a barrier
        // beyond x1 > 3.2, where the cost is infinite.
        let cost = |x: &[f64], g: &mut [f64]| {
            if x[1] > 3.2 {
                return f64::INFINITY;
            }
            let (a, da) = crate::optim::penalty::smoothed_l1(x[0] - 1.0, 1e-2);
            let (b, db) = crate::optim::penalty::smoothed_l1(1.0 - x[0], 1e-2);
            g[0] = da - db + 0.2 * (x[0] - 1.0);
            g[1] = 2.0 * (x[1] - 2.9);
            a + b + 0.1 * (x[0] - 1.0).powi(2) + (x[1] - 2.9).powi(2)
        };
        let mut x = vec![5.0, -4.0];
        let r = minimize(&mut x, cost, &LbfgsParams::default());
        assert!(r.status != LbfgsStatus::InvalidStart && r.status != LbfgsStatus::NotDescent, "{r:?}");
        assert!((x[0] - 1.0).abs() < 1e-2 && (x[1] - 2.9).abs() < 1e-3, "{x:?} {r:?}");
    }

    #[test]
    fn a_stop_test_ends_it_at_an_accepted_point_it_can_resume_from() {
        let start: Vec<f64> = (0..20).map(|i| if i % 2 == 0 { -1.2 } else { 1.0 }).collect();
        let params = LbfgsParams { g_epsilon: 1e-8, past: 0, ..Default::default() };
        let asked = std::cell::Cell::new(0);
        let mut x = start.clone();
        let stopped = minimize_until(&mut x, rosenbrock, &params, &|| {
            asked.set(asked.get() + 1);
            asked.get() > 5
        });
        assert_eq!(stopped.status, LbfgsStatus::Stopped, "{stopped:?}");
        assert_eq!(stopped.iterations, 5);
        let mut g = vec![0.0; x.len()];
        assert_eq!(rosenbrock(&x, &mut g), stopped.cost, "x is the point whose cost is reported");
        assert!(stopped.cost < rosenbrock(&start, &mut g));
        let r = minimize(&mut x, rosenbrock, &params);
        assert_eq!(r.status, LbfgsStatus::Converged, "{r:?}");
        assert!(x.iter().all(|v| (v - 1.0).abs() < 1e-5));
    }

    #[test]
    fn invalid_start_is_reported() {
        let mut x = vec![0.0];
        let r = minimize(
            &mut x,
            |_, g| {
                g[0] = 0.0;
                f64::NAN
            },
            &LbfgsParams::default(),
        );
        assert_eq!(r.status, LbfgsStatus::InvalidStart);
    }
}
