//! The closed-loop simulation behind `teleop sim`: the core MPC driving the simulated UR5
//! (a lagging, acceleration-limited velocity servo, not the MPC's model) towards a hand
//! reference, with every figure a user checks the controller by.
//!
//! [`run`] goes through the phases of a control step: pace it in wall time (`pace`),
//! forecast the hand, take the MPC step (timed), command the arm, measure the state the
//! step started from (`measurement`), advance the arm over the step checking the
//! constraints as it moves (`monitor`), and record the step ([`StepRecord`], `log.csv`).
//! The figures of the whole run are the [`Summary`] (`summary.json`). The arm runs in
//! process or behind a UR emulator ([`emulated`]).

pub mod emulated;
mod measurement;
mod monitor;
mod options;
mod pace;
mod record;
mod solve;
mod summary;

pub use options::{SimArm, SimOptions};
pub use record::{write_log, StepRecord};
pub use summary::{ConstraintRecord, Summary, TimeStats};

use crate::scenario::{start_joints, Scenario};
use crate::view::ViewSample;
use emulated::EmulatedArm;
use measurement::Measurement;
use monitor::ConstraintMonitor;
use pace::Pacer;
use solve::timed_step;
use summary::StepTally;
use teleop_core::forecast::{HandPredictor, LinearExtrapolation, Pose};
use teleop_core::guard::{CommandGuard, GuardAction, GuardConfig};
use teleop_core::mpc::{Mpc, MpcQpSolver, RobotState, MAX_HORIZON};
use teleop_core::servo::ServoModel;
use teleop_ur_emulator::plant::{Plant, SimulatedUr5};

/// Control steps whose records are reserved before a run (ten minutes of samples); a
/// longer run's storage grows as it goes.
const RESERVED_STEPS: usize = 6000;

/// The result of a run.
pub struct SimResult {
    /// One record per control step.
    pub log: Vec<StepRecord>,
    /// The figures.
    pub summary: Summary,
}

/// Runs the closed loop for `options.duration` seconds. `on_step` sees every record as it
/// is made (progress output); `on_qp` every QP the SQP solves (export).
pub fn run(
    scenario: &dyn Scenario,
    options: &SimOptions,
    mut on_step: impl FnMut(&StepRecord),
    on_qp: &mut dyn FnMut(&MpcQpSolver),
) -> anyhow::Result<SimResult> {
    let cfg = options.mpc.clone();
    let mut mpc = Box::new(Mpc::new(cfg.clone())?);
    let arm = *mpc.arm();
    // The controller's model of the arm's servo is the emulated UR's, whatever the
    // simulated plant's own parameters: a real controller does not know its plant exactly.
    let mut guard_config = GuardConfig::of_mpc(&cfg, ServoModel::EMULATED_UR);
    // In simulated time a command acts at its sample, never late; through the emulator
    // the state is up to one of its periods old and the command waits for the next.
    guard_config.late_command_s = match options.arm {
        SimArm::InProcess => 0.0,
        SimArm::Emulator(version) => 2.0 / version.stream_hz(),
    };
    let guard = CommandGuard::new(guard_config, arm);
    let ts = cfg.ts;
    let steps = (options.duration / ts).round().max(0.0) as usize;
    // Storage grows with the run; reserved up front only for a run of usual length.
    let reserved = steps.min(RESERVED_STEPS);
    let mut plant: Box<dyn Plant> = match options.arm {
        SimArm::InProcess => Box::new(SimulatedUr5::new(options.plant, start_joints())),
        SimArm::Emulator(version) => {
            Box::new(EmulatedArm::start(version, options.plant, start_joints())?)
        }
    };
    let mut hand = HandForecast::new(scenario.pose(0.0), ts, cfg.horizon);
    let mut pacer = Pacer::new(options);
    let mut monitor = ConstraintMonitor::new(&cfg, arm);
    let mut tally = StepTally::with_capacity(reserved);
    let mut log = Vec::with_capacity(reserved);
    let checks = options.checks_per_step.max(1);
    let mut interrupted = false;
    // The ramp the arm is on: the last command's acceleration.
    let mut running = teleop_core::types::Joints::zeros();
    for step in 0..steps {
        if options.stop_requested() {
            interrupted = true;
            break;
        }
        let t = step as f64 * ts;
        let state = RobotState {
            theta: plant.q(),
            theta_dot: plant.qd(),
        };
        tally.arrived(&state);
        pacer.pace(step, &mut mpc);
        // Forecast the hand and plan on it.
        let reference = scenario.pose(t);
        hand.observe_frames(scenario, t);
        pacer.remember(state, hand.poses);
        let control = timed_step(
            &mut mpc,
            &guard,
            options.guard,
            &running,
            &state,
            hand.forecast(),
            on_qp,
        );
        tally.solved(&control.report, control.time, ts);
        tally.sent(&state, &control.sent, ts);
        let sent = control.sent.command;
        plant.speedj(sent.target, sent.accel);
        running = control.sent.accel;
        // Measure the state the step started from ...
        let measured = Measurement::at(&cfg, &arm, &state, &reference);
        tally.tracked(&measured);
        // ... and check the arm as it moves during the step.
        monitor.command(control.sent.accel.amax(), ts);
        let plant_accel_max = advance_checked(plant.as_mut(), &mut monitor, ts, checks);
        tally.plant_accel(plant_accel_max);
        if let Some(tap) = &options.view {
            tap.offer(&view_sample(
                t, step, &state, &reference, &hand, &mpc, &control,
            ));
        }
        let record =
            StepRecord::of_step(t, &reference, &state, measured, &control, plant_accel_max);
        on_step(&record);
        log.push(record);
    }
    let mut summary = Summary {
        scenario: scenario.name(),
        steps: log.len(),
        interrupted,
        arm: options.arm.label(),
        ur_link_errors: plant.link_errors(),
        ..Default::default()
    };
    tally.fill(&mut summary, cfg.horizon);
    monitor.fill(&mut summary);
    Ok(SimResult { log, summary })
}

