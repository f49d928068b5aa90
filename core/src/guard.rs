//! The last line of defence between the plan and the arm: a command is sent only if the
//! arm, having executed it, can still brake to rest without a test point crossing a Type-1
//! plane or entering a Type-2 ellipsoid. It does not depend on the optimizer converging,
//! and it checks the nonlinear kinematics, never a linearization.
//!
//! [`CommandGuard::shape`] takes the measured state and the acceleration the controller
//! wants for the next sample, and
//! 1. bounds it: |uᵢ| ≤ the input bound, and |θ̇ᵢ + (Ts + τ)·uᵢ| ≤ the speed bound (the
//!    `speedj` target, which the servo never passes, whenever the next command comes)
//!    where the input bound allows (a joint faster than that decelerates at the input
//!    bound);
//! 2. checks the path the arm would take: the sample's ramp θ₀ + θ̇₀t + ut²/2, then the
//!    stop from the speed it ends with along a straight line in joint space (the servo's
//!    synchronized `speedj(0, a)` at the input bound, with its lag; [`ServoModel`]);
//! 3. when that path crosses a bound, sends the largest fraction of the wanted
//!    acceleration, blended with the straight-line brake, whose path does not
//!    (bisection); when even braking at once crosses, it brakes at once (it moves the arm
//!    least) and says so.
//!
//! "Crosses" is judged per test point and obstacle against the margin the point has now: a
//! point clear of its bound, or within the crossing tolerance past it, must stay within the
//! tolerance, and a point farther past it (after a disturbance, or from a start inside) may
//! not go deeper, so that the arm can always move out. Along the path the arm is checked at joint steps of at most [`JOINT_STEP`].
//!
//! If every command is shaped here, the brake is always available at the next sample: it
//! is the path this sample checked. That is what makes the guard a bound on the damage of
//! an unconverged plan rather than another optimizer.

use crate::kinematics::{Arm, JointFrames};
use crate::mpc::config::{MAX_ELLIPSOIDS, MAX_PLANES, MAX_TEST_POINTS};
use crate::mpc::{MpcConfig, RobotState};
use crate::obstacles::{Ellipsoid, HalfSpace};
use crate::servo::{ServoModel, SpeedCommand};
use crate::test_points::{clearances, TestPoint};
use crate::types::Joints;
use heapless::Vec as FixedVec;

/// Largest change of any joint angle (rad) between two instants at which the path is
/// checked. A test point within 1 m of the joint axes (all of the UR5's are) moves at most
/// 2 cm between checks, and its margin, nearly linear over so short an arc, falls below
/// the smaller of the two checked values by at most the arc's sagitta, 1 m · (0.02)²/8 =
/// 0.05 mm.
pub const JOINT_STEP: f64 = 0.02;

/// Most checks on each part of the path (the sample's ramp, the stop): enough for 1.28 rad
/// of joint travel, more than a sample and a stop at the speed and input bounds take; a
/// longer part is checked at wider steps, which bounds the guard's time.
pub const MAX_CHECKS_PER_PART: usize = 64;

/// How far (m past a plane, or in δ inside an ellipsoid) a point may go beyond the
/// margin it has now before the path counts as crossing: 0.1 mm, a tenth of the UR5's
/// repeatability, so that a plan holding a point exactly at its bound, whose nonlinear
/// path dips past it by its linearization's error, is not taken for one crossing it.
/// (For the case study's ellipsoid 10⁻⁴ in δ is about 0.02 mm.)
pub const CROSSING_TOLERANCE: f64 = 1e-4;

/// How late a command may take effect, by default (s): one state and command period of a
/// CB3's 125 Hz real-time interface (8 ms) plus a computation of 2 ms, the longest the
/// control-step benchmark measures. The state a command is computed from is up to a period
/// old, and the command waits for the next period to act. (`teleop sim` sets it from the
/// emulated interface's period, and to 0 in simulated time, where commands act on time.)
pub const LATE_COMMAND_S: f64 = 0.01;

/// Bisection steps for the fraction of the wanted acceleration (1/64 resolution).
const FRACTION_STEPS: u32 = 6;

/// Most point–obstacle pairs.
const MAX_PAIRS: usize = MAX_TEST_POINTS * (MAX_PLANES + MAX_ELLIPSOIDS);

