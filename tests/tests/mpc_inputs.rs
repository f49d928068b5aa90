//! The MPC and the hand predictor on bad input: configurations that would make the
//! controller ignore its constraints, or never optimize, are refused; a non-finite state
//! gives a finite (stop) command; a zero QP step is taken whole; a glitching or stale hand
//! sample does not spoil the forecast; public helpers given an index or a slice out of
//! range answer instead of panicking.

use nalgebra::Vector4;
use teleop_core::forecast::{HandPredictor, LinearExtrapolation, Pose};
use teleop_core::mpc::{ConfigError, Mpc, MpcConfig, MpcStatus, RobotState, MAX_STEP_HALVINGS};
use teleop_core::qp::{QpSolver, Settings, Status};
use teleop_core::types::{Joints, Vec3};

/// The paper configuration with one change.
fn paper_with(change: impl FnOnce(&mut MpcConfig)) -> MpcConfig {
    let mut cfg = MpcConfig::paper();
    change(&mut cfg);
    cfg
}

/// A named change of the QP settings.
type SettingsChange = (&'static str, fn(&mut Settings));

/// `Mpc::new`'s error for `cfg` (the controller is large: built on the heap).
fn refusal(cfg: MpcConfig) -> Option<ConfigError> {
    Mpc::new(cfg).map(Box::new).err()
}

#[test]
fn configurations_that_defeat_the_constraints_are_refused() {
    assert_eq!(refusal(MpcConfig::paper()), None);
    let bad_qp: [SettingsChange; 5] = [
        ("NaN primal tolerance", |s| s.primal_tolerance = f64::NAN),
        ("negative primal tolerance", |s| s.primal_tolerance = -1e-9),
        ("NaN dependency tolerance", |s| {
            s.dependency_tolerance = f64::NAN
        }),
        ("infinite dual tolerance", |s| {
            s.dual_tolerance = f64::INFINITY
        }),
        ("no QP iterations", |s| s.max_iterations = 0),
    ];
    for (what, change) in bad_qp {
        let cfg = paper_with(|c| change(&mut c.qp));
        assert_eq!(refusal(cfg), Some(ConfigError::QpSettings), "{what}");
    }
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let cfg = paper_with(|c| c.min_manipulability = v);
        assert_eq!(refusal(cfg), Some(ConfigError::Manipulability), "bound {v}");
    }
    // No radius would leave a far reference free to pull the arm through the table.
    for v in [f64::NAN, f64::INFINITY, 0.0, -1.0] {
        let cfg = paper_with(|c| c.reference_radius = v);
        assert_eq!(
            refusal(cfg),
            Some(ConfigError::ReferenceRadius),
            "radius {v}"
        );
    }
    let cfg = paper_with(|c| c.type1_points[0].radius = f64::INFINITY);
    assert_eq!(refusal(cfg), Some(ConfigError::TestPoints));
    let cfg = paper_with(|c| c.type2_points[1].radius = f64::INFINITY);
    assert_eq!(refusal(cfg), Some(ConfigError::TestPoints));
    let cfg = paper_with(|c| c.max_step_halvings = MAX_STEP_HALVINGS + 1);
    assert_eq!(refusal(cfg), Some(ConfigError::Sqp));
    let cfg = paper_with(|c| c.max_step_halvings = MAX_STEP_HALVINGS);
    assert_eq!(refusal(cfg), None);
}

/// With a NaN tolerance every violation test would be false and a violated bound would
/// look met: the solver reports a numerical failure instead of `Optimal`.
#[test]
fn the_solver_refuses_settings_that_are_not_numbers() {
    let mut solver = Box::new(QpSolver::<2, 1>::new());
    solver.set_dims(1, 1).unwrap();
    let p = solver.problem_mut();
    p.h[0][0] = 1.0;
    p.lb[0] = 1.0; // x ≥ 1, while the unconstrained minimizer is 0
    p.a[0][0] = 1.0;
    p.lb_a[0] = 2.0; // and x ≥ 2
    let good = Settings::default();
    assert_eq!(solver.solve(&good, None), Status::Optimal);
    assert!((solver.x()[0] - 2.0).abs() < 1e-12);
    for bad in [
        Settings {
            primal_tolerance: f64::NAN,
            ..good
        },
        Settings {
            dual_tolerance: -1.0,
            ..good
        },
        Settings {
            dependency_tolerance: f64::INFINITY,
            ..good
        },
    ] {
        assert!(!bad.is_valid());
        assert_eq!(
            solver.solve(&bad, None),
            Status::NumericalFailure,
            "{bad:?}"
        );
    }
    // Valid settings work again afterwards.
    assert_eq!(solver.solve(&good, None), Status::Optimal);
}

fn start_state() -> RobotState {
    RobotState {
        theta: Joints::new(0.3, -1.2, 1.5, -1.9, -1.5, 0.2),
        theta_dot: Joints::zeros(),
    }
}

