//! The operator's arm as a 7-DOF chain: shoulder (3, IMU1 on the upper arm), elbow flexion
//! (1, the potentiometer), wrist (3, IMU2 on the hand) ⇒ hand pose relative to the
//! shoulder.
//!
//! # Frames (all right-handed, lengths in metres, angles in radians)
//! - **Shoulder frame `B`**: origin at the shoulder joint centre, fixed to the operator's
//!   torso as it stood at calibration: x forward (out of the chest), y to the operator's
//!   left, z up. Hand poses are expressed in `B`.
//! - **Upper-arm frame `U`**: attached to the upper arm, origin at the shoulder. In the
//!   *neutral pose* (arm hanging straight down, elbow straight, palm facing the thigh,
//!   thumb forward) `U` coincides with `B`: the upper arm then runs along −z_U from the
//!   shoulder to the elbow, and the elbow's flexion axis is y_U.
//! - **Forearm frame `F`**: `F = U · R_y(−θ)` at the elbow, θ the elbow flexion (0 = straight
//!   arm, positive = hand towards the shoulder). The forearm runs along −z_F from the elbow to
//!   the wrist, so at θ = 90° with the upper arm hanging it points forward (+x_B).
//! - **Hand frame `H`**: attached to the hand, origin at the wrist centre; coincides with
//!   `B` in the neutral pose. Its orientation comes from IMU2 alone, so the three wrist
//!   DOF (and forearm pronation) are whatever rotation `q_FH` separates it from `F`.
//!
//! The segment orientations `q_BU` and `q_BH` come from the orientation filters through
//! [`crate::calibration::ArmCalibration`]. The forearm's *direction* follows from the
//! upper arm and the elbow angle only (not from IMU2), so the elbow and wrist positions are
//! consistent with one rigid chain whatever the IMUs say.

use nalgebra::{UnitQuaternion, Vector3};

/// Segment lengths of the operator's arm and the point of the hand that is tracked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmGeometry {
    /// Shoulder joint centre to elbow joint centre, m.
    pub upper_arm_m: f32,
    /// Elbow joint centre to wrist centre, m.
    pub forearm_m: f32,
    /// The tracked hand point (e.g. the grip centre) relative to the wrist centre, in the
    /// hand frame `H`, m. In the neutral pose the hand hangs along −z_H.
    pub hand_offset_m: Vector3<f32>,
}

impl Default for ArmGeometry {
    /// A typical adult arm: 0.30 m upper arm, 0.27 m forearm, tracked point at the wrist.
    fn default() -> Self {
        Self {
            upper_arm_m: 0.30,
            forearm_m: 0.27,
            hand_offset_m: Vector3::zeros(),
        }
    }
}

/// Why an [`ArmGeometry`] was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmError {
    /// A segment length is not a finite number in (0, 2] m, or the hand offset is not finite.
    BadLength,
}

impl core::fmt::Display for ArmError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ArmError::BadLength => {
                f.write_str("segment lengths must be finite and in (0, 2] m, hand offset finite")
            }
        }
    }
}

impl core::error::Error for ArmError {}

/// Where the arm is, all in the shoulder frame `B`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmPose {
    /// Elbow joint centre, m.
    pub elbow_m: Vector3<f32>,
    /// Wrist centre, m.
    pub wrist_m: Vector3<f32>,
    /// The tracked hand point, m: what the robot's end effector follows.
    pub hand_m: Vector3<f32>,
    /// Hand orientation `q_BH`.
    pub hand_orientation: UnitQuaternion<f32>,
    /// Forearm orientation `q_BF` (from the upper arm and the elbow angle).
    pub forearm_orientation: UnitQuaternion<f32>,
}

/// The 7-DOF arm chain with fixed segment lengths.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmModel {
    geometry: ArmGeometry,
}

impl ArmModel {
    /// A model with the given segment lengths; refuses non-physical ones.
    pub fn new(geometry: ArmGeometry) -> Result<Self, ArmError> {
        let len_ok = |l: f32| l.is_finite() && l > 0.0 && l <= 2.0;
        if !len_ok(geometry.upper_arm_m)
            || !len_ok(geometry.forearm_m)
            || !geometry.hand_offset_m.iter().all(|v| v.is_finite())
        {
            return Err(ArmError::BadLength);
        }
        Ok(Self { geometry })
    }

    /// The segment lengths.
    pub fn geometry(&self) -> &ArmGeometry {
        &self.geometry
    }

    /// Forearm orientation `q_BF` from the upper arm's `q_BU` and the elbow flexion θ.
    pub fn forearm_orientation(
        q_bu: &UnitQuaternion<f32>,
        elbow_flexion: f32,
    ) -> UnitQuaternion<f32> {
        q_bu * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -elbow_flexion)
    }

    /// Hand pose from the upper arm's orientation `q_BU`, the elbow flexion θ (rad) and the
    /// hand's orientation `q_BH`, all relative to the shoulder frame `B`.
    pub fn pose(
        &self,
        q_bu: &UnitQuaternion<f32>,
        elbow_flexion: f32,
        q_bh: &UnitQuaternion<f32>,
    ) -> ArmPose {
        let down = Vector3::new(0.0, 0.0, -1.0);
        let q_bf = Self::forearm_orientation(q_bu, elbow_flexion);
        let elbow_m = q_bu * (down * self.geometry.upper_arm_m);
        let wrist_m = elbow_m + q_bf * (down * self.geometry.forearm_m);
        let hand_m = wrist_m + q_bh * self.geometry.hand_offset_m;
        ArmPose {
            elbow_m,
            wrist_m,
            hand_m,
            hand_orientation: *q_bh,
            forearm_orientation: q_bf,
        }
    }

    /// The wrist's rotation `q_FH` (hand relative to forearm): the three wrist DOF,
    /// including forearm pronation/supination, that IMU2 adds to the chain.
    pub fn wrist_rotation(pose: &ArmPose) -> UnitQuaternion<f32> {
        pose.forearm_orientation.inverse() * pose.hand_orientation
    }
}
