//! The primary (30001) and secondary (30002) client interfaces: messages framed as an
//! int32 total length and a uint8 type. This client reads two of them:
//!
//! - type 20 (robot message) with robot-message type 3, the **version message**, sent once
//!   on connection: timestamp u64, source i8, 3, project name (i8 length + bytes), major
//!   u8, minor u8, bug-fix i32, build i32, build date (rest);
//! - type 16 (**robot state**), a sequence of sub-packages (int32 length, uint8 type), of
//!   which it reads 0, robot mode data (timestamp u64; booleans real robot connected,
//!   enabled, powered on, emergency stopped, protective stopped, program running, program
//!   paused; robot mode u8; from CB3 control mode u8 and speed fractions f64; 29 bytes on
//!   CB2 1.8, 38 on CB3 3.0–3.1, 46 on 3.2+, 47 on e-Series), and 1, joint data (per joint:
//!   q actual, q target, qd actual f64; current, voltage, motor and micro temperature f32;
//!   joint mode u8 — 251 bytes). Other sub-packages are skipped by their length.

use super::wire::{finite, Reader, Writer};
use super::{ControllerVersion, Generation, RobotMode, SafetyMode, WireError};
use teleop_core::types::Joints;

/// Largest message accepted.
pub const MAX_MESSAGE: usize = 65536;

/// Message type of a robot state message.
pub const MSG_ROBOT_STATE: u8 = 16;
/// Message type of a robot message (version, text, errors).
pub const MSG_ROBOT_MESSAGE: u8 = 20;
/// Robot-message type of the version message.
pub const ROBOT_MESSAGE_VERSION: u8 = 3;
/// Robot-message type of a runtime exception report (a script error).
pub const ROBOT_MESSAGE_RUNTIME_EXCEPTION: u8 = 10;

/// The robot mode data sub-package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotModeData {
    /// Controller timestamp (µs on CB3/e-Series).
    pub timestamp: u64,
    /// A real arm (not a simulator) is connected.
    pub real_robot_connected: bool,
    /// The real arm is enabled.
    pub real_robot_enabled: bool,
    /// The arm is powered.
    pub power_on: bool,
    /// An emergency stop is active.
    pub emergency_stopped: bool,
    /// A protective (CB2: security) stop is active.
    pub protective_stopped: bool,
    /// A program is running.
    pub program_running: bool,
    /// The program is paused.
    pub program_paused: bool,
    /// Robot mode.
    pub robot_mode: RobotMode,
}

impl RobotModeData {
    /// Safety mode implied by the stop flags (the primary interface's view).
    pub fn safety_mode(&self) -> SafetyMode {
        if self.emergency_stopped {
            SafetyMode::RobotEmergencyStop
        } else if self.protective_stopped {
            SafetyMode::ProtectiveStop
        } else {
            SafetyMode::Normal
        }
    }
}

/// One joint of the joint data sub-package.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointData {
    /// Actual joint angles (rad).
    pub q_actual: Joints,
    /// Target joint angles (rad).
    pub q_target: Joints,
    /// Actual joint speeds (rad/s).
    pub qd_actual: Joints,
}

/// A parsed primary/secondary message.
#[derive(Debug, Clone, PartialEq)]
pub enum PrimaryMessage {
    /// The version message.
    Version {
        /// Controller version.
        version: ControllerVersion,
        /// Project name ("URControl").
        project: String,
    },
    /// A robot state message (the sub-packages this client reads, if present).
    RobotState {
        /// Robot mode data.
        mode: Option<RobotModeData>,
        /// Joint data.
        joints: Option<JointData>,
    },
    /// A runtime exception or other robot message with text (e.g. a script error).
    Text {
        /// Robot-message type.
        kind: u8,
        /// The text.
        text: String,
    },
    /// Any other message type (skipped).
    Other(u8),
}

/// Splits one message off the front of `buf` (see `realtime::split_packet`).
pub fn split_message(buf: &[u8]) -> Result<Option<super::Split<'_>>, WireError> {
    if buf.len() < 5 {
        return Ok(None);
    }
    let len = i32::from_be_bytes([buf[0], buf[1], buf[2], buf[3]]);
    if len < 5 || len as usize > MAX_MESSAGE {
        return Err(WireError::InvalidLength(len as i64));
    }
    if buf.len() < len as usize {
        return Ok(None);
    }
    Ok(Some(buf.split_at(len as usize)))
}

/// Parses one complete message. `generation` selects the robot-mode numbering; `None`
/// infers it from the robot mode sub-package's length.
pub fn parse(msg: &[u8], generation: Option<Generation>) -> Result<PrimaryMessage, WireError> {
    let mut r = Reader::new(msg);
    let len = r.i32()?;
    if len < 5 || len as usize != msg.len() {
        return Err(WireError::InvalidLength(len as i64));
    }
    match r.u8()? {
        MSG_ROBOT_STATE => parse_state(&mut r, generation),
        MSG_ROBOT_MESSAGE => parse_robot_message(&mut r),
        t => Ok(PrimaryMessage::Other(t)),
    }
}

