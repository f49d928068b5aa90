//! The session log of a live run, in the `log.csv` format of `teleop sim`
//! ([`crate::log_csv`]) so a live run can be plotted like a simulation: one row per
//! sample with the hand reference, the end-effector pose and the test points' z and δ
//! (from the measured joint angles), the joint state, the MPC's planned accelerations and
//! its solve figures, then three live columns: `phase`, `cmd1..cmd6` (the joint speeds
//! the command sent takes the arm to at the end of the sample, rad/s) and `event` (a fault or phase change, quoted). `plant_accel_max` is the
//! arm's measured |Δθ̇|/Δt between samples. Absent values are empty fields.

use super::seams::Diagnostics;
use crate::log_csv::{header, LogRow};
use std::io::Write;
use teleop_core::forecast::Pose;
use teleop_core::kinematics::quaternion::align_sign;
use teleop_core::kinematics::{ur_manipulability, Arm};
use teleop_core::mpc::config::MAX_TEST_POINTS;
use teleop_core::mpc::MpcConfig;
use teleop_core::types::Joints;
use teleop_ur::ArmState;

/// One sample of the log.
pub struct Row<'a> {
    /// Seconds since the loop started.
    pub t: f64,
    /// Phase name.
    pub phase: &'a str,
    /// Robot state, if available.
    pub state: Option<ArmState>,
    /// Hand pose used, if any (robot base frame).
    pub hand: Option<Pose>,
    /// Command sent, if any: the joint speeds it takes the arm to at the end of the
    /// sample (rad/s; the `speedj` target leads them by the servo lag, see
    /// [`teleop_core::servo`]).
    pub command: Option<Joints>,
    /// What the command guard did to the command, if one was sent.
    pub guard: Option<&'a str>,
    /// The controller's figures of this sample, if it ran.
    pub diagnostics: Option<Diagnostics>,
    /// Controller time (s).
    pub solve_s: f64,
}

/// A CSV session log.
pub struct SessionLog {
    out: Box<dyn Write + Send>,
    failed: bool,
    config: MpcConfig,
    arm: Arm,
    columns: usize,
    previous: Option<(f64, Joints)>,
}

/// The live columns after the simulation's.
const LIVE_COLUMNS: [&str; 8] = [
    "phase", "cmd1", "cmd2", "cmd3", "cmd4", "cmd5", "cmd6", "event",
];

impl SessionLog {
    /// Writes to any sink (a file, a buffer in tests); the test points and obstacles of
    /// `config` give the constraint columns.
    pub fn new(mut out: Box<dyn Write + Send>, config: &MpcConfig) -> Self {
        let mut h = header(config.type1_points.len(), config.type2_points.len());
        h.extend(LIVE_COLUMNS.iter().map(|s| s.to_string()));
        let failed = writeln!(out, "{}", h.join(",")).is_err();
        Self {
            out,
            failed,
            arm: Arm::new(config.dh).unwrap_or_else(|_| Arm::ur5()),
            config: config.clone(),
            columns: h.len(),
            previous: None,
        }
    }

    /// Creates the file and writes its header (an error if that fails).
    pub fn create(path: &std::path::Path, config: &MpcConfig) -> std::io::Result<Self> {
        let file = std::fs::File::create(path)?;
        let mut log = Self::new(Box::new(std::io::BufWriter::new(file)), config);
        // The header reaches the file now: a log that cannot be written (a full disk) is
        // found before the run, not as the arm starts to move.
        log.out.flush()?;
        if log.failed {
            return Err(std::io::Error::other("the header could not be written"));
        }
        Ok(log)
    }

    /// The header's column names.
    pub fn header(&self) -> Vec<String> {
        let c = &self.config;
        let mut h = header(c.type1_points.len(), c.type2_points.len());
        h.extend(LIVE_COLUMNS.iter().map(|s| s.to_string()));
        h
    }

    /// Writes one line with `fields`; after a failed write, further lines are lost (and
    /// said so once). Allocates nothing.
    fn write_line(&mut self, fields: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) {
        if self.failed {
            return;
        }
        let written = fields(&mut self.out).and_then(|()| self.out.write_all(b"\n"));
        if written.is_err() {
            self.failed = true;
            log::error!("session log: write failed; further rows are lost");
        }
    }

