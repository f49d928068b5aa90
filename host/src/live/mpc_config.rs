//! The MPC problem of a live run: [`mpc_config`] turns the TOML configuration into the
//! core's [`MpcConfig`] (obstacles, test points, weights, limits, Ts, N, solver settings)
//! and validates it with the core's own checks.

use super::config::{LiveConfig, LiveConfigError, TestPoint};
use teleop_core::kinematics::DhTable;
use teleop_core::mpc::config::{MAX_ELLIPSOIDS, MAX_PLANES, MAX_TEST_POINTS};
use teleop_core::mpc::MpcConfig;
use teleop_core::obstacles::{Ellipsoid, HalfSpace};
use teleop_core::qp::Settings;
use teleop_core::test_points;
use teleop_core::types::{Joints, Mat3, Vec3};

/// The core MPC configuration for `c` (the UR5's kinematics), validated by
/// [`MpcConfig::validate`]; every error names the offending key.
pub fn mpc_config(c: &LiveConfig) -> Result<MpcConfig, LiveConfigError> {
    let too_many = |key: &str, n: usize, why: &'static str| LiveConfigError::Invalid {
        key: key.into(),
        value: format!("{n} entries"),
        why,
    };
    const PLANES: &str = "at most 4 planes fit the controller's fixed storage";
    const ELLIPSOIDS: &str = "at most 2 ellipsoids fit the controller's fixed storage";
    const POINTS: &str = "at most 4 test points of each type fit the controller's fixed storage";
    debug_assert_eq!((MAX_PLANES, MAX_ELLIPSOIDS, MAX_TEST_POINTS), (4, 2, 4));
    let mut planes = heapless::Vec::new();
    for (i, p) in c.planes.iter().enumerate() {
        let h = HalfSpace::new(Vec3::from(p.normal), p.offset).map_err(|e| {
            LiveConfigError::Invalid {
                key: format!("planes[{i}] ({})", p.name),
                value: format!("{:?}, {}", p.normal, p.offset),
                why: geometry_why(e),
            }
        })?;
        planes
            .push(h)
            .map_err(|_| too_many("planes", c.planes.len(), PLANES))?;
    }
    let mut ellipsoids = heapless::Vec::new();
    for (i, e) in c.ellipsoids.iter().enumerate() {
        let m = Mat3::from_fn(|r, k| e.m[r][k]);
        let center = Vec3::from(e.center);
        let el = Ellipsoid::new(center, m).map_err(|err| {
            // The core reports one kind for any non-finite number: say which field it is in.
            let (field, value) = if center.iter().all(|v| v.is_finite()) {
                ("m", format!("{:?}", e.m))
            } else {
                ("center", format!("{:?}", e.center))
            };
            LiveConfigError::Invalid {
                key: format!("ellipsoids[{i}] ({}).{field}", e.name),
                value,
                why: geometry_why(err),
            }
        })?;
        ellipsoids
            .push(el)
            .map_err(|_| too_many("ellipsoids", c.ellipsoids.len(), ELLIPSOIDS))?;
    }
    let points = |key: &str,
                  list: &[TestPoint]|
     -> Result<
        heapless::Vec<test_points::TestPoint, MAX_TEST_POINTS>,
        LiveConfigError,
    > {
        let mut out = heapless::Vec::new();
        for t in list {
            out.push(test_points::TestPoint::new(t.frame, t.offset, t.radius))
                .map_err(|_| too_many(key, list.len(), POINTS))?;
        }
        Ok(out)
    };
    let mut joint_lower = Joints::repeat(f64::NEG_INFINITY);
    let mut joint_upper = Joints::repeat(f64::INFINITY);
    [joint_lower[3], joint_upper[3]] = c.limits.theta4;
    [joint_lower[4], joint_upper[4]] = c.limits.theta5;
    let config = MpcConfig {
        dh: DhTable::UR5,
        ts: c.control.ts,
        horizon: c.control.horizon,
        weight_pose: c.weights.pose,
        weight_speed: c.weights.joint_speed,
        weight_accel: c.weights.input,
        accel_limit: c.limits.accel,
        speed_limit: c.limits.speed,
        joint_lower,
        joint_upper,
        min_manipulability: c.limits.manipulability,
        reference_radius: c.limits.reference_radius,
        planes,
        type1_points: points("type1_points", &c.type1_points)?,
        ellipsoids,
        type2_points: points("type2_points", &c.type2_points)?,
        interval_checks: c.solver.interval_checks,
        slack_l1: c.solver.slack_l1,
        slack_l2: c.solver.slack_l2,
        sqp_iterations: c.control.sqp_iterations,
        sqp_extra_near_obstacles: c.control.sqp_extra_near_obstacles,
        sqp_tolerance: c.solver.sqp_tolerance,
        max_step_halvings: MpcConfig::paper().max_step_halvings,
        hard_qp_first: MpcConfig::paper().hard_qp_first,
        qp_budget: c.solver.qp_budget,
        held_hessian_tolerance: MpcConfig::paper().held_hessian_tolerance,
        qp: Settings {
            max_iterations: c.solver.qp_max_iterations,
            ..Settings::DEFAULT
        },
    };
    config.validate().map_err(LiveConfigError::Mpc)?;
    Ok(config)
}