fn parse_robot_message(r: &mut Reader) -> Result<PrimaryMessage, WireError> {
    let _timestamp = r.u64()?;
    let _source = r.u8()?;
    let kind = r.u8()?;
    if kind == ROBOT_MESSAGE_VERSION {
        let n = r.u8()? as i8;
        if n < 0 {
            return Err(WireError::Malformed {
                field: "project_name_size",
                detail: format!("{n}").into(),
            });
        }
        let project = String::from_utf8_lossy(r.take(n as usize)?).into_owned();
        let major = r.u8()? as u32;
        let minor = r.u8()? as u32;
        let count = |v: i32, field: &'static str| {
            u32::try_from(v).map_err(|_| WireError::Malformed {
                field,
                detail: format!("{v}").into(),
            })
        };
        let bugfix = count(r.i32()?, "version bugfix")?;
        let build = count(r.i32()?, "version build")?;
        let _date = r.rest();
        return Ok(PrimaryMessage::Version {
            version: ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            },
            project,
        });
    }
    Ok(PrimaryMessage::Text {
        kind,
        text: String::from_utf8_lossy(r.rest()).into_owned(),
    })
}

fn parse_state(
    r: &mut Reader,
    generation: Option<Generation>,
) -> Result<PrimaryMessage, WireError> {
    let mut mode = None;
    let mut joints = None;
    while r.remaining() > 0 {
        let len = r.i32()?;
        if len < 5 || len as usize - 4 > r.remaining() {
            return Err(WireError::InvalidLength(len as i64));
        }
        let body = r.take(len as usize - 4)?;
        let mut s = Reader::new(body);
        let kind = s.u8()?;
        match kind {
            0 => {
                let generation = match generation {
                    Some(g) => g,
                    None => match len {
                        29 => Generation::Cb2,
                        47.. => Generation::ESeries,
                        _ => Generation::Cb3,
                    },
                };
                let timestamp = s.u64()?;
                let flags: [bool; 7] = [
                    s.bool()?,
                    s.bool()?,
                    s.bool()?,
                    s.bool()?,
                    s.bool()?,
                    s.bool()?,
                    s.bool()?,
                ];
                let robot_mode = RobotMode::from_code(s.u8()? as i32, generation);
                mode = Some(RobotModeData {
                    timestamp,
                    real_robot_connected: flags[0],
                    real_robot_enabled: flags[1],
                    power_on: flags[2],
                    emergency_stopped: flags[3],
                    protective_stopped: flags[4],
                    program_running: flags[5],
                    program_paused: flags[6],
                    robot_mode,
                });
            }
            1 => {
                let mut j = JointData::default();
                for i in 0..6 {
                    j.q_actual[i] = s.f64()?;
                    j.q_target[i] = s.f64()?;
                    j.qd_actual[i] = s.f64()?;
                    s.skip(4 * 4 + 1)?;
                }
                finite(&j.q_actual, "joint_data.q_actual")?;
                finite(&j.qd_actual, "joint_data.qd_actual")?;
                joints = Some(j);
            }
            _ => {}
        }
    }
    Ok(PrimaryMessage::RobotState { mode, joints })
}

/// Encodes the version message (emulator side).
pub fn encode_version(version: ControllerVersion, timestamp_us: u64) -> Vec<u8> {
    let mut w = Writer::default();
    w.u8(MSG_ROBOT_MESSAGE);
    w.u64(timestamp_us);
    w.u8(254); // source: -2, the controller
    w.u8(ROBOT_MESSAGE_VERSION);
    let name = b"URControl";
    w.u8(name.len() as u8);
    w.bytes(name);
    w.u8(version.major as u8);
    w.u8(version.minor as u8);
    w.i32(version.bugfix as i32);
    w.i32(version.build as i32);
    w.bytes(b"01-01-2020, 00:00:00");
    frame(w.buf)
}

/// Encodes a runtime-exception robot message carrying `text` (emulator side).
pub fn encode_runtime_exception(text: &str, timestamp_us: u64) -> Vec<u8> {
    let mut w = Writer::default();
    w.u8(MSG_ROBOT_MESSAGE);
    w.u64(timestamp_us);
    w.u8(254);
    w.u8(ROBOT_MESSAGE_RUNTIME_EXCEPTION);
    w.bytes(text.as_bytes());
    frame(w.buf)
}

