//! The QP attempts of one SQP step: the QP with only the slacks it needs (none at first),
//! again with those its multipliers or its infeasibility call for, until none are missing.

use super::node_rows::RowKind;
use super::slacks::SlackSet;
use super::work::Work;
use super::{Mpc, MpcQpSolver, MAX_HORIZON, NUM_JOINTS, QP_VARIABLES, SLACKS_PER_NODE};
use crate::qp::{ActiveConstraint, Status as QpStatus, WorkingSet};

impl Mpc {
    /// Solves the QP in storage (as [`Mpc::build_qp`] left it) into `qp_step`, its
    /// working set into `working_set` (both in the default layout); returns the status, the
    /// QP iterations spent and the work of the attempts (set-ups and changes, see
    /// [`Work`]).
    ///
    /// With `hard_qp_first`, the QP is solved with only the slacks it needs; every other
    /// slack is fixed at zero, its column dropped. The first attempt of a sample has none
    /// (the inputs alone, the soft rows as hard ones). By exact-penalty duality a solution
    /// with the slacks of a set F is the full soft QP's optimum exactly when every slack s
    /// outside F has a non-negative bound multiplier μ_s = L1 − Σ_r λ_r a_rs (over the rows
    /// sharing it; H does not couple slacks and inputs), i.e. no group's multipliers
    /// outweigh the L1 penalty. The slacks whose μ_s is negative join F and the QP is
    /// solved again, warm; an infeasible attempt brings in the slacks of the rows that
    /// block it (in its final working set or violated by its last iterate; every slack
    /// when that finds none, or when all of them were in already). A sample's later
    /// SQP steps start with the slacks its earlier ones needed. A slack costs a column and,
    /// at zero, an active bound: the full soft QP of 8N variables carries 2N of both, while
    /// a recorded motion's soft QPs end with one or two slacks above zero. All attempts
    /// together spend at most the QP's own iteration cap, and at most `budget` of work
    /// beyond the first attempt's set-up (which the caller makes sure fits, with a change
    /// to spare): an attempt whose set-up and one change no longer fit is not made, and the
    /// last one's iterate is used as at an iteration cap.
    ///
    /// With `held`, H in storage is the one the solver factorized last, and its factor is
    /// kept; attempts after the first keep it anyway (only slack columns change).
    pub(super) fn solve_qp(
        &mut self,
        warm: &WorkingSet<QP_VARIABLES>,
        budget: Work,
        held: bool,
        on_qp: &mut dyn FnMut(&MpcQpSolver),
    ) -> (QpStatus, u32, Work) {
        let n = self.config.horizon;
        let nu = NUM_JOINTS * n;
        let all = SlackSet::all(SLACKS_PER_NODE * n);
        let cap = self.config.qp.max_iterations;
        let mut settings = self.config.qp;
        let mut slacks = if self.config.hard_qp_first {
            self.needed_slacks
        } else {
            all
        };
        let mut start = warm.clone();
        let (mut iterations, mut work) = (0, Work::NONE);
        let mut keep = held;
        let mut first = true;
        loop {
            let soft = !slacks.is_empty();
            // Every slack starts at its bound (entries already present are skipped): free,
            // it would start at −L1/L2, far below it.
            let mut laid = slacks.laid_out(&start, nu);
            for c in 0..slacks.len() {
                laid.push(ActiveConstraint::LowerBound((nu + c) as u16));
            }
            // Attempts after the first keep the factorization (only slack columns change).
            let left = budget
                .less(work)
                .less(Work::set_up_at_most(keep, laid.len()));
            settings.max_iterations = cap.saturating_sub(iterations).min(left.changes(soft));
            if !first && settings.max_iterations == 0 {
                // The slacks this attempt would bring in no longer fit: the last
                // attempt's iterate stands, cut short.
                self.accept_solution(self.solved_slacks, start);
                return (QpStatus::IterationLimit, iterations, work);
            }
            first = false;
            // An attempt without every slack answers infeasibility with more slacks, whose
            // optimum is its own whenever it is feasible: a cold re-solve to confirm the
            // verdict would only cost time.
            settings.confirm_infeasibility &= slacks == all;
            self.lay_out_slacks(slacks);
            if keep && self.solver.keep_factorization() && held && slacks == self.solved_slacks {
                // The same columns as the QP solved last: the joint rows and the bounds
                // keep their normals (only the obstacle and manipulability rows are
                // linearized anew), and so their part of the factorization.
                let rows = &self.row_values;
                self.solver.keep_active_set(|c| match c {
                    ActiveConstraint::LowerRow(r) | ActiveConstraint::UpperRow(r) => {
                        matches!(
                            rows.kind(r as usize),
                            RowKind::Speed { .. } | RowKind::Angle { .. }
                        )
                    }
                    _ => true,
                });
            }
            keep = true;
            let status = self
                .solver
                .solve_with_rows(&settings, Some(&laid), &mut self.row_values);
            on_qp(&self.solver);
            self.solved_slacks = slacks;
            let its = self.solver.iterations();
            iterations += its;
            work = work.plus(Work::of_solve(&self.solver, soft));
            start = slacks.in_default_layout(self.solver.working_set(), nu);
            let more = match status {
                QpStatus::Optimal => self.slacks_wanted(slacks),
                QpStatus::IterationLimit => SlackSet::NONE,
                QpStatus::Infeasible if slacks != all => {
                    let blocking = self.slacks_of_blocking_rows(slacks);
                    if blocking.is_empty() {
                        all
                    } else {
                        blocking
                    }
                }
                _ if slacks != all => all,
                _ => SlackSet::NONE,
            };
            if more.is_empty() {
                self.accept_solution(slacks, start);
                return (status, iterations, work);
            }
            slacks = slacks.union(more);
        }
    }

