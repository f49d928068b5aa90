//! The minimum-volume enclosing ellipsoid of a point set, and the paper's construction of a
//! Type-2 obstacle ellipsoid from the vertices of an object and a test-point radius.
//!
//! Construction (for a test point whose sphere has radius r̃): put a cube whose inscribed
//! sphere has radius r̃ (half-side r̃) on every vertex of the object and enclose all cube
//! corners by the minimum-volume ellipsoid. Each cube contains the ball of radius r̃ around
//! its vertex, so the ellipsoid contains every point within r̃ of the object's convex hull:
//! a test point outside the ellipsoid keeps its whole sphere off the object.
//!
//! Algorithm: Khachiyan's barycentric coordinate ascent on the dual (D-optimal design)
//! problem with the Todd–Yıldırım away steps, which drop interior points exactly and give
//! linear convergence; the weights u ≥ 0, Σu = 1, define centre c = Σ uⱼ pⱼ and shape
//! M = Σ(u)⁻¹ / 3 with Σ(u) the weighted covariance. The result is finally scaled so that
//! every point lies inside or on it, whatever the remaining tolerance.

use super::ellipsoid::Ellipsoid;
use super::error::GeometryError;
use crate::types::{Mat3, Vec3};
use nalgebra::{SMatrix, SVector};

/// Most points [`min_volume_ellipsoid`] accepts (fixed storage for the weights).
pub const MAX_POINTS: usize = 512;

/// Most object vertices [`inflated_ellipsoid`] accepts (8 cube corners per vertex).
pub const MAX_VERTICES: usize = MAX_POINTS / 8;

/// Convergence tolerance on the optimality gap (relative), and the iteration cap.
const TOLERANCE: f64 = 1e-10;
const MAX_ITERATIONS: usize = 200_000;

type Vec4 = SVector<f64, 4>;
type Mat4 = SMatrix<f64, 4, 4>;

fn lifted(p: &Vec3) -> Vec4 {
    Vec4::new(p[0], p[1], p[2], 1.0)
}

/// The minimum-volume ellipsoid containing every point of `points` (m, any frame).
pub fn min_volume_ellipsoid(points: &[Vec3]) -> Result<Ellipsoid, GeometryError> {
    let original = points;
    let n = points.len();
    if n == 0 {
        return Err(GeometryError::EmptyVertexSet);
    }
    if n > MAX_POINTS {
        return Err(GeometryError::TooManyVertices);
    }
    if !points.iter().all(|p| p.iter().all(|v| v.is_finite())) {
        return Err(GeometryError::NonFinite);
    }
    let (mean, scale) = check_full_dimensional(points)?;
    // Work on centred, unit-scaled points: the lifted 4×4 moment matrix is then well
    // conditioned whatever the cloud's position and size.
    let mut local = [Vec3::zeros(); MAX_POINTS];
    let local = &mut local[..n];
    for (l, p) in local.iter_mut().zip(points) {
        *l = (p - mean) / scale;
    }
    let points: &[Vec3] = local;

    let dim1 = 4.0; // d + 1 for d = 3
    let mut u = [0.0f64; MAX_POINTS];
    let u = &mut u[..n];
    u.iter_mut().for_each(|w| *w = 1.0 / n as f64);

    let mut converged = false;
    for _ in 0..MAX_ITERATIONS {
        let mut x = Mat4::zeros();
        for (p, w) in points.iter().zip(u.iter()) {
            let q = lifted(p);
            x += q * q.transpose() * *w;
        }
        let x_inv = x.try_inverse().ok_or(GeometryError::DegenerateVertexSet)?;
        // g_j = q_jᵀ X⁻¹ q_j: the largest over all points and the smallest over the
        // points that carry weight.
        let (mut j_up, mut g_up) = (0, f64::NEG_INFINITY);
        let (mut j_down, mut g_down) = (0, f64::INFINITY);
        for (j, p) in points.iter().enumerate() {
            let q = lifted(p);
            let g = q.dot(&(x_inv * q));
            if g > g_up {
                (j_up, g_up) = (j, g);
            }
            if u[j] > 0.0 && g < g_down {
                (j_down, g_down) = (j, g);
            }
        }
        let gap_up = g_up / dim1 - 1.0;
        let gap_down = 1.0 - g_down / dim1;
        if gap_up <= TOLERANCE && gap_down <= TOLERANCE {
            converged = true;
            break;
        }
        if gap_up >= gap_down {
            let step = (g_up - dim1) / (dim1 * (g_up - 1.0));
            u.iter_mut().for_each(|w| *w *= 1.0 - step);
            u[j_up] += step;
        } else {
            let cap = u[j_down] / (1.0 - u[j_down]);
            let step = if g_down - 1.0 > 0.0 {
                ((dim1 - g_down) / (dim1 * (g_down - 1.0))).min(cap)
            } else {
                cap
            };
            u.iter_mut().for_each(|w| *w *= 1.0 + step);
            u[j_down] -= step;
            if step == cap {
                u[j_down] = 0.0;
            }
        }
    }
    if !converged {
        return Err(GeometryError::NoConvergence);
    }

    let mut center = Vec3::zeros();
    for (p, w) in points.iter().zip(u.iter()) {
        center += p * *w;
    }
    let mut cov = Mat3::zeros();
    for (p, w) in points.iter().zip(u.iter()) {
        let e = p - center;
        cov += e * e.transpose() * *w;
    }
    let shape = cov
        .try_inverse()
        .ok_or(GeometryError::DegenerateVertexSet)?
        / (3.0 * scale * scale);
    let center = mean + center * scale;
    let shape = (shape + shape.transpose()) * 0.5;
    // Guarantee containment: shrink M so the farthest point lies exactly on the surface.
    let worst = original.iter().fold(0.0f64, |m, p| {
        let e = p - center;
        m.max(e.dot(&(shape * e)))
    });
    let shape = if worst > 1.0 { shape / worst } else { shape };
    Ellipsoid::new(center, shape)
}

