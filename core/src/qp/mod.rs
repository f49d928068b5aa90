//! The in-house dense QP solver of the MPC: strictly convex, active set, allocation-free.
//!
//! Solves
//!
//! ```text
//! minimize ½ xᵀ H x + gᵀ x   subject to   lb ≤ x ≤ ub,   lb_a ≤ A x ≤ ub_a
//! ```
//!
//! with H symmetric positive definite, dense A, absent bounds as ±∞ and equalities as
//! `lb_a[i] == ub_a[i]` (or `lb[j] == ub[j]`). In the controller x is the condensed MPC
//! decision vector (the 60 joint accelerations of the horizon plus slacks), and the
//! solver runs up to five times per 0.1 s sample, once per SQP step.
//!
//! # Method, and why
//!
//! A **dual active-set method** in the form of Goldfarb and Idnani (1983), as also used
//! by quadprog and (in a different factorization) DAQP:
//!
//! * H is strictly convex here (Gauss–Newton Hessian plus R = 10⁻³ I), so the
//!   unconstrained minimizer −H⁻¹g is a free, dual-feasible starting point: there is no
//!   phase one, unlike a primal method, which needs a feasible start (qpOASES gets one
//!   through its homotopy, at the price of many steps when the data changes a lot).
//! * In MPC, H and A change at every SQP step, so setup cost matters as much as the
//!   iterations. The method needs only a Cholesky factor of H (H = UUᵀ, U upper triangular,
//!   n³/3 flops; no work per row of A). A constraint row is transformed (U⁻¹a) only when it
//!   is selected to enter or re-enters from a warm start, and since U⁻¹ keeps a vector's
//!   trailing zeros, a row over the first k nodes of the horizon costs (6k)²/2 flops and
//!   stays that short. Inactive rows cost one product per iteration over their nonzeros
//!   (found once per problem, or kept from the last problem when the caller promises the
//!   same sparsity). Variable bounds are unit normals: checking one is O(1).
//! * A caller whose H did not change since the last solve says so
//!   ([`QpSolver::keep_factorization`]): the Cholesky factor is kept. One whose rows also
//!   kept their normals says which ([`QpSolver::keep_active_set`]): those active
//!   constraints keep their transformed normals and R, the others leave by Givens rotations,
//!   and the solve starts from what is left (a hot start, as qpOASES and DAQP offer when H
//!   and A stay). The MPC holds a sample's first Hessian over its later SQP steps, whose
//!   bounds and joint rows never change.
//! * The working set is kept in range-space form (`factor.rs`): the transformed normals
//!   Ñ of the active constraints and the triangle R with RᵀR = ÑᵀÑ, i.e. Goldfarb and
//!   Idnani's R with Q₁ = ÑR⁻¹ left implicit. Adding a constraint costs its transform and
//!   O(q·k) products with the active ones; removing one, Givens rotations of R alone. The
//!   step directions come from the explicit split of the candidate into its part in
//!   span(Ñ) and the rest, corrected once, so accuracy does not rest on R alone.
//! * The dual objective increases monotonically, so the method cannot cycle in exact
//!   arithmetic; a linearly dependent violated constraint that no active constraint can
//!   make room for proves infeasibility, so infeasible problems end with a status instead
//!   of looping. A hard iteration cap bounds the time in every case.
//! * Warm start: if the minimizer under the equalities alone is feasible it is returned
//!   at once (a scan of the rows that stops at the first violated one); otherwise the given
//!   working set is installed without steps, x and the multipliers are computed on it, and
//!   members with wrong-sign multipliers are dropped, most negative first, until the start
//!   is dual feasible; the dual iteration then adds whatever is still violated. Started from
//!   the optimal working set of the same problem it finishes with zero iterations.
//! * The feasibility scan of each iteration skips the rows that provably hold: a row whose
//!   distance from its nearer side exceeded, when last evaluated, the length of the path x
//!   has moved along since (rows are unit-normalized, so their values move no faster).
//!
//! Robustness: rows are scaled to unit norm internally (violations and multipliers are
//! compared on scaled rows; reported multipliers are in the caller's units); equalities
//! enter first and never leave; linearly dependent active candidates are detected by the
//! size of their null-space component and never enter the factor; all-zero rows are
//! checked for consistency and otherwise ignored; n = 0 or m = 0 are ordinary problems.
//! Ill-conditioned H (cond ≈ 10⁸) is handled by working in the Cholesky metric.
//!
//! Storage is fixed by the capacity `N` (variables) and `M` (rows): no allocation, no
//! recursion, and the same inputs always give the same floating-point result.
//!
//! **Code.** `solver.rs` holds the solver and its dual iteration, `warm_start.rs` the start
//! from a given working set, `factor.rs` the factorization both work on, and
//! `optimality.rs` the checks of a point against the optimum (KKT residuals, a certified
//! distance bound), which no solve needs. The problem, the settings, the working set and
//! the solution's status have a file each; `row_support.rs` and `row_values.rs` are the
//! rows' sparsity and the values a caller can supply for them.
//!
//! # Example
//!
//! ```
//! use teleop_core::qp::{QpSolver, Settings, Status, WorkingSet};
//!
//! // min ½(x0² + x1²) − x0 − x1  s.t.  x0 + x1 ≤ 1,  0 ≤ x0
//! let mut solver = QpSolver::<4, 8>::new(); // big capacities: build in place, see reset()
//! solver.set_dims(2, 1).unwrap();
//! let p = solver.problem_mut();
//! p.h[0][0] = 1.0;
//! p.h[1][1] = 1.0;
//! p.g[..2].copy_from_slice(&[-1.0, -1.0]);
//! p.a[0][..2].copy_from_slice(&[1.0, 1.0]);
//! p.lb_a[0] = f64::NEG_INFINITY;
//! p.ub_a[0] = 1.0;
//! p.lb[0] = 0.0;
//! assert_eq!(solver.solve(&Settings::default(), None), Status::Optimal);
//! assert!((solver.x()[0] - 0.5).abs() < 1e-12 && (solver.x()[1] - 0.5).abs() < 1e-12);
//! assert!((solver.lambda_rows()[0] + 0.5).abs() < 1e-12); // upper side: negative
//!
//! // Next QP of a sequence: change the data in place, warm start from the last set.
//! let warm: WorkingSet<4> = solver.working_set().clone();
//! solver.problem_mut().g[0] = -1.1;
//! assert_eq!(solver.solve(&Settings::default(), Some(&warm)), Status::Optimal);
//! assert_eq!(solver.iterations(), 0); // same active set: nothing to change
//! assert!(solver.kkt_residuals().max() < 1e-12);
//! ```

// Matrix code indexes several arrays with one loop variable; iterator chains would hide it.
#![allow(clippy::needless_range_loop)]

mod factor;
mod optimality;
mod problem;
mod row_support;
mod row_values;
mod settings;
mod solution;
mod solver;
mod warm_start;
mod working_set;

pub use optimality::DistanceBoundError;
pub use problem::{DimensionError, QpProblem};
pub use row_values::{DenseRows, RowValues};
pub use settings::Settings;
pub use solution::{KktResiduals, Status};
pub use solver::QpSolver;
pub use working_set::{ActiveConstraint, WorkingSet};