    /// Appends a sample row. Allocates nothing (the control thread writes it every sample).
    pub fn row(&mut self, r: &Row) {
        let c = &self.config;
        let (n1, n2) = (c.type1_points.len(), c.type2_points.len());
        let ellipsoid = c.ellipsoids.first();
        let reference = r.hand.map(|h| {
            let (p, q) = (h.position, h.orientation);
            [p[0], p[1], p[2], q[0], q[1], q[2], q[3]]
        });
        let mut row = LogRow {
            t: r.t,
            reference,
            ref_z: r.hand.map(|h| h.position[2]),
            ref_delta: r.hand.map(|h| {
                ellipsoid
                    .map(|e| e.delta(&h.position))
                    .unwrap_or(f64::INFINITY)
            }),
            ..Default::default()
        };
        let mut z = heapless::Vec::<f64, MAX_TEST_POINTS>::new();
        let mut delta = heapless::Vec::<f64, MAX_TEST_POINTS>::new();
        if let Some(s) = &r.state {
            let frames = self.arm.frames(&s.theta);
            let mut q = frames.ee_quaternion();
            if let Some(h) = &r.hand {
                q = align_sign(&q, &h.orientation);
            }
            let p = frames.ee_position();
            row.ee = Some([p[0], p[1], p[2], q[0], q[1], q[2], q[3]]);
            row.theta = Some(s.theta.into());
            row.theta_dot = Some(s.theta_dot.into());
            // The config holds at most MAX_TEST_POINTS of each: nothing is left out.
            z.extend(c.type1_points.iter().map(|t| t.position(&frames)[2]));
            if let Some(e) = ellipsoid {
                delta.extend(c.type2_points.iter().map(|t| e.delta(&t.position(&frames))));
            }
            row.det_j = Some(ur_manipulability(&c.dh, &frames).det.abs());
            if let Some((t0, qd0)) = self.previous {
                let dt = s.time - t0;
                if dt > 0.0 {
                    row.plant_accel_max = Some((s.theta_dot - qd0).amax() / dt);
                }
            }
            self.previous = Some((s.time, s.theta_dot));
        }
        row.type1_z = (!z.is_empty()).then_some(&z[..]);
        row.type2_delta = (!delta.is_empty()).then_some(&delta[..]);
        if let Some(d) = &r.diagnostics {
            row.u = Some(d.accel.into());
            row.slack = Some(d.max_slack);
            row.sqp_iterations = Some(d.sqp_iterations);
            row.qp_iterations = Some(d.qp_iterations);
            row.status = Some(d.status.as_str());
        }
        row.guard = r.guard;
        if r.command.is_some() || r.diagnostics.is_some() {
            row.solve_us = Some(r.solve_s * 1e6);
        }
        let (phase, command) = (r.phase, r.command);
        self.write_line(|w| {
            row.write_fields(w, n1, n2)?;
            write!(w, ",{phase}")?;
            match command {
                Some(v) => v.iter().try_for_each(|x| write!(w, ",{x:.6}"))?,
                None => w.write_all(b",,,,,,")?,
            }
            // The event column, empty.
            w.write_all(b",")
        });
    }

    /// Appends an event row (a fault, a phase change).
    ///
    /// Quotes and line ends in `what` become spaces, so that it stays one quoted field.
    /// Allocates nothing.
    pub fn event(&mut self, t: f64, phase: &str, what: &str) {
        let empty = self.columns - 1 - LIVE_COLUMNS.len();
        self.write_line(|w| {
            write!(w, "{t:.3}")?;
            (0..empty).try_for_each(|_| w.write_all(b","))?;
            write!(w, ",{phase},,,,,,,\"")?;
            for (i, part) in what.split(['"', '\n']).enumerate() {
                if i > 0 {
                    w.write_all(b" ")?;
                }
                w.write_all(part.as_bytes())?;
            }
            w.write_all(b"\"")
        });
    }

    /// Flushes buffered rows.
    pub fn flush(&mut self) {
        let _ = self.out.flush();
    }
}

