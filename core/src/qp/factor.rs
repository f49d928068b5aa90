//! The factorization the dual active-set method works on, in range-space form.
//!
//! H = U Uᵀ with U upper triangular (Cholesky taken from the last variable backwards).
//! Each active constraint k keeps its transformed normal ñ_k = U⁻¹ n_k, and an upper
//! triangular R has RᵀR = ÑᵀÑ (Ñ = [ñ₀ … ñ_{q−1}], q active). In the terms of Goldfarb and
//! Idnani, Q₁ = Ñ R⁻¹ spans the active normals in the H⁻¹ metric, J₁ = U⁻ᵀ Q₁, and R is
//! the same triangle; the null-space basis J₂ is never formed: a candidate's transformed
//! normal is split into its part in span(Ñ) and the rest when the candidate is tried.
//!
//! Why this form: U⁻¹ maps a vector that is zero from index e on to one that is zero from
//! e on (back substitution never reaches past e), so the transformed normal of a
//! constraint on the first k nodes of a horizon costs (6k)²/2 flops to form and stays as
//! short as its row, and Ñ never changes once formed: adding a constraint costs its
//! transform and O(q·e) dot products, removing one O(q²) rotations of R. The explicit
//! G–I factor J (n×n, dense after the first additions) costs O(n²) per change instead,
//! and n³/3 more per solve to start from L⁻ᵀ.
//!
//! Accuracy: the split of a candidate is computed explicitly (w = ñ − Ñ·(ÑᵀÑ)⁻¹Ñᵀñ), and
//! corrected once (the corrected semi-normal equations) when the candidate lies nearly in
//! the active span, so the decisions that hinge on a small w do not rely on R alone.

use super::problem::{axpy, dot, sub_eight_scaled, sub_eight_scaled_from, sub_four_scaled};
use core::ops::Range;

/// [`Factor::split`] corrects its split when ‖w‖² is below this share of ‖ñ‖².
const SPLIT_CORRECTION_BELOW: f64 = 1e-2;

/// Columns per block of the Cholesky factorization.
const BLOCK: usize = 8;

/// Why [`Factor::factorize`] refused H: the Cholesky pivot of variable `pivot` (H's
/// diagonal entry there, less the share of the variables after it) is not finite, or not
/// positive beyond rounding, so H is not (numerically) positive definite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct NotPositiveDefinite {
    /// The variable whose pivot failed.
    pub pivot: usize,
}

impl core::fmt::Display for NotPositiveDefinite {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "H is not positive definite: the Cholesky pivot of variable {} is not a positive number",
            self.pivot
        )
    }
}

impl core::error::Error for NotPositiveDefinite {}

