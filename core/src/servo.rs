//! How a joint-speed command becomes motion: the arm as the controller commands it.
//!
//! A UR arm streamed with `speedj(qd, a, t)` is a joint-velocity servo. Each joint's speed
//! follows the target `qd` through a first-order lag of time constant τ
//! ([`ServoModel::lag_s`]), and its acceleration is bounded: the leading axis (the joint
//! with the largest speed change) by `a`, every other joint by its share of `a`, so that
//! all reach the target together (a straight line in joint-speed space). A lag asks for the
//! acceleration (qd − θ̇)/τ; the bound cuts that off.
//!
//! The MPC plans one constant acceleration u per sample: a ramp of the speed over Ts.
//! [`ServoModel::ramp`] is the command under which the servo follows that ramp. With
//! `a` = max|uᵢ| each joint's bound is exactly |uᵢ|; with the target past the ramp's end by
//! τu, the lag asks for more than that bound until the very end of the sample, so the
//! speed rises at exactly u and the joint ends the sample where the plan puts it. (A target
//! at the ramp's end with `a` at the input bound, as was sent before, lets the lag reach it
//! early: the joint runs ahead of the plan, by about a fifth of the speed change times Ts.)
//!
//! Speeds are rad/s, accelerations rad/s², time seconds; joint 1 (base) first.

use crate::types::Joints;

/// The smallest `a` a command carries (rad/s²). A plan whose largest acceleration is
/// below it changes no speed by more than 10⁻⁴ rad/s over a 0.1 s sample, the resolution
/// at which URScript commands are written; `speedj` with `a` = 0 would not move at all.
pub const MIN_COMMAND_ACCEL: f64 = 1e-3;

/// One `speedj`: the target joint speeds and the leading axis's acceleration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedCommand {
    /// Target joint speeds `qd` (rad/s).
    pub target: Joints,
    /// Acceleration of the leading axis `a` (rad/s², positive).
    pub accel: f64,
}

/// The joint-velocity servo the controller commands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoModel {
    /// Time constant of each joint's first-order speed lag (s); 0 for a servo that follows
    /// its acceleration-bounded target exactly.
    pub lag_s: f64,
}

impl ServoModel {
    /// The servo of the UR emulator and of `teleop sim`'s in-process arm: a 30 ms lag.
    pub const EMULATED_UR: ServoModel = ServoModel { lag_s: 0.03 };

    /// The command under which joints moving at `speed` ramp at `accel` for `ts` seconds
    /// (see the module documentation). A joint the ramp brings to rest is led past rest
    /// too: it reaches rest at the sample's end like every other joint its ramp's end,
    /// and the next command holds it there (were none to come, `speedj`'s hold time ends
    /// the motion, after a reverse creep of at most τu).
    pub fn ramp(&self, speed: &Joints, accel: &Joints, ts: f64) -> SpeedCommand {
        SpeedCommand {
            target: speed + accel * (ts + self.lag_s),
            accel: accel.amax().max(MIN_COMMAND_ACCEL),
        }
    }

    /// How far (rad) the leading axis, moving at `speed` (rad/s), travels before it is at
    /// rest under `speedj(0, accel)`: it decelerates at `accel` until the lag asks for less
    /// (below the speed accel·τ), then settles exponentially, which covers accel·τ²/2 more
    /// than stopping at `accel` would.
    pub fn stop_distance(&self, speed: f64, accel: f64) -> f64 {
        let speed = libm::fabs(speed);
        let tau = self.lag_s;
        if speed >= accel * tau {
            speed * speed / (2.0 * accel) + 0.5 * accel * tau * tau
        } else {
            speed * tau
        }
    }
}

/// An independent integration of the servo of the module documentation, for tests.
#[cfg(test)]
pub(crate) mod test_servo {
    use super::SpeedCommand;
    use crate::types::Joints;

