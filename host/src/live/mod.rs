//! The live controller `teleop run`: a loop at Ts on a dedicated real-time thread that
//! takes the newest tracker pose, forecasts the hand, asks a [`Controller`] for a joint
//! speed command and streams it as `speedj`, with a deadline monitor and watchdogs:
//!
//! - tracker silent > `watchdog.tracker_timeout` → `stopj(limits.accel)`: the arm
//!   decelerates to rest within the acceleration bound; resumes when poses return;
//! - robot state stale or connection lost → `stopj` if still possible, reconnect with
//!   back-off, then wait for an operator re-arm;
//! - protective stop (or any non-normal safety mode) → hold; resume only after the safety
//!   mode is normal again *and* the operator re-arms, with the controller reset so it
//!   plans from the arm's actual state (never snapping back to a stale target);
//! - stop request (Ctrl-C) → `stopj(limits.accel)`, wait for rest, exit.
//!
//! The MPC plugs in through [`Controller`], the tracker link through [`PoseSource`], the
//! forecast through [`Forecaster`], the robot through [`RobotLink`].

pub mod config;
pub mod forecast;
pub mod mpc_config;
pub mod mpc_controller;
pub mod rt;
pub mod session_log;
pub mod tracker_source;

use config::LiveConfig;
use session_log::{Row, SessionLog};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use teleop_core::types::{Joints, Vec3};
use teleop_ur::client::{ReconnectingClient, SessionError};
use teleop_ur::{RobotState, SafetyMode};

/// A hand pose in the robot base frame: position (m) and unit quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose {
    /// Position (m).
    pub p: Vec3,
    /// Orientation, unit quaternion (w, x, y, z).
    pub q: [f64; 4],
}

/// The tracker side: the newest calibrated hand pose and when it arrived.
pub trait PoseSource {
    /// The newest pose (already mapped into the robot base frame) and its arrival time,
    /// or `None` if none has arrived yet.
    fn latest(&mut self) -> Option<(HandPose, Instant)>;
}

/// Hand-pose forecast over the horizon.
pub trait Forecaster {
    /// Fills `out` with `n` predicted poses, `ts` apart, starting one sample ahead;
    /// `latest` arrived at `at`.
    fn forecast(
        &mut self,
        latest: &HandPose,
        at: Instant,
        n: usize,
        ts: f64,
        out: &mut Vec<HandPose>,
    );
}

/// The trivial forecast: the hand stays where it is (stand-in until the core forecast).
pub struct HoldForecast;

impl Forecaster for HoldForecast {
    fn forecast(
        &mut self,
        latest: &HandPose,
        _at: Instant,
        n: usize,
        _ts: f64,
        out: &mut Vec<HandPose>,
    ) {
        out.clear();
        out.extend(std::iter::repeat_n(*latest, n));
    }
}

/// One controller step's answer: the joint speed to command now (rad/s) and the one its
/// plan holds for the next sample (sent instead if the next step misses its deadline).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedPlan {
    /// Command for this sample (rad/s).
    pub now: Joints,
    /// Planned command for the next sample (rad/s).
    pub next: Joints,
}

/// Why a controller step produced no command.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The solver failed (status text).
    #[error("controller failed: {0}")]
    Failed(String),
}

/// What a controller step computed besides the command, for the session log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    /// Planned joint accelerations over the sample (rad/s²).
    pub accel: Joints,
    /// Largest soft-constraint slack of the plan.
    pub max_slack: f64,
    /// SQP steps taken.
    pub sqp_iterations: u32,
    /// QP iterations summed over the SQP steps.
    pub qp_iterations: u32,
    /// How the optimization ended (short name).
    pub status: &'static str,
}

/// How long before a sample the loop starts rehearsing it ([`Controller::rehearse`]) at a
/// sample time `ts` (s): 5 ms, enough for a rehearsal of the slowest sample (its QP work is
/// bounded; a cold one takes up to about 1.5 ms) after a sleep that overshoots by a
/// millisecond or more. `None` (no rehearsal) when Ts is under 50 ms: the lead would then
/// be a tenth of the period or more.
pub fn rehearsal_lead(ts: f64) -> Option<Duration> {
    (ts >= 0.05).then_some(Duration::from_millis(5))
}

