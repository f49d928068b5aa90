//! The live controller's TOML configuration (`teleop run --config FILE`), with the paper's
//! defaults, and its validation. `config/teleop.example.toml` documents every key.

use serde::{Deserialize, Serialize};

/// Everything `teleop run` needs besides the robot and tracker addresses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveConfig {
    /// Sampling and horizon.
    pub control: ControlSection,
    /// Bounds on the arm's motion.
    pub limits: LimitsSection,
    /// Cost weights.
    pub weights: WeightsSection,
    /// Type-1 obstacles (half-spaces `normal · p ≤ offset` of free space).
    pub planes: Vec<Plane>,
    /// Type-2 obstacles (ellipsoids `(p − c)ᵀ M (p − c) ≥ 1` of free space).
    pub ellipsoids: Vec<Ellipsoid>,
    /// Points on the arm kept clear of the planes (Type 1), each with its sphere radius.
    pub type1_points: Vec<TestPoint>,
    /// Points on the arm kept outside the ellipsoids (Type 2); their radius is already in
    /// the ellipsoids, and is recorded here for the logs.
    pub type2_points: Vec<TestPoint>,
    /// Optimizer settings (SQP, slack penalties, QP iteration cap).
    pub solver: SolverSection,
    /// Tracker-to-robot mapping.
    pub mapping: MappingSection,
    /// How the reference joins the hand when the operator engages.
    pub engage: EngageSection,
    /// Fault handling.
    pub watchdog: WatchdogSection,
}

/// Sampling and horizon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlSection {
    /// Sampling time Ts (s).
    pub ts: f64,
    /// Horizon length N (nodes).
    pub horizon: usize,
    /// SQP iterations per sample.
    pub sqp_iterations: usize,
    /// Extra SQP iterations per sample while an obstacle constraint of the braking nodes
    /// is active ([`teleop_core::mpc::MpcConfig::sqp_extra_near_obstacles`]).
    pub sqp_extra_near_obstacles: usize,
    /// Time constant of the arm's joint-speed lag (s), 0 or more: the commands lead the
    /// planned ramp by it and the guard's stop allows for it ([`teleop_core::servo`]).
    /// 0.03 s is the UR emulator's; identify a real arm's from a speed step.
    pub servo_lag: f64,
    /// Fraction of Ts the controller may use before the sample counts as a deadline miss.
    pub deadline_fraction: f64,
}

/// Bounds on the arm's motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsSection {
    /// |θ̈ᵢ| bound (rad/s²), also the deceleration of every stop; at least 0.001 (the
    /// commands carry it with 4 decimals).
    pub accel: f64,
    /// |θ̇ᵢ| bound (rad/s).
    pub speed: f64,
    /// θ4 range (rad).
    pub theta4: [f64; 2],
    /// θ5 range (rad).
    pub theta5: [f64; 2],
    /// Lower bound on |det J|.
    pub manipulability: f64,
    /// Radius (m) about the robot's shoulder beyond which a hand reference is moved onto
    /// the sphere before the MPC tracks it (a far reference would pull the arm through the
    /// soft constraints).
    pub reference_radius: f64,
}

/// Cost weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeightsSection {
    /// Weights of the 7 pose-error components (position x, y, z; quaternion w, x, y, z).
    pub pose: [f64; 7],
    /// Weight of each joint speed in the output.
    pub joint_speed: f64,
    /// Weight of each joint acceleration (input).
    pub input: f64,
}

/// A plane bounding free space: `normal · p ≤ offset` (base frame, m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plane {
    /// Name in logs.
    pub name: String,
    /// Outward normal of free space.
    pub normal: [f64; 3],
    /// Offset (m).
    pub offset: f64,
}

/// A bounded obstacle as its enclosing ellipsoid (centre m, shape matrix 1/m²).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ellipsoid {
    /// Name in logs.
    pub name: String,
    /// Centre (base frame, m).
    pub center: [f64; 3],
    /// Symmetric positive definite shape matrix, row-major.
    pub m: [[f64; 3]; 3],
}

/// A point fixed to a link frame, with its sphere radius.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestPoint {
    /// DH frame the point is fixed to (1–6; 6 = end effector).
    pub frame: usize,
    /// Offset in that frame (m).
    pub offset: [f64; 3],
    /// Radius of the sphere around the point that encloses part of the arm (m).
    pub radius: f64,
}