/// The triangular factor U of H, the transformed normals of the active constraints and R.
#[derive(Clone)]
pub(crate) struct Factor<const N: usize> {
    /// U (upper triangle, row-major), H = U Uᵀ, and Uᵀ in the strict lower triangle (row
    /// k holds column k of U above the diagonal), so that solves with U and with Uᵀ both
    /// run along rows. For a variable of H's diagonal tail only the diagonal is used; rows
    /// of the dense block are used up to `dense`.
    u: [[f64; N]; N],
    /// 1 / U_ii.
    inv_diag: [f64; N],
    /// Storage of transformed normals; active constraint k lives in slot `slot[k]`.
    cols: [[f64; N]; N],
    /// Index range outside which a slot's transformed normal is zero.
    span: [(u16, u16); N],
    /// Slot of each active constraint; `slot[q]` is the next free one.
    slot: [u16; N],
    /// Upper triangular q×q (row-major), RᵀR = ÑᵀÑ.
    r: [[f64; N]; N],
    /// Scratch of `factorize`: the block of U columns in the making (kept here so that a
    /// factorization does not clear it first).
    panel: [[f64; N]; BLOCK],
    /// Number of active constraints.
    pub q: usize,
    /// Number of variables.
    pub n: usize,
    /// Variables from this index on have a diagonal H (see [`Factor::factorize`]).
    dense: usize,
    /// The dense block's factor in `u` is that of a successful factorization.
    dense_valid: bool,
    /// ñ of the candidate constraint (the last one loaded) in `pending_span`; it is zero
    /// outside, where the storage is not read.
    pending: [f64; N],
    pending_span: (usize, usize),
    /// g̃ = U⁻¹g of the problem's linear cost (see [`Factor::set_gradient`]).
    g_tilde: [f64; N],
    /// ñᵀg̃ of each slot's transformed normal (set when it is appended).
    g_dot: [f64; N],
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

/// Rows (or columns) of U the triangular solves take at a time: the block's own
/// triangle first, then the rest of the vector in one fused pass.
const SOLVE_BLOCK: usize = 4;

/// y ← U⁻¹ y in place for U with reciprocal diagonal `inv_diag`, for a y whose
/// dense-block part is zero from `head_end` on and whose diagonal-tail part is nonzero only
/// in `tail`: back substitution on the dense block, a scaling on the tail.
fn back_substitute<const N: usize>(
    u: &[[f64; N]; N],
    inv_diag: &[f64; N],
    y: &mut [f64],
    head_end: usize,
    tail: Range<usize>,
) {
    for i in tail {
        y[i] *= inv_diag[i];
    }
    // By columns of U (row i's strict lower part holds column i above the diagonal),
    // SOLVE_BLOCK columns at a time from the last.
    let mut top = head_end;
    while top > 0 {
        let first = top.saturating_sub(SOLVE_BLOCK);
        for i in (first..top).rev() {
            let yi = y[i] * inv_diag[i];
            y[i] = yi;
            if yi != 0.0 {
                axpy(-yi, &u[i][first..i], &mut y[first..i]);
            }
        }
        // Only the first block (from 0) can be short, and nothing precedes it.
        if first > 0 {
            let a: [f64; SOLVE_BLOCK] = core::array::from_fn(|t| y[first + t]);
            if a.iter().any(|v| *v != 0.0) {
                let cols = core::array::from_fn(|t| &u[first + t][..first]);
                sub_four_scaled(&mut y[..first], a, cols);
            }
        }
        top = first;
    }
}

/// One step of [`Factor::factorize`]: from row j of the Schur complement (`u_row`, the
/// strict lower triangle's row j of `u`, and its diagonal), U_jj (returned, with 1/U_jj
/// into `inv_diag`) and column j of U above the diagonal into `col[..j]`. Fails on a pivot
/// that is not positive.
fn pivot_column<const N: usize>(
    u_row: &[f64; N],
    j: usize,
    hjj: f64,
    inv_diag: &mut f64,
    col: &mut [f64; N],
) -> Result<f64, NotPositiveDefinite> {
    let s = u_row[j];
    if !positive_pivot(s, hjj) {
        return Err(NotPositiveDefinite { pivot: j });
    }
    let ujj = crate::math::sqrt(s);
    let inv = 1.0 / ujj;
    *inv_diag = inv;
    for (c, v) in col[..j].iter_mut().zip(&u_row[..j]) {
        *c = v * inv;
    }
    Ok(ujj)
}

/// True if `s`, what is left of the diagonal entry `hjj` of H for its Cholesky pivot, is
/// finite and positive beyond rounding.
#[inline]
fn positive_pivot(s: f64, hjj: f64) -> bool {
    s.is_finite() && s > 0.0 && s > 1e-14 * libm::fabs(hjj)
}

/// The overlap of two index ranges (empty when they do not meet).
#[inline]
fn overlap(a: (usize, usize), b: (usize, usize)) -> Range<usize> {
    let lo = a.0.max(b.0);
    let hi = a.1.min(b.1);
    lo..hi.max(lo)
}

impl<const N: usize> Factor<N> {
    /// Zeroed storage (large for big N: build in place, see `QpSolver::reset`).
    pub const fn new() -> Self {
        Self {
            u: [[0.0; N]; N],
            inv_diag: [0.0; N],
            cols: [[0.0; N]; N],
            span: [(0, 0); N],
            slot: [0; N],
            r: [[0.0; N]; N],
            panel: [[0.0; N]; BLOCK],
            q: 0,
            n: 0,
            dense: 0,
            dense_valid: false,
            pending: [0.0; N],
            pending_span: (0, 0),
            g_tilde: [0.0; N],
            g_dot: [0.0; N],
        }
    }

    /// Factorizes the leading n×n block of the symmetric `h` (its lower triangle) as U Uᵀ
    /// and empties the active set. Fails when H is not (numerically) positive definite or
    /// not finite, naming the first pivot that failed.
    ///
    /// Trailing variables whose rows and columns of H are zero off the diagonal (the
    /// slacks of a soft-constrained problem, say) are factorized as the diagonal they are,
    /// and the dense work is on the leading block only.
    pub fn factorize(&mut self, h: &[[f64; N]; N], n: usize) -> Result<(), NotPositiveDefinite> {
        self.dense_valid = false;
        let dense = leading_dense_block(h, n);
        self.dense = dense;
        self.factorize_tail(h, n)?;
        self.factorize_dense_block(h)?;
        self.dense_valid = true;
        Ok(())
    }

