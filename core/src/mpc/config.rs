//! The MPC problem's numbers: horizon, weights, limits, obstacles and test points.

use crate::forecast::Pose;
use crate::kinematics::DhTable;
use crate::obstacles::{paper_case_ellipsoid, paper_table, Ellipsoid, HalfSpace};
use crate::qp::Settings;
use crate::test_points::{TestPoint, PAPER_TYPE1_POINTS, PAPER_TYPE2_POINTS};
use crate::types::{Joints, NUM_JOINTS};
use core::f64::consts::PI;
use heapless::Vec as FixedVec;

/// Longest horizon (nodes) the fixed storage holds.
pub const MAX_HORIZON: usize = 12;
/// Most Type-1 test points, Type-2 test points, planes and ellipsoids.
pub const MAX_TEST_POINTS: usize = 4;
/// Most Type-1 planes.
pub const MAX_PLANES: usize = 4;
/// Most checks inside the first interval ([`MpcConfig::interval_checks`]).
pub const MAX_INTERVAL_CHECKS: usize = 4;
/// Most halvings of a line search ([`MpcConfig::max_step_halvings`]): 2⁻⁶⁰ of a step is
/// below the rounding of any plan, and more would only cost time.
pub const MAX_STEP_HALVINGS: u32 = 60;
/// Most Type-2 obstacles.
pub const MAX_ELLIPSOIDS: usize = 2;
/// Most constraint rows per node.
pub const MAX_ROWS_PER_NODE: usize = 24;
/// Slack variables per node (joint group, Cartesian group).
pub(crate) const SLACKS_PER_NODE: usize = 2;
/// QP capacity: variables (inputs and slacks of the longest horizon).
pub const QP_VARIABLES: usize = (NUM_JOINTS + SLACKS_PER_NODE) * MAX_HORIZON;
/// QP capacity: rows (those of every node, and as many again for the checks inside the
/// first interval).
pub const QP_ROWS: usize = MAX_ROWS_PER_NODE * (MAX_HORIZON + 1);

