//! The core's public errors are `core::error::Error`s whose messages tell their cases
//! apart, and none claims a source it does not have.

use core::error::Error;
use teleop_core::kinematics::{Arm, DhTable, InvalidDhTable};
use teleop_core::mpc::ConfigError;
use teleop_core::obstacles::GeometryError;
use teleop_core::qp::DimensionError;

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