    /// The size of the dense block whose factor `u` holds, if the last factorization
    /// succeeded.
    pub fn dense_block(&self) -> Option<usize> {
        self.dense_valid.then_some(self.dense)
    }

    /// Forgets the factorization (the next solve computes it).
    pub fn forget(&mut self) {
        self.dense_valid = false;
    }

    /// [`Factor::factorize`] for an `h` whose dense block is the one factorized last (kept
    /// as it is) and which is diagonal from there to `n`: only that tail is factorized.
    /// Empties the active set.
    pub fn keep_dense_block(
        &mut self,
        h: &[[f64; N]; N],
        n: usize,
    ) -> Result<(), NotPositiveDefinite> {
        debug_assert!(self.dense_valid && self.dense <= n);
        debug_assert_eq!(
            leading_dense_block(h, n),
            self.dense,
            "H's dense block changed size"
        );
        debug_assert!(self.reproduces_dense_block(h), "H's dense block changed");
        self.factorize_tail(h, n)
    }

    /// For an `h` equal to the one factorized last and as many variables: keeps the whole
    /// factorization, the active set with its transformed normals and R included.
    pub fn keep_everything(&mut self, h: &[[f64; N]; N], n: usize) {
        debug_assert!(self.dense_valid && self.n == n);
        debug_assert!(self.reproduces_dense_block(h), "H's dense block changed");
        debug_assert!((self.dense..n).all(|j| self.u[j][j] == crate::math::sqrt(h[j][j])));
        let _ = (h, n);
    }

    /// True if U Uᵀ equals `h` on the dense block to rounding (the check of a kept
    /// factorization's promise in debug builds).
    fn reproduces_dense_block(&self, h: &[[f64; N]; N]) -> bool {
        let d = self.dense;
        let upper = |i: usize, k: usize| if k < i { 0.0 } else { self.u[i][k] };
        (0..d).all(|i| {
            (0..=i).all(|j| {
                let uut: f64 = (i..d).map(|k| upper(i, k) * upper(j, k)).sum();
                libm::fabs(uut - h[i][j])
                    <= 1e-9 * (1.0 + libm::fabs(h[i][i]) + libm::fabs(h[j][j]))
            })
        })
    }

    /// Sets the size, empties the active set and factorizes H's diagonal tail (from
    /// `dense` to `n`).
    fn factorize_tail(&mut self, h: &[[f64; N]; N], n: usize) -> Result<(), NotPositiveDefinite> {
        self.n = n;
        self.q = 0;
        for (k, s) in self.slot.iter_mut().enumerate().take(n + 1) {
            *s = k as u16;
        }
        for j in self.dense..n {
            if !positive_pivot(h[j][j], h[j][j]) {
                return Err(NotPositiveDefinite { pivot: j });
            }
            self.u[j][j] = crate::math::sqrt(h[j][j]);
            self.inv_diag[j] = 1.0 / self.u[j][j];
        }
        Ok(())
    }

    /// The Cholesky factor of H's dense block (the first `dense` variables) into `u`.
    fn factorize_dense_block(&mut self, h: &[[f64; N]; N]) -> Result<(), NotPositiveDefinite> {
        let dense = self.dense;
        // The dense block from its last column back (right-looking): the strict lower
        // triangle of `u` holds the part of H still to factorize (the Schur complement),
        // the upper triangle receives U. Step j: U_kj = S_jk / U_jj for k ≤ j, then
        // S_ik −= U_ij U_kj for k ≤ i < j; every update is a contiguous row operation.
        // The rows under the first block read H in their first update instead (one pass
        // over the triangle less).
        let first_block = dense - BLOCK.min(dense);
        for i in first_block..dense {
            self.u[i][..=i].copy_from_slice(&h[i][..=i]);
        }
        // Columns are taken BLOCK at a time (from `top − 1` down): each column's own row
        // is first updated by the block's earlier columns, then the rows under the block
        // get the block's whole update in one pass each.
        // Every entry of the panel a step reads is written earlier in the same step.
        let cols = &mut self.panel;
        let mut diag = [0.0; BLOCK];
        // The first block's update reads H (see the copy above).
        let mut from_h = true;
        let mut top = dense;
        while top > 0 {
            let b = BLOCK.min(top);
            let first = top - b;
            for t in 0..b {
                let j = top - 1 - t;
                for done in cols.iter().take(t) {
                    let c = done[j];
                    if c != 0.0 {
                        axpy(-c, &done[..=j], &mut self.u[j][..=j]);
                    }
                }
                diag[t] =
                    pivot_column(&self.u[j], j, h[j][j], &mut self.inv_diag[j], &mut cols[t])?;
            }
            for t in b..BLOCK {
                cols[t][..first].fill(0.0);
            }
            for r in 0..first {
                let mut coeffs = [0.0; BLOCK];
                for (c, col) in coeffs.iter_mut().zip(cols.iter()) {
                    *c = col[r];
                }
                if from_h {
                    sub_eight_scaled_from(&h[r][..=r], &mut self.u[r][..=r], coeffs, cols);
                } else {
                    sub_eight_scaled(&mut self.u[r][..=r], coeffs, cols);
                }
            }
            for t in 0..b {
                let j = top - 1 - t;
                self.u[j][j] = diag[t];
                for (u_row, c) in self.u[..j].iter_mut().zip(&cols[t][..j]) {
                    u_row[j] = *c;
                }
                // Row j is factorized: its lower part takes column j of U.
                self.u[j][..j].copy_from_slice(&cols[t][..j]);
            }
            top = first;
            from_h = false;
        }
        Ok(())
    }

