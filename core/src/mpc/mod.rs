//! The model predictive controller: a condensed Gauss–Newton SQP on the paper's problem.
//!
//! **Model.** Each joint is a double integrator, z = (θ, θ̇), u = θ̈, discretized exactly
//! with zero-order hold at Ts. Over the horizon the states are affine in the inputs with
//! scalar coefficients per joint: θ_k = θ₀ + kTs θ̇₀ + Σ_{j<k} c(k−j) u_j with
//! c(m) = Ts²(m − ½), and θ̇_k = θ̇₀ + Ts Σ_{j<k} u_j. Condensing therefore never forms a
//! dense sensitivity matrix: every block of the Hessian and every constraint row is a
//! scalar multiple of a 6×6 or 1×6 node quantity.
//!
//! **Cost.** Σ_{k=1..N} ‖x_e(θ_k) − x̂_k‖²_Q + w_v‖θ̇_k‖² + Σ_{k=0..N−1} w_u‖u_k‖², the pose
//! error taken against the sign of the end-effector quaternion nearest the reference.
//! Every reference position farther than `reference_radius` from the shoulder is first
//! moved onto that sphere, so that no reference pulls harder than the soft constraints'
//! L1 price.
//! Gauss–Newton: the pose error is linearized with the analytic Jacobians, so the QP's
//! Hessian is Σ GᵀQG-type blocks and its gradient is the exact cost gradient.
//!
//! **Constraints.** Hard: |u| ≤ u_max (variable bounds). Soft, at every node: joint speeds,
//! joint limits (rows exact in u), and linearized Type-1 planes, Type-2 ellipsoids and the
//! manipulability |det J| ≥ ω̃. The planes and ellipsoids are also imposed at
//! `interval_checks` instants inside the first interval, the only one the robot executes
//! before the next plan: a test point swinging along an arc between two nodes that meet a
//! bound can dip past it in between (these rows reach u₀ only, with node 1's slack; they
//! sit after the node rows). Softening uses two slack variables per node, one for the
//! joint rows (rad, rad/s) and one for the Cartesian rows (m, δ, m³), with an exact L1
//! penalty plus a small quadratic one: whenever a plan meeting every constraint exists, the
//! optimum meets them exactly; otherwise it violates them as little as the penalty allows.
//! One slack per group and node (rather than per row) keeps the QP at 8N variables, and
//! each QP carries only the slacks it needs, the others fixed at zero and left out; it is
//! tried first with none (6N variables): by the same exact-penalty argument its solution
//! is the soft QP's whenever the left-out slacks' multipliers allow, and the slacks whose
//! multipliers do not join for another attempt (see `Mpc::solve_qp`).
//!
//! **Iteration.** Up to `sqp_iterations` Gauss–Newton steps per sample, each a QP solved by
//! the in-house dual active-set solver; the plan is warm-started by shifting the previous
//! one by a node, and the QP by shifting its previous working set likewise, the new last
//! node inheriting the rows of the node before it (and by the last SQP step's set within a
//! sample). A sample's first step factorizes its Gauss–Newton Hessian; the later steps keep
//! that factorization, and the part of the QP's factorization that belongs to the bounds and
//! the joint rows (whose normals never change), as long as each step so computed stays
//! within `held_hessian_tolerance` of the step the current Hessian would give
//! (`held_hessian`). A step is taken whole when it does not raise the exact-penalty merit of
//! the nonlinear problem ([`merit`]), else halved until it does (at most
//! `max_step_halvings` times): full Gauss–Newton steps can otherwise cycle between two
//! plans when the reference pulls the arm hard against a curved constraint. The loop exits
//! early when the QP's step is below `sqp_tolerance` (that last step taken whole, without
//! the line search), or when the sample's QP work budget is spent
//! ([`MpcConfig::qp_budget`]: it bounds the worst-case time of a sample). No inverse
//! kinematics anywhere: the optimizer works on joint angles.
//!
//! **Code.** This file holds the controller and its SQP loop. One job per module beside it:
//! `config` the problem's numbers; `warm_start` the shift of plan and working set;
//! `linearize` the QP of an SQP step; `held_hessian` the Hessian a sample's later steps keep
//! and the check of their steps; `attempts` its solves with the slacks it needs
//! (`slacks` says which and where) and `work` what they cost against the sample's budget;
//! `node_rows` the rows' values for the solver's scans;
//! [`merit`] the exact-penalty merit and `line_search` the step taken along the QP's.

