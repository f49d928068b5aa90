//! Tolerances and limits of the QP solver.

/// How hard and how long the solver works. The defaults suit well-scaled MPC problems and
/// the Maros–Meszaros problems that fit the capacity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Hard cap on working-set changes (constraint additions and removals) per solve.
    pub max_iterations: u32,
    /// A constraint counts as violated when its violation, measured on the row scaled to
    /// unit Euclidean norm, exceeds `primal_tolerance · (1 + |bound|/‖row‖)` (a variable
    /// bound: `primal_tolerance · (1 + |bound|)`).
    pub primal_tolerance: f64,
    /// A constraint is linearly dependent on the active ones when the part of its normal
    /// outside their span (in the metric of H⁻¹) is below this fraction of the whole.
    pub dependency_tolerance: f64,
    /// Multipliers of a warm-start working set more negative than
    /// `−dual_tolerance · (1 + largest |multiplier|)` are dropped before iterating.
    pub dual_tolerance: f64,
    /// A warm-started solve that finds the problem infeasible solves it again from a cold
    /// start before saying so, within the same iteration cap: a working set from another
    /// problem can steer an ill-conditioned one into a false verdict (seen on the
    /// Maros–Meszaros QPCBOEI2 warm-started from QPCBLEND). Off, the warm verdict stands: for
    /// a caller that falls back to a relaxed problem on infeasibility anyway.
    pub confirm_infeasibility: bool,
}

impl Settings {
    /// The default settings (also [`Default::default`]).
    pub const DEFAULT: Settings = Settings {
        max_iterations: 5000,
        primal_tolerance: 1e-10,
        dependency_tolerance: 1e-11,
        dual_tolerance: 1e-12,
        confirm_infeasibility: true,
    };

    /// True when every tolerance is a finite, non-negative number: a solve refuses other
    /// settings (with `NumericalFailure`), since a NaN tolerance would make every
    /// comparison false and every constraint look satisfied.
    pub fn is_valid(&self) -> bool {
        [
            self.primal_tolerance,
            self.dependency_tolerance,
            self.dual_tolerance,
        ]
        .iter()
        .all(|t| t.is_finite() && *t >= 0.0)
    }
}

impl Default for Settings {
    fn default() -> Self {
        Self::DEFAULT
    }
}