    /// w ← U⁻ᵀ w in place (length n; forward substitution with Uᵀ by rows of U,
    /// SOLVE_BLOCK rows at a time).
    pub fn solve_ut(&self, w: &mut [f64]) {
        let dense = self.dense;
        let mut start = 0;
        while start < dense {
            let end = (start + SOLVE_BLOCK).min(dense);
            for i in start..end {
                let zi = w[i] * self.inv_diag[i];
                w[i] = zi;
                if zi != 0.0 {
                    axpy(-zi, &self.u[i][i + 1..end], &mut w[i + 1..end]);
                }
            }
            // Only the last block is short, and nothing follows it.
            if end < dense {
                let a: [f64; SOLVE_BLOCK] = core::array::from_fn(|t| w[start + t]);
                if a.iter().any(|v| *v != 0.0) {
                    let rows = core::array::from_fn(|t| &self.u[start + t][end..dense]);
                    sub_four_scaled(&mut w[end..dense], a, rows);
                }
            }
            start = end;
        }
        for i in dense..self.n {
            w[i] *= self.inv_diag[i];
        }
    }

    /// Loads ñ = U⁻¹ v for a dense `v` (length n) as the candidate.
    pub fn load_vector(&mut self, v: &[f64]) {
        let n = self.n;
        self.pending[..n].copy_from_slice(&v[..n]);
        self.pending_span = (0, n);
        back_substitute(
            &self.u,
            &self.inv_diag,
            &mut self.pending[..n],
            self.dense,
            self.dense..n,
        );
    }

    /// Loads the candidate ñ = U⁻¹ (scale · row) for a row that is zero outside the
    /// column ranges `support`.
    pub fn load_row(&mut self, row: &[f64], support: &[Range<usize>; 2], scale: f64) {
        let dense = self.dense;
        let end = support
            .iter()
            .filter(|r| !r.is_empty())
            .map(|r| r.end)
            .max()
            .unwrap_or(0);
        let head_end = support
            .iter()
            .filter(|r| !r.is_empty() && r.start < dense)
            .map(|r| r.end.min(dense))
            .max()
            .unwrap_or(0);
        let tail_start = support
            .iter()
            .filter(|r| !r.is_empty() && r.end > dense)
            .map(|r| r.start.max(dense))
            .min()
            .unwrap_or(end);
        let y = &mut self.pending;
        y[..end].fill(0.0);
        for r in support {
            for j in r.clone() {
                y[j] = scale * row[j];
            }
        }
        let start = if head_end > 0 { 0 } else { tail_start.min(end) };
        self.pending_span = (start, end);
        back_substitute(
            &self.u,
            &self.inv_diag,
            &mut self.pending[..end],
            head_end,
            tail_start.min(end)..end,
        );
    }

    /// Loads the candidate ñ = U⁻¹ (sign · e_j) for a bound on variable j.
    pub fn load_bound(&mut self, j: usize, sign: f64) {
        let y = &mut self.pending;
        y[..=j].fill(0.0);
        y[j] = sign;
        if j >= self.dense {
            y[j] *= self.inv_diag[j];
            self.pending_span = (j, j + 1);
        } else {
            back_substitute(&self.u, &self.inv_diag, &mut y[..=j], j + 1, 0..0);
            self.pending_span = (0, j + 1);
        }
    }

    /// ñ_kᵀ v over active constraint k's span.
    #[inline]
    fn column_dot(&self, k: usize, v: &[f64], v_span: (usize, usize)) -> f64 {
        let s = self.slot[k] as usize;
        let sp = self.span[s];
        let r = overlap((sp.0 as usize, sp.1 as usize), v_span);
        dot(&self.cols[s][r.clone()], &v[r])
    }

