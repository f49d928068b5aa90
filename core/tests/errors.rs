//! The core's public errors are `core::error::Error`s whose messages tell their cases
//! apart, and none claims a source it does not have.

use core::error::Error;
use teleop_core::forecast::Pose;
use teleop_core::kinematics::{Arm, DhTable, InvalidDhTable, Quat};
use teleop_core::mpc::{ConfigError, KktResidualError, Mpc, MpcConfig, RobotState};
use teleop_core::obstacles::GeometryError;
use teleop_core::qp::{DimensionError, DistanceBoundError, QpSolver, Settings, Status};
use teleop_core::types::{Joints, Vec3};

/// Each error's message is non-empty and differs from the others', and it has no source.
fn check_messages<E: Error + Copy + 'static>(errors: &[E]) {
    let texts: Vec<String> = errors.iter().map(|e| e.to_string()).collect();
    for (i, (e, text)) in errors.iter().zip(&texts).enumerate() {
        assert!(!text.is_empty(), "{e:?} has an empty message");
        assert!(e.source().is_none(), "{e:?} has a source");
        assert!(
            !texts[..i].contains(text),
            "{e:?} shares its message \"{text}\""
        );
        // Usable as a boxed error, as a host program would carry it.
        let boxed: Box<dyn Error> = Box::new(*e);
        assert_eq!(boxed.to_string(), *text);
    }
}

#[test]
fn config_errors_have_distinct_messages() {
    check_messages(&[
        ConfigError::SampleTime,
        ConfigError::Horizon,
        ConfigError::Kinematics,
        ConfigError::Weights,
        ConfigError::Limits,
        ConfigError::Slack,
        ConfigError::Sqp,
        ConfigError::QpSettings,
        ConfigError::Manipulability,
        ConfigError::ReferenceRadius,
        ConfigError::TestPoints,
        ConfigError::TooManyConstraints,
    ]);
}

#[test]
fn geometry_errors_have_distinct_messages() {
    check_messages(&[
        GeometryError::NonFinite,
        GeometryError::ZeroNormal,
        GeometryError::NegativeRadius,
        GeometryError::NegativeExtent,
        GeometryError::NotSymmetric,
        GeometryError::NotPositiveDefinite,
        GeometryError::EmptyVertexSet,
        GeometryError::DegenerateVertexSet,
        GeometryError::TooManyVertices,
        GeometryError::NoConvergence,
    ]);
}

#[test]
fn dimension_errors_name_the_sizes() {
    let errors = [
        DimensionError::TooManyVariables {
            n: 70,
            capacity: 64,
        },
        DimensionError::TooManyRows {
            m: 400,
            capacity: 312,
        },
    ];
    check_messages(&errors);
    let variables = errors[0].to_string();
    assert!(
        variables.contains("70") && variables.contains("64"),
        "{variables}"
    );
    let rows = errors[1].to_string();
    assert!(rows.contains("400") && rows.contains("312"), "{rows}");
}

#[test]
fn an_invalid_dh_table_is_an_error() {
    let mut dh = DhTable::UR5;
    dh.d[2] = f64::NAN;
    let err = Arm::new(dh).unwrap_err();
    assert_eq!(err, InvalidDhTable);
    check_messages(&[err]);
}

/// Each way `distance_bound` can refuse gives its own error.
#[test]
fn distance_bound_says_why_it_has_no_bound() {
    // min ½(x0² + x1²) s.t. 0 ≤ x0 ≤ 1, x1 ≥ −1 (no upper bound), x0 + x1 ≤ 1.
    let mut solver = Box::new(QpSolver::<4, 4>::new());
    solver.set_dims(2, 1).unwrap();
    let p = solver.problem_mut();
    p.h[0][0] = 1.0;
    p.h[1][1] = 1.0;
    p.a[0][..2].copy_from_slice(&[1.0, 1.0]);
    p.lb_a[0] = f64::NEG_INFINITY;
    p.ub_a[0] = 1.0;
    p.lb[..2].copy_from_slice(&[0.0, -1.0]);
    p.ub[0] = 1.0;
    let s = Settings::default();
    let x0 = [0.5, 0.0];
    let none = [0.0, 0.0];
    assert!(solver.distance_bound(&x0, &none, &[0.0], 1.0, &s).is_ok());
    let bound = |solver: &mut QpSolver<4, 4>, x0: &[f64], lb: &[f64], lr: &[f64], modulus| {
        solver.distance_bound(x0, lb, lr, modulus, &s).unwrap_err()
    };
    let errors = [
        bound(&mut solver, &x0[..1], &none, &[0.0], 1.0),
        bound(&mut solver, &x0, &none, &[0.0], 0.0),
        bound(&mut solver, &[2.0, 0.0], &none, &[0.0], 1.0),
        bound(&mut solver, &x0, &[0.0, -1.0], &[0.0], 1.0),
        bound(&mut solver, &[f64::NAN, 0.0], &none, &[0.0], 1.0),
    ];
    assert_eq!(
        errors,
        [
            DistanceBoundError::ShortSlice,
            DistanceBoundError::Modulus,
            DistanceBoundError::InfeasiblePoint,
            DistanceBoundError::AbsentSide,
            DistanceBoundError::NotFinite,
        ]
    );
    solver.problem_mut().lb[0] = 2.0; // above its upper bound
    let refused = bound(&mut solver, &x0, &none, &[0.0], 1.0);
    assert_eq!(refused, DistanceBoundError::Problem(Status::Infeasible));
    assert!(refused.to_string().contains("infeasible"), "{refused}");
    let mut all = errors.to_vec();
    all.push(refused);
    check_messages(&all);
}

#[test]
fn kkt_residual_names_a_short_forecast() {
    let mut mpc = Box::new(Mpc::new(MpcConfig::paper()).unwrap());
    let state = RobotState {
        theta: Joints::zeros(),
        theta_dot: Joints::zeros(),
    };
    let horizon = mpc.config().horizon;
    let pose = Pose::new(Vec3::new(0.4, 0.2, 0.4), Quat::new(1.0, 0.0, 0.0, 0.0));
    let forecast = [pose; 2];
    let err = mpc.kkt_residual(&state, &forecast).unwrap_err();
    assert_eq!(err, KktResidualError::ShortForecast { poses: 2, horizon });
    check_messages(&[err, KktResidualError::QpNotOptimal(Status::Infeasible)]);
}
