//! Errors for obstacle geometry that cannot be used.

/// Why an obstacle description was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeometryError {
    /// A coordinate, radius or matrix entry is NaN or infinite.
    NonFinite,
    /// A half-space normal has zero length.
    ZeroNormal,
    /// A radius (sphere or inflation) is negative.
    NegativeRadius,
    /// A box's half-extent is negative.
    NegativeExtent,
    /// An ellipsoid's shape matrix M is not symmetric.
    NotSymmetric,
    /// An ellipsoid's shape matrix M is not positive definite.
    NotPositiveDefinite,
    /// No vertices were given.
    EmptyVertexSet,
    /// The points span less than three dimensions (all on a plane, a line or one point),
    /// so no bounded ellipsoid of positive volume encloses them tightly.
    DegenerateVertexSet,
    /// More vertices than the fixed storage holds.
    TooManyVertices,
    /// The minimum-volume ellipsoid iteration did not reach its tolerance.
    NoConvergence,
}

impl core::fmt::Display for GeometryError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            GeometryError::NonFinite => "a number in the obstacle geometry is not finite",
            GeometryError::ZeroNormal => "a half-space normal has zero length",
            GeometryError::NegativeRadius => "a radius is negative",
            GeometryError::NegativeExtent => "a box half-extent is negative",
            GeometryError::NotSymmetric => "the ellipsoid matrix M is not symmetric",
            GeometryError::NotPositiveDefinite => "the ellipsoid matrix M is not positive definite",
            GeometryError::EmptyVertexSet => "the vertex set is empty",
            GeometryError::DegenerateVertexSet => {
                "the points do not span three dimensions (flat or collinear vertex set)"
            }
            GeometryError::TooManyVertices => "too many vertices for the fixed storage",
            GeometryError::NoConvergence => {
                "the minimum-volume ellipsoid iteration did not converge"
            }
        })
    }
}

impl core::error::Error for GeometryError {}
