//! `log.csv`: one record per control step, measured at the step's start.

use super::measurement::Measurement;
use super::solve::ControlStep;
use crate::log_csv::{header, LogRow};
use anyhow::Context;
use serde::Serialize;
use std::io::{BufWriter, Write};
use std::path::Path;
use teleop_core::forecast::Pose;
use teleop_core::guard::GuardAction;
use teleop_core::mpc::{MpcStatus, RobotState};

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
    /// Acceleration commanded over the step (rad/s²): the plan's first input as the
    /// command guard let it through.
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
    #[serde(serialize_with = "status_name")]
    pub status: MpcStatus,
    /// What the command guard did to the step's command.
    #[serde(serialize_with = "guard_name")]
    pub guard: GuardAction,
}

impl StepRecord {
    /// The record of the step at `t`: the `reference` and the `measured` figures at its
    /// start, at `state`; what the `control` step computed; `plant_accel_max` during the
    /// step.
    pub(super) fn of_step(
        t: f64,
        reference: &Pose,
        state: &RobotState,
        measured: Measurement,
        control: &ControlStep,
        plant_accel_max: f64,
    ) -> Self {
        let (report, sent, time) = (&control.report, &control.sent, &control.time);
        StepRecord {
            t,
            reference: pose_array(reference),
            ee: pose_array(&measured.ee),
            theta: state.theta.into(),
            theta_dot: state.theta_dot.into(),
            u: sent.accel.into(),
            plant_accel_max,
            type1_z: measured.type1_z,
            type2_delta: measured.type2_delta,
            ref_z: measured.ref_z,
            ref_delta: measured.ref_delta,
            det_j: measured.det_j,
            slack: report.max_slack,
            solve_us: time.wall_us,
            solve_cpu_us: time.cpu_us,
            sqp_iterations: report.sqp_iterations,
            qp_iterations: report.qp_iterations,
            qp_work: report.qp_work,
            status: report.status,
            guard: sent.action,
        }
    }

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
            status: Some(self.status.as_str()),
            guard: Some(self.guard.as_str()),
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

/// A pose as the log writes it: p, then q (w, x, y, z).
fn pose_array(p: &Pose) -> [f64; 7] {
    let (x, q) = (p.position, p.orientation);
    [x[0], x[1], x[2], q[0], q[1], q[2], q[3]]
}

/// Serializes a guard action by its log name.
fn guard_name<S: serde::Serializer>(action: &GuardAction, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(action.as_str())
}

/// Serializes a status by its log name.
fn status_name<S: serde::Serializer>(status: &MpcStatus, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(status.as_str())
}
