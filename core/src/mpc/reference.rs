//! The reference the MPC tracks: the hand forecast with every position kept within
//! [`MpcConfig::reference_radius`](super::MpcConfig::reference_radius) of the shoulder.

use crate::forecast::Pose;
use crate::kinematics::DhTable;
use crate::types::Vec3;

/// The shoulder in the base frame (m): the origin of DH frame 1, d1 up the base z axis.
pub(super) fn shoulder(dh: &DhTable) -> Vec3 {
    Vec3::new(0.0, 0.0, dh.d[0])
}

/// `pose` with its position moved onto the sphere of `radius` about `center`, on its line
/// to the centre, when it lies outside; unchanged (to the bit) otherwise. Finite positions
/// of any size are handled: the distance is taken on the difference scaled by its largest
/// entry, so that 1e300 does not overflow to infinity.
pub(super) fn within(pose: &Pose, center: &Vec3, radius: f64) -> Pose {
    let d = pose.position - center;
    let largest = d.amax();
    if largest == 0.0 {
        return *pose;
    }
    let unit_scaled = d / largest;
    let scaled_norm = unit_scaled.norm();
    if largest * scaled_norm <= radius {
        return *pose;
    }
    Pose {
        position: center + unit_scaled * (radius / scaled_norm),
        orientation: pose.orientation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::quaternion::Quat;

    fn pose_at(x: f64, y: f64, z: f64) -> Pose {
        Pose {
            position: Vec3::new(x, y, z),
            orientation: Quat::new(0.0, 1.0, 0.0, 0.0),
        }
    }

    #[test]
    fn a_reference_inside_the_ball_is_left_alone() {
        let c = Vec3::new(0.0, 0.0, 0.089159);
        let p = pose_at(0.3, -3.9, 0.2);
        assert_eq!(within(&p, &c, 4.0), p);
        assert_eq!(within(&pose_at(0.0, 0.0, 0.089159), &c, 4.0).position, c);
    }

    #[test]
    fn a_far_reference_lands_on_the_sphere_in_its_direction() {
        let c = Vec3::new(0.0, 0.0, 0.089159);
        for (p, dir) in [
            (pose_at(0.0, 0.0, -100.0), Vec3::new(0.0, 0.0, -1.0)),
            (pose_at(3e300, 4e300, 0.089159), Vec3::new(0.6, 0.8, 0.0)),
            (pose_at(-7.0, 0.0, 0.089159), Vec3::new(-1.0, 0.0, 0.0)),
        ] {
            let q = within(&p, &c, 4.0);
            let expected = c + dir * 4.0;
            assert!((q.position - expected).norm() < 1e-12, "{p:?} -> {q:?}");
            assert_eq!(q.orientation, p.orientation);
        }
    }
}
