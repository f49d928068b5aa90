//! The factorization the dual active-set method works on.
//!
//! With H = L Lᵀ (Cholesky) and the active normals N (one column per active constraint,
//! q of them), keep J = L⁻ᵀ Q and an upper triangular R such that Jᵀ N = [R; 0], i.e.
//! Q R is a QR factorization of L⁻¹ N. Then Jᵀ H J = I, so in the coordinates y = J⁻¹ x
//! the QP is a least-distance problem. Adding or removing one active constraint changes
//! J and R in O(n²) (a Householder reflection to add, Givens rotations to remove), never
//! by refactorizing. J is stored transposed
//! (`jt[k]` is column k of J) so that every operation is on contiguous rows.

use super::problem::{axpy, dot};

/// The Cholesky-based factor J and the triangular R of the active constraints.
#[derive(Clone)]
pub(crate) struct Factor<const N: usize> {
    /// Row k is column k of J. Rows `0..q` span the active normals, rows `q..n` the
    /// null space of the active constraints (in the H metric).
    pub jt: [[f64; N]; N],
    /// Upper triangular q×q (row-major); also scratch for L during factorization.
    pub r: [[f64; N]; N],
    /// Number of active constraints.
    pub q: usize,
    /// Number of variables.
    pub n: usize,
    /// Variables from this index on have a diagonal H (see [`Factor::factorize`]).
    pub dense: usize,
    /// Scratch row for reflections.
    w: [f64; N],
}

/// A Givens rotation (c, s) that maps (a, b) to (h, 0); returns (c, s, h).
#[inline]
fn givens(a: f64, b: f64) -> (f64, f64, f64) {
    if b == 0.0 {
        return (1.0, 0.0, a);
    }
    let h = libm::hypot(a, b);
    (a / h, b / h, h)
}

/// Rotates two equally long rows: (x, y) ← (c x + s y, −s x + c y).
#[inline]
fn rotate(c: f64, s: f64, x: &mut [f64], y: &mut [f64]) {
    for (xi, yi) in x.iter_mut().zip(y.iter_mut()) {
        let (a, b) = (*xi, *yi);
        *xi = c * a + s * b;
        *yi = c * b - s * a;
    }
}

/// Two distinct mutable rows `i < j` of a square array.
#[inline]
fn two_rows<const N: usize>(
    m: &mut [[f64; N]; N],
    i: usize,
    j: usize,
) -> (&mut [f64; N], &mut [f64; N]) {
    let (lo, hi) = m.split_at_mut(j);
    (&mut lo[i], &mut hi[0])
}

/// The size d of the leading block of the n×n `h` outside which H is diagonal: every
/// variable from d on has zero off-diagonal entries in its row and column.
fn leading_dense_block<const N: usize>(h: &[[f64; N]; N], n: usize) -> usize {
    let mut d = n;
    while d > 0 {
        let i = d - 1;
        let coupled = (0..n).any(|j| j != i && (h[i][j] != 0.0 || h[j][i] != 0.0));
        if coupled {
            break;
        }
        d -= 1;
    }
    d
}

impl<const N: usize> Factor<N> {
    /// Zeroed storage (large for big N: build in place, see `QpSolver::reset`).
    pub const fn new() -> Self {
        Self {
            jt: [[0.0; N]; N],
            r: [[0.0; N]; N],
            q: 0,
            n: 0,
            dense: 0,
            w: [0.0; N],
        }
    }

    /// Factorizes the symmetric part of the leading n×n block of `h` and sets J = L⁻ᵀ,
    /// q = 0. Fails when H is not (numerically) positive definite or not finite.
    ///
    /// Trailing variables whose rows and columns of H are zero off the diagonal (the
    /// slacks of a soft-constrained problem, say) are factorized as the diagonal they are:
    /// their rows of L and L⁻¹ are single entries, and the dense work is on the leading
    /// block only.
    pub fn factorize(&mut self, h: &[[f64; N]; N], n: usize) -> Result<(), ()> {
        self.n = n;
        self.q = 0;
        let dense = leading_dense_block(h, n);
        self.dense = dense;
        // Cholesky into `r` (lower triangle, row-major), reading (H + Hᵀ)/2.
        let l = &mut self.r;
        for i in 0..n {
            // Columns of L that row i can have: all before it, or none on the diagonal part.
            let left = if i < dense { i } else { 0 };
            l[i][left..i].fill(0.0);
            for j in 0..left {
                let hij = 0.5 * (h[i][j] + h[j][i]);
                let s = hij - dot(&l[i][..j], &l[j][..j]);
                l[i][j] = s / l[j][j];
            }
            let s = h[i][i] - dot(&l[i][..left], &l[i][..left]);
            if !(s.is_finite() && s > 0.0 && s > 1e-14 * libm::fabs(h[i][i])) {
                return Err(());
            }
            l[i][i] = libm::sqrt(s);
        }
        // J transposed = L⁻¹, row by row: row i = (e_i − Σ_{k<i} L[i][k] row k) / L[i][i].
        for i in 0..n {
            let jt = &mut self.jt;
            jt[i][..n].fill(0.0);
            jt[i][i] = 1.0;
            for k in 0..if i < dense { i } else { 0 } {
                let lik = self.r[i][k];
                if lik != 0.0 {
                    let (rk, ri) = two_rows(jt, k, i);
                    axpy(-lik, &rk[..=k], &mut ri[..=k]);
                }
            }
            let inv = 1.0 / self.r[i][i];
            for v in jt[i][..=i].iter_mut() {
                *v *= inv;
            }
        }
        Ok(())
    }

