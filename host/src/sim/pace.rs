//! The steps of a simulation in wall time: spaced as [`Pacing`] says, and, with
//! [`SimOptions::rehearse`], the previous step rehearsed before each one as `teleop run`
//! rehearses before a sample.

use super::options::SimOptions;
use crate::pacing::{rehearsal_lead, wait_for_sample, Pacing};
use std::time::{Duration, Instant};
use teleop_core::forecast::Pose;
use teleop_core::mpc::{Mpc, RobotState, MAX_HORIZON};

/// Paces the steps of a run and keeps what the next rehearsal repeats.
pub(super) struct Pacer {
    pacing: Pacing,
    /// Rehearse before every step after the first.
    rehearse: bool,
    /// Forecast length (nodes).
    horizon: usize,
    /// The last step's state and forecast, for the next rehearsal.
    last: Option<(RobotState, [Pose; MAX_HORIZON])>,
    /// When the next step is due, if it waits.
    next_step: Instant,
    /// Ts.
    period: Duration,
    /// How long before a step its rehearsals start.
    lead: Option<Duration>,
}

impl Pacer {
    /// The pacing of `options`' steps, the first one due now.
    pub(super) fn new(options: &SimOptions) -> Self {
        let ts = options.mpc.ts;
        Pacer {
            pacing: options.pacing,
            rehearse: options.rehearse,
            horizon: options.mpc.horizon,
            last: None,
            next_step: Instant::now(),
            period: Duration::from_secs_f64(ts),
            lead: rehearsal_lead(ts),
        }
    }

    /// Returns when step `step` should start: when it waits, at its time (rehearsing the
    /// last step on `mpc` from the lead before it, while one more rehearsal fits); back to
    /// back at once, after one rehearsal.
    pub(super) fn pace(&mut self, step: usize, mpc: &mut Mpc) {
        let (last, rehearse, horizon) = (&self.last, self.rehearse, self.horizon);
        let mut rehearse_last = || match (last, rehearse) {
            (Some((s, f)), true) => {
                mpc.rehearse(s, &f[..horizon]);
                true
            }
            _ => false,
        };
        if self.pacing.waits(step) {
            // The step (and its rehearsal) waits as the live loop's does.
            wait_for_sample(self.next_step, self.lead, rehearse_last);
            self.next_step = self.next_step.max(Instant::now()) + self.period;
        } else {
            rehearse_last();
            self.next_step = Instant::now() + self.period;
        }
    }

    /// Keeps the step's `state` and `forecast` for the next rehearsal (when rehearsing).
    pub(super) fn remember(&mut self, state: RobotState, forecast: [Pose; MAX_HORIZON]) {
        if self.rehearse {
            self.last = Some((state, forecast));
        }
    }
}
