//! The command guard alone against an adversary: a "controller" that, sample after sample,
//! asks for the largest accelerations it may towards the table or the case, or in random
//! directions. The arm is the emulator's simulated UR5 servo (its own 1 ms integration, not
//! the guard's model of it), checked at every substep. Whatever is asked, no Type-1 point
//! may go through the table and no Type-2 point into the case's ellipsoid beyond the
//! guard's crossing tolerance and the sagitta of its checks.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_core::guard::{CommandGuard, GuardConfig};
use teleop_core::kinematics::Arm;
use teleop_core::mpc::{MpcConfig, RobotState};
use teleop_core::servo::ServoModel;
use teleop_core::types::Joints;
use teleop_host::scenario::start_joints;
use teleop_ur_emulator::plant::{PlantConfig, SimulatedUr5};

/// Samples per run (8 s).
const SAMPLES: usize = 80;

/// The lowest margin of the table (m) and of the case (δ − 1) over the test points at `q`.
fn margins(cfg: &MpcConfig, arm: &Arm, q: &Joints) -> (f64, f64) {
    let frames = arm.frames(q);
    let table = cfg
        .type1_points
        .iter()
        .map(|p| p.position(&frames)[2] - p.radius)
        .fold(f64::INFINITY, f64::min);
    let case = cfg
        .type2_points
        .iter()
        .map(|p| cfg.ellipsoids[0].delta(&p.position(&frames)) - 1.0)
        .fold(f64::INFINITY, f64::min);
    (table, case)
}

/// The joint accelerations (rad/s², the fastest at 5) that most quickly lower the table
/// margin (`towards_case` false) or the case margin at `q`: minus the sign of its gradient,
/// by finite differences.
fn push(cfg: &MpcConfig, arm: &Arm, q: &Joints, towards_case: bool) -> Joints {
    let pick = |m: (f64, f64)| if towards_case { m.1 } else { m.0 };
    let here = pick(margins(cfg, arm, q));
    Joints::from_fn(|i, _| {
        let mut moved = *q;
        moved[i] += 1e-6;
        let slope = (pick(margins(cfg, arm, &moved)) - here) / 1e-6;
        if slope.abs() < 1e-9 {
            0.0
        } else {
            -5.0 * slope.signum()
        }
    })
}

#[test]
fn no_wish_takes_the_arm_through_the_table_or_into_the_case() {
    let cfg = MpcConfig::paper();
    let arm = Arm::ur5();
    let guard = CommandGuard::new(GuardConfig::of_mpc(&cfg, ServoModel::EMULATED_UR), arm);
    let ts = cfg.ts;
    let mut interventions = 0;
    for seed in 0..12u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // From the case study's start pose, turned and bent a little differently each run.
        let start = start_joints()
            + Joints::from_fn(|i, _| {
                if i < 4 {
                    rng.random_range(-0.3..=0.3)
                } else {
                    0.0
                }
            });
        let mut plant = SimulatedUr5::new(PlantConfig::default(), start);
        let (mut lowest_table, mut lowest_case) = (f64::INFINITY, f64::INFINITY);
        let mut random = Joints::zeros();
        let mut running = Joints::zeros();
        for k in 0..SAMPLES {
            let state = RobotState {
                theta: plant.q(),
                theta_dot: plant.qd(),
            };
            let wanted = match seed % 3 {
                0 => push(&cfg, &arm, &state.theta, false),
                1 => push(&cfg, &arm, &state.theta, true),
                _ => {
                    if k % 5 == 0 {
                        random = Joints::from_fn(|_, _| rng.random_range(-5.0..=5.0));
                    }
                    random
                }
            };
            let sent = guard.shape(&state, &running, &wanted);
            running = sent.accel;

            if sent.action.intervened() {
                interventions += 1;
            }
            plant.speedj(sent.command.target, sent.command.accel);
            for _ in 0..100 {
                plant.advance(ts / 100.0);
                let (table, case) = margins(&cfg, &arm, &plant.q());
                lowest_table = lowest_table.min(table);
                lowest_case = lowest_case.min(case);
            }
        }
        println!(
            "seed {seed}: lowest table margin {lowest_table:.6} m, case δ − 1 {lowest_case:.6}"
        );
        assert!(
            lowest_table >= -2e-4,
            "seed {seed}: {lowest_table} m through the table"
        );
        assert!(lowest_case >= -1e-3, "seed {seed}: δ − 1 = {lowest_case}");
        // The pushes did reach the obstacles: else the bounds above would test nothing.
        match seed % 3 {
            0 => assert!(lowest_table < 2e-3, "seed {seed}: {lowest_table}"),
            // (towards the case, the table may come first)
            1 => assert!(
                lowest_case < 0.02 || lowest_table < 2e-3,
                "seed {seed}: {lowest_case}"
            ),
            _ => {}
        }
    }
    assert!(interventions > 0);
}
