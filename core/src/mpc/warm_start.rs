//! The warm start of a sample: the previous plan and working set, shifted by a node.

use super::{Mpc, NUM_JOINTS, QP_VARIABLES, SLACKS_PER_NODE};
use crate::qp::{ActiveConstraint, WorkingSet};

impl Mpc {
    /// Drops the first node of the plan and of the working set after a sample has been
    /// applied, so the next sample starts from the remainder (the last input repeats; the
    /// working set as [`shifted_working_set`] says).
    pub(super) fn shift(&mut self) {
        let n = self.config.horizon;
        self.plan.copy_within(1..n, 0);
        self.slacks
            .copy_within(SLACKS_PER_NODE..SLACKS_PER_NODE * n, 0);
        self.working_set = shifted_working_set(&self.working_set, n, self.config.rows_per_node());
    }

    /// The working set a sample's first QP starts from when the previous sample's last QP
    /// ended with `ws` (this configuration's horizon and rows): each entry a node earlier,
    /// the new last node inheriting the rows of the one before it, as every sample's warm
    /// start does. For tools that compare a warm start with where a QP ended.
    pub fn shifted_working_set(&self, ws: &WorkingSet<QP_VARIABLES>) -> WorkingSet<QP_VARIABLES> {
        shifted_working_set(ws, self.config.horizon, self.config.rows_per_node())
    }
}

/// The working set `ws` of a horizon of `n` nodes with `rows` QP rows each, moved a node
/// back: every entry of node k goes to node k − 1 and those of the first node leave; the
/// checks inside the first interval keep their rows (the new first interval is the old
/// second one, so the same obstacles are the likely active ones).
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
fn shifted_working_set(
    ws: &WorkingSet<QP_VARIABLES>,
    n: usize,
    rows: usize,
) -> WorkingSet<QP_VARIABLES> {
    let node_rows = rows * n;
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
    for c in ws.as_slice() {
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
        for i in 0..shifted.len() {
            let copy = match shifted.as_slice()[i] {
                ActiveConstraint::LowerRow(r) => next(r).map(ActiveConstraint::LowerRow),
                ActiveConstraint::UpperRow(r) => next(r).map(ActiveConstraint::UpperRow),
                _ => None,
            };
            if let Some(copy) = copy {
                shifted.push(copy);
            }
        }
    }
    shifted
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
    use super::super::{MpcConfig, NUM_JOINTS, SLACKS_PER_NODE};
    use super::shifted_working_set;
    use crate::qp::{ActiveConstraint, WorkingSet};

    #[test]
    fn shift_moves_every_entry_a_node_back_and_the_last_node_inherits_rows() {
        let cfg = MpcConfig::paper();
        let n = cfg.horizon;
        let rows = cfg.rows_per_node();
        // Row `offset` of node index `node` (0-based) in the QP's row order.
        let row = |node: usize, offset: usize| (node * rows + offset) as u16;
        let check_row = (rows * n + 1) as u16;
        let slack0 = (NUM_JOINTS * n) as u16;
        let entries = [
            ActiveConstraint::LowerRow(row(0, 3)), // leaves with node 1
            ActiveConstraint::UpperRow(row(4, 2)),
            ActiveConstraint::LowerRow(row(n - 1, 18)), // → node N−1, inherited
            ActiveConstraint::UpperRow(row(n - 1, 0)),  // → node N−1, inherited
            ActiveConstraint::LowerRow(row(n - 2, 5)),  // → node N−2 only
            ActiveConstraint::LowerRow(check_row),      // inside the first interval: stays
            ActiveConstraint::UpperBound(2),            // an input of node 1: leaves
            ActiveConstraint::LowerBound((NUM_JOINTS * (n - 1) + 4) as u16),
            ActiveConstraint::LowerBound(slack0 + SLACKS_PER_NODE as u16 + 1),
        ];
        let mut ws = WorkingSet::new();
        for c in entries {
            assert!(ws.push(c));
        }
        let expected = [
            ActiveConstraint::UpperRow(row(3, 2)),
            ActiveConstraint::LowerRow(row(n - 2, 18)),
            ActiveConstraint::UpperRow(row(n - 2, 0)),
            ActiveConstraint::LowerRow(row(n - 3, 5)),
            ActiveConstraint::LowerRow(check_row),
            ActiveConstraint::LowerBound((NUM_JOINTS * (n - 2) + 4) as u16),
            ActiveConstraint::LowerBound(slack0 + 1),
            ActiveConstraint::LowerRow(row(n - 1, 18)),
            ActiveConstraint::UpperRow(row(n - 1, 0)),
        ];
        assert_eq!(shifted_working_set(&ws, n, rows).as_slice(), &expected[..]);
    }
}