    /// v ← v + α ñ_k.
    #[inline]
    fn column_axpy(&self, k: usize, alpha: f64, v: &mut [f64]) {
        let s = self.slot[k] as usize;
        let (a, b) = (self.span[s].0 as usize, self.span[s].1 as usize);
        axpy(alpha, &self.cols[s][a..b], &mut v[a..b]);
    }

    /// v[..q] ← (RᵀR)⁻¹ v[..q] (a forward and a back substitution).
    fn solve_normal(&self, v: &mut [f64]) {
        self.solve_rt(v);
        self.solve_r(v);
    }

    /// v[..q] ← R⁻ᵀ v[..q] (forward substitution by rows of R).
    fn solve_rt(&self, v: &mut [f64]) {
        let q = self.q;
        for i in 0..q {
            let yi = v[i] / self.r[i][i];
            v[i] = yi;
            if yi != 0.0 {
                axpy(-yi, &self.r[i][i + 1..q], &mut v[i + 1..q]);
            }
        }
    }

    /// v[..q] ← R⁻¹ v[..q] (back substitution).
    fn solve_r(&self, v: &mut [f64]) {
        let q = self.q;
        for i in (0..q).rev() {
            let s = v[i] - dot(&self.r[i][i + 1..q], &v[i + 1..q]);
            v[i] = s / self.r[i][i];
        }
    }

    /// Splits the candidate: `rdir` (length q) = (ÑᵀÑ)⁻¹Ñᵀñ, the coefficients of its part
    /// in the span of the active normals (the G–I dual step direction), and `w` (length
    /// n) = ñ − Ñ·rdir, the rest. Returns (‖ñ‖² − ‖w‖², ‖w‖²): the squared norms of the
    /// two parts in the H⁻¹ metric.
    pub fn split(&self, rdir: &mut [f64], w: &mut [f64]) -> (f64, f64) {
        let n = self.n;
        let q = self.q;
        let ps = self.pending_span;
        for k in 0..q {
            rdir[k] = self.column_dot(k, &self.pending, ps);
        }
        self.solve_normal(rdir);
        w[..n].fill(0.0);
        w[ps.0..ps.1].copy_from_slice(&self.pending[ps.0..ps.1]);
        for k in 0..q {
            self.column_axpy(k, -rdir[k], w);
        }
        let total = dot(&self.pending[ps.0..ps.1], &self.pending[ps.0..ps.1]);
        let n2 = dot(&w[..n], &w[..n]);
        // Rounding in R leaves a part of w in span(Ñ) of relative size about ε·κ(Ñ)² of ñ:
        // harmless while w keeps a good share of ñ, so the correction (one more pass of
        // the semi-normal equations) is made only when w is under a tenth of ñ in norm,
        // where that part would matter (near-dependent candidates).
        if n2 >= SPLIT_CORRECTION_BELOW * total {
            return ((total - n2).max(0.0), n2);
        }
        let mut c = [0.0; N];
        for k in 0..q {
            c[k] = self.column_dot(k, w, (0, n));
        }
        self.solve_normal(&mut c);
        for k in 0..q {
            rdir[k] += c[k];
            self.column_axpy(k, -c[k], w);
        }
        let n2 = dot(&w[..n], &w[..n]);
        ((total - n2).max(0.0), n2)
    }

    /// Appends the candidate as active constraint q, given its split (`rdir` and the
    /// squared norm `n2` > 0 of its part outside the active span, from [`Factor::split`]).
    pub fn add(&mut self, rdir: &[f64], n2: f64) {
        let mut column = [0.0; N];
        self.new_r_column(rdir, &mut column);
        self.append(&column, n2);
    }

    /// R's new column for a candidate with split coefficients `rdir`: R·rdir (= R⁻ᵀÑᵀñ).
    fn new_r_column(&self, rdir: &[f64], column: &mut [f64]) {
        let q = self.q;
        for i in 0..q {
            column[i] = dot(&self.r[i][i..q], &rdir[i..q]);
        }
    }

