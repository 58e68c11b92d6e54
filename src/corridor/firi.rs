//! FIRI (Wang et al. 2024, "Fast Iterative Region Inflation"), as GCOPTER's `firi.hpp`
//! (`docs/reference/algorithms.md` §2.6): from a seed segment `a–b` and obstacle points in
//! a local box, alternate (1) restrictive inflation — one separating half-space per obstacle
//! point in the current ellipsoid's metric, turned where needed so the seed stays inside — with
//! greedy selection of the closest ones, and (2) the maximum-volume inscribed ellipsoid (MVIE)
//! of the result, which sets the metric of the next round.
//!
//! aerodm adds the drone's size: each selected half-space is pulled back by `inflate` metres
//! (the drone radius plus the cloud's cover), but never past the seed, so every point of the
//! polytope is at least `inflate` from every obstacle sample that a face excludes.

use nalgebra::{Matrix3, Vector3};

use super::polytope::chebyshev_of;
use crate::base::Polytope;
use crate::optim::lbfgs::{self, LbfgsParams};
use crate::optim::penalty::smoothed_l1;

/// An ellipsoid `{R diag(r) u + p : |u| ≤ 1}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid {
    /// Rotation (columns are the axes).
    pub rot: Matrix3<f64>,
    /// Semi-axis lengths (m).
    pub radii: Vector3<f64>,
    /// Center (m).
    pub center: Vector3<f64>,
}

impl Ellipsoid {
    /// Volume (m³).
    pub fn volume(&self) -> f64 {
        4.0 / 3.0 * std::f64::consts::PI * self.radii.product()
    }

    /// Whether `x` is inside (up to `tol` in the unit-ball frame).
    pub fn contains(&self, x: &Vector3<f64>, tol: f64) -> bool {
        let u = self.rot.transpose() * (x - self.center);
        u.component_div(&self.radii).norm() <= 1.0 + tol
    }
}

/// Why FIRI could not give a polytope.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FiriError {
    /// The seed is outside the box it must be inflated in.
    #[error("seed point ({:.3}, {:.3}, {:.3}) is outside the venue's flyable box (the bounds shrunk by the drone radius)", .0.x, .0.y, .0.z)]
    SeedOutside(Vector3<f64>),
    /// An input is not finite.
    #[error("seed is not finite")]
    NotFinite,
}

/// The settings of one inflation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiriSettings {
    /// Rounds of inflation + MVIE (GCOPTER: 4).
    pub iterations: usize,
    /// Distance each face keeps from the obstacle samples it excludes (m).
    pub inflate: f64,
}

/// One candidate half-space in the unit-ball frame: `n·x̃ ≤ off` with |n| = 1.
struct Cand {
    n: Vector3<f64>,
    off: f64,
    /// Index of its obstacle point; `None` for a box face.
    point: Option<usize>,
}

