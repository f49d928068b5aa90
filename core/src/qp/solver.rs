//! The dual active-set iteration (Goldfarb–Idnani) on the factor of `factor.rs`.

use super::factor::Factor;
use super::problem::{axpy, dot, DimensionError, QpProblem};
use super::row_support::RowSupport;
use super::row_values::{DenseRows, RowValues};
use super::settings::Settings;
use super::solution::Status;
use super::working_set::{ActiveConstraint, WorkingSet};

/// Per-constraint state: not in the working set.
pub(super) const INACTIVE: i8 = 0;
/// Per-constraint state: active at its lower side.
const AT_LOWER: i8 = 1;
/// Per-constraint state: active at its upper side.
const AT_UPPER: i8 = -1;

/// True if the feasibility scan looks at a row of norm `norm` and sides `lo`, `hi` (the
/// rows listed in `scan_rows`): a nonzero row with a finite side.
#[inline]
fn scanned(norm: f64, lo: f64, hi: f64) -> bool {
    norm > 0.0 && !(lo == f64::NEG_INFINITY && hi == f64::INFINITY)
}

/// Makes constraint `c`, violated by `violation` (scaled) on a side with bound `b`, the
/// `best` candidate to enter if the violation is beyond the tolerance `tol` (relative to
/// the bound) and larger than the best one's.
#[inline(always)]
fn consider(
    best: &mut Option<(ActiveConstraint, f64)>,
    c: ActiveConstraint,
    violation: f64,
    b: f64,
    tol: f64,
) {
    if violation > tol * (1.0 + libm::fabs(b)) && best.is_none_or(|(_, v)| violation > v) {
        *best = Some((c, violation));
    }
}

/// True if an all-zero row (value 0) violates its bounds `lo ≤ 0 ≤ hi` beyond the primal
/// tolerance.
fn zero_row_violated(lo: f64, hi: f64, settings: &Settings) -> bool {
    let tol = settings.primal_tolerance;
    lo > tol * (1.0 + libm::fabs(lo)) || hi < -tol * (1.0 + libm::fabs(hi))
}

/// The step directions of one step towards a violated constraint p, as far as the step
/// lengths need them (the directions themselves are in the solver's `rdir` and `w`).
struct StepDirections {
    /// ‖w‖², the squared norm of p's transformed normal outside the active span: how far
    /// a unit step moves p's value.
    n2: f64,
    /// p lies in the span of the active normals: no primal step (only the dual one).
    dependent: bool,
}

impl StepDirections {
    /// The full step length t2, the primal step that makes p hold (`slack` = nᵀx − b of p,
    /// negative while violated); infinite when p is dependent.
    #[inline]
    fn full_step_length(&self, slack: f64) -> f64 {
        if self.dependent {
            f64::INFINITY
        } else {
            -slack / self.n2
        }
    }
}

/// A dense, strictly convex QP solver with capacity `N` variables and `M` rows.
///
/// Owns the problem storage (fill it through [`QpSolver::problem_mut`]), the factorization
/// and the solution. See the [module documentation](super) for the method and an example.
#[derive(Clone)]
pub struct QpSolver<const N: usize, const M: usize> {
    pub(super) problem: QpProblem<N, M>,
    pub(super) factor: Factor<N>,
    /// Euclidean norm of each row of A (0 for an all-zero row, which is never selected).
    pub(super) row_norm: [f64; M],
    /// Where each row of A can be nonzero.
    pub(super) row_support: [RowSupport; M],
    /// The settings the problem in storage was last validated with (row norms and
    /// supports are then current); `None` after any change to the problem.
    validated_with: Option<Settings>,
    /// The row supports of the last full scan of A, over `pattern_dims` (n, m); reused
    /// when the caller promises the same sparsity ([`QpSolver::problem_mut_same_pattern`]).
    pattern: [RowSupport; M],
    pattern_dims: Option<(usize, usize)>,
    /// The caller promised that A keeps the sparsity of `pattern`.
    pattern_kept: bool,
    /// The caller promised that H's dense block is the one the factor holds (see
    /// [`QpSolver::keep_factorization`]); consumed by the next solve.
    factorization_kept: bool,
    /// The caller promised that the active constraints left in the factor keep their
    /// normals (see [`QpSolver::keep_active_set`]); consumed by the next solve.
    active_kept: bool,
    pub(super) row_state: [i8; M],
    /// Screening of the feasibility scan: the path length `travelled` up to which each row
    /// is known to hold (its scaled distance from its nearer side when last evaluated, plus
    /// `travelled` then). A row's value moves by at most ‖Δx‖ per unit of its norm, so a
    /// row is not evaluated again before x has travelled that far.
    row_clear_until: [f64; M],
    /// The rows the feasibility scan looks at (nonzero, with a finite side), in order;
    /// the first `scan_len` entries. Set with the row norms.
    scan_rows: [u16; M],
    scan_len: usize,
    /// Length of the path x has moved along in this solve (Euclidean).
    travelled: f64,
    /// x or the multipliers moved by a step since they were last computed from the
    /// working set.
    stepped: bool,
    pub(super) bound_state: [i8; N],
    /// Active constraints in factor order, with their multipliers (of the scaled normal).
    pub(super) active: [ActiveConstraint; N],
    pub(super) u: [f64; N],
    pub(super) x: [f64; N],
    /// A candidate's part outside the active span, then the primal step direction.
    w: [f64; N],
    /// The dual step direction; also the right-hand sides of the active constraints.
    pub(super) rdir: [f64; N],
    pub(super) lambda_bounds: [f64; N],
    pub(super) lambda_rows: [f64; M],
    working_set: WorkingSet<N>,
    status: Status,
    pub(super) iterations: u32,
    /// Cholesky factorizations of H's dense block in the last solve.
    factorizations: u32,
    /// Constraints the last solve tried to place in its working set without a step:
    /// equalities and warm-set entries (see [`QpSolver::installs`]).
    installs: u32,
}