    /// d = Jᵀ v for a dense normal v (length n).
    pub fn transform_dense(&self, v: &[f64], d: &mut [f64]) {
        let n = self.n;
        for k in 0..n {
            d[k] = dot(&self.jt[k][..n], &v[..n]);
        }
    }

    /// d = Jᵀ v for a normal v that is zero outside the column ranges `support`.
    pub fn transform_rows(&self, v: &[f64], support: &[core::ops::Range<usize>], d: &mut [f64]) {
        for k in 0..self.n {
            let jk = &self.jt[k];
            d[k] = support
                .iter()
                .map(|r| dot(&jk[r.clone()], &v[r.clone()]))
                .sum();
        }
    }

    /// d = Jᵀ (sign · e_j) for the normal of a bound on variable j.
    pub fn transform_unit(&self, j: usize, sign: f64, d: &mut [f64]) {
        for k in 0..self.n {
            d[k] = sign * self.jt[k][j];
        }
    }

    /// Squared norms (‖d[..q]‖², ‖d[q..n]‖²) of the range and null-space parts of d.
    pub fn split_norms(&self, d: &[f64]) -> (f64, f64) {
        let q = self.q;
        let n = self.n;
        (dot(&d[..q], &d[..q]), dot(&d[q..n], &d[q..n]))
    }

    /// Primal step direction z = J₂ d₂ (the null-space part), into `z` (length n).
    pub fn null_step(&self, d: &[f64], z: &mut [f64]) {
        let n = self.n;
        z[..n].fill(0.0);
        for k in self.q..n {
            if d[k] != 0.0 {
                axpy(d[k], &self.jt[k][..n], &mut z[..n]);
            }
        }
    }

    /// Solves R r = d[..q] (back substitution) into `r_out`.
    pub fn solve_r(&self, d: &[f64], r_out: &mut [f64]) {
        let q = self.q;
        for i in (0..q).rev() {
            let s = d[i] - dot(&self.r[i][i + 1..q], &r_out[i + 1..q]);
            r_out[i] = s / self.r[i][i];
        }
    }

    /// Solves Rᵀ y = b[..q] (forward substitution) into `y`.
    pub fn solve_rt(&self, b: &[f64], y: &mut [f64]) {
        let q = self.q;
        for i in 0..q {
            let mut s = b[i];
            for k in 0..i {
                s -= self.r[k][i] * y[k];
            }
            y[i] = s / self.r[i][i];
        }
    }

    /// Appends the constraint whose transformed normal is `d` = Jᵀ n (length n; it is
    /// overwritten). One Householder reflection of J's null-space columns maps d[q..n]
    /// onto d[q] (4n(n−q) flops). Returns |R[q][q]|.
    pub fn add(&mut self, d: &mut [f64]) -> f64 {
        let n = self.n;
        let q = self.q;
        let sigma2 = dot(&d[q + 1..n], &d[q + 1..n]);
        if sigma2 > 0.0 {
            let alpha = d[q];
            let norm = libm::sqrt(alpha * alpha + sigma2);
            let v0 = if alpha >= 0.0 {
                alpha + norm
            } else {
                alpha - norm
            };
            let beta = 2.0 / (v0 * v0 + sigma2);
            // P = I − β v vᵀ with v = (v0, d[q+1..n]); J ← J P on columns q..n.
            let w = &mut self.w[..n];
            w.fill(0.0);
            axpy(v0, &self.jt[q][..n], w);
            for k in q + 1..n {
                if d[k] != 0.0 {
                    axpy(d[k], &self.jt[k][..n], w);
                }
            }
            axpy(-beta * v0, w, &mut self.jt[q][..n]);
            for k in q + 1..n {
                if d[k] != 0.0 {
                    axpy(-beta * d[k], w, &mut self.jt[k][..n]);
                }
                d[k] = 0.0;
            }
            d[q] = if alpha >= 0.0 { -norm } else { norm };
        }
        for i in 0..=q {
            self.r[i][q] = d[i];
        }
        self.q = q + 1;
        libm::fabs(d[q])
    }

    /// Removes active constraint `l` (0-based position) and restores the triangle of R by
    /// Givens rotations, applied to J as well and to the pending transformed normal `d`.
    pub fn remove(&mut self, l: usize, d: &mut [f64]) {
        let n = self.n;
        let q = self.q;
        // Shift columns l+1..q of R one to the left (rows 0..q).
        for i in 0..q {
            let row = &mut self.r[i];
            for j in l..q - 1 {
                row[j] = row[j + 1];
            }
            row[q - 1] = 0.0;
        }
        // R is now upper Hessenberg in columns l..q-1: zero the subdiagonal.
        for j in l..q - 1 {
            let (c, s, h) = givens(self.r[j][j], self.r[j + 1][j]);
            if s == 0.0 {
                continue;
            }
            {
                let (a, b) = two_rows(&mut self.r, j, j + 1);
                a[j] = h;
                b[j] = 0.0;
                rotate(c, s, &mut a[j + 1..q - 1], &mut b[j + 1..q - 1]);
            }
            let (a, b) = two_rows(&mut self.jt, j, j + 1);
            rotate(c, s, &mut a[..n], &mut b[..n]);
            let (dj, dj1) = (d[j], d[j + 1]);
            d[j] = c * dj + s * dj1;
            d[j + 1] = c * dj1 - s * dj;
        }
        self.q = q - 1;
    }
}