/// Encodes a robot state message with robot mode data and joint data in the layout of
/// `version` (emulator side).
pub fn encode_state(
    version: ControllerVersion,
    mode: &RobotModeData,
    joints: &JointData,
) -> Result<Vec<u8>, WireError> {
    let generation = version.generation()?;
    let mut w = Writer::default();
    w.u8(MSG_ROBOT_STATE);
    // Robot mode data.
    let mut m = Writer::default();
    m.u8(0);
    m.u64(mode.timestamp);
    for b in [
        mode.real_robot_connected,
        mode.real_robot_enabled,
        mode.power_on,
        mode.emergency_stopped,
        mode.protective_stopped,
        mode.program_running,
        mode.program_paused,
    ] {
        m.bool(b);
    }
    m.u8(mode.robot_mode.code(generation) as u8);
    match generation {
        Generation::Cb2 => m.f64(1.0),
        _ => {
            m.u8(0); // control mode: position
            m.f64(1.0); // target speed fraction
            m.f64(1.0); // speed scaling
            if version.major > 3 || version.minor >= 2 {
                m.f64(1.0); // target speed fraction limit
            }
            if generation == Generation::ESeries {
                m.u8(0); // reserved
            }
        }
    }
    sub(&mut w, m.buf);
    // Joint data.
    let mut j = Writer::default();
    j.u8(1);
    for i in 0..6 {
        j.f64(joints.q_actual[i]);
        j.f64(joints.q_target[i]);
        j.f64(joints.qd_actual[i]);
        j.f32(0.0); // current
        j.f32(48.0); // voltage
        j.f32(30.0); // motor temperature
        j.f32(0.0); // deprecated
        j.u8(253); // joint mode: running
    }
    sub(&mut w, j.buf);
    Ok(frame(w.buf))
}

fn sub(w: &mut Writer, body: Vec<u8>) {
    w.i32(body.len() as i32 + 4);
    w.bytes(&body);
}

fn frame(body: Vec<u8>) -> Vec<u8> {
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&(body.len() as i32 + 4).to_be_bytes());
    out.extend_from_slice(&body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn mode() -> RobotModeData {
        RobotModeData {
            timestamp: 123,
            real_robot_connected: true,
            real_robot_enabled: true,
            power_on: true,
            emergency_stopped: false,
            protective_stopped: true,
            program_running: false,
            program_paused: false,
            robot_mode: RobotMode::Running,
        }
    }

    fn joints() -> JointData {
        JointData {
            q_actual: Joints::from_row_slice(&[0.0, -1.0, 1.0, -1.5, -1.5, 0.0]),
            q_target: Joints::repeat(0.1),
            qd_actual: Joints::repeat(0.2),
        }
    }

    #[test]
    fn version_message_round_trip() {
        let v = ControllerVersion {
            major: 3,
            minor: 2,
            bugfix: 19,
            build: 1234,
        };
        let m = encode_version(v, 5);
        match parse(&m, None).unwrap() {
            PrimaryMessage::Version { version, project } => {
                assert_eq!(version, v);
                assert_eq!(project, "URControl");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn robot_state_round_trip_and_sub_package_lengths() {
        for (maj, min, mode_len) in [(1, 8, 29), (3, 1, 38), (3, 2, 46), (5, 9, 47)] {
            let v = ControllerVersion::new(maj, min);
            let m = encode_state(v, &mode(), &joints()).unwrap();
            let first = i32::from_be_bytes(m[5..9].try_into().unwrap());
            assert_eq!(first, mode_len, "{v}");
            let joint_len = i32::from_be_bytes(
                m[5 + mode_len as usize..9 + mode_len as usize]
                    .try_into()
                    .unwrap(),
            );
            assert_eq!(joint_len, 251);
            // Inferring the generation from the length gives the same answer.
            for g in [Some(v.generation().unwrap()), None] {
                match parse(&m, g).unwrap() {
                    PrimaryMessage::RobotState {
                        mode: Some(md),
                        joints: Some(j),
                    } => {
                        assert_eq!(md, mode());
                        assert_eq!(md.safety_mode(), SafetyMode::ProtectiveStop);
                        assert_eq!(j, joints());
                    }
                    other => panic!("{other:?}"),
                }
            }
        }
    }

    proptest! {
        #[test]
        fn never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = parse(&bytes, None);
            let _ = parse(&bytes, Some(Generation::Cb2));
            let _ = split_message(&bytes);
        }

        #[test]
        fn corrupted_truncated_oversized(cut in 0usize..400, flip in 0usize..400, val in any::<u8>(), extra in 1usize..32) {
            let good = encode_state(ControllerVersion::new(3, 2), &mode(), &joints()).unwrap();
            let cut = cut % good.len();
            prop_assert!(parse(&good[..cut], None).is_err());
            let mut bad = good.clone();
            let i = flip % bad.len();
            bad[i] = val;
            let _ = parse(&bad, None);
            let mut big = good.clone();
            big.extend(std::iter::repeat_n(7u8, extra));
            prop_assert!(parse(&big, None).is_err());
        }
    }
}
