//! The exact-penalty merit function of the MPC's nonlinear program, which the SQP's line
//! search decreases: the cost the QPs model (pose error, joint speeds, accelerations) plus,
//! per node, the L1 + L2 penalty of the largest violation of each soft-constraint group
//! (joint speeds and limits; table, case and manipulability), exactly as the QP's slacks
//! are charged. Evaluated on the nonlinear kinematics, never on a linearization.

use super::config::MpcConfig;
use crate::forecast::Pose;
use crate::kinematics::quaternion::align_sign;
use crate::kinematics::{ur_manipulability, Arm, JointFrames};
use crate::test_points::clearances;
use crate::types::{Joints, NUM_JOINTS};

/// Merit of the acceleration plan `plan` (rad/s², node 0 first; `cfg.horizon` entries)
/// from the joint angles `theta` (rad) and speeds `theta_dot` (rad/s) towards `forecast`
/// (the hand reference at nodes 1..=N).
pub fn merit(
    cfg: &MpcConfig,
    arm: &Arm,
    theta: &Joints,
    theta_dot: &Joints,
    forecast: &[Pose],
    plan: &[Joints],
) -> f64 {
    merit_seeing_frames(cfg, arm, theta, theta_dot, forecast, plan, &mut |_, _| {})
}

/// [`merit`], handing `seen` the forward kinematics it evaluates: index k − 1 for node k
/// (k = 1..=N), then N + c − 1 for the c-th check inside the first interval.
pub fn merit_seeing_frames(
    cfg: &MpcConfig,
    arm: &Arm,
    theta: &Joints,
    theta_dot: &Joints,
    forecast: &[Pose],
    plan: &[Joints],
    seen: &mut dyn FnMut(usize, &JointFrames),
) -> f64 {
    let ts = cfg.ts;
    let penalty = |v: f64| {
        let v = v.max(0.0);
        cfg.slack_l1 * v + 0.5 * cfg.slack_l2 * v * v
    };
    // The obstacle checks inside the first interval count with node 1's Cartesian group.
    let mut interval_violation = 0.0f64;
    if let Some(u0) = plan.first() {
        for check in 1..=cfg.interval_checks {
            let (_, angles) = interval_angles(cfg, theta, theta_dot, u0, check);
            let frames = arm.frames(&angles);
            seen(plan.len() + check - 1, &frames);
            interval_violation = interval_violation.max(obstacle_violation(cfg, &frames));
        }
    }
    let mut theta = *theta;
    let mut theta_dot = *theta_dot;
    let mut total = 0.0;
    for (k, (u, reference)) in plan.iter().zip(forecast).enumerate() {
        theta += theta_dot * ts + u * (0.5 * ts * ts);
        theta_dot += u * ts;
        total += 0.5
            * (cfg.weight_speed * theta_dot.norm_squared() + cfg.weight_accel * u.norm_squared());

        let frames = arm.frames(&theta);
        seen(k, &frames);
        let p = frames.ee_position();
        let q = align_sign(&frames.ee_quaternion(), &reference.orientation);
        for a in 0..3 {
            let e = p[a] - reference.position[a];
            total += 0.5 * cfg.weight_pose[a] * e * e;
        }
        for a in 0..4 {
            let e = q[a] - reference.orientation[a];
            total += 0.5 * cfg.weight_pose[3 + a] * e * e;
        }

        let mut joint_violation = 0.0f64;
        for i in 0..NUM_JOINTS {
            joint_violation = joint_violation
                .max(libm::fabs(theta_dot[i]) - cfg.speed_limit)
                .max(theta[i] - cfg.joint_upper[i])
                .max(cfg.joint_lower[i] - theta[i]);
        }
        let mut cartesian_violation = obstacle_violation(cfg, &frames).max(interval_violation);
        interval_violation = 0.0;
        if cfg.min_manipulability > 0.0 {
            let det = libm::fabs(ur_manipulability(&cfg.dh, &frames).det);
            cartesian_violation = cartesian_violation.max(cfg.min_manipulability - det);
        }
        total += penalty(joint_violation) + penalty(cartesian_violation);
    }
    total
}

/// The instant t (s) of the `check`-th check inside the first interval (1-based, evenly
/// spaced in (0, Ts)) and the joint angles (rad) there under the first input `u0`:
/// θ₀ + θ̇₀t + u₀t²/2. The merit and the QP's rows both take them from here.
pub(crate) fn interval_angles(
    cfg: &MpcConfig,
    theta: &Joints,
    theta_dot: &Joints,
    u0: &Joints,
    check: usize,
) -> (f64, Joints) {
    let t = cfg.ts * check as f64 / (cfg.interval_checks + 1) as f64;
    (t, theta + theta_dot * t + u0 * (0.5 * t * t))
}

/// The largest violation of a Type-1 or Type-2 constraint by the test points in `frames`
/// (m for planes, δ units for ellipsoids; ≤ 0 when all hold).
fn obstacle_violation(cfg: &MpcConfig, frames: &JointFrames) -> f64 {
    let mut violation = f64::NEG_INFINITY;
    clearances(
        &cfg.planes,
        &cfg.type1_points,
        &cfg.ellipsoids,
        &cfg.type2_points,
        frames,
        |c| violation = violation.max(-c),
    );
    violation
}