impl<const N: usize, const M: usize> QpSolver<N, M> {
    /// A solver with an empty problem. The value is large for big capacities (about
    /// 8·(4N² + MN) bytes): on a small stack create it once in a static or on the heap and
    /// call [`QpSolver::reset`] to clear it in place. Capacities beyond 65535 variables or
    /// rows do not compile (indices are 16-bit).
    pub const fn new() -> Self {
        // Variables and rows are named by u16 indices in the working set and the scans.
        const { assert!(N <= u16::MAX as usize && M <= u16::MAX as usize) };
        Self {
            problem: QpProblem::new(),
            factor: Factor::new(),
            row_norm: [0.0; M],
            row_support: [RowSupport::EMPTY; M],
            validated_with: None,
            pattern: [RowSupport::EMPTY; M],
            pattern_dims: None,
            pattern_kept: false,
            factorization_kept: false,
            active_kept: false,
            row_state: [INACTIVE; M],
            row_clear_until: [f64::NEG_INFINITY; M],
            scan_rows: [0; M],
            scan_len: 0,
            travelled: 0.0,
            stepped: false,
            bound_state: [INACTIVE; N],
            active: [ActiveConstraint::LowerBound(0); N],
            u: [0.0; N],
            x: [0.0; N],
            w: [0.0; N],
            rdir: [0.0; N],
            lambda_bounds: [0.0; N],
            lambda_rows: [0.0; M],
            working_set: WorkingSet::new(),
            status: Status::Unsolved,
            iterations: 0,
            factorizations: 0,
            installs: 0,
        }
    }

    /// Restores the state of [`QpSolver::new`] in place, without a large temporary.
    pub fn reset(&mut self) {
        self.problem.reset();
        self.factor.q = 0;
        self.factor.n = 0;
        self.row_norm.fill(0.0);
        self.row_support.fill(RowSupport::EMPTY);
        self.validated_with = None;
        self.scan_len = 0;
        self.pattern_dims = None;
        self.pattern_kept = false;
        self.factorization_kept = false;
        self.active_kept = false;
        self.factor.forget();
        self.row_state.fill(INACTIVE);
        self.bound_state.fill(INACTIVE);
        self.x.fill(0.0);
        self.lambda_bounds.fill(0.0);
        self.lambda_rows.fill(0.0);
        self.working_set.clear();
        self.status = Status::Unsolved;
        self.iterations = 0;
    }

    /// The problem to solve next (read access).
    pub fn problem(&self) -> &QpProblem<N, M> {
        &self.problem
    }

    /// The problem storage: write H, g, A and the bounds here in place, and set the sizes
    /// with [`QpSolver::set_dims`] (or [`QpProblem::set_dims`]). Every solve refactorizes
    /// (unless told otherwise by [`QpSolver::keep_factorization`]), so anything may change
    /// between solves.
    pub fn problem_mut(&mut self) -> &mut QpProblem<N, M> {
        self.status = Status::Unsolved;
        self.validated_with = None;
        self.pattern_kept = false;
        self.factorization_kept = false;
        self.active_kept = false;
        &mut self.problem
    }

