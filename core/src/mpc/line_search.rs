//! The step of an SQP iteration: the fraction of the QP's step that lowers the merit, and
//! the plan and slacks moved by it.

use super::{merit, Mpc, RobotState, MAX_HORIZON, NUM_JOINTS, SLACKS_PER_NODE};
use crate::forecast::Pose;
use crate::types::Joints;

impl Mpc {
    /// The plan moved by `alpha` times the QP's step, into `out` (within the input bound).
    fn trial_plan(&self, alpha: f64, out: &mut [Joints; MAX_HORIZON]) {
        let x = &self.qp_step;
        let limit = self.config.accel_limit;
        for k in 0..self.config.horizon {
            for i in 0..NUM_JOINTS {
                let delta = alpha * x[k * NUM_JOINTS + i];
                out[k][i] = (self.plan[k][i] + delta).clamp(-limit, limit);
            }
        }
    }

    /// The step fraction to take (1, ½, ¼ …): the first whose plan has a merit no higher
    /// than `current` (a zero step is taken whole), or the smallest tried. Returns it with
    /// the merit of its plan.
    pub(super) fn line_search(
        &mut self,
        state: &RobotState,
        forecast: &[Pose],
        current: f64,
    ) -> (f64, f64) {
        let n = self.config.horizon;
        let mut trial = [Joints::zeros(); MAX_HORIZON];
        let mut alpha = 1.0;
        let mut halvings = 0;
        let other = 1 - self.current;
        loop {
            self.trial_plan(alpha, &mut trial);
            let buffer = &mut self.kinematics[other];
            let value = merit::merit_seeing_frames(
                &self.config,
                &self.arm,
                &state.theta,
                &state.theta_dot,
                forecast,
                &trial[..n],
                &mut |i, frames| buffer[i] = *frames,
            );
            if value <= current || halvings >= self.config.max_step_halvings {
                // The plan about to be taken is the one just evaluated.
                self.current = other;
                self.kinematics_valid = true;
                return (alpha, value);
            }
            alpha *= 0.5;
            halvings += 1;
        }
    }

    /// The largest change the QP's whole step makes to an input of the first `nodes`
    /// nodes (rad/s²).
    pub(super) fn largest_input_step(&self, nodes: usize) -> f64 {
        self.qp_step[..NUM_JOINTS * nodes]
            .iter()
            .fold(0.0f64, |m, v| m.max(libm::fabs(*v)))
    }

    /// Moves the plan by `alpha` times the QP's step and the slacks likewise towards the
    /// QP's.
    pub(super) fn apply_step(&mut self, alpha: f64) {
        let n = self.config.horizon;
        let mut moved = [Joints::zeros(); MAX_HORIZON];
        self.trial_plan(alpha, &mut moved);
        self.plan[..n].copy_from_slice(&moved[..n]);
        let x = &self.qp_step;
        let slack0 = NUM_JOINTS * n;
        for s in 0..SLACKS_PER_NODE * n {
            let target = x[slack0 + s].max(0.0);
            self.slacks[s] += alpha * (target - self.slacks[s]);
        }
    }
}
