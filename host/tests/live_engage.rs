//! Engaging and the clutch, with the real MPC against the emulator over loopback: the arm
//! armed on a hand far from the tool joins it without a jump, and in relative mode the
//! tool moves by the hand's motion since engaging, holds while disengaged, and resumes
//! from where it is. The tool's speed is measured from the emulator's joints every 5 ms.

mod common;

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use teleop_core::forecast::Pose;
use teleop_core::kinematics::Arm;
use teleop_core::mpc::MpcConfig;
use teleop_core::types::{Joints, Vec3};
use teleop_host::live::config::{LiveConfig, MappingModeName};
use teleop_host::live::forecast::LinearForecaster;
use teleop_host::live::mpc_config::mpc_config;
use teleop_host::live::mpc_controller::MpcController;
use teleop_host::live::session_log::{MemoryLog, SessionLog};
use teleop_host::live::{LiveLoop, LoopOptions, Operator, Phase, PoseSource};
use teleop_host::scenario::{start_joints, start_pose};
use teleop_host::session_report::SessionReport;
use teleop_ur::client::ReconnectingClient;
use teleop_ur_emulator::Emulator;

/// A tracker whose hand pose the test sets; every read is a fresh frame.
#[derive(Clone)]
struct HeldHand(Arc<Mutex<Pose>>);

impl PoseSource for HeldHand {
    fn latest(&mut self) -> Option<(Pose, Instant)> {
        Some((*self.0.lock().unwrap(), Instant::now()))
    }
}

struct Rig {
    emu: Emulator,
    lp: LiveLoop<MpcController, HeldHand, LinearForecaster, ReconnectingClient>,
    hand: HeldHand,
    op: Arc<Operator>,
    log: MemoryLog,
    arm: Arm,
    /// Every 5 ms: (time since the rig started (s), the emulator's own clock (s), tool
    /// position (m), largest |θ̇| (rad/s)), the last three read together under its lock.
    samples: Vec<(f64, f64, Vec3, f64)>,
    t0: Instant,
}

fn rig(config: LiveConfig, hand: Pose) -> Rig {
    config.validate().unwrap();
    let (emu, client) = common::emulator_and_client((5, 9), Some(start_joints()));
    let mpc = MpcController::new(mpc_config(&config).unwrap()).unwrap();
    let hand = HeldHand(Arc::new(Mutex::new(hand)));
    let op = Arc::new(Operator::default());
    let log = MemoryLog::default();
    let lp = LiveLoop::new(
        config,
        mpc,
        hand.clone(),
        LinearForecaster::new(),
        client,
        LoopOptions {
            operator: op.clone(),
            log: Some(SessionLog::new(Box::new(log.clone()), &MpcConfig::paper())),
            dry_run: false,
            view: None,
        },
    );
    Rig {
        emu,
        lp,
        hand,
        op,
        log,
        arm: Arm::ur5(),
        samples: Vec::new(),
        t0: Instant::now(),
    }
}