/// What the 3D view is handed of step `step` at `t`: the `state` it started from, the
/// `reference`, the forecast and the plan it computed, and how it went.
fn view_sample(
    t: f64,
    step: usize,
    state: &RobotState,
    reference: &Pose,
    hand: &HandForecast,
    mpc: &Mpc,
    control: &solve::ControlStep,
) -> ViewSample {
    let mut v = ViewSample::empty(t, "simulating");
    v.state = Some(*state);
    v.accel = Some(control.sent.accel);
    v.reference = Some(*reference);
    v.set_forecast(hand.forecast());
    v.set_plan(mpc.plan());
    v.solve_us = control.time.wall_us;
    v.status = Some(control.report.status);
    v.sqp_iterations = control.report.sqp_iterations;
    v.qp_iterations = control.report.qp_iterations;
    v.guard = Some(control.sent.action.as_str());
    if step == 0 {
        v.set_event("simulation started");
    } else if !control.report.status.is_ok() {
        v.set_event(&format!(
            "the MPC step failed ({}): the arm goes on along the previous plan",
            control.report.status.as_str()
        ));
    } else if matches!(control.sent.action, GuardAction::Braked { .. }) {
        v.set_event("the command guard braked the command");
    }
    v
}

/// The hand's forecast over the horizon, extrapolated from the hand poses seen so far: one
/// per tracker frame (`FRAME_PERIOD_S` apart), as the live loop sees them. Public so that
/// a replay of [`run`]'s controller (the whole-step peer benchmark's `mpc_steps` example)
/// plans on the very forecasts the closed loop planned on.
pub struct HandForecast {
    predictor: LinearExtrapolation,
    /// The forecast, node 1 first; the first `horizon` poses are the MPC's.
    poses: [Pose; MAX_HORIZON],
    /// Node spacing (s).
    ts: f64,
    /// Forecast length (nodes).
    horizon: usize,
    /// Time of the last hand pose observed (s); `None` before the first.
    observed_until: Option<f64>,
}

/// Time between two hand poses (s): the tracker's frame period. The live loop's forecast
/// sees every frame, so the simulated one does too.
const FRAME_PERIOD_S: f64 = 1.0 / teleop_tracker::wire::FRAME_RATE_HZ as f64;

impl HandForecast {
    /// A forecast of nodes `ts` apart over `horizon` nodes, all at `pose` until the first
    /// reference is observed.
    pub fn new(pose: Pose, ts: f64, horizon: usize) -> Self {
        HandForecast {
            predictor: LinearExtrapolation::default(),
            poses: [pose; MAX_HORIZON],
            ts,
            horizon,
            observed_until: None,
        }
    }

    /// Observes the hand poses of `scenario` the tracker would have sent since the last
    /// call, up to and including the one at `t` (s), and forecasts the horizon after `t`.
    pub fn observe_frames(&mut self, scenario: &dyn Scenario, t: f64) {
        let from = self.observed_until.unwrap_or(t);
        // The frames strictly between the last observation and `t` (the sample period a whole
        // number of frame periods), then `t` itself.
        let between = (((t - from) / FRAME_PERIOD_S).round() as usize).saturating_sub(1);
        for k in (1..=between).rev() {
            let tk = t - k as f64 * FRAME_PERIOD_S;
            self.predictor.observe(tk, &scenario.pose(tk));
        }
        self.predictor.observe(t, &scenario.pose(t));
        self.observed_until = Some(t);
        self.predictor
            .forecast(self.ts, &mut self.poses[..self.horizon]);
    }

    /// The forecast the MPC plans on.
    pub fn forecast(&self) -> &[Pose] {
        &self.poses[..self.horizon]
    }
}

/// Advances `plant` over a step of `ts` seconds in `checks` equal parts, `monitor`
/// checking the state after each; returns the largest |acceleration| the plant had
/// (rad/s²).
fn advance_checked(
    plant: &mut dyn Plant,
    monitor: &mut ConstraintMonitor,
    ts: f64,
    checks: usize,
) -> f64 {
    let mut plant_accel_max = 0.0f64;
    let dt = ts / checks as f64;
    for _ in 0..checks {
        plant.advance(dt);
        plant_accel_max = plant_accel_max.max(plant.peak_accel());
        monitor.check(&plant.q(), &plant.qd(), dt);
    }
    plant_accel_max
}