/// A session log kept in memory instead of a file: clones share the same bytes, so one
/// clone goes to [`SessionLog::new`] and another reads what was logged (tests, a UI).
#[derive(Clone, Default)]
pub struct MemoryLog(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl MemoryLog {
    /// Everything logged so far, as text.
    pub fn text(&self) -> String {
        let bytes = self.0.lock().unwrap_or_else(|e| e.into_inner());
        String::from_utf8_lossy(&bytes).into_owned()
    }
}

impl Write for MemoryLog {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_ur::{RobotMode, SafetyMode};

    /// A log that cannot be written (a full disk) is an error when it is created, before
    /// the run, not a buffered header that fails once the arm moves.
    #[test]
    fn a_log_on_a_full_disk_fails_at_creation() {
        let e = SessionLog::create(std::path::Path::new("/dev/full"), &MpcConfig::paper());
        assert!(e.is_err());
    }

    #[test]
    fn rows_have_the_sim_columns_then_the_live_ones() {
        let buf = MemoryLog::default();
        let config = MpcConfig::paper();
        let mut log = SessionLog::new(Box::new(buf.clone()), &config);
        let q = crate::scenario::start_joints();
        let state = ArmState {
            time: 1.0,
            theta: q,
            theta_dot: Joints::zeros(),
            robot_mode: RobotMode::Running,
            safety_mode: SafetyMode::Normal,
        };
        let start = crate::scenario::start_pose();
        let hand = start;
        log.row(&Row {
            t: 0.1,
            phase: "tracking",
            state: Some(state),
            hand: Some(hand),
            command: Some(Joints::repeat(0.25)),
            guard: Some("braked"),
            diagnostics: Some(Diagnostics {
                accel: Joints::repeat(1.0),
                max_slack: 0.0,
                sqp_iterations: 5,
                qp_iterations: 12,
                status: teleop_core::mpc::MpcStatus::SqpIterationLimit,
            }),
            solve_s: 0.0012,
        });
        log.row(&Row {
            t: 0.2,
            phase: "robot_lost",
            state: None,
            hand: None,
            command: None,
            guard: None,
            diagnostics: None,
            solve_s: 0.0,
        });
        log.event(0.2, "robot_lost", "robot state unavailable (stale), stop");
        let text = buf.text();
        let lines: Vec<&str> = text.lines().collect();
        let names: Vec<&str> = lines[0].split(',').collect();
        let sim_names = header(3, 3);
        assert_eq!(
            &names[..sim_names.len()],
            &sim_names.iter().map(String::as_str).collect::<Vec<_>>()[..]
        );
        assert_eq!(&names[sim_names.len()..], &LIVE_COLUMNS[..]);
        assert_eq!(log.header(), names);
        let col = |line: &str, name: &str| -> String {
            let i = names.iter().position(|h| *h == name).unwrap();
            line.split(',').nth(i).unwrap().to_string()
        };
        // The end effector at the start pose is the reference; z of the flange point.
        for c in ["px", "py", "pz", "qw", "qx", "qy", "qz"] {
            let (a, b): (f64, f64) = (
                col(lines[1], &format!("ee_{c}")).parse().unwrap(),
                col(lines[1], &format!("ref_{c}")).parse().unwrap(),
            );
            assert!((a - b).abs() < 1e-6, "{c}: {a} vs {b}");
        }
        let z3: f64 = col(lines[1], "z_p3").parse().unwrap();
        assert!((z3 - start.position[2]).abs() < 1e-5);
        assert_eq!(col(lines[1], "u1"), "1.000000");
        assert_eq!(col(lines[1], "solve_us"), "1200.0");
        assert_eq!(col(lines[1], "status"), "sqp_iteration_limit");
        assert_eq!(col(lines[1], "cmd6"), "0.250000");
        assert_eq!(col(lines[1], "guard"), "braked");
        assert_eq!(col(lines[2], "guard"), "");
        assert_eq!(col(lines[1], "phase"), "tracking");
        for l in &lines[1..3] {
            assert_eq!(l.split(',').count(), names.len(), "{l}");
        }
        assert_eq!(col(lines[2], "theta1"), "");
        assert!(lines[3].ends_with("\"robot state unavailable (stale), stop\""));
        assert_eq!(col(lines[3], "phase"), "robot_lost");
    }
}
