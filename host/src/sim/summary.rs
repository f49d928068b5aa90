//! `summary.json`: the figures of a whole run, and the tallies of the steps they are
//! made of as the run goes (solve times, counts, tracking errors).

use super::measurement::Measurement;
use super::solve::SolveTime;
use serde::Serialize;
use std::collections::BTreeMap;
use teleop_core::guard::{GuardAction, GuardedCommand};
use teleop_core::mpc::{MpcStatus, RobotState, StepReport};

/// Summary statistics of a distribution of solve times (µs).
#[derive(Clone, Debug, Default, Serialize)]
pub struct TimeStats {
    /// Mean (µs).
    pub mean: f64,
    /// Median (µs).
    pub p50: f64,
    /// 99th percentile (µs).
    pub p99: f64,
    /// Maximum (µs).
    pub max: f64,
}

impl TimeStats {
    /// Statistics of `samples` (µs).
    pub fn of(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return TimeStats::default();
        }
        let mut s = samples.to_vec();
        s.sort_by(f64::total_cmp);
        let pick = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
        TimeStats {
            mean: s.iter().sum::<f64>() / s.len() as f64,
            p50: pick(0.5),
            p99: pick(0.99),
            max: s[s.len() - 1],
        }
    }
}

/// How far the state the arm reached at each sample was from the state its command was to
/// reach (the plan's ramp over the sample from the measured state): the model error of the
/// command-to-motion path.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PredictionError {
    /// Samples compared.
    pub samples: usize,
    /// Largest joint-angle error of any joint (rad).
    pub angle_max_rad: f64,
    /// RMS over the samples of the largest joint-angle error (rad).
    pub angle_rms_rad: f64,
    /// Largest joint-speed error of any joint (rad/s).
    pub speed_max: f64,
    /// RMS over the samples of the largest joint-speed error (rad/s).
    pub speed_rms: f64,
}

/// What the command guard did over a run: steps by action.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GuardCounts {
    /// Commands sent as the plan wanted.
    pub passed: usize,
    /// Commands bounded to the speed or input bound.
    pub limited: usize,
    /// Commands cut back so that the arm could still stop clear.
    pub braked: usize,
    /// Samples in which even braking at once could not keep clear.
    pub no_safe_command: usize,
}

/// One constraint's record over the run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ConstraintRecord {
    /// Worst value seen in the constraint's units, on the side of its bound (the lowest z,
    /// the lowest δ, the highest |θ̇|, ...).
    pub worst: f64,
    /// The bound.
    pub bound: f64,
    /// Worst violation beyond the bound (0 when never violated).
    pub worst_violation: f64,
    /// Total time the constraint was violated (s).
    pub time_violated_s: f64,
}

impl ConstraintRecord {
    /// The record of a lower-bounded quantity, before any value.
    pub(super) fn new_lower(bound: f64) -> Self {
        ConstraintRecord {
            worst: f64::INFINITY,
            bound,
            ..Default::default()
        }
    }
    /// The record of an upper-bounded quantity, before any value.
    pub(super) fn new_upper(bound: f64) -> Self {
        ConstraintRecord {
            worst: f64::NEG_INFINITY,
            bound,
            ..Default::default()
        }
    }
    /// Records a value of a lower-bounded quantity held for `dt` seconds.
    pub(super) fn lower(&mut self, value: f64, dt: f64) {
        self.worst = self.worst.min(value);
        if value < self.bound {
            self.worst_violation = self.worst_violation.max(self.bound - value);
            self.time_violated_s += dt;
        }
    }
    /// Records a value of an upper-bounded quantity held for `dt` seconds.
    pub(super) fn upper(&mut self, value: f64, dt: f64) {
        self.worst = self.worst.max(value);
        if value > self.bound {
            self.worst_violation = self.worst_violation.max(value - self.bound);
            self.time_violated_s += dt;
        }
    }
}

