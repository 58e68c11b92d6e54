//! The MINCO solver for `s = 3` and `s = 4` (any `s ≥ 2` works; the tests cover 2 to 4).
//!
//! Piece `i` is `p_i(t) = Σ_{k<2s} c_{i,k} t^k`, `t ∈ [0, T_i]`. The unknowns stack piece-major
//! (`2s` rows per piece, 3 columns) and satisfy `A c = b`, with rows:
//!
//! * head: `p_0^(d)(0) = head_d` for `d < s`;
//! * junction `i`: continuity of derivatives `s … 2s−2`, then the waypoint `p_i(T_i) = q_i`,
//!   then continuity of derivatives `0 … s−1` (this order keeps the diagonal nonzero, so the
//!   band LU needs no pivoting);
//! * tail: `p_{N−1}^(d)(T_{N−1}) = tail_d` for `d < s`.
//!
//! `A` has lower and upper bandwidth `2s`. The energy is `Σ_i ∫ |p_i^(s)|²`.

use nalgebra::Vector3;

use super::band::BandMatrix;
use super::trajectory::{Piece, Trajectory, falling_factorial};

/// Why a MINCO problem cannot be set up or solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MincoError {
    /// The order `s` is not supported.
    #[error("MINCO order s = {0} is not supported (expected 2, 3 or 4)")]
    Order(usize),
    /// No pieces.
    #[error("a trajectory needs at least one piece")]
    NoPieces,
    /// Wrong number of waypoints, times or boundary derivatives.
    #[error("{what}: expected {expected}, got {got}")]
    Count {
        /// Which input.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A duration is not a finite positive number.
    #[error("piece {index} duration must be finite and > 0, got {value}")]
    Duration {
        /// Piece index.
        index: usize,
        /// The duration.
        value: f64,
    },
    /// The system is singular (should not happen for positive durations).
    #[error("the MINCO system is singular")]
    Singular,
}

/// MINCO with `s` boundary derivatives on each side and its last solution.
#[derive(Debug, Clone)]
pub struct Minco {
    s: usize,
    pieces: usize,
    head: Vec<Vector3<f64>>,
    tail: Vec<Vector3<f64>>,
    times: Vec<f64>,
    a: BandMatrix,
    c: Vec<Vector3<f64>>,
    /// `ff[d][k] = k!/(k−d)!` for `d ≤ 2s`, `k < 2s`.
    ff: [[f64; 8]; 9],
    /// `ff[s][k] ff[s][l] / (k + l − 2s + 1)`: the energy is `Σ coef (c_k·c_l) T^(k+l−2s+1)`.
    energy_coef: [[f64; 8]; 8],
}

