//! Small linear programs by Seidel's randomized incremental algorithm (Seidel 1991; the
//! `sdlp` solver GCOPTER uses): maximize `cᵀx` subject to `A x ≤ b` and a bounding box
//! `|x_k − center_k| ≤ half_width`, in dimension d ≤ 4 with tens to hundreds of constraints.
//!
//! Constraints are added in a fixed pseudo-random order; when the current optimum violates one,
//! the optimum of the constraints so far lies on that one's boundary, so one variable is
//! eliminated and the (d−1)-dimensional problem solved recursively. Expected O(d! m). The box
//! keeps every subproblem bounded, so an answer on the box means "unbounded" to the caller.
//! Ties are fine: whenever a constraint is violated some optimum lies on its boundary.

/// Result of [`maximize`].
#[derive(Debug, Clone, PartialEq)]
pub enum LpResult {
    /// An optimum (on the bounding box if the LP itself is unbounded).
    Optimal(Vec<f64>),
    /// No point satisfies all the constraints.
    Infeasible,
}

/// Feasibility tolerance, relative to the constraint row's scale.
const EPS: f64 = 1e-10;

/// A deterministic shuffle (xorshift), so results repeat run to run.
fn order(m: usize, seed: u64) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..m).collect();
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    for i in (1..m).rev() {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        idx.swap(i, (s % (i as u64 + 1)) as usize);
    }
    idx
}

/// Maximizes `c·x` over `{x : a_i·x ≤ b_i} ∩ [lo, hi]` (rows of `a` have `c.len()` entries).
pub fn maximize(c: &[f64], a: &[Vec<f64>], b: &[f64], lo: &[f64], hi: &[f64]) -> LpResult {
    let d = c.len();
    debug_assert!(a.iter().all(|r| r.len() == d) && lo.len() == d && hi.len() == d && a.len() == b.len());
    if lo.iter().zip(hi).any(|(l, h)| l > h) {
        return LpResult::Infeasible;
    }
    let rows: Vec<(Vec<f64>, f64)> = a.iter().cloned().zip(b.iter().copied()).collect();
    match solve(c, &rows, lo, hi, 0x5eed ^ a.len() as u64) {
        Some(x) => LpResult::Optimal(x),
        None => LpResult::Infeasible,
    }
}

fn box_optimum(c: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
    (0..c.len())
        .map(|k| {
            if c[k] > 0.0 {
                hi[k]
            } else if c[k] < 0.0 {
                lo[k]
            } else {
                0.5 * (lo[k] + hi[k])
            }
        })
        .collect()
}

fn violated(row: &(Vec<f64>, f64), x: &[f64]) -> bool {
    let (a, b) = row;
    let lhs: f64 = a.iter().zip(x).map(|(ai, xi)| ai * xi).sum();
    let scale = a.iter().fold(b.abs(), |m, v| m.max(v.abs())).max(1.0);
    lhs > b + EPS * scale
}

