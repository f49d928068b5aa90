//! What a step measures at its start, at the state the MPC plans from: the figures
//! `log.csv` shows of the step and its tracking error.

use teleop_core::forecast::Pose;
use teleop_core::kinematics::quaternion::{align_sign, angle_between};
use teleop_core::kinematics::{ur_manipulability, Arm};
use teleop_core::mpc::{MpcConfig, RobotState};

/// The arm and the hand reference at the start of a step.
pub(super) struct Measurement {
    /// End-effector pose (its quaternion aligned with the reference's sign).
    pub ee: Pose,
    /// z of every Type-1 test point (m).
    pub type1_z: Vec<f64>,
    /// δ of every Type-2 test point against the first ellipsoid (none without one).
    pub type2_delta: Vec<f64>,
    /// |det J| (m³).
    pub det_j: f64,
    /// The reference's z (m): the end effector's under perfect tracking.
    pub ref_z: f64,
    /// The reference's δ against the first ellipsoid (∞ without one).
    pub ref_delta: f64,
    /// The reference meets the table constraint (at the end effector's radius) and the
    /// case constraint: perfect tracking would be feasible.
    pub feasible: bool,
    /// Squared position error (m²).
    pub pos_err2: f64,
    /// Squared angle error (deg²).
    pub rot_err2: f64,
}

impl Measurement {
    /// Measures `state` of `arm` (the MPC's kinematics) against `reference`, with `cfg`'s
    /// test points and obstacles.
    pub(super) fn at(cfg: &MpcConfig, arm: &Arm, state: &RobotState, reference: &Pose) -> Self {
        let table = cfg.planes.first();
        let ellipsoid = cfg.ellipsoids.first();
        let frames = arm.frames(&state.theta);
        let ee_q = align_sign(&frames.ee_quaternion(), &reference.orientation);
        let ee = Pose::new(frames.ee_position(), ee_q);
        let type1_z = cfg
            .type1_points
            .iter()
            .map(|p| p.position(&frames)[2])
            .collect();
        let type2_delta = match ellipsoid {
            Some(e) => cfg
                .type2_points
                .iter()
                .map(|p| e.delta(&p.position(&frames)))
                .collect(),
            None => Vec::new(),
        };
        let det_j = ur_manipulability(&cfg.dh, &frames).det.abs();
        let ref_delta = ellipsoid
            .map(|e| e.delta(&reference.position))
            .unwrap_or(f64::INFINITY);
        let ee_radius = cfg.type1_points.last().map(|p| p.radius).unwrap_or(0.0);
        let feasible = table
            .map(|h| h.margin(&reference.position) >= ee_radius)
            .unwrap_or(true)
            && ref_delta >= 1.0;
        let pos_err2 = (ee.position - reference.position).norm_squared();
        let rot_err2 = angle_between(&ee.orientation, &reference.orientation)
            .to_degrees()
            .powi(2);
        Measurement {
            ee,
            type1_z,
            type2_delta,
            det_j,
            ref_z: reference.position[2],
            ref_delta,
            feasible,
            pos_err2,
            rot_err2,
        }
    }
}
