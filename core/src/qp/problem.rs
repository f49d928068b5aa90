//! The data of one QP, in solver-owned storage sized by the capacity.

/// Why a problem was refused before solving.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DimensionError {
    /// More variables than the capacity `N`.
    TooManyVariables {
        /// Requested number of variables.
        n: usize,
        /// Capacity.
        capacity: usize,
    },
    /// More general constraint rows than the capacity `M`.
    TooManyRows {
        /// Requested number of rows.
        m: usize,
        /// Capacity.
        capacity: usize,
    },
}

impl core::fmt::Display for DimensionError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            DimensionError::TooManyVariables { n, capacity } => {
                write!(
                    f,
                    "{n} variables exceed the solver's capacity of {capacity}"
                )
            }
            DimensionError::TooManyRows { m, capacity } => {
                write!(
                    f,
                    "{m} constraint rows exceed the solver's capacity of {capacity}"
                )
            }
        }
    }
}

impl core::error::Error for DimensionError {}

/// One dense QP: minimize ½xᵀHx + gᵀx subject to `lb ≤ x ≤ ub` and `lb_a ≤ A x ≤ ub_a`.
///
/// Storage is sized by the capacity (`N` variables, `M` rows); only the leading `n` (and
/// `m`) entries are read, set with [`QpProblem::set_dims`]. An absent bound is
/// `f64::NEG_INFINITY` (lower) or `f64::INFINITY` (upper); an equality row has
/// `lb_a[i] == ub_a[i]`, a fixed variable `lb[j] == ub[j]`. `H` must be symmetric
/// positive definite; the factorization reads its lower triangle (an asymmetric H is
/// read as that triangle mirrored, so give `(H + Hᵀ)/2`). Matrices are
/// row-major: `h[i][j]` is H(i, j), `a[i][j]` the coefficient of variable `j` in row `i`.
///
/// In the MPC, x is the stacked input sequence (rad/s²) plus slacks; the units of every
/// other field follow from that.
#[derive(Clone)]
pub struct QpProblem<const N: usize, const M: usize> {
    n: usize,
    m: usize,
    /// Hessian H (n×n leading block used), row-major.
    pub h: [[f64; N]; N],
    /// Linear cost g.
    pub g: [f64; N],
    /// Constraint matrix A (m×n leading block used), row-major.
    pub a: [[f64; N]; M],
    /// Lower bounds of the rows A x (`-inf` = absent).
    pub lb_a: [f64; M],
    /// Upper bounds of the rows A x (`+inf` = absent).
    pub ub_a: [f64; M],
    /// Lower bounds on x (`-inf` = absent).
    pub lb: [f64; N],
    /// Upper bounds on x (`+inf` = absent).
    pub ub: [f64; N],
}

impl<const N: usize, const M: usize> QpProblem<N, M> {
    /// An empty problem (n = m = 0) with zero matrices and absent bounds.
    ///
    /// This value is large for big capacities: build it in place where the stack is small
    /// (see [`QpProblem::reset`]).
    pub const fn new() -> Self {
        Self {
            n: 0,
            m: 0,
            h: [[0.0; N]; N],
            g: [0.0; N],
            a: [[0.0; N]; M],
            lb_a: [f64::NEG_INFINITY; M],
            ub_a: [f64::INFINITY; M],
            lb: [f64::NEG_INFINITY; N],
            ub: [f64::INFINITY; N],
        }
    }

    /// Restores the state of [`QpProblem::new`] in place (no large temporary).
    pub fn reset(&mut self) {
        self.n = 0;
        self.m = 0;
        for row in self.h.iter_mut() {
            row.fill(0.0);
        }
        for row in self.a.iter_mut() {
            row.fill(0.0);
        }
        self.g.fill(0.0);
        self.lb_a.fill(f64::NEG_INFINITY);
        self.ub_a.fill(f64::INFINITY);
        self.lb.fill(f64::NEG_INFINITY);
        self.ub.fill(f64::INFINITY);
    }

    /// Sets the actual number of variables `n` and rows `m`; fails beyond the capacity.
    /// The data already in storage is kept (the caller overwrites what changed).
    pub fn set_dims(&mut self, n: usize, m: usize) -> Result<(), DimensionError> {
        if n > N {
            return Err(DimensionError::TooManyVariables { n, capacity: N });
        }
        if m > M {
            return Err(DimensionError::TooManyRows { m, capacity: M });
        }
        self.n = n;
        self.m = m;
        Ok(())
    }