mod attempts;
pub mod config;
mod held_hessian;
mod line_search;
mod linearize;
pub mod merit;
mod node_rows;
mod reference;
mod slacks;
mod warm_start;
mod work;

pub use config::{
    ConfigError, Forecast, MpcConfig, MAX_HORIZON, MAX_INTERVAL_CHECKS, MAX_ROWS_PER_NODE,
    MAX_STEP_HALVINGS, QP_ROWS, QP_VARIABLES,
};

use config::SLACKS_PER_NODE;

use crate::forecast::Pose;
use crate::kinematics::{Arm, JointFrames};
use crate::qp::{ActiveConstraint, QpSolver, Status as QpStatus, WorkingSet};
use crate::types::{Joints, NUM_JOINTS};
use nalgebra::SMatrix;
use node_rows::{NodeStateRows, RowKind};
use slacks::SlackSet;
use work::Work;

/// The QP solver instantiation the MPC uses.
pub type MpcQpSolver = QpSolver<QP_VARIABLES, QP_ROWS>;

/// The measured robot state at the start of a sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotState {
    /// Joint angles (rad).
    pub theta: Joints,
    /// Joint speeds (rad/s).
    pub theta_dot: Joints,
}

impl RobotState {
    /// The state `t` seconds later with every joint accelerating at `accel` (rad/s²): the
    /// double integrator the plan assumes, which the arm follows on a ramp command.
    pub fn after(&self, accel: &Joints, t: f64) -> RobotState {
        RobotState {
            theta: self.theta + self.theta_dot * t + accel * (0.5 * t * t),
            theta_dot: self.theta_dot + accel * t,
        }
    }
}

/// How a sample's optimization ended, and so what the robot is sent for the next Ts.
///
/// With the first four ([`MpcStatus::is_ok`]) the arm follows a fresh plan: the joint
/// speeds it reaches under the plan's first accelerations. With the others the sample
/// planned nothing new and the arm goes on along the previous plan, shifted by one sample
/// (its next input), or stops. `Display` prints [`MpcStatus::as_str`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MpcStatus {
    /// The plan settled: the last SQP step changed the planned accelerations by less than
    /// [`MpcConfig::sqp_tolerance`] (rad/s²).
    Converged,
    /// All SQP steps were taken without meeting the tolerance (the usual real-time case:
    /// the arm follows the last iterate).
    SqpIterationLimit,
    /// A QP hit its iteration cap; its best iterate was used, so the plan may fall short of
    /// the optimum or of a constraint of that QP.
    QpIterationLimit,
    /// The sample's QP work budget ([`MpcConfig::qp_budget`]) ran out: the arm follows the
    /// last iterate (at least one SQP step was taken).
    WorkBudget,
    /// A QP was reported infeasible (cannot happen with soft constraints unless the data
    /// is broken): the arm goes on along the previous plan.
    QpInfeasible,
    /// A QP failed numerically: the arm goes on along the previous plan.
    QpNumericalFailure,
    /// The measured joint state or the hand forecast had a non-finite number (or a
    /// forecast quaternion far from unit length, or too few poses): the arm goes on along
    /// the previous plan, or, with a non-finite state, is told to stop (a zero speed
    /// command).
    InvalidInput,
}