    /// `duration` seconds of `command` on joints at `q` moving at `v` (updated), in 10 µs
    /// substeps, calling `seen` with the angles after each.
    pub(crate) fn simulate(
        lag: f64,
        q: &mut Joints,
        v: &mut Joints,
        command: &SpeedCommand,
        duration: f64,
        seen: &mut dyn FnMut(&Joints),
    ) {
        let dv = command.target - *v;
        let lead = dv.amax();
        let bound = if lead > 0.0 {
            Joints::from_fn(|i, _| command.accel * libm::fabs(dv[i]) / lead)
        } else {
            Joints::zeros()
        };
        let h = 1e-5;
        for _ in 0..libm::round(duration / h) as usize {
            let ask = (command.target - *v) / lag;
            let a = Joints::from_fn(|i, _| ask[i].clamp(-bound[i], bound[i]));
            *q += (*v + a * (0.5 * h)) * h;
            *v += a * h;
            seen(q);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_servo::simulate;
    use super::*;

    /// One sample of `command` from `speed`: the angle change and the end speed.
    fn servo_sample(lag: f64, speed: &Joints, command: &SpeedCommand, ts: f64) -> (Joints, Joints) {
        let (mut q, mut v) = (Joints::zeros(), *speed);
        simulate(lag, &mut q, &mut v, command, ts, &mut |_| {});
        (q, v)
    }

    #[test]
    fn the_ramp_command_makes_the_lagging_servo_follow_the_plan() {
        let servo = ServoModel::EMULATED_UR;
        let ts = 0.1;
        let speed = Joints::new(0.3, -0.2, 0.0, 1.0, -1.2, 0.05);
        let accel = Joints::new(2.0, -2.0, 1.0, -0.5, 1.5, 0.0);
        let command = servo.ramp(&speed, &accel, ts);
        assert_eq!(command.accel, 2.0);
        let (dq, v) = servo_sample(servo.lag_s, &speed, &command, ts);
        let plan_dq = speed * ts + accel * (0.5 * ts * ts);
        let plan_v = speed + accel * ts;
        assert!((dq - plan_dq).amax() < 1e-6, "{dq} vs {plan_dq}");
        assert!((v - plan_v).amax() < 1e-4, "{v} vs {plan_v}");
        // The old command (the ramp's end at the input bound) runs ahead of the plan.
        let old = SpeedCommand {
            target: plan_v,
            accel: 5.0,
        };
        let (dq_old, _) = servo_sample(servo.lag_s, &speed, &old, ts);
        assert!((dq_old - plan_dq).amax() > 1e-3, "{}", dq_old - plan_dq);
    }

    #[test]
    fn a_joint_brought_to_rest_arrives_there_with_the_others() {
        let servo = ServoModel::EMULATED_UR;
        let speed = Joints::new(0.5, -0.3, 0.0, 0.1, 0.0, 0.0);
        let accel = Joints::new(-5.0, 3.0, 1.0, 0.5, 0.0, 0.0);
        let command = servo.ramp(&speed, &accel, 0.1);
        let (_, v) = servo_sample(servo.lag_s, &speed, &command, 0.1);
        let plan_v = speed + accel * 0.1;
        assert!((v - plan_v).amax() < 1e-4, "{v} vs {plan_v}");
        // A plan without acceleration still sends a usable acceleration.
        let hold = servo.ramp(&speed, &Joints::zeros(), 0.1);
        assert_eq!(hold.target, speed);
        assert_eq!(hold.accel, MIN_COMMAND_ACCEL);
    }

    #[test]
    fn the_stop_distance_is_that_of_the_lagging_servo() {
        let servo = ServoModel::EMULATED_UR;
        for &v in &[1.5, 0.5, 0.1, 0.02] {
            let command = SpeedCommand {
                target: Joints::zeros(),
                accel: 5.0,
            };
            let (dq, rest) = servo_sample(servo.lag_s, &Joints::repeat(v), &command, 1.0);
            assert!(rest.amax() < 1e-6);
            let d = servo.stop_distance(v, 5.0);
            assert!((dq[0] - d).abs() < 1e-5, "v {v}: {} vs {d}", dq[0]);
        }
    }
}
