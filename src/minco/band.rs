//! Banded matrices and their LU factorization without pivoting (Golub & Van Loan §4.3).
//!
//! Storage is row-major within the band: row `i` keeps columns `i − lower ..= i + upper`
//! contiguously, so elimination and both triangular solves walk memory in order. MINCO's
//! matrices are built so that the diagonal never vanishes, which makes pivoting unnecessary.

use nalgebra::Vector3;

/// A square banded matrix, factorizable in place.
#[derive(Debug, Clone)]
pub struct BandMatrix {
    n: usize,
    lower: usize,
    upper: usize,
    width: usize,
    data: Vec<f64>,
}

impl BandMatrix {
    /// An `n × n` zero matrix with the given lower and upper bandwidths.
    pub fn new(n: usize, lower: usize, upper: usize) -> Self {
        let width = lower + upper + 1;
        BandMatrix { n, lower, upper, width, data: vec![0.0; n * width] }
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Sets every entry to zero, keeping the shape.
    pub fn clear(&mut self) {
        self.data.iter_mut().for_each(|x| *x = 0.0);
    }

    #[inline]
    fn idx(&self, i: usize, j: usize) -> usize {
        debug_assert!(j + self.lower >= i && j <= i + self.upper && i < self.n && j < self.n);
        i * self.width + j + self.lower - i
    }

    /// Entry `(i, j)`, which must lie inside the band.
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.data[self.idx(i, j)]
    }

    /// Sets entry `(i, j)`, which must lie inside the band.
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, v: f64) {
        let k = self.idx(i, j);
        self.data[k] = v;
    }

    /// Row `i` of the band as a slice, with the column of its first element: entry `(i, j)` is
    /// `slice[j - first]`. For building rows without per-entry index arithmetic.
    pub fn row_mut(&mut self, i: usize) -> (&mut [f64], isize) {
        let w = self.width;
        (&mut self.data[i * w..(i + 1) * w], i as isize - self.lower as isize)
    }

    /// In-place LU factorization without pivoting (unit lower L below the diagonal, U on and
    /// above it). Returns `false` if a pivot is zero or not finite.
    pub fn factorize(&mut self) -> bool {
        let (n, lo, up, w) = (self.n, self.lower, self.upper, self.width);
        for k in 0..n {
            let (head, tail) = self.data.split_at_mut((k + 1) * w);
            let prow = &head[k * w + lo..(k + 1) * w];
            let pivot = prow[0];
            if !(pivot != 0.0 && pivot.is_finite()) {
                return false;
            }
            let inv = 1.0 / pivot;
            let rows = (k + lo).min(n - 1) - k;
            let cnt = (k + up).min(n - 1) - k;
            let src = &prow[1..=cnt];
            for (r, row) in tail.chunks_exact_mut(w).take(rows).enumerate() {
                // Row i = k + 1 + r holds column k at offset lo - 1 - r.
                let off = lo - 1 - r;
                let l = row[off] * inv;
                row[off] = l;
                if l != 0.0 {
                    for (d, s) in row[off + 1..off + 1 + cnt].iter_mut().zip(src) {
                        *d -= l * s;
                    }
                }
            }
        }
        true
    }

    /// Solves `A x = b` in place with the factors from [`factorize`](Self::factorize).
    pub fn solve(&self, b: &mut [Vector3<f64>]) {
        let (n, lo, up, w) = (self.n, self.lower, self.upper, self.width);
        for i in 0..n {
            let j0 = i.saturating_sub(lo);
            let row = &self.data[i * w + lo - (i - j0)..i * w + lo];
            let (done, rest) = b.split_at_mut(i);
            let mut acc = rest[0];
            for (bj, l) in done[j0..].iter().zip(row) {
                acc -= bj * *l;
            }
            rest[0] = acc;
        }
        for i in (0..n).rev() {
            let j1 = (i + up).min(n - 1);
            let row = &self.data[i * w + lo..i * w + lo + 1 + (j1 - i)];
            let (head, later) = b.split_at_mut(i + 1);
            let mut acc = head[i];
            for (bj, u) in later[..j1 - i].iter().zip(&row[1..]) {
                acc -= bj * *u;
            }
            head[i] = acc / row[0];
        }
    }

    /// Solves `Aᵀ x = b` in place with the same factors (`Aᵀ = Uᵀ Lᵀ`), for adjoint gradients.
    pub fn solve_transpose(&self, b: &mut [Vector3<f64>]) {
        let (n, lo, up, w) = (self.n, self.lower, self.upper, self.width);
        // Uᵀ z = b, forward: the finished z_i scatters into the later rows (column i of U).
        for i in 0..n {
            let zi = b[i] / self.data[i * w + lo];
            b[i] = zi;
            let j1 = (i + up).min(n - 1);
            let row = &self.data[i * w + lo + 1..i * w + lo + 1 + (j1 - i)];
            for (bj, u) in b[i + 1..=j1].iter_mut().zip(row) {
                *bj -= zi * *u;
            }
        }
        // Lᵀ x = z, backward: x_i scatters into the earlier rows (row i of L).
        for i in (0..n).rev() {
            let xi = b[i];
            let j0 = i.saturating_sub(lo);
            let row = &self.data[i * w + lo - (i - j0)..i * w + lo];
            for (bj, l) in b[j0..i].iter_mut().zip(row) {
                *bj -= xi * *l;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn band_lu_matches_dense_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for &(n, lo, up) in &[(1, 0, 0), (7, 2, 3), (40, 6, 6), (33, 8, 8), (10, 12, 12)] {
            let mut band = BandMatrix::new(n, lo, up);
            let mut dense = DMatrix::<f64>::zeros(n, n);
            for i in 0..n {
                for j in i.saturating_sub(lo)..=(i + up).min(n - 1) {
                    let v = if i == j { 10.0 + rng.random_range(0.0..1.0) } else { rng.random_range(-1.0..1.0) };
                    band.set(i, j, v);
                    dense[(i, j)] = v;
                }
            }
            let b: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(rng.random(), rng.random(), rng.random())).collect();
            assert!(band.factorize());
            let mut x = b.clone();
            band.solve(&mut x);
            let mut xt = b.clone();
            band.solve_transpose(&mut xt);
            let lu = dense.clone().lu();
            let lut = dense.transpose().lu();
            for c in 0..3 {
                let rhs = nalgebra::DVector::from_iterator(n, b.iter().map(|v| v[c]));
                let xd = lu.solve(&rhs).unwrap();
                let xtd = lut.solve(&rhs).unwrap();
                for i in 0..n {
                    assert!((xd[i] - x[i][c]).abs() < 1e-10);
                    assert!((xtd[i] - xt[i][c]).abs() < 1e-10);
                }
            }
        }
    }

    #[test]
    fn zero_pivot_is_reported() {
        let mut band = BandMatrix::new(3, 1, 1);
        band.set(0, 0, 1.0);
        band.set(1, 1, 0.0);
        band.set(2, 2, 1.0);
        assert!(!band.factorize());
    }
}
