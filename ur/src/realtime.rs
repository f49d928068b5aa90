//! The real-time client interface (port 30003): one fixed-layout packet per controller
//! cycle (125 Hz on CB2/CB3, 500 Hz on e-Series). An int32 total length, then doubles.
//!
//! Layouts, in doubles after the length field (index: field):
//! 0 time · 1–6 q target · 7–12 qd target · 13–18 qdd target · 19–24 I target ·
//! 25–30 M target · 31–36 q actual · 37–42 qd actual · 43–48 I actual, then
//! - CB2 1.8 (812 bytes): 49–51 tool accelerometer, 52–66 unused, 67–72 TCP force,
//!   73–78 tool vector, 79–84 TCP speed, 85 digital inputs, 86–91 motor temperatures,
//!   92 controller timer, 93 test value, 94 robot mode, 95–100 joint modes.
//! - CB3/e-Series: 49–54 I control, 55–60 tool vector actual, 61–66 TCP speed actual,
//!   67–72 TCP force, 73–78 tool vector target, 79–84 TCP speed target, 85 digital inputs,
//!   86–91 motor temperatures, 92 controller timer, 93 test value, 94 robot mode,
//!   95–100 joint modes, 101 safety mode, 102–107 reserved, 108–110 tool accelerometer,
//!   111–116 reserved, 117 speed scaling, 118 linear momentum norm, 119–120 reserved,
//!   121 V main, 122 V robot, 123 I robot, 124–129 joint voltages — 1044 bytes (3.0–3.1);
//!   130 digital outputs, 131 program state — 1060 bytes (3.2–3.4); 132–134 elbow position,
//!   135–137 elbow velocity — 1108 bytes (3.5+, 5.0–5.8); 138 safety status — 1116 bytes
//!   (5.9); later versions append fields, which are ignored.

use super::wire::{finite, Reader, Writer};
use super::{ArmState, ControllerVersion, Generation, RobotMode, SafetyMode, WireError};
use teleop_core::types::Joints;

/// Largest packet accepted (anything longer is a framing error, not a newer layout).
pub const MAX_PACKET: usize = 4096;

/// Index (in doubles after the length) of the fields this client reads.
mod idx {
    pub const TIME: usize = 0;
    pub const Q_TARGET: usize = 1;
    pub const QD_TARGET: usize = 7;
    pub const Q_ACTUAL: usize = 31;
    pub const QD_ACTUAL: usize = 37;
    pub const ROBOT_MODE: usize = 94;
    pub const JOINT_MODES: usize = 95;
    pub const SAFETY_MODE: usize = 101;
    pub const SPEED_SCALING: usize = 117;
    pub const V_MAIN: usize = 121;
    pub const V_ROBOT: usize = 122;
    pub const PROGRAM_STATE: usize = 131;
}

/// The packet length a controller of `version` sends: exact, or a minimum for layouts that
/// later versions extend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExpectedLength {
    /// Exactly this many bytes.
    Exact(usize),
    /// At least this many bytes (newer minor versions append fields).
    AtLeast(usize),
}

impl ExpectedLength {
    fn accepts(&self, n: usize) -> bool {
        match *self {
            ExpectedLength::Exact(e) => n == e,
            ExpectedLength::AtLeast(e) => n >= e && n <= MAX_PACKET,
        }
    }
    /// The length the emulator sends.
    pub fn nominal(&self) -> usize {
        match *self {
            ExpectedLength::Exact(e) | ExpectedLength::AtLeast(e) => e,
        }
    }
}

/// The real-time packet length of `version`.
pub fn expected_length(version: ControllerVersion) -> Result<ExpectedLength, WireError> {
    use ExpectedLength::*;
    Ok(match (version.generation()?, version.minor) {
        (Generation::Cb2, m) if m >= 8 => Exact(812),
        (Generation::Cb2, _) => return Err(WireError::UnsupportedVersion(version)),
        (Generation::Cb3, 0..=1) => Exact(1044),
        (Generation::Cb3, 2..=4) => Exact(1060),
        (Generation::Cb3, _) => AtLeast(1108),
        (Generation::ESeries, 0..=8) => AtLeast(1108),
        (Generation::ESeries, _) => AtLeast(1116),
    })
}

/// What a real-time packet reports (the fields the controller loop uses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealtimeSample {
    /// Controller time (s), joint state, modes.
    pub state: ArmState,
    /// Target joint angles (rad).
    pub q_target: Joints,
    /// Target joint speeds (rad/s).
    pub qd_target: Joints,
    /// Speed scaling (0–1); 1 on CB2, which does not report it.
    pub speed_scaling: f64,
}

/// Splits one packet off the front of `buf`: `Ok(Some((packet, rest)))`, `Ok(None)` if
/// more bytes are needed, or an error when the declared length is impossible.
pub fn split_packet(buf: &[u8]) -> Result<Option<super::Split<'_>>, WireError> {
    if buf.len() < 4 {
        return Ok(None);
    }
    let len = i32::from_be_bytes([buf[0], buf[1], buf[2], buf[3]]);
    if len < 4 || len as usize > MAX_PACKET {
        return Err(WireError::InvalidLength(len as i64));
    }
    let len = len as usize;
    if buf.len() < len {
        return Ok(None);
    }
    Ok(Some(buf.split_at(len)))
}