/// Inflates a polytope around the seed segment `a–b` inside the box `[lo, hi]` that excludes
/// the obstacle samples `pts` (given in world coordinates, any inside the box).
pub fn firi(
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
    pts: &[Vector3<f64>],
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    s: &FiriSettings,
) -> Result<(Polytope, Ellipsoid), FiriError> {
    if !(a.iter().chain(b.iter()).all(|v| v.is_finite())) {
        return Err(FiriError::NotFinite);
    }
    for p in [a, b] {
        if (0..3).any(|k| p[k] < lo[k] - 1e-9 || p[k] > hi[k] + 1e-9) {
            return Err(FiriError::SeedOutside(*p));
        }
    }
    let bx = Polytope::from_box(lo, hi).unit_faces();
    let mut ell = Ellipsoid { rot: Matrix3::identity(), radii: Vector3::repeat(1.0), center: 0.5 * (a + b) };
    let mut faces: Vec<(Vector3<f64>, f64)> = bx.clone();
    let eps = 1e-9;
    let iterations = s.iterations.max(1);
    let mut xt: Vec<Vector3<f64>> = vec![Vector3::zeros(); pts.len()];
    for it in 0..iterations {
        // To the unit-ball frame: x̃ = F (x − p), F = diag(1/r) Rᵀ.
        let f = Matrix3::from_diagonal(&ell.radii.map(|r| 1.0 / r)) * ell.rot.transpose();
        let finv_t = ell.rot * Matrix3::from_diagonal(&ell.radii); // (F⁻¹); world normal = Fᵀ ñ
        for (x, p) in xt.iter_mut().zip(pts) {
            *x = f * (p - ell.center);
        }
        let (at, bt) = (f * (a - ell.center), f * (b - ell.center));
        let mut cands: Vec<Cand> = Vec::with_capacity(pts.len() + 6);
        for (n, d) in &bx {
            // n·x ≤ d ⇒ (F⁻ᵀ… ) ñ = (R diag r)ᵀ n, offset d − n·p.
            let nt = finv_t.transpose() * n;
            let len = nt.norm();
            cands.push(Cand { n: nt / len, off: (d - n.dot(&ell.center)) / len, point: None });
        }
        for (i, x) in xt.iter().enumerate() {
            let dist = x.norm();
            if dist < 1e-12 {
                continue;
            }
            let (mut n, mut off) = (x / dist, dist);
            // Restrictive inflation: turn the plane so each seed end stays inside.
            for s in [&at, &bt] {
                if n.dot(s) - off > eps {
                    let d = x - s;
                    let dd = d.norm_squared();
                    if dd > 1e-24 {
                        let np = s - d * (d.dot(s) / dd);
                        let l = np.norm();
                        if l > 1e-12 {
                            n = np / l;
                            off = l;
                        }
                    }
                }
            }
            if n.dot(&at) - off > eps || n.dot(&bt) - off > eps {
                let mut nn = (at - x).cross(&(bt - x));
                let l = nn.norm();
                if l > 1e-12 {
                    nn /= l;
                    let mut o = nn.dot(x);
                    if o < 0.0 {
                        nn = -nn;
                        o = -o;
                    }
                    n = nn;
                    off = o;
                }
            }
            cands.push(Cand { n, off, point: Some(i) });
        }
        // Greedy selection: the closest remaining candidate (in the ellipsoid's metric) becomes
        // a face in the world, pulled back by `inflate`; every point at least `inflate` beyond
        // it is then excluded for good.
        // Box faces exclude no point, so they go in first; then the live points shrink with
        // each face (a scan for the closest live one per face: O(N·K), no sort).
        faces.clear();
        let mut live: Vec<usize> = Vec::with_capacity(cands.len());
        for (c, cand) in cands.iter().enumerate() {
            if cand.point.is_some() {
                live.push(c);
            } else {
                let nw = f.transpose() * cand.n;
                let len = nw.norm();
                faces.push((nw / len, (cand.off + nw.dot(&ell.center)) / len));
            }
        }
        while !live.is_empty() {
            let (pos, &c) =
                live.iter().enumerate().min_by(|x, y| cands[*x.1].off.total_cmp(&cands[*y.1].off)).expect("non-empty");
            live.swap_remove(pos);
            let cand = &cands[c];
            // Back to the world: ñ·F(x − p) ≤ off ⇔ (Fᵀñ)·x ≤ off + (Fᵀñ)·p.
            let nw = f.transpose() * cand.n;
            let len = nw.norm();
            let (mut n, d0) = (nw / len, (cand.off + nw.dot(&ell.center)) / len);
            let x = pts[cand.point.expect("live candidates are points")];
            let mut d = d0 - s.inflate;
            if n.dot(a).max(n.dot(b)) > d {
                // The metric's plane cannot keep the inflation without cutting the seed: face the
                // point from the seed's closest point instead, which keeps both ends inside
                // whenever the point is at least `inflate` from the seed.
                let ab = b - a;
                let t = if ab.norm_squared() > 1e-24 {
                    ((x - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let away = x - (a + ab * t);
                if away.norm() > 1e-12 {
                    n = away.normalize();
                }
                d = (n.dot(&x) - s.inflate).max(n.dot(a).max(n.dot(b)));
            }
            faces.push((n, d));
            let keep = d + s.inflate - eps;
            live.retain(|&j| n.dot(&pts[cands[j].point.expect("points")]) < keep);
        }
        if it + 1 == iterations {
            break;
        }
        let half = (hi - lo).abs().max() + 1.0;
        let Some((x0, r0)) = chebyshev_of(&faces, &(0.5 * (a + b)), half) else { break };
        if r0 < 1e-6 {
            break;
        }
        ell = mvie(&faces, &x0, &ell);
    }
    let poly = Polytope::from_faces(&faces);
    Ok((poly, ell))
}

/// The maximum-volume ellipsoid inscribed in `{n_i·x ≤ d_i}` (unit normals), from the interior
/// point `x0` and a warm start, as GCOPTER's `maxVolInsEllipsoid`: maximize `Σ log L_kk` over a
/// lower-triangular `L` (positive diagonal `ρ_k² + ε`) and center `p`, with each face's
/// containment `|Ã_i L| + Ã_i·p ≤ 1` a smoothed-L1 penalty (μ = 0.01, weight 1e3) in the
/// frame where the polytope is `{Ã y ≤ 1}` around `x0`; L-BFGS; then `L = U Σ Vᵀ` gives the axes.
pub fn mvie(faces: &[(Vector3<f64>, f64)], x0: &Vector3<f64>, warm: &Ellipsoid) -> Ellipsoid {
    let at: Vec<Vector3<f64>> = faces.iter().map(|(n, d)| n / (d - n.dot(x0)).max(1e-12)).collect();
    let eps = f64::EPSILON;
    let q = warm.rot * Matrix3::from_diagonal(&warm.radii.map(|r| r * r)) * warm.rot.transpose();
    let l0 = q.cholesky().map(|c| c.l()).unwrap_or_else(|| Matrix3::identity() * 0.1);
    let mut x = vec![
        warm.center.x - x0.x,
        warm.center.y - x0.y,
        warm.center.z - x0.z,
        (l0[(0, 0)] - eps).max(1e-6).sqrt(),
        (l0[(1, 1)] - eps).max(1e-6).sqrt(),
        (l0[(2, 2)] - eps).max(1e-6).sqrt(),
        l0[(1, 0)],
        l0[(2, 0)],
        l0[(2, 1)],
    ];
    let cost = |v: &[f64], g: &mut [f64]| mvie_cost(&at, v, g);
    let params = LbfgsParams {
        mem_size: 18,
        g_epsilon: 0.0,
        past: 3,
        delta: 1e-7,
        min_step: 1e-32,
        max_iterations: 500,
        ..LbfgsParams::default()
    };
    lbfgs::minimize(&mut x, cost, &params);
    let l = lower(&x);
    let svd = l.svd(true, false);
    let (mut u, mut sv) = (svd.u.unwrap_or_else(Matrix3::identity), svd.singular_values);
    if u.determinant() < 0.0 {
        u.swap_columns(0, 1);
        sv.swap_rows(0, 1);
    }
    Ellipsoid { rot: u, radii: sv.map(|r| r.max(1e-9)), center: x0 + Vector3::new(x[0], x[1], x[2]) }
}

fn lower(v: &[f64]) -> Matrix3<f64> {
    let eps = f64::EPSILON;
    Matrix3::new(v[3] * v[3] + eps, 0.0, 0.0, v[6], v[4] * v[4] + eps, 0.0, v[7], v[8], v[5] * v[5] + eps)
}

fn mvie_cost(at: &[Vector3<f64>], v: &[f64], g: &mut [f64]) -> f64 {
    let (w, mu) = (1e3, 1e-2);
    let l = lower(v);
    let p = Vector3::new(v[0], v[1], v[2]);
    let mut cost = -(l[(0, 0)].ln() + l[(1, 1)].ln() + l[(2, 2)].ln());
    let mut gl = Matrix3::<f64>::zeros();
    let mut gp = Vector3::zeros();
    for k in 0..3 {
        gl[(k, k)] = -1.0 / l[(k, k)];
    }
    for a in at {
        let qv = l.transpose() * a; // (aᵀ L)ᵀ
        let nq = qv.norm();
        let viol = nq + a.dot(&p) - 1.0;
        if viol > 0.0 {
            let (f, df) = smoothed_l1(viol, mu);
            cost += w * f;
            gp += a * (w * df);
            if nq > 1e-300 {
                gl += a * qv.transpose() * (w * df / nq);
            }
        }
    }
    g[0] = gp.x;
    g[1] = gp.y;
    g[2] = gp.z;
    g[3] = gl[(0, 0)] * 2.0 * v[3];
    g[4] = gl[(1, 1)] * 2.0 * v[4];
    g[5] = gl[(2, 2)] * 2.0 * v[5];
    g[6] = gl[(1, 0)];
    g[7] = gl[(2, 0)];
    g[8] = gl[(2, 1)];
    cost
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn mvie_cost_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let at: Vec<Vector3<f64>> = (0..12).map(|_| Vector3::from_fn(|_, _| rng.random_range(-2.0..2.0))).collect();
        for _ in 0..5 {
            let v: Vec<f64> = (0..9).map(|_| rng.random_range(-0.6..0.6)).collect();
            let mut g = vec![0.0; 9];
            mvie_cost(&at, &v, &mut g);
            for i in 0..9 {
                let h = 1e-6;
                let mut s = vec![0.0; 9];
                let (mut vp, mut vm) = (v.clone(), v.clone());
                vp[i] += h;
                vm[i] -= h;
                let fd = (mvie_cost(&at, &vp, &mut s) - mvie_cost(&at, &vm, &mut s)) / (2.0 * h);
                assert!((fd - g[i]).abs() < 1e-4 * (1.0 + fd.abs()), "var {i}: fd {fd} vs {}", g[i]);
            }
        }
    }

    #[test]
    fn mvie_of_a_box_is_its_inscribed_ellipsoid() {
        let p = Polytope::from_box(&Vector3::new(0.0, 0.0, 0.0), &Vector3::new(4.0, 2.0, 1.0));
        let warm =
            Ellipsoid { rot: Matrix3::identity(), radii: Vector3::repeat(0.1), center: Vector3::new(1.0, 1.0, 0.5) };
        let e = mvie(&p.unit_faces(), &Vector3::new(1.0, 1.0, 0.5), &warm);
        let mut r: Vec<f64> = e.radii.iter().copied().collect();
        r.sort_by(f64::total_cmp);
        // The smoothed penalty lets the ellipsoid touch; within a few per cent of (0.5, 1, 2).
        assert!((r[0] - 0.5).abs() < 0.03 && (r[1] - 1.0).abs() < 0.05 && (r[2] - 2.0).abs() < 0.1, "{r:?}");
        assert!((e.center - Vector3::new(2.0, 1.0, 0.5)).norm() < 0.05, "{}", e.center);
    }

    #[test]
    fn polytope_contains_the_seed_and_excludes_every_point_by_the_inflation() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for trial in 0..30 {
            let lo = Vector3::new(-3.0, -3.0, -3.0);
            let hi = Vector3::new(3.0, 3.0, 3.0);
            let a: Vector3<f64> = Vector3::from_fn(|_, _| rng.random_range(-0.5..0.5));
            let b = a + Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let inflate = 0.2;
            // Points at least 0.4 from the seed segment.
            let mut pts: Vec<Vector3<f64>> = Vec::new();
            while pts.len() < 400 {
                let p: Vector3<f64> = Vector3::from_fn(|_, _| rng.random_range(-3.0..3.0));
                let ab = b - a;
                let s: f64 = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                if (p - (a + ab * s)).norm() > 0.4 {
                    pts.push(p);
                }
            }
            let (poly, _) = firi(&lo, &hi, &pts, &a, &b, &FiriSettings { iterations: 4, inflate }).unwrap();
            assert!(poly.contains(&a, 1e-7) && poly.contains(&b, 1e-7), "trial {trial}: seed outside");
            let verts = poly.vertices();
            assert!(verts.len() >= 4, "trial {trial}: degenerate polytope");
            // Every point of the polytope keeps the inflation from every obstacle point.
            let inside = poly.sample_inside(300, &mut rng);
            for x in inside.iter().chain(&verts) {
                let d = pts.iter().map(|p| (x - p).norm()).fold(f64::INFINITY, f64::min);
                assert!(d >= inflate - 1e-6, "trial {trial}: a polytope point {d} m from an obstacle point");
            }
            for p in &pts {
                assert!(poly.violation(p) > 0.0, "trial {trial}: obstacle point inside the polytope");
            }
        }
    }
}