/// What the guard needs to know: the sample, the bounds, the obstacles and the servo.
#[derive(Clone, Debug)]
pub struct GuardConfig {
    /// Sample interval Ts (s): how long a command is executed before the next.
    pub ts: f64,
    /// Input bound (rad/s²): the largest acceleration of a command, and the deceleration
    /// of the stop.
    pub accel_limit: f64,
    /// Speed bound (rad/s) no command's target exceeds (unless decelerating towards it).
    pub speed_limit: f64,
    /// Type-1 planes (free side nᵀp ≤ b).
    pub planes: FixedVec<HalfSpace, MAX_PLANES>,
    /// Test points kept on the free side of every plane.
    pub type1_points: FixedVec<TestPoint, MAX_TEST_POINTS>,
    /// Type-2 ellipsoids (inflated by the Type-2 radius).
    pub ellipsoids: FixedVec<Ellipsoid, MAX_ELLIPSOIDS>,
    /// Test points kept outside every ellipsoid.
    pub type2_points: FixedVec<TestPoint, MAX_TEST_POINTS>,
    /// How the arm follows a command.
    pub servo: ServoModel,
    /// How late (s) a command may take effect after the state it was computed from: the
    /// arm runs on along its last ramp meanwhile, so the guard checks each command's path
    /// from there too, and the stop from its own ramp's run-on by as long.
    pub late_command_s: f64,
}

impl GuardConfig {
    /// The guard of the MPC problem `config` (its sample, bounds, obstacles and test
    /// points) on the servo `servo`.
    pub fn of_mpc(config: &MpcConfig, servo: ServoModel) -> Self {
        GuardConfig {
            ts: config.ts,
            accel_limit: config.accel_limit,
            speed_limit: config.speed_limit,
            planes: config.planes.clone(),
            type1_points: config.type1_points.clone(),
            ellipsoids: config.ellipsoids.clone(),
            type2_points: config.type2_points.clone(),
            servo,
            late_command_s: LATE_COMMAND_S,
        }
    }
}

/// What the guard did to a command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GuardAction {
    /// Sent as wanted.
    Passed,
    /// Bounded to the input or speed bound; its path is clear.
    Limited,
    /// The wanted command's path crosses a bound: this fraction of it (in [0, 1), blended
    /// with the straight-line brake) was sent instead, the largest whose path is clear.
    Braked {
        /// The fraction of the wanted acceleration kept.
        fraction: f64,
    },
    /// Even braking at once crosses a bound (the arm was moving into it faster than it
    /// can stop): the arm brakes at once.
    NoSafeCommand,
}

impl GuardAction {
    /// True when the guard changed the command's path, not just bounded it.
    pub fn intervened(self) -> bool {
        matches!(
            self,
            GuardAction::Braked { .. } | GuardAction::NoSafeCommand
        )
    }

    /// Short name for logs: `passed`, `limited`, `braked`, `no_safe_command`.
    pub fn as_str(self) -> &'static str {
        match self {
            GuardAction::Passed => "passed",
            GuardAction::Limited => "limited",
            GuardAction::Braked { .. } => "braked",
            GuardAction::NoSafeCommand => "no_safe_command",
        }
    }
}

/// The command the guard lets through.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardedCommand {
    /// Joint accelerations the arm will follow over the sample (rad/s²).
    pub accel: Joints,
    /// The `speedj` that makes the servo follow them.
    pub command: SpeedCommand,
    /// What the guard did.
    pub action: GuardAction,
}

/// The guard of one arm and problem.
#[derive(Clone, Debug)]
pub struct CommandGuard {
    config: GuardConfig,
    arm: Arm,
}

/// Where a command may start to act: at the state it was computed from, and as late as a
/// command may take effect, the arm having run on along its last ramp.
struct Starts {
    on_time: RobotState,
    late: Option<RobotState>,
}

impl Starts {
    fn all(&self) -> impl Iterator<Item = &RobotState> {
        core::iter::once(&self.on_time).chain(self.late.as_ref())
    }
}

/// The margin of every point–obstacle pair at one configuration (m for planes, δ − 1 for
/// ellipsoids; negative past the bound), planes first.
type Margins = FixedVec<f64, MAX_PAIRS>;

impl CommandGuard {
    /// The guard of `config` on the kinematics `arm`.
    pub fn new(config: GuardConfig, arm: Arm) -> Self {
        CommandGuard { config, arm }
    }

    /// The configuration in use.
    pub fn config(&self) -> &GuardConfig {
        &self.config
    }