/// Parses one complete real-time packet (length field included) sent by `version`.
pub fn parse(packet: &[u8], version: ControllerVersion) -> Result<RealtimeSample, WireError> {
    let expected = expected_length(version)?;
    let mut r = Reader::new(packet);
    let declared = r.i32()?;
    if declared < 4 || declared as usize > MAX_PACKET {
        return Err(WireError::InvalidLength(declared as i64));
    }
    let declared = declared as usize;
    if declared != packet.len() {
        return Err(WireError::Truncated {
            needed: declared,
            have: packet.len(),
        });
    }
    // Every packet is its length field and whole doubles.
    if !expected.accepts(declared) || (declared - 4) % 8 != 0 {
        return Err(WireError::UnexpectedLength {
            got: declared,
            expected: format!("{expected:?}"),
            version,
        });
    }
    let n = (declared - 4) / 8;
    let mut d = vec![0.0f64; n];
    for v in d.iter_mut() {
        *v = r.f64()?;
    }
    let j = |i: usize| Joints::from_row_slice(&d[i..i + 6]);
    let generation = version.generation()?;
    let q = j(idx::Q_ACTUAL);
    let qd = j(idx::QD_ACTUAL);
    finite(&q, "q_actual")?;
    finite(&qd, "qd_actual")?;
    let (q_target, qd_target) = (j(idx::Q_TARGET), j(idx::QD_TARGET));
    finite(&q_target, "q_target")?;
    finite(&qd_target, "qd_target")?;
    let time = d[idx::TIME];
    if !time.is_finite() {
        return Err(WireError::Malformed {
            field: "time",
            detail: format!("{time}").into(),
        });
    }
    let mode_code = code(d[idx::ROBOT_MODE], "robot_mode")?;
    let robot_mode = RobotMode::from_code(mode_code, generation);
    let (safety_mode, speed_scaling) = match generation {
        Generation::Cb2 => (cb2_safety(robot_mode), 1.0),
        _ => (
            SafetyMode::from_code(code(d[idx::SAFETY_MODE], "safety_mode")?),
            d[idx::SPEED_SCALING],
        ),
    };
    if !(0.0..=1.0).contains(&speed_scaling) {
        return Err(WireError::Malformed {
            field: "speed_scaling",
            detail: format!("{speed_scaling} is not a fraction").into(),
        });
    }
    Ok(RealtimeSample {
        state: ArmState {
            time,
            theta: q,
            theta_dot: qd,
            robot_mode,
            safety_mode,
        },
        q_target,
        qd_target,
        speed_scaling,
    })
}

/// CB2 has no safety mode on this port: derive it from the robot mode.
pub(crate) fn cb2_safety(mode: RobotMode) -> SafetyMode {
    match mode {
        RobotMode::SecurityStopped => SafetyMode::ProtectiveStop,
        RobotMode::EmergencyStopped => SafetyMode::RobotEmergencyStop,
        RobotMode::FatalError => SafetyMode::Fault,
        _ => SafetyMode::Normal,
    }
}

fn code(v: f64, field: &'static str) -> Result<i32, WireError> {
    if v.is_finite() && v.fract() == 0.0 && v.abs() < 1e6 {
        Ok(v as i32)
    } else {
        Err(WireError::Malformed {
            field,
            detail: format!("{v} is not a mode number").into(),
        })
    }
}

