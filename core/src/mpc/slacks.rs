//! Which soft-constraint slacks a QP carries, and where they sit among its variables.
//!
//! The horizon has two slacks per node (slack s: node s / 2, the joint rows' for even s,
//! the Cartesian rows' for odd s). In the default layout slack s is variable 6N + s; a QP
//! that carries only a set of them has the inputs first and then the set's slacks in
//! increasing order, the others fixed at zero and left out.

use super::config::{MAX_HORIZON, SLACKS_PER_NODE};
use crate::qp::{ActiveConstraint, WorkingSet};

const _: () = assert!(SLACKS_PER_NODE * MAX_HORIZON <= 32, "a SlackSet is 32 bits");

/// A set of the horizon's slacks (bit s: slack s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct SlackSet(u32);

impl SlackSet {
    /// No slack: the hard QP.
    pub const NONE: SlackSet = SlackSet(0);

    /// Slacks 0..count.
    pub fn all(count: usize) -> Self {
        SlackSet(if count >= 32 {
            u32::MAX
        } else {
            (1u32 << count) - 1
        })
    }

    /// Slack s alone.
    pub fn one(s: usize) -> Self {
        SlackSet(1 << s)
    }

    /// Both sets' slacks.
    pub fn union(self, other: SlackSet) -> Self {
        SlackSet(self.0 | other.0)
    }

    /// This set's slacks that are not in `other`.
    pub fn without(self, other: SlackSet) -> Self {
        SlackSet(self.0 & !other.0)
    }

    /// Whether slack s is in the set.
    pub fn contains(self, s: usize) -> bool {
        s < 32 && self.0 & (1 << s) != 0
    }

    /// True for the hard QP's set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Number of slacks in the set.
    pub fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    /// Where slack s sits after the inputs in this layout (its rank in the set), if it is
    /// in the set.
    pub fn column(self, s: usize) -> Option<usize> {
        self.contains(s)
            .then(|| (self.0 & ((1u32 << s) - 1)).count_ones() as usize)
    }

    /// The slack in column c after the inputs in this layout.
    fn slack_at(self, c: usize) -> Option<usize> {
        let mut bits = self.0;
        for _ in 0..c {
            bits &= bits.checked_sub(1)?;
        }
        (bits != 0).then(|| bits.trailing_zeros() as usize)
    }

    /// `ws` (default layout, `nu` inputs) in this layout: bounds of slacks outside the set
    /// are left out.
    pub fn laid_out<const N: usize>(self, ws: &WorkingSet<N>, nu: usize) -> WorkingSet<N> {
        self.remap(ws, nu, |s| self.column(s))
    }

    /// `ws` (this layout, `nu` inputs) in the default layout.
    pub fn in_default_layout<const N: usize>(self, ws: &WorkingSet<N>, nu: usize) -> WorkingSet<N> {
        self.remap(ws, nu, |c| self.slack_at(c))
    }

    /// `ws` with every bound of a variable past the inputs moved by `slack` (None: left
    /// out); rows and input bounds unchanged.
    fn remap<const N: usize>(
        self,
        ws: &WorkingSet<N>,
        nu: usize,
        slack: impl Fn(usize) -> Option<usize>,
    ) -> WorkingSet<N> {
        let moved = |j: u16| {
            let j = j as usize;
            if j < nu {
                Some(j as u16)
            } else {
                slack(j - nu).map(|s| (nu + s) as u16)
            }
        };
        let mut out = WorkingSet::new();
        for &c in ws.as_slice() {
            let c = match c {
                ActiveConstraint::LowerBound(j) => moved(j).map(ActiveConstraint::LowerBound),
                ActiveConstraint::UpperBound(j) => moved(j).map(ActiveConstraint::UpperBound),
                row => Some(row),
            };
            if let Some(c) = c {
                out.push(c);
            }
        }
        out
    }
}

/// A QP row's slack: which one (see the module docs) and its coefficient in the row (+1
/// on a row bounded below, −1 on one bounded above, so that the slack relaxes it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RowSlack {
    /// The slack's index.
    pub slack: u8,
    /// Its coefficient.
    pub coefficient: f64,
}

impl RowSlack {
    /// Placeholder of a row not yet written.
    pub const NONE: RowSlack = RowSlack {
        slack: 0,
        coefficient: 0.0,
    };

    /// Slack `slack` (an index of the module docs) with `coefficient` in its row.
    pub fn new(slack: usize, coefficient: f64) -> Self {
        RowSlack {
            slack: slack as u8,
            coefficient,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_ranks_the_set_and_round_trips_working_sets() {
        let set = SlackSet::one(3)
            .union(SlackSet::one(7))
            .union(SlackSet::one(8));
        assert_eq!(set.len(), 3);
        assert_eq!(set.column(3), Some(0));
        assert_eq!(set.column(7), Some(1));
        assert_eq!(set.column(8), Some(2));
        assert_eq!(set.column(4), None);
        assert_eq!(set.slack_at(1), Some(7));
        assert_eq!(set.slack_at(3), None);
        assert_eq!(SlackSet::all(20).len(), 20);
        assert_eq!(set.without(SlackSet::one(7)).len(), 2);
        assert!(!set.without(SlackSet::one(7)).contains(7));
        assert_eq!(SlackSet::all(20).column(19), Some(19));

        let nu = 60;
        let mut ws = WorkingSet::<80>::new();
        for c in [
            ActiveConstraint::UpperBound(5),
            ActiveConstraint::LowerRow(40),
            ActiveConstraint::LowerBound(60 + 7),
            ActiveConstraint::LowerBound(60 + 4),
            ActiveConstraint::UpperRow(2),
        ] {
            ws.push(c);
        }
        let laid = set.laid_out(&ws, nu);
        assert_eq!(
            laid.as_slice(),
            &[
                ActiveConstraint::UpperBound(5),
                ActiveConstraint::LowerRow(40),
                ActiveConstraint::LowerBound(61),
                ActiveConstraint::UpperRow(2),
            ]
        );
        let back = set.in_default_layout(&laid, nu);
        let mut expected = WorkingSet::<80>::new();
        for &c in ws.as_slice() {
            if c != ActiveConstraint::LowerBound(64) {
                expected.push(c);
            }
        }
        assert_eq!(back, expected);
        assert!(SlackSet::NONE.laid_out(&ws, nu).len() == 3);
    }
}