/// Optimizer settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSection {
    /// Exact (L1) penalty on each soft-constraint slack.
    pub slack_l1: f64,
    /// Small quadratic penalty on the slacks.
    pub slack_l2: f64,
    /// SQP early exit when no planned acceleration changes more than this (rad/s²).
    pub sqp_tolerance: f64,
    /// Cap on QP working-set changes per SQP step.
    pub qp_max_iterations: u32,
    /// Cap on the QP work of one sample, all SQP steps together, in working-set changes of
    /// the hard QP (a soft-QP change counts 1.5, and each QP's set-up besides: 1 a solve, 4
    /// a factorization, 0.2 a constraint installed; 0: none); bounds the QP time of a
    /// sample.
    pub qp_budget: u32,
    /// Instants inside the first interval at which the table and case constraints are
    /// imposed too (besides the nodes).
    pub interval_checks: usize,
}

impl Default for SolverSection {
    fn default() -> Self {
        Self {
            slack_l1: 100.0,
            slack_l2: 1.0,
            sqp_tolerance: 1e-3,
            qp_max_iterations: 5000,
            qp_budget: 160,
            interval_checks: 2,
        }
    }
}

/// Tracker-to-robot mapping: `p_robot = shoulder + scale · R · p_shoulder + offset`; the
/// orientation is `R · q · q₀⁻¹ · R⁻¹ · tool` (relative to the frame q₀ at engaging,
/// applied to the tool orientation) or `R · q` (absolute). With `mode = "relative"` the
/// tool instead moves from its own pose at engaging by the mapped hand's motion since then
/// ([`teleop_core::engage`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingSection {
    /// `"absolute"` (the paper's: the tool follows the mapped hand pose) or `"relative"`
    /// (a clutch: while engaged, the hand's displacement and rotation since engaging move
    /// the tool from its pose at that moment).
    pub mode: MappingModeName,
    /// Operator's shoulder in the robot base frame (m).
    pub shoulder: [f64; 3],
    /// Rotation from the shoulder frame to the base frame, unit quaternion (w, x, y, z).
    pub rotation: [f64; 4],
    /// Scale from the operator's arm to the robot.
    pub scale: f64,
    /// Extra offset in the base frame (m).
    pub offset: [f64; 3],
    /// Orientation relative to the first tracker frame (true) or absolute.
    pub relative_orientation: bool,
    /// With relative orientation: the end-effector orientation (base frame, unit
    /// quaternion w, x, y, z) that the hand's first orientation maps to. Default: the
    /// tool pointing down, as in the start pose of `teleop sim`.
    pub tool_orientation: [f64; 4],
}

/// The mapping's mode as the file names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MappingModeName {
    /// The tool follows the mapped hand pose (the paper's).
    #[default]
    Absolute,
    /// The tool moves by the hand's motion since engaging (a clutch).
    Relative,
}

impl MappingModeName {
    /// The core's mapping mode.
    pub fn mode(self) -> teleop_core::engage::MappingMode {
        match self {
            MappingModeName::Absolute => teleop_core::engage::MappingMode::Absolute,
            MappingModeName::Relative => teleop_core::engage::MappingMode::Relative,
        }
    }
}

/// How the reference joins the hand at every arm and re-arm: from the tool's pose to the
/// followed pose along a minimum-jerk blend of at least `time` seconds, slow enough that
/// the blend itself moves the reference at most `speed` and turns it at most `turn_rate`
/// ([`teleop_core::engage`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EngageSection {
    /// Shortest blend (s, 0.05 to 60).
    pub time: f64,
    /// Peak speed of the blend's own motion (m/s, up to 0.5).
    pub speed: f64,
    /// Peak turn rate of the blend's own rotation (rad/s, up to 3).
    pub turn_rate: f64,
}

impl Default for EngageSection {
    fn default() -> Self {
        let d = teleop_core::engage::EngageSettings::default();
        Self {
            time: d.min_time_s,
            speed: d.speed,
            turn_rate: d.turn_rate,
        }
    }
}

impl EngageSection {
    /// The core's settings.
    pub fn settings(&self) -> teleop_core::engage::EngageSettings {
        teleop_core::engage::EngageSettings {
            min_time_s: self.time,
            speed: self.speed,
            turn_rate: self.turn_rate,
        }
    }
}

