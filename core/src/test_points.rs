//! Test points: points fixed on the arm, each the centre of a sphere that encloses a piece
//! of the arm, so that keeping the points' spheres free keeps the arm free.
//!
//! # The paper's case study on the UR5
//!
//! The physical UR5 links sit beside the DH lines: along the (always horizontal) axes of
//! joints 2–4, the upper arm is 0.136 m and the forearm 0.016 m off the DH origins, and
//! the wrist-1 housing spans the d₄ = 0.109 m between frames 3 and 4. Links are tubes of
//! about 0.045–0.06 m radius. Link 1 (base to shoulder) cannot move into either obstacle
//! and carries no test point (the paper's Remark 2).
//!
//! **Type 1 (the table, r = 0.15 m, three points).** Free space is convex, so a link is
//! free when the convex hull of the spheres at its two ends covers it: one point at each
//! joint cluster is enough.
//! 1. Elbow: frame 2, 0.076 m along the elbow axis, the middle of the elbow housing
//!    (which spans 0.016–0.136 m along that axis), so the sphere covers the housing and
//!    the ends of the upper arm and forearm.
//! 2. Wrist: frame 4's origin, the wrist-2 joint. The forearm runs from the elbow to frame 3
//!    and the wrist-1 housing from frame 3 to frame 4 (0.109 m sideways, at the same height),
//!    both inside the hull of spheres 1 and 2 (plus tube radius, under 0.15 m).
//! 3. End effector: the flange, frame 6's origin. Wrist 2, wrist 3 and the flange
//!    (0.095 m, then 0.082 m) lie inside the hull of spheres 2 and 3.
//!
//! The shoulder end of the upper arm is bolted to the base at 0.089 m above the table and
//! cannot descend, so the hull of the fixed shoulder and sphere 1 covers link 2.
//!
//! **Type 2 (the computer case, r̃ = 0.20 m, three points covering links 2–6).** Here free
//! space is not convex, so the spheres' union (not hull) must cover the arm wherever it can
//! reach the obstacle:
//! 1. Elbow: frame 2, 0.076 m along the elbow axis (as the Type-1 elbow point). Its 0.2 m
//!    sphere covers the outer half of the upper arm and the first half of the forearm. The
//!    inner half of the upper arm stays within 0.21 m of the shoulder plus the 0.136 m
//!    offset, so it cannot reach the case (nearest face 0.425 m from the base axis): per the
//!    paper's Remark 2 it needs no point.
//! 2. Wrist: frame 3, 0.06 m along the wrist-1 axis, between the end of the forearm and the
//!    wrist-2 joint: it covers the second half of the forearm (0.392 m in all, so spheres 1
//!    and 2 meet) and the wrist-1 housing.
//! 3. End effector: the flange, covering wrist 2, wrist 3 and the flange within 0.2 m.
//!
//! A sphere on the middle of the upper arm would be wasted, and harmful: with the
//! shoulder offset it lies inside the case's (inflated, deliberately generous) ellipsoid for
//! every reach towards +x, blocking that half of the workspace for a part of the arm that
//! cannot touch the case.
//!
//! The coverage is therefore tight, not generous: the paper's Remark 1 (enlarge the obstacle
//! by a safety zone in practice) applies, and a denser set of points drops in as data.

use crate::kinematics::{JointFrames, PointJacobian};
use crate::obstacles::{Ellipsoid, HalfSpace};
use crate::types::Vec3;

/// A point on the arm: fixed in DH frame `frame` (0 = base, 6 = flange) at `offset` (m, in
/// that frame), the centre of a sphere of radius `radius` (m) enclosing part of the arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TestPoint {
    /// The DH frame the point is attached to; joints beyond it do not move the point.
    pub frame: usize,
    /// Position in that frame (m).
    pub offset: Vec3,
    /// Radius of the sphere around it (m).
    pub radius: f64,
}

impl TestPoint {
    /// A test point; `const` so tables of them can be constants.
    pub const fn new(frame: usize, offset: [f64; 3], radius: f64) -> Self {
        TestPoint {
            frame,
            offset: Vec3::new(offset[0], offset[1], offset[2]),
            radius,
        }
    }

    /// Its position in the base frame (m).
    pub fn position(&self, frames: &JointFrames) -> Vec3 {
        frames.point(self.frame, &self.offset)
    }

    /// Its position (m) and the 3×6 Jacobian of that position with respect to θ (m/rad).
    pub fn position_and_jacobian(&self, frames: &JointFrames) -> (Vec3, PointJacobian) {
        let p = self.position(frames);
        (p, frames.point_jacobian(self.frame, &p))
    }
}

/// The clearance of every test point from every obstacle with the arm at `frames`, handed
/// to `each` in this order: every Type-1 point against every plane (m beyond the plane
/// moved inward by the point's radius), then every Type-2 point against every ellipsoid
/// (δ − 1). Negative past the bound.
pub fn clearances(
    planes: &[HalfSpace],
    type1: &[TestPoint],
    ellipsoids: &[Ellipsoid],
    type2: &[TestPoint],
    frames: &JointFrames,
    mut each: impl FnMut(f64),
) {
    for plane in planes {
        for point in type1 {
            each(plane.margin(&point.position(frames)) - point.radius);
        }
    }
    for ellipsoid in ellipsoids {
        for point in type2 {
            each(ellipsoid.delta(&point.position(frames)) - 1.0);
        }
    }
}

/// Sphere radius of the paper's Type-1 test points (m).
pub const PAPER_TYPE1_RADIUS: f64 = 0.15;
/// Sphere radius of the paper's Type-2 test points (m).
pub const PAPER_TYPE2_RADIUS: f64 = 0.20;

/// The paper's Type-1 test points on the UR5: elbow, wrist, end effector (see module docs).
pub const PAPER_TYPE1_POINTS: [TestPoint; 3] = [
    TestPoint::new(2, [0.0, 0.0, 0.076], PAPER_TYPE1_RADIUS),
    TestPoint::new(4, [0.0, 0.0, 0.0], PAPER_TYPE1_RADIUS),
    TestPoint::new(6, [0.0, 0.0, 0.0], PAPER_TYPE1_RADIUS),
];

/// The paper's Type-2 test points on the UR5: elbow, wrist, end effector (see module docs).
pub const PAPER_TYPE2_POINTS: [TestPoint; 3] = [
    TestPoint::new(2, [0.0, 0.0, 0.076], PAPER_TYPE2_RADIUS),
    TestPoint::new(3, [0.0, 0.0, 0.06], PAPER_TYPE2_RADIUS),
    TestPoint::new(6, [0.0, 0.0, 0.0], PAPER_TYPE2_RADIUS),
];
