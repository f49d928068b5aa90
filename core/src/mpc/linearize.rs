//! The QP of an SQP step: the problem linearized around the predicted states of the
//! current plan (Gauss–Newton Hessian, exact cost gradient, rows of every constraint).

use super::config::MpcConfig;
use super::node_rows::NodeStateRows;
use super::node_rows::RowKind;
use super::slacks::RowSlack;
use super::{merit, Mpc, Node, RobotState, FRAME_SLOTS, NUM_JOINTS, SLACKS_PER_NODE};
use crate::forecast::Pose;
use crate::kinematics::quaternion::align_sign;
use crate::kinematics::{ur_manipulability, Arm, JointFrames};
use crate::qp::QpProblem;
use crate::types::Joints;
use nalgebra::SMatrix;

impl Mpc {
    /// Predicts the states of the current plan and linearizes the problem around them into
    /// the solver's QP (in the plan change Δu and the absolute slacks). The slack columns
    /// are written per attempt by [`Mpc::lay_out_slacks`].
    ///
    /// The rows keep one sparsity for good (a row of node k reaches the inputs of nodes
    /// 0..k, and a slack column), so the solver is told so and spared scanning A for it;
    /// the first build writes the structure itself for the solver to scan (every Cartesian
    /// gradient entry set to one, since a true gradient entry can be exactly zero at one
    /// state and not at the next, and every slack column, since a QP with some of the
    /// slacks puts a row's slack in any of the first ones). A QP without slacks never reads
    /// those columns.
    ///
    /// With `hessian`, H is written too (the Gauss–Newton Hessian at this plan); without
    /// it, H stays the one in storage, that of an earlier linearization (see
    /// [`Mpc::step_observed`]), and only g, A and the bounds are new.
    pub(super) fn build_qp(&mut self, state: &RobotState, forecast: &[Pose], hessian: bool) {
        if !self.row_pattern_scanned {
            self.fill_qp(state, forecast, true, true);
            self.solver.scan_row_pattern();
            self.row_pattern_scanned = true;
        }
        self.fill_qp(state, forecast, false, hessian);
    }

    /// Writes H for the nodes' Gauss–Newton blocks as they are now (the pose terms, the
    /// joint speeds and inputs, the slacks' quadratic penalty).
    pub(super) fn write_hessian(&mut self) {
        let cfg = &self.config;
        let n = cfg.horizon;
        let nu = NUM_JOINTS * n;
        let nv = nu + SLACKS_PER_NODE * n;
        let qp = self.solver.problem_mut_same_pattern();
        add_pose_hessian(qp, &self.nodes[..n], cfg.ts);
        add_speed_and_input_hessian(qp, cfg, n);
        for s in nu..nv {
            qp.h[s][s] = cfg.slack_l2;
        }
    }