fn geometry_why(e: teleop_core::obstacles::GeometryError) -> &'static str {
    use teleop_core::obstacles::GeometryError as G;
    match e {
        G::NonFinite => "every number must be finite",
        G::ZeroNormal => "the normal must not be zero",
        G::NotSymmetric => "must be symmetric (m[r][c] = m[c][r])",
        G::NotPositiveDefinite => "must be positive definite, as an ellipsoid's shape is",
        _ => "not a valid obstacle",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_core::test_points::{PAPER_TYPE1_POINTS, PAPER_TYPE2_POINTS};

    /// Field by field, so a mismatch names the field.
    fn assert_same(a: &MpcConfig, b: &MpcConfig) {
        assert_eq!(a.dh, b.dh);
        assert_eq!(a.ts, b.ts);
        assert_eq!(a.horizon, b.horizon);
        assert_eq!(a.weight_pose, b.weight_pose);
        assert_eq!(a.weight_speed, b.weight_speed);
        assert_eq!(a.weight_accel, b.weight_accel);
        assert_eq!(a.accel_limit, b.accel_limit);
        assert_eq!(a.speed_limit, b.speed_limit);
        assert_eq!(a.joint_lower, b.joint_lower);
        assert_eq!(a.joint_upper, b.joint_upper);
        assert_eq!(a.min_manipulability, b.min_manipulability);
        assert_eq!(a.reference_radius, b.reference_radius);
        assert_eq!(a.planes, b.planes);
        assert_eq!(a.type1_points, b.type1_points);
        assert_eq!(a.ellipsoids, b.ellipsoids);
        assert_eq!(a.type2_points, b.type2_points);
        assert_eq!(a.slack_l1, b.slack_l1);
        assert_eq!(a.slack_l2, b.slack_l2);
        assert_eq!(a.sqp_iterations, b.sqp_iterations);
        assert_eq!(a.sqp_extra_near_obstacles, b.sqp_extra_near_obstacles);
        assert_eq!(a.sqp_tolerance, b.sqp_tolerance);
        assert_eq!(a.qp, b.qp);
        assert_eq!(a.qp_budget, b.qp_budget);
        assert_eq!(a.held_hessian_tolerance, b.held_hessian_tolerance);
        assert_eq!(a.interval_checks, b.interval_checks);
    }

    #[test]
    fn the_example_file_gives_exactly_the_papers_problem() {
        let text = include_str!("../../../config/teleop.example.toml");
        let live = LiveConfig::from_toml(text).unwrap();
        let m = mpc_config(&live).unwrap();
        assert_same(&m, &MpcConfig::paper());
        assert_eq!(&m.type1_points[..], &PAPER_TYPE1_POINTS[..]);
        assert_eq!(&m.type2_points[..], &PAPER_TYPE2_POINTS[..]);
        // And so does an empty file (the defaults).
        assert_same(
            &mpc_config(&LiveConfig::default()).unwrap(),
            &MpcConfig::paper(),
        );
    }

    #[test]
    fn invalid_problems_are_clear_errors() {
        let err = |toml: &str| {
            LiveConfig::from_toml(toml)
                .and_then(|c| mpc_config(&c))
                .unwrap_err()
                .to_string()
        };
        let e = err("[control]\nhorizon = 40");
        assert!(e.contains("horizon must be between 1 and 12"), "{e}");
        let many: String = (0..5)
            .map(|_| "[[planes]]\nname = 'wall'\nnormal = [1.0, 0.0, 0.0]\noffset = 1.0\n")
            .collect();
        let e = err(&many);
        assert!(e.contains("planes") && e.contains("at most 4"), "{e}");
        let e = err(
            "[[type1_points]]\nframe = 6\noffset = [0.0, 0.0, 0.0]\nradius = 0.1\n"
                .repeat(5)
                .as_str(),
        );
        assert!(e.contains("type1_points"), "{e}");
        let e = err("[weights]\ninput = 0.0");
        assert!(e.contains("weights"), "{e}");
    }
}