    /// Appends the candidate unless the part of it outside the active span is at most
    /// `dependency` of it (relative norm); true if added. The warm-start form: R's new
    /// column from one triangular solve, the explicit split only when the two parts
    /// nearly cancel.
    pub fn add_if_independent(&mut self, dependency: f64) -> bool {
        let q = self.q;
        let ps = self.pending_span;
        let total = dot(&self.pending[ps.0..ps.1], &self.pending[ps.0..ps.1]);
        let mut column = [0.0; N];
        for k in 0..q {
            column[k] = self.column_dot(k, &self.pending, ps);
        }
        self.solve_rt(&mut column);
        let mut n2 = total - dot(&column[..q], &column[..q]);
        // Below this share of the whole, the difference has lost more digits than the
        // solves that follow tolerate: split explicitly instead.
        if n2 < 1e-4 * total {
            let mut rdir = [0.0; N];
            let mut w = [0.0; N];
            n2 = self.split(&mut rdir, &mut w).1;
            self.new_r_column(&rdir, &mut column);
        }
        // False for a NaN too.
        let independent = n2 > dependency * dependency * total;
        if independent {
            self.append(&column, n2);
        }
        independent
    }

    /// Stores the candidate as active constraint q with R's new column `column` (length
    /// q) and diagonal √n2.
    fn append(&mut self, column: &[f64], n2: f64) {
        let q = self.q;
        let s = self.slot[q] as usize;
        let (a, b) = self.pending_span;
        self.cols[s][a..b].copy_from_slice(&self.pending[a..b]);
        self.span[s] = (a as u16, b as u16);
        self.g_dot[s] = dot(&self.pending[a..b], &self.g_tilde[a..b]);
        for i in 0..q {
            self.r[i][q] = column[i];
        }
        self.r[q][q] = crate::math::sqrt(n2);
        self.q = q + 1;
    }

    /// Removes active constraint `l` (0-based position) and restores the triangle of R by
    /// Givens rotations; the other transformed normals stay as they are.
    pub fn remove(&mut self, l: usize) {
        let q = self.q;
        let freed = self.slot[l];
        self.slot.copy_within(l + 1..q, l);
        self.slot[q - 1] = freed;
        // Shift columns l+1..q of R one to the left (rows 0..q).
        for i in 0..q {
            let row = &mut self.r[i];
            row.copy_within(l + 1..q, l);
            row[q - 1] = 0.0;
        }
        // R is now upper Hessenberg in columns l..q-1: zero the subdiagonal.
        for j in l..q - 1 {
            let (c, s, h) = givens(self.r[j][j], self.r[j + 1][j]);
            if s == 0.0 {
                continue;
            }
            let (a, b) = two_rows(&mut self.r, j, j + 1);
            a[j] = h;
            b[j] = 0.0;
            rotate(c, s, &mut a[j + 1..q - 1], &mut b[j + 1..q - 1]);
        }
        self.q = q - 1;
    }

    /// The multipliers alone of [`Factor::solve_equality`] (length q), u = (ÑᵀÑ)⁻¹(b + Ñᵀg̃),
    /// in O(q²): enough to tell which of them have the wrong sign.
    pub fn multipliers(&self, b: &[f64], u: &mut [f64]) {
        for k in 0..self.q {
            u[k] = b[k] + self.g_dot[self.slot[k] as usize];
        }
        self.solve_normal(u);
    }

    /// Takes the linear cost g (length n) of the problem: stores g̃ = U⁻¹g for
    /// [`Factor::solve_equality`], and each active constraint's ñᵀg̃. Call after
    /// [`Factor::factorize`] (or [`Factor::keep_everything`]).
    pub fn set_gradient(&mut self, g: &[f64]) {
        let n = self.n;
        self.g_tilde[..n].copy_from_slice(&g[..n]);
        back_substitute(
            &self.u,
            &self.inv_diag,
            &mut self.g_tilde[..n],
            self.dense,
            self.dense..n,
        );
        for k in 0..self.q {
            let s = self.slot[k] as usize;
            let (a, b) = (self.span[s].0 as usize, self.span[s].1 as usize);
            self.g_dot[s] = dot(&self.cols[s][a..b], &self.g_tilde[a..b]);
        }
    }

