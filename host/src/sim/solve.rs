//! One MPC step of the simulation, timed in wall time and in the thread's CPU time.

use crate::rt::thread_cpu_time;
use std::time::Instant;
use teleop_core::forecast::Pose;
use teleop_core::mpc::{Mpc, MpcQpSolver, RobotState, StepReport};

/// How long an MPC step took (µs).
#[derive(Clone, Copy, Debug)]
pub(super) struct SolveTime {
    /// Wall time.
    pub(super) wall_us: f64,
    /// CPU time of the controller thread (the wall time where the platform has no thread
    /// clock).
    pub(super) cpu_us: f64,
}

/// The MPC step from `state` on `forecast`, and the time it took.
pub(super) fn timed_step(
    mpc: &mut Mpc,
    state: &RobotState,
    forecast: &[Pose],
    on_qp: &mut dyn FnMut(&MpcQpSolver),
) -> (StepReport, SolveTime) {
    let cpu_started = thread_cpu_time();
    let started = Instant::now();
    let report = mpc.step_observed(state, forecast, on_qp);
    let wall_us = started.elapsed().as_secs_f64() * 1e6;
    let cpu_us = match (cpu_started, thread_cpu_time()) {
        (Some(a), Some(b)) => b.saturating_sub(a).as_secs_f64() * 1e6,
        _ => wall_us,
    };
    (report, SolveTime { wall_us, cpu_us })
}
