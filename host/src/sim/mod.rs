//! The closed-loop simulation behind `teleop sim`: the core MPC driving the simulated UR5
//! (a lagging, acceleration-limited velocity servo, not the MPC's model) towards a hand
//! reference, with every figure a user checks the controller by.

pub mod emulated;

use crate::log_csv::{header, LogRow};
use crate::pacing::{rehearsal_lead, wait_for_sample, Pacing};
use crate::rt::thread_cpu_time;
use crate::scenario::{start_joints, Scenario};
use anyhow::Context;
use emulated::EmulatedArm;
use serde::Serialize;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use teleop_core::forecast::{HandPredictor, LinearExtrapolation, Pose};
use teleop_core::kinematics::quaternion::angle_between;
use teleop_core::kinematics::ur_manipulability;
use teleop_core::mpc::{Mpc, MpcConfig, MpcQpSolver, MpcStatus, RobotState, MAX_HORIZON};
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

/// One control step of the log.
#[derive(Clone, Debug, Serialize)]
pub struct StepRecord {
    /// Time at the start of the step (s).
    pub t: f64,
    /// Hand reference at t.
    pub reference: [f64; 7],
    /// Measured end-effector pose at t (p, then q aligned with the reference's sign).
    pub ee: [f64; 7],
    /// Measured joint angles (rad).
    pub theta: [f64; 6],
    /// Measured joint speeds (rad/s).
    pub theta_dot: [f64; 6],
    /// Planned acceleration applied over the step (rad/s²).
    pub u: [f64; 6],
    /// Largest |acceleration| the plant actually had during the step (rad/s²).
    pub plant_accel_max: f64,
    /// z of every Type-1 test point (m).
    pub type1_z: Vec<f64>,
    /// δ of every Type-2 test point against the first ellipsoid.
    pub type2_delta: Vec<f64>,
    /// z the end effector would have under perfect tracking (the reference's z, m).
    pub ref_z: f64,
    /// δ the end effector would have under perfect tracking.
    pub ref_delta: f64,
    /// |det J| (m³).
    pub det_j: f64,
    /// Largest slack of the plan.
    pub slack: f64,
    /// Wall time of the MPC step (µs).
    pub solve_us: f64,
    /// CPU time of the controller thread over the same computation (µs): below
    /// `solve_us` by the time the thread was not running. Not in `log.csv`.
    pub solve_cpu_us: f64,
    /// SQP steps.
    pub sqp_iterations: u32,
    /// QP iterations summed over the SQP steps.
    pub qp_iterations: u32,
    /// QP work of the step in the units of the MPC's work budget (a soft QP's working-set
    /// change counts 1.5). Not in `log.csv`.
    pub qp_work: u32,
    /// How the optimization ended.
    pub status: &'static str,
}

impl StepRecord {
    /// The record as a row of `log.csv`.
    pub fn log_row(&self) -> LogRow<'_> {
        LogRow {
            t: self.t,
            reference: Some(self.reference),
            ee: Some(self.ee),
            theta: Some(self.theta),
            theta_dot: Some(self.theta_dot),
            u: Some(self.u),
            plant_accel_max: Some(self.plant_accel_max),
            type1_z: Some(&self.type1_z),
            type2_delta: Some(&self.type2_delta),
            ref_z: Some(self.ref_z),
            ref_delta: Some(self.ref_delta),
            det_j: Some(self.det_j),
            slack: Some(self.slack),
            solve_us: Some(self.solve_us),
            sqp_iterations: Some(self.sqp_iterations),
            qp_iterations: Some(self.qp_iterations),
            status: Some(self.status),
        }
    }
}