    /// [`Mpc::build_qp`]'s data; with `structural`, every Cartesian row's joint gradient
    /// replaced by ones (the rows' sparsity, not their values). Rows are cleared, and the
    /// constant joint rows written, on the structural pass only: every later pass writes
    /// the Cartesian rows' entries again and every row's bounds.
    fn fill_qp(&mut self, state: &RobotState, forecast: &[Pose], structural: bool, hessian: bool) {
        let cfg = &self.config;
        let n = cfg.horizon;
        let ts = cfg.ts;
        let nu = NUM_JOINTS * n;
        let nv = nu + SLACKS_PER_NODE * n;
        let m = cfg.qp_rows();
        // Sizes were validated against the capacity when the configuration was accepted.
        let _ = self.solver.set_dims(nv, m);
        if structural {
            self.row_values.set_model(n, ts);
        }
        // The merit evaluated this plan's kinematics already, unless it changed since.
        let cache = self
            .kinematics_valid
            .then_some(&self.kinematics[self.current]);
        self.kinematics_valid = false;
        predict_states(&mut self.nodes[..n], state, &self.plan[..n], ts);

        let qp = self.solver.problem_mut_same_pattern();
        if structural {
            clear_structure(qp, nu, nv, m);
        }
        qp.g[..nv].fill(0.0);

        // Rows, node by node; also the pose-error Hessian blocks and gradients.
        let mut rows = RowWriter {
            qp,
            row_values: &mut self.row_values,
            structural,
            ts,
            row: 0,
        };
        for k in 1..=n {
            let node = &mut self.nodes[k - 1];
            let frames = cached_frames(&self.arm, cache, k - 1, &node.theta);
            (node.w, node.grad) = pose_error_terms(cfg, &frames, &forecast[k - 1]);
            rows.node_rows(cfg, k, node, &frames);
        }
        debug_assert_eq!(rows.row, cfg.rows_per_node() * n);
        // The obstacle rows inside the first interval, after the node rows.
        for check in 1..=cfg.interval_checks {
            let (t, theta_t) =
                merit::interval_angles(cfg, &state.theta, &state.theta_dot, &self.plan[0], check);
            let frames = cached_frames(&self.arm, cache, n + check - 1, &theta_t);
            rows.interval_rows(cfg, t, &frames);
        }
        debug_assert_eq!(rows.row, m);

        let qp = rows.qp;
        add_pose_gradient(qp, &self.nodes[..n], ts);
        add_speed_and_input_gradient(qp, cfg, &self.nodes[..n], &self.plan[..n]);
        // The slacks: their L1 penalty, and s ≥ 0 (their quadratic one is H's).
        for s in nu..nv {
            qp.g[s] = cfg.slack_l1;
            qp.lb[s] = 0.0;
            qp.ub[s] = f64::INFINITY;
        }
        if hessian {
            self.write_hessian();
        }
    }
}

/// c(s) = Ts²(s − ½), the coefficient of an input in the angle change it causes s nodes
/// later.
#[inline]
pub(super) fn coeff(ts: f64, steps: usize) -> f64 {
    ts * ts * (steps as f64 - 0.5)
}

/// The predicted states of the nodes (node k + 1 in `nodes[k]`) under the plan's inputs
/// from `state`.
#[inline]
fn predict_states(nodes: &mut [Node], state: &RobotState, plan: &[Joints], ts: f64) {
    let mut theta = state.theta;
    let mut theta_dot = state.theta_dot;
    for (node, u) in nodes.iter_mut().zip(plan) {
        theta += theta_dot * ts + u * (0.5 * ts * ts);
        theta_dot += u * ts;
        node.theta = theta;
        node.theta_dot = theta_dot;
    }
}

/// Clears, on the structural pass, what the later passes do not write: H's slack rows and
/// columns, and A's rows (with a one in every slack column).
#[inline]
fn clear_structure<const N: usize, const M: usize>(
    qp: &mut QpProblem<N, M>,
    nu: usize,
    nv: usize,
    m: usize,
) {
    // Every entry of H's input block is written below, and the diagonal of its slack
    // block; nothing writes the rest of the slack rows and columns, so they stay zero
    // from the structural pass on.
    for r in nu..nv {
        qp.h[r][..nv].fill(0.0);
    }
    for r in 0..nu {
        qp.h[r][nu..nv].fill(0.0);
    }
    // Every row may hold its slack's coefficient in any slack column: a QP with only
    // some slacks puts them in the first ones (`lay_out_slacks` writes the values).
    for a in qp.a.iter_mut().take(m) {
        a[..nu].fill(0.0);
        a[nu..nv].fill(1.0);
    }
}

/// The Gauss–Newton Hessian block GᵀQG and the gradient GᵀQr of a node's pose error r
/// (position, then quaternion against the sign nearest the reference) at `frames`.
#[inline]
fn pose_error_terms(
    cfg: &MpcConfig,
    frames: &JointFrames,
    reference: &Pose,
) -> (SMatrix<f64, 6, 6>, Joints) {
    let jac = frames.geometric_jacobian();
    let q = align_sign(&frames.ee_quaternion(), &reference.orientation);
    let qjac = frames.quaternion_jacobian(&q);
    let mut g7 = SMatrix::<f64, 7, 6>::zeros();
    g7.fixed_view_mut::<3, 6>(0, 0)
        .copy_from(&jac.fixed_view::<3, 6>(0, 0));
    g7.fixed_view_mut::<4, 6>(3, 0).copy_from(&qjac);
    let p = frames.ee_position();
    let mut residual = nalgebra::SVector::<f64, 7>::zeros();
    for a in 0..3 {
        residual[a] = p[a] - reference.position[a];
    }
    for a in 0..4 {
        residual[3 + a] = q[a] - reference.orientation[a];
    }
    let weights = nalgebra::SVector::<f64, 7>::from(cfg.weight_pose);
    let weighted = SMatrix::<f64, 7, 6>::from_fn(|r, c| g7[(r, c)] * weights[r]);
    (g7.transpose() * weighted, weighted.transpose() * residual)
}

