//! Forecast of the operator's hand pose over the MPC horizon.
//!
//! The controller needs the hand pose at the N future nodes t₀ + k·Ts, k = 1..N. The
//! default predictor extrapolates the position on a straight line with a low-pass filtered
//! hand velocity and holds the orientation, as in the paper's case study; others implement
//! [`HandPredictor`].

use crate::kinematics::quaternion::{align_sign, Quat};
use crate::types::Vec3;

/// A hand (or end-effector) pose in the robot base frame: position (m) and unit quaternion
/// (w, x, y, z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position (m, base frame).
    pub position: Vec3,
    /// Orientation, unit quaternion (w, x, y, z).
    pub orientation: Quat,
}

impl Pose {
    /// A pose from a position and a (normalized here) quaternion.
    pub fn new(position: Vec3, orientation: Quat) -> Self {
        let n = orientation.norm();
        Pose {
            position,
            orientation: if n > 0.0 {
                orientation / n
            } else {
                orientation
            },
        }
    }
}

/// Something that turns measured hand poses into a forecast over the horizon.
pub trait HandPredictor {
    /// Takes the hand pose measured at time `t` (s).
    fn observe(&mut self, t: f64, pose: &Pose);
    /// Fills `out[k − 1]` with the predicted pose at t + k·`ts`, k = 1..=out.len(), where t
    /// is the time of the last observation. Does nothing before the first observation.
    fn forecast(&self, ts: f64, out: &mut [Pose]);
}

/// Straight-line extrapolation of the position with a first-order low-pass filtered
/// velocity; the orientation is held at the last measurement.
#[derive(Clone, Debug)]
pub struct LinearExtrapolation {
    /// Time constant of the velocity low-pass filter (s).
    pub velocity_time_constant: f64,
    /// Largest hand speed believed (m/s): faster estimates (tracker glitches) are clipped.
    pub max_speed: f64,
    last: Option<(f64, Pose)>,
    velocity: Vec3,
}

impl LinearExtrapolation {
    /// A predictor with velocity filter time constant `tau` (s) and speed clip `max_speed`.
    pub fn new(tau: f64, max_speed: f64) -> Self {
        LinearExtrapolation {
            velocity_time_constant: tau,
            max_speed,
            last: None,
            velocity: Vec3::zeros(),
        }
    }

    /// The filtered hand velocity (m/s, base frame).
    pub fn velocity(&self) -> Vec3 {
        self.velocity
    }
}

impl Default for LinearExtrapolation {
    fn default() -> Self {
        LinearExtrapolation::new(0.05, 3.0)
    }
}

impl HandPredictor for LinearExtrapolation {
    /// Samples with a non-finite time or pose (a tracker glitch) and samples not newer than
    /// the last one taken are ignored: one of them would otherwise spoil the filtered
    /// velocity for good, or move the extrapolation's origin back in time.
    fn observe(&mut self, t: f64, pose: &Pose) {
        let finite = t.is_finite()
            && pose
                .position
                .iter()
                .chain(pose.orientation.iter())
                .all(|v| v.is_finite());
        let newer = self.last.as_ref().is_none_or(|(t_last, _)| t > *t_last);
        if !finite || !newer {
            return;
        }
        if let Some((t_last, last)) = &self.last {
            let dt = t - t_last;
            let mut raw = (pose.position - last.position) / dt;
            let speed = raw.norm();
            if speed > self.max_speed {
                raw *= self.max_speed / speed;
            }
            let alpha = dt / (self.velocity_time_constant + dt);
            self.velocity += (raw - self.velocity) * alpha;
        }
        // Keep the quaternion sign continuous so held orientations never flip.
        let orientation = match &self.last {
            Some((_, last)) => align_sign(&pose.orientation, &last.orientation),
            None => pose.orientation,
        };
        self.last = Some((
            t,
            Pose {
                position: pose.position,
                orientation,
            },
        ));
    }

    fn forecast(&self, ts: f64, out: &mut [Pose]) {
        let Some((_, last)) = &self.last else { return };
        for (k, slot) in out.iter_mut().enumerate() {
            *slot = Pose {
                position: last.position + self.velocity * (ts * (k + 1) as f64),
                orientation: last.orientation,
            };
        }
    }
}