    /// Number of variables in use.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of constraint rows in use.
    pub fn m(&self) -> usize {
        self.m
    }

    /// The objective ½xᵀHx + gᵀx at `x` (first `n` entries read; NaN when `x` is shorter).
    pub fn objective(&self, x: &[f64]) -> f64 {
        let n = self.n;
        if x.len() < n {
            return f64::NAN;
        }
        let mut quad = 0.0;
        let mut lin = 0.0;
        for i in 0..n {
            quad += x[i] * dot(&self.h[i][..n], &x[..n]);
            lin += self.g[i] * x[i];
        }
        0.5 * quad + lin
    }
}

impl<const N: usize, const M: usize> Default for QpProblem<N, M> {
    fn default() -> Self {
        Self::new()
    }
}

/// Dot product of two equally long slices.
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Eight partial sums over exact chunks: vectorizes without reassociating freely, and
    // the result depends only on the inputs (deterministic).
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    // Shorter than one chunk (the span of a bound's or a slack's transformed normal, say): a
    // plain loop, without the eight-way set-up and reduction.
    if len < 8 {
        let mut s = 0.0;
        for (x, y) in a.iter().zip(b) {
            s += x * y;
        }
        return s;
    }
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut s = [0.0f64; 8];
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            s[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + tail
}

/// `y −= Σ_t a[t]·x[t]` over the length of `y` (each `x[t]` at least as long), eight
/// scaled rows at a time (summed pairwise). The rows come as one fixed-size array, not as
/// slices like [`sub_four_scaled`]'s: a control step takes about 4 % fewer instructions
/// that way (measured; the Cholesky calls this in its inner loop).
#[inline]
pub(crate) fn sub_eight_scaled<const N: usize>(y: &mut [f64], a: [f64; 8], x: &[[f64; N]; 8]) {
    let len = y.len();
    let x = eight_cut(x, len);
    for k in 0..len {
        y[k] -= eight_scaled(&a, &x, k);
    }
}

/// The eight rows cut to their first `len` entries. Written out rather than through
/// `array::map`, which the compiler does not always inline into the Cholesky's inner loop
/// (a quarter more instructions in it when it does not).
#[inline(always)]
fn eight_cut<const N: usize>(x: &[[f64; N]; 8], len: usize) -> [&[f64]; 8] {
    [
        &x[0][..len],
        &x[1][..len],
        &x[2][..len],
        &x[3][..len],
        &x[4][..len],
        &x[5][..len],
        &x[6][..len],
        &x[7][..len],
    ]
}

/// `Σ_t a[t]·x[t][k]`, summed pairwise: the term of the eight-row kernels.
#[inline(always)]
fn eight_scaled(a: &[f64; 8], x: &[&[f64]; 8], k: usize) -> f64 {
    let low = (a[0] * x[0][k] + a[1] * x[1][k]) + (a[2] * x[2][k] + a[3] * x[3][k]);
    let high = (a[4] * x[4][k] + a[5] * x[5][k]) + (a[6] * x[6][k] + a[7] * x[7][k]);
    low + high
}

/// `y = src − Σ_t a[t]·x[t]` over the length of `y` (`src` and each `x[t]` at least as
/// long): [`sub_eight_scaled`] on a copy of `src`, to the bit, without the copy's pass.
#[inline]
pub(crate) fn sub_eight_scaled_from<const N: usize>(
    src: &[f64],
    y: &mut [f64],
    a: [f64; 8],
    x: &[[f64; N]; 8],
) {
    let len = y.len();
    let src = &src[..len];
    let x = eight_cut(x, len);
    for k in 0..len {
        y[k] = src[k] - eight_scaled(&a, &x, k);
    }
}

/// `y −= Σ_t a[t]·x[t]` over the length of `y` (each `x[t]` at least as long; summed
/// pairwise): four axpys in one pass over `y`.
#[inline]
pub(crate) fn sub_four_scaled(y: &mut [f64], a: [f64; 4], x: [&[f64]; 4]) {
    let len = y.len();
    let [x0, x1, x2, x3] = x;
    let (x0, x1, x2, x3) = (&x0[..len], &x1[..len], &x2[..len], &x3[..len]);
    for k in 0..len {
        y[k] -= (a[0] * x0[k] + a[1] * x1[k]) + (a[2] * x2[k] + a[3] * x3[k]);
    }
}

/// `y += alpha * x` over equally long slices.
#[inline]
pub(crate) fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x.iter()) {
        *yi += alpha * *xi;
    }
}
