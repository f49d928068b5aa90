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
mod pace;
mod record;
mod summary;

pub use record::{write_log, StepRecord};
pub use summary::{ConstraintRecord, Summary, TimeStats};

use crate::pacing::Pacing;
use crate::rt::thread_cpu_time;
use crate::scenario::{start_joints, Scenario};
use emulated::EmulatedArm;
use measurement::Measurement;
use monitor::ConstraintMonitor;
use pace::Pacer;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use summary::StepTally;
use teleop_core::forecast::{HandPredictor, LinearExtrapolation, Pose};
use teleop_core::mpc::{Mpc, MpcConfig, MpcQpSolver, RobotState, StepReport, MAX_HORIZON};
use teleop_ur::ControllerVersion;
use teleop_ur_emulator::plant::{Plant, PlantConfig, SimulatedUr5};

/// What to simulate.
#[derive(Clone, Debug)]
pub struct SimOptions {
    /// Simulated time (s).
    pub duration: f64,
    /// The controller's problem.
    pub mpc: MpcConfig,
    /// The simulated arm.
    pub plant: PlantConfig,
    /// Constraint checks per control interval on the continuously moving plant.
    pub checks_per_step: usize,
    /// Where the simulated arm runs.
    pub arm: SimArm,
    /// Set (e.g. from Ctrl-C) to end the run after the current step; the results then
    /// cover the steps done.
    pub stop: Option<Arc<AtomicBool>>,
    /// Before every step after the first, rehearse the previous step's computation on its
    /// state and forecast ([`Mpc::rehearse`], untimed), as `teleop run` does before each
    /// sample (when the step waits: from the lead before it, while one more fits; back to
    /// back: once); with the arm in process the plans are the same with or without it.
    pub rehearse: bool,
    /// How the steps are spaced in wall time. For timing the arm in process; the emulated
    /// arm keeps wall time itself.
    pub pacing: Pacing,
}

/// Where the simulated UR5 of a simulation runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimArm {
    /// In this process, in simulated time: deterministic and as fast as the CPU allows.
    InProcess,
    /// Inside a UR emulator of this controller version on loopback, reached through the UR
    /// client (URScript `speedj` out, RTDE or real-time state in), in wall time: the live
    /// code path. The constraint figures are then those of the state the client read.
    Emulator(ControllerVersion),
}

impl SimArm {
    /// Constraint checks per control interval Ts (s) that suit this arm: ten on the
    /// continuously integrated in-process plant, one per state packet the UR client
    /// receives from the emulator.
    pub fn checks_per_step(&self, ts: f64) -> usize {
        match self {
            SimArm::InProcess => 10,
            SimArm::Emulator(version) => (ts * version.stream_hz()).round().max(1.0) as usize,
        }
    }

    /// How `summary.json` names the arm: `in-process` or `emulator <version>`.
    fn label(&self) -> String {
        match self {
            SimArm::InProcess => "in-process".into(),
            SimArm::Emulator(v) => format!("emulator {v}"),
        }
    }
}

impl SimOptions {
    /// True once [`SimOptions::stop`] is set.
    fn stop_requested(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
    }
}

impl Default for SimOptions {
    fn default() -> Self {
        let mpc = MpcConfig::paper();
        SimOptions {
            duration: 60.0,
            checks_per_step: SimArm::InProcess.checks_per_step(mpc.ts),
            mpc,
            plant: PlantConfig::default(),
            arm: SimArm::InProcess,
            stop: None,
            rehearse: false,
            pacing: Pacing::BackToBack,
        }
    }
}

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
    let mut mpc = Box::new(Mpc::new(cfg.clone()).map_err(|e| anyhow::anyhow!("{e}"))?);
    let arm = *mpc.arm();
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
        pacer.pace(step, &mut mpc);
        // Forecast the hand and plan on it.
        let reference = scenario.pose(t);
        hand.observe(t, &reference);
        pacer.remember(state, hand.poses);
        let (report, time) = timed_step(&mut mpc, &state, hand.forecast(), on_qp);
        tally.solved(&report, time, ts);
        plant.speedj(report.speed_command, cfg.accel_limit);
        // Measure the state the step started from ...
        let measured = Measurement::at(&cfg, &arm, &state, &reference);
        tally.tracked(&measured);
        // ... and check the arm as it moves during the step.
        monitor.command(report.accel.amax(), ts);
        let plant_accel_max = advance_checked(plant.as_mut(), &mut monitor, ts, checks);
        tally.plant_accel(plant_accel_max);
        let record = StepRecord::of_step(
            t,
            &reference,
            &state,
            measured,
            &report,
            time,
            plant_accel_max,
        );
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

/// The hand's forecast over the horizon, extrapolated from the references seen so far.
struct HandForecast {
    predictor: LinearExtrapolation,
    /// The forecast, node 1 first; the first `horizon` poses are the MPC's.
    poses: [Pose; MAX_HORIZON],
    /// Node spacing (s).
    ts: f64,
    /// Forecast length (nodes).
    horizon: usize,
}

impl HandForecast {
    /// A forecast of nodes `ts` apart over `horizon` nodes, all at `pose` until the first
    /// reference is observed.
    fn new(pose: Pose, ts: f64, horizon: usize) -> Self {
        HandForecast {
            predictor: LinearExtrapolation::default(),
            poses: [pose; MAX_HORIZON],
            ts,
            horizon,
        }
    }

    /// Observes the `reference` at `t` and forecasts the horizon after it.
    fn observe(&mut self, t: f64, reference: &Pose) {
        self.predictor.observe(t, reference);
        self.predictor
            .forecast(self.ts, &mut self.poses[..self.horizon]);
    }

    /// The forecast the MPC plans on.
    fn forecast(&self) -> &[Pose] {
        &self.poses[..self.horizon]
    }
}

/// How long an MPC step took (µs).
#[derive(Clone, Copy, Debug)]
struct SolveTime {
    /// Wall time.
    wall_us: f64,
    /// CPU time of the controller thread (the wall time where the platform has no thread
    /// clock).
    cpu_us: f64,
}

/// The MPC step from `state` on `forecast`, and the time it took.
fn timed_step(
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