    /// The command to send from the measured `state` when the controller wants the joint
    /// accelerations `wanted` (rad/s²) for the next sample (see the module documentation),
    /// the arm being on a ramp at `running` (rad/s², the last command's; zero at rest):
    /// the command may take effect up to [`GuardConfig::late_command_s`] after `state`,
    /// the arm running on along that ramp meanwhile, and its path is checked from there
    /// too. A non-finite state or acceleration brakes (towards zero speed, if the speed is
    /// finite).
    pub fn shape(&self, state: &RobotState, running: &Joints, wanted: &Joints) -> GuardedCommand {
        let finite = |j: &Joints| j.iter().all(|v| v.is_finite());
        if !finite(&state.theta) || !finite(&state.theta_dot) || !finite(wanted) {
            return self.brake(state, GuardAction::NoSafeCommand);
        }
        let late = if finite(running) && self.config.late_command_s > 0.0 {
            Some(state.after(running, self.config.late_command_s))
        } else {
            None
        };
        let starts = Starts {
            on_time: *state,
            late,
        };
        let bounded = self.bounded(&state.theta_dot, wanted);
        let floor = self.floor(&state.theta);
        if self.clear_from(&starts, &bounded, &floor) {
            let action = if bounded == *wanted {
                GuardAction::Passed
            } else {
                GuardAction::Limited
            };
            return self.command(state, bounded, action);
        }
        if !self.brake_is_clear(&starts, &floor) {
            return self.brake(state, GuardAction::NoSafeCommand);
        }
        // Blend the wish with the ramp of the brake (within one sample of rest: the ramp
        // to rest at the sample's end, which the brake itself outruns).
        let brake = self.brake_accel(&state.theta_dot);
        let (mut clear, mut crossing) = (0.0, 1.0);
        for _ in 0..FRACTION_STEPS {
            let mid = 0.5 * (clear + crossing);
            if self.clear_from(&starts, &(brake + (bounded - brake) * mid), &floor) {
                clear = mid;
            } else {
                crossing = mid;
            }
        }
        if clear == 0.0 && !self.clear_from(&starts, &brake, &floor) {
            return self.brake(state, GuardAction::Braked { fraction: 0.0 });
        }
        let accel = brake + (bounded - brake) * clear;
        self.command(state, accel, GuardAction::Braked { fraction: clear })
    }

    fn command(&self, state: &RobotState, accel: Joints, action: GuardAction) -> GuardedCommand {
        GuardedCommand {
            accel,
            command: self
                .config
                .servo
                .ramp(&state.theta_dot, &accel, self.config.ts),
            action,
        }
    }

    /// The brake: the straight-line ramp at the input bound, or, for an arm that the input
    /// bound brings to rest within the sample, `speedj(0, a)` itself at the input bound
    /// (its acceleration reported as the sample's mean deceleration).
    fn brake(&self, state: &RobotState, action: GuardAction) -> GuardedCommand {
        let speed = if state.theta_dot.iter().all(|v| v.is_finite()) {
            state.theta_dot
        } else {
            Joints::zeros()
        };
        let accel = self.brake_accel(&speed);
        if self.stops_within_sample(&speed) {
            GuardedCommand {
                accel,
                command: SpeedCommand {
                    target: Joints::zeros(),
                    accel: self.config.accel_limit,
                },
                action,
            }
        } else {
            GuardedCommand {
                accel,
                command: self.config.servo.ramp(&speed, &accel, self.config.ts),
                action,
            }
        }
    }

    /// True when the input bound brings joints moving at `speed` to rest within a sample.
    fn stops_within_sample(&self, speed: &Joints) -> bool {
        speed.amax() <= self.config.accel_limit * self.config.ts
    }

    /// True when the brake's path from each start keeps clear of `floor`.
    fn brake_is_clear(&self, starts: &Starts, floor: &Margins) -> bool {
        let state = &starts.on_time;
        if self.stops_within_sample(&state.theta_dot) {
            starts
                .all()
                .all(|s| self.stop_is_clear(&s.theta, &s.theta_dot, floor))
        } else {
            let brake = self.brake_accel(&state.theta_dot);
            self.clear_from(starts, &brake, floor)
        }
    }

    /// True when the path of a sample at `accel` keeps clear of `floor` from each start.
    fn clear_from(&self, starts: &Starts, accel: &Joints, floor: &Margins) -> bool {
        starts.all().all(|s| self.path_is_clear(s, accel, floor))
    }

