//! The warm start of the dual iteration (see the [module documentation](super)): the
//! minimizer under the equalities alone returned at once when it is feasible, otherwise
//! the given working set installed without steps and made dual feasible.

use super::row_values::RowValues;
use super::settings::Settings;
use super::solution::Status;
use super::solver::{QpSolver, INACTIVE};
use super::working_set::{ActiveConstraint, WorkingSet};

impl<const N: usize, const M: usize> QpSolver<N, M> {
    /// True if the minimizer under the equalities alone (the working set so far) is
    /// finite and feasible, and so the solution.
    pub(super) fn equality_minimizer_is_optimal<R: RowValues>(
        &mut self,
        settings: &Settings,
        rows: &mut R,
    ) -> bool {
        // If the equality-constrained minimizer is already feasible it is the
        // solution: installing the warm set would only cost removals.
        self.solve_working_set();
        self.x[..self.problem.n()].iter().all(|v| v.is_finite())
            && self.most_violated(settings, true, rows).is_none()
    }

    /// True if `c`, an entry of a warm working set, fits this problem: in range, not
    /// active yet, on a side that exists, not an equality (those are in already) and not
    /// an all-zero row.
    fn warm_entry_usable(&self, c: ActiveConstraint) -> bool {
        let n = self.problem.n();
        let m = self.problem.m();
        let p = &self.problem;
        match c {
            ActiveConstraint::LowerBound(j) | ActiveConstraint::UpperBound(j) => {
                let j = j as usize;
                j < n
                    && self.bound_state[j] == INACTIVE
                    && p.lb[j] != p.ub[j]
                    && match c {
                        ActiveConstraint::LowerBound(_) => p.lb[j].is_finite(),
                        _ => p.ub[j].is_finite(),
                    }
            }
            ActiveConstraint::LowerRow(i) | ActiveConstraint::UpperRow(i) => {
                let i = i as usize;
                i < m
                    && self.row_state[i] == INACTIVE
                    && self.row_norm[i] > 0.0
                    && p.lb_a[i] != p.ub_a[i]
                    && match c {
                        ActiveConstraint::LowerRow(_) => p.lb_a[i].is_finite(),
                        _ => p.ub_a[i].is_finite(),
                    }
            }
        }
    }

    /// Installs the usable entries of a warm working set, in its order.
    pub(super) fn install_warm_set(&mut self, ws: &WorkingSet<N>, settings: &Settings) {
        for &c in ws.as_slice() {
            if self.factor.q >= self.problem.n() {
                return;
            }
            if self.warm_entry_usable(c) {
                self.force_add(c, settings);
            }
        }
    }

    /// Makes the start dual feasible: drops the active inequalities whose multipliers have
    /// the wrong sign (a cold start has none: only equalities, which never leave). Leaves
    /// x to the caller; at the iteration cap, solves it on the working set reached and
    /// returns the status to end with.
    pub(super) fn drop_wrong_sign_multipliers(
        &mut self,
        settings: &Settings,
    ) -> Result<(), Status> {
        // A warm start may carry constraints whose multipliers now have the wrong sign:
        // drop them (most negative first) until the start is dual feasible. Until then
        // only the multipliers are computed (O(q²) each); x once at the end.
        self.load_active_rhs();
        self.factor.multipliers(&self.rdir, &mut self.u);
        loop {
            let q = self.factor.q;
            let umax = self.u[..q]
                .iter()
                .fold(0.0f64, |a, &b| a.max(libm::fabs(b)));
            let mut worst = None;
            let mut worst_u = -settings.dual_tolerance * (1.0 + umax);
            for k in 0..q {
                if !self.is_equality(self.active[k]) && self.u[k] < worst_u {
                    worst_u = self.u[k];
                    worst = Some(k);
                }
            }
            let Some(k) = worst else { return Ok(()) };
            if self.iterations >= settings.max_iterations {
                self.solve_working_set();
                return Err(Status::IterationLimit);
            }
            self.drop_active(k);
            self.iterations += 1;
            self.load_active_rhs();
            self.factor.multipliers(&self.rdir, &mut self.u);
        }
    }
}