/// Writes the QP's constraint rows in their order, from row 0: each row's bounds, and its
/// coefficients where they change (the joint rows' on the structural pass only), its slack
/// and its kind (structural pass) for the solver's scans.
struct RowWriter<'a, const N: usize, const M: usize> {
    qp: &'a mut QpProblem<N, M>,
    row_values: &'a mut NodeStateRows,
    structural: bool,
    ts: f64,
    /// The next row to write.
    row: usize,
}

impl<const N: usize, const M: usize> RowWriter<'_, N, M> {
    /// The rows of node k (1-based) at its predicted state `node`, whose forward
    /// kinematics are `frames`: joint speeds, joint limits, then the Cartesian rows.
    #[inline]
    fn node_rows(&mut self, cfg: &MpcConfig, k: usize, node: &Node, frames: &JointFrames) {
        let ts = self.ts;
        let structural = self.structural;
        let slack_joint = SLACKS_PER_NODE * (k - 1);
        let slack_cart = slack_joint + 1;
        let node_theta = node.theta;
        let node_theta_dot = node.theta_dot;
        // Joint speed rows: θ̇_k + Ts Σ_{j<k} Δu_j within ±limit, softened by s_joint.
        // The joint rows' coefficients are the model's own and never change: only the
        // structural pass writes them, every pass their bounds.
        for i in 0..NUM_JOINTS {
            for side in [1.0, -1.0] {
                let row = self.row;
                if structural {
                    let a = &mut self.qp.a[row];
                    for j in 0..k {
                        a[j * NUM_JOINTS + i] = ts;
                    }
                    self.row_values.slacks[row] = RowSlack::new(slack_joint, -side);
                    let (node, joint) = ((k - 1) as u8, i as u8);
                    self.row_values
                        .set_kind(row, RowKind::Speed { node, joint });
                }
                set_one_sided(self.qp, row, side, cfg.speed_limit, node_theta_dot[i]);
                self.row += 1;
            }
        }
        // Joint limit rows: θ_k + Σ c(k−j) Δu_j within [lower, upper].
        for i in cfg.limited_joints() {
            for side in [1.0, -1.0] {
                let row = self.row;
                if structural {
                    let a = &mut self.qp.a[row];
                    for j in 0..k {
                        a[j * NUM_JOINTS + i] = coeff(ts, k - j);
                    }
                    self.row_values.slacks[row] = RowSlack::new(slack_joint, -side);
                    let (node, joint) = ((k - 1) as u8, i as u8);
                    self.row_values
                        .set_kind(row, RowKind::Angle { node, joint });
                }
                let bound = if side > 0.0 {
                    cfg.joint_upper[i]
                } else {
                    -cfg.joint_lower[i]
                };
                set_one_sided(self.qp, row, side, bound, node_theta[i]);
                self.row += 1;
            }
        }
        for_each_obstacle(cfg, frames, |gradient, margin| {
            self.cartesian_row(k, slack_cart, gradient, margin)
        });
        if cfg.min_manipulability > 0.0 {
            let man = ur_manipulability(&cfg.dh, frames);
            let sign = if man.det < 0.0 { -1.0 } else { 1.0 };
            let margin = sign * man.det - cfg.min_manipulability;
            self.cartesian_row(k, slack_cart, &(man.gradient * sign), margin);
        }
    }

    /// A Cartesian row of node k: value + ∇valueᵀ δθ_k + s_cart ≥ bound, written as the
    /// gradient's row through the angle changes and the bound −`margin`.
    #[inline]
    fn cartesian_row(&mut self, k: usize, slack: usize, gradient: &Joints, margin: f64) {
        let row = self.row;
        let gradient = if self.structural {
            &Joints::repeat(1.0)
        } else {
            gradient
        };
        let a = &mut self.qp.a[row];
        for j in 0..k {
            let c = coeff(self.ts, k - j);
            for i in 0..NUM_JOINTS {
                a[j * NUM_JOINTS + i] = c * gradient[i];
            }
        }
        if self.structural {
            self.row_values.slacks[row] = RowSlack::new(slack, 1.0);
            let node = (k - 1) as u8;
            self.row_values.set_kind(row, RowKind::Cartesian { node });
        }
        self.row_values.set_gradient(row, gradient);
        self.qp.lb_a[row] = -margin;
        self.qp.ub_a[row] = f64::INFINITY;
        self.row += 1;
    }

    /// The obstacle rows of one check inside the first interval, at time `t` into it with
    /// forward kinematics `frames`: θ(t) = θ₀ + θ̇₀t + u₀t²/2 there, so a row reaches the
    /// first node's inputs with coefficient t²/2, and shares node 1's Cartesian slack.
    #[inline]
    fn interval_rows(&mut self, cfg: &MpcConfig, t: f64, frames: &JointFrames) {
        let c = 0.5 * t * t;
        let slack_cart = 1;
        for_each_obstacle(cfg, frames, |gradient, margin| {
            let row = self.row;
            let a = &mut self.qp.a[row];
            for i in 0..NUM_JOINTS {
                a[i] = if self.structural {
                    1.0
                } else {
                    c * gradient[i]
                };
            }
            if self.structural {
                self.row_values.slacks[row] = RowSlack::new(slack_cart, 1.0);
                self.row_values.set_kind(row, RowKind::Dense);
            }
            self.qp.lb_a[row] = -margin;
            self.qp.ub_a[row] = f64::INFINITY;
            self.row += 1;
        });
    }
}