/// `summary.json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Control steps simulated.
    pub steps: usize,
    /// The run was stopped before the scenario's end (Ctrl-C); the figures cover `steps`.
    pub interrupted: bool,
    /// Position RMSE (m) over the steps whose reference is feasible within one horizon Tp
    /// either side (perfect tracking would meet the end effector's table and case
    /// constraints from t − Tp to t + Tp: the MPC reacts to what it foresees, and catches
    /// up after the reference returns), after the first Tp. `None` (JSON `null`) when no
    /// step qualifies: a recorded motion whose mapped hand never leaves the table's or the
    /// case's forbidden zone for long enough has no such stretch.
    pub tracking_rmse_pos_m: Option<f64>,
    /// Orientation RMSE (deg) over the same steps; `None` when no step qualifies.
    pub tracking_rmse_rot_deg: Option<f64>,
    /// Steps that entered the RMSE.
    pub tracking_steps: usize,
    /// Position RMSE (m) over every step whose reference itself meets the table and case
    /// constraints, without the window of `tracking_rmse_pos_m` (so including the steps
    /// in which the arm catches up after an infeasible stretch); `None` when none does.
    pub tracking_rmse_pos_feasible_m: Option<f64>,
    /// Orientation RMSE (deg) over the same steps.
    pub tracking_rmse_rot_feasible_deg: Option<f64>,
    /// Steps whose reference meets the table and case constraints.
    pub feasible_steps: usize,
    /// Position RMSE (m) over all steps, feasible or not.
    pub tracking_rmse_pos_all_m: f64,
    /// Lowest z of any Type-1 test point (m), checked several times per step.
    pub min_type1_z_m: f64,
    /// Lowest δ of any Type-2 test point.
    pub min_type2_delta: f64,
    /// Lowest |det J| (m³).
    pub min_det_j: f64,
    /// Highest |θ̇| of any joint (rad/s).
    pub max_joint_speed: f64,
    /// Highest |u| commanded (rad/s²): the plan's first inputs as the command guard let
    /// them through.
    pub max_joint_accel: f64,
    /// Highest |θ̈| the simulated plant had (rad/s²).
    pub max_plant_accel: f64,
    /// MPC solve time per control step (µs, wall clock).
    pub solve_us: TimeStats,
    /// CPU time of the controller thread per control step (µs): the computation alone,
    /// without the time the thread was preempted or its virtual CPU stolen.
    pub solve_cpu_us: TimeStats,
    /// Most QP iterations of one control step (summed over its SQP steps).
    pub qp_iterations_max: u32,
    /// Most SQP steps of one control step.
    pub sqp_iterations_max: u32,
    /// Control steps whose computation took longer than Ts.
    pub deadline_misses: usize,
    /// Steps whose optimization did not end well (QP failure or bad input).
    pub failed_steps: usize,
    /// Steps whose QP work budget ran out (the plan is then the last SQP iterate).
    pub work_budget_steps: usize,
    /// Where the arm ran: `in-process` or `emulator <version>`.
    pub arm: String,
    /// Commands the UR client could not send plus state reads that failed (emulator only).
    pub ur_link_errors: u64,
    /// Every constraint: worst value, worst violation, time in violation.
    pub constraints: BTreeMap<String, ConstraintRecord>,
    /// How far the arm was at each sample from where its command was to take it.
    pub prediction_error: PredictionError,
    /// What the command guard did.
    pub guard: GuardCounts,
}

/// How well one step tracked its reference: was the reference feasible, and the squared
/// position (m²) and angle (deg²) errors of the end effector at the step's start.
#[derive(Clone, Copy, Debug)]
struct TrackedStep {
    feasible: bool,
    pos_err2: f64,
    rot_err2: f64,
}

/// The summary's figures of the steps, tallied as they run: solve times and counts, the
/// largest commanded and plant accelerations, and the tracking errors the RMSEs are made
/// of. The constraint figures are kept by [`super::monitor::ConstraintMonitor`].
pub(super) struct StepTally {
    /// Solve wall time per step (µs).
    solve_us: Vec<f64>,
    /// Solve CPU time per step (µs).
    solve_cpu_us: Vec<f64>,
    /// Tracking per step.
    tracking: Vec<TrackedStep>,
    /// Sum of the squared position errors of all steps (m²).
    se_pos_all: f64,
    deadline_misses: usize,
    failed_steps: usize,
    work_budget_steps: usize,
    qp_iterations_max: u32,
    sqp_iterations_max: u32,
    max_joint_accel: f64,
    max_plant_accel: f64,
    /// The state the last command was to reach at the next sample.
    expected: Option<RobotState>,
    /// Squared sums of the prediction errors, and the figures.
    prediction: PredictionError,
    guard: GuardCounts,
}

impl StepTally {
    /// An empty tally with room for `reserved` steps.
    pub(super) fn with_capacity(reserved: usize) -> Self {
        StepTally {
            solve_us: Vec::with_capacity(reserved),
            solve_cpu_us: Vec::with_capacity(reserved),
            tracking: Vec::with_capacity(reserved),
            se_pos_all: 0.0,
            deadline_misses: 0,
            failed_steps: 0,
            work_budget_steps: 0,
            qp_iterations_max: 0,
            sqp_iterations_max: 0,
            max_joint_accel: 0.0,
            max_plant_accel: 0.0,
            expected: None,
            prediction: PredictionError::default(),
            guard: GuardCounts::default(),
        }
    }

    /// Compares the state measured at a sample with the one the last command was to reach.
    pub(super) fn arrived(&mut self, state: &RobotState) {
        let Some(expected) = self.expected.take() else {
            return;
        };
        let angle = (state.theta - expected.theta).amax();
        let speed = (state.theta_dot - expected.theta_dot).amax();
        let p = &mut self.prediction;
        p.samples += 1;
        p.angle_max_rad = p.angle_max_rad.max(angle);
        p.speed_max = p.speed_max.max(speed);
        // Sums of squares until `fill` turns them into RMS values.
        p.angle_rms_rad += angle * angle;
        p.speed_rms += speed * speed;
    }

