//! The bench's fixed choices: where the control thread runs and what counts as a long
//! step.

/// The CPU the control thread is pinned to (the stress load takes CPU 1).
pub const CONTROL_CPU: usize = 0;

/// A control step longer than this (µs) is counted and listed with what happened
/// meanwhile.
pub const LONG_STEP_US: f64 = 2000.0;