/// Adds the pose terms' gradient to g, in Δu through the scalar coefficients.
#[inline]
fn add_pose_gradient<const N: usize, const M: usize>(
    qp: &mut QpProblem<N, M>,
    nodes: &[Node],
    ts: f64,
) {
    let n = nodes.len();
    for k in 1..=n {
        let node = &nodes[k - 1];
        for j in 0..k {
            let cj = coeff(ts, k - j);
            for i in 0..NUM_JOINTS {
                qp.g[j * NUM_JOINTS + i] += cj * node.grad[i];
            }
        }
    }
}

/// Writes the pose terms into H's input block, in Δu through the scalar
/// coefficients. Block (j, l), j ≥ l, of the inputs of nodes j and l is
/// Σ_{k>j} c(k−j) c(k−l) W_k; c is linear, c(k−l) = c(k−j) + Ts²(j−l), so the block is
/// P_j + Ts²(j−l)·S_j with P_j = Σ_{k>j} c(k−j)² W_k and S_j = Σ_{k>j} c(k−j) W_k: two
/// sums per node instead of one per block, all of positive multiples of the PSD W_k (no
/// cancellation).
#[inline]
fn add_pose_hessian<const N: usize, const M: usize>(
    qp: &mut QpProblem<N, M>,
    nodes: &[Node],
    ts: f64,
) {
    let n = nodes.len();
    for j in 0..n {
        let mut p = SMatrix::<f64, 6, 6>::zeros();
        let mut s = SMatrix::<f64, 6, 6>::zeros();
        for k in j + 1..=n {
            let c = coeff(ts, k - j);
            let w = &nodes[k - 1].w;
            p += w * (c * c);
            s += w * c;
        }
        for l in 0..=j {
            let block = p + s * (ts * ts * (j - l) as f64);
            for a in 0..NUM_JOINTS {
                for b in 0..NUM_JOINTS {
                    qp.h[j * NUM_JOINTS + a][l * NUM_JOINTS + b] = block[(a, b)];
                    qp.h[l * NUM_JOINTS + b][j * NUM_JOINTS + a] = block[(a, b)];
                }
            }
        }
    }
}