/// How much longer than the one before it a rehearsal is allowed to take when
/// [`wait_for_sample`] decides whether another fits before the sample.
const REHEARSAL_SPREAD: f64 = 1.5;
/// Time [`wait_for_sample`] keeps free besides, for a clock reading and a yield.
const REHEARSAL_MARGIN: Duration = Duration::from_micros(50);
/// The most a sample starts before it is due, after its last rehearsal: the interval
/// between two `speedj` commands then stays within Ts ± 0.5 ms of it.
const EARLY_START_MAX: Duration = Duration::from_micros(500);

/// Waits for the sample due at `next`, and returns when it should start.
///
/// Without a `lead`, or when less than the lead is left, it sleeps until `next`. Otherwise
/// it sleeps until `lead` before `next` and calls `rehearse`; when that ran (it returns
/// true), it rehearses again and again, yielding the CPU in between, while one more
/// rehearsal fits before `next` (1.5 times the last one's length, plus 50 µs). Each
/// rehearsal is the same work, so the last one's length tells the next one's. After the
/// last it yields once more and the sample starts, early by what was left (at most
/// 0.5 ms: when more is left, after a long rehearsal, it waits awake until 0.5 ms before
/// `next`).
///
/// Why it does not wait out the rest: whatever the control thread does between a
/// rehearsal and the sample costs the sample its warm caches and predictors. On a virtual
/// machine, with every step timed both paced and back to back (`control_timing --
/// --alternate`), a paced step took 1.8 times its time back to back after a plain sleep,
/// and 1.03–1.04 times with these rehearsals.
///
/// Each yield lets the UR client's reader threads, which share the control thread's CPU
/// and real-time priority, deliver the robot's state; a rehearsal holds them off for its
/// length, as a sample does. Returns true when a rehearsal ended after `next`: the sample
/// then starts late by the overrun.
pub fn wait_for_sample(
    next: Instant,
    lead: Option<Duration>,
    mut rehearse: impl FnMut() -> bool,
) -> bool {
    let rehearse_at = lead.and_then(|lead| next.checked_sub(lead));
    if let Some(at) = rehearse_at.filter(|at| *at > Instant::now()) {
        std::thread::sleep(at.saturating_duration_since(Instant::now()));
        let mut started = Instant::now();
        // A sleep that overshot the sample leaves no time for a rehearsal.
        if started < next && rehearse() {
            let mut last = started.elapsed();
            loop {
                started = Instant::now();
                if started + last.mul_f64(REHEARSAL_SPREAD) + REHEARSAL_MARGIN >= next {
                    break;
                }
                std::thread::yield_now();
                if !rehearse() {
                    break;
                }
                last = started.elapsed();
            }
            let late = Instant::now() > next;
            // The reader threads deliver what came during the last rehearsal.
            std::thread::yield_now();
            if let Some(earliest) = next.checked_sub(EARLY_START_MAX) {
                while Instant::now() < earliest {
                    std::thread::yield_now();
                }
            }
            return late;
        }
    }
    std::thread::sleep(next.saturating_duration_since(Instant::now()));
    false
}

/// The MPC (or any controller): robot state and hand forecast in, joint speeds out.
pub trait Controller {
    /// Computes the command for this sample.
    fn step(
        &mut self,
        state: &RobotState,
        forecast: &[HandPose],
    ) -> Result<SpeedPlan, ControlError>;
    /// Forgets warm-start data (after a stop, before resuming from the actual state).
    fn reset(&mut self) {}
    /// Runs the last step's computation again without changing what the next step does,
    /// shortly before it, so that it starts with its code and data in the caches (see
    /// `Mpc::rehearse`); true if it did. Nothing to do by default, or before a first step.
    fn rehearse(&mut self) -> bool {
        false
    }
    /// The figures of the last step, if the controller has any.
    fn diagnostics(&self) -> Option<Diagnostics> {
        None
    }
}

