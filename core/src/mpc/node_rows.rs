//! The QP rows' values through the nodes' predicted states: every row of node k reaches
//! the inputs Δu_j (j < k) only through node k's joint angles or speeds, which the double
//! integrator accumulates in one pass over the nodes, and one slack. The solver's scan for
//! the most violated row then costs a few products per row instead of one per input it
//! reaches, and never reads the dense rows.

use super::config::{MAX_HORIZON, QP_ROWS, SLACKS_PER_NODE};
use super::slacks::{RowSlack, SlackSet};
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

/// Column of a slack the QP does not carry.
const ABSENT: u16 = u16::MAX;

/// A row's kind as stored, in the two indices the scan reads, so that its value is one
/// load or one dot product without a dispatch: component `joint` of node state vector
/// `vector` (speeds of nodes 1…N first, then angles from [`MAX_HORIZON`] on), or, with
/// `joint` at [`CARTESIAN`], the row's gradient times angle vector `vector`; `vector` at
/// [`DENSE`] for a row the solver multiplies out.
#[derive(Clone, Copy, Debug, PartialEq)]
struct StateRef {
    vector: u8,
    joint: u8,
}

/// [`StateRef::joint`] of a Cartesian row.
const CARTESIAN: u8 = NUM_JOINTS as u8;
/// [`StateRef::vector`] of a dense row.
const DENSE: u8 = u8::MAX;

impl StateRef {
    const DENSE: StateRef = StateRef {
        vector: DENSE,
        joint: CARTESIAN,
    };

    /// How the scan reads a row of kind `kind`.
    fn of(kind: RowKind) -> StateRef {
        match kind {
            RowKind::Dense => StateRef::DENSE,
            RowKind::Speed { node, joint } => StateRef {
                vector: node,
                joint,
            },
            RowKind::Angle { node, joint } => StateRef {
                vector: MAX_HORIZON as u8 + node,
                joint,
            },
            RowKind::Cartesian { node } => StateRef {
                vector: MAX_HORIZON as u8 + node,
                joint: CARTESIAN,
            },
        }
    }

    /// The kind [`StateRef::of`] stored.
    fn kind(self) -> RowKind {
        let h = MAX_HORIZON as u8;
        match (self.vector, self.joint) {
            (DENSE, _) => RowKind::Dense,
            (vector, CARTESIAN) => RowKind::Cartesian { node: vector - h },
            (vector, joint) if vector < h => RowKind::Speed {
                node: vector,
                joint,
            },
            (vector, joint) => RowKind::Angle {
                node: vector - h,
                joint,
            },
        }
    }
}

/// The row kinds of a QP built by the MPC, the Cartesian rows' gradients, the rows'
/// slacks and where the QP carries them, and the node states of the iterate the solver
/// asks about.
#[derive(Clone)]
pub(super) struct NodeStateRows {
    /// Each row's kind.
    refs: [StateRef; QP_ROWS],
    /// Each row's Σ a_ij² over its inputs (kept as kinds, gradients and the model change).
    input_norm_sq: [f64; QP_ROWS],
    gradients: [Joints; QP_ROWS],
    /// Each row's slack and its coefficient (set by the structural pass of `fill_qp`).
    pub slacks: [RowSlack; QP_ROWS],
    /// The QP variable of each slack in the current layout, or [`ABSENT`].
    slack_column: [u16; SLACKS_PER_NODE * MAX_HORIZON],
    /// The QP's variables: the inputs and the slacks of the layout.
    variables: usize,
    /// The layout carries at least one slack (without, the scan skips the slack terms).
    any_slack: bool,
    /// Each slack's value at the prepared iterate (0 when absent).
    slack_value: [f64; SLACKS_PER_NODE * MAX_HORIZON],
    /// Nodes of the QPs (N) and their sample time Ts (s).
    horizon: usize,
    ts: f64,
    /// Node k + 1's speed change (rad/s) at index k and its angle change (rad) at
    /// [`MAX_HORIZON`] + k, at the prepared iterate.
    states: [Joints; 2 * MAX_HORIZON],
    /// Σ over the inputs of node k's speed coefficients squared (Ts² per input node).
    speed_norm_sq: [f64; MAX_HORIZON],
    /// The same for the angle coefficients c(s)².
    angle_norm_sq: [f64; MAX_HORIZON],
}

