//! What a sample's QP work costs against its budget ([`MpcConfig::qp_budget`]): a cost
//! model of the QP solver in tenths of the budget's unit, one working-set change of the
//! hard QP.
//!
//! A solve costs its changes, and before the first of them a set-up: a fixed part (the
//! checks of the rows, the gradient's transform, the first feasibility scan over every
//! row), the Cholesky factorization of H unless it is kept, and the transform and column
//! of R of every constraint it installs from its warm set. The weights are the parts'
//! instruction counts relative to a change's (measured in bench/README.md, "Measurements
//! behind the defaults"), so a sample's counted work follows its time also where it spends
//! more on set-up than on changes, as the case study does, whose QPs change their working
//! set about once a solve.
//!
//! [`MpcConfig::qp_budget`]: super::MpcConfig::qp_budget

use crate::qp::QpSolver;

/// Tenths in a unit of the budget.
pub(super) const PER_UNIT: u32 = 10;
/// A working-set change of the hard QP: the unit.
const HARD_CHANGE: u32 = 10;
/// A working-set change of a QP with slacks: 1.5 units. The QP with every slack carries
/// about twice the active constraints (their bounds among them): over the recorded
/// motions it cost 1.6–2.3 times a hard QP per solve and 1.0–1.4 times per change (CPU
/// time, least squares over 36 runs), about 1.5 times per change with its share of the
/// solve. A QP with only some slacks costs less, so the budget stays a bound on time.
const SOFT_CHANGE: u32 = 15;
/// The fixed part of a solve's set-up: one unit.
const SOLVE: u32 = 10;
/// A Cholesky factorization of H's dense block (the inputs): four units.
const FACTORIZATION: u32 = 40;
/// One constraint installed from a warm set: a fifth of a unit.
const INSTALL: u32 = 2;

/// A QP's work, in tenths of a unit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub(super) struct Work(pub(super) u32);

impl Work {
    /// No work.
    pub(super) const NONE: Work = Work(0);

    /// A sample's budget of `units` (0: unlimited).
    pub(super) fn budget(units: u32) -> Work {
        match units {
            0 => Work(u32::MAX),
            u => Work(u.saturating_mul(PER_UNIT)),
        }
    }

    /// One working-set change of a QP with (`soft`) or without slacks.
    pub(super) fn change(soft: bool) -> Work {
        Work(if soft { SOFT_CHANGE } else { HARD_CHANGE })
    }

    /// The most a solve's set-up can cost: with a factorization of H unless it is
    /// `kept`, and `installs` constraints placed from its warm set at most.
    pub(super) fn set_up_at_most(kept: bool, installs: usize) -> Work {
        let installs = u32::try_from(installs).unwrap_or(u32::MAX);
        Work::set_up(u32::from(!kept), installs)
    }

    /// What the solve just done by `solver` cost, a QP with (`soft`) or without slacks.
    pub(super) fn of_solve<const N: usize, const M: usize>(
        solver: &QpSolver<N, M>,
        soft: bool,
    ) -> Work {
        let changes = Work(Work::change(soft).0.saturating_mul(solver.iterations()));
        Work::set_up(solver.factorizations(), solver.installs()).plus(changes)
    }

    /// A solve's set-up with `factorizations` of H and `installs` constraints installed.
    fn set_up(factorizations: u32, installs: u32) -> Work {
        Work(
            SOLVE
                .saturating_add(FACTORIZATION.saturating_mul(factorizations))
                .saturating_add(INSTALL.saturating_mul(installs)),
        )
    }

    /// The sum of two works.
    pub(super) fn plus(self, other: Work) -> Work {
        Work(self.0.saturating_add(other.0))
    }

    /// What is left of `self` after `spent` (none when it is all spent).
    pub(super) fn less(self, spent: Work) -> Work {
        Work(self.0.saturating_sub(spent.0))
    }

    /// How many working-set changes (of a QP with or without slacks) fit in `self`.
    pub(super) fn changes(self, soft: bool) -> u32 {
        self.0 / Work::change(soft).0
    }

    /// In whole units of the budget, rounded up.
    pub(super) fn units(self) -> u32 {
        self.0.div_ceil(PER_UNIT)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_up_bound_covers_a_cold_solve_and_budgets_round_up() {
        assert_eq!(Work::budget(0), Work(u32::MAX));
        assert_eq!(Work::budget(3).changes(false), 3);
        assert_eq!(Work::budget(3).changes(true), 2);
        assert_eq!(Work(21).units(), 3);
        assert_eq!(Work::budget(2).less(Work(25)), Work::NONE);
        assert!(Work::set_up_at_most(false, 5) > Work::set_up_at_most(true, 5));
        assert_eq!(
            Work::set_up_at_most(false, 10),
            Work(SOLVE + FACTORIZATION + 10 * INSTALL)
        );
    }
}
