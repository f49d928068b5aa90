//! Forward kinematics: every DH frame of the arm at a joint configuration.

use super::dh::DhTable;
use super::quaternion::{quat_from_rotation, Quat};
use crate::types::{Joints, Mat3, Vec3, NUM_JOINTS};

/// Number of frames: the base (0), one per joint (1..=6); frame 6 is the tool flange.
pub const NUM_FRAMES: usize = NUM_JOINTS + 1;

/// An arm ready for kinematics: its DH table with the twist trigonometry precomputed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arm {
    dh: DhTable,
    cos_alpha: [f64; NUM_JOINTS],
    sin_alpha: [f64; NUM_JOINTS],
}

/// A DH table that cannot describe an arm (a non-finite entry).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InvalidDhTable;

impl core::fmt::Display for InvalidDhTable {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("DH table has a non-finite entry")
    }
}

impl core::error::Error for InvalidDhTable {}

impl Arm {
    /// An arm from its DH table; every entry must be finite.
    pub fn new(dh: DhTable) -> Result<Self, InvalidDhTable> {
        if !dh.is_finite() {
            return Err(InvalidDhTable);
        }
        let mut cos_alpha = [0.0; NUM_JOINTS];
        let mut sin_alpha = [0.0; NUM_JOINTS];
        for i in 0..NUM_JOINTS {
            // Round the exact right angles of UR twists to exact 0 / ±1 so the frames
            // carry no 1e-17 noise.
            let (s, c) = libm::sincos(dh.alpha[i]);
            cos_alpha[i] = snap(c);
            sin_alpha[i] = snap(s);
        }
        Ok(Arm {
            dh,
            cos_alpha,
            sin_alpha,
        })
    }

    /// The UR5 of the paper's case study.
    pub fn ur5() -> Self {
        Arm::new(DhTable::UR5).expect("the built-in UR5 table is finite")
    }

    /// The DH table this arm was built from.
    pub fn dh(&self) -> &DhTable {
        &self.dh
    }

    /// All joint frames at joint angles `theta` (rad).
    pub fn frames(&self, theta: &Joints) -> JointFrames {
        let mut rotation = [Mat3::identity(); NUM_FRAMES];
        let mut origin = [Vec3::zeros(); NUM_FRAMES];
        let mut sin_theta = [0.0; NUM_JOINTS];
        let mut cos_theta = [0.0; NUM_JOINTS];
        for i in 0..NUM_JOINTS {
            let (st, ct) = libm::sincos(theta[i] + self.dh.theta_offset[i]);
            sin_theta[i] = st;
            cos_theta[i] = ct;
            let (ca, sa) = (self.cos_alpha[i], self.sin_alpha[i]);
            // Frame i's axes from frame i−1's: R_i = R_{i−1} · Rz(θ) · Rx(α), by columns.
            let prev = &rotation[i];
            let (x0, y0, z0) = (prev.column(0), prev.column(1), prev.column(2));
            let x = x0 * ct + y0 * st;
            let y_rot = y0 * ct - x0 * st;
            let y = y_rot * ca + z0 * sa;
            let z = z0 * ca - y_rot * sa;
            origin[i + 1] = origin[i] + x * self.dh.a[i] + z0 * self.dh.d[i];
            rotation[i + 1] = Mat3::from_columns(&[x, y, z]);
        }
        JointFrames {
            rotation,
            origin,
            sin_theta,
            cos_theta,
        }
    }
}

fn snap(v: f64) -> f64 {
    if libm::fabs(v) < 1e-15 {
        0.0
    } else if libm::fabs(v - 1.0) < 1e-15 {
        1.0
    } else if libm::fabs(v + 1.0) < 1e-15 {
        -1.0
    } else {
        v
    }
}

/// The pose of every DH frame in the base frame at one configuration.
///
/// Frame `k`'s z axis is the axis of joint `k + 1` (frame 0's z is joint 1's axis); frame 6
/// is the flange, taken as the end effector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointFrames {
    /// Orientation of frame k in the base frame (columns: the frame's x, y, z axes).
    pub rotation: [Mat3; NUM_FRAMES],
    /// Origin of frame k in the base frame (m).
    pub origin: [Vec3; NUM_FRAMES],
    /// sin(θᵢ + offsetᵢ) of every joint, kept for the closed-form manipulability.
    pub sin_theta: [f64; NUM_JOINTS],
    /// cos(θᵢ + offsetᵢ) of every joint.
    pub cos_theta: [f64; NUM_JOINTS],
}

impl JointFrames {
    /// Position (m, base frame) of a point fixed in frame `frame` at `offset` (m, that frame);
    /// a frame beyond the flange (6) is taken as the flange, as in
    /// [`JointFrames::point_jacobian`].
    pub fn point(&self, frame: usize, offset: &Vec3) -> Vec3 {
        let frame = frame.min(NUM_FRAMES - 1);
        self.origin[frame] + self.rotation[frame] * offset
    }

    /// The unit axis of joint `joint` (0-based: 0 is the base joint, 5 the last; a larger
    /// index panics like any index out of range) in the base frame.
    pub fn joint_axis(&self, joint: usize) -> Vec3 {
        self.rotation[joint].column(2).into_owned()
    }

    /// End-effector (flange) position in the base frame (m).
    pub fn ee_position(&self) -> Vec3 {
        self.origin[NUM_JOINTS]
    }

    /// End-effector orientation as a unit quaternion (w, x, y, z) with w ≥ 0.
    pub fn ee_quaternion(&self) -> Quat {
        quat_from_rotation(&self.rotation[NUM_JOINTS])
    }
}