/// Encodes a packet as a controller of `version` sends it (the emulator's side). Fields
/// this crate does not model are filled with plausible constants (48 V supplies, joint
/// mode 253 = running, speed scaling 1).
pub fn encode(
    sample: &RealtimeSample,
    program_running: bool,
    version: ControllerVersion,
) -> Result<Vec<u8>, WireError> {
    let len = expected_length(version)?.nominal();
    let generation = version.generation()?;
    let n = (len - 4) / 8;
    let mut d = vec![0.0f64; n];
    let s = &sample.state;
    let mut put = |i: usize, j: &Joints| d[i..i + 6].copy_from_slice(j.as_slice());
    put(idx::Q_TARGET, &sample.q_target);
    put(idx::QD_TARGET, &sample.qd_target);
    put(idx::Q_ACTUAL, &s.theta);
    put(idx::QD_ACTUAL, &s.theta_dot);
    put(idx::JOINT_MODES, &Joints::repeat(253.0));
    d[idx::TIME] = s.time;
    d[idx::ROBOT_MODE] = s.robot_mode.code(generation) as f64;
    for t in &mut d[86..92] {
        *t = 30.0;
    }
    if generation != Generation::Cb2 {
        d[idx::SAFETY_MODE] = s.safety_mode.code() as f64;
        d[idx::SPEED_SCALING] = sample.speed_scaling;
        d[idx::V_MAIN] = 48.0;
        d[idx::V_ROBOT] = 48.0;
        for v in &mut d[124..130] {
            *v = 48.0;
        }
        if n > idx::PROGRAM_STATE {
            d[idx::PROGRAM_STATE] = if program_running { 2.0 } else { 1.0 };
        }
        if n > 138 {
            // Safety status (5.9+): same numbering as the safety mode for these states.
            d[138] = s.safety_mode.code() as f64;
        }
    }
    let mut w = Writer::default();
    w.i32(len as i32);
    for v in d {
        w.f64(v);
    }
    Ok(w.buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> RealtimeSample {
        RealtimeSample {
            state: ArmState {
                time: 12.5,
                theta: Joints::from_row_slice(&[0.1, -1.2, 1.3, -1.6, -1.5, 0.2]),
                theta_dot: Joints::from_row_slice(&[0.01, 0.02, -0.03, 0.04, 0.05, -0.06]),
                robot_mode: RobotMode::Running,
                safety_mode: SafetyMode::Normal,
            },
            q_target: Joints::repeat(0.5),
            qd_target: Joints::repeat(-0.5),
            speed_scaling: 1.0,
        }
    }

    const VERSIONS: [(u32, u32, usize); 6] = [
        (1, 8, 812),
        (3, 0, 1044),
        (3, 2, 1060),
        (3, 5, 1108),
        (5, 4, 1108),
        (5, 9, 1116),
    ];

    #[test]
    fn round_trip_and_documented_lengths() {
        for (maj, min, len) in VERSIONS {
            let v = ControllerVersion::new(maj, min);
            let bytes = encode(&sample(), true, v).unwrap();
            assert_eq!(bytes.len(), len, "{v}");
            let back = parse(&bytes, v).unwrap();
            assert_eq!(back.state, sample().state, "{v}");
            assert_eq!(back.q_target, sample().q_target);
        }
    }

    #[test]
    fn q_actual_sits_at_the_documented_byte_offset() {
        // Byte offset of q actual = 4 + 31·8 = 252 on every generation.
        let bytes = encode(&sample(), false, ControllerVersion::new(3, 2)).unwrap();
        let q0 = f64::from_be_bytes(bytes[252..260].try_into().unwrap());
        assert_eq!(q0, 0.1);
        // Robot mode at 4 + 94·8 = 756 on CB2 (code 0 = running) and CB3 (7).
        let cb2 = encode(&sample(), false, ControllerVersion::new(1, 8)).unwrap();
        assert_eq!(f64::from_be_bytes(cb2[756..764].try_into().unwrap()), 0.0);
        assert_eq!(f64::from_be_bytes(bytes[756..764].try_into().unwrap()), 7.0);
    }

    #[test]
    fn wrong_length_for_the_version_is_rejected() {
        let bytes = encode(&sample(), false, ControllerVersion::new(3, 2)).unwrap();
        assert!(matches!(
            parse(&bytes, ControllerVersion::new(1, 8)),
            Err(WireError::UnexpectedLength { got: 1060, .. })
        ));
        // A newer e-Series packet with appended fields is accepted.
        let mut longer = encode(&sample(), false, ControllerVersion::new(5, 9)).unwrap();
        longer.extend_from_slice(&[0u8; 24]);
        let n = longer.len() as i32;
        longer[..4].copy_from_slice(&n.to_be_bytes());
        assert!(parse(&longer, ControllerVersion::new(5, 12)).is_ok());
    }

    #[test]
    fn split_packet_handles_partial_input() {
        let bytes = encode(&sample(), false, ControllerVersion::new(3, 2)).unwrap();
        assert_eq!(split_packet(&bytes[..100]).unwrap(), None);
        let mut two = bytes.clone();
        two.extend_from_slice(&bytes[..10]);
        let (p, rest) = split_packet(&two).unwrap().unwrap();
        assert_eq!(p.len(), 1060);
        assert_eq!(rest.len(), 10);
        assert!(split_packet(&[0xff, 0xff, 0xff, 0xff]).is_err());
    }

    proptest! {
        #[test]
        fn never_panics_on_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..1300),
                                           which in 0usize..6) {
            let (maj, min, _) = VERSIONS[which];
            let _ = parse(&bytes, ControllerVersion::new(maj, min));
            let _ = split_packet(&bytes);
        }

        #[test]
        fn truncated_corrupted_or_oversized_packets_give_errors_not_panics(
            which in 0usize..6, cut in 0usize..1200, flip in 0usize..1200, val in any::<u8>(),
            extra in 0usize..64) {
            let (maj, min, _) = VERSIONS[which];
            let v = ControllerVersion::new(maj, min);
            let good = encode(&sample(), true, v).unwrap();
            let cut = cut.min(good.len());
            prop_assert!(parse(&good[..cut], v).is_err() || cut == good.len());
            let mut bad = good.clone();
            let i = flip % bad.len();
            bad[i] = val;
            let _ = parse(&bad, v);
            let mut big = good.clone();
            big.extend(std::iter::repeat_n(0u8, extra));
            let r = parse(&big, v);
            if extra > 0 { prop_assert!(r.is_err()); }
        }
    }
}