/// Writes a simulation's records as `log.csv` (what `teleop sim` writes).
pub fn write_log(path: &Path, log: &[StepRecord]) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = BufWriter::new(file);
    let n1 = log.first().map(|r| r.type1_z.len()).unwrap_or(0);
    let n2 = log.first().map(|r| r.type2_delta.len()).unwrap_or(0);
    writeln!(w, "{}", header(n1, n2).join(","))?;
    for r in log {
        r.log_row().write_fields(&mut w, n1, n2)?;
        writeln!(w)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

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

/// Control steps whose records are reserved before a run (ten minutes of samples); a
/// longer run's storage grows as it goes.
const RESERVED_STEPS: usize = 6000;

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
    fn new_lower(bound: f64) -> Self {
        ConstraintRecord {
            worst: f64::INFINITY,
            bound,
            ..Default::default()
        }
    }
    fn new_upper(bound: f64) -> Self {
        ConstraintRecord {
            worst: f64::NEG_INFINITY,
            bound,
            ..Default::default()
        }
    }
    /// Records a value of a lower-bounded quantity held for `dt` seconds.
    fn lower(&mut self, value: f64, dt: f64) {
        self.worst = self.worst.min(value);
        if value < self.bound {
            self.worst_violation = self.worst_violation.max(self.bound - value);
            self.time_violated_s += dt;
        }
    }
    /// Records a value of an upper-bounded quantity.
    fn upper(&mut self, value: f64, dt: f64) {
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
    /// Highest |u| the MPC commanded (rad/s²).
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
    pub constraints: std::collections::BTreeMap<String, ConstraintRecord>,
}

/// The result of a run.
pub struct SimResult {
    /// One record per control step.
    pub log: Vec<StepRecord>,
    /// The figures.
    pub summary: Summary,
}

fn pose_array(p: &Pose) -> [f64; 7] {
    let (x, q) = (p.position, p.orientation);
    [x[0], x[1], x[2], q[0], q[1], q[2], q[3]]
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
    let mut predictor = LinearExtrapolation::default();
    let mut forecast = [scenario.pose(0.0); MAX_HORIZON];
    let mut log = Vec::with_capacity(reserved);
    let mut summary = Summary {
        scenario: scenario.name(),
        ..Default::default()
    };
    let mut cons: std::collections::BTreeMap<String, ConstraintRecord> = Default::default();
    for (i, _) in cfg.type1_points.iter().enumerate() {
        cons.insert(
            format!("type1_z_p{}", i + 1),
            ConstraintRecord::new_lower(cfg.type1_points[i].radius),
        );
    }
    for (i, _) in cfg.type2_points.iter().enumerate() {
        cons.insert(
            format!("type2_delta_p{}", i + 1),
            ConstraintRecord::new_lower(1.0),
        );
    }
    cons.insert(
        "joint_speed".into(),
        ConstraintRecord::new_upper(cfg.speed_limit),
    );
    cons.insert(
        "joint_accel".into(),
        ConstraintRecord::new_upper(cfg.accel_limit),
    );
    for i in cfg.limited_joints() {
        if cfg.joint_upper[i].is_finite() {
            cons.insert(
                format!("theta{}_upper", i + 1),
                ConstraintRecord::new_upper(cfg.joint_upper[i]),
            );
        }
        if cfg.joint_lower[i].is_finite() {
            cons.insert(
                format!("theta{}_lower", i + 1),
                ConstraintRecord::new_lower(cfg.joint_lower[i]),
            );
        }
    }
    cons.insert(
        "manipulability".into(),
        ConstraintRecord::new_lower(cfg.min_manipulability),
    );

    let table = cfg.planes.first().copied();
    let ellipsoid = cfg.ellipsoids.first().copied();
    let mut times = Vec::with_capacity(reserved);
    let mut cpu_times = Vec::with_capacity(reserved);
    let mut se_pos_all = 0.0;
    // Per step: was the reference feasible, and the squared position and angle errors.
    let mut tracking: Vec<(bool, f64, f64)> = Vec::with_capacity(reserved);
    let sub = options.checks_per_step.max(1);
    // The last step's state and forecast, for the next rehearsal.
    let mut rehearsal: Option<(RobotState, [Pose; MAX_HORIZON])> = None;
    let mut next_step = Instant::now();
    let period = std::time::Duration::from_secs_f64(ts);
    let lead = rehearsal_lead(ts);
    for step in 0..steps {
        if options
            .stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
        {
            summary.interrupted = true;
            break;
        }
        let t = step as f64 * ts;
        let state = RobotState {
            theta: plant.q(),
            theta_dot: plant.qd(),
        };
        let mut rehearse_last = || match (&rehearsal, options.rehearse) {
            (Some((s, f)), true) => {
                mpc.rehearse(s, &f[..cfg.horizon]);
                true
            }
            _ => false,
        };
        if options.pacing.waits(step) {
            // The step (and its rehearsal) waits as the live loop's does.
            wait_for_sample(next_step, lead, rehearse_last);
            next_step = next_step.max(Instant::now()) + period;
        } else {
            rehearse_last();
            next_step = Instant::now() + period;
        }
        let reference = scenario.pose(t);
        predictor.observe(t, &reference);
        predictor.forecast(ts, &mut forecast[..cfg.horizon]);
        if options.rehearse {
            rehearsal = Some((state, forecast));
        }
        let cpu_started = thread_cpu_time();
        let started = Instant::now();
        let report = mpc.step_observed(&state, &forecast[..cfg.horizon], on_qp);
        let solve_us = started.elapsed().as_secs_f64() * 1e6;
        let solve_cpu_us = match (cpu_started, thread_cpu_time()) {
            (Some(a), Some(b)) => b.saturating_sub(a).as_secs_f64() * 1e6,
            _ => solve_us,
        };
        cpu_times.push(solve_cpu_us);
        times.push(solve_us);
        if solve_us > ts * 1e6 {
            summary.deadline_misses += 1;
        }
        if !report.status.is_ok() {
            summary.failed_steps += 1;
        }
        if report.status == MpcStatus::WorkBudget {
            summary.work_budget_steps += 1;
        }
        plant.speedj(report.speed_command, cfg.accel_limit);

        // Measurements at the start of the step (logged) ...
        let frames = arm.frames(&state.theta);
        let ee_q = teleop_core::kinematics::quaternion::align_sign(
            &frames.ee_quaternion(),
            &reference.orientation,
        );
        let ee = Pose::new(frames.ee_position(), ee_q);
        let type1_z: Vec<f64> = cfg
            .type1_points
            .iter()
            .map(|p| p.position(&frames)[2])
            .collect();
        let type2_delta: Vec<f64> = match &ellipsoid {
            Some(e) => cfg
                .type2_points
                .iter()
                .map(|p| e.delta(&p.position(&frames)))
                .collect(),
            None => Vec::new(),
        };
        let det_j = ur_manipulability(&cfg.dh, &frames).det.abs();
        let ref_z = reference.position[2];
        let ref_delta = ellipsoid
            .map(|e| e.delta(&reference.position))
            .unwrap_or(f64::INFINITY);
        let ee_radius = cfg.type1_points.last().map(|p| p.radius).unwrap_or(0.0);
        let feasible = table
            .map(|h| h.margin(&reference.position) >= ee_radius)
            .unwrap_or(true)
            && ref_delta >= 1.0;
        let pos_err2 = (ee.position - reference.position).norm_squared();
        se_pos_all += pos_err2;
        let rot_err2 = angle_between(&ee.orientation, &reference.orientation)
            .to_degrees()
            .powi(2);
        tracking.push((feasible, pos_err2, rot_err2));
        summary.max_joint_accel = summary.max_joint_accel.max(report.accel.amax());
        cons.get_mut("joint_accel")
            .unwrap()
            .upper(report.accel.amax(), ts);

        // ... and the continuously moving plant checked `sub` times during the step.
        let mut plant_accel_max = 0.0f64;
        let dt = ts / sub as f64;
        for _ in 0..sub {
            plant.advance(dt);
            plant_accel_max = plant_accel_max.max(plant.peak_accel());
            let q = plant.q();
            let qd = plant.qd();
            let f = arm.frames(&q);
            for (i, p) in cfg.type1_points.iter().enumerate() {
                let z = p.position(&f)[2];
                summary.min_type1_z_m = if step == 0 && i == 0 && summary.min_type1_z_m == 0.0 {
                    z
                } else {
                    summary.min_type1_z_m.min(z)
                };
                cons.get_mut(&format!("type1_z_p{}", i + 1))
                    .unwrap()
                    .lower(z, dt);
            }
            if let Some(e) = &ellipsoid {
                for (i, p) in cfg.type2_points.iter().enumerate() {
                    let d = e.delta(&p.position(&f));
                    cons.get_mut(&format!("type2_delta_p{}", i + 1))
                        .unwrap()
                        .lower(d, dt);
                }
            }
            cons.get_mut("joint_speed").unwrap().upper(qd.amax(), dt);
            for i in cfg.limited_joints() {
                if let Some(c) = cons.get_mut(&format!("theta{}_upper", i + 1)) {
                    c.upper(q[i], dt);
                }
                if let Some(c) = cons.get_mut(&format!("theta{}_lower", i + 1)) {
                    c.lower(q[i], dt);
                }
            }
            let det = ur_manipulability(&cfg.dh, &f).det.abs();
            cons.get_mut("manipulability").unwrap().lower(det, dt);
        }
        summary.max_plant_accel = summary.max_plant_accel.max(plant_accel_max);
        summary.qp_iterations_max = summary.qp_iterations_max.max(report.qp_iterations);
        summary.sqp_iterations_max = summary.sqp_iterations_max.max(report.sqp_iterations);

        let record = StepRecord {
            t,
            reference: pose_array(&reference),
            ee: pose_array(&ee),
            theta: state.theta.into(),
            theta_dot: state.theta_dot.into(),
            u: report.accel.into(),
            plant_accel_max,
            type1_z,
            type2_delta,
            ref_z,
            ref_delta,
            det_j,
            slack: report.max_slack,
            solve_us,
            solve_cpu_us,
            sqp_iterations: report.sqp_iterations,
            qp_iterations: report.qp_iterations,
            qp_work: report.qp_work,
            status: report.status.as_str(),
        };
        on_step(&record);
        log.push(record);
    }
    summary.steps = log.len();
    summary.ur_link_errors = plant.link_errors();
    summary.arm = match options.arm {
        SimArm::InProcess => "in-process".into(),
        SimArm::Emulator(v) => format!("emulator {v}"),
    };
    summary.solve_us = TimeStats::of(&times);
    summary.solve_cpu_us = TimeStats::of(&cpu_times);
    // Every feasible step: a window of none.
    let (se_pos, se_rot, n_feasible) = feasible_tracking(&tracking, 0);
    summary.feasible_steps = n_feasible;
    if n_feasible > 0 {
        summary.tracking_rmse_pos_feasible_m = Some((se_pos / n_feasible as f64).sqrt());
        summary.tracking_rmse_rot_feasible_deg = Some((se_rot / n_feasible as f64).sqrt());
    }
    let (se_pos, se_rot, n_track) = feasible_tracking(&tracking, cfg.horizon);
    summary.tracking_steps = n_track;
    if n_track > 0 {
        summary.tracking_rmse_pos_m = Some((se_pos / n_track as f64).sqrt());
        summary.tracking_rmse_rot_deg = Some((se_rot / n_track as f64).sqrt());
    }
    if !log.is_empty() {
        // Over the steps run: an interrupted run has fewer than it planned.
        summary.tracking_rmse_pos_all_m = (se_pos_all / log.len() as f64).sqrt();
    }
    let worst = |prefix: &str| {
        cons.iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, c)| c.worst)
            .fold(f64::INFINITY, f64::min)
    };
    summary.min_type1_z_m = worst("type1_z");
    summary.min_type2_delta = worst("type2_delta");
    summary.min_det_j = cons["manipulability"].worst;
    summary.max_joint_speed = cons["joint_speed"].worst;
    summary.constraints = cons;
    Ok(SimResult { log, summary })
}

/// Sums of squared position and angle errors over the steps whose reference is feasible
/// within `horizon` steps either side (and not in the first horizon), and their count.
fn feasible_tracking(steps: &[(bool, f64, f64)], horizon: usize) -> (f64, f64, usize) {
    let (mut pos, mut rot, mut count) = (0.0, 0.0, 0);
    for k in horizon..steps.len() {
        let window = &steps[k.saturating_sub(horizon)..(k + horizon + 1).min(steps.len())];
        if window.iter().all(|s| s.0) {
            pos += steps[k].1;
            rot += steps[k].2;
            count += 1;
        }
    }
    (pos, rot, count)
}