impl NodeStateRows {
    pub const fn new() -> Self {
        NodeStateRows {
            refs: [StateRef::DENSE; QP_ROWS],
            input_norm_sq: [0.0; QP_ROWS],
            gradients: [Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); QP_ROWS],
            slacks: [RowSlack::NONE; QP_ROWS],
            slack_column: [ABSENT; SLACKS_PER_NODE * MAX_HORIZON],
            variables: 0,
            any_slack: false,
            slack_value: [0.0; SLACKS_PER_NODE * MAX_HORIZON],
            horizon: 0,
            ts: 0.0,
            states: [Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); 2 * MAX_HORIZON],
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
        for row in 0..QP_ROWS {
            self.input_norm_sq[row] = self.input_norm_squared_of(row);
        }
    }

    /// Σ a_ij² over row `row`'s inputs, from its kind (0 for a dense row, which the
    /// solver sums itself).
    fn input_norm_squared_of(&self, row: usize) -> f64 {
        match self.kind(row) {
            RowKind::Dense => 0.0,
            RowKind::Speed { node, .. } => self.speed_norm_sq[node as usize],
            RowKind::Angle { node, .. } => self.angle_norm_sq[node as usize],
            RowKind::Cartesian { node } => {
                self.gradients[row].norm_squared() * self.angle_norm_sq[node as usize]
            }
        }
    }

    /// The QP carries `slacks` after its `inputs` variables, in the order of
    /// [`SlackSet::column`].
    pub fn lay_out_slacks(&mut self, slacks: SlackSet, inputs: usize) {
        for (s, column) in self.slack_column.iter_mut().enumerate() {
            *column = slacks.column(s).map_or(ABSENT, |c| (inputs + c) as u16);
        }
        self.variables = inputs + slacks.len();
        self.any_slack = !slacks.is_empty();
    }

    /// The slack term of `row` at the prepared iterate, and its coefficient squared (both
    /// zero when the QP does not carry the slack).
    #[inline]
    fn slack_term(&self, row: usize) -> (f64, f64) {
        let entry = self.slacks[row];
        let s = entry.slack as usize;
        if self.slack_column[s] == ABSENT {
            (0.0, 0.0)
        } else {
            let c = entry.coefficient;
            (c * self.slack_value[s], c * c)
        }
    }

    /// Row `row` is of kind `kind`.
    pub fn set_kind(&mut self, row: usize, kind: RowKind) {
        self.refs[row] = StateRef::of(kind);
        self.input_norm_sq[row] = self.input_norm_squared_of(row);
    }

    /// What row `row` is.
    pub fn kind(&self, row: usize) -> RowKind {
        self.refs[row].kind()
    }

    /// The gradient of Cartesian row `row`.
    pub fn set_gradient(&mut self, row: usize, gradient: &Joints) {
        self.gradients[row] = *gradient;
        if let RowKind::Cartesian { node } = self.kind(row) {
            self.input_norm_sq[row] = gradient.norm_squared() * self.angle_norm_sq[node as usize];
        }
    }
}

/// The angle changes (rad) and speed changes (rad/s) at nodes 1, 2, … (index k − 1, as many
/// as `angle` and `speed` hold) that input changes `x` (rad/s², six per node from node 0)
/// cause through the double integrator: δθ̇_k = Ts Σ_{j<k} x_j and
/// δθ_k = Σ_{j<k} c(k−j) x_j, in one pass over the nodes.
pub(super) fn node_changes(x: &[f64], ts: f64, angle: &mut [Joints], speed: &mut [Joints]) {
    let mut s = Joints::zeros();
    let mut a = Joints::zeros();
    for (k, (angle, speed)) in angle.iter_mut().zip(speed.iter_mut()).enumerate() {
        let u = Joints::from_column_slice(&x[k * NUM_JOINTS..(k + 1) * NUM_JOINTS]);
        a += s * ts + u * (0.5 * ts * ts);
        s += u * ts;
        *angle = a;
        *speed = s;
    }
}

impl RowValues for NodeStateRows {
    fn variables(&self) -> usize {
        self.variables
    }

    fn prepare(&mut self, x: &[f64]) {
        let h = self.horizon;
        let (speed, angle) = self.states.split_at_mut(MAX_HORIZON);
        node_changes(x, self.ts, &mut angle[..h], &mut speed[..h]);
        if !self.any_slack {
            return;
        }
        for (value, &column) in self.slack_value.iter_mut().zip(&self.slack_column) {
            *value = if column == ABSENT {
                0.0
            } else {
                x[column as usize]
            };
        }
    }