    /// The equality-constrained minimizer of ½xᵀHx + gᵀx with n_kᵀx = b_k on the active
    /// constraints: x (length n) and the multipliers u (length q) of Hx + g = Σ u_k n_k.
    /// With g̃ = U⁻¹g: u = (ÑᵀÑ)⁻¹(b + Ñᵀg̃), x = U⁻ᵀ(Ñu − g̃), with one correction of u
    /// from the residual of the constraints.
    pub fn solve_equality(&self, b: &[f64], x: &mut [f64], u: &mut [f64]) {
        let n = self.n;
        let q = self.q;
        let gt = &self.g_tilde;
        self.multipliers(b, u);
        // x holds v = Ñu − g̃ = Uᵀx until the last line.
        for (xi, gi) in x[..n].iter_mut().zip(&gt[..n]) {
            *xi = -gi;
        }
        for k in 0..q {
            self.column_axpy(k, u[k], x);
        }
        let mut c = [0.0; N];
        for k in 0..q {
            c[k] = b[k] - self.column_dot(k, x, (0, n));
        }
        self.solve_normal(&mut c);
        for k in 0..q {
            u[k] += c[k];
            self.column_axpy(k, c[k], x);
        }
        self.solve_ut(&mut x[..n]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const N: usize = 12;

    /// A random SPD matrix on the first `dense` variables and a positive diagonal on the
    /// rest (the shape of a soft-constrained MPC Hessian).
    fn hessian(rng: &mut ChaCha8Rng, n: usize, dense: usize) -> [[f64; N]; N] {
        let mut b = [[0.0; N]; N];
        for row in b.iter_mut().take(dense) {
            for v in row.iter_mut().take(dense) {
                *v = rng.random_range(-1.0..1.0);
            }
        }
        let mut h = [[0.0; N]; N];
        for i in 0..n {
            for j in 0..n {
                h[i][j] = (0..dense).map(|k| b[i][k] * b[j][k]).sum::<f64>();
            }
            h[i][i] += 0.1 + f64::from(u8::from(i >= dense));
        }
        h
    }

    fn upper(f: &Factor<N>, i: usize, j: usize) -> f64 {
        if j < i || (i != j && (i >= f.dense || j >= f.dense)) {
            0.0
        } else {
            f.u[i][j]
        }
    }

    /// U·v, from the upper triangle alone.
    fn u_times(f: &Factor<N>, v: &[f64]) -> [f64; N] {
        core::array::from_fn(|i| (0..f.n).map(|j| upper(f, i, j) * v[j]).sum())
    }

    #[test]
    fn factor_reproduces_h_and_keeps_u_transposed_below() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // (n, dense block; a single variable is its own diagonal)
        for (n, dense) in [(12, 12), (12, 9), (7, 7), (5, 0), (1, 0)] {
            let h = hessian(&mut rng, n, dense);
            let mut f = Factor::<N>::new();
            f.factorize(&h, n).unwrap();
            assert_eq!(f.dense, dense);
            for i in 0..n {
                for j in 0..n {
                    let uut: f64 = (0..n).map(|k| upper(&f, i, k) * upper(&f, j, k)).sum();
                    assert!((uut - h[i][j]).abs() < 1e-12, "{n}/{dense}: ({i},{j})");
                }
                for k in 0..i.min(dense) {
                    assert_eq!(f.u[i][k], f.u[k][i], "lower triangle holds Uᵀ");
                }
            }
        }
        let mut indefinite = [[0.0; N]; N];
        indefinite[0][0] = 1.0;
        indefinite[1][1] = -1.0;
        assert!(Factor::<N>::new().factorize(&indefinite, 2).is_err());
    }

    /// A refused H names the variable whose pivot failed: in the diagonal tail, and in the
    /// dense block (factorized from its last variable back).
    #[test]
    fn factorize_names_the_failed_pivot() {
        let mut diagonal = [[0.0; N]; N];
        diagonal[0][0] = 1.0;
        diagonal[1][1] = -1.0;
        let err = Factor::<N>::new().factorize(&diagonal, 2).unwrap_err();
        assert_eq!(err, NotPositiveDefinite { pivot: 1 });
        // [[1, 2], [2, 1]] (eigenvalues 3 and −1) then a positive diagonal: variable 1's
        // pivot is 1, variable 0's 1 − 2²/1 < 0.
        let mut dense = [[0.0; N]; N];
        dense[0][0] = 1.0;
        dense[1][1] = 1.0;
        dense[0][1] = 2.0;
        dense[1][0] = 2.0;
        dense[2][2] = 3.0;
        let err = Factor::<N>::new().factorize(&dense, 3).unwrap_err();
        assert_eq!(err, NotPositiveDefinite { pivot: 0 });
        let mut text = heapless::String::<128>::new();
        core::fmt::Write::write_fmt(&mut text, format_args!("{err}")).unwrap();
        assert!(
            text.contains("not positive definite") && text.contains("variable 0"),
            "{text}"
        );
    }

    /// Transforms keep their support, splits are orthogonal, R stays the Cholesky factor
    /// of ÑᵀÑ through additions and removals, and the equality-constrained solve meets its
    /// constraints and stationarity: each checked against dense products.
    #[test]
    fn active_set_operations_match_dense_algebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (n, dense) = (12, 10);
        let h = hessian(&mut rng, n, dense);
        let mut f = Factor::<N>::new();
        f.factorize(&h, n).unwrap();
        // Normals: rows over leading columns (some with a tail entry), and bounds.
        let mut normals: [[f64; N]; 6] = [[0.0; N]; 6];
        for (r, normal) in normals.iter_mut().enumerate().take(4) {
            let end = 3 + 2 * r;
            for v in normal.iter_mut().take(end) {
                *v = rng.random_range(-1.0..1.0);
            }
            if r % 2 == 1 {
                normal[dense + r / 2] = 1.0;
            }
        }
        normals[4][2] = -1.0;
        normals[5][dense + 1] = 1.0;
        let load = |f: &mut Factor<N>, r: usize| match r {
            4 => f.load_bound(2, -1.0),
            5 => f.load_bound(dense + 1, 1.0),
            _ => {
                let end = 3 + 2 * r;
                let tail = if r % 2 == 1 { dense + r / 2 } else { end };
                let ranges = [0..end, tail..tail + usize::from(r % 2 == 1)];
                f.load_row(&normals[r], &ranges, 1.0);
            }
        };
        let check_r = |f: &Factor<N>| {
            for a in 0..f.q {
                for b in 0..f.q {
                    let rtr: f64 = (0..f.q)
                        .map(|k| {
                            let ra = if k <= a { f.r[k][a] } else { 0.0 };
                            let rb = if k <= b { f.r[k][b] } else { 0.0 };
                            ra * rb
                        })
                        .sum();
                    let ntn = f.column_dot(a, &f.cols[f.slot[b] as usize], (0, n));
                    assert!((rtr - ntn).abs() < 1e-10, "RᵀR ≠ ÑᵀÑ at ({a},{b})");
                }
            }
        };
        for r in 0..6 {
            load(&mut f, r);
            // U·ñ is the normal, ñ taken as zero outside its span.
            let (a, b) = f.pending_span;
            let pending: [f64; N] = core::array::from_fn(|j| {
                if (a..b).contains(&j) {
                    f.pending[j]
                } else {
                    0.0
                }
            });
            let un = u_times(&f, &pending);
            for j in 0..n {
                assert!((un[j] - normals[r][j]).abs() < 1e-12, "row {r} col {j}");
            }
            let (mut rdir, mut w) = ([0.0; N], [0.0; N]);
            let (r2, n2) = f.split(&mut rdir, &mut w);
            for k in 0..f.q {
                assert!(
                    f.column_dot(k, &w, (0, n)).abs() < 1e-12,
                    "w not orthogonal"
                );
            }
            let mut rebuilt = w;
            for k in 0..f.q {
                f.column_axpy(k, rdir[k], &mut rebuilt);
            }
            for j in 0..n {
                assert!((rebuilt[j] - pending[j]).abs() < 1e-12);
            }
            let total = dot(&pending[..n], &pending[..n]);
            assert!((r2 + n2 - total).abs() < 1e-12 * total.max(1.0));
            if r % 2 == 0 {
                f.add(&rdir, n2);
            } else {
                assert!(f.add_if_independent(1e-11));
            }
            check_r(&f);
        }
        // A dependent candidate (a combination of two active normals) is refused.
        let combo: [f64; N] = core::array::from_fn(|j| normals[0][j] - 2.0 * normals[2][j]);
        f.load_row(&combo, &[0..7, 7..7], 1.0);
        assert!(!f.add_if_independent(1e-9));
        f.remove(1);
        check_r(&f);
        f.remove(0);
        check_r(&f);
        // Equality-constrained minimizer on the remaining four constraints.
        let g: [f64; N] = core::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let b: [f64; N] = core::array::from_fn(|_| rng.random_range(-1.0..1.0));
        f.set_gradient(&g);
        let (mut x, mut u) = ([0.0; N], [0.0; N]);
        f.solve_equality(&b, &mut x, &mut u);
        let active = [2, 3, 4, 5];
        for (k, &r) in active.iter().enumerate() {
            let nx: f64 = (0..n).map(|j| normals[r][j] * x[j]).sum();
            assert!(
                (nx - b[k]).abs() < 1e-10,
                "constraint {r}: {nx} vs {}",
                b[k]
            );
        }
        for i in 0..n {
            let hx: f64 = (0..n).map(|j| h[i][j] * x[j]).sum();
            let nu: f64 = active
                .iter()
                .enumerate()
                .map(|(k, &r)| normals[r][i] * u[k])
                .sum();
            assert!((hx + g[i] - nu).abs() < 1e-10, "stationarity {i}");
        }
    }
}