    /// `wanted` within the input bound, and within what keeps each joint's `speedj` target
    /// (the ramp's end led by the servo lag) inside the speed bound: the servo never passes
    /// its target, so the joint stays within the bound however late the next command comes
    /// (a joint already beyond what the input bound can bring back over that time
    /// decelerates at the input bound).
    fn bounded(&self, speed: &Joints, wanted: &Joints) -> Joints {
        let (a, v, ts) = (
            self.config.accel_limit,
            self.config.speed_limit,
            self.config.ts + self.config.servo.lag_s,
        );
        Joints::from_fn(|i, _| {
            let lo = ((-v - speed[i]) / ts).max(-a);
            let hi = ((v - speed[i]) / ts).min(a);
            if lo <= hi {
                wanted[i].clamp(lo, hi)
            } else if speed[i] > 0.0 {
                -a
            } else {
                a
            }
        })
    }

    /// The straight-line brake over one sample: every joint decelerates in proportion to
    /// its speed, the fastest at the input bound, none past rest.
    fn brake_accel(&self, speed: &Joints) -> Joints {
        let lead = speed.amax();
        if !lead.is_finite() || lead == 0.0 {
            return Joints::zeros();
        }
        let rate = (self.config.accel_limit / lead).min(1.0 / self.config.ts);
        -speed * rate
    }

    /// The margins below which no point may go on the path: the crossing tolerance past
    /// the bound, or, for a point already farther past it, its margin now. (Not the margin
    /// now less the tolerance: that would let a point held at the bound sink by the
    /// tolerance every sample.)
    fn floor(&self, theta: &Joints) -> Margins {
        let mut floor = self.margins(&self.arm.frames(theta));
        for m in floor.iter_mut() {
            *m = m.min(-CROSSING_TOLERANCE);
        }
        floor
    }

    fn margins(&self, frames: &JointFrames) -> Margins {
        let c = &self.config;
        let mut out = Margins::new();
        clearances(
            &c.planes,
            &c.type1_points,
            &c.ellipsoids,
            &c.type2_points,
            frames,
            // Capacity for every pair: nothing is left out.
            |m| {
                let _ = out.push(m);
            },
        );
        out
    }

    fn clear_at(&self, theta: &Joints, floor: &Margins) -> bool {
        self.margins(&self.arm.frames(theta))
            .iter()
            .zip(floor)
            .all(|(m, f)| m >= f)
    }

    /// The path of a sample at `accel` from `state` and of the stop after it, checked at
    /// joint steps of at most [`JOINT_STEP`].
    fn path_is_clear(&self, state: &RobotState, accel: &Joints, floor: &Margins) -> bool {
        let ts = self.config.ts;
        let late = self.config.late_command_s;
        let speed = &state.theta_dot;
        let at = |t: f64| state.after(accel, t);
        // The sample's ramp, and its run-on while the next command is late: no joint
        // travels farther than |θ̇|t + |u|t²/2.
        let (t_end, travel) = {
            let t = ts + late;
            (t, (speed.abs() * t + accel.abs() * (0.5 * t * t)).amax())
        };
        let checks = checks_for(travel);
        for j in 1..=checks {
            if !self.clear_at(&at(t_end * j as f64 / checks as f64).theta, floor) {
                return false;
            }
        }
        // The stop, along the straight line of the speed the ramp ends with: on time, and
        // as late as the next command may come.
        let on_time = at(ts);
        if !self.stop_is_clear(&on_time.theta, &on_time.theta_dot, floor) {
            return false;
        }
        late <= 0.0 || {
            let late = at(t_end);
            self.stop_is_clear(&late.theta, &late.theta_dot, floor)
        }
    }

    /// The stop from joints at `theta` moving at `speed` under `speedj(0, a)` at the input
    /// bound: a straight line in joint space as long as the servo's stop distance.
    fn stop_is_clear(&self, theta: &Joints, speed: &Joints, floor: &Margins) -> bool {
        let lead = speed.amax();
        if lead == 0.0 {
            return true;
        }
        let distance = self
            .config
            .servo
            .stop_distance(lead, self.config.accel_limit);
        let stop = speed * (distance / lead);
        let checks = checks_for(distance);
        (1..=checks).all(|j| self.clear_at(&(theta + stop * (j as f64 / checks as f64)), floor))
    }
}

