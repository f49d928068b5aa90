//! Which constraints hold with equality: the solver's result and its warm start.

/// One side of one constraint of the QP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ActiveConstraint {
    /// `x[j] = lb[j]`.
    LowerBound(u16),
    /// `x[j] = ub[j]`.
    UpperBound(u16),
    /// `(A x)[i] = lb_a[i]`.
    LowerRow(u16),
    /// `(A x)[i] = ub_a[i]`.
    UpperRow(u16),
}

/// A set of at most `N` active constraints (the linearly independent ones holding with
/// equality at a solution). Returned by the solver; pass it back to warm-start the next
/// QP of a sequence (the next SQP step or the next MPC sample).
///
/// Two sets are equal when they list the same constraints in the same order (storage past
/// the length is not compared).
#[derive(Clone)]
pub struct WorkingSet<const N: usize> {
    items: [ActiveConstraint; N],
    len: usize,
}

impl<const N: usize> WorkingSet<N> {
    /// The empty set (a cold start).
    pub const fn new() -> Self {
        Self {
            items: [ActiveConstraint::LowerBound(0); N],
            len: 0,
        }
    }

    /// Number of active constraints.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no constraint is active.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Removes every constraint.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds a constraint; returns false (and adds nothing) when the set is full.
    pub fn push(&mut self, c: ActiveConstraint) -> bool {
        if self.len == N {
            return false;
        }
        self.items[self.len] = c;
        self.len += 1;
        true
    }

    /// The active constraints, in the order the solver added them.
    pub fn as_slice(&self) -> &[ActiveConstraint] {
        &self.items[..self.len]
    }
}

impl<const N: usize> PartialEq for WorkingSet<N> {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl<const N: usize> Eq for WorkingSet<N> {}

impl<const N: usize> core::fmt::Debug for WorkingSet<N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl<const N: usize> Default for WorkingSet<N> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equality_ignores_storage_past_the_length() {
        let mut a = WorkingSet::<4>::new();
        a.push(ActiveConstraint::UpperRow(2));
        a.push(ActiveConstraint::LowerBound(1));
        a.clear();
        a.push(ActiveConstraint::UpperRow(2));
        let mut b = WorkingSet::<4>::new();
        b.push(ActiveConstraint::UpperRow(2));
        assert_eq!(a, b);
        b.push(ActiveConstraint::LowerRow(0));
        assert_ne!(a, b);
    }
}