    /// Promises that the next solve's H equals, on the dense block of the last
    /// factorization, the H factorized then, and is diagonal beyond it (the problem may
    /// have gained or lost trailing variables of H's diagonal tail, such as slacks); g,
    /// A and the bounds may have changed freely. The next solve then keeps the Cholesky
    /// factor of that block instead of computing it again: the QPs of an SQP that holds
    /// its Hessian over several steps, or one QP solved again with more slack variables.
    /// Returns false, and promises nothing, when there is no factorization to keep (none
    /// yet, the last one failed, or the problem now has fewer variables than its dense
    /// block). Call it after the last change to the problem: the next solve consumes it,
    /// and [`QpSolver::problem_mut`] or [`QpSolver::problem_mut_same_pattern`] withdraws
    /// it. Builds with debug assertions check the promise.
    pub fn keep_factorization(&mut self) -> bool {
        self.factorization_kept = self
            .factor
            .dense_block()
            .is_some_and(|d| d <= self.problem.n());
        self.factorization_kept
    }

    /// The part of √(vᵀH⁻¹v) outside the span of the active constraints of the last
    /// solve: with ṽ = U⁻¹v (H = UUᵀ the current factorization) and Ñ the active
    /// constraints' transformed normals, ‖ṽ − Ñ(ÑᵀÑ)⁻¹Ñᵀṽ‖. It is how far, in the metric of
    /// H, the minimizer on the final working set moves when the linear cost g moves by v
    /// (the multipliers take up the rest). `None` when there is no valid factorization or
    /// `v` is shorter than n.
    pub fn inverse_hessian_norm_off_active(&mut self, v: &[f64]) -> Option<f64> {
        let n = self.factor.n;
        self.factor.dense_block()?;
        if v.len() < n {
            return None;
        }
        self.factor.load_vector(v);
        let (_, off) = self.factor.split(&mut self.rdir, &mut self.w);
        Some(crate::math::sqrt(off))
    }

    /// After [`QpSolver::keep_factorization`], for a problem of as many variables as the last
    /// one: promises that every active constraint c of the last solve for which
    /// `unchanged(c)` holds has the same normal as then (the same row of A, or a bound; its
    /// bound values may differ). Those stay in the factorization, the others leave it now,
    /// and the next solve starts from them as they are, bringing in the entries of its warm
    /// set that are not among them as usual: the Hessian's factor, the kept constraints'
    /// transformed normals and their triangle R all carry over, as for an SQP whose
    /// Hessian and joint-limit rows stay put while its obstacle rows move. Returns false,
    /// and promises nothing, without a kept factorization or when the size changed. Call it
    /// after the last change to the problem; the next solve consumes it.
    pub fn keep_active_set(&mut self, unchanged: impl Fn(ActiveConstraint) -> bool) -> bool {
        if !self.factorization_kept || self.factor.n != self.problem.n() {
            return false;
        }
        for k in (0..self.factor.q).rev() {
            if !unchanged(self.active[k]) {
                self.drop_active(k);
            }
        }
        self.active_kept = true;
        true
    }

    /// [`QpSolver::problem_mut`] for data with the sparsity of the problem scanned last:
    /// every row of A stays zero wherever it was zero then (H, g, the bounds and the
    /// nonzero values may change freely, and the problem may shrink). The next solve then
    /// reuses the row supports instead of scanning A for them: an SQP whose constraint
    /// rows keep their structure from one linearization to the next. Builds with debug
    /// assertions check the promise.
    pub fn problem_mut_same_pattern(&mut self) -> &mut QpProblem<N, M> {
        self.status = Status::Unsolved;
        self.validated_with = None;
        self.factorization_kept = false;
        self.active_kept = false;
        self.pattern_kept = self.pattern_dims.is_some();
        &mut self.problem
    }

    /// Scans the leading m×n block of A now in storage for the row sparsity that
    /// [`QpSolver::problem_mut_same_pattern`] promises to keep. To promise a structure
    /// rather than the zeros of one problem's values, fill A with a nonzero wherever a row
    /// can ever be nonzero and scan that.
    pub fn scan_row_pattern(&mut self) {
        let (n, m) = (self.problem.n(), self.problem.m());
        for i in 0..m {
            self.pattern[i] = RowSupport::of(&self.problem.a[i][..n]);
        }
        self.pattern_dims = Some((n, m));
        self.validated_with = None;
    }

    /// Sets the number of variables and rows of the next problem.
    ///
    /// Dropping trailing variables (or rows) of a validated problem keeps its validation:
    /// the row supports are cut to the remaining columns and the norms recomputed, so a
    /// problem solved first on a leading subset of its variables is scanned once.
    pub fn set_dims(&mut self, n: usize, m: usize) -> Result<(), DimensionError> {
        self.status = Status::Unsolved;
        let shrinking = n <= self.problem.n() && m <= self.problem.m();
        self.problem.set_dims(n, m)?;
        match self.validated_with {
            Some(settings) if shrinking => {
                if self.cut_rows_to(n, &settings).is_err() {
                    self.validated_with = None;
                }
            }
            _ => self.validated_with = None,
        }
        Ok(())
    }

