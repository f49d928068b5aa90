//! The QP rows' values through the nodes' predicted states: every row of node k reaches
//! the inputs Δu_j (j < k) only through node k's joint angles or speeds, which the double
//! integrator accumulates in one pass over the nodes. The solver's scan for the most
//! violated row then costs a few products per row instead of one per input it reaches.

use super::config::MAX_HORIZON;
use super::QP_ROWS;
use crate::qp::RowValues;
use crate::types::{Joints, NUM_JOINTS};

/// What a QP row's input part is, in terms of one node's predicted state change.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum RowKind {
    /// Not expressed through a node's state (the checks inside the first interval): the
    /// solver multiplies it out.
    Dense,
    /// The speed change of `joint` at node `node + 1` (rad/s per unit of the inputs):
    /// Ts·Σ_{j ≤ node} Δu_j.
    Speed { node: u8, joint: u8 },
    /// The angle change of `joint` at node `node + 1` (rad): Σ_{j ≤ node} c(node + 1 − j) Δu_j
    /// with c(s) = Ts²(s − ½).
    Angle { node: u8, joint: u8 },
    /// A gradient (per joint angle, in the row's own unit) times the angle changes at
    /// node `node + 1`.
    Cartesian { node: u8 },
}

/// The row kinds of a QP built by the MPC, the Cartesian rows' gradients, and the node
/// states of the iterate the solver asks about.
#[derive(Clone)]
pub(super) struct NodeStateRows {
    kinds: [RowKind; QP_ROWS],
    gradients: [Joints; QP_ROWS],
    horizon: usize,
    ts: f64,
    speed: [Joints; MAX_HORIZON],
    angle: [Joints; MAX_HORIZON],
    /// Σ over the inputs of node k's speed coefficients squared (Ts² per input node).
    speed_norm_sq: [f64; MAX_HORIZON],
    /// The same for the angle coefficients c(s)².
    angle_norm_sq: [f64; MAX_HORIZON],
}

impl NodeStateRows {
    pub const fn new() -> Self {
        NodeStateRows {
            kinds: [RowKind::Dense; QP_ROWS],
            gradients: [Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); QP_ROWS],
            horizon: 0,
            ts: 0.0,
            speed: [Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); MAX_HORIZON],
            angle: [Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); MAX_HORIZON],
            speed_norm_sq: [0.0; MAX_HORIZON],
            angle_norm_sq: [0.0; MAX_HORIZON],
        }
    }

    /// The horizon (nodes) and sample time (s) of the QPs that follow.
    pub fn set_model(&mut self, horizon: usize, ts: f64) {
        self.horizon = horizon;
        self.ts = ts;
        let (mut speed, mut angle) = (0.0, 0.0);
        for k in 0..horizon {
            let c = ts * ts * (k as f64 + 0.5);
            speed += ts * ts;
            angle += c * c;
            self.speed_norm_sq[k] = speed;
            self.angle_norm_sq[k] = angle;
        }
    }

    /// Row `row` is of kind `kind`.
    pub fn set_kind(&mut self, row: usize, kind: RowKind) {
        self.kinds[row] = kind;
    }

    /// The gradient of Cartesian row `row`.
    pub fn set_gradient(&mut self, row: usize, gradient: &Joints) {
        self.gradients[row] = *gradient;
    }
}

impl RowValues for NodeStateRows {
    fn covered(&self) -> usize {
        NUM_JOINTS * self.horizon
    }

    fn prepare(&mut self, x: &[f64]) {
        let ts = self.ts;
        let mut speed = Joints::zeros();
        let mut angle = Joints::zeros();
        for k in 0..self.horizon {
            let u = Joints::from_column_slice(&x[k * NUM_JOINTS..(k + 1) * NUM_JOINTS]);
            angle += speed * ts + u * (0.5 * ts * ts);
            speed += u * ts;
            self.angle[k] = angle;
            self.speed[k] = speed;
        }
    }

    #[inline]
    fn value(&self, row: usize) -> Option<f64> {
        match self.kinds[row] {
            RowKind::Dense => None,
            RowKind::Speed { node, joint } => Some(self.speed[node as usize][joint as usize]),
            RowKind::Angle { node, joint } => Some(self.angle[node as usize][joint as usize]),
            RowKind::Cartesian { node } => {
                Some(self.gradients[row].dot(&self.angle[node as usize]))
            }
        }
    }

    #[inline]
    fn norm_squared(&self, row: usize) -> Option<f64> {
        match self.kinds[row] {
            RowKind::Dense => None,
            RowKind::Speed { node, .. } => Some(self.speed_norm_sq[node as usize]),
            RowKind::Angle { node, .. } => Some(self.angle_norm_sq[node as usize]),
            RowKind::Cartesian { node } => {
                Some(self.gradients[row].norm_squared() * self.angle_norm_sq[node as usize])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Mpc, RobotState};
    use super::*;
    use crate::forecast::Pose;
    use crate::mpc::config::MpcConfig;
    use crate::types::Vec3;

    #[test]
    fn node_state_values_equal_the_dense_rows() {
        let mut mpc = Mpc::new(MpcConfig::paper()).unwrap();
        let state = RobotState {
            theta: Joints::new(0.3, -1.1, 1.4, -1.9, -1.5, 0.2),
            theta_dot: Joints::new(0.2, -0.1, 0.3, 0.1, -0.2, 0.05),
        };
        // A reference under the table: the Cartesian rows have their real gradients.
        let pose = Pose {
            position: Vec3::new(0.45, 0.15, 0.05),
            orientation: nalgebra::Vector4::new(0.0, 1.0, 0.0, 0.0),
        };
        mpc.build_qp(&state, &[pose; 10]);
        let qp = mpc.solver.problem();
        let covered = mpc.row_values.covered();
        assert_eq!(covered, 60);
        // Inputs of either sign and several sizes, the slack columns ignored.
        let x: [f64; 60] = core::array::from_fn(|j| libm::sin(1.7 * j as f64 + 0.3) * 3.0);
        mpc.row_values.prepare(&x);
        let mut through_states = 0;
        for i in 0..qp.m() {
            let row = &qp.a[i][..covered];
            let dense: f64 = row.iter().zip(&x).map(|(a, x)| a * x).sum();
            let scale: f64 = row.iter().zip(&x).map(|(a, x)| libm::fabs(a * x)).sum();
            let norm_sq: f64 = row.iter().map(|a| a * a).sum();
            match (mpc.row_values.value(i), mpc.row_values.norm_squared(i)) {
                (Some(v), Some(s)) => {
                    assert!(
                        libm::fabs(v - dense) <= 1e-12 * (1.0 + scale),
                        "row {i}: {v} vs {dense}"
                    );
                    assert!(
                        libm::fabs(s - norm_sq) <= 1e-12 * norm_sq,
                        "row {i}: {s} vs {norm_sq}"
                    );
                    through_states += 1;
                }
                (None, None) => {}
                other => panic!("row {i}: value and norm disagree on the row's kind: {other:?}"),
            }
        }
        // Every node row goes through its states; only the interval checks' rows do not.
        let node_rows = mpc.config.rows_per_node() * mpc.config.horizon;
        assert_eq!(through_states, node_rows);
        assert!(node_rows < qp.m());
    }
}
