//! One control step of the simulation (the MPC's plan, then the command guard's shaping
//! of its first input), timed in wall time and in the thread's CPU time.

use crate::rt::thread_cpu_time;
use std::time::Instant;
use teleop_core::forecast::Pose;
use teleop_core::guard::{CommandGuard, GuardAction, GuardedCommand};
use teleop_core::mpc::{Mpc, MpcQpSolver, RobotState, StepReport};
use teleop_core::types::Joints;

/// How long an MPC step took (µs).
#[derive(Clone, Copy, Debug)]
pub(super) struct SolveTime {
    /// Wall time.
    pub(super) wall_us: f64,
    /// CPU time of the controller thread (the wall time where the platform has no thread
    /// clock).
    pub(super) cpu_us: f64,
}

/// What one control step computed, and how long it took.
pub(super) struct ControlStep {
    /// The MPC's report.
    pub(super) report: StepReport,
    /// The command sent.
    pub(super) sent: GuardedCommand,
    /// The time of both.
    pub(super) time: SolveTime,
}

/// The MPC step from `state` on `forecast` and the command that follows from its first
/// input (shaped by `guard` when `guarded`, the arm being on a ramp at `running`; else the
/// plan's ramp on the guard's servo as it is), and the time both took.
pub(super) fn timed_step(
    mpc: &mut Mpc,
    guard: &CommandGuard,
    guarded: bool,
    running: &Joints,
    state: &RobotState,
    forecast: &[Pose],
    on_qp: &mut dyn FnMut(&MpcQpSolver),
) -> ControlStep {
    let cpu_started = thread_cpu_time();
    let started = Instant::now();
    let report = mpc.step_observed(state, forecast, on_qp);
    let command = if guarded {
        guard.shape(state, running, &report.accel)
    } else {
        let config = guard.config();
        GuardedCommand {
            accel: report.accel,
            command: config
                .servo
                .ramp(&state.theta_dot, &report.accel, config.ts),
            action: GuardAction::Passed,
        }
    };
    let wall_us = started.elapsed().as_secs_f64() * 1e6;
    let cpu_us = match (cpu_started, thread_cpu_time()) {
        (Some(a), Some(b)) => b.saturating_sub(a).as_secs_f64() * 1e6,
        _ => wall_us,
    };
    ControlStep {
        report,
        sent: command,
        time: SolveTime { wall_us, cpu_us },
    }
}