    /// Cuts the row supports to the first `n` columns and recomputes the norms (and the
    /// check of rows left empty) of the first m rows.
    fn cut_rows_to(&mut self, n: usize, settings: &Settings) -> Result<(), Status> {
        let mut scan_len = 0;
        for i in 0..self.problem.m() {
            let s = &mut self.row_support[i];
            *s = s.cut_to(n);
            let row = &self.problem.a[i];
            let norm = crate::math::sqrt(s.dot(row, row));
            let (lo, hi) = (self.problem.lb_a[i], self.problem.ub_a[i]);
            if norm == 0.0 && zero_row_violated(lo, hi, settings) {
                return Err(Status::Infeasible);
            }
            self.row_norm[i] = norm;
            if scanned(norm, lo, hi) {
                self.scan_rows[scan_len] = i as u16;
                scan_len += 1;
            }
        }
        self.scan_len = scan_len;
        Ok(())
    }

    /// Outcome of the last solve.
    pub fn status(&self) -> Status {
        self.status
    }

    /// Working-set changes (constraint additions and removals) of the last solve.
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// Cholesky factorizations of H the last solve computed: 0 when it kept the factor
    /// ([`QpSolver::keep_factorization`]), 2 when it confirmed an infeasible warm start
    /// cold. With [`QpSolver::installs`] and [`QpSolver::iterations`], what a caller
    /// needs to account for a solve's work: a factorization costs about n³/6
    /// multiply-adds.
    pub fn factorizations(&self) -> u32 {
        self.factorizations
    }

    /// Constraints the last solve tried to place in its working set before its first
    /// step: the equalities and the usable entries of its warm set (a hot start's kept
    /// constraints are not placed again; a linearly dependent entry is tried and left
    /// out). Each costs the transform of its normal and its column of R.
    pub fn installs(&self) -> u32 {
        self.installs
    }

    /// The last iterate (length n): the solution when the status is `Optimal`.
    pub fn x(&self) -> &[f64] {
        &self.x[..self.problem.n()]
    }

    /// Multipliers of the variable bounds (length n): positive at an active lower bound,
    /// negative at an active upper bound, zero when inactive.
    pub fn lambda_bounds(&self) -> &[f64] {
        &self.lambda_bounds[..self.problem.n()]
    }

    /// Multipliers of the rows of A (length m), same sign convention as the bounds.
    pub fn lambda_rows(&self) -> &[f64] {
        &self.lambda_rows[..self.problem.m()]
    }

    /// The active constraints at the last iterate; pass a copy to the next solve to warm
    /// start it.
    pub fn working_set(&self) -> &WorkingSet<N> {
        &self.working_set
    }

    /// ½xᵀHx + gᵀx at the last iterate.
    pub fn objective(&self) -> f64 {
        self.problem.objective(&self.x)
    }

    /// Solves the problem in storage. `warm` is a working set to start from (typically the
    /// previous solve's); entries that do not fit this problem (out of range, absent bound,
    /// linearly dependent) are skipped, so any set is safe to pass (an infeasibility found
    /// from it is confirmed from a cold start, see [`Settings::confirm_infeasibility`]).
    pub fn solve(&mut self, settings: &Settings, warm: Option<&WorkingSet<N>>) -> Status {
        self.solve_with_rows(settings, warm, &mut DenseRows)
    }

    /// [`QpSolver::solve`], with the rows' values and norms taken from `rows` (see
    /// [`RowValues`]) wherever it has them.
    pub fn solve_with_rows<R: RowValues>(
        &mut self,
        settings: &Settings,
        warm: Option<&WorkingSet<N>>,
        rows: &mut R,
    ) -> Status {
        self.iterations = 0;
        self.factorizations = 0;
        self.installs = 0;
        self.status = self.run(settings, warm, rows);
        let warm_started = warm.is_some_and(|ws| !ws.is_empty());
        if self.status == Status::Infeasible && warm_started && settings.confirm_infeasibility {
            // Counted on from the warm attempt's changes: the cap bounds both.
            self.status = self.run(settings, None, rows);
        }
        self.extract();
        self.status
    }

    /// One solve of the problem in storage: the start, then the dual iteration.
    fn run<R: RowValues>(
        &mut self,
        settings: &Settings,
        warm: Option<&WorkingSet<N>>,
        rows: &mut R,
    ) -> Status {
        if let Err(status) = self.set_up(settings, rows) {
            return status;
        }
        let hot = self.factor.q > 0;
        self.add_equalities(settings);
        if let Some(ws) = warm.filter(|ws| !ws.is_empty()) {
            // A hot start has its working set already: the minimizer on the equalities
            // alone is no shortcut there.
            if !hot && self.equality_minimizer_is_optimal(settings, rows) {
                return Status::Optimal;
            }
            self.install_warm_set(ws, settings);
        }
        if let Err(status) = self.drop_wrong_sign_multipliers(settings) {
            return status;
        }
        // The start: the minimizer on the working set, every multiplier of the right sign.
        self.solve_working_set();
        if !self.x[..self.problem.n()].iter().all(|v| v.is_finite()) {
            return Status::NumericalFailure;
        }
        self.dual_iteration(settings, rows)
    }