/// Everything that defines the MPC problem. [`MpcConfig::paper`] gives the case study.
#[derive(Clone, Debug)]
pub struct MpcConfig {
    /// The arm's kinematics.
    pub dh: DhTable,
    /// Sampling interval and node spacing Ts (s).
    pub ts: f64,
    /// Horizon N (nodes after the current state), at most [`MAX_HORIZON`].
    pub horizon: usize,
    /// Weights of the pose error (p in m, then q w, x, y, z) at every node.
    pub weight_pose: [f64; 7],
    /// Weight of the joint speeds (per (rad/s)²) at every node.
    pub weight_speed: f64,
    /// Weight of the joint accelerations (per (rad/s²)²) at every node.
    pub weight_accel: f64,
    /// Hard bound on every joint acceleration |uᵢ| (rad/s²).
    pub accel_limit: f64,
    /// Soft bound on every joint speed |θ̇ᵢ| (rad/s).
    pub speed_limit: f64,
    /// Soft lower joint limits (rad); −∞ for none.
    pub joint_lower: Joints,
    /// Soft upper joint limits (rad); +∞ for none.
    pub joint_upper: Joints,
    /// Soft lower bound on the manipulability |det J| (m³); ≤ 0 drops the constraint.
    pub min_manipulability: f64,
    /// Radius (m) of the ball around the shoulder (the origin of DH frame 1, on the base z
    /// axis at d1) outside which a reference position is moved onto the ball's surface,
    /// on its line to the shoulder. The pose cost pulls in proportion to the distance, and
    /// a reference tens of metres away (a mapping error, a wild forecast) pulls harder than
    /// the soft constraints' L1 price: the plan then goes through the table. No reference
    /// the arm could follow is that far, so moving it changes only where the arm reaches.
    pub reference_radius: f64,
    /// Type-1 obstacles: planes bounding free space (each tightened per test point).
    pub planes: FixedVec<HalfSpace, MAX_PLANES>,
    /// Test points kept on the free side of every plane, each with its sphere radius.
    pub type1_points: FixedVec<TestPoint, MAX_TEST_POINTS>,
    /// Type-2 obstacles: ellipsoids (already inflated for the Type-2 points' radius) the
    /// Type-2 points must stay outside of.
    pub ellipsoids: FixedVec<Ellipsoid, MAX_ELLIPSOIDS>,
    /// Test points kept outside every ellipsoid.
    pub type2_points: FixedVec<TestPoint, MAX_TEST_POINTS>,
    /// Instants inside the first interval (evenly spaced in (0, Ts)) at which the Type-1 and
    /// Type-2 constraints are imposed too. The robot executes only that interval before the
    /// next plan, and a test point moving along a curved path can dip past a bound between
    /// two nodes that both meet it; 0 checks the nodes only.
    pub interval_checks: usize,
    /// Exact (L1) penalty on each soft-constraint slack; large enough that any plan that can
    /// meet the constraints does.
    pub slack_l1: f64,
    /// Small quadratic penalty on the slacks (keeps the QP strictly convex).
    pub slack_l2: f64,
    /// SQP (Gauss–Newton) steps per sample, at most (and
    /// [`MpcConfig::sqp_extra_near_obstacles`] more near obstacles).
    pub sqp_iterations: usize,
    /// SQP steps per sample beyond `sqp_iterations`, at most, taken while a Type-1, Type-2
    /// or manipulability row of the nodes the arm needs to brake from full speed
    /// ([`MpcConfig::braking_nodes`]) or of a check inside the first interval is in the
    /// last QP's working set or has a slack (there an unconverged plan brakes late), the
    /// last step still moved the first input (the one the arm executes) by
    /// `sqp_tolerance` or more, and the QP work budget lasts. An extra step whose QP does
    /// not solve to optimality (its cap or the budget cut it short) is not taken. Default
    /// 0: with the command guard the extra steps changed no figure of the placement sweep
    /// and cost about as much as the first five each (`bench/README.md`).
    pub sqp_extra_near_obstacles: usize,
    /// Early exit when the largest change of any planned acceleration is below this
    /// (rad/s²). That last step is taken whole, without the line search (which could only
    /// shorten it by less than this), so keep it small against the input bound.
    pub sqp_tolerance: f64,
    /// Line search of each SQP step but a converged sample's last (see
    /// [`MpcConfig::sqp_tolerance`]): when the full step raises the exact-penalty merit,
    /// it is halved up to this many times (0: always take full steps; at most
    /// [`MAX_STEP_HALVINGS`]).
    pub max_step_halvings: u32,
    /// Solve each QP first with the slacks fixed at zero, and bring in only the slacks whose
    /// rows' multipliers outweigh the L1 penalty (or, when it is infeasible, those of the
    /// rows that block it): the same optimum, found on a smaller QP (see `Mpc` for the
    /// argument). Off: every QP carries every slack.
    pub hard_qp_first: bool,
    /// Most QP work one sample may spend over all its SQP steps (hard-first attempts
    /// included), in working-set changes of the hard QP: each change counts one unit (1.5
    /// for a QP with slacks), and each QP's set-up besides: one unit for a solve's fixed
    /// part, four for a factorization of H, a fifth for each constraint installed from its
    /// warm set. 0 for no limit but each QP's own cap. An SQP step after a sample's first
    /// starts only while its set-up and one change still fit, and a QP that reaches what is
    /// left stops there (its iterate is used as on an iteration cap). Bounds the QP time of
    /// a sample, its set-ups and changes alike; the rest of an SQP step (the linearization,
    /// the line search) is bounded by the step count.
    pub qp_budget: u32,
    /// How far a step computed with a held Hessian may be from the step of the sample's
    /// own Gauss–Newton Hessian at that plan, relative to its size (both in the metric of
    /// H): the QP of a sample's first SQP step is factorized, and later steps keep that
    /// factorization while each one's step stays within this bound; a step beyond it is
    /// computed again with its own Hessian, which is then held. 0 factorizes at every
    /// step. The fixed point of the SQP is the same either way: the gradient and the
    /// constraints are the true ones at every step, only the model of the curvature is
    /// older (see `held_hessian.rs`).
    pub held_hessian_tolerance: f64,
    /// QP solver settings (its iteration cap bounds the time per SQP step).
    pub qp: Settings,
}