/// Fault handling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WatchdogSection {
    /// Tracker silent longer than this → decelerate to rest (s; at most 10).
    pub tracker_timeout: f64,
    /// Robot state older than this → stop (s; at most 10).
    pub robot_stale: f64,
    /// `speedj`'s `t`: how long a command holds if no newer one arrives (s), after which
    /// the robot stops the arm at `limits.accel` by itself (by 1 ms more than Ts at least).
    /// Default Ts + 5 ms: the commands overlap by more than the loop's send-time jitter
    /// (the spread of its compute time, about a millisecond, and the real-time scheduler's
    /// wake-up), and on the line path a host that dies leaves its last command running for
    /// no longer than this before the robot-side stop begins (0.12 s + v / 5 rad/s² from
    /// the kill to rest, issue 23).
    pub speedj_hold: f64,
}

impl Default for ControlSection {
    fn default() -> Self {
        Self {
            ts: 0.1,
            horizon: 10,
            sqp_iterations: 5,
            sqp_extra_near_obstacles: 0,
            servo_lag: 0.03,
            deadline_fraction: 0.8,
        }
    }
}

impl Default for LimitsSection {
    fn default() -> Self {
        Self {
            accel: 5.0,
            speed: 1.5,
            theta4: [-std::f64::consts::PI, 0.0],
            theta5: [-2.0, 2.0],
            manipulability: 1e-9,
            reference_radius: 4.0,
        }
    }
}

impl Default for WeightsSection {
    fn default() -> Self {
        Self {
            pose: [1.0; 7],
            joint_speed: 1e-3,
            input: 1e-3,
        }
    }
}

impl Default for MappingSection {
    fn default() -> Self {
        Self {
            // Half of link 2 (|a2| = 0.425 m) above the shoulder joint (d1 = 0.089159 m).
            mode: MappingModeName::Absolute,
            shoulder: [0.0, 0.0, 0.089159 + 0.2125],
            rotation: [1.0, 0.0, 0.0, 0.0],
            scale: 1.0,
            offset: [0.0; 3],
            relative_orientation: true,
            tool_orientation: TOOL_DOWN,
        }
    }
}

/// Shortest sample time (s): below it the MPC's computation (hundreds of µs, a few ms at
/// worst) no longer fits a sample with room to spare.
const MIN_TS: f64 = 0.01;
/// Longest `speedj_hold` past Ts (s): on the line path a dead host's last command runs
/// this long past its sample before the robot-side stop.
const MAX_HOLD_PAST_TS: f64 = 0.05;
/// Range of `mapping.scale`: a UR arm reaches 0.5 to 1.3 m, a human arm 0.5 to 0.8 m, so
/// sensible scales lie well inside 0.1 to 10; outside, a tracker's noise or a typo drives
/// the arm.
pub const MIN_SCALE: f64 = 0.1;
/// See [`MIN_SCALE`].
pub const MAX_SCALE: f64 = 10.0;
/// Farthest the operator's shoulder, or the mapping's offset, may be placed from the robot's
/// base (m, each coordinate): a UR arm reaches at most 1.3 m, so a shoulder mapped further
/// puts the whole reference out of reach, and is a unit mistake or a typo.
pub const MAX_PLACEMENT_M: f64 = 3.0;
/// Largest `limits.accel` (rad/s²): the deceleration of a UR's own protective stop; a
/// plan that accelerates harder than the robot brakes cannot be stopped as the guard
/// assumes.
const MAX_ACCEL: f64 = 15.0;
/// Largest `limits.speed` (rad/s): the UR5's joint speed limit, 180°/s.
const MAX_SPEED: f64 = std::f64::consts::PI;
/// Largest `limits.reference_radius` (m): several times the UR5's 0.85 m reach.
const MAX_REFERENCE_RADIUS_M: f64 = 10.0;
/// Joint range of a UR (rad): every joint turns ±360°.
const MAX_JOINT_RAD: f64 = 2.0 * std::f64::consts::PI;
/// Longest watchdog wait (s): beyond it the watchdog no longer protects anything.
const MAX_WATCHDOG_S: f64 = 10.0;
/// Resolution of the times in a streamed script line (s): they carry 4 decimals.
const SCRIPT_TIME_STEP_S: f64 = 1e-3;
/// Smallest acceleration a script line can carry (rad/s²) at its 4 decimals, with margin.
const MIN_SCRIPT_ACCEL: f64 = 1e-3;