    /// Checks the problem, factorizes H and empties the working set, with x at zero; on
    /// failure, the status to end with.
    fn set_up<R: RowValues>(&mut self, settings: &Settings, rows: &R) -> Result<(), Status> {
        let n = self.problem.n();
        let m = self.problem.m();
        let kept = core::mem::take(&mut self.factorization_kept);
        let hot = core::mem::take(&mut self.active_kept) && kept;
        if !hot {
            self.factor.q = 0;
        }
        self.x[..n].fill(0.0);
        self.travelled = 0.0;
        self.row_clear_until[..m].fill(f64::NEG_INFINITY);
        if let Err(status) = self.validate(settings, rows) {
            self.factor.n = n;
            return Err(status);
        }
        let factorized = if hot {
            self.factor.keep_everything(&self.problem.h, n);
            Ok(())
        } else if kept {
            self.factor.keep_dense_block(&self.problem.h, n)
        } else {
            self.factorizations += 1;
            self.factor.factorize(&self.problem.h, n)
        };
        if factorized.is_err() {
            self.factor.n = n;
            return Err(Status::NumericalFailure);
        }
        self.factor.set_gradient(&self.problem.g);
        self.bound_state[..n].fill(INACTIVE);
        self.row_state[..m].fill(INACTIVE);
        for k in 0..self.factor.q {
            self.set_state(self.active[k], true);
        }
        Ok(())
    }

    /// Adds the equality constraints to the working set.
    fn add_equalities(&mut self, settings: &Settings) {
        // Equalities first: they stay in the working set for good.
        // (A hot start may have them in already.)
        for j in 0..self.problem.n() {
            if self.problem.lb[j] == self.problem.ub[j] && self.bound_state[j] == INACTIVE {
                self.force_add(ActiveConstraint::LowerBound(j as u16), settings);
            }
        }
        for i in 0..self.problem.m() {
            let inactive = self.row_state[i] == INACTIVE;
            if self.problem.lb_a[i] == self.problem.ub_a[i] && self.row_norm[i] > 0.0 && inactive {
                self.force_add(ActiveConstraint::LowerRow(i as u16), settings);
            }
        }
    }

    /// The dual iteration of Goldfarb and Idnani from a dual-feasible start: while a
    /// constraint is violated, bring the most violated one in. Every constraint added or
    /// dropped counts against the iteration cap.
    fn dual_iteration<R: RowValues>(&mut self, settings: &Settings, rows: &mut R) -> Status {
        loop {
            // Step 1: pick the most violated constraint; none left: x is optimal.
            let Some((p, violation)) = self.most_violated(settings, false, rows) else {
                // Recompute x and u from the final working set: removes the drift of the
                // step updates.
                if self.stepped {
                    self.solve_working_set();
                }
                return Status::Optimal;
            };
            if self.iterations >= settings.max_iterations {
                return Status::IterationLimit;
            }
            // Step 2: bring it in.
            if let Err(status) = self.bring_in(p, violation, settings) {
                return status;
            }
        }
    }

    /// Goldfarb and Idnani's step 2 for the violated constraint p (`violation` its scaled
    /// violation): ends with p active, or with the status the solve ends with.
    fn bring_in(
        &mut self,
        p: ActiveConstraint,
        violation: f64,
        settings: &Settings,
    ) -> Result<(), Status> {
        // Bring constraint p in: move x and the multipliers along the dual step
        // until p holds, removing blocking active constraints on the way.
        self.transform(p);
        let mut slack = -violation; // nᵀx − b of p (negative while violated)
        let mut u_p = 0.0;
        loop {
            // (a) The step directions.
            let dir = self.step_directions(settings);
            // (b) The step lengths: partial (until an active multiplier reaches zero) and
            // full (until p holds).
            let (t1, block) = self.partial_step_length();
            let t2 = dir.full_step_length(slack);
            if block.is_none() && dir.dependent {
                // p is a combination of the active normals with the wrong signs.
                return Err(Status::Infeasible);
            }
            if !(t1.is_finite() || t2.is_finite()) {
                return Err(Status::NumericalFailure);
            }
            // (c) The step, the shorter of the two.
            let t = t1.min(t2);
            self.take_step(t, &dir, &mut slack);
            u_p += t;
            self.iterations += 1;
            if t2 <= t1 {
                // Full step: p holds, and enters.
                self.add_active(p, u_p, dir.n2);
                return Ok(());
            }
            // Partial step: a blocking constraint leaves; keep going for p.
            if let Some(k) = block {
                self.drop_active(k);
            }
            if self.iterations >= settings.max_iterations {
                return Err(Status::IterationLimit);
            }
        }
    }