impl MpcConfig {
    /// The paper's UR5 case study (`docs/control-problem.md`): Ts = 0.1 s, N = 10,
    /// Q = diag(1×7, 10⁻³×6), R = 10⁻³ I, |u| ≤ 5, |θ̇| ≤ 1.5, θ4 ∈ [−π, 0], θ5 ∈ [−2, 2],
    /// |det J| ≥ 10⁻⁹, the table z ≥ 0 with three 0.15 m test points, and the computer
    /// case's ellipsoid with three 0.20 m test points.
    pub fn paper() -> Self {
        let mut joint_lower = Joints::repeat(f64::NEG_INFINITY);
        let mut joint_upper = Joints::repeat(f64::INFINITY);
        joint_lower[3] = -PI;
        joint_upper[3] = 0.0;
        joint_lower[4] = -2.0;
        joint_upper[4] = 2.0;
        let mut planes = FixedVec::new();
        let _ = planes.push(paper_table());
        let mut ellipsoids = FixedVec::new();
        let _ = ellipsoids.push(paper_case_ellipsoid());
        MpcConfig {
            dh: DhTable::UR5,
            ts: 0.1,
            horizon: 10,
            weight_pose: [1.0; 7],
            weight_speed: 1e-3,
            weight_accel: 1e-3,
            accel_limit: 5.0,
            speed_limit: 1.5,
            joint_lower,
            joint_upper,
            min_manipulability: 1e-9,
            // About the farthest a forecast of a followable hand gets: 1 m from the shoulder
            // plus the forecast's fastest hand (3 m/s) over the horizon (1 s). The recorded
            // motions' forecasts reach 3 to 4 m, and none of their plans changes.
            reference_radius: 4.0,
            planes,
            type1_points: FixedVec::from_slice(&PAPER_TYPE1_POINTS).expect("fits"),
            ellipsoids,
            type2_points: FixedVec::from_slice(&PAPER_TYPE2_POINTS).expect("fits"),
            interval_checks: 2,
            slack_l1: 100.0,
            slack_l2: 1.0,
            sqp_iterations: 5,
            sqp_extra_near_obstacles: 0,
            sqp_tolerance: 1e-3,
            max_step_halvings: 4,
            hard_qp_first: true,
            qp_budget: 160,
            held_hessian_tolerance: 0.5,
            qp: Settings::DEFAULT,
        }
    }

    /// Joints with at least one finite soft limit (these get joint-limit rows).
    pub fn limited_joints(&self) -> impl Iterator<Item = usize> + '_ {
        (0..NUM_JOINTS)
            .filter(|&i| self.joint_lower[i].is_finite() || self.joint_upper[i].is_finite())
    }

    /// Constraint rows the QP has per horizon node.
    pub fn rows_per_node(&self) -> usize {
        let joint_rows = 2 * NUM_JOINTS + 2 * self.limited_joints().count();
        let cartesian = self.obstacle_rows() + usize::from(self.min_manipulability > 0.0);
        joint_rows + cartesian
    }

    /// Obstacle constraint rows of one instant: every Type-1 point against every plane,
    /// every Type-2 point against every ellipsoid.
    pub fn obstacle_rows(&self) -> usize {
        self.planes.len() * self.type1_points.len()
            + self.ellipsoids.len() * self.type2_points.len()
    }

    /// The nodes (at least 1) within which the arm can brake from the speed bound under the
    /// input bound: ⌈speed / accel / Ts⌉, 3 for the case study. A constraint active there
    /// is one a late plan cannot avoid by braking.
    pub fn braking_nodes(&self) -> usize {
        let nodes = libm::ceil(self.speed_limit / self.accel_limit / self.ts);
        if nodes.is_finite() && nodes >= 1.0 {
            (nodes as usize).min(self.horizon)
        } else {
            1
        }
    }

    /// Constraint rows of the QP: `rows_per_node` for each node, then the obstacle rows of
    /// the checks inside the first interval.
    pub fn qp_rows(&self) -> usize {
        self.rows_per_node() * self.horizon + self.interval_checks * self.obstacle_rows()
    }

    /// Checks the numbers; the first problem found is the error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.ts) {
            return Err(ConfigError::SampleTime);
        }
        if self.horizon == 0 || self.horizon > MAX_HORIZON {
            return Err(ConfigError::Horizon);
        }
        if !self.dh.is_finite() || !crate::kinematics::has_ur_layout(&self.dh) {
            return Err(ConfigError::Kinematics);
        }
        let weights_ok = self.weight_pose.iter().all(|w| w.is_finite() && *w >= 0.0)
            && self.weight_speed.is_finite()
            && self.weight_speed >= 0.0
            && positive(self.weight_accel);
        if !weights_ok {
            return Err(ConfigError::Weights);
        }
        if !positive(self.accel_limit) || !positive(self.speed_limit) {
            return Err(ConfigError::Limits);
        }
        for i in 0..NUM_JOINTS {
            let (lo, hi) = (self.joint_lower[i], self.joint_upper[i]);
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                return Err(ConfigError::Limits);
            }
        }
        if !positive(self.slack_l1) || !positive(self.slack_l2) {
            return Err(ConfigError::Slack);
        }
        if self.sqp_iterations == 0
            || !positive(self.sqp_tolerance)
            || !(self.held_hessian_tolerance.is_finite() && self.held_hessian_tolerance >= 0.0)
            || self.max_step_halvings > MAX_STEP_HALVINGS
        {
            return Err(ConfigError::Sqp);
        }
        if !self.qp.is_valid() || self.qp.max_iterations == 0 {
            return Err(ConfigError::QpSettings);
        }
        if !self.min_manipulability.is_finite() {
            return Err(ConfigError::Manipulability);
        }
        if !positive(self.reference_radius) {
            return Err(ConfigError::ReferenceRadius);
        }
        let points_ok = self
            .type1_points
            .iter()
            .chain(self.type2_points.iter())
            .all(|p| {
                p.frame <= NUM_JOINTS
                    && p.radius.is_finite()
                    && p.radius >= 0.0
                    && p.offset.iter().all(|v| v.is_finite())
            });
        if !points_ok {
            return Err(ConfigError::TestPoints);
        }
        if self.rows_per_node() > MAX_ROWS_PER_NODE
            || self.interval_checks > MAX_INTERVAL_CHECKS
            || self.interval_checks * self.obstacle_rows() > MAX_ROWS_PER_NODE
        {
            return Err(ConfigError::TooManyConstraints);
        }
        Ok(())
    }
}