    #[inline]
    fn value(&self, row: usize) -> Option<f64> {
        let r = self.refs[row];
        let inputs = if r.joint < CARTESIAN {
            self.states[r.vector as usize][r.joint as usize]
        } else if r.vector != DENSE {
            self.gradients[row].dot(&self.states[r.vector as usize])
        } else {
            return None;
        };
        if !self.any_slack {
            return Some(inputs);
        }
        Some(inputs + self.slack_term(row).0)
    }

    #[inline]
    fn norm_squared(&self, row: usize) -> Option<f64> {
        if self.refs[row].vector == DENSE {
            return None;
        }
        let inputs = self.input_norm_sq[row];
        if !self.any_slack {
            return Some(inputs);
        }
        Some(inputs + self.slack_term(row).1)
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Mpc, RobotState};
    use super::*;
    use crate::forecast::Pose;
    use crate::mpc::config::MpcConfig;
    use crate::mpc::QP_VARIABLES;
    use crate::types::Vec3;

    #[test]
    fn every_row_kind_is_stored_as_it_was_set() {
        let check = |kind: RowKind| assert_eq!(StateRef::of(kind).kind(), kind);
        check(RowKind::Dense);
        for node in 0..MAX_HORIZON as u8 {
            check(RowKind::Cartesian { node });
            for joint in 0..NUM_JOINTS as u8 {
                check(RowKind::Speed { node, joint });
                check(RowKind::Angle { node, joint });
            }
        }
    }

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
        mpc.build_qp(&state, &[pose; 10], true);
        // Three slacks (node 1's Cartesian, node 3's joint, node 7's Cartesian) in the QP.
        let slacks = SlackSet::one(1)
            .union(SlackSet::one(4))
            .union(SlackSet::one(13));
        mpc.lay_out_slacks(slacks);
        let with_slack = values_against_dense_rows(&mut mpc);
        assert_eq!(mpc.row_values.variables(), 63);
        // The rows of the three slacks' groups: node 3's joint rows (12 speed rows at
        // least) and the Cartesian rows of nodes 1 and 7 (7 each).
        assert!(with_slack >= 12 + 2 * 7, "{with_slack} rows with a slack");
        // No slack, at another state: the Cartesian rows' gradients (and norms) change.
        let state = RobotState {
            theta: Joints::new(-0.4, -1.6, 1.9, -1.2, -1.4, 0.6),
            theta_dot: Joints::new(-0.3, 0.2, -0.1, 0.4, 0.1, -0.2),
        };
        mpc.build_qp(&state, &[pose; 10], false);
        mpc.lay_out_slacks(SlackSet::NONE);
        assert_eq!(values_against_dense_rows(&mut mpc), 0);
        assert_eq!(mpc.row_values.variables(), 60);
    }

    /// Checks every row's value and squared norm through the node states against the QP's
    /// dense row, at an iterate of inputs of either sign and several sizes and small
    /// slacks; returns how many of the rows carry a slack.
    fn values_against_dense_rows(mpc: &mut Mpc) -> usize {
        let n = mpc.row_values.variables();
        assert_eq!(mpc.solver.problem().n(), n);
        let x: [f64; QP_VARIABLES] = core::array::from_fn(|j| match j {
            0..60 => libm::sin(1.7 * j as f64 + 0.3) * 3.0,
            _ => 0.01 * (j - 59) as f64,
        });
        mpc.row_values.prepare(&x[..n]);
        let qp = mpc.solver.problem();
        let mut with_slack = 0;
        let mut through_states = 0;
        for i in 0..qp.m() {
            let row = &qp.a[i][..n];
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
                    if row[60..].iter().any(|a| *a != 0.0) {
                        with_slack += 1;
                    }
                }
                (None, None) => {}
                other => panic!("row {i}: value and norm disagree on the row's kind: {other:?}"),
            }
        }
        // Every node row goes through its states; only the interval checks' rows do not.
        let node_rows = mpc.config.rows_per_node() * mpc.config.horizon;
        assert_eq!(through_states, node_rows);
        assert!(node_rows < qp.m());
        with_slack
    }
}