/// The tool pointing straight down, flange x along base y: the end-effector orientation
/// of the UR5 at (0, −π/2, π/2, −π/2, −π/2, 0), the start pose of `teleop sim` (a half
/// turn about the diagonal of base x and y), unit quaternion (w, x, y, z).
pub const TOOL_DOWN: [f64; 4] = [
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
];

impl Default for WatchdogSection {
    fn default() -> Self {
        Self {
            tracker_timeout: 0.2,
            robot_stale: 0.05,
            speedj_hold: 0.105,
        }
    }
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            control: ControlSection::default(),
            limits: LimitsSection::default(),
            weights: WeightsSection::default(),
            planes: vec![Plane {
                name: "table".into(),
                normal: [0.0, 0.0, -1.0],
                offset: 0.0,
            }],
            ellipsoids: vec![Ellipsoid {
                name: "computer case".into(),
                center: [0.0, 0.55, 0.0],
                m: [[5.35, 0.0, 0.0], [0.0, 3.16, 0.0], [0.0, 0.0, 3.16]],
            }],
            type1_points: paper_points(&teleop_core::test_points::PAPER_TYPE1_POINTS),
            type2_points: paper_points(&teleop_core::test_points::PAPER_TYPE2_POINTS),
            solver: SolverSection::default(),
            mapping: MappingSection::default(),
            engage: EngageSection::default(),
            watchdog: WatchdogSection::default(),
        }
    }
}

/// A configuration problem, naming the key.
#[derive(Debug, thiserror::Error)]
pub enum LiveConfigError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not valid TOML or unknown / mistyped keys.
    #[error("{0}")]
    Parse(String),
    /// A value out of range.
    #[error("config: {key} = {value}: {why}")]
    Invalid {
        /// Dotted key.
        key: String,
        /// Offending value.
        value: String,
        /// What is expected.
        why: &'static str,
    },
    /// The MPC problem built from the configuration is rejected by the controller.
    #[error("config: the MPC problem is invalid: {0}")]
    Mpc(teleop_core::mpc::ConfigError),
}

