//! The `log.csv` format, row by row: what `teleop sim` writes, and the first columns of a
//! live run's session log, so that a live run can be plotted like a simulation. Columns: `t`, `ref_px..ref_qz`, `ee_px..ee_qz`, `theta1..6`,
//! `theta_dot1..6`, `u1..6`, `plant_accel_max`, `z_p1..`, `delta_p1..`, `ref_z`,
//! `ref_delta`, `det_j`, `slack`, `solve_us`, `sqp_iterations`, `qp_iterations`,
//! `status`, `guard`; a value that does not exist for a row is an empty field.

use std::io::{self, Write};

/// The header of a log with `type1` Type-1 and `type2` Type-2 test points.
pub fn header(type1: usize, type2: usize) -> Vec<String> {
    let mut h: Vec<String> = vec!["t".into()];
    for prefix in ["ref", "ee"] {
        for c in ["px", "py", "pz", "qw", "qx", "qy", "qz"] {
            h.push(format!("{prefix}_{c}"));
        }
    }
    for prefix in ["theta", "theta_dot", "u"] {
        h.extend((1..=6).map(|i| format!("{prefix}{i}")));
    }
    h.push("plant_accel_max".into());
    h.extend((1..=type1).map(|i| format!("z_p{i}")));
    h.extend((1..=type2).map(|i| format!("delta_p{i}")));
    for c in [
        "ref_z",
        "ref_delta",
        "det_j",
        "slack",
        "solve_us",
        "sqp_iterations",
        "qp_iterations",
        "status",
        "guard",
    ] {
        h.push(c.into());
    }
    h
}

/// One row; `None` where the value does not exist (no robot state, no controller step).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogRow<'a> {
    /// Time (s).
    pub t: f64,
    /// Hand reference (p, q).
    pub reference: Option<[f64; 7]>,
    /// End-effector pose (p, q aligned with the reference's sign).
    pub ee: Option<[f64; 7]>,
    /// Joint angles (rad).
    pub theta: Option<[f64; 6]>,
    /// Joint speeds (rad/s).
    pub theta_dot: Option<[f64; 6]>,
    /// Planned joint accelerations (rad/s²).
    pub u: Option<[f64; 6]>,
    /// Largest |joint acceleration| of the arm over the step (rad/s²).
    pub plant_accel_max: Option<f64>,
    /// z of each Type-1 test point (m); `None` (or shorter) leaves the fields empty.
    pub type1_z: Option<&'a [f64]>,
    /// δ of each Type-2 test point.
    pub type2_delta: Option<&'a [f64]>,
    /// The reference's z (m).
    pub ref_z: Option<f64>,
    /// The reference's δ.
    pub ref_delta: Option<f64>,
    /// |det J| (m³).
    pub det_j: Option<f64>,
    /// Largest slack of the plan.
    pub slack: Option<f64>,
    /// Controller time (µs).
    pub solve_us: Option<f64>,
    /// SQP steps.
    pub sqp_iterations: Option<u32>,
    /// QP iterations.
    pub qp_iterations: Option<u32>,
    /// Optimization status.
    pub status: Option<&'a str>,
    /// What the command guard did to the step's command
    /// ([`teleop_core::guard::GuardAction::as_str`]).
    pub guard: Option<&'a str>,
}

impl LogRow<'_> {
    /// Writes the row's fields for a log with `type1` and `type2` test points, separated
    /// by commas, without a line end; it allocates nothing.
    pub fn write_fields<W: Write + ?Sized>(
        &self,
        w: &mut W,
        type1: usize,
        type2: usize,
    ) -> io::Result<()> {
        write!(w, "{:.3}", self.t)?;
        for pose in [&self.reference, &self.ee] {
            many(w, pose.as_ref().map(|v| &v[..]), 7, |w, x| {
                write!(w, "{x:.6}")
            })?;
        }
        for joints in [&self.theta, &self.theta_dot, &self.u] {
            many(w, joints.as_ref().map(|v| &v[..]), 6, |w, x| {
                write!(w, "{x:.6}")
            })?;
        }
        one(w, self.plant_accel_max, |w, x| write!(w, "{x:.4}"))?;
        many(w, self.type1_z, type1, |w, x| write!(w, "{x:.5}"))?;
        many(w, self.type2_delta, type2, |w, x| write!(w, "{x:.5}"))?;
        one(w, self.ref_z, |w, x| write!(w, "{x:.5}"))?;
        one(w, self.ref_delta, |w, x| write!(w, "{x:.5}"))?;
        one(w, self.det_j, |w, x| write!(w, "{x:.4e}"))?;
        one(w, self.slack, |w, x| write!(w, "{x:.3e}"))?;
        one(w, self.solve_us, |w, x| write!(w, "{x:.1}"))?;
        one(w, self.sqp_iterations, |w, x| write!(w, "{x}"))?;
        one(w, self.qp_iterations, |w, x| write!(w, "{x}"))?;
        one(w, self.status, |w, x| write!(w, "{x}"))?;
        one(w, self.guard, |w, x| write!(w, "{x}"))
    }

    /// The row's fields as strings (for tests and tools; [`LogRow::write_fields`] is what
    /// the logs use).
    pub fn fields(&self, type1: usize, type2: usize) -> Vec<String> {
        let mut line = Vec::new();
        self.write_fields(&mut line, type1, type2)
            .expect("writing to memory does not fail");
        String::from_utf8_lossy(&line)
            .split(',')
            .map(str::to_string)
            .collect()
    }
}

/// Writes `,` and then `n` fields of `values` (an empty field where there is no value).
fn many<W: Write + ?Sized>(
    w: &mut W,
    values: Option<&[f64]>,
    n: usize,
    format: impl Fn(&mut W, f64) -> io::Result<()>,
) -> io::Result<()> {
    for i in 0..n {
        one(w, values.and_then(|v| v.get(i)).copied(), &format)?;
    }
    Ok(())
}

/// Writes `,` and then `value`, if there is one.
fn one<W: Write + ?Sized, T>(
    w: &mut W,
    value: Option<T>,
    format: impl Fn(&mut W, T) -> io::Result<()>,
) -> io::Result<()> {
    w.write_all(b",")?;
    match value {
        Some(v) => format(w, v),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn absent_values_are_empty_fields() {
        let row = LogRow {
            t: 1.25,
            ..Default::default()
        };
        let f = row.fields(3, 3);
        assert_eq!(f.len(), header(3, 3).len());
        assert_eq!(f[0], "1.250");
        assert!(f[1..].iter().all(|s| s.is_empty()));
    }
}