impl Default for MpcConfig {
    fn default() -> Self {
        MpcConfig::paper()
    }
}

/// What is wrong with an [`MpcConfig`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// Ts is not a positive number.
    SampleTime,
    /// The horizon is 0 or beyond [`MAX_HORIZON`].
    Horizon,
    /// The DH table is not finite or not of the UR layout (closed-form det J needs it).
    Kinematics,
    /// A weight is negative or not finite, or the acceleration weight is not positive.
    Weights,
    /// A limit is not positive, or a joint's lower limit is not below its upper one.
    Limits,
    /// A slack penalty is not positive.
    Slack,
    /// No SQP steps, a non-positive tolerance, a negative or non-finite held-Hessian
    /// tolerance, or more step halvings than [`MAX_STEP_HALVINGS`].
    Sqp,
    /// A QP tolerance is negative or not finite, or the QP iteration cap is 0.
    QpSettings,
    /// The manipulability bound is not a finite number.
    Manipulability,
    /// The reference radius is not a positive number.
    ReferenceRadius,
    /// A test point has a bad frame, offset or radius.
    TestPoints,
    /// More constraints per node, or checks inside the first interval, than the fixed
    /// storage holds.
    TooManyConstraints,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            ConfigError::SampleTime => "the sampling time Ts must be a positive number",
            ConfigError::Horizon => "the horizon must be between 1 and 12 nodes",
            ConfigError::Kinematics => "the DH table must be finite and of the UR layout",
            ConfigError::Weights => {
                "weights must be finite and non-negative (acceleration weight positive)"
            }
            ConfigError::Limits => {
                "limits must be positive and each lower joint limit below its upper one"
            }
            ConfigError::Slack => "slack penalties must be positive",
            ConfigError::Sqp => {
                "at least one SQP step, a positive tolerance, a held-Hessian tolerance of 0 or more and at most 60 step halvings are needed"
            }
            ConfigError::QpSettings => {
                "QP tolerances must be finite and non-negative, and the QP iteration cap positive"
            }
            ConfigError::Manipulability => "the manipulability bound must be a finite number",
            ConfigError::ReferenceRadius => "the reference radius must be a positive number",
            ConfigError::TestPoints => {
                "a test point has a frame beyond 6, a negative or infinite radius, or a non-finite offset"
            }
            ConfigError::TooManyConstraints => {
                "too many constraints per horizon node for the fixed storage"
            }
        })
    }
}

impl core::error::Error for ConfigError {}

/// A hand pose forecast over the horizon: `poses[k − 1]` is the reference at node k.
pub type Forecast = [Pose; MAX_HORIZON];
