//! The `log.csv` format of `teleop sim`, row by row, so that a live run's session log
//! (`crate::live::session_log`) has the same columns and can be plotted like a
//! simulation. Columns: `t`, `ref_px..ref_qz`, `ee_px..ee_qz`, `theta1..6`,
//! `theta_dot1..6`, `u1..6`, `plant_accel_max`, `z_p1..`, `delta_p1..`, `ref_z`,
//! `ref_delta`, `det_j`, `slack`, `solve_us`, `sqp_iterations`, `qp_iterations`,
//! `status`; a value that does not exist for a row is an empty field.

use crate::sim::StepRecord;
use anyhow::{Context, Result};
use std::io::{BufWriter, Write};
use std::path::Path;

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
}

impl<'a> LogRow<'a> {
    /// The row of a simulation step.
    pub fn of_record(r: &'a StepRecord) -> Self {
        LogRow {
            t: r.t,
            reference: Some(r.reference),
            ee: Some(r.ee),
            theta: Some(r.theta),
            theta_dot: Some(r.theta_dot),
            u: Some(r.u),
            plant_accel_max: Some(r.plant_accel_max),
            type1_z: Some(&r.type1_z),
            type2_delta: Some(&r.type2_delta),
            ref_z: Some(r.ref_z),
            ref_delta: Some(r.ref_delta),
            det_j: Some(r.det_j),
            slack: Some(r.slack),
            solve_us: Some(r.solve_us),
            sqp_iterations: Some(r.sqp_iterations),
            qp_iterations: Some(r.qp_iterations),
            status: Some(r.status),
        }
    }

    /// The row's fields for a log with `type1` and `type2` test points.
    pub fn fields(&self, type1: usize, type2: usize) -> Vec<String> {
        fn many(out: &mut Vec<String>, v: Option<&[f64]>, n: usize, f: fn(f64) -> String) {
            for i in 0..n {
                out.push(v.and_then(|v| v.get(i)).map(|x| f(*x)).unwrap_or_default());
            }
        }
        fn one<T>(v: Option<T>, f: impl Fn(T) -> String) -> String {
            v.map(f).unwrap_or_default()
        }
        let f6 = |x: f64| format!("{x:.6}");
        let f5 = |x: f64| format!("{x:.5}");
        let mut out = vec![format!("{:.3}", self.t)];
        many(&mut out, self.reference.as_ref().map(|v| &v[..]), 7, f6);
        many(&mut out, self.ee.as_ref().map(|v| &v[..]), 7, f6);
        many(&mut out, self.theta.as_ref().map(|v| &v[..]), 6, f6);
        many(&mut out, self.theta_dot.as_ref().map(|v| &v[..]), 6, f6);
        many(&mut out, self.u.as_ref().map(|v| &v[..]), 6, f6);
        out.push(one(self.plant_accel_max, |x| format!("{x:.4}")));
        many(&mut out, self.type1_z, type1, f5);
        many(&mut out, self.type2_delta, type2, f5);
        out.push(one(self.ref_z, f5));
        out.push(one(self.ref_delta, f5));
        out.push(one(self.det_j, |x| format!("{x:.4e}")));
        out.push(one(self.slack, |x| format!("{x:.3e}")));
        out.push(one(self.solve_us, |x| format!("{x:.1}")));
        out.push(one(self.sqp_iterations, |x| x.to_string()));
        out.push(one(self.qp_iterations, |x| x.to_string()));
        out.push(one(self.status, |x| x.to_string()));
        out
    }
}

/// Writes a simulation's records as `log.csv` (what `teleop sim` writes).
pub fn write_log(path: &Path, log: &[StepRecord]) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = BufWriter::new(file);
    let n1 = log.first().map(|r| r.type1_z.len()).unwrap_or(0);
    let n2 = log.first().map(|r| r.type2_delta.len()).unwrap_or(0);
    writeln!(w, "{}", header(n1, n2).join(","))?;
    for r in log {
        writeln!(w, "{}", LogRow::of_record(r).fields(n1, n2).join(","))?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Sim {
        #[command(flatten)]
        args: crate::cli::sim::SimArgs,
    }

    /// `teleop sim`'s own log.csv and this module's, for the same (deterministic) run, agree
    /// in every column but the wall-clock solve time.
    #[test]
    fn same_format_as_teleop_sims_log() {
        let dir = std::env::temp_dir().join(format!("teleop-logcsv-{}", std::process::id()));
        let out = dir.join("sim");
        let sim = Sim::parse_from([
            "sim",
            "--duration",
            "1.5",
            "--arm",
            "in-process",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]);
        crate::cli::sim::run_cli(&sim.args).unwrap();
        let theirs = std::fs::read_to_string(out.join("log.csv")).unwrap();
        let scenario = crate::scenario::PaperScenario::new();
        let options = crate::sim::SimOptions {
            duration: 1.5,
            ..Default::default()
        };
        let result = crate::sim::run(&scenario, &options, |_| {}, &mut |_| {}).unwrap();
        let ours_path = dir.join("ours.csv");
        write_log(&ours_path, &result.log).unwrap();
        let ours = std::fs::read_to_string(&ours_path).unwrap();
        let (h_theirs, h_ours) = (theirs.lines().next().unwrap(), ours.lines().next().unwrap());
        assert_eq!(h_theirs, h_ours);
        let solve = h_ours.split(',').position(|c| c == "solve_us").unwrap();
        let strip = |l: &str| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != solve)
                .map(|(_, f)| f.to_string())
                .collect::<Vec<_>>()
        };
        assert_eq!(theirs.lines().count(), ours.lines().count());
        assert!(theirs.lines().count() > 10);
        for (a, b) in theirs.lines().zip(ours.lines()) {
            assert_eq!(strip(a), strip(b));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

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
