//! What a solve reports: status and KKT residuals.

/// Outcome of a solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// No solve yet since the problem was set up.
    Unsolved,
    /// KKT conditions hold within the tolerances.
    Optimal,
    /// The iteration cap was reached: x is the last iterate (optimal for the relaxed problem
    /// of the current working set, possibly violating other constraints).
    IterationLimit,
    /// No x satisfies the constraints (contradictory bounds, or a violated constraint that
    /// no removal of active constraints can fix).
    Infeasible,
    /// H not positive definite, non-finite data, settings that are not valid
    /// ([`Settings::is_valid`](super::Settings::is_valid)) or a breakdown of the
    /// factorization.
    NumericalFailure,
}

impl Status {
    /// The name used in `teleop qp` output (`optimal`, `iteration_limit`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Unsolved => "unsolved",
            Status::Optimal => "optimal",
            Status::IterationLimit => "iteration_limit",
            Status::Infeasible => "infeasible",
            Status::NumericalFailure => "numerical_failure",
        }
    }
}

/// Prints [`Status::as_str`].
impl core::fmt::Display for Status {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Infinity norms of the KKT conditions at the returned point, in the problem's own units
/// (no scaling): with multipliers λ (positive at an active lower bound, negative at an
/// active upper bound),
/// stationarity `H x + g − λ_x − Aᵀ λ_A = 0`, primal feasibility, complementarity
/// `λ · (distance to the bound it acts on) = 0` and the sign of λ.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KktResiduals {
    /// ‖H x + g − λ_x − Aᵀλ_A‖∞.
    pub stationarity: f64,
    /// Largest bound or row violation.
    pub primal: f64,
    /// Largest |λ_i · slack_i| (slack to the side λ_i pushes against).
    pub complementarity: f64,
    /// Largest multiplier of the wrong sign for an inequality.
    pub dual: f64,
}

impl KktResiduals {
    /// The largest of the four residuals.
    pub fn max(&self) -> f64 {
        self.stationarity
            .max(self.primal)
            .max(self.complementarity)
            .max(self.dual)
    }
}