    /// Splits the loaded candidate p's transformed normal into its part in the active
    /// span (the dual step direction, into `rdir`) and the rest (`w`, which
    /// `take_step` turns into the primal step direction).
    #[inline]
    fn step_directions(&mut self, settings: &Settings) -> StepDirections {
        let dep2 = settings.dependency_tolerance * settings.dependency_tolerance;
        let (r2, n2) = self.factor.split(&mut self.rdir, &mut self.w);
        // With n active normals the span is everything: whatever rounding leaves of w is
        // noise (and the storage holds no more than n).
        let dependent = self.factor.q >= self.problem.n() || n2 <= dep2 * (r2 + n2);
        StepDirections { n2, dependent }
    }

    /// The partial step length t1, the longest dual step that keeps every active
    /// inequality's multiplier non-negative (infinite when none decreases), with the
    /// active constraint that blocks it.
    #[inline]
    fn partial_step_length(&self) -> (f64, Option<usize>) {
        let mut t1 = f64::INFINITY;
        let mut block = None;
        for k in 0..self.factor.q {
            if self.rdir[k] > 0.0 && !self.is_equality(self.active[k]) {
                let t = self.u[k] / self.rdir[k];
                if t < t1 {
                    t1 = t;
                    block = Some(k);
                }
            }
        }
        (t1.max(0.0), block)
    }

    /// Moves x (when p is independent of the active constraints) and the multipliers by
    /// the step of length t, updating p's `slack`.
    #[inline]
    fn take_step(&mut self, t: f64, dir: &StepDirections, slack: &mut f64) {
        let n = self.problem.n();
        if !dir.dependent && t > 0.0 {
            // The primal step direction U⁻ᵀw = H⁻¹ times p's normal projected off the
            // active ones (G–I's J₂J₂ᵀn).
            self.factor.solve_ut(&mut self.w[..n]);
            axpy(t, &self.w[..n], &mut self.x[..n]);
            self.stepped = true;
            self.travelled += t * crate::math::sqrt(dot(&self.w[..n], &self.w[..n]));
            *slack += t * dir.n2;
        }
        for k in 0..self.factor.q {
            self.u[k] -= t * self.rdir[k];
        }
        self.stepped |= t != 0.0;
    }

    /// Makes p, just brought to hold with multiplier `u_p`, active constraint q (`n2` from
    /// its step directions).
    #[inline]
    fn add_active(&mut self, p: ActiveConstraint, u_p: f64, n2: f64) {
        let q = self.factor.q;
        self.factor.add(&self.rdir, n2);
        self.active[q] = p;
        self.u[q] = u_p;
        self.set_state(p, true);
    }

    /// Checks sizes and data; computes the row norms and supports. Done once per problem
    /// (and settings): a certified bound and the solve that follows share it.
    pub(super) fn validate<R: RowValues>(
        &mut self,
        settings: &Settings,
        rows: &R,
    ) -> Result<(), Status> {
        if self.validated_with == Some(*settings) {
            return Ok(());
        }
        if !settings.is_valid() {
            return Err(Status::NumericalFailure);
        }
        self.check(settings, rows)?;
        self.validated_with = Some(*settings);
        Ok(())
    }