impl LiveConfig {
    /// Parses and validates TOML text; absent keys take the defaults.
    pub fn from_toml(text: &str) -> Result<Self, LiveConfigError> {
        let c: LiveConfig =
            toml::from_str(text).map_err(|e| LiveConfigError::Parse(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &std::path::Path) -> Result<Self, LiveConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| LiveConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            LiveConfigError::Parse(m) => LiveConfigError::Parse(format!("{}: {m}", path.display())),
            e => e,
        })
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), LiveConfigError> {
        fn bad(
            key: impl Into<String>,
            value: impl std::fmt::Debug,
            why: &'static str,
        ) -> LiveConfigError {
            LiveConfigError::Invalid {
                key: key.into(),
                value: format!("{value:?}"),
                why,
            }
        }
        let pos = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(key, v, "must be a positive number"))
            }
        };
        let c = &self.control;
        if !(c.ts.is_finite() && (MIN_TS..=1.0).contains(&c.ts)) {
            return Err(bad(
                "control.ts",
                c.ts,
                "must be a sample time in seconds from 0.01 to 1",
            ));
        }
        if !(1..=100).contains(&c.horizon) {
            return Err(bad("control.horizon", c.horizon, "must be 1..=100"));
        }
        if !(1..=100).contains(&c.sqp_iterations) {
            return Err(bad(
                "control.sqp_iterations",
                c.sqp_iterations,
                "must be 1..=100",
            ));
        }
        if c.sqp_extra_near_obstacles > 100 {
            return Err(bad(
                "control.sqp_extra_near_obstacles",
                c.sqp_extra_near_obstacles,
                "must be 0..=100",
            ));
        }
        if !(c.servo_lag.is_finite() && (0.0..=1.0).contains(&c.servo_lag)) {
            return Err(bad(
                "control.servo_lag",
                c.servo_lag,
                "must be a time in seconds from 0 to 1",
            ));
        }
        if !(c.deadline_fraction > 0.0 && c.deadline_fraction <= 1.0) {
            return Err(bad(
                "control.deadline_fraction",
                c.deadline_fraction,
                "must be in (0, 1]",
            ));
        }
        let l = &self.limits;
        for (key, v, high, why) in [
            (
                "limits.accel",
                l.accel,
                MAX_ACCEL,
                "must be a joint acceleration in rad/s² above 0 and at most 15 (a UR's own \
                 protective-stop braking)",
            ),
            (
                "limits.speed",
                l.speed,
                MAX_SPEED,
                "must be a joint speed in rad/s above 0 and at most π (the UR5's 180°/s)",
            ),
            (
                "limits.reference_radius",
                l.reference_radius,
                MAX_REFERENCE_RADIUS_M,
                "must be a distance in m above 0 and at most 10",
            ),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= high) {
                return Err(bad(key, v, why));
            }
        }
        pos("limits.manipulability", l.manipulability)?;
        for (k, r) in [("limits.theta4", l.theta4), ("limits.theta5", l.theta5)] {
            let within = |v: f64| v.is_finite() && v.abs() <= MAX_JOINT_RAD;
            if !(within(r[0]) && within(r[1]) && r[0] < r[1]) {
                return Err(bad(
                    k,
                    r,
                    "must be [low, high] in rad with low < high, both within ±2π",
                ));
            }
        }
        let w = &self.weights;
        let weight_ok = |v: f64| v.is_finite() && v >= 0.0;
        if let Some(i) = w.pose.iter().position(|v| !weight_ok(*v)) {
            return Err(bad(
                format!("weights.pose[{i}]"),
                w.pose[i],
                "must be a finite number, 0 or more (pose weights: position x, y, z, then \
                 quaternion w, x, y, z)",
            ));
        }
        if !weight_ok(w.joint_speed) {
            return Err(bad(
                "weights.joint_speed",
                w.joint_speed,
                "must be a finite number, 0 or more",
            ));
        }
        if !(w.input.is_finite() && w.input > 0.0) {
            return Err(bad(
                "weights.input",
                w.input,
                "must be a finite number above 0 (it makes every QP strictly convex)",
            ));
        }
        for (i, p) in self.planes.iter().enumerate() {
            let key = |field: &str| format!("planes[{i}] ({}).{field}", p.name);
            let n = (p.normal.iter().map(|v| v * v).sum::<f64>()).sqrt();
            if !(n.is_finite() && n > 1e-9) {
                return Err(bad(
                    key("normal"),
                    p.normal,
                    "must be a non-zero vector of three finite numbers",
                ));
            }
            if !p.offset.is_finite() {
                return Err(bad(key("offset"), p.offset, "must be a finite number (m)"));
            }
        }
        for (i, e) in self.ellipsoids.iter().enumerate() {
            let key = |field: &str| format!("ellipsoids[{i}] ({}).{field}", e.name);
            if !e.center.iter().all(|v| v.is_finite()) {
                return Err(bad(
                    key("center"),
                    e.center,
                    "must be three finite numbers (m, base frame)",
                ));
            }
            let m = &e.m;
            if !m.iter().flatten().all(|v| v.is_finite()) {
                return Err(bad(key("m"), e.m, "every entry must be a finite number"));
            }
            let sym = (0..3)
                .all(|r| (0..3).all(|c| (m[r][c] - m[c][r]).abs() <= 1e-9 * (1.0 + m[r][c].abs())));
            if !sym {
                return Err(bad(key("m"), e.m, "must be symmetric (m[r][c] = m[c][r])"));
            }
            // Sylvester's criterion.
            let d1 = m[0][0];
            let d2 = m[0][0] * m[1][1] - m[0][1] * m[1][0];
            let d3 = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
            if !(d1 > 0.0 && d2 > 0.0 && d3 > 0.0) {
                return Err(bad(
                    key("m"),
                    e.m,
                    "must be positive definite (all leading minors above 0), as an \
                     ellipsoid's shape is",
                ));
            }
        }
        for (list, points) in [
            ("type1_points", &self.type1_points),
            ("type2_points", &self.type2_points),
        ] {
            for (i, t) in points.iter().enumerate() {
                if !(1..=6).contains(&t.frame) {
                    return Err(bad(
                        format!("{list}[{i}].frame"),
                        t.frame,
                        "must be a DH frame 1..=6",
                    ));
                }
                if !(t.radius.is_finite() && t.radius >= 0.0) {
                    return Err(bad(format!("{list}[{i}].radius"), t.radius, "must be ≥ 0"));
                }
                if !t.offset.iter().all(|v| v.is_finite()) {
                    return Err(bad(
                        format!("{list}[{i}].offset"),
                        t.offset,
                        "must be finite",
                    ));
                }
            }
        }
        let sv = &self.solver;
        pos("solver.slack_l1", sv.slack_l1)?;
        pos("solver.slack_l2", sv.slack_l2)?;
        pos("solver.sqp_tolerance", sv.sqp_tolerance)?;
        if sv.qp_max_iterations == 0 {
            return Err(bad(
                "solver.qp_max_iterations",
                sv.qp_max_iterations,
                "must be at least 1",
            ));
        }
        // The message names the core's storage limit, which this keeps in step with it.
        const _: () = assert!(teleop_core::mpc::MAX_INTERVAL_CHECKS == 4);
        if sv.interval_checks > teleop_core::mpc::MAX_INTERVAL_CHECKS {
            return Err(bad(
                "solver.interval_checks",
                sv.interval_checks,
                "must be 0..=4",
            ));
        }
        let m = &self.mapping;
        if !(m.scale.is_finite() && (MIN_SCALE..=MAX_SCALE).contains(&m.scale)) {
            return Err(bad(
                "mapping.scale",
                m.scale,
                "must be a number from 0.1 to 10 (the robot's reach over the operator's arm)",
            ));
        }
        for (key, q) in [
            ("mapping.rotation", m.rotation),
            ("mapping.tool_orientation", m.tool_orientation),
        ] {
            let qn = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (qn - 1.0).abs().is_nan() || (qn - 1.0).abs() > 1e-6 {
                return Err(bad(key, q, "must be a unit quaternion (w, x, y, z)"));
            }
        }
        for (key, v) in [
            ("mapping.shoulder", m.shoulder),
            ("mapping.offset", m.offset),
        ] {
            if !v
                .iter()
                .all(|c| c.is_finite() && c.abs() <= MAX_PLACEMENT_M)
            {
                return Err(bad(
                    key,
                    v,
                    "must be x, y, z in metres, each within 3 m of the robot's base",
                ));
            }
        }
        let e = &self.engage;
        for (key, v, low, high, why) in [
            (
                "engage.time",
                e.time,
                0.05,
                60.0,
                "must be a time in seconds from 0.05 to 60 (the blend from the tool to the hand)",
            ),
            (
                "engage.speed",
                e.speed,
                1e-3,
                0.5,
                "must be a speed in m/s from 0.001 to 0.5",
            ),
            (
                "engage.turn_rate",
                e.turn_rate,
                1e-3,
                3.0,
                "must be a turn rate in rad/s from 0.001 to 3",
            ),
        ] {
            if !(v.is_finite() && (low..=high).contains(&v)) {
                return Err(bad(key, v, why));
            }
        }
        let wd = &self.watchdog;
        for (key, v) in [
            ("watchdog.tracker_timeout", wd.tracker_timeout),
            ("watchdog.robot_stale", wd.robot_stale),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= MAX_WATCHDOG_S) {
                return Err(bad(
                    key,
                    v,
                    "must be a positive number of seconds, at most 10 (a longer wait is no watchdog)",
                ));
            }
        }
        // speedj's time is sent with 4 decimals: it must exceed Ts after that rounding.
        if !(wd.speedj_hold.is_finite() && wd.speedj_hold >= c.ts + SCRIPT_TIME_STEP_S) {
            return Err(bad(
                "watchdog.speedj_hold",
                wd.speedj_hold,
                "must exceed control.ts by 1 ms at least, so the arm does not stop between commands",
            ));
        }
        if wd.speedj_hold > c.ts + MAX_HOLD_PAST_TS {
            return Err(bad(
                "watchdog.speedj_hold",
                wd.speedj_hold,
                "must be at most control.ts + 0.05 s: it is how long the arm runs on after the host falls silent",
            ));
        }
        // speedj and stopj send the acceleration with 4 decimals: 0.0000 would be no bound.
        if l.accel < MIN_SCRIPT_ACCEL {
            return Err(bad(
                "limits.accel",
                l.accel,
                "must be at least 0.001 rad/s² (the command carries 4 decimals)",
            ));
        }
        Ok(())
    }
}