/// Rejects point sets whose covariance is (numerically) of rank below three; otherwise
/// returns their mean and RMS spread (m).
fn check_full_dimensional(points: &[Vec3]) -> Result<(Vec3, f64), GeometryError> {
    let n = points.len() as f64;
    let mean = points.iter().fold(Vec3::zeros(), |s, p| s + p) / n;
    let cov = points.iter().fold(Mat3::zeros(), |s, p| {
        let e = p - mean;
        s + e * e.transpose()
    }) / n;
    let trace = cov.trace();
    if trace <= 0.0 {
        return Err(GeometryError::DegenerateVertexSet);
    }
    let scale = trace / 3.0;
    if cov.determinant() <= 1e-12 * scale * scale * scale {
        return Err(GeometryError::DegenerateVertexSet);
    }
    Ok((mean, crate::math::sqrt(scale)))
}

/// The Type-2 obstacle ellipsoid for an object with these vertices (m, base frame) and a
/// test-point sphere radius `radius` (m): cubes of half-side `radius` on every vertex,
/// enclosed by the minimum-volume ellipsoid.
pub fn inflated_ellipsoid(vertices: &[Vec3], radius: f64) -> Result<Ellipsoid, GeometryError> {
    if vertices.is_empty() {
        return Err(GeometryError::EmptyVertexSet);
    }
    if vertices.len() > MAX_VERTICES {
        return Err(GeometryError::TooManyVertices);
    }
    if !radius.is_finite() {
        return Err(GeometryError::NonFinite);
    }
    if radius < 0.0 {
        return Err(GeometryError::NegativeRadius);
    }
    let mut corners = [Vec3::zeros(); MAX_POINTS];
    let mut count = 0;
    for v in vertices {
        for k in 0..8 {
            let sign = |bit: usize| if k & (1 << bit) == 0 { -1.0 } else { 1.0 };
            corners[count] = v + Vec3::new(sign(0), sign(1), sign(2)) * radius;
            count += 1;
        }
    }
    min_volume_ellipsoid(&corners[..count])
}

/// The eight corners of an axis-aligned box with centre `center` and half-extents
/// `half_extents` (m).
pub fn box_vertices(center: &Vec3, half_extents: &Vec3) -> [Vec3; 8] {
    let mut out = [Vec3::zeros(); 8];
    for (k, v) in out.iter_mut().enumerate() {
        let sign = |bit: usize| if k & (1 << bit) == 0 { -1.0 } else { 1.0 };
        *v = center
            + Vec3::new(
                sign(0) * half_extents[0],
                sign(1) * half_extents[1],
                sign(2) * half_extents[2],
            );
    }
    out
}

/// The Type-2 ellipsoid of an axis-aligned box (centre, half-extents, m) inflated for a
/// test-point radius (m). Negative half-extents are rejected.
pub fn inflated_box_ellipsoid(
    center: &Vec3,
    half_extents: &Vec3,
    radius: f64,
) -> Result<Ellipsoid, GeometryError> {
    if !center
        .iter()
        .chain(half_extents.iter())
        .all(|v| v.is_finite())
    {
        return Err(GeometryError::NonFinite);
    }
    if half_extents.iter().any(|h| *h < 0.0) {
        return Err(GeometryError::NegativeExtent);
    }
    inflated_ellipsoid(&box_vertices(center, half_extents), radius)
}
