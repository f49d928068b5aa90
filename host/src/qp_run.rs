//! Running the core QP solver on host-side records: the capacity used by `teleop qp` and
//! the tests, a large-stack runner, and one timed solve.

use crate::qp_format::QpRecord;
use std::time::Instant;
use teleop_core::qp::{QpSolver, Settings, Status, WorkingSet};

/// Variable capacity of the host solver: fits the MPC (about 60–100 variables) and every
/// Maros–Meszaros problem with n ≤ 143.
pub const HOST_QP_N: usize = 144;
/// Row capacity of the host solver.
pub const HOST_QP_M: usize = 320;
/// The solver instantiation `teleop qp` uses.
pub type HostQpSolver = QpSolver<HOST_QP_N, HOST_QP_M>;
/// A working set of the host solver.
pub type HostWorkingSet = WorkingSet<HOST_QP_N>;

/// Stack size for threads that hold a host solver (its construction may pass through the
/// stack in unoptimized builds).
pub const SOLVER_STACK_BYTES: usize = 64 << 20;

/// Runs `f` on a new thread with [`SOLVER_STACK_BYTES`] of stack and returns its result
/// (panics in `f` are propagated).
pub fn with_large_stack<R: Send + 'static>(f: impl FnOnce() -> R + Send + 'static) -> R {
    let handle = std::thread::Builder::new()
        .name("qp".into())
        .stack_size(SOLVER_STACK_BYTES)
        .spawn(f)
        .expect("cannot spawn the solver thread");
    match handle.join() {
        Ok(r) => r,
        Err(panic) => std::panic::resume_unwind(panic),
    }
}

/// A heap-allocated host solver. Call it on a thread from [`with_large_stack`].
pub fn boxed_solver() -> Box<HostQpSolver> {
    Box::new(HostQpSolver::new())
}

/// How a `teleop qp` solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveStatus {
    /// The solver ran, and ended so.
    Solved(Status),
    /// The problem exceeds the solver's capacity: it was not solved.
    TooLarge,
}

impl SolveStatus {
    /// The name in `teleop qp`'s output: the solver status's (`optimal`,
    /// `iteration_limit`, `infeasible`, `numerical_failure`), or `too_large`.
    pub fn as_str(self) -> &'static str {
        match self {
            SolveStatus::Solved(status) => status.as_str(),
            SolveStatus::TooLarge => "too_large",
        }
    }
}

impl core::fmt::Display for SolveStatus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What one `teleop qp` solve reports.
#[derive(Clone, Debug)]
pub struct SolveOutcome {
    /// How the solve ended.
    pub status: SolveStatus,
    /// The solution (or last iterate); empty when too large.
    pub x: Vec<f64>,
    /// Working-set changes of the (last) solve.
    pub iterations: u32,
    /// Minimum over the repeats of the solve time (µs), setup for the new H and A included.
    pub solve_us: f64,
    /// ½xᵀHx + gᵀx at x.
    pub objective: f64,
}

/// Loads `rec` into `solver` and solves it `repeat` times (at least once), warm-started
/// from `warm` if given; the fastest solve's time is reported. Problems beyond the
/// capacity are reported as `too_large`. On return `solver` holds the last solve.
///
/// With `reuse` (`spare` a solver to keep a copy in), `rec` has the H and A of the problem
/// `solver` solved last, and every repeat keeps that solve's factorization and active set
/// ([`QpSolver::keep_factorization`], [`QpSolver::keep_active_set`]), starting from the
/// state the last solve left (copied before the first repeat, outside the timing).
pub fn solve_record<const N: usize, const M: usize>(
    solver: &mut QpSolver<N, M>,
    rec: &QpRecord,
    settings: &Settings,
    warm: Option<&WorkingSet<N>>,
    repeat: usize,
    reuse: Option<&mut QpSolver<N, M>>,
) -> SolveOutcome {
    if let Some(spare) = reuse {
        return solve_reusing(solver, spare, rec, settings, warm, repeat);
    }
    if rec.load_into(solver.problem_mut()).is_err() {
        return SolveOutcome::too_large();
    }
    let mut best = f64::INFINITY;
    let mut status = Status::Unsolved;
    for _ in 0..repeat.max(1) {
        // Each repeat validates the problem again, as the first solve of a new one does.
        let _ = solver.problem_mut();
        let start = Instant::now();
        status = solver.solve(settings, warm);
        best = best.min(start.elapsed().as_secs_f64() * 1e6);
    }
    outcome(solver, status, best)
}

/// [`solve_record`] with `reuse`.
fn solve_reusing<const N: usize, const M: usize>(
    solver: &mut QpSolver<N, M>,
    spare: &mut QpSolver<N, M>,
    rec: &QpRecord,
    settings: &Settings,
    warm: Option<&WorkingSet<N>>,
    repeat: usize,
) -> SolveOutcome {
    spare.clone_from(solver);
    let mut best = f64::INFINITY;
    let mut status = Status::Unsolved;
    for _ in 0..repeat.max(1) {
        solver.clone_from(spare);
        // The same A: the same sparsity as the last scan.
        if rec.load_into(solver.problem_mut_same_pattern()).is_err() {
            return SolveOutcome::too_large();
        }
        let start = Instant::now();
        // Told, not found: the caller compared the matrices.
        solver.keep_factorization();
        solver.keep_active_set(|_| true);
        status = solver.solve(settings, warm);
        best = best.min(start.elapsed().as_secs_f64() * 1e6);
    }
    outcome(solver, status, best)
}

/// What `solver` ended with after a solve of status `status`, the fastest taking `best` µs.
fn outcome<const N: usize, const M: usize>(
    solver: &QpSolver<N, M>,
    status: Status,
    best: f64,
) -> SolveOutcome {
    SolveOutcome {
        status: SolveStatus::Solved(status),
        x: solver.x().to_vec(),
        iterations: solver.iterations(),
        solve_us: best,
        objective: solver.objective(),
    }
}

impl SolveOutcome {
    /// The outcome of a problem beyond the capacity.
    fn too_large() -> SolveOutcome {
        SolveOutcome {
            status: SolveStatus::TooLarge,
            x: Vec::new(),
            iterations: 0,
            solve_us: 0.0,
            objective: f64::NAN,
        }
    }
}
