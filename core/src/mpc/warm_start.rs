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
    /// input bounds are not inherited: inheriting them as well lowered one recorded
    /// motion's lowest test point by 2 mm (bend: 0.1484 → 0.1464 m) for no fewer
    /// instructions.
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

#[cfg(test)]
mod tests {
    extern crate std;
    use super::super::{Mpc, MpcConfig, NUM_JOINTS, SLACKS_PER_NODE};
    use crate::qp::{ActiveConstraint, WorkingSet};
    use std::boxed::Box;

    /// Row `offset` of node index `node` (0-based) in the QP's row order.
    fn row(cfg: &MpcConfig, node: usize, offset: usize) -> u16 {
        (node * cfg.rows_per_node() + offset) as u16
    }

    #[test]
    fn shift_moves_every_entry_a_node_back_and_the_last_node_inherits_rows() {
        // The controller is large: build it on a thread with room for it.
        std::thread::Builder::new()
            .stack_size(16 << 20)
            .spawn(|| {
                let cfg = MpcConfig::paper();
                let n = cfg.horizon;
                let rows = cfg.rows_per_node();
                let mut mpc = Box::new(Mpc::new(cfg.clone()).unwrap());
                let check_row = (rows * n + 1) as u16;
                let slack0 = (NUM_JOINTS * n) as u16;
                let entries = [
                    ActiveConstraint::LowerRow(row(&cfg, 0, 3)), // leaves with node 1
                    ActiveConstraint::UpperRow(row(&cfg, 4, 2)),
                    ActiveConstraint::LowerRow(row(&cfg, n - 1, 18)), // → node N−1, inherited
                    ActiveConstraint::UpperRow(row(&cfg, n - 1, 0)),  // → node N−1, inherited
                    ActiveConstraint::LowerRow(row(&cfg, n - 2, 5)),  // → node N−2 only
                    ActiveConstraint::LowerRow(check_row), // inside the first interval: stays
                    ActiveConstraint::UpperBound(2),       // an input of node 1: leaves
                    ActiveConstraint::LowerBound((NUM_JOINTS * (n - 1) + 4) as u16),
                    ActiveConstraint::LowerBound(slack0 + SLACKS_PER_NODE as u16 + 1),
                ];
                let mut ws = WorkingSet::new();
                for c in entries {
                    assert!(ws.push(c));
                }
                mpc.working_set = ws;
                mpc.shift();
                let expected = [
                    ActiveConstraint::UpperRow(row(&cfg, 3, 2)),
                    ActiveConstraint::LowerRow(row(&cfg, n - 2, 18)),
                    ActiveConstraint::UpperRow(row(&cfg, n - 2, 0)),
                    ActiveConstraint::LowerRow(row(&cfg, n - 3, 5)),
                    ActiveConstraint::LowerRow(check_row),
                    ActiveConstraint::LowerBound((NUM_JOINTS * (n - 2) + 4) as u16),
                    ActiveConstraint::LowerBound(slack0 + 1),
                    ActiveConstraint::LowerRow(row(&cfg, n - 1, 18)),
                    ActiveConstraint::UpperRow(row(&cfg, n - 1, 0)),
                ];
                assert_eq!(mpc.working_set.as_slice(), &expected[..]);
            })
            .unwrap()
            .join()
            .unwrap();
    }
}