impl MpcStatus {
    /// Short name for logs: the `status` column of the host's log files, and what
    /// `Display` prints.
    pub fn as_str(self) -> &'static str {
        match self {
            MpcStatus::Converged => "converged",
            MpcStatus::SqpIterationLimit => "sqp_iteration_limit",
            MpcStatus::QpIterationLimit => "qp_iteration_limit",
            MpcStatus::WorkBudget => "work_budget",
            MpcStatus::QpInfeasible => "qp_infeasible",
            MpcStatus::QpNumericalFailure => "qp_numerical_failure",
            MpcStatus::InvalidInput => "invalid_input",
        }
    }

    /// True when the returned plan is a fresh optimization result.
    pub fn is_ok(self) -> bool {
        matches!(
            self,
            MpcStatus::Converged
                | MpcStatus::SqpIterationLimit
                | MpcStatus::QpIterationLimit
                | MpcStatus::WorkBudget
        )
    }
}

impl core::fmt::Display for MpcStatus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why [`Mpc::kkt_residual`] has no residual to report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KktResidualError {
    /// The forecast has fewer poses than the horizon has nodes.
    ShortForecast {
        /// Poses given.
        poses: usize,
        /// Nodes of the horizon.
        horizon: usize,
    },
    /// The QP linearized at the current plan did not solve to optimality: its status.
    QpNotOptimal(QpStatus),
}

impl core::fmt::Display for KktResidualError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            KktResidualError::ShortForecast { poses, horizon } => write!(
                f,
                "the forecast has {poses} poses for a horizon of {horizon} nodes"
            ),
            KktResidualError::QpNotOptimal(status) => {
                write!(f, "the QP at the current plan ended {status}, not optimal")
            }
        }
    }
}

impl core::error::Error for KktResidualError {}

/// What one sample computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// How the optimization ended, and so whether `accel` and `speed_command` come from a
    /// fresh plan (see [`MpcStatus`]).
    pub status: MpcStatus,
    /// Joint accelerations to apply over the next Ts (rad/s²): the plan's first input.
    pub accel: Joints,
    /// The joint speeds the plan reaches at the end of the next Ts (rad/s): the `speedj`
    /// target.
    pub speed_command: Joints,
    /// SQP steps taken.
    pub sqp_iterations: u32,
    /// QP working-set changes, summed over the SQP steps.
    pub qp_iterations: u32,
    /// Largest QP iteration count of one SQP step.
    pub qp_iterations_max: u32,
    /// QP work spent, in the units of [`MpcConfig::qp_budget`] (rounded up): the hard
    /// QP's working-set changes, and those of the soft QP counted 1.5 times.
    pub qp_work: u32,
    /// Largest slack of the plan after the last step: the last QP's slacks, taken by the
    /// line search's fraction (constraint units: rad, rad/s, m or δ).
    pub max_slack: f64,
    /// Largest planned-acceleration change the last QP proposed (rad/s²).
    pub last_step: f64,
    /// Fraction of the last QP's step the line search took (1 = the full step; 1 also for
    /// a converged sample's last step, taken without the line search).
    pub step_fraction: f64,
}

/// Per-node linearization: quantities at the node's predicted angles.
#[derive(Clone, Copy)]
struct Node {
    theta: Joints,
    theta_dot: Joints,
    /// Gauss–Newton Hessian block GᵀQG of the pose error (6×6).
    w: SMatrix<f64, 6, 6>,
    /// Gradient GᵀQr of the pose error (6).
    grad: Joints,
}

