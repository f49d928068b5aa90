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
//! joint rows (rad, rad/s) and one for the Cartesian rows (m, δ, m²), with an exact L1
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
//! one by a node, and the QP by shifting its previous working set likewise (and by the last
//! SQP step's set within a sample). A step is taken whole when it lowers the exact-penalty
//! merit of the nonlinear problem ([`merit`]), else halved until it does (at most
//! `max_step_halvings` times): full Gauss–Newton steps can otherwise cycle between two
//! plans when the reference pulls the arm hard against a curved constraint. The loop exits
//! early when the QP's step is below `sqp_tolerance`, or when the sample's QP work budget
//! is spent ([`MpcConfig::qp_budget`]: it bounds the worst-case time of a sample). No
//! inverse kinematics anywhere: the optimizer works on joint angles.

pub mod config;
pub mod merit;
mod node_rows;
mod slacks;

pub use config::{ConfigError, Forecast, MpcConfig, MAX_HORIZON, MAX_INTERVAL_CHECKS};

use crate::forecast::Pose;
use crate::kinematics::quaternion::align_sign;
use crate::kinematics::{ur_manipulability, Arm, JointFrames};
use crate::qp::{ActiveConstraint, QpSolver, Status as QpStatus, WorkingSet};
use crate::types::{Joints, NUM_JOINTS};
use nalgebra::SMatrix;
use node_rows::{NodeStateRows, RowKind};
use slacks::{RowSlack, SlackSet};

/// Most constraint rows per node.
pub const MAX_ROWS_PER_NODE: usize = 24;
/// Slack variables per node (joint group, Cartesian group).
const SLACKS_PER_NODE: usize = 2;
/// What a working-set change of the hard QP costs against the work budget
/// ([`MpcConfig::qp_budget`]), counted in halves of the budget's unit: one unit.
const HARD_CHANGE_HALVES: u32 = 2;
/// What a working-set change of a QP with slacks costs, in the same halves: 1.5 units. The
/// QP with every slack carries about twice the active constraints (their bounds among
/// them): over the recorded motions it cost 1.6–2.3 times a hard QP per solve and 1.0–1.4
/// times per change (CPU time, least squares over 36 runs), about 1.5 times per change with
/// its share of the solve. A QP with only some slacks costs less, so the budget stays a
/// bound on time.
const SOFT_CHANGE_HALVES: u32 = 3;
/// QP capacity: variables (inputs and slacks of the longest horizon).
pub const QP_VARIABLES: usize = (NUM_JOINTS + SLACKS_PER_NODE) * MAX_HORIZON;
/// QP capacity: rows (those of every node, and as many again for the checks inside the
/// first interval).
pub const QP_ROWS: usize = MAX_ROWS_PER_NODE * (MAX_HORIZON + 1);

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

/// How a sample's optimization ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MpcStatus {
    /// The SQP step fell below the tolerance.
    Converged,
    /// All SQP steps were taken without meeting the tolerance (the usual real-time case:
    /// the plan is the last iterate).
    SqpIterationLimit,
    /// A QP hit its iteration cap; its best iterate was used.
    QpIterationLimit,
    /// The sample's QP work budget ([`MpcConfig::qp_budget`]) ran out: the plan is the
    /// last iterate (at least one SQP step was taken).
    WorkBudget,
    /// A QP was reported infeasible (cannot happen with soft constraints unless the data
    /// is broken); the previous plan was kept.
    QpInfeasible,
    /// A QP failed numerically; the previous plan was kept.
    QpNumericalFailure,
    /// The state or the forecast had a non-finite number; the previous plan was kept.
    InvalidInput,
}

impl MpcStatus {
    /// Short name for logs.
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

/// What one sample computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// How the optimization ended.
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
    /// Largest slack of the final QP (constraint units: rad, rad/s, m or δ).
    pub max_slack: f64,
    /// Largest planned-acceleration change the last QP proposed (rad/s²).
    pub last_step: f64,
    /// Fraction of the last QP's step the line search took (1 = the full step).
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
    /// The working set of the last QP, in the default layout (slack s is variable
    /// 6N + s): the warm start of the next.
    working_set: WorkingSet<QP_VARIABLES>,
    /// Each row through its node's predicted state and its slack, for the solver's scans
    /// (set by `fill_qp` and `lay_out_slacks`).
    row_values: NodeStateRows,
    nodes: [Node; MAX_HORIZON],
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
            working_set: WorkingSet::new(),
            row_values: NodeStateRows::new(),
            nodes: [Node::ZERO; MAX_HORIZON],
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