fn solve(c: &[f64], rows: &[(Vec<f64>, f64)], lo: &[f64], hi: &[f64], seed: u64) -> Option<Vec<f64>> {
    let d = c.len();
    if d == 1 {
        let (mut l, mut h) = (lo[0], hi[0]);
        for (a, b) in rows {
            let a = a[0];
            let scale = a.abs().max(b.abs()).max(1.0);
            if a.abs() <= EPS * scale {
                if *b < -EPS * scale {
                    return None;
                }
            } else if a > 0.0 {
                h = h.min(b / a);
            } else {
                l = l.max(b / a);
            }
        }
        if l > h + EPS * l.abs().max(h.abs()).max(1.0) {
            return None;
        }
        let h = h.max(l);
        return Some(vec![if c[0] > 0.0 {
            h
        } else if c[0] < 0.0 {
            l
        } else {
            0.5 * (l + h)
        }]);
    }
    let mut x = box_optimum(c, lo, hi);
    let idx = order(rows.len(), seed);
    for (pos, &i) in idx.iter().enumerate() {
        if !violated(&rows[i], &x) {
            continue;
        }
        // Eliminate the variable with the largest coefficient: x_j = (b − Σ_{k≠j} a_k x_k)/a_j.
        let (a, b) = &rows[i];
        let j = (0..d).max_by(|&p, &q| a[p].abs().total_cmp(&a[q].abs())).unwrap_or(0);
        if a[j].abs() < 1e-300 {
            // 0·x ≤ b with b < 0: nothing satisfies it.
            return None;
        }
        let keep: Vec<usize> = (0..d).filter(|&k| k != j).collect();
        let sub = |row: &[f64], rhs: f64| -> (Vec<f64>, f64) {
            let f = row[j] / a[j];
            (keep.iter().map(|&k| row[k] - f * a[k]).collect(), rhs - f * b)
        };
        let mut sub_rows: Vec<(Vec<f64>, f64)> = idx[..pos].iter().map(|&k| sub(&rows[k].0, rows[k].1)).collect();
        // The box on x_j: lo_j ≤ x_j ≤ hi_j, with x_j written in the other variables.
        let mut ej = vec![0.0; d];
        ej[j] = 1.0;
        sub_rows.push(sub(&ej, hi[j]));
        ej[j] = -1.0;
        sub_rows.push(sub(&ej, -lo[j]));
        let (sc, _) = sub(c, 0.0);
        let sub_lo: Vec<f64> = keep.iter().map(|&k| lo[k]).collect();
        let sub_hi: Vec<f64> = keep.iter().map(|&k| hi[k]).collect();
        let y = solve(&sc, &sub_rows, &sub_lo, &sub_hi, seed.wrapping_add(pos as u64 + 1))?;
        let mut xn = vec![0.0; d];
        let mut rest = *b;
        for (q, &k) in keep.iter().enumerate() {
            xn[k] = y[q];
            rest -= a[k] * y[q];
        }
        xn[j] = rest / a[j];
        x = xn;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Brute force in 2-D and 3-D: the best feasible vertex among all d-subsets of the
    /// constraints and box faces.
    fn brute(c: &[f64], a: &[Vec<f64>], b: &[f64], lo: &[f64], hi: &[f64]) -> Option<f64> {
        let d = c.len();
        let mut rows: Vec<(Vec<f64>, f64)> = a.iter().cloned().zip(b.iter().copied()).collect();
        for k in 0..d {
            let mut e = vec![0.0; d];
            e[k] = 1.0;
            rows.push((e.clone(), hi[k]));
            e[k] = -1.0;
            rows.push((e, -lo[k]));
        }
        let n = rows.len();
        let mut best: Option<f64> = None;
        let mut pick = vec![0usize; d];
        fn rec(start: usize, depth: usize, pick: &mut Vec<usize>, n: usize, f: &mut dyn FnMut(&[usize])) {
            if depth == pick.len() {
                f(pick);
                return;
            }
            for i in start..n {
                pick[depth] = i;
                rec(i + 1, depth + 1, pick, n, f);
            }
        }
        rec(0, 0, &mut pick, n, &mut |p: &[usize]| {
            let m = nalgebra::DMatrix::from_fn(d, d, |r, k| rows[p[r]].0[k]);
            let rhs = nalgebra::DVector::from_fn(d, |r, _| rows[p[r]].1);
            if let Some(x) = m.lu().solve(&rhs)
                && rows.iter().all(|(a, b)| a.iter().zip(x.iter()).map(|(u, v)| u * v).sum::<f64>() <= b + 1e-7)
            {
                let v: f64 = c.iter().zip(x.iter()).map(|(u, v)| u * v).sum();
                best = Some(best.map_or(v, |bb: f64| bb.max(v)));
            }
        });
        best
    }

    #[test]
    fn matches_brute_force_on_random_programs() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut feasible, mut infeasible) = (0, 0);
        for trial in 0..400 {
            let d = 2 + trial % 3;
            let m = rng.random_range(1..14);
            let c: Vec<f64> = (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<Vec<f64>> = (0..m).map(|_| (0..d).map(|_| rng.random_range(-1.0..1.0)).collect()).collect();
            let b: Vec<f64> = (0..m).map(|_| rng.random_range(-0.6..1.0)).collect();
            let lo = vec![-3.0; d];
            let hi = vec![3.0; d];
            let expect = if d <= 3 { brute(&c, &a, &b, &lo, &hi) } else { None };
            match maximize(&c, &a, &b, &lo, &hi) {
                LpResult::Optimal(x) => {
                    feasible += 1;
                    for (row, bi) in a.iter().zip(&b) {
                        let lhs: f64 = row.iter().zip(&x).map(|(u, v)| u * v).sum();
                        assert!(lhs <= bi + 1e-8, "trial {trial}: constraint violated {lhs} > {bi}");
                    }
                    if d <= 3 {
                        let v: f64 = c.iter().zip(&x).map(|(u, v)| u * v).sum();
                        let e = expect.expect("brute force finds a vertex of a feasible program");
                        assert!((v - e).abs() < 1e-7, "trial {trial}: value {v} vs brute force {e}");
                    }
                }
                LpResult::Infeasible => {
                    infeasible += 1;
                    if d <= 3 {
                        assert!(expect.is_none(), "trial {trial}: reported infeasible, brute force found {expect:?}");
                    }
                }
            }
        }
        assert!(feasible > 50 && infeasible > 20, "both outcomes exercised: {feasible} / {infeasible}");
    }

    #[test]
    fn degenerate_objective_and_parallel_constraints() {
        // c = 0: any feasible point; parallel duplicate faces; an equality squeezed from two sides.
        let a = vec![vec![1.0, 0.0], vec![1.0, 0.0], vec![-1.0, 0.0], vec![0.0, 1.0]];
        let b = vec![1.0, 1.0, -1.0, 2.0];
        match maximize(&[0.0, 0.0], &a, &b, &[-5.0, -5.0], &[5.0, 5.0]) {
            LpResult::Optimal(x) => assert!((x[0] - 1.0).abs() < 1e-9 && x[1] <= 2.0 + 1e-9),
            r => panic!("{r:?}"),
        }
        let b2 = vec![1.0, 1.0, -1.1, 2.0];
        assert_eq!(maximize(&[1.0, 1.0], &a, &b2, &[-5.0, -5.0], &[5.0, 5.0]), LpResult::Infeasible);
    }
}
