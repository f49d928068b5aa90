//! The constraints of the MPC's problem checked on the simulated arm as it moves: every
//! constraint's worst value, worst violation and time in violation over the run.

use super::summary::{ConstraintRecord, Summary};
use std::collections::BTreeMap;
use teleop_core::kinematics::{ur_manipulability, Arm};
use teleop_core::mpc::MpcConfig;
use teleop_core::types::{Joints, NUM_JOINTS};

/// The records of every constraint of an [`MpcConfig`], fed the plant's states as the arm
/// moves and the MPC's commands as they are given. In `summary.json` they become the
/// `constraints` map, keyed by [`ConstraintMonitor::records`]' names.
pub(super) struct ConstraintMonitor<'a> {
    cfg: &'a MpcConfig,
    arm: Arm,
    /// z of each Type-1 test point (m), above its radius.
    type1_z: Vec<ConstraintRecord>,
    /// δ of each Type-2 test point against the first ellipsoid, at least 1.
    type2_delta: Vec<ConstraintRecord>,
    /// Largest |θ̇| of any joint (rad/s).
    joint_speed: ConstraintRecord,
    /// Largest |u| the MPC commanded (rad/s²).
    joint_accel: ConstraintRecord,
    /// θ of each joint with a finite upper limit (rad).
    theta_upper: [Option<ConstraintRecord>; NUM_JOINTS],
    /// θ of each joint with a finite lower limit (rad).
    theta_lower: [Option<ConstraintRecord>; NUM_JOINTS],
    /// |det J| (m³).
    manipulability: ConstraintRecord,
}

impl<'a> ConstraintMonitor<'a> {
    /// The records of `cfg`'s constraints on `arm` (the MPC's kinematics), before any
    /// state.
    pub(super) fn new(cfg: &'a MpcConfig, arm: Arm) -> Self {
        let bounded = |bound: f64, record: fn(f64) -> ConstraintRecord| {
            bound.is_finite().then(|| record(bound))
        };
        ConstraintMonitor {
            cfg,
            arm,
            type1_z: cfg
                .type1_points
                .iter()
                .map(|p| ConstraintRecord::new_lower(p.radius))
                .collect(),
            type2_delta: cfg
                .type2_points
                .iter()
                .map(|_| ConstraintRecord::new_lower(1.0))
                .collect(),
            joint_speed: ConstraintRecord::new_upper(cfg.speed_limit),
            joint_accel: ConstraintRecord::new_upper(cfg.accel_limit),
            theta_upper: std::array::from_fn(|i| {
                bounded(cfg.joint_upper[i], ConstraintRecord::new_upper)
            }),
            theta_lower: std::array::from_fn(|i| {
                bounded(cfg.joint_lower[i], ConstraintRecord::new_lower)
            }),
            manipulability: ConstraintRecord::new_lower(cfg.min_manipulability),
        }
    }

    /// Records the largest |acceleration| the MPC commanded for a step of `ts` seconds.
    pub(super) fn command(&mut self, accel_max: f64, ts: f64) {
        self.joint_accel.upper(accel_max, ts);
    }

    /// Checks the plant's state, angles `q` and speeds `qd`, held for `dt` seconds.
    pub(super) fn check(&mut self, q: &Joints, qd: &Joints, dt: f64) {
        let cfg = self.cfg;
        let frames = self.arm.frames(q);
        for (record, p) in self.type1_z.iter_mut().zip(&cfg.type1_points) {
            record.lower(p.position(&frames)[2], dt);
        }
        if let Some(e) = cfg.ellipsoids.first() {
            for (record, p) in self.type2_delta.iter_mut().zip(&cfg.type2_points) {
                record.lower(e.delta(&p.position(&frames)), dt);
            }
        }
        self.joint_speed.upper(qd.amax(), dt);
        for i in 0..NUM_JOINTS {
            if let Some(record) = &mut self.theta_upper[i] {
                record.upper(q[i], dt);
            }
            if let Some(record) = &mut self.theta_lower[i] {
                record.lower(q[i], dt);
            }
        }
        let det = ur_manipulability(&cfg.dh, &frames).det.abs();
        self.manipulability.lower(det, dt);
    }

    /// Writes the worst figures (lowest z and δ of any test point, lowest |det J|, highest
    /// |θ̇|) and every record into `summary`.
    pub(super) fn fill(self, summary: &mut Summary) {
        // Over the test points in their order, which is also their names' order in the map
        // (a configuration has at most MAX_TEST_POINTS = 4 of each).
        let lowest = |records: &[ConstraintRecord]| {
            records
                .iter()
                .map(|c| c.worst)
                .fold(f64::INFINITY, f64::min)
        };
        summary.min_type1_z_m = lowest(&self.type1_z);
        summary.min_type2_delta = lowest(&self.type2_delta);
        summary.min_det_j = self.manipulability.worst;
        summary.max_joint_speed = self.joint_speed.worst;
        summary.constraints = self.records();
    }

    /// Every record by name: `type1_z_p<k>` and `type2_delta_p<k>` (test point k, from 1),
    /// `joint_speed`, `joint_accel`, `theta<j>_upper` and `theta<j>_lower` (joint j, from
    /// 1, where the limit is finite) and `manipulability`.
    fn records(self) -> BTreeMap<String, ConstraintRecord> {
        let mut map = BTreeMap::new();
        for (i, record) in self.type1_z.into_iter().enumerate() {
            map.insert(format!("type1_z_p{}", i + 1), record);
        }
        for (i, record) in self.type2_delta.into_iter().enumerate() {
            map.insert(format!("type2_delta_p{}", i + 1), record);
        }
        map.insert("joint_speed".into(), self.joint_speed);
        map.insert("joint_accel".into(), self.joint_accel);
        for (i, record) in self.theta_upper.into_iter().enumerate() {
            if let Some(record) = record {
                map.insert(format!("theta{}_upper", i + 1), record);
            }
        }
        for (i, record) in self.theta_lower.into_iter().enumerate() {
            if let Some(record) = record {
                map.insert(format!("theta{}_lower", i + 1), record);
            }
        }
        map.insert("manipulability".into(), self.manipulability);
        map
    }
}