    /// Counts the command sent from `state` for a sample of `ts` seconds, and remembers
    /// where it is to take the arm.
    pub(super) fn sent(&mut self, state: &RobotState, sent: &GuardedCommand, ts: f64) {
        self.expected = Some(state.after(&sent.accel, ts));
        self.max_joint_accel = self.max_joint_accel.max(sent.accel.amax());
        let g = &mut self.guard;
        match sent.action {
            GuardAction::Passed => g.passed += 1,
            GuardAction::Limited => g.limited += 1,
            GuardAction::Braked { .. } => g.braked += 1,
            GuardAction::NoSafeCommand => g.no_safe_command += 1,
        }
    }

    /// Counts an MPC step of a control interval `ts` (s) that took `time`: its solve times,
    /// whether it missed its deadline, how it ended and its iterations.
    pub(super) fn solved(&mut self, report: &StepReport, time: SolveTime, ts: f64) {
        self.solve_cpu_us.push(time.cpu_us);
        self.solve_us.push(time.wall_us);
        if time.wall_us > ts * 1e6 {
            self.deadline_misses += 1;
        }
        if !report.status.is_ok() {
            self.failed_steps += 1;
        }
        if report.status == MpcStatus::WorkBudget {
            self.work_budget_steps += 1;
        }
        self.qp_iterations_max = self.qp_iterations_max.max(report.qp_iterations);
        self.sqp_iterations_max = self.sqp_iterations_max.max(report.sqp_iterations);
    }

    /// Counts the tracking of a step measured at its start.
    pub(super) fn tracked(&mut self, measured: &Measurement) {
        self.se_pos_all += measured.pos_err2;
        self.tracking.push(TrackedStep {
            feasible: measured.feasible,
            pos_err2: measured.pos_err2,
            rot_err2: measured.rot_err2,
        });
    }

    /// Counts the largest |acceleration| the plant had during a step (rad/s²).
    pub(super) fn plant_accel(&mut self, plant_accel_max: f64) {
        self.max_plant_accel = self.max_plant_accel.max(plant_accel_max);
    }

    /// Writes the tallied figures into `summary`; the tracking RMSE's window is `horizon`
    /// steps either side.
    pub(super) fn fill(&self, summary: &mut Summary, horizon: usize) {
        summary.solve_us = TimeStats::of(&self.solve_us);
        summary.solve_cpu_us = TimeStats::of(&self.solve_cpu_us);
        summary.deadline_misses = self.deadline_misses;
        summary.failed_steps = self.failed_steps;
        summary.work_budget_steps = self.work_budget_steps;
        summary.qp_iterations_max = self.qp_iterations_max;
        summary.sqp_iterations_max = self.sqp_iterations_max;
        summary.max_joint_accel = self.max_joint_accel;
        summary.max_plant_accel = self.max_plant_accel;
        summary.guard = self.guard.clone();
        let mut prediction = self.prediction.clone();
        if prediction.samples > 0 {
            let n = prediction.samples as f64;
            prediction.angle_rms_rad = (prediction.angle_rms_rad / n).sqrt();
            prediction.speed_rms = (prediction.speed_rms / n).sqrt();
        }
        summary.prediction_error = prediction;
        // Every feasible step: a window of none.
        let (se_pos, se_rot, n_feasible) = feasible_tracking(&self.tracking, 0);
        summary.feasible_steps = n_feasible;
        if n_feasible > 0 {
            summary.tracking_rmse_pos_feasible_m = Some((se_pos / n_feasible as f64).sqrt());
            summary.tracking_rmse_rot_feasible_deg = Some((se_rot / n_feasible as f64).sqrt());
        }
        let (se_pos, se_rot, n_track) = feasible_tracking(&self.tracking, horizon);
        summary.tracking_steps = n_track;
        if n_track > 0 {
            summary.tracking_rmse_pos_m = Some((se_pos / n_track as f64).sqrt());
            summary.tracking_rmse_rot_deg = Some((se_rot / n_track as f64).sqrt());
        }
        if !self.tracking.is_empty() {
            // Over the steps run: an interrupted run has fewer than it planned.
            summary.tracking_rmse_pos_all_m = (self.se_pos_all / self.tracking.len() as f64).sqrt();
        }
    }
}

/// Sums of squared position and angle errors over the steps whose reference is feasible
/// within `horizon` steps either side (and not in the first horizon), and their count.
fn feasible_tracking(steps: &[TrackedStep], horizon: usize) -> (f64, f64, usize) {
    let (mut pos, mut rot, mut count) = (0.0, 0.0, 0);
    for k in horizon..steps.len() {
        let window = &steps[k.saturating_sub(horizon)..(k + horizon + 1).min(steps.len())];
        if window.iter().all(|s| s.feasible) {
            pos += steps[k].pos_err2;
            rot += steps[k].rot_err2;
            count += 1;
        }
    }
    (pos, rot, count)
}