    /// The QP solver with its last solution (for inspection). Its problem storage may
    /// already hold the next linearization (see the early exit in the module docs); to see
    /// each QP with its solution, use [`Mpc::step_observed`].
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

    /// Forgets the plan and the working set (the next sample starts cold).
    pub fn reset(&mut self) {
        self.plan = [Joints::zeros(); MAX_HORIZON];
        self.slacks = [0.0; SLACKS_PER_NODE * MAX_HORIZON];
        self.has_plan = false;
        self.working_set.clear();
        self.kinematics_valid = false;
    }

    /// Drops the first node of the plan and of the working set after a sample has been
    /// applied, so the next sample starts from the remainder (the last input repeats).
    fn shift(&mut self) {
        let n = self.config.horizon;
        self.plan.copy_within(1..n, 0);
        self.slacks
            .copy_within(SLACKS_PER_NODE..SLACKS_PER_NODE * n, 0);
        let rows = self.config.rows_per_node();
        let node_rows = rows * n;
        // A node's row moves to the node before; the first node's rows leave the plan. The
        // checks inside the first interval keep their rows (the new first interval is the
        // old second one, so the same obstacles are the likely active ones).
        let shift_row = |r: u16| {
            let r = r as usize;
            if r >= node_rows {
                Some(r as u16)
            } else {
                r.checked_sub(rows).map(|r| r as u16)
            }
        };
        let slack0 = NUM_JOINTS * n;
        let mut shifted = WorkingSet::new();
        for c in self.working_set.as_slice() {
            let moved = match *c {
                ActiveConstraint::LowerBound(j) => {
                    shift_variable(j, slack0).map(ActiveConstraint::LowerBound)
                }
                ActiveConstraint::UpperBound(j) => {
                    shift_variable(j, slack0).map(ActiveConstraint::UpperBound)
                }
                ActiveConstraint::LowerRow(r) => shift_row(r).map(ActiveConstraint::LowerRow),
                ActiveConstraint::UpperRow(r) => shift_row(r).map(ActiveConstraint::UpperRow),
            };
            if let Some(m) = moved {
                shifted.push(m);
            }
        }
        self.working_set = shifted;
    }