impl Rig {
    fn now(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    fn tool(&self) -> Vec3 {
        let q: Joints = self.emu.with_world(|w| w.plant.q());
        self.arm.frames(&q).ee_position()
    }

    /// Runs the loop in real time for `secs`, the hand moving by `hand(t)` (t from the call),
    /// sampling the arm every 5 ms.
    fn run(&mut self, secs: f64, hand: impl Fn(f64) -> Option<Pose>) {
        let ts = Duration::from_millis(100);
        let start = Instant::now();
        let mut next = start;
        while start.elapsed().as_secs_f64() < secs {
            if let Some(p) = hand(start.elapsed().as_secs_f64()) {
                *self.hand.0.lock().unwrap() = p;
            }
            assert!(self.lp.step());
            next += ts;
            while let Some(left) = next.checked_duration_since(Instant::now()) {
                let now = self.now();
                let (clock, q, qd): (f64, Joints, Joints) =
                    self.emu.with_world(|w| (w.time, w.plant.q(), w.plant.qd()));
                let tool = self.arm.frames(&q).ee_position();
                self.samples.push((now, clock, tool, qd.amax()));
                std::thread::sleep(left.min(Duration::from_millis(5)));
            }
        }
    }

    /// Peak tool speed (m/s, from successive tool positions over the emulator's own clock,
    /// so a late sample on a loaded machine does not read as a spike) and peak |θ̇| over
    /// [from, to] s of the rig's time.
    fn peaks(&self, from: f64, to: f64) -> (f64, f64) {
        let mut tool_speed = 0.0f64;
        let mut joint_speed = 0.0f64;
        for w in self.samples.windows(2) {
            let ((t0, c0, p0, _), (t1, c1, p1, qd)) = (w[0], w[1]);
            if t0 >= from && t1 <= to && c1 - c0 > 1e-3 {
                tool_speed = tool_speed.max((p1 - p0).norm() / (c1 - c0));
                joint_speed = joint_speed.max(qd);
            }
        }
        (tool_speed, joint_speed)
    }

    /// Arms, and returns the rig time at which the operator did.
    fn engage(&mut self) -> f64 {
        self.op.arm.store(true, Ordering::SeqCst);
        self.now()
    }
}

fn offset(p: &Pose, d: Vec3) -> Pose {
    Pose {
        position: p.position + d,
        orientation: p.orientation,
    }
}

/// Armed on a hand 0.31 m from the tool: with the default blend the tool stays under
/// 0.25 m/s in the first half second (and the first second) and still reaches the hand;
/// with the fastest blend the configuration allows it goes much faster, so the bound is
/// the blend's doing.
#[test]
fn engaging_on_a_distant_hand_joins_it_without_a_jump() {
    // Up, in and sideways from the start pose: well inside the reach, clear of the table
    // and the case.
    let hand = offset(&start_pose(), Vec3::new(0.15, -0.25, 0.1));
    let gap = (hand.position - start_pose().position).norm();
    let mut figures = Vec::new();
    for (name, fast) in [("default blend", false), ("fastest blend", true)] {
        let mut config = LiveConfig::default();
        if fast {
            config.engage.time = 0.05;
            config.engage.speed = 0.5;
            config.engage.turn_rate = 3.0;
        }
        let mut r = rig(config, hand);
        r.run(0.3, |_| None); // connect
        assert_eq!(r.lp.phase(), Phase::WaitingForArm);
        let armed = r.engage();
        let settle = if fast { 3.0 } else { 1.875 * gap / 0.1 + 2.5 };
        r.run(settle, |_| None);
        assert_eq!(r.lp.phase(), Phase::Tracking);
        let (tool_05, joint_05) = r.peaks(armed, armed + 0.5);
        let (tool_1, joint_1) = r.peaks(armed, armed + 1.0);
        let reached = (r.tool() - hand.position).norm();
        eprintln!(
            "{name}: gap {gap:.3} m; first 0.5 s: tool {tool_05:.3} m/s, joints {joint_05:.3} \
             rad/s; first 1 s: tool {tool_1:.3} m/s, joints {joint_1:.3} rad/s; {reached:.4} m \
             from the hand after {settle:.1} s"
        );
        let events = r.log.text();
        assert!(events.contains("engaged (Absolute mapping)"), "{events}");
        assert!(
            reached < 0.02,
            "{name}: the tool reaches the hand: {reached} m"
        );
        // The session log's report sees the same start, at its sample instants.
        let report = SessionReport::from_csv(&events).unwrap();
        assert_eq!(report.engagements.len(), 1, "{report:?}");
        let logged = report.engagements[0].tool_speed;
        eprintln!("{name}: the session report's engage figures {logged:?} m/s");
        assert!(logged[1] <= tool_1 * 1.2 + 0.01, "{logged:?} vs {tool_1}");
        assert!(logged[1] >= tool_1 * 0.5, "{logged:?} vs {tool_1}");
        figures.push((tool_05, tool_1));
    }
    let (default, fastest) = (figures[0], figures[1]);
    assert!(default.0 <= 0.25 && default.1 <= 0.25, "{default:?}");
    assert!(fastest.1 > 2.0 * default.1, "{fastest:?} vs {default:?}");
}

/// The clutch: engaged on a hand a metre from the tool, the tool does not move; it moves by
/// the hand's displacement; disengaged, it holds while the hand moves on; engaged again, it
/// resumes from where it is.
#[test]
fn relative_mode_moves_the_tool_by_the_hand_and_holds_while_disengaged() {
    let mut config = LiveConfig::default();
    config.mapping.mode = MappingModeName::Relative;
    let far = offset(&start_pose(), Vec3::new(-1.0, 0.6, 0.4));
    let mut r = rig(config, far);
    r.run(0.3, |_| None);
    let tool0 = r.tool();
    let armed = r.engage();
    r.run(1.0, |_| None);
    let (still, _) = r.peaks(armed, armed + 1.0);
    assert!(
        still < 0.01,
        "engaged on a far hand, the tool stays: {still} m/s"
    );
    // The hand moves 8 cm along +y over a second; the tool follows by as much.
    let step = Vec3::new(0.0, 0.08, 0.0);
    r.run(3.0, |t| Some(offset(&far, step * (t.min(1.0)))));
    let moved = r.tool() - tool0;
    eprintln!("relative: tool moved {moved:?} for a hand step of {step:?}");
    assert!((moved - step).norm() < 0.01, "{moved:?}");
    // Disengage: the arm stops and holds while the hand travels 30 cm.
    r.op.disengage.store(true, Ordering::SeqCst);
    let held_from = r.now();
    r.run(1.0, |_| None);
    assert_eq!(r.lp.phase(), Phase::WaitingForArm);
    let hold = r.tool();
    let moved_hand = offset(&far, step + Vec3::new(0.3, 0.0, 0.0));
    r.run(1.0, |_| Some(moved_hand));
    assert!((r.tool() - hold).norm() < 1e-3, "disengaged, the arm holds");
    let (_, at_rest) = r.peaks(held_from + 0.6, r.now());
    assert!(at_rest < 1e-3, "at rest while disengaged: {at_rest} rad/s");
    // Engage again: no jump toward the hand's 30 cm; then 8 cm back along −y.
    let again = r.engage();
    r.run(1.0, |_| None);
    let (still, _) = r.peaks(again, again + 1.0);
    assert!(still < 0.01, "re-engaged, the tool stays: {still} m/s");
    assert!((r.tool() - hold).norm() < 0.005);
    r.run(3.0, |t| Some(offset(&moved_hand, -step * (t.min(1.0)))));
    let back = r.tool() - hold;
    eprintln!("relative after re-engaging: tool moved {back:?}");
    assert!((back + step).norm() < 0.01, "{back:?}");
    let log = r.log.text();
    assert!(log.contains("disengaged"), "{log}");
    assert_eq!(
        log.matches("engaged (Relative mapping)").count(),
        2,
        "{log}"
    );
}

/// A configuration already violated where the arm stands (the table raised to 10 m): arming
/// is refused with the reason in the session log, and nothing moves; with the table where
/// it belongs the same arm engages.
#[test]
fn an_arm_standing_past_an_obstacle_is_not_engaged() {
    let hand = offset(&start_pose(), Vec3::new(0.1, 0.0, 0.0));
    for (raised, engages) in [(true, false), (false, true)] {
        let mut config = LiveConfig::default();
        if raised {
            config.planes[0].name = "table at 10 m".into();
            config.planes[0].offset = -10.0;
        }
        let mut r = rig(config, hand);
        r.run(0.3, |_| None); // connect
        r.engage();
        r.run(1.5, |_| None);
        let events = r.log.text();
        let peak = r.peaks(0.0, r.now()).1;
        eprintln!(
            "table raised {raised}: phase {:?}, peak |θ̇| {peak:.4} rad/s",
            r.lp.phase()
        );
        if engages {
            assert_eq!(r.lp.phase(), Phase::Tracking);
            assert!(peak > 0.01, "the arm follows the hand: {peak}");
        } else {
            assert_eq!(r.lp.phase(), Phase::WaitingForArm);
            assert!(
                events.contains("not armed: the configuration's obstacles do not hold")
                    && events.contains("past plane 0 (table at 10 m)"),
                "{events}"
            );
            assert_eq!(peak, 0.0, "nothing moved");
        }
    }
}