/// The robot side of the loop.
pub trait RobotLink {
    /// The newest robot state, `Err` if stale or disconnected (the link reconnects).
    fn state(&mut self) -> Result<RobotState, SessionError>;
    /// Streams `speedj(qd, a, t)`.
    fn speedj(&mut self, qd: Joints, a: f64, t: f64) -> Result<(), SessionError>;
    /// Sends `stopj(a)`.
    fn stopj(&mut self, a: f64) -> Result<(), SessionError>;
}

impl RobotLink for ReconnectingClient {
    fn state(&mut self) -> Result<RobotState, SessionError> {
        match self.poll() {
            Some(c) => c.state(),
            None => Err(SessionError::Closed),
        }
    }
    fn speedj(&mut self, qd: Joints, a: f64, t: f64) -> Result<(), SessionError> {
        self.client().ok_or(SessionError::Closed)?.speedj(qd, a, t)
    }
    fn stopj(&mut self, a: f64) -> Result<(), SessionError> {
        self.client().ok_or(SessionError::Closed)?.stopj(a)
    }
}

/// What the loop is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the operator to arm (at start and after every hold).
    WaitingForArm,
    /// Following the hand.
    Tracking,
    /// Tracker silent: decelerating / at rest until poses return.
    TrackerLost,
    /// Robot state stale or connection lost.
    RobotLost,
    /// Safety stop on the robot: hold until normal and re-armed.
    SafetyHold,
    /// Stopping for exit.
    Stopping,
}

impl Phase {
    /// Name in the session log.
    pub fn name(&self) -> &'static str {
        match self {
            Phase::WaitingForArm => "waiting_for_arm",
            Phase::Tracking => "tracking",
            Phase::TrackerLost => "tracker_lost",
            Phase::RobotLost => "robot_lost",
            Phase::SafetyHold => "safety_hold",
            Phase::Stopping => "stopping",
        }
    }
}

/// Operator inputs shared with other threads (Ctrl-C handler, console).
#[derive(Debug, Default)]
pub struct Operator {
    /// Set to arm / re-arm; the loop clears it when it takes effect.
    pub arm: AtomicBool,
    /// Set to request a controlled stop and exit.
    pub stop: AtomicBool,
}

/// Counters of a run (also in the session log).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunStats {
    /// Samples run.
    pub steps: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Largest |commanded speed| sent (rad/s).
    pub max_command: f64,
    /// Largest change between consecutive commands divided by Ts (rad/s²).
    pub max_command_accel: f64,
    /// Times the tracker watchdog fired.
    pub tracker_losses: u64,
    /// Times the robot was lost.
    pub robot_losses: u64,
    /// Safety holds.
    pub safety_holds: u64,
    /// Rehearsals that ended after their sample was due (the sample started late by the
    /// overrun).
    pub rehearsal_overruns: u64,
}

/// How a loop runs besides its parts.
pub struct LoopOptions {
    /// Operator inputs (arm, stop).
    pub operator: Arc<Operator>,
    /// Session log, if any.
    pub log: Option<SessionLog>,
    /// Compute everything, command nothing.
    pub dry_run: bool,
}

/// The live loop: call [`LiveLoop::step`] every Ts (or [`LiveLoop::run`]).
pub struct LiveLoop<C, P, F, R> {
    config: LiveConfig,
    controller: C,
    source: P,
    forecaster: F,
    robot: R,
    operator: Arc<Operator>,
    log: Option<SessionLog>,
    dry_run: bool,
    phase: Phase,
    last_sent: Joints,
    fallback: Option<Joints>,
    forecast: Vec<HandPose>,
    start: Instant,
    had_state: bool,
    /// Counters.
    pub stats: RunStats,
}

