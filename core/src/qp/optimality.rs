//! How near a point is to the optimum: the KKT residuals of the last iterate, and a
//! certified bound on the distance of a point to the optimum of the problem in storage.
//! Neither is part of a solve.

use super::problem::{axpy, dot};
use super::row_values::DenseRows;
use super::settings::Settings;
use super::solution::{KktResiduals, Status};
use super::solver::QpSolver;

/// Why [`QpSolver::distance_bound`] certifies no bound.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DistanceBoundError {
    /// `x0` or `lambda_bounds` is shorter than n, or `lambda_rows` shorter than m.
    ShortSlice,
    /// The modulus is not a positive number.
    Modulus,
    /// The problem in storage is refused as a solve would refuse it, with the status the
    /// solve would end with (contradictory bounds, non-finite data, settings not valid).
    Problem(Status),
    /// x₀ violates a variable bound or a row beyond the primal tolerance.
    InfeasiblePoint,
    /// A multiplier acts on a side that does not exist (positive on an absent lower
    /// bound, negative on an absent upper one).
    AbsentSide,
    /// The bound came out infinite or NaN (overflow, or a NaN in x₀ or the multipliers).
    NotFinite,
}

impl core::fmt::Display for DistanceBoundError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            DistanceBoundError::ShortSlice => {
                f.write_str("x0 or a multiplier slice is shorter than the problem")
            }
            DistanceBoundError::Modulus => {
                f.write_str("the strong-convexity modulus must be a positive number")
            }
            DistanceBoundError::Problem(status) => {
                write!(f, "the problem is refused before solving ({status})")
            }
            DistanceBoundError::InfeasiblePoint => {
                f.write_str("x0 violates a bound or a row beyond the primal tolerance")
            }
            DistanceBoundError::AbsentSide => {
                f.write_str("a multiplier acts on a side that does not exist")
            }
            DistanceBoundError::NotFinite => f.write_str("the distance bound is not finite"),
        }
    }
}

impl core::error::Error for DistanceBoundError {}