/// Adds the joint speeds at the nodes and the inputs themselves to H's input block (after
/// [`add_pose_hessian`], which writes it).
#[inline]
fn add_speed_and_input_hessian<const N: usize, const M: usize>(
    qp: &mut QpProblem<N, M>,
    cfg: &MpcConfig,
    n: usize,
) {
    let ts = cfg.ts;
    let wv = cfg.weight_speed;
    let wu = cfg.weight_accel;
    for j in 0..n {
        for l in 0..n {
            let count = (n - j.max(l)) as f64;
            for i in 0..NUM_JOINTS {
                qp.h[j * NUM_JOINTS + i][l * NUM_JOINTS + i] += wv * ts * ts * count;
            }
        }
        for i in 0..NUM_JOINTS {
            let v = j * NUM_JOINTS + i;
            qp.h[v][v] += wu;
        }
    }
}

/// Adds the joint speeds at the nodes and the inputs themselves to g, and sets the
/// inputs' bounds (in Δu, around the plan).
#[inline]
fn add_speed_and_input_gradient<const N: usize, const M: usize>(
    qp: &mut QpProblem<N, M>,
    cfg: &MpcConfig,
    nodes: &[Node],
    plan: &[Joints],
) {
    let n = nodes.len();
    let ts = cfg.ts;
    let wv = cfg.weight_speed;
    let wu = cfg.weight_accel;
    for j in 0..n {
        let later_speed_sum = nodes[j..n]
            .iter()
            .fold(Joints::zeros(), |s, nd| s + nd.theta_dot);
        for i in 0..NUM_JOINTS {
            let v = j * NUM_JOINTS + i;
            qp.g[v] += wv * ts * later_speed_sum[i] + wu * plan[j][i];
            qp.lb[v] = -cfg.accel_limit - plan[j][i];
            qp.ub[v] = cfg.accel_limit - plan[j][i];
        }
    }
}

/// Writes row `row`'s bounds for `side · (value + a·Δ) − s ≤ bound` (side +1: an upper
/// limit; −1: a lower limit given as −lower).
fn set_one_sided<const N: usize, const M: usize>(
    qp: &mut QpProblem<N, M>,
    row: usize,
    side: f64,
    bound: f64,
    value: f64,
) {
    if side > 0.0 {
        // a·Δ − s ≤ upper − value
        qp.lb_a[row] = f64::NEG_INFINITY;
        qp.ub_a[row] = bound - value;
    } else {
        // a·Δ + s ≥ lower − value, with bound = −lower
        qp.lb_a[row] = -bound - value;
        qp.ub_a[row] = f64::INFINITY;
    }
}

/// Every Type-1 constraint (each plane against each Type-1 point), then every Type-2 one
/// (each ellipsoid against each Type-2 point), at the test points of `frames`: `row` gets
/// the margin's gradient in the joint angles and the margin (m or δ units, ≥ 0 when met),
/// in the order of the QP's rows. Inlined into its closures' caller: as a call it cost
/// 0.65 % more instructions per control step (measured).
#[inline(always)]
fn for_each_obstacle(cfg: &MpcConfig, frames: &JointFrames, mut row: impl FnMut(&Joints, f64)) {
    for plane in cfg.planes.iter() {
        for point in cfg.type1_points.iter() {
            let (pos, pj) = point.position_and_jacobian(frames);
            row(
                &-(pj.transpose() * plane.normal()),
                plane.margin(&pos) - point.radius,
            );
        }
    }
    for ellipsoid in cfg.ellipsoids.iter() {
        for point in cfg.type2_points.iter() {
            let (pos, pj) = point.position_and_jacobian(frames);
            row(
                &(pj.transpose() * ellipsoid.delta_gradient(&pos)),
                ellipsoid.delta(&pos) - 1.0,
            );
        }
    }
}

/// The forward kinematics at `theta`: entry `i` of `cache` when there is one (it was
/// evaluated at that very `theta`), else computed.
fn cached_frames(
    arm: &Arm,
    cache: Option<&[JointFrames; FRAME_SLOTS]>,
    i: usize,
    theta: &Joints,
) -> JointFrames {
    match cache {
        Some(frames) => {
            debug_assert!(frames[i] == arm.frames(theta), "stale kinematics {i}");
            frames[i]
        }
        None => arm.frames(theta),
    }
}
