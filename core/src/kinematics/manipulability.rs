//! The manipulability measure of a six-axis arm, |det J(θ)|, in closed form for UR arms.
//!
//! For the UR joint layout (α = (π/2, 0, 0, π/2, −π/2, 0), a₁ = a₄ = a₅ = a₆ = 0,
//! d₂ = d₃ = 0) the determinant of the geometric Jacobian factors into
//!
//! det J = a₂ a₃ · sin θ₃ · sin θ₅ · (a₂ cos θ₂ + a₃ cos(θ₂ + θ₃) + d₅ sin(θ₂ + θ₃ + θ₄)),
//!
//! one factor per singularity: the elbow stretched or folded (sin θ₃ = 0), the wrist axes 4
//! and 6 aligned (sin θ₅ = 0), and the wrist centre (the origin of frame 5) in the vertical
//! plane through the base axis and the shoulder offset (the last factor is that centre's
//! horizontal distance from the plane; the "shoulder" singularity). d₁, d₄ and d₆ drop out.
//! The determinant does not depend on θ₁ or θ₆.

use super::dh::DhTable;
use super::forward::JointFrames;
use crate::types::{Joints, NUM_JOINTS};

use core::f64::consts::FRAC_PI_2;

/// True when `dh` has the UR joint layout that [`ur_manipulability`] assumes.
pub fn has_ur_layout(dh: &DhTable) -> bool {
    let twist = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
    let close = |a: f64, b: f64| libm::fabs(a - b) < 1e-12;
    (0..NUM_JOINTS).all(|i| close(dh.alpha[i], twist[i]))
        && [0, 3, 4, 5].iter().all(|&i| dh.a[i] == 0.0)
        && dh.d[1] == 0.0
        && dh.d[2] == 0.0
}

/// det J and its gradient at one configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Manipulability {
    /// det J(θ) of the geometric Jacobian, signed (m³, three rows being linear velocities);
    /// the manipulability measure is its absolute value.
    pub det: f64,
    /// ∂(det J)/∂θ (m³/rad).
    pub gradient: Joints,
}

/// det J and its gradient in closed form, from the joint frames' cached sines and cosines
/// (no further trigonometry). Only valid for arms with [`has_ur_layout`].
pub fn ur_manipulability(dh: &DhTable, frames: &JointFrames) -> Manipulability {
    let (s, c) = (&frames.sin_theta, &frames.cos_theta);
    let (a2, a3, d5) = (dh.a[1], dh.a[2], dh.d[4]);
    // Angle sums θ2+θ3 and θ2+θ3+θ4 by the addition formulas.
    let s23 = s[1] * c[2] + c[1] * s[2];
    let c23 = c[1] * c[2] - s[1] * s[2];
    let s234 = s23 * c[3] + c23 * s[3];
    let c234 = c23 * c[3] - s23 * s[3];
    let k = a2 * a3;
    let (s3, c3, s5, c5) = (s[2], c[2], s[4], c[4]);
    let wrist = a2 * c[1] + a3 * c23 + d5 * s234;
    let d_wrist_4 = d5 * c234;
    let d_wrist_3 = -a3 * s23 + d_wrist_4;
    let d_wrist_2 = -a2 * s[1] + d_wrist_3;
    Manipulability {
        det: k * s3 * s5 * wrist,
        gradient: Joints::new(
            0.0,
            k * s3 * s5 * d_wrist_2,
            k * s5 * (c3 * wrist + s3 * d_wrist_3),
            k * s3 * s5 * d_wrist_4,
            k * s3 * c5 * wrist,
            0.0,
        ),
    }
}

impl JointFrames {
    /// det J by LU factorization of the geometric Jacobian: the general method, for any
    /// arm, and the independent check of the closed form.
    pub fn jacobian_determinant(&self) -> f64 {
        lu_determinant(self.geometric_jacobian())
    }
}

/// Determinant of a 6×6 matrix by Gaussian elimination with partial pivoting.
fn lu_determinant(mut m: crate::types::Mat6) -> f64 {
    let n = NUM_JOINTS;
    let mut det = 1.0;
    for col in 0..n {
        let mut pivot = col;
        for row in col + 1..n {
            if libm::fabs(m[(row, col)]) > libm::fabs(m[(pivot, col)]) {
                pivot = row;
            }
        }
        if m[(pivot, col)] == 0.0 {
            return 0.0;
        }
        if pivot != col {
            m.swap_rows(pivot, col);
            det = -det;
        }
        let p = m[(col, col)];
        det *= p;
        for row in col + 1..n {
            let factor = m[(row, col)] / p;
            for k in col + 1..n {
                m[(row, k)] -= factor * m[(col, k)];
            }
        }
    }
    det
}