    /// The checks and row data of [`QpSolver::validate`].
    fn check<R: RowValues>(&mut self, settings: &Settings, rows: &R) -> Result<(), Status> {
        let n = self.problem.n();
        let m = self.problem.m();
        let structured = rows.variables() == n;
        let p = &self.problem;
        for j in 0..n {
            let (lo, hi) = (p.lb[j], p.ub[j]);
            if lo.is_nan() || hi.is_nan() || !p.g[j].is_finite() {
                return Err(Status::NumericalFailure);
            }
            if lo > hi || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
                return Err(Status::Infeasible);
            }
        }
        let reuse =
            self.pattern_kept && self.pattern_dims.is_some_and(|(pn, pm)| n <= pn && m <= pm);
        if !reuse {
            self.pattern_dims = None;
        }
        let mut scan_len = 0;
        for i in 0..m {
            let (lo, hi) = (p.lb_a[i], p.ub_a[i]);
            let row = &p.a[i][..n];
            let support = if reuse {
                let kept = self.pattern[i].cut_to(n);
                debug_assert!(kept.covers(row), "row {i} left its promised sparsity");
                kept
            } else {
                let scanned = RowSupport::of(row);
                self.pattern[i] = scanned;
                scanned
            };
            self.row_support[i] = support;
            let norm = crate::math::sqrt(match rows.norm_squared(i) {
                Some(squared) if structured => squared,
                _ => support.dot(row, row),
            });
            if lo.is_nan() || hi.is_nan() || !norm.is_finite() {
                return Err(Status::NumericalFailure);
            }
            if lo > hi || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
                return Err(Status::Infeasible);
            }
            if norm == 0.0 && zero_row_violated(lo, hi, settings) {
                return Err(Status::Infeasible);
            }
            self.row_norm[i] = norm;
            if scanned(norm, lo, hi) {
                self.scan_rows[scan_len] = i as u16;
                scan_len += 1;
            }
        }
        self.scan_len = scan_len;
        if !reuse {
            self.pattern_dims = Some((n, m));
        }
        Ok(())
    }

    /// Adds `c` to the working set without a step (equalities, warm start); skipped when
    /// linearly dependent on the active ones.
    pub(super) fn force_add(&mut self, c: ActiveConstraint, settings: &Settings) {
        if self.factor.q >= self.problem.n() {
            return;
        }
        self.transform(c);
        self.installs += 1;
        let q = self.factor.q;
        if !self
            .factor
            .add_if_independent(settings.dependency_tolerance)
        {
            return;
        }
        self.active[q] = c;
        self.u[q] = 0.0;
        self.set_state(c, true);
    }

    /// Removes the active constraint at position k.
    pub(super) fn drop_active(&mut self, k: usize) {
        let c = self.active[k];
        self.factor.remove(k);
        let q = self.factor.q;
        for j in k..q {
            self.active[j] = self.active[j + 1];
            self.u[j] = self.u[j + 1];
        }
        self.set_state(c, false);
    }

    /// x and the multipliers u of the equality-constrained QP on the working set.
    pub(super) fn solve_working_set(&mut self) {
        self.load_active_rhs();
        let n = self.problem.n();
        self.stepped = false;
        let before = self.x;
        self.factor
            .solve_equality(&self.rdir, &mut self.x, &mut self.u);
        let moved: f64 = self.x[..n]
            .iter()
            .zip(&before[..n])
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        self.travelled += crate::math::sqrt(moved);
    }

    /// `rdir[..q]` ← the right-hand sides b_k of the active constraints.
    pub(super) fn load_active_rhs(&mut self) {
        for k in 0..self.factor.q {
            self.rdir[k] = self.rhs(self.active[k]);
        }
    }

    /// Loads the candidate U⁻¹n_c into the factor, n_c the (unit-norm) normal of c
    /// oriented so that c reads n_cᵀx ≥ b_c.
    fn transform(&mut self, c: ActiveConstraint) {
        match c {
            ActiveConstraint::LowerBound(j) => self.factor.load_bound(j as usize, 1.0),
            ActiveConstraint::UpperBound(j) => self.factor.load_bound(j as usize, -1.0),
            ActiveConstraint::LowerRow(i) | ActiveConstraint::UpperRow(i) => {
                let i = i as usize;
                let mut scale = 1.0 / self.row_norm[i];
                if matches!(c, ActiveConstraint::UpperRow(_)) {
                    scale = -scale;
                }
                self.factor
                    .load_row(&self.problem.a[i], &self.row_support[i].ranges(), scale);
            }
        }
    }

    /// b_c of c in the scaled, oriented form n_cᵀx ≥ b_c.
    fn rhs(&self, c: ActiveConstraint) -> f64 {
        let p = &self.problem;
        match c {
            ActiveConstraint::LowerBound(j) => p.lb[j as usize],
            ActiveConstraint::UpperBound(j) => -p.ub[j as usize],
            ActiveConstraint::LowerRow(i) => p.lb_a[i as usize] / self.row_norm[i as usize],
            ActiveConstraint::UpperRow(i) => -p.ub_a[i as usize] / self.row_norm[i as usize],
        }
    }

    pub(super) fn is_equality(&self, c: ActiveConstraint) -> bool {
        let p = &self.problem;
        match c {
            ActiveConstraint::LowerBound(j) | ActiveConstraint::UpperBound(j) => {
                p.lb[j as usize] == p.ub[j as usize]
            }
            ActiveConstraint::LowerRow(i) | ActiveConstraint::UpperRow(i) => {
                p.lb_a[i as usize] == p.ub_a[i as usize]
            }
        }
    }

    fn set_state(&mut self, c: ActiveConstraint, on: bool) {
        match c {
            ActiveConstraint::LowerBound(j) => {
                self.bound_state[j as usize] = if on { AT_LOWER } else { INACTIVE }
            }
            ActiveConstraint::UpperBound(j) => {
                self.bound_state[j as usize] = if on { AT_UPPER } else { INACTIVE }
            }
            ActiveConstraint::LowerRow(i) => {
                self.row_state[i as usize] = if on { AT_LOWER } else { INACTIVE }
            }
            ActiveConstraint::UpperRow(i) => {
                self.row_state[i as usize] = if on { AT_UPPER } else { INACTIVE }
            }
        }
    }

    /// The inactive constraint with the largest scaled violation beyond the tolerance,
    /// with that violation; with `any`, the first one found.
    pub(super) fn most_violated<R: RowValues>(
        &mut self,
        settings: &Settings,
        any: bool,
        rows: &mut R,
    ) -> Option<(ActiveConstraint, f64)> {
        let n = self.problem.n();
        let structured = rows.variables() == n;
        let p = &self.problem;
        let tol = settings.primal_tolerance;
        let mut best: Option<(ActiveConstraint, f64)> = None;
        for j in 0..n {
            if self.bound_state[j] != INACTIVE {
                continue;
            }
            let xj = self.x[j];
            let (c, violation, b) = if xj < p.lb[j] {
                (
                    ActiveConstraint::LowerBound(j as u16),
                    p.lb[j] - xj,
                    p.lb[j],
                )
            } else if xj > p.ub[j] {
                (
                    ActiveConstraint::UpperBound(j as u16),
                    xj - p.ub[j],
                    p.ub[j],
                )
            } else {
                continue;
            };
            consider(&mut best, c, violation, b, tol);
            if any && best.is_some() {
                return best;
            }
        }
        if structured {
            rows.prepare(&self.x[..n]);
            self.scan_rows_for::<true, R>(settings, any, best, rows)
        } else {
            self.scan_rows_for::<false, R>(settings, any, best, rows)
        }
    }

    /// The row part of [`QpSolver::most_violated`], each row's value `A·x` from `rows`
    /// (prepared at x) when `STRUCTURED`, else multiplied out: returns `best` or the most
    /// violated row beyond the tolerance that beats it, and notes each evaluated row's
    /// clearance; with `any`, stops at the first violated one.
    #[inline(always)]
    fn scan_rows_for<const STRUCTURED: bool, R: RowValues>(
        &mut self,
        settings: &Settings,
        any: bool,
        mut best: Option<(ActiveConstraint, f64)>,
        rows: &R,
    ) -> Option<(ActiveConstraint, f64)> {
        let n = self.problem.n();
        let tol = settings.primal_tolerance;
        let travelled = self.travelled;
        for k in 0..self.scan_len {
            let i = self.scan_rows[k] as usize;
            if self.row_state[i] != INACTIVE || self.row_clear_until[i] > travelled {
                continue;
            }
            let p = &self.problem;
            let dense = || self.row_support[i].dot(&p.a[i], &self.x[..n]);
            let v = if STRUCTURED {
                let v = rows.value(i);
                debug_assert!(
                    v.is_none_or(|v| {
                        let x = &self.x[..n];
                        let size = self.row_norm[i] * crate::math::sqrt(dot(x, x));
                        libm::fabs(v - dense()) <= 1e-9 * (1.0 + size)
                    }),
                    "row {i}: its value through `RowValues` differs from the dense row's"
                );
                v.unwrap_or_else(dense)
            } else {
                dense()
            };
            let (lo, hi) = (p.lb_a[i], p.ub_a[i]);
            let norm = self.row_norm[i];
            self.row_clear_until[i] = travelled + (v - lo).min(hi - v) / norm;
            let (c, violation, b) = if v < lo {
                (
                    ActiveConstraint::LowerRow(i as u16),
                    (lo - v) / norm,
                    lo / norm,
                )
            } else if v > hi {
                (
                    ActiveConstraint::UpperRow(i as u16),
                    (v - hi) / norm,
                    hi / norm,
                )
            } else {
                continue;
            };
            consider(&mut best, c, violation, b, tol);
            if any && best.is_some() {
                return best;
            }
        }
        best
    }

    /// Fills the multipliers and the working set from the internal state.
    fn extract(&mut self) {
        let n = self.problem.n();
        let m = self.problem.m();
        self.lambda_bounds[..n].fill(0.0);
        self.lambda_rows[..m].fill(0.0);
        self.working_set.clear();
        for k in 0..self.factor.q {
            let c = self.active[k];
            let u = self.u[k];
            match c {
                ActiveConstraint::LowerBound(j) => self.lambda_bounds[j as usize] = u,
                ActiveConstraint::UpperBound(j) => self.lambda_bounds[j as usize] = -u,
                ActiveConstraint::LowerRow(i) => {
                    self.lambda_rows[i as usize] = u / self.row_norm[i as usize]
                }
                ActiveConstraint::UpperRow(i) => {
                    self.lambda_rows[i as usize] = -u / self.row_norm[i as usize]
                }
            }
            self.working_set.push(c);
        }
    }
}

impl<const N: usize, const M: usize> Default for QpSolver<N, M> {
    fn default() -> Self {
        Self::new()
    }
}