/// Checks of a path part along which no joint travels farther than `travel` (rad).
fn checks_for(travel: f64) -> usize {
    let n = libm::ceil(travel / JOINT_STEP);
    if n.is_finite() && n >= 1.0 {
        (n as usize).min(MAX_CHECKS_PER_PART)
    } else {
        1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::test_servo::simulate;
    use core::f64::consts::{FRAC_PI_2, PI};

    const TABLE_BOUND: f64 = 0.15;

    fn guard() -> CommandGuard {
        let mpc = MpcConfig::paper();
        CommandGuard::new(
            GuardConfig::of_mpc(&mpc, ServoModel::EMULATED_UR),
            Arm::ur5(),
        )
    }

    /// A wrist-down pose above the table, away from the case, whose flange (the lowest
    /// Type-1 point) is at height `z` (m): the shoulder angle found by Newton steps.
    fn flange_at(z: f64) -> Joints {
        let arm = Arm::ur5();
        let mut theta = Joints::new(PI, -1.0, 1.6, -2.2, -FRAC_PI_2, 0.0);
        for _ in 0..50 {
            let h = arm.frames(&theta).ee_position()[2] - z;
            let mut up = theta;
            up[1] += 1e-6;
            let slope =
                (arm.frames(&up).ee_position()[2] - arm.frames(&theta).ee_position()[2]) / 1e-6;
            theta[1] -= h / slope;
        }
        let frames = arm.frames(&theta);
        assert!((frames.ee_position()[2] - z).abs() < 1e-9);
        let g = guard();
        let margins = g.margins(&frames);
        // The flange is the point nearest the table; the others and the case are clear.
        assert!((margins[2] - (z - TABLE_BOUND)).abs() < 1e-9, "{margins:?}");
        assert!(
            margins[0] > 0.05 && margins[1] > 0.05 && margins[3..].iter().all(|m| *m > 0.1),
            "{margins:?}"
        );
        theta
    }

    /// The joint speeds (rad/s) that move the flange straight down at about `speed` (m/s):
    /// shoulder and elbow only, found from the flange's Jacobian by finite differences.
    fn downwards(theta: &Joints, speed: f64) -> Joints {
        let arm = Arm::ur5();
        let p = arm.frames(theta).ee_position();
        let column = |j: usize| {
            let mut t = *theta;
            t[j] += 1e-6;
            (arm.frames(&t).ee_position() - p) / 1e-6
        };
        // Solve [∂p/∂θ₂ ∂p/∂θ₃] (x, z) rows for (0, −speed) on x and z.
        let (a, b) = (column(1), column(2));
        let det = a[0] * b[2] - b[0] * a[2];
        let w2 = (b[0] * speed) / det;
        let w3 = -(a[0] * speed) / det;
        let mut v = Joints::zeros();
        v[1] = w2;
        v[2] = w3;
        v
    }

    /// Lowest flange height (m) when the arm, from `state`, executes `command` for a sample
    /// and is then told to brake (`speedj(0, a)` at the input bound), on an independent
    /// integration of the servo.
    fn lowest_flange(state: &RobotState, command: &SpeedCommand) -> f64 {
        let arm = Arm::ur5();
        let brake = SpeedCommand {
            target: Joints::zeros(),
            accel: 5.0,
        };
        let mut lowest = f64::INFINITY;
        let (mut q, mut v) = (state.theta, state.theta_dot);
        for (cmd, duration) in [(command, 0.1), (&brake, 1.0)] {
            simulate(
                ServoModel::EMULATED_UR.lag_s,
                &mut q,
                &mut v,
                cmd,
                duration,
                &mut |q| {
                    lowest = lowest.min(arm.frames(q).ee_position()[2]);
                },
            );
        }
        lowest
    }

    #[test]
    fn a_clear_command_passes_unchanged() {
        let g = guard();
        let theta = flange_at(0.4);
        let state = RobotState {
            theta,
            theta_dot: downwards(&theta, 0.1),
        };
        let wanted = Joints::new(0.5, -0.5, 0.2, 0.0, 0.0, 0.0);
        let out = g.shape(&state, &Joints::zeros(), &wanted);
        assert_eq!(out.action, GuardAction::Passed);
        assert_eq!(out.accel, wanted);
    }

    #[test]
    fn full_speed_into_the_table_from_close_brakes_at_once() {
        let g = guard();
        let theta = flange_at(0.2);
        let state = RobotState {
            theta,
            theta_dot: downwards(&theta, 1.0),
        };
        assert!(state.theta_dot.amax() <= 1.5, "{}", state.theta_dot);
        let out = g.shape(&state, &Joints::zeros(), &Joints::zeros());
        assert_eq!(out.action, GuardAction::NoSafeCommand);
        // The brake: every joint decelerating in proportion, the fastest at the bound.
        assert!((out.accel.amax() - 5.0).abs() < 1e-12);
        for i in 0..6 {
            assert!(out.accel[i] * state.theta_dot[i] <= 0.0);
        }
        // It still goes through: 5 cm is less than the arm needs to stop from 1 m/s.
        assert!(lowest_flange(&state, &out.command) < TABLE_BOUND);
    }

    #[test]
    fn into_the_table_from_farther_keeps_the_most_of_the_plan_that_can_stop() {
        let g = guard();
        let theta = flange_at(0.3);
        let state = RobotState {
            theta,
            theta_dot: downwards(&theta, 0.8),
        };
        // The operator's hand keeps pushing down: the plan accelerates into the table.
        let wanted = state.theta_dot * (5.0 / state.theta_dot.amax());
        let out = g.shape(&state, &Joints::zeros(), &wanted);
        let GuardAction::Braked { fraction } = out.action else {
            panic!("{:?}", out.action);
        };
        assert!(fraction < 1.0);
        // Independent truth: the servo integrated in fine steps, then told to brake, keeps
        // the flange above the bound (within the tolerance and the lag's tail) ...
        // (from the state, and from where the arm is if the command acts late, the arm
        // coasting meanwhile)
        let late = state.after(&Joints::zeros(), LATE_COMMAND_S);
        let lowest = lowest_flange(&state, &out.command).min(lowest_flange(&late, &out.command));
        assert!(lowest >= TABLE_BOUND - 5e-4, "lowest {lowest}");
        // ... and a few sixty-fourths more of the plan would have gone through.
        let brake = g.brake_accel(&state.theta_dot);
        let more = brake + (wanted - brake) * (fraction + 4.0 / 64.0);
        let more = g.config.servo.ramp(&state.theta_dot, &more, 0.1);
        let worst = lowest_flange(&state, &more).min(lowest_flange(&late, &more));
        assert!(worst < TABLE_BOUND - 1e-4, "{worst}");
    }

    #[test]
    fn grazing_along_the_table_passes() {
        let g = guard();
        let theta = flange_at(TABLE_BOUND + 1e-3);
        // The base joint turns the whole arm about the vertical: heights stay.
        let mut theta_dot = Joints::zeros();
        theta_dot[0] = 1.0;
        let state = RobotState { theta, theta_dot };
        let out = g.shape(
            &state,
            &Joints::zeros(),
            &Joints::new(2.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        );
        assert_eq!(out.action, GuardAction::Passed);
    }

    #[test]
    fn a_point_inside_by_a_millimetre_may_leave_but_not_go_deeper() {
        let g = guard();
        let theta = flange_at(TABLE_BOUND - 1e-3);
        let at_rest = RobotState {
            theta,
            theta_dot: Joints::zeros(),
        };
        let down = downwards(&theta, 1.0);
        let out = g.shape(&at_rest, &Joints::zeros(), &(down * 2.0));
        assert!(out.action.intervened(), "{:?}", out.action);
        assert!(lowest_flange(&at_rest, &out.command) >= TABLE_BOUND - 1e-3 - 5e-4);
        let out = g.shape(&at_rest, &Joints::zeros(), &(-down * 2.0));
        assert_eq!(out.action, GuardAction::Passed);
        assert!(lowest_flange(&at_rest, &out.command) >= TABLE_BOUND - 1e-3 - 1e-6);
    }

    #[test]
    fn the_speed_bound_limits_the_command() {
        let g = guard();
        let theta = flange_at(0.4);
        let mut theta_dot = Joints::zeros();
        theta_dot[0] = 1.45;
        theta_dot[5] = -2.0;
        let state = RobotState { theta, theta_dot };
        let out = g.shape(
            &state,
            &Joints::zeros(),
            &Joints::new(3.0, 0.0, 0.0, 0.0, 0.0, 9.0),
        );
        assert_eq!(out.action, GuardAction::Limited);
        // The target, the ramp's end led by the lag, is at the bound.
        assert!((out.command.target[0] - 1.5).abs() < 1e-12);
        // A joint beyond the bound decelerates at the input bound, whatever was wanted.
        assert_eq!(out.accel[5], 5.0);
    }

    #[test]
    fn a_non_finite_wish_brakes() {
        let g = guard();
        let theta = flange_at(0.4);
        let state = RobotState {
            theta,
            theta_dot: Joints::repeat(0.2),
        };
        let out = g.shape(&state, &Joints::zeros(), &Joints::repeat(f64::NAN));
        assert_eq!(out.action, GuardAction::NoSafeCommand);
        assert!(out.accel.iter().all(|a| *a < 0.0));
        assert!(out.command.target.iter().all(|v| v.is_finite()));
    }
}