    /// One sample: plans from the measured `state` towards the hand `forecast`
    /// (`forecast[k − 1]` is the reference at node k; at least `horizon` entries) and
    /// returns the first input. Never panics; on failure the previous plan (shifted) is
    /// kept and the status says why.
    pub fn step(&mut self, state: &RobotState, forecast: &[Pose]) -> StepReport {
        self.step_observed(state, forecast, &mut |_| {})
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
            return report;
        }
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
        // The budget and the work spent, in half units.
        let budget = match self.config.qp_budget {
            0 => u32::MAX,
            b => b.saturating_mul(2),
        };
        let mut spent = 0;
        for _ in 0..iterations {
            // Not even one more change of the hard QP fits.
            if spent + HARD_CHANGE_HALVES > budget {
                report.status = MpcStatus::WorkBudget;
                break;
            }
            self.build_qp(state, &forecast[..n]);
            let warm = self.working_set.clone();
            let (qp_status, its, work) = self.solve_qp(&warm, budget - spent, on_qp);
            spent += work;
            report.sqp_iterations += 1;
            report.qp_iterations += its;
            report.qp_iterations_max = report.qp_iterations_max.max(its);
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
            let (alpha, trial_merit) = self.line_search(state, &forecast[..n], current_merit);
            current_merit = trial_merit;
            let step = self.apply_step(alpha);
            report.step_fraction = alpha;
            report.last_step = step;
            if report.status != MpcStatus::SqpIterationLimit {
                continue;
            }
            if step < self.config.sqp_tolerance {
                report.status = MpcStatus::Converged;
                break;
            }
        }
        report.qp_work = spent.div_ceil(2);
        report.max_slack = self.slacks[..SLACKS_PER_NODE * n]
            .iter()
            .fold(0.0, |m: f64, s| m.max(*s));
        // The kinematics are those of this sample's state only.
        self.kinematics_valid = false;
        self.finish(state, &mut report);
        report
    }

    fn finish(&self, state: &RobotState, report: &mut StepReport) {
        report.accel = self.plan[0];
        report.speed_command = state.theta_dot + self.plan[0] * self.config.ts;
    }

    /// Solves the QP in storage (as [`Mpc::build_qp`] left it) into `qp_step`, its
    /// working set into `working_set` (both in the default layout); returns the status, the
    /// QP iterations spent and their work (in half units of the budget, see
    /// [`HARD_CHANGE_HALVES`]).
    ///
    /// With `hard_qp_first`, the QP is solved with only the slacks it needs; every other
    /// slack is fixed at zero, its column dropped. The first attempt of a sample has none
    /// (the inputs alone, the soft rows as hard ones). By exact-penalty duality a solution
    /// with the slacks of a set F is the full soft QP's optimum exactly when every slack s
    /// outside F has a non-negative bound multiplier μ_s = L1 − Σ_r λ_r a_rs (over the rows
    /// sharing it; H does not couple slacks and inputs), i.e. no group's multipliers
    /// outweigh the L1 penalty. The slacks whose μ_s is negative join F and the QP is
    /// solved again, warm; an infeasible attempt brings in the slacks of the rows that
    /// block it (in its final working set or violated by its last iterate; every slack
    /// when that finds none, or when all of them were in already). A sample's later
    /// SQP steps start with the slacks its earlier ones needed. A slack costs a column and,
    /// at zero, an active bound: the full soft QP of 8N variables carries 2N of both, while
    /// a recorded motion's soft QPs end with one or two slacks above zero. All attempts
    /// together spend at most the QP's own iteration cap, and at most `budget` half units
    /// of work.
    fn solve_qp(
        &mut self,
        warm: &WorkingSet<QP_VARIABLES>,
        budget: u32,
        on_qp: &mut dyn FnMut(&MpcQpSolver),
    ) -> (QpStatus, u32, u32) {
        let n = self.config.horizon;
        let nu = NUM_JOINTS * n;
        let all = SlackSet::all(SLACKS_PER_NODE * n);
        let cap = self.config.qp.max_iterations;
        let mut settings = self.config.qp;
        let mut slacks = if self.config.hard_qp_first {
            self.needed_slacks
        } else {
            all
        };
        let mut start = warm.clone();
        let (mut iterations, mut work) = (0, 0);
        loop {
            let halves = if slacks.is_empty() {
                HARD_CHANGE_HALVES
            } else {
                SOFT_CHANGE_HALVES
            };
            settings.max_iterations = cap
                .saturating_sub(iterations)
                .min(budget.saturating_sub(work) / halves);
            self.lay_out_slacks(slacks);
            // Every slack starts at its bound (entries already present are skipped): free,
            // it would start at −L1/L2, far below it.
            let mut laid = slacks.laid_out(&start, nu);
            for c in 0..slacks.len() {
                laid.push(ActiveConstraint::LowerBound((nu + c) as u16));
            }
            let status = self
                .solver
                .solve_with_rows(&settings, Some(&laid), &mut self.row_values);
            on_qp(&self.solver);
            let its = self.solver.iterations();
            iterations += its;
            work += halves * its;
            start = slacks.in_default_layout(self.solver.working_set(), nu);
            let more = match status {
                QpStatus::Optimal => self.slacks_wanted(slacks),
                QpStatus::IterationLimit => SlackSet::NONE,
                QpStatus::Infeasible if slacks != all => {
                    let blocking = self.slacks_of_blocking_rows(slacks);
                    if blocking.is_empty() {
                        all
                    } else {
                        blocking
                    }
                }
                _ if slacks != all => all,
                _ => SlackSet::NONE,
            };
            if more.is_empty() {
                self.needed_slacks = slacks;
                self.working_set = start;
                let x = self.solver.x();
                self.qp_step[..nu].copy_from_slice(&x[..nu]);
                for s in 0..all.len() {
                    self.qp_step[nu + s] = slacks.column(s).map_or(0.0, |c| x[nu + c]);
                }
                return (status, iterations, work);
            }
            slacks = slacks.union(more);
        }
    }

    /// Writes the slack columns of A for the layout of `slacks` (the i-th slack of the set
    /// in column 6N + i, each row's coefficient where its own slack sits, zeros elsewhere)
    /// and sets the QP's size to the inputs and those slacks.
    fn lay_out_slacks(&mut self, slacks: SlackSet) {
        let nu = NUM_JOINTS * self.config.horizon;
        let m = self.config.qp_rows();
        let k = slacks.len();
        // The rows' structural sparsity covers every slack column (see `fill_qp`); a QP
        // without slacks reads none of them.
        let qp = self.solver.problem_mut_same_pattern();
        if !slacks.is_empty() {
            for (row, entry) in qp.a.iter_mut().zip(&self.row_values.slacks).take(m) {
                row[nu..nu + k].fill(0.0);
                if let Some(c) = slacks.column(entry.slack as usize) {
                    row[nu + c] = entry.coefficient;
                }
            }
        }
        let _ = self.solver.set_dims(nu + k, m);
        self.row_values.lay_out_slacks(slacks, nu);
    }

    /// After an infeasible attempt, the slacks outside `slacks` of the rows that proved it:
    /// those in the final working set, and the one its last iterate violates most (the
    /// row no step could bring in).
    fn slacks_of_blocking_rows(&self, slacks: SlackSet) -> SlackSet {
        let p = self.solver.problem();
        let (n, m) = (p.n(), p.m());
        let x = &self.solver.x()[..n];
        let mut rows = SlackSet::NONE;
        for c in self.solver.working_set().as_slice() {
            if let ActiveConstraint::LowerRow(r) | ActiveConstraint::UpperRow(r) = *c {
                rows = rows.union(SlackSet::one(
                    self.row_values.slacks[r as usize].slack as usize,
                ));
            }
        }
        let mut worst = (0.0, None);
        for r in 0..m {
            let row = &p.a[r][..n];
            let norm = crate::math::sqrt(row.iter().map(|a| a * a).sum());
            if norm == 0.0 {
                continue;
            }
            let value: f64 = row.iter().zip(x).map(|(a, x)| a * x).sum();
            let violation = (p.lb_a[r] - value).max(value - p.ub_a[r]) / norm;
            if violation > worst.0 {
                worst = (violation, Some(r));
            }
        }
        if let (_, Some(r)) = worst {
            rows = rows.union(SlackSet::one(self.row_values.slacks[r].slack as usize));
        }
        rows.without(slacks)
    }

    /// The slacks outside `slacks` whose bound multiplier μ_s = L1 − Σ_r λ_r a_rs, at the
    /// solution in the solver, is negative (see [`Mpc::solve_qp`]).
    fn slacks_wanted(&self, slacks: SlackSet) -> SlackSet {
        let n = self.config.horizon;
        let m = self.config.qp_rows();
        let tolerance = self.config.qp.dual_tolerance * (1.0 + self.config.slack_l1);
        let mut pull = [0.0; SLACKS_PER_NODE * MAX_HORIZON];
        for (&l, entry) in self
            .solver
            .lambda_rows()
            .iter()
            .zip(&self.row_values.slacks)
            .take(m)
        {
            if l != 0.0 {
                pull[entry.slack as usize] += l * entry.coefficient;
            }
        }
        let mut wanted = SlackSet::NONE;
        for (s, p) in pull.iter().enumerate().take(SLACKS_PER_NODE * n) {
            if !slacks.contains(s) && self.config.slack_l1 - p < -tolerance {
                wanted = wanted.union(SlackSet::one(s));
            }
        }
        wanted
    }

    /// The plan moved by `alpha` times the QP's step, into `out` (within the input bound).
    fn trial_plan(&self, alpha: f64, out: &mut [Joints; MAX_HORIZON]) {
        let x = &self.qp_step;
        let limit = self.config.accel_limit;
        for k in 0..self.config.horizon {
            for i in 0..NUM_JOINTS {
                let delta = alpha * x[k * NUM_JOINTS + i];
                out[k][i] = (self.plan[k][i] + delta).clamp(-limit, limit);
            }
        }
    }

    /// The step fraction to take (1, ½, ¼ …): the first whose plan has a lower merit than
    /// `current`, or the smallest tried. Returns it with the merit of its plan.
    fn line_search(&mut self, state: &RobotState, forecast: &[Pose], current: f64) -> (f64, f64) {
        let n = self.config.horizon;
        let mut trial = [Joints::zeros(); MAX_HORIZON];
        let mut alpha = 1.0;
        let mut halvings = 0;
        let other = 1 - self.current;
        loop {
            self.trial_plan(alpha, &mut trial);
            let buffer = &mut self.kinematics[other];
            let value = merit::merit_seeing_frames(
                &self.config,
                &self.arm,
                &state.theta,
                &state.theta_dot,
                forecast,
                &trial[..n],
                &mut |i, frames| buffer[i] = *frames,
            );
            if value < current || halvings >= self.config.max_step_halvings {
                // The plan about to be taken is the one just evaluated.
                self.current = other;
                self.kinematics_valid = true;
                return (alpha, value);
            }
            alpha *= 0.5;
            halvings += 1;
        }
    }

    /// Moves the plan by `alpha` times the QP's step and the slacks likewise towards the
    /// QP's; returns the largest input change of the full step (rad/s²).
    fn apply_step(&mut self, alpha: f64) -> f64 {
        let n = self.config.horizon;
        let mut moved = [Joints::zeros(); MAX_HORIZON];
        self.trial_plan(alpha, &mut moved);
        self.plan[..n].copy_from_slice(&moved[..n]);
        let x = &self.qp_step;
        let largest = x[..NUM_JOINTS * n]
            .iter()
            .fold(0.0f64, |m, v| m.max(libm::fabs(*v)));
        let slack0 = NUM_JOINTS * n;
        for s in 0..SLACKS_PER_NODE * n {
            let target = x[slack0 + s].max(0.0);
            self.slacks[s] += alpha * (target - self.slacks[s]);
        }
        largest
    }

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
    fn build_qp(&mut self, state: &RobotState, forecast: &[Pose]) {
        if !self.row_pattern_scanned {
            self.fill_qp(state, forecast, true);
            self.solver.scan_row_pattern();
            self.row_pattern_scanned = true;
        }
        self.fill_qp(state, forecast, false);
    }

    /// [`Mpc::build_qp`]'s data; with `structural`, every Cartesian row's joint gradient
    /// replaced by ones (the rows' sparsity, not their values). Rows are cleared, and the
    /// constant joint rows written, on the structural pass only: every later pass writes
    /// the Cartesian rows' entries again and every row's bounds.
    fn fill_qp(&mut self, state: &RobotState, forecast: &[Pose], structural: bool) {
        let cfg = &self.config;
        let n = cfg.horizon;
        let ts = cfg.ts;
        let nu = NUM_JOINTS * n;
        let nv = nu + SLACKS_PER_NODE * n;
        let m = cfg.qp_rows();
        // Sizes were validated against the capacity when the configuration was accepted.
        let _ = self.solver.set_dims(nv, m);
        let coeff = |steps: usize| ts * ts * (steps as f64 - 0.5);
        if structural {
            self.row_values.set_model(n, ts);
        }
        // The merit evaluated this plan's kinematics already, unless it changed since.
        let cache = self
            .kinematics_valid
            .then_some(&self.kinematics[self.current]);
        self.kinematics_valid = false;

        // Predicted states.
        let mut theta = state.theta;
        let mut theta_dot = state.theta_dot;
        for k in 0..n {
            theta += theta_dot * ts + self.plan[k] * (0.5 * ts * ts);
            theta_dot += self.plan[k] * ts;
            self.nodes[k].theta = theta;
            self.nodes[k].theta_dot = theta_dot;
        }

        let qp = self.solver.problem_mut_same_pattern();
        // Every entry of H's input block is written below, and the diagonal of its slack
        // block; nothing writes the rest of the slack rows and columns, so they stay zero
        // from the structural pass on.
        if structural {
            for r in nu..nv {
                qp.h[r][..nv].fill(0.0);
            }
            for r in 0..nu {
                qp.h[r][nu..nv].fill(0.0);
            }
        }
        qp.g[..nv].fill(0.0);
        if structural {
            // Every row may hold its slack's coefficient in any slack column: a QP with only
            // some slacks puts them in the first ones (`lay_out_slacks` writes the values).
            for a in qp.a.iter_mut().take(m) {
                a[..nu].fill(0.0);
                a[nu..nv].fill(1.0);
            }
        }

        // Rows, node by node; also the pose-error Hessian blocks and gradients.
        let mut row = 0;
        for k in 1..=n {
            let node = &mut self.nodes[k - 1];
            let reference = &forecast[k - 1];
            let frames = cached_frames(&self.arm, cache, k - 1, &node.theta);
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
            node.w = g7.transpose() * weighted;
            node.grad = weighted.transpose() * residual;

            let slack_joint = nu + SLACKS_PER_NODE * (k - 1);
            let slack_cart = slack_joint + 1;
            let node_theta = node.theta;
            let node_theta_dot = node.theta_dot;
            // Joint speed rows: θ̇_k + Ts Σ_{j<k} Δu_j within ±limit, softened by s_joint.
            // The joint rows' coefficients are the model's own and never change: only the
            // structural pass writes them, every pass their bounds.
            for i in 0..NUM_JOINTS {
                for side in [1.0, -1.0] {
                    if structural {
                        let a = &mut qp.a[row];
                        for j in 0..k {
                            a[j * NUM_JOINTS + i] = ts;
                        }
                        self.row_values.slacks[row] = RowSlack::new(slack_joint - nu, -side);
                        let (node, joint) = ((k - 1) as u8, i as u8);
                        self.row_values
                            .set_kind(row, RowKind::Speed { node, joint });
                    }
                    set_one_sided(qp, row, side, cfg.speed_limit, node_theta_dot[i]);
                    row += 1;
                }
            }
            // Joint limit rows: θ_k + Σ c(k−j) Δu_j within [lower, upper].
            for i in cfg.limited_joints() {
                for side in [1.0, -1.0] {
                    if structural {
                        let a = &mut qp.a[row];
                        for j in 0..k {
                            a[j * NUM_JOINTS + i] = coeff(k - j);
                        }
                        self.row_values.slacks[row] = RowSlack::new(slack_joint - nu, -side);
                        let (node, joint) = ((k - 1) as u8, i as u8);
                        self.row_values
                            .set_kind(row, RowKind::Angle { node, joint });
                    }
                    let bound = if side > 0.0 {
                        cfg.joint_upper[i]
                    } else {
                        -cfg.joint_lower[i]
                    };
                    set_one_sided(qp, row, side, bound, node_theta[i]);
                    row += 1;
                }
            }
            // Cartesian rows: value + ∇valueᵀ δθ_k + s_cart ≥ bound.
            let row_values = &mut self.row_values;
            let mut cartesian_row = |gradient: &Joints, margin: f64, row: &mut usize| {
                let gradient = if structural {
                    &Joints::repeat(1.0)
                } else {
                    gradient
                };
                let a = &mut qp.a[*row];
                for j in 0..k {
                    let c = coeff(k - j);
                    for i in 0..NUM_JOINTS {
                        a[j * NUM_JOINTS + i] = c * gradient[i];
                    }
                }
                if structural {
                    row_values.slacks[*row] = RowSlack::new(slack_cart - nu, 1.0);
                    let node = (k - 1) as u8;
                    row_values.set_kind(*row, RowKind::Cartesian { node });
                }
                row_values.set_gradient(*row, gradient);
                qp.lb_a[*row] = -margin;
                qp.ub_a[*row] = f64::INFINITY;
                *row += 1;
            };
            for_each_obstacle(cfg, &frames, |gradient, margin| {
                cartesian_row(gradient, margin, &mut row)
            });
            if cfg.min_manipulability > 0.0 {
                let man = ur_manipulability(&cfg.dh, &frames);
                let sign = if man.det < 0.0 { -1.0 } else { 1.0 };
                let margin = sign * man.det - cfg.min_manipulability;
                cartesian_row(&(man.gradient * sign), margin, &mut row);
            }
        }
        debug_assert_eq!(row, cfg.rows_per_node() * n);

        // The obstacle rows inside the first interval: θ(t) = θ₀ + θ̇₀t + u₀t²/2 there, so
        // a row reaches the first node's inputs with coefficient t²/2, and shares node 1's
        // Cartesian slack.
        let slack_cart = nu + 1;
        for check in 1..=cfg.interval_checks {
            let (t, theta_t) =
                merit::interval_angles(cfg, &state.theta, &state.theta_dot, &self.plan[0], check);
            let c = 0.5 * t * t;
            let frames = cached_frames(&self.arm, cache, n + check - 1, &theta_t);
            for_each_obstacle(cfg, &frames, |gradient, margin| {
                let a = &mut qp.a[row];
                for i in 0..NUM_JOINTS {
                    a[i] = if structural { 1.0 } else { c * gradient[i] };
                }
                if structural {
                    self.row_values.slacks[row] = RowSlack::new(slack_cart - nu, 1.0);
                    self.row_values.set_kind(row, RowKind::Dense);
                }
                qp.lb_a[row] = -margin;
                qp.ub_a[row] = f64::INFINITY;
                row += 1;
            });
        }
        debug_assert_eq!(row, m);

        // Hessian and gradient in Δu: pose terms through the scalar coefficients. Block
        // (j, l), j ≥ l, of the inputs of nodes j and l is Σ_{k>j} c(k−j) c(k−l) W_k; c is
        // linear, c(k−l) = c(k−j) + Ts²(j−l), so the block is P_j + Ts²(j−l)·S_j with
        // P_j = Σ_{k>j} c(k−j)² W_k and S_j = Σ_{k>j} c(k−j) W_k: two sums per node instead
        // of one per block, all of positive multiples of the PSD W_k (no cancellation).
        for k in 1..=n {
            let node = &self.nodes[k - 1];
            for j in 0..k {
                let cj = coeff(k - j);
                for i in 0..NUM_JOINTS {
                    qp.g[j * NUM_JOINTS + i] += cj * node.grad[i];
                }
            }
        }
        for j in 0..n {
            let mut p = SMatrix::<f64, 6, 6>::zeros();
            let mut s = SMatrix::<f64, 6, 6>::zeros();
            for k in j + 1..=n {
                let c = coeff(k - j);
                let w = &self.nodes[k - 1].w;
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
        // Joint speeds at the nodes, the inputs themselves, bounds.
        let wv = cfg.weight_speed;
        let wu = cfg.weight_accel;
        for j in 0..n {
            let later_speed_sum = self.nodes[j..n]
                .iter()
                .fold(Joints::zeros(), |s, nd| s + nd.theta_dot);
            for l in 0..n {
                let count = (n - j.max(l)) as f64;
                for i in 0..NUM_JOINTS {
                    qp.h[j * NUM_JOINTS + i][l * NUM_JOINTS + i] += wv * ts * ts * count;
                }
            }
            for i in 0..NUM_JOINTS {
                let v = j * NUM_JOINTS + i;
                qp.h[v][v] += wu;
                qp.g[v] += wv * ts * later_speed_sum[i] + wu * self.plan[j][i];
                qp.lb[v] = -cfg.accel_limit - self.plan[j][i];
                qp.ub[v] = cfg.accel_limit - self.plan[j][i];
            }
        }
        for s in nu..nv {
            qp.h[s][s] = cfg.slack_l2;
            qp.g[s] = cfg.slack_l1;
            qp.lb[s] = 0.0;
            qp.ub[s] = f64::INFINITY;
        }
    }

    /// The first-order optimality residual of the nonlinear program at the current plan:
    /// linearizes there, solves the QP, and returns the largest entry of H·step (the QP's
    /// stationarity is H·step + ∇cost + Aᵀλ = 0 with the exact gradients, so this is the
    /// NLP Lagrangian's gradient) together with the largest step. For tests and reports;
    /// leaves the plan unchanged.
    pub fn kkt_residual(&mut self, state: &RobotState, forecast: &[Pose]) -> Option<(f64, f64)> {
        let n = self.config.horizon;
        if forecast.len() < n {
            return None;
        }
        self.build_qp(state, &forecast[..n]);
        self.lay_out_slacks(SlackSet::all(SLACKS_PER_NODE * n));
        let warm = self.working_set.clone();
        let status =
            self.solver
                .solve_with_rows(&self.config.qp, Some(&warm), &mut self.row_values);
        if status != QpStatus::Optimal {
            return None;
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
        Some((residual + self.solver.kkt_residuals().max(), largest))
    }
}

/// Writes row `row`'s bounds for `side · (value + a·Δ) − s ≤ bound` (side +1: an upper
/// limit; −1: a lower limit given as −lower).
fn set_one_sided<const N: usize, const M: usize>(
    qp: &mut crate::qp::QpProblem<N, M>,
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
/// in the order of the QP's rows.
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

/// Index of variable `j` after dropping the first node (inputs first, then slacks).
fn shift_variable(j: u16, slack0: usize) -> Option<u16> {
    let j = j as usize;
    let moved = if j < slack0 {
        j.checked_sub(NUM_JOINTS)?
    } else {
        let s = j - slack0;
        slack0 + s.checked_sub(SLACKS_PER_NODE)?
    };
    Some(moved as u16)
}