impl<C: Controller, P: PoseSource, F: Forecaster, R: RobotLink> LiveLoop<C, P, F, R> {
    /// A loop (validated config), waiting for the operator to arm.
    pub fn new(
        config: LiveConfig,
        controller: C,
        source: P,
        forecaster: F,
        robot: R,
        options: LoopOptions,
    ) -> Self {
        let LoopOptions {
            operator,
            log,
            dry_run,
        } = options;
        Self {
            config,
            controller,
            source,
            forecaster,
            robot,
            operator,
            log,
            dry_run,
            phase: Phase::WaitingForArm,
            last_sent: Joints::zeros(),
            fallback: None,
            forecast: Vec::new(),
            start: Instant::now(),
            had_state: false,
            stats: RunStats::default(),
        }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The robot link (tests inspect it).
    pub fn robot(&mut self) -> &mut R {
        &mut self.robot
    }

    fn event(&mut self, what: &str) {
        log::warn!("live: {what}");
        if let Some(l) = &mut self.log {
            l.event(self.start.elapsed().as_secs_f64(), self.phase.name(), what);
        }
    }

    fn set_phase(&mut self, p: Phase, why: &str) {
        if self.phase != p {
            self.phase = p;
            self.event(why);
        }
    }

    fn stop_arm(&mut self) {
        self.last_sent = Joints::zeros();
        self.fallback = None;
        if !self.dry_run {
            if let Err(e) = self.robot.stopj(self.config.limits.accel) {
                log::warn!("live: stopj not sent: {e}");
            }
        }
    }

    /// One sample. Returns `false` once a requested stop has completed.
    pub fn step(&mut self) -> bool {
        let ts = self.config.control.ts;
        let accel = self.config.limits.accel;
        self.stats.steps += 1;
        let state = self.robot.state();
        // Exit request.
        if self.operator.stop.load(Ordering::SeqCst) {
            if self.phase != Phase::Stopping {
                self.set_phase(Phase::Stopping, "stop requested: decelerating to rest");
                self.stop_arm();
            }
            let at_rest = state.as_ref().map(|s| s.qd.amax() < 1e-3).unwrap_or(true);
            self.write_row(state.as_ref().ok(), None, None, 0.0, None);
            return !at_rest;
        }
        let s = match state {
            Ok(s) => {
                self.had_state = true;
                s
            }
            Err(_) if !self.had_state => {
                // Not connected yet: nothing was lost.
                self.write_row(None, None, None, 0.0, None);
                return true;
            }
            Err(e) => {
                // An Enter pressed before or during the loss must not re-arm after it.
                self.operator.arm.store(false, Ordering::SeqCst);
                if self.phase != Phase::RobotLost {
                    self.stats.robot_losses += 1;
                    self.stop_arm();
                    self.set_phase(
                        Phase::RobotLost,
                        &format!(
                            "robot state unavailable ({e}): stop, wait for reconnection and re-arm"
                        ),
                    );
                }
                self.write_row(None, None, None, 0.0, None);
                return true;
            }
        };
        if !s.safety_mode.allows_motion() {
            if self.phase != Phase::SafetyHold {
                self.stats.safety_holds += 1;
                self.last_sent = Joints::zeros();
                self.fallback = None;
                self.set_phase(
                    Phase::SafetyHold,
                    &format!(
                        "robot safety mode {:?}: hold until normal and re-armed",
                        s.safety_mode
                    ),
                );
            }
            self.operator.arm.store(false, Ordering::SeqCst);
            self.write_row(Some(&s), None, None, 0.0, None);
            return true;
        }
        if matches!(self.phase, Phase::SafetyHold | Phase::RobotLost) {
            // Only a press made from now on re-arms.
            self.operator.arm.store(false, Ordering::SeqCst);
            self.set_phase(
                Phase::WaitingForArm,
                "robot normal again: waiting for the operator to re-arm",
            );
        }
        if self.phase == Phase::WaitingForArm {
            if self.operator.arm.swap(false, Ordering::SeqCst) {
                self.controller.reset();
                self.set_phase(Phase::Tracking, "armed");
            } else {
                self.write_row(Some(&s), None, None, 0.0, None);
                return true;
            }
        }
        // Tracker watchdog.
        let pose = self.source.latest();
        let fresh = pose
            .filter(|(_, at)| at.elapsed().as_secs_f64() <= self.config.watchdog.tracker_timeout);
        let Some((hand, hand_at)) = fresh else {
            if self.phase != Phase::TrackerLost {
                self.stats.tracker_losses += 1;
                self.stop_arm();
                self.set_phase(Phase::TrackerLost, "tracker silent: decelerating to rest");
            }
            self.write_row(Some(&s), None, None, 0.0, None);
            return true;
        };
        if self.phase == Phase::TrackerLost {
            self.controller.reset();
            self.set_phase(
                Phase::Tracking,
                "tracker back: resuming from the actual state",
            );
        }
        // Controller with deadline monitor.
        let mut forecast = std::mem::take(&mut self.forecast);
        self.forecaster.forecast(
            &hand,
            hand_at,
            self.config.control.horizon,
            ts,
            &mut forecast,
        );
        let t0 = Instant::now();
        let result = self.controller.step(&s, &forecast);
        self.forecast = forecast;
        let solve = t0.elapsed().as_secs_f64();
        let budget = ts * self.config.control.deadline_fraction;
        let cmd = match result {
            Ok(plan) if solve <= budget => {
                self.fallback = Some(plan.next);
                plan.now
            }
            Ok(plan) => {
                self.stats.deadline_misses += 1;
                let fb = self.fallback.take().unwrap_or(plan.now);
                self.fallback = Some(plan.next);
                self.event(&format!("deadline miss: controller took {:.1} ms (budget {:.1} ms); sent the previous plan's next input", solve * 1e3, budget * 1e3));
                fb
            }
            Err(e) => {
                self.event(&format!("{e}: sent the previous plan's next input"));
                self.fallback.take().unwrap_or(Joints::zeros())
            }
        };
        // Last line of defence: speed and acceleration limits on what is sent.
        let vmax = self.config.limits.speed;
        let dv = accel * ts;
        let clamped = Joints::from_fn(|i, _| {
            cmd[i]
                .clamp(-vmax, vmax)
                .clamp(self.last_sent[i] - dv, self.last_sent[i] + dv)
        });
        if (clamped - cmd).amax() > 1e-9 {
            log::debug!("live: command clamped to the limits");
        }
        self.stats.max_command = self.stats.max_command.max(clamped.amax());
        self.stats.max_command_accel = self
            .stats
            .max_command_accel
            .max((clamped - self.last_sent).amax() / ts);
        self.last_sent = clamped;
        if !self.dry_run {
            if let Err(e) = self
                .robot
                .speedj(clamped, accel, self.config.watchdog.speedj_hold)
            {
                self.event(&format!("speedj not sent: {e}"));
            }
        }
        let diagnostics = self.controller.diagnostics();
        self.write_row(Some(&s), Some(&hand), Some(&clamped), solve, diagnostics);
        true
    }

    fn write_row(
        &mut self,
        s: Option<&RobotState>,
        hand: Option<&HandPose>,
        cmd: Option<&Joints>,
        solve: f64,
        diagnostics: Option<Diagnostics>,
    ) {
        if let Some(l) = &mut self.log {
            l.row(&Row {
                t: self.start.elapsed().as_secs_f64(),
                phase: self.phase.name(),
                state: s.copied(),
                hand: hand.copied(),
                command: cmd.copied(),
                diagnostics,
                solve_s: solve,
            });
        }
    }

    /// Runs at Ts until a requested stop completes; `max_steps` bounds the run (tests).
    pub fn run(&mut self, max_steps: Option<u64>) -> RunStats {
        let period = Duration::from_secs_f64(self.config.control.ts);
        let lead = rehearsal_lead(self.config.control.ts);
        let mut next = Instant::now();
        loop {
            if !self.step() {
                break;
            }
            if max_steps.is_some_and(|m| self.stats.steps >= m) {
                break;
            }
            next += period;
            let now = Instant::now();
            if next <= now {
                // The step overran its period: the next one starts at once.
                next = now;
                continue;
            }
            // Rehearse the sample a little before it is due, then wait for it.
            let controller = &mut self.controller;
            if wait_for_sample(next, lead, || controller.rehearse()) {
                self.stats.rehearsal_overruns += 1;
                log::debug!("rehearsal ended after its sample was due");
            }
        }
        if let Some(l) = &mut self.log {
            l.flush();
        }
        self.stats.clone()
    }
}

/// True when `mode` lets the loop command motion.
pub fn motion_allowed(mode: SafetyMode) -> bool {
    mode.allows_motion()
}
