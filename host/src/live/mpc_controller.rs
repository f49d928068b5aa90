//! [`MpcController`]: the core MPC behind the live loop's [`Controller`] trait. The joint
//! speed command is the plan's speed at the end of the next sample
//! ([`StepReport::speed_command`]); the fallback for a deadline miss is the speed the plan
//! reaches one sample later, with its second input.

use super::{ControlError, Controller, Diagnostics, HandPose, SpeedPlan};
use teleop_core::forecast::Pose;
use teleop_core::kinematics::Quat;
use teleop_core::mpc::{Mpc, MpcConfig, RobotState, StepReport, MAX_HORIZON};
use teleop_ur::RobotState as UrState;

/// The core MPC as a live-loop controller (boxed: the MPC's fixed storage is ~0.5 MB).
pub struct MpcController {
    mpc: Box<Mpc>,
    forecast: [Pose; MAX_HORIZON],
    last: Option<StepReport>,
    /// The state of the last step, for [`Controller::rehearse`] (none after a reset).
    last_state: Option<RobotState>,
}

impl MpcController {
    /// A controller for `config` (validated here).
    pub fn new(config: MpcConfig) -> Result<Self, teleop_core::mpc::ConfigError> {
        let start = Pose::new(Default::default(), Quat::new(1.0, 0.0, 0.0, 0.0));
        Ok(Self {
            mpc: Box::new(Mpc::new(config)?),
            forecast: [start; MAX_HORIZON],
            last: None,
            last_state: None,
        })
    }

    /// The MPC (its plan and configuration).
    pub fn mpc(&self) -> &Mpc {
        &self.mpc
    }

    /// The report of the last step, if any since the last reset.
    pub fn last_report(&self) -> Option<&StepReport> {
        self.last.as_ref()
    }
}

/// A live-loop hand pose as a core pose.
pub fn core_pose(h: &HandPose) -> Pose {
    Pose::new(h.p, Quat::new(h.q[0], h.q[1], h.q[2], h.q[3]))
}

impl Controller for MpcController {
    fn step(&mut self, state: &UrState, forecast: &[HandPose]) -> Result<SpeedPlan, ControlError> {
        let n = self.mpc.config().horizon;
        if forecast.len() < n {
            return Err(ControlError::Failed(format!(
                "forecast of {} poses for a horizon of {n}",
                forecast.len()
            )));
        }
        for (slot, h) in self.forecast.iter_mut().zip(&forecast[..n]) {
            *slot = core_pose(h);
        }
        let s = RobotState {
            theta: state.q,
            theta_dot: state.qd,
        };
        let report = self.mpc.step(&s, &self.forecast[..n]);
        self.last = Some(report);
        self.last_state = Some(s);
        if !report.status.is_ok() {
            return Err(ControlError::Failed(format!(
                "MPC {}",
                report.status.as_str()
            )));
        }
        let ts = self.mpc.config().ts;
        let plan = self.mpc.plan();
        let next_input = plan.get(1).copied().unwrap_or(plan[0]);
        Ok(SpeedPlan {
            now: report.speed_command,
            next: report.speed_command + next_input * ts,
        })
    }

    fn reset(&mut self) {
        self.mpc.reset();
        self.last = None;
        self.last_state = None;
    }

    fn rehearse(&mut self) -> bool {
        let Some(s) = self.last_state else {
            return false;
        };
        let n = self.mpc.config().horizon;
        self.mpc.rehearse(&s, &self.forecast[..n]);
        true
    }

    fn diagnostics(&self) -> Option<Diagnostics> {
        self.last.map(|r| Diagnostics {
            accel: r.accel,
            max_slack: r.max_slack,
            sqp_iterations: r.sqp_iterations,
            qp_iterations: r.qp_iterations,
            status: r.status.as_str(),
        })
    }
}