/// The paper's controller, the start state at rest and the end-effector pose there.
fn paper_mpc_at_rest() -> (Box<Mpc>, RobotState, Pose) {
    let mpc = Box::new(Mpc::new(MpcConfig::paper()).unwrap());
    let state = start_state();
    let frames = mpc.arm().frames(&state.theta);
    let here = Pose::new(frames.ee_position(), frames.ee_quaternion());
    (mpc, state, here)
}

#[test]
fn a_state_that_is_not_a_number_commands_a_stop() {
    let (mut mpc, state, here) = paper_mpc_at_rest();
    let below = Pose::new(here.position - Vec3::new(0.0, 0.0, 0.3), here.orientation);
    // A plan that moves (towards a reference below the table), then a broken measurement.
    let ok = mpc.step(&state, &[below; 10]);
    assert!(ok.status.is_ok());
    let mut broken = state;
    broken.theta_dot[0] = f64::NAN;
    let report = mpc.step(&broken, &[below; 10]);
    assert_eq!(report.status, MpcStatus::InvalidInput);
    assert_eq!(report.speed_command, Joints::zeros());
    assert!(report.accel.iter().all(|a| a.is_finite()));
    // A broken forecast with a good state keeps following the previous plan.
    let mut forecast = [below; 10];
    forecast[3].position.x = f64::INFINITY;
    let report = mpc.step(&state, &forecast);
    assert_eq!(report.status, MpcStatus::InvalidInput);
    assert!(report.speed_command.iter().all(|v| v.is_finite()));
}

/// At rest on its own pose the QP's step is zero: the line search takes it whole (it
/// halved a zero step to 1/16 before) and the sample has converged after one SQP step.
#[test]
fn a_zero_step_is_taken_whole() {
    let (mut mpc, state, here) = paper_mpc_at_rest();
    for _ in 0..3 {
        let report = mpc.step(&state, &[here; 10]);
        assert_eq!(report.status, MpcStatus::Converged);
        assert_eq!(report.last_step, 0.0);
        assert_eq!(report.step_fraction, 1.0);
        assert_eq!(report.sqp_iterations, 1);
    }
}

fn hand(x: f64) -> Pose {
    Pose::new(Vec3::new(x, 0.2, 0.4), Vector4::new(1.0, 0.0, 0.0, 0.0))
}

/// Forecast of a predictor after the samples (time, x position), `None` for a glitch.
fn forecast_after(samples: &[(f64, Option<f64>)]) -> [Pose; 10] {
    let mut p = LinearExtrapolation::default();
    for &(t, x) in samples {
        let pose = match x {
            Some(x) => hand(x),
            None => Pose::new(
                Vec3::new(f64::NAN, 0.2, 0.4),
                Vector4::new(1.0, 0.0, 0.0, 0.0),
            ),
        };
        p.observe(t, &pose);
    }
    let mut out = [hand(0.0); 10];
    p.forecast(0.1, &mut out);
    out
}

#[test]
fn a_glitch_or_a_stale_hand_sample_is_ignored() {
    // The hand moves at 0.5 m/s along x, sampled at 100 Hz.
    let clean: Vec<(f64, Option<f64>)> = (0..50)
        .map(|i| (i as f64 * 0.01, Some(0.5 * i as f64 * 0.01)))
        .collect();
    let expected = forecast_after(&clean);
    assert!((expected[9].position.x - (0.245 + 0.5)).abs() < 0.01);

    let mut glitch = clean.clone();
    glitch.insert(20, (0.205, None));
    glitch.insert(30, (f64::NAN, Some(3.0)));
    assert_eq!(forecast_after(&glitch), expected);

    // A stale sample (older than the last, far away) and a repeated timestamp.
    let mut stale = clean.clone();
    stale.insert(40, (0.1, Some(-2.0)));
    stale.insert(45, (stale[44].0, Some(5.0)));
    assert_eq!(forecast_after(&stale), expected);
}

#[test]
fn public_helpers_do_not_panic_on_out_of_range_arguments() {
    let mpc = Box::new(Mpc::new(MpcConfig::paper()).unwrap());
    let frames = mpc.arm().frames(&start_state().theta);
    let offset = Vec3::new(0.0, 0.0, 0.1);
    // A frame beyond the flange is the flange, as for the point Jacobian.
    assert_eq!(frames.point(9, &offset), frames.point(6, &offset));
    assert_eq!(
        frames.point_jacobian(9, &frames.point(9, &offset)),
        frames.point_jacobian(6, &frames.point(6, &offset))
    );
    // The objective of an x shorter than the problem is not a number.
    let mut solver = Box::new(QpSolver::<4, 1>::new());
    solver.set_dims(3, 0).unwrap();
    assert!(solver.problem().objective(&[1.0]).is_nan());
    assert_eq!(solver.problem().objective(&[0.0; 3]), 0.0);
}