impl Minco {
    /// A solver for `pieces` pieces with `s` boundary derivatives (`s = 3`: p, v, a; `s = 4`:
    /// p, v, a, j). Boundary conditions start at rest at the origin.
    pub fn new(s: usize, pieces: usize) -> Result<Self, MincoError> {
        if !(2..=4).contains(&s) {
            return Err(MincoError::Order(s));
        }
        if pieces == 0 {
            return Err(MincoError::NoPieces);
        }
        let n = 2 * s * pieces;
        let mut ff = [[0.0; 8]; 9];
        for (d, row) in ff.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = falling_factorial(k, d);
            }
        }
        let mut energy_coef = [[0.0; 8]; 8];
        for k in s..2 * s {
            for l in s..2 * s {
                energy_coef[k][l] = ff[s][k] * ff[s][l] / (k + l - 2 * s + 1) as f64;
            }
        }
        Ok(Minco {
            energy_coef,
            s,
            pieces,
            head: vec![Vector3::zeros(); s],
            tail: vec![Vector3::zeros(); s],
            times: vec![1.0; pieces],
            a: BandMatrix::new(n, 2 * s, 2 * s),
            c: vec![Vector3::zeros(); n],
            ff,
        })
    }

    /// The order `s`.
    pub fn order(&self) -> usize {
        self.s
    }

    /// Number of pieces.
    pub fn pieces(&self) -> usize {
        self.pieces
    }

    /// Piece durations of the last solve.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Coefficients of the last solve (`2s` rows per piece, ascending powers).
    pub fn coeffs(&self) -> &[Vector3<f64>] {
        &self.c
    }

    /// Head and tail derivatives `[p, v, a(, j)]`, `s` of each.
    pub fn set_conditions(&mut self, head: &[Vector3<f64>], tail: &[Vector3<f64>]) -> Result<(), MincoError> {
        if head.len() != self.s {
            return Err(MincoError::Count { what: "head derivatives", expected: self.s, got: head.len() });
        }
        if tail.len() != self.s {
            return Err(MincoError::Count { what: "tail derivatives", expected: self.s, got: tail.len() });
        }
        self.head.copy_from_slice(head);
        self.tail.copy_from_slice(tail);
        Ok(())
    }

    /// Solves for the coefficients given `N − 1` inner waypoints and `N` durations.
    pub fn set_parameters(&mut self, waypoints: &[Vector3<f64>], times: &[f64]) -> Result<(), MincoError> {
        let (s, np) = (self.s, self.pieces);
        if waypoints.len() + 1 != np {
            return Err(MincoError::Count { what: "inner waypoints", expected: np - 1, got: waypoints.len() });
        }
        if times.len() != np {
            return Err(MincoError::Count { what: "piece durations", expected: np, got: times.len() });
        }
        if let Some((index, &value)) = times.iter().enumerate().find(|(_, t)| !(t.is_finite() && **t > 0.0)) {
            return Err(MincoError::Duration { index, value });
        }
        self.times.copy_from_slice(times);
        let m = 2 * s;
        self.a.clear();
        self.c.iter_mut().for_each(|v| *v = Vector3::zeros());
        let ff = &self.ff;
        for d in 0..s {
            self.a.set(d, d, ff[d][d]);
            self.c[d] = self.head[d];
        }
        let mut tp = [1.0; 8];
        for i in 0..np {
            let t = times[i];
            for k in 1..m {
                tp[k] = tp[k - 1] * t;
            }
            let base = m * i;
            // Row with the d-th derivative of piece i at T_i; minus d!·c_{i+1,d} if linked.
            let deriv_row = |a: &mut BandMatrix, row: usize, d: usize, link: bool| {
                let (slice, first) = a.row_mut(row);
                let off = (base as isize - first) as usize;
                for k in d..m {
                    slice[off + k] = ff[d][k] * tp[k - d];
                }
                if link {
                    slice[off + m + d] = -ff[d][d];
                }
            };
            if i + 1 < np {
                for mm in 0..s - 1 {
                    deriv_row(&mut self.a, base + s + mm, s + mm, true);
                }
                deriv_row(&mut self.a, base + m - 1, 0, false);
                self.c[base + m - 1] = waypoints[i];
                for d in 0..s {
                    deriv_row(&mut self.a, base + m + d, d, true);
                }
            } else {
                for d in 0..s {
                    deriv_row(&mut self.a, base + s + d, d, false);
                    self.c[base + s + d] = self.tail[d];
                }
            }
        }
        if !self.a.factorize() {
            return Err(MincoError::Singular);
        }
        self.a.solve(&mut self.c);
        Ok(())
    }

    /// The d-th derivative of piece `i` at local time `t`.
    pub fn eval(&self, i: usize, t: f64, d: usize) -> Vector3<f64> {
        let m = 2 * self.s;
        let c = &self.c[m * i..m * (i + 1)];
        let mut acc = Vector3::zeros();
        for k in (d..m).rev() {
            acc = acc * t + c[k] * self.ff[d][k];
        }
        acc
    }

    /// Control energy `Σ_i ∫_0^{T_i} |p_i^(s)(t)|² dt`.
    pub fn energy(&self) -> f64 {
        let (s, m) = (self.s, 2 * self.s);
        let mut e = 0.0;
        let mut tp = [1.0; 8];
        for i in 0..self.pieces {
            let c = &self.c[m * i..m * (i + 1)];
            let t = self.times[i];
            tp[0] = t;
            for p in 1..m - 1 {
                tp[p] = tp[p - 1] * t;
            }
            // Symmetric in (k, l): diagonal once, off-diagonal twice; tp[p] = T^(p+1).
            for k in s..m {
                e += self.energy_coef[k][k] * c[k].norm_squared() * tp[2 * (k - s)];
                for l in k + 1..m {
                    e += 2.0 * self.energy_coef[k][l] * c[k].dot(&c[l]) * tp[k + l - 2 * s];
                }
            }
        }
        e
    }

    /// Adds the partial gradients of the energy to `gc` (per coefficient) and `gt` (per
    /// duration).
    pub fn add_energy_grad(&self, weight: f64, gc: &mut [Vector3<f64>], gt: &mut [f64]) {
        let (s, m) = (self.s, 2 * self.s);
        for i in 0..self.pieces {
            let c = &self.c[m * i..m * (i + 1)];
            let t = self.times[i];
            let mut tp = [1.0; 8];
            tp[0] = t;
            for p in 1..m - 1 {
                tp[p] = tp[p - 1] * t;
            }
            for k in s..m {
                let mut g = Vector3::zeros();
                for l in s..m {
                    g += c[l] * (self.energy_coef[k][l] * tp[k + l - 2 * s]);
                }
                gc[m * i + k] += g * (2.0 * weight);
            }
            gt[i] += weight * self.eval(i, t, s).norm_squared();
        }
    }

    /// Turns partial gradients of a cost `K(c, T)` into total gradients with respect to the
    /// inner waypoints and the durations (adjoint method): `gc` is consumed; returns
    /// `(∂K/∂q, ∂K/∂T)`. Also gives `∂K/∂head` and `∂K/∂tail` via
    /// [`propagate_grad_full`](Self::propagate_grad_full).
    pub fn propagate_grad(&self, gc: &mut [Vector3<f64>], gt: &[f64]) -> (Vec<Vector3<f64>>, Vec<f64>) {
        let (gq, gtt, _, _) = self.propagate_grad_full(gc, gt);
        (gq, gtt)
    }

    /// As [`propagate_grad`](Self::propagate_grad), with the gradients with respect to the head
    /// and tail derivatives as well.
    pub fn propagate_grad_full(
        &self,
        gc: &mut [Vector3<f64>],
        gt: &[f64],
    ) -> (Vec<Vector3<f64>>, Vec<f64>, Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let (s, m, np) = (self.s, 2 * self.s, self.pieces);
        self.a.solve_transpose(gc);
        let lambda = gc;
        let mut gq = Vec::with_capacity(np - 1);
        let mut gtt = gt.to_vec();
        for i in 0..np {
            let t = self.times[i];
            let base = m * i;
            let mut g = 0.0;
            if i + 1 < np {
                for mm in 0..s - 1 {
                    g -= lambda[base + s + mm].dot(&self.eval(i, t, s + mm + 1));
                }
                g -= lambda[base + m - 1].dot(&self.eval(i, t, 1));
                for d in 0..s {
                    g -= lambda[base + m + d].dot(&self.eval(i, t, d + 1));
                }
                gq.push(lambda[base + m - 1]);
            } else {
                for d in 0..s {
                    g -= lambda[base + s + d].dot(&self.eval(i, t, d + 1));
                }
            }
            gtt[i] += g;
        }
        let ghead = (0..s).map(|d| lambda[d]).collect();
        let gtail = (0..s).map(|d| lambda[m * (np - 1) + s + d]).collect();
        (gq, gtt, ghead, gtail)
    }

    /// The solved trajectory.
    pub fn trajectory(&self) -> Trajectory {
        let m = 2 * self.s;
        Trajectory {
            pieces: (0..self.pieces)
                .map(|i| Piece { duration: self.times[i], coeffs: self.c[m * i..m * (i + 1)].to_vec() })
                .collect(),
            yaw: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rvec(rng: &mut ChaCha8Rng, s: f64) -> Vector3<f64> {
        Vector3::new(rng.random_range(-s..s), rng.random_range(-s..s), rng.random_range(-s..s))
    }

    fn random_problem(rng: &mut ChaCha8Rng, s: usize, n: usize) -> (Minco, Vec<Vector3<f64>>, Vec<f64>) {
        let mut m = Minco::new(s, n).unwrap();
        let head: Vec<_> = (0..s).map(|_| rvec(rng, 2.0)).collect();
        let tail: Vec<_> = (0..s).map(|_| rvec(rng, 2.0)).collect();
        m.set_conditions(&head, &tail).unwrap();
        let q: Vec<_> = (0..n - 1).map(|_| rvec(rng, 5.0)).collect();
        let t: Vec<_> = (0..n).map(|_| rng.random_range(0.5..2.0)).collect();
        m.set_parameters(&q, &t).unwrap();
        (m, q, t)
    }

    #[test]
    fn solution_meets_every_condition_and_matches_dense_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for s in 2..=4 {
            for n in [1, 2, 5, 17] {
                let (m, q, t) = random_problem(&mut rng, s, n);
                // Boundary, waypoints and continuity up to 2s-2.
                for d in 0..s {
                    assert!((m.eval(0, 0.0, d) - m.head[d]).norm() < 1e-8);
                    assert!((m.eval(n - 1, t[n - 1], d) - m.tail[d]).norm() < 1e-7);
                }
                for i in 0..n - 1 {
                    assert!((m.eval(i, t[i], 0) - q[i]).norm() < 1e-8);
                    for d in 0..=2 * s - 2 {
                        let l = m.eval(i, t[i], d);
                        let r = m.eval(i + 1, 0.0, d);
                        assert!((l - r).norm() < 1e-7 * (1.0 + l.norm()), "s={s} d={d}");
                    }
                }
                // An independent dense solve of the same conditions, written row by row.
                let x = dense_solve(s, &m.head, &m.tail, &q, &t);
                for r in 0..2 * s * n {
                    for c in 0..3 {
                        assert!((x[(r, c)] - m.c[r][c]).abs() < 1e-6 * (1.0 + x[(r, c)].abs()));
                    }
                }
            }
        }
    }

    /// The MINCO conditions as a dense system, one equation per condition, solved by LU with
    /// partial pivoting; shares nothing with the banded builder but the unknown layout.
    fn dense_solve(
        s: usize,
        head: &[Vector3<f64>],
        tail: &[Vector3<f64>],
        q: &[Vector3<f64>],
        t: &[f64],
    ) -> DMatrix<f64> {
        let n = t.len();
        let m = 2 * s;
        let dim = m * n;
        let mono = |k: usize, d: usize, x: f64| -> f64 {
            if d > k { 0.0 } else { (0..d).map(|i| (k - i) as f64).product::<f64>() * x.powi((k - d) as i32) }
        };
        let mut a = DMatrix::<f64>::zeros(dim, dim);
        let mut b = DMatrix::<f64>::zeros(dim, 3);
        let mut row = 0;
        let mut push = |a: &mut DMatrix<f64>, b: &mut DMatrix<f64>, entries: Vec<(usize, f64)>, rhs: Vector3<f64>| {
            for (c, v) in entries {
                a[(row, c)] += v;
            }
            b.set_row(row, &rhs.transpose());
            row += 1;
        };
        for d in 0..s {
            push(&mut a, &mut b, (0..m).map(|k| (k, mono(k, d, 0.0))).collect(), head[d]);
            push(&mut a, &mut b, (0..m).map(|k| (m * (n - 1) + k, mono(k, d, t[n - 1]))).collect(), tail[d]);
        }
        for i in 0..n - 1 {
            push(&mut a, &mut b, (0..m).map(|k| (m * i + k, mono(k, 0, t[i]))).collect(), q[i]);
            for d in 0..m - 1 {
                let mut e: Vec<(usize, f64)> = (0..m).map(|k| (m * i + k, mono(k, d, t[i]))).collect();
                e.extend((0..m).map(|k| (m * (i + 1) + k, -mono(k, d, 0.0))));
                push(&mut a, &mut b, e, Vector3::zeros());
            }
        }
        assert_eq!(row, dim);
        a.lu().solve(&b).unwrap()
    }

    #[test]
    fn minimum_energy_is_a_true_minimum() {
        // MINCO is the energy minimizer through its waypoints: inserting its own midpoint as an
        // extra waypoint reproduces it exactly, and moving that waypoint raises the energy.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for s in [3, 4] {
            let (m, q, t) = random_problem(&mut rng, s, 4);
            let e0 = m.energy();
            let mid = m.eval(0, t[0] / 2.0, 0);
            let mut q2 = vec![mid];
            q2.extend_from_slice(&q);
            let mut t2 = vec![t[0] / 2.0, t[0] / 2.0];
            t2.extend_from_slice(&t[1..]);
            let mut m2 = Minco::new(s, 5).unwrap();
            m2.set_conditions(&m.head, &m.tail).unwrap();
            m2.set_parameters(&q2, &t2).unwrap();
            assert!((m2.energy() - e0).abs() < 1e-6 * e0, "s={s}: {} vs {e0}", m2.energy());
            // Moving that extra waypoint off the optimum raises the energy.
            let mut q3 = q2.clone();
            q3[0] += Vector3::new(0.05, -0.03, 0.02);
            m2.set_parameters(&q3, &t2).unwrap();
            assert!(m2.energy() > e0);
        }
    }

    #[test]
    fn energy_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for s in [3, 4] {
            for n in [1, 3, 6] {
                let (m, q, t) = random_problem(&mut rng, s, n);
                let mut gc = vec![Vector3::zeros(); 2 * s * n];
                let mut gt = vec![0.0; n];
                m.add_energy_grad(1.0, &mut gc, &mut gt);
                let (gq, gtt, ghead, gtail) = m.propagate_grad_full(&mut gc, &gt);
                let energy = |q: &[Vector3<f64>], t: &[f64], head: &[Vector3<f64>], tail: &[Vector3<f64>]| {
                    let mut mm = Minco::new(s, n).unwrap();
                    mm.set_conditions(head, tail).unwrap();
                    mm.set_parameters(q, t).unwrap();
                    mm.energy()
                };
                let rel = |fd: f64, an: f64| (fd - an).abs() / (1.0 + fd.abs().max(an.abs()));
                // The energy is quadratic in waypoints and boundary states, where a central
                // difference is exact for any step: a large one keeps round-off out.
                let h = 1e-2;
                for i in 0..n - 1 {
                    for c in 0..3 {
                        let mut qp = q.clone();
                        qp[i][c] += h;
                        let mut qm = q.clone();
                        qm[i][c] -= h;
                        let fd = (energy(&qp, &t, &m.head, &m.tail) - energy(&qm, &t, &m.head, &m.tail)) / (2.0 * h);
                        assert!(rel(fd, gq[i][c]) < 1e-5, "s={s} dq: {fd} vs {}", gq[i][c]);
                    }
                }
                let h_t = 1e-4;
                for i in 0..n {
                    let mut tp = t.clone();
                    let mut at = |dt: f64| {
                        tp.copy_from_slice(&t);
                        tp[i] += dt;
                        energy(&q, &tp, &m.head, &m.tail)
                    };
                    // Fourth-order stencil: truncation O(h⁴), round-off O(eps·E/h).
                    let fd = (-at(2.0 * h_t) + 8.0 * at(h_t) - 8.0 * at(-h_t) + at(-2.0 * h_t)) / (12.0 * h_t);
                    assert!(rel(fd, gtt[i]) < 1e-5, "s={s} dT: {fd} vs {}", gtt[i]);
                }
                for d in 0..s {
                    for c in 0..3 {
                        let mut hp = m.head.clone();
                        hp[d][c] += h;
                        let mut hm = m.head.clone();
                        hm[d][c] -= h;
                        let fd = (energy(&q, &t, &hp, &m.tail) - energy(&q, &t, &hm, &m.tail)) / (2.0 * h);
                        assert!(rel(fd, ghead[d][c]) < 1e-5, "s={s} dhead: {fd} vs {}", ghead[d][c]);
                        let mut tp = m.tail.clone();
                        tp[d][c] += h;
                        let mut tm = m.tail.clone();
                        tm[d][c] -= h;
                        let fd = (energy(&q, &t, &m.head, &tp) - energy(&q, &t, &m.head, &tm)) / (2.0 * h);
                        assert!(rel(fd, gtail[d][c]) < 1e-5, "s={s} dtail: {fd} vs {}", gtail[d][c]);
                    }
                }
            }
        }
    }

    #[test]
    fn trajectory_matches_solver_and_rejects_bad_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let (m, _, t) = random_problem(&mut rng, 3, 4);
        let traj = m.trajectory();
        assert!((traj.duration() - t.iter().sum::<f64>()).abs() < 1e-12);
        let t1 = t[0] + 0.3 * t[1];
        assert!((traj.eval(t1, 2) - m.eval(1, 0.3 * t[1], 2)).norm() < 1e-9);
        let samples = traj.sample(0.01);
        assert!((samples.last().unwrap().t - traj.duration()).abs() < 1e-12);
        let mut m = Minco::new(3, 2).unwrap();
        assert!(matches!(
            m.set_parameters(&[Vector3::zeros()], &[1.0, 0.0]),
            Err(MincoError::Duration { index: 1, .. })
        ));
        assert!(matches!(m.set_parameters(&[Vector3::zeros()], &[1.0, f64::NAN]), Err(MincoError::Duration { .. })));
        assert!(matches!(m.set_parameters(&[], &[1.0, 1.0]), Err(MincoError::Count { .. })));
        assert!(matches!(Minco::new(5, 2), Err(MincoError::Order(5))));
        assert!(matches!(Minco::new(3, 0), Err(MincoError::NoPieces)));
    }
}
