//! A faster way to the constraint rows' values `A·x` for problems whose rows factor through
//! a short vector computed from x, as a condensed MPC's rows do through the predicted
//! states of its nodes.

/// The rows' products with the solver's iterate, and their squared norms, from the
/// problem's structure instead of the dense rows. They must equal those of the dense rows
/// in [`QpProblem`](super::QpProblem) up to rounding: the solver scans rows by the values
/// for the most violated constraint and scales rows by the norms. The solver takes them
/// only for a problem of exactly [`RowValues::variables`] variables.
pub trait RowValues {
    /// The number of variables of the problem the values are for.
    fn variables(&self) -> usize;
    /// Called with the iterate before the values at it are asked for.
    fn prepare(&mut self, x: &[f64]);
    /// `Σ_j a_ij x_j` at the prepared iterate, or `None` for a row the solver should
    /// multiply out densely.
    fn value(&self, row: usize) -> Option<f64>;
    /// `Σ_j a_ij²`, or `None` for a row the solver should sum densely.
    fn norm_squared(&self, row: usize) -> Option<f64>;
}

/// Every row multiplied out densely: the solver's default.
#[derive(Clone, Copy, Debug, Default)]
pub struct DenseRows;

impl RowValues for DenseRows {
    fn variables(&self) -> usize {
        0
    }

    fn prepare(&mut self, _x: &[f64]) {}

    #[inline(always)]
    fn value(&self, _row: usize) -> Option<f64> {
        None
    }

    #[inline(always)]
    fn norm_squared(&self, _row: usize) -> Option<f64> {
        None
    }
}