impl Node {
    const ZERO: Node = Node {
        theta: Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        theta_dot: Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        w: SMatrix::<f64, 6, 6>::from_array_storage(nalgebra::ArrayStorage([[0.0; 6]; 6])),
        grad: Joints::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
}

/// The controller: configuration, the current plan, and all working storage (fixed size;
/// about 0.5 MB, so put it in a `static` or on the heap on small stacks).
#[derive(Clone)]
pub struct Mpc {
    config: MpcConfig,
    arm: Arm,
    plan: [Joints; MAX_HORIZON],
    slacks: [f64; SLACKS_PER_NODE * MAX_HORIZON],
    has_plan: bool,
    /// The slacks this sample's QPs have needed so far (bit s: slack s, see
    /// [`SlackSet`]): later SQP steps start with them in.
    needed_slacks: SlackSet,
    /// The slacks of the QP the solver solved last (its columns' layout).
    solved_slacks: SlackSet,
    /// The working set of the last QP, in the default layout (slack s is variable
    /// 6N + s): the warm start of the next.
    working_set: WorkingSet<QP_VARIABLES>,
    /// Each row through its node's predicted state and its slack, for the solver's scans
    /// (set by `fill_qp` and `lay_out_slacks`).
    row_values: NodeStateRows,
    nodes: [Node; MAX_HORIZON],
    /// The Gauss–Newton blocks W of the nodes when H in storage was written (see
    /// `held_hessian`).
    held_w: [SMatrix<f64, 6, 6>; MAX_HORIZON],
    solver: MpcQpSolver,
    /// The last accepted QP solution in the full (soft) variables: input changes, then
    /// absolute slacks.
    qp_step: [f64; QP_VARIABLES],
    /// The solver holds the rows' sparsity (see [`Mpc::build_qp`]).
    row_pattern_scanned: bool,
    /// Forward kinematics along a plan, two buffers: `kinematics[current]` holds those of
    /// the plan the next QP linearizes at while `kinematics_valid` (nodes 1..=N, then the
    /// checks inside the first interval), as the merit evaluated them; the other buffer
    /// receives a line search's trial.
    kinematics: [[JointFrames; FRAME_SLOTS]; 2],
    current: usize,
    kinematics_valid: bool,
}

/// Forward kinematics one plan needs: its nodes and the checks inside the first interval.
const FRAME_SLOTS: usize = MAX_HORIZON + MAX_INTERVAL_CHECKS;

impl Mpc {
    /// A controller for a validated configuration.
    pub fn new(config: MpcConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let arm = Arm::new(config.dh).map_err(|_| ConfigError::Kinematics)?;
        let rest = arm.frames(&Joints::zeros());
        Ok(Mpc {
            config,
            arm,
            plan: [Joints::zeros(); MAX_HORIZON],
            slacks: [0.0; SLACKS_PER_NODE * MAX_HORIZON],
            has_plan: false,
            needed_slacks: SlackSet::NONE,
            solved_slacks: SlackSet::NONE,
            working_set: WorkingSet::new(),
            row_values: NodeStateRows::new(),
            nodes: [Node::ZERO; MAX_HORIZON],
            held_w: [Node::ZERO.w; MAX_HORIZON],
            solver: QpSolver::new(),
            qp_step: [0.0; QP_VARIABLES],
            row_pattern_scanned: false,
            kinematics: [[rest; FRAME_SLOTS]; 2],
            current: 0,
            kinematics_valid: false,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &MpcConfig {
        &self.config
    }

    /// The arm's kinematics.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The current plan of joint accelerations, node 0 first (rad/s²).
    pub fn plan(&self) -> &[Joints] {
        &self.plan[..self.config.horizon]
    }

    /// The QP solver with the last QP it solved and its solution (for inspection); to see
    /// every QP of a sample with its solution, use [`Mpc::step_observed`].
    pub fn solver(&self) -> &MpcQpSolver {
        &self.solver
    }

    /// Changes the SQP step budget and early-exit tolerance (rad/s²), e.g. to solve a
    /// sample's problem to convergence. Values of 0 or a non-positive tolerance are ignored.
    pub fn set_sqp_limits(&mut self, iterations: usize, tolerance: f64) {
        if iterations > 0 {
            self.config.sqp_iterations = iterations;
        }
        if tolerance > 0.0 {
            self.config.sqp_tolerance = tolerance;
        }
    }

    /// Changes [`MpcConfig::held_hessian_tolerance`] (0: a fresh Hessian at every SQP
    /// step); a negative or non-finite value is ignored.
    pub fn set_held_hessian_tolerance(&mut self, tolerance: f64) {
        if tolerance.is_finite() && tolerance >= 0.0 {
            self.config.held_hessian_tolerance = tolerance;
        }
    }

    /// Forgets the plan and the working set (the next sample starts cold).
    pub fn reset(&mut self) {
        self.plan = [Joints::zeros(); MAX_HORIZON];
        self.slacks = [0.0; SLACKS_PER_NODE * MAX_HORIZON];
        self.has_plan = false;
        self.working_set.clear();
        self.kinematics_valid = false;
    }

    /// One sample: plans from the measured `state` towards the hand `forecast`
    /// (`forecast[k − 1]` is the reference at node k; at least `horizon` entries) and
    /// returns the first input. Never panics; on failure the previous plan (shifted) is
    /// kept and the status says why.
    pub fn step(&mut self, state: &RobotState, forecast: &[Pose]) -> StepReport {
        self.step_observed(state, forecast, &mut |_| {})
    }

    /// Runs a whole sample's computation on `state` and `forecast`, then puts back what a
    /// sample carries to the next (the plan, its slacks, the warm-start working set), so
    /// that the next [`Mpc::step`] plans exactly as it would have without it. For a loop
    /// that sleeps between samples: a rehearsal shortly before a sample, on the last
    /// state, brings the controller's code and its 0.6 MB of storage back into the CPU's
    /// caches, and the sample itself then starts warm (on a virtual machine a cold sample
    /// takes up to twice as long).
    pub fn rehearse(&mut self, state: &RobotState, forecast: &[Pose]) {
        let plan = self.plan;
        let slacks = self.slacks;
        let has_plan = self.has_plan;
        let working_set = self.working_set.clone();
        let qp_step = self.qp_step;
        let current = self.current;
        let row_pattern_scanned = self.row_pattern_scanned;
        let _ = self.step(state, forecast);
        self.plan = plan;
        self.slacks = slacks;
        self.has_plan = has_plan;
        self.working_set = working_set;
        self.qp_step = qp_step;
        self.current = current;
        self.row_pattern_scanned = row_pattern_scanned;
        self.kinematics_valid = false;
    }

    /// [`Mpc::step`], calling `on_qp` with the solver after every QP it solves (the
    /// problem data and the solution are still in it): to export or inspect the QPs.
    pub fn step_observed(
        &mut self,
        state: &RobotState,
        forecast: &[Pose],
        on_qp: &mut dyn FnMut(&MpcQpSolver),
    ) -> StepReport {
        let n = self.config.horizon;
        if self.has_plan {
            self.shift();
        }
        self.has_plan = true;
        self.needed_slacks = SlackSet::NONE;
        let finite_state = state
            .theta
            .iter()
            .chain(state.theta_dot.iter())
            .all(|v| v.is_finite());
        let finite_forecast = forecast.len() >= n
            && forecast[..n].iter().all(|p| {
                p.position
                    .iter()
                    .chain(p.orientation.iter())
                    .all(|v| v.is_finite())
                    && p.orientation.norm() > 0.5
            });
        let mut report = StepReport {
            status: MpcStatus::SqpIterationLimit,
            accel: Joints::zeros(),
            speed_command: state.theta_dot,
            sqp_iterations: 0,
            qp_iterations: 0,
            qp_iterations_max: 0,
            qp_work: 0,
            max_slack: 0.0,
            last_step: f64::INFINITY,
            step_fraction: 1.0,
        };
        if !finite_state || !finite_forecast {
            report.status = MpcStatus::InvalidInput;
            self.finish(state, &mut report);
            if !finite_state {
                // No speed to add the plan's change to: ask for a stop.
                report.speed_command = Joints::zeros();
            }
            return report;
        }
        let reference = self.reference(forecast);
        let forecast = &reference[..n];
        let buffer = &mut self.kinematics[self.current];
        let mut current_merit = merit::merit_seeing_frames(
            &self.config,
            &self.arm,
            &state.theta,
            &state.theta_dot,
            &forecast[..n],
            &self.plan[..n],
            &mut |i, frames| buffer[i] = *frames,
        );
        self.kinematics_valid = true;
        let iterations = self.config.sqp_iterations;
        let most = iterations.saturating_add(self.config.sqp_extra_near_obstacles);
        let budget = Work::budget(self.config.qp_budget);
        let mut spent = Work::NONE;
        // How much the last step moved the first input, the one the arm executes (rad/s²).
        let mut first_moved = f64::INFINITY;
        // H in storage, and its factor, are those of an earlier step of this sample.
        let mut hessian_held = false;
        for taken in 0..most {
            // Past the usual steps, go on only while the first input still moves and an
            // obstacle is near where the arm can still brake.
            if taken >= iterations
                && !(first_moved >= self.config.sqp_tolerance && self.obstacle_near_braking_nodes())
            {
                break;
            }
            let hold = hessian_held && self.config.held_hessian_tolerance > 0.0;
            // Not even the QP's set-up and one change of the hard QP fit (a sample's first
            // step always starts: the plan is then at least one step fresh).
            if taken > 0 && spent.plus(self.step_set_up(hold)) > budget {
                report.status = MpcStatus::WorkBudget;
                break;
            }
            self.build_qp(state, &forecast[..n], !hold);
            if !hold {
                self.note_hessian();
            }
            let warm = self.working_set.clone();
            let (mut qp_status, mut its, mut work) =
                self.solve_qp(&warm, budget.less(spent), hold, on_qp);
            if hold && qp_status == QpStatus::Optimal && !self.step_certified() {
                if spent.plus(work).plus(self.step_set_up(false)) > budget {
                    // No room to solve it again: the held step stands, the last of the
                    // sample.
                    report.status = MpcStatus::WorkBudget;
                } else {
                    // The held Hessian strays too far from this step's: solve the QP with
                    // its own, from where the held one ended.
                    self.write_hessian();
                    self.note_hessian();
                    let warm = self.working_set.clone();
                    let left = budget.less(spent.plus(work));
                    let (status, more, more_work) = self.solve_qp(&warm, left, false, on_qp);
                    (qp_status, its, work) = (status, its + more, work.plus(more_work));
                }
            }
            hessian_held = qp_status == QpStatus::Optimal;
            spent = spent.plus(work);
            report.sqp_iterations += 1;
            report.qp_iterations += its;
            report.qp_iterations_max = report.qp_iterations_max.max(its);
            if taken >= iterations && qp_status != QpStatus::Optimal {
                // An extra step is taken only whole: a QP cut short (by its cap or the
                // budget) would replace a plan of complete steps by a partial iterate.
                break;
            }
            match qp_status {
                QpStatus::Optimal => {}
                QpStatus::IterationLimit => report.status = MpcStatus::QpIterationLimit,
                QpStatus::Infeasible => {
                    report.status = MpcStatus::QpInfeasible;
                    self.working_set.clear();
                    break;
                }
                _ => {
                    report.status = MpcStatus::QpNumericalFailure;
                    self.working_set.clear();
                    break;
                }
            }
            let step = self.largest_input_step(n);
            let alpha = if report.status == MpcStatus::SqpIterationLimit
                && step < self.config.sqp_tolerance
            {
                // The step that ends a converged sample moves no input by as much as the
                // tolerance: it is taken whole, without the line search, which could only
                // shorten it by less than that (the sample ends with it).
                self.kinematics_valid = false;
                1.0
            } else {
                let (alpha, trial_merit) = self.line_search(state, &forecast[..n], current_merit);
                current_merit = trial_merit;
                alpha
            };
            self.apply_step(alpha);
            first_moved = alpha * self.largest_input_step(1);
            report.step_fraction = alpha;
            report.last_step = step;
            match report.status {
                MpcStatus::SqpIterationLimit => {}
                MpcStatus::WorkBudget => break,
                _ => continue,
            }
            if step < self.config.sqp_tolerance {
                report.status = MpcStatus::Converged;
                break;
            }
        }
        report.qp_work = spent.units();
        report.max_slack = self.slacks[..SLACKS_PER_NODE * n]
            .iter()
            .fold(0.0, |m: f64, s| m.max(*s));
        // The kinematics are those of this sample's state only.
        self.kinematics_valid = false;
        self.finish(state, &mut report);
        report
    }

    /// True when the last QP left a Type-1, Type-2 or manipulability row of the braking
    /// nodes ([`MpcConfig::braking_nodes`]) or of a check inside the first interval in its
    /// working set, or gave one of those nodes' Cartesian groups a slack.
    fn obstacle_near_braking_nodes(&self) -> bool {
        let nodes = self.config.braking_nodes();
        let slacked = (0..nodes).any(|k| self.slacks[SLACKS_PER_NODE * k + 1] > 0.0);
        slacked
            || self.working_set.as_slice().iter().any(|c| {
                let row = match *c {
                    ActiveConstraint::LowerRow(r) | ActiveConstraint::UpperRow(r) => r as usize,
                    _ => return false,
                };
                match self.row_values.kind(row) {
                    RowKind::Cartesian { node } => usize::from(node) < nodes,
                    RowKind::Dense => true,
                    _ => false,
                }
            })
    }

    /// The reference a sample tracks for the hand `forecast` (`forecast[k − 1]` at node k):
    /// its first `horizon` poses (all of them when it is shorter), each position kept
    /// within the configured reference radius of the shoulder (see
    /// [`MpcConfig::reference_radius`]): what [`merit::merit`] is to be given to evaluate
    /// the problem a sample solves.
    pub fn reference(&self, forecast: &[Pose]) -> heapless::Vec<Pose, MAX_HORIZON> {
        forecast
            .iter()
            .take(self.config.horizon)
            .map(|p| self.reference_pose(p))
            .collect()
    }

    /// One forecast pose as a sample tracks it (see [`Mpc::reference`]).
    fn reference_pose(&self, pose: &Pose) -> Pose {
        let shoulder = reference::shoulder(&self.config.dh);
        reference::within(pose, &shoulder, self.config.reference_radius)
    }

    fn finish(&self, state: &RobotState, report: &mut StepReport) {
        report.accel = self.plan[0];
        report.speed_command = state.theta_dot + self.plan[0] * self.config.ts;
    }

    /// The first-order optimality residual of the nonlinear program at the current plan:
    /// linearizes there, solves the QP, and returns the largest entry of H·step (the QP's
    /// stationarity is H·step + ∇cost + Aᵀλ = 0 with the exact gradients, so this is the
    /// NLP Lagrangian's gradient) together with the largest step. For tests and reports;
    /// leaves the plan unchanged. Fails on a forecast shorter than the horizon, or when
    /// that QP does not solve to optimality.
    pub fn kkt_residual(
        &mut self,
        state: &RobotState,
        forecast: &[Pose],
    ) -> Result<(f64, f64), KktResidualError> {
        let n = self.config.horizon;
        if forecast.len() < n {
            return Err(KktResidualError::ShortForecast {
                poses: forecast.len(),
                horizon: n,
            });
        }
        let reference = self.reference(forecast);
        self.build_qp(state, &reference[..n], true);
        self.lay_out_slacks(SlackSet::all(SLACKS_PER_NODE * n));
        let warm = self.working_set.clone();
        let status =
            self.solver
                .solve_with_rows(&self.config.qp, Some(&warm), &mut self.row_values);
        if status != QpStatus::Optimal {
            return Err(KktResidualError::QpNotOptimal(status));
        }
        let nu = NUM_JOINTS * n;
        let nv = nu + SLACKS_PER_NODE * n;
        let x = self.solver.x();
        let mut step = [0.0; QP_VARIABLES];
        step[..nu].copy_from_slice(&x[..nu]);
        for s in 0..SLACKS_PER_NODE * n {
            step[nu + s] = x[nu + s] - self.slacks[s];
        }
        let h = &self.solver.problem().h;
        let mut residual = 0.0f64;
        for row in h.iter().take(nv) {
            let hs: f64 = (0..nv).map(|c| row[c] * step[c]).sum();
            residual = residual.max(libm::fabs(hs));
        }
        let largest = step[..nv].iter().fold(0.0f64, |m, v| m.max(libm::fabs(*v)));
        Ok((residual + self.solver.kkt_residuals().max(), largest))
    }
}
