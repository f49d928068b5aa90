//! A faster way to the constraint rows' values `A·x` for problems whose rows factor through
//! a short vector computed from x, as a condensed MPC's rows do through the predicted
//! states of its nodes.

/// Values of the rows' products with the solver's iterate over their leading columns
/// `0..covered()`; the solver adds the products over the remaining columns from the dense
/// rows. The values must equal those of the dense rows in [`QpProblem`](super::QpProblem)
/// up to rounding: the solver scans rows by them for the most violated constraint. A
/// `covered()` beyond the problem's variables makes the solver take every row densely.
pub trait RowValues {
    /// The leading columns the values cover.
    fn covered(&self) -> usize;
    /// Called with the iterate before the values at it are asked for.
    fn prepare(&mut self, x: &[f64]);
    /// `Σ_{j < covered} a_ij x_j` at the prepared iterate, or `None` for a row the solver
    /// should multiply out densely.
    fn value(&self, row: usize) -> Option<f64>;
    /// `Σ_{j < covered} a_ij²`, or `None` for a row the solver should sum densely.
    fn norm_squared(&self, row: usize) -> Option<f64>;
}

/// Every row multiplied out densely: the solver's default.
#[derive(Clone, Copy, Debug, Default)]
pub struct DenseRows;

impl RowValues for DenseRows {
    fn covered(&self) -> usize {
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