    /// The most the next SQP step's first QP attempt can cost before its first change,
    /// with one change of the hard QP: a factorization unless the Hessian is `held`, and
    /// every entry of its warm set (the last working set and the slacks' bounds) installed.
    pub(super) fn step_set_up(&self, held: bool) -> Work {
        let installs = self.working_set.len() + self.needed_slacks.len();
        Work::set_up_at_most(held, installs).plus(Work::change(false))
    }

    /// Takes the solution in the solver, of the QP with the slacks of `slacks` and the
    /// final working set `working_set` (in the default layout), as the QP's step.
    fn accept_solution(&mut self, slacks: SlackSet, working_set: WorkingSet<QP_VARIABLES>) {
        let nu = NUM_JOINTS * self.config.horizon;
        self.needed_slacks = slacks;
        self.working_set = working_set;
        let x = self.solver.x();
        self.qp_step[..nu].copy_from_slice(&x[..nu]);
        for s in 0..SLACKS_PER_NODE * self.config.horizon {
            self.qp_step[nu + s] = slacks.column(s).map_or(0.0, |c| x[nu + c]);
        }
    }

    /// Writes the slack columns of A for the layout of `slacks` (the i-th slack of the set
    /// in column 6N + i, each row's coefficient where its own slack sits, zeros elsewhere)
    /// and sets the QP's size to the inputs and those slacks.
    pub(super) fn lay_out_slacks(&mut self, slacks: SlackSet) {
        let nu = NUM_JOINTS * self.config.horizon;
        let m = self.config.qp_rows();
        let k = slacks.len();
        // The rows' structural sparsity covers every slack column (see `fill_qp`); a QP
        // without slacks reads none of them.
        let qp = self.solver.problem_mut_same_pattern();
        if !slacks.is_empty() {
            for (row, entry) in qp.a.iter_mut().zip(&self.row_values.slacks).take(m) {
                row[nu..nu + k].fill(0.0);
                if let Some(c) = slacks.column(entry.slack as usize) {
                    row[nu + c] = entry.coefficient;
                }
            }
        }
        let _ = self.solver.set_dims(nu + k, m);
        self.row_values.lay_out_slacks(slacks, nu);
    }

    /// After an infeasible attempt, the slacks outside `slacks` of the rows that proved it:
    /// those in the final working set, and the one its last iterate violates most (the
    /// row no step could bring in).
    fn slacks_of_blocking_rows(&self, slacks: SlackSet) -> SlackSet {
        let p = self.solver.problem();
        let (n, m) = (p.n(), p.m());
        let x = &self.solver.x()[..n];
        let mut rows = SlackSet::NONE;
        for c in self.solver.working_set().as_slice() {
            if let ActiveConstraint::LowerRow(r) | ActiveConstraint::UpperRow(r) = *c {
                rows = rows.union(SlackSet::one(
                    self.row_values.slacks[r as usize].slack as usize,
                ));
            }
        }
        let mut worst = (0.0, None);
        for r in 0..m {
            let row = &p.a[r][..n];
            let norm = crate::math::sqrt(row.iter().map(|a| a * a).sum());
            if norm == 0.0 {
                continue;
            }
            let value: f64 = row.iter().zip(x).map(|(a, x)| a * x).sum();
            let violation = (p.lb_a[r] - value).max(value - p.ub_a[r]) / norm;
            if violation > worst.0 {
                worst = (violation, Some(r));
            }
        }
        if let (_, Some(r)) = worst {
            rows = rows.union(SlackSet::one(self.row_values.slacks[r].slack as usize));
        }
        rows.without(slacks)
    }

    /// The slacks outside `slacks` whose bound multiplier μ_s = L1 − Σ_r λ_r a_rs, at the
    /// solution in the solver, is negative (see [`Mpc::solve_qp`]).
    fn slacks_wanted(&self, slacks: SlackSet) -> SlackSet {
        let n = self.config.horizon;
        let m = self.config.qp_rows();
        let tolerance = self.config.qp.dual_tolerance * (1.0 + self.config.slack_l1);
        let mut pull = [0.0; SLACKS_PER_NODE * MAX_HORIZON];
        for (&l, entry) in self
            .solver
            .lambda_rows()
            .iter()
            .zip(&self.row_values.slacks)
            .take(m)
        {
            if l != 0.0 {
                pull[entry.slack as usize] += l * entry.coefficient;
            }
        }
        let mut wanted = SlackSet::NONE;
        for (s, p) in pull.iter().enumerate().take(SLACKS_PER_NODE * n) {
            if !slacks.contains(s) && self.config.slack_l1 - p < -tolerance {
                wanted = wanted.union(SlackSet::one(s));
            }
        }
        wanted
    }
}
