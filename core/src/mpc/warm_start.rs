//! The warm start of a sample: the previous plan and working set, shifted by a node.

use super::{Mpc, NUM_JOINTS, QP_VARIABLES, SLACKS_PER_NODE};
use crate::qp::{ActiveConstraint, WorkingSet};

impl Mpc {
    /// Drops the first node of the plan and of the working set after a sample has been
    /// applied, so the next sample starts from the remainder (the last input repeats).
    ///
    /// The new last node has no rows of its own in the shifted set. It inherits those of
    /// the node before it: with the last input repeated, a test point held at the table
    /// or a joint at its speed limit there is at it one node later too. Left out, such a
    /// row is the first the QP adds back, and meanwhile the one before it tends to show
    /// a wrong-signed multiplier and leave, only to return: the paper scenario and the
    /// four recorded motions took 8–34 % more working-set changes in all that way. The
    /// input bounds are not inherited: the repeated input is a guess that seldom stays at
    /// its bound, and inheriting them changed the plans for the worse on one motion.
    pub(super) fn shift(&mut self) {
        let n = self.config.horizon;
        self.plan.copy_within(1..n, 0);
        self.slacks
            .copy_within(SLACKS_PER_NODE..SLACKS_PER_NODE * n, 0);
        let rows = self.config.rows_per_node();
        let node_rows = rows * n;
        // A node's row moves to the node before; the first node's rows leave the plan. The
        // checks inside the first interval keep their rows (the new first interval is the
        // old second one, so the same obstacles are the likely active ones).
        let shift_row = |r: u16| {
            let r = r as usize;
            if r >= node_rows {
                Some(r as u16)
            } else {
                r.checked_sub(rows).map(|r| r as u16)
            }
        };
        let slack0 = NUM_JOINTS * n;
        let mut shifted = WorkingSet::new();
        for c in self.working_set.as_slice() {
            let moved = match *c {
                ActiveConstraint::LowerBound(j) => {
                    shift_variable(j, slack0).map(ActiveConstraint::LowerBound)
                }
                ActiveConstraint::UpperBound(j) => {
                    shift_variable(j, slack0).map(ActiveConstraint::UpperBound)
                }
                ActiveConstraint::LowerRow(r) => shift_row(r).map(ActiveConstraint::LowerRow),
                ActiveConstraint::UpperRow(r) => shift_row(r).map(ActiveConstraint::UpperRow),
            };
            if let Some(m) = moved {
                shifted.push(m);
            }
        }
        if n >= 2 {
            let before_last = ((n - 2) * rows) as u16..((n - 1) * rows) as u16;
            let next = |r: u16| before_last.contains(&r).then(|| r + rows as u16);
            let mut inherited = WorkingSet::<QP_VARIABLES>::new();
            for c in shifted.as_slice() {
                let copy = match *c {
                    ActiveConstraint::LowerRow(r) => next(r).map(ActiveConstraint::LowerRow),
                    ActiveConstraint::UpperRow(r) => next(r).map(ActiveConstraint::UpperRow),
                    _ => None,
                };
                if let Some(copy) = copy {
                    inherited.push(copy);
                }
            }
            for c in inherited.as_slice() {
                shifted.push(*c);
            }
        }
        self.working_set = shifted;
    }
}

/// Index of variable `j` after dropping the first node (inputs first, then slacks).
fn shift_variable(j: u16, slack0: usize) -> Option<u16> {
    let j = j as usize;
    let moved = if j < slack0 {
        j.checked_sub(NUM_JOINTS)?
    } else {
        let s = j - slack0;
        slack0 + s.checked_sub(SLACKS_PER_NODE)?
    };
    Some(moved as u16)
}