/// The config form of the core's built-in test points (one definition of the case study).
fn paper_points(points: &[teleop_core::test_points::TestPoint]) -> Vec<TestPoint> {
    points
        .iter()
        .map(|p| TestPoint {
            frame: p.frame,
            offset: [p.offset[0], p.offset[1], p.offset[2]],
            radius: p.radius,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_file_parses_to_the_defaults() {
        let text = include_str!("../../../config/teleop.example.toml");
        assert_eq!(LiveConfig::from_toml(text).unwrap(), LiveConfig::default());
    }

    #[test]
    fn empty_file_gives_the_paper_defaults() {
        let c = LiveConfig::from_toml("").unwrap();
        assert_eq!(c.control.ts, 0.1);
        assert_eq!(c.control.horizon, 10);
        assert_eq!(c.limits.accel, 5.0);
        assert_eq!(c.ellipsoids[0].m[0][0], 5.35);
    }

    #[test]
    fn errors_name_the_key() {
        let e = LiveConfig::from_toml("[control]\nts = -1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("control.ts"), "{e}");
        let e = LiveConfig::from_toml("[control]\ntss = 0.1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("tss"), "{e}");
        let e = LiveConfig::from_toml(
            "[[ellipsoids]]\nname='x'\ncenter=[0,0,0]\nm=[[1,0,0],[0,-1,0],[0,0,1]]",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("positive definite"), "{e}");
        let e = LiveConfig::from_toml("[watchdog]\nspeedj_hold = 0.05")
            .unwrap_err()
            .to_string();
        assert!(e.contains("speedj_hold"), "{e}");
    }

    /// Values that pass as positive numbers but break the loop: a watchdog wait that
    /// overflows a Duration (a panic at start) or waits for ever, an acceleration or a
    /// speedj time that the command's 4 decimals round to nothing.
    #[test]
    fn values_the_command_or_the_watchdog_cannot_carry_are_refused() {
        for (toml, key) in [
            ("[watchdog]\nrobot_stale = 1e300", "watchdog.robot_stale"),
            (
                "[watchdog]\ntracker_timeout = 11",
                "watchdog.tracker_timeout",
            ),
            ("[limits]\naccel = 1e-5", "limits.accel"),
            ("[watchdog]\nspeedj_hold = 0.10004", "watchdog.speedj_hold"),
            ("[watchdog]\nspeedj_hold = 1e9", "watchdog.speedj_hold"),
            ("[control]\nts = 1e-9", "control.ts"),
            ("[mapping]\nscale = 1e308", "mapping.scale"),
            ("[mapping]\nshoulder = [1e9, 0.0, 0.3]", "mapping.shoulder"),
            ("[mapping]\noffset = [0.0, -4.0, 0.0]", "mapping.offset"),
            ("[limits]\naccel = 1e308", "limits.accel"),
            ("[limits]\nspeed = 7.0", "limits.speed"),
            (
                "[limits]\nreference_radius = 1e9",
                "limits.reference_radius",
            ),
            ("[limits]\ntheta5 = [-1e9, 2.0]", "limits.theta5"),
        ] {
            let e = LiveConfig::from_toml(toml).unwrap_err().to_string();
            assert!(e.contains(key), "{toml}: {e}");
        }
        assert!(LiveConfig::from_toml("[watchdog]\nrobot_stale = 10").is_ok());
        assert!(LiveConfig::from_toml("[watchdog]\nspeedj_hold = 0.101").is_ok());
    }

    #[test]
    fn mapping_modes_and_engage_settings_are_checked_with_the_key_named() {
        let c = LiveConfig::from_toml("[mapping]\nmode = \"relative\"").unwrap();
        assert_eq!(c.mapping.mode, MappingModeName::Relative);
        let e = LiveConfig::from_toml("[mapping]\nmode = \"clutch\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("mode") && e.contains("relative"), "{e}");
        for (toml, key) in [
            ("[engage]\ntime = 0", "engage.time"),
            ("[engage]\nspeed = -0.1", "engage.speed"),
            ("[engage]\nturn_rate = nan", "engage.turn_rate"),
            ("[mapping]\nscale = -1.5", "mapping.scale"),
        ] {
            let e = LiveConfig::from_toml(toml).unwrap_err().to_string();
            assert!(e.contains(key), "{toml}: {e}");
        }
        let e = LiveConfig::from_toml("[engage]\nspeeed = 0.1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("speeed"), "{e}");
    }
}