impl<const N: usize, const M: usize> QpSolver<N, M> {
    /// A bound on the distance ‖x* − x₀‖₂ from the point `x0` (length n) to the optimum
    /// x* of the problem in storage, certified by multipliers `lambda_bounds` (n) and
    /// `lambda_rows` (m) in this solver's sign convention (typically those of a previous,
    /// similar problem, e.g. the last SQP step's QP) and `modulus`, a lower bound on the
    /// smallest eigenvalue of H. With r the Lagrangian gradient at x₀ and C = Σ λᵢ cᵢ(x₀) ≥ 0
    /// the complementarity gap, strong convexity gives ‖x* − x₀‖ ≤ (‖r‖ + √(‖r‖² + 2μC)) / μ.
    /// Fails when x₀ is infeasible (beyond the primal tolerance), a multiplier sits on a
    /// side that does not exist, or a slice is short (see [`DistanceBoundError`]). Costs
    /// one H·x₀ and one pass over A's nonzeros: far less than a solve, so a caller can
    /// skip a solve whose step would be negligible.
    pub fn distance_bound(
        &mut self,
        x0: &[f64],
        lambda_bounds: &[f64],
        lambda_rows: &[f64],
        modulus: f64,
        settings: &Settings,
    ) -> Result<f64, DistanceBoundError> {
        let n = self.problem.n();
        let m = self.problem.m();
        if x0.len() < n || lambda_bounds.len() < n || lambda_rows.len() < m {
            return Err(DistanceBoundError::ShortSlice);
        }
        if modulus.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
            return Err(DistanceBoundError::Modulus);
        }
        // Row norms and supports of the problem now in storage.
        self.validate(settings, &DenseRows)
            .map_err(DistanceBoundError::Problem)?;
        let p = &self.problem;
        let tol = settings.primal_tolerance;
        let mut gap = 0.0;
        // Distance of a value from a side, with the multiplier on it; an error if
        // infeasible.
        let mut side = |value: f64, lo: f64, hi: f64, lambda: f64| {
            if value < lo - tol * (1.0 + libm::fabs(lo))
                || value > hi + tol * (1.0 + libm::fabs(hi))
            {
                return Err(DistanceBoundError::InfeasiblePoint);
            }
            if lambda > 0.0 {
                if !lo.is_finite() {
                    return Err(DistanceBoundError::AbsentSide);
                }
                gap += lambda * (value - lo).max(0.0);
            } else if lambda < 0.0 {
                if !hi.is_finite() {
                    return Err(DistanceBoundError::AbsentSide);
                }
                gap += -lambda * (hi - value).max(0.0);
            }
            Ok(())
        };
        let mut r = [0.0f64; N];
        for j in 0..n {
            side(x0[j], p.lb[j], p.ub[j], lambda_bounds[j])?;
            r[j] = dot(&p.h[j][..n], &x0[..n]) + p.g[j] - lambda_bounds[j];
        }
        for i in 0..m {
            let l = lambda_rows[i];
            side(self.row_times(i, x0), p.lb_a[i], p.ub_a[i], l)?;
            if l != 0.0 {
                for range in self.row_support[i].ranges() {
                    axpy(-l, &p.a[i][range.clone()], &mut r[range]);
                }
            }
        }
        let r_norm = crate::math::sqrt(dot(&r[..n], &r[..n]));
        let bound = (r_norm + crate::math::sqrt(r_norm * r_norm + 2.0 * modulus * gap)) / modulus;
        if bound.is_finite() {
            Ok(bound)
        } else {
            Err(DistanceBoundError::NotFinite)
        }
    }

    /// The KKT residuals at the last iterate (O(mn); call it when needed, not per solve).
    pub fn kkt_residuals(&self) -> KktResiduals {
        let n = self.problem.n();
        let m = self.problem.m();
        let p = &self.problem;
        let x = &self.x[..n];
        let mut res = KktResiduals::default();
        // Stationarity: grad = ½(H + Hᵀ)x + g − λ_x − Aᵀλ_A.
        let mut grad = [0.0f64; N];
        for i in 0..n {
            let mut s = 0.0;
            for j in 0..n {
                s += 0.5 * (p.h[i][j] + p.h[j][i]) * x[j];
            }
            grad[i] = s + p.g[i] - self.lambda_bounds[i];
        }
        for i in 0..m {
            let l = self.lambda_rows[i];
            if l != 0.0 {
                axpy(-l, &p.a[i][..n], &mut grad[..n]);
            }
        }
        res.stationarity = grad[..n].iter().fold(0.0, |a, &b| a.max(libm::fabs(b)));
        let mut check = |value: f64, lo: f64, hi: f64, lambda: f64| {
            res.primal = res.primal.max(lo - value).max(value - hi);
            // λ > 0 acts on the lower side, λ < 0 on the upper side; a multiplier on a
            // side that does not exist has the wrong sign.
            if lambda > 0.0 {
                if lo.is_finite() {
                    res.complementarity =
                        res.complementarity.max(libm::fabs(lambda * (value - lo)));
                } else {
                    res.dual = res.dual.max(lambda);
                }
            } else if lambda < 0.0 {
                if hi.is_finite() {
                    res.complementarity =
                        res.complementarity.max(libm::fabs(lambda * (hi - value)));
                } else {
                    res.dual = res.dual.max(-lambda);
                }
            }
        };
        for j in 0..n {
            check(x[j], p.lb[j], p.ub[j], self.lambda_bounds[j]);
        }
        for i in 0..m {
            let v = dot(&p.a[i][..n], x);
            check(v, p.lb_a[i], p.ub_a[i], self.lambda_rows[i]);
        }
        res
    }

    /// Row i of A times v, over the row's support.
    fn row_times(&self, i: usize, v: &[f64]) -> f64 {
        self.row_support[i].dot(&self.problem.a[i], v)
    }
}
