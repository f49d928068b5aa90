//! RTDE, the Real-Time Data Exchange (port 30004), protocol version 2.
//!
//! Framing: uint16 total size (header included), uint8 packet type, payload. Packet types
//! (ASCII): `V` request protocol version (client: u16 version; server: u8 accepted), `v` get
//! controller version (server: 4 × u32), `O` set up outputs (client: f64 frequency + CSV of
//! names; server: u8 recipe id + CSV of types, `NOT_FOUND` for unknown names), `I` set up
//! inputs, `S` start / `P` pause (server: u8 accepted), `U` data package (u8 recipe id +
//! values in recipe order), `M` text message. The same type byte carries different payloads
//! in the two directions, so there is one parser per direction.

use super::wire::{Reader, Writer};
use super::{ControllerVersion, WireError};

/// Header length (u16 size + u8 type).
pub const HEADER: usize = 3;
/// The protocol version this crate speaks.
pub const PROTOCOL_VERSION: u16 = 2;

/// Packet type bytes.
pub mod kind {
    /// Request protocol version.
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    /// Get controller version.
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    /// Text message.
    pub const TEXT_MESSAGE: u8 = b'M';
    /// Data package.
    pub const DATA_PACKAGE: u8 = b'U';
    /// Set up the output recipe.
    pub const SETUP_OUTPUTS: u8 = b'O';
    /// Set up an input recipe.
    pub const SETUP_INPUTS: u8 = b'I';
    /// Start streaming.
    pub const START: u8 = b'S';
    /// Pause streaming.
    pub const PAUSE: u8 = b'P';
}

/// Wire types of RTDE variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtdeType {
    /// u8 0/1.
    Bool,
    /// u8.
    Uint8,
    /// u32.
    Uint32,
    /// u64.
    Uint64,
    /// i32.
    Int32,
    /// f64.
    Double,
    /// 3 × f64.
    Vector3d,
    /// 6 × f64.
    Vector6d,
    /// 6 × i32.
    Vector6Int32,
    /// 6 × u32.
    Vector6Uint32,
}

impl RtdeType {
    /// The name RTDE uses on the wire.
    pub fn name(&self) -> &'static str {
        match self {
            RtdeType::Bool => "BOOL",
            RtdeType::Uint8 => "UINT8",
            RtdeType::Uint32 => "UINT32",
            RtdeType::Uint64 => "UINT64",
            RtdeType::Int32 => "INT32",
            RtdeType::Double => "DOUBLE",
            RtdeType::Vector3d => "VECTOR3D",
            RtdeType::Vector6d => "VECTOR6D",
            RtdeType::Vector6Int32 => "VECTOR6INT32",
            RtdeType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Parse a wire type name; `None` for `NOT_FOUND`, `IN_USE` or anything unknown.
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "BOOL" => RtdeType::Bool,
            "UINT8" => RtdeType::Uint8,
            "UINT32" => RtdeType::Uint32,
            "UINT64" => RtdeType::Uint64,
            "INT32" => RtdeType::Int32,
            "DOUBLE" => RtdeType::Double,
            "VECTOR3D" => RtdeType::Vector3d,
            "VECTOR6D" => RtdeType::Vector6d,
            "VECTOR6INT32" => RtdeType::Vector6Int32,
            "VECTOR6UINT32" => RtdeType::Vector6Uint32,
            _ => return None,
        })
    }

    /// Bytes on the wire.
    pub fn size(&self) -> usize {
        match self {
            RtdeType::Bool | RtdeType::Uint8 => 1,
            RtdeType::Uint32 | RtdeType::Int32 => 4,
            RtdeType::Uint64 | RtdeType::Double => 8,
            RtdeType::Vector3d => 24,
            RtdeType::Vector6d => 48,
            RtdeType::Vector6Int32 | RtdeType::Vector6Uint32 => 24,
        }
    }
}

/// A value of an RTDE variable (integers widened; vectors as f64 or i64).
#[derive(Debug, Clone, PartialEq)]
pub enum RtdeValue {
    /// An integer-like scalar (BOOL, UINT8, UINT32, UINT64, INT32).
    Int(i128),
    /// A DOUBLE.
    Double(f64),
    /// VECTOR3D / VECTOR6D.
    Vector(Vec<f64>),
    /// VECTOR6INT32 / VECTOR6UINT32.
    IntVector(Vec<i64>),
}

/// The output variables this crate knows (name, type, first major version serving it).
/// This is the emulator's catalogue and the client's check of what it asks for.
pub fn output_type(name: &str, version: ControllerVersion) -> Option<RtdeType> {
    use RtdeType::*;
    let eseries = version.major >= 5;
    let t = match name {
        "timestamp"
        | "actual_execution_time"
        | "speed_scaling"
        | "target_speed_fraction"
        | "actual_momentum"
        | "actual_main_voltage"
        | "actual_robot_voltage"
        | "actual_robot_current"
        | "standard_analog_input0"
        | "standard_analog_input1"
        | "standard_analog_output0"
        | "standard_analog_output1"
        | "io_current"
        | "tool_analog_input0"
        | "tool_analog_input1"
        | "tool_output_current"
        | "tool_temperature"
        | "euromap67_24V_voltage"
        | "euromap67_24V_current" => Double,
        "target_q"
        | "target_qd"
        | "target_qdd"
        | "target_current"
        | "target_moment"
        | "actual_q"
        | "actual_qd"
        | "actual_current"
        | "joint_control_output"
        | "actual_TCP_pose"
        | "actual_TCP_speed"
        | "actual_TCP_force"
        | "target_TCP_pose"
        | "target_TCP_speed"
        | "joint_temperatures"
        | "actual_joint_voltage" => Vector6d,
        "actual_tool_accelerometer" | "elbow_position" | "elbow_velocity" => Vector3d,
        "actual_digital_input_bits" | "actual_digital_output_bits" => Uint64,
        "robot_mode" | "safety_mode" | "tool_output_voltage" => Int32,
        "joint_mode" => Vector6Int32,
        "runtime_state"
        | "robot_status_bits"
        | "safety_status_bits"
        | "analog_io_types"
        | "tool_mode"
        | "tool_analog_input_types"
        | "euromap67_input_bits"
        | "euromap67_output_bits"
        | "output_bit_registers0_to_31"
        | "output_bit_registers32_to_63"
        | "input_bit_registers0_to_31"
        | "input_bit_registers32_to_63"
        | "script_control_line" => Uint32,
        "tcp_force_scalar" | "payload" if eseries => Double,
        "safety_status" if eseries => Int32,
        "actual_qdd" | "ft_raw_wrench" | "payload_inertia" | "actual_current_as_torque"
            if eseries =>
        {
            Vector6d
        }
        "payload_cog" if eseries => Vector3d,
        "tool_output_mode" | "tool_digital_output0_mode" | "tool_digital_output1_mode"
            if eseries =>
        {
            Uint8
        }
        "joint_position_deviation_ratio" | "collision_detection_ratio" if eseries => Double,
        _ => return register_type(name),
    };
    Some(t)
}

fn register_type(name: &str) -> Option<RtdeType> {
    let reg = |prefix: &str, max: u32| -> bool {
        name.strip_prefix(prefix)
            .and_then(|n| n.parse::<u32>().ok())
            .is_some_and(|n| n <= max)
    };
    if reg("output_int_register_", 47) || reg("input_int_register_", 47) {
        Some(RtdeType::Int32)
    } else if reg("output_double_register_", 47) || reg("input_double_register_", 47) {
        Some(RtdeType::Double)
    } else if reg("output_bit_register_", 127) || reg("input_bit_register_", 127) {
        Some(RtdeType::Bool)
    } else {
        None
    }
}

/// A packet sent by the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerPacket {
    /// Answer to a protocol version request.
    ProtocolVersionAccepted(bool),
    /// The controller's version.
    ControllerVersion(ControllerVersion),
    /// Answer to an output setup: recipe id and one type name per variable.
    OutputSetup {
        /// Recipe id (0 when a variable was not found).
        recipe: u8,
        /// Type names in recipe order (`NOT_FOUND` for unknown variables).
        types: Vec<String>,
    },
    /// Answer to an input setup.
    InputSetup {
        /// Recipe id.
        recipe: u8,
        /// Type names (`IN_USE`, `NOT_FOUND` possible).
        types: Vec<String>,
    },
    /// Answer to start.
    Started(bool),
    /// Answer to pause.
    Paused(bool),
    /// A data package: recipe id and raw values (decode with `decode_data`).
    Data {
        /// Recipe id.
        recipe: u8,
        /// Values in recipe order, big-endian.
        payload: Vec<u8>,
    },
    /// A text message: text, source, warning level.
    Text {
        /// Message.
        message: String,
        /// Source.
        source: String,
        /// Level (0 exception … 3 info).
        level: u8,
    },
}

/// A packet sent by a client.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientPacket {
    /// Request protocol version.
    RequestProtocolVersion(u16),
    /// Get the controller version.
    GetControllerVersion,
    /// Set up outputs at a frequency (Hz; protocol 1 had none, given as `None`).
    SetupOutputs {
        /// Frequency (Hz).
        frequency: Option<f64>,
        /// Variable names.
        names: Vec<String>,
    },
    /// Set up an input recipe.
    SetupInputs {
        /// Variable names.
        names: Vec<String>,
    },
    /// Start.
    Start,
    /// Pause.
    Pause,
    /// Input data package.
    Data {
        /// Recipe id.
        recipe: u8,
        /// Values.
        payload: Vec<u8>,
    },
    /// A text message from the client (ignored by the controller).
    Text(Vec<u8>),
}

/// Splits one packet off `buf` (header included) or `Ok(None)` if incomplete.
pub fn split_packet(buf: &[u8]) -> Result<Option<super::Split<'_>>, WireError> {
    if buf.len() < HEADER {
        return Ok(None);
    }
    let size = u16::from_be_bytes([buf[0], buf[1]]) as usize;
    if size < HEADER {
        return Err(WireError::InvalidLength(size as i64));
    }
    if buf.len() < size {
        return Ok(None);
    }
    Ok(Some(buf.split_at(size)))
}

fn open(packet: &[u8]) -> Result<(u8, Reader<'_>), WireError> {
    let mut r = Reader::new(packet);
    let size = r.u16()? as usize;
    if size != packet.len() || size < HEADER {
        return Err(WireError::InvalidLength(size as i64));
    }
    let t = r.u8()?;
    Ok((t, r))
}

fn csv(bytes: &[u8], field: &'static str) -> Result<Vec<String>, WireError> {
    let s = std::str::from_utf8(bytes).map_err(|e| WireError::Malformed {
        field,
        detail: e.to_string().into(),
    })?;
    Ok(s.split(',')
        .map(|v| v.trim().to_string())
        .filter(|v| !v.is_empty())
        .collect())
}

/// Parses a packet from the controller. `setup_was_outputs` disambiguates nothing here
/// (types differ), but data packages are returned raw.
pub fn parse_server(packet: &[u8]) -> Result<ServerPacket, WireError> {
    let (t, mut r) = open(packet)?;
    Ok(match t {
        kind::REQUEST_PROTOCOL_VERSION => ServerPacket::ProtocolVersionAccepted(r.u8()? != 0),
        kind::GET_URCONTROL_VERSION => ServerPacket::ControllerVersion(ControllerVersion {
            major: r.u32()?,
            minor: r.u32()?,
            bugfix: r.u32()?,
            build: r.u32()?,
        }),
        kind::SETUP_OUTPUTS => ServerPacket::OutputSetup {
            recipe: r.u8()?,
            types: csv(r.rest(), "output types")?,
        },
        kind::SETUP_INPUTS => ServerPacket::InputSetup {
            recipe: r.u8()?,
            types: csv(r.rest(), "input types")?,
        },
        kind::START => ServerPacket::Started(r.u8()? != 0),
        kind::PAUSE => ServerPacket::Paused(r.u8()? != 0),
        kind::DATA_PACKAGE => ServerPacket::Data {
            recipe: r.u8()?,
            payload: r.rest().to_vec(),
        },
        kind::TEXT_MESSAGE => {
            let n = r.u8()? as usize;
            let message = String::from_utf8_lossy(r.take(n)?).into_owned();
            let n = r.u8()? as usize;
            let source = String::from_utf8_lossy(r.take(n)?).into_owned();
            ServerPacket::Text {
                message,
                source,
                level: r.u8()?,
            }
        }
        other => {
            return Err(WireError::UnexpectedType {
                got: other,
                expected: "an RTDE server packet",
            })
        }
    })
}

/// Parses a packet from a client (the emulator's side). `protocol` is the version agreed
/// so far (1 until a request for 2 was accepted): it decides whether an output setup
/// starts with a frequency.
pub fn parse_client(packet: &[u8], protocol: u16) -> Result<ClientPacket, WireError> {
    let (t, mut r) = open(packet)?;
    Ok(match t {
        kind::REQUEST_PROTOCOL_VERSION => ClientPacket::RequestProtocolVersion(r.u16()?),
        kind::GET_URCONTROL_VERSION => ClientPacket::GetControllerVersion,
        kind::SETUP_OUTPUTS => {
            let frequency = if protocol >= 2 { Some(r.f64()?) } else { None };
            if let Some(f) = frequency {
                if !f.is_finite() {
                    return Err(WireError::Malformed {
                        field: "output frequency",
                        detail: format!("{f}").into(),
                    });
                }
            }
            ClientPacket::SetupOutputs {
                frequency,
                names: csv(r.rest(), "output names")?,
            }
        }
        kind::SETUP_INPUTS => ClientPacket::SetupInputs {
            names: csv(r.rest(), "input names")?,
        },
        kind::START => ClientPacket::Start,
        kind::PAUSE => ClientPacket::Pause,
        kind::DATA_PACKAGE => ClientPacket::Data {
            recipe: r.u8()?,
            payload: r.rest().to_vec(),
        },
        kind::TEXT_MESSAGE => ClientPacket::Text(r.rest().to_vec()),
        other => {
            return Err(WireError::UnexpectedType {
                got: other,
                expected: "an RTDE client packet",
            })
        }
    })
}

fn frame(t: u8, payload: &[u8]) -> Result<Vec<u8>, WireError> {
    let size = payload.len() + HEADER;
    if size > u16::MAX as usize {
        return Err(WireError::InvalidLength(size as i64));
    }
    let mut w = Writer::default();
    w.u16(size as u16);
    w.u8(t);
    w.bytes(payload);
    Ok(w.buf)
}

/// Encodes a client packet (protocol 2).
pub fn encode_client(p: &ClientPacket) -> Result<Vec<u8>, WireError> {
    let mut w = Writer::default();
    let t = match p {
        ClientPacket::RequestProtocolVersion(v) => {
            w.u16(*v);
            kind::REQUEST_PROTOCOL_VERSION
        }
        ClientPacket::GetControllerVersion => kind::GET_URCONTROL_VERSION,
        ClientPacket::SetupOutputs { frequency, names } => {
            if let Some(f) = frequency {
                w.f64(*f);
            }
            w.bytes(names.join(",").as_bytes());
            kind::SETUP_OUTPUTS
        }
        ClientPacket::SetupInputs { names } => {
            w.bytes(names.join(",").as_bytes());
            kind::SETUP_INPUTS
        }
        ClientPacket::Start => kind::START,
        ClientPacket::Pause => kind::PAUSE,
        ClientPacket::Data { recipe, payload } => {
            w.u8(*recipe);
            w.bytes(payload);
            kind::DATA_PACKAGE
        }
        ClientPacket::Text(b) => {
            w.bytes(b);
            kind::TEXT_MESSAGE
        }
    };
    frame(t, &w.buf)
}

/// Encodes a server packet.
pub fn encode_server(p: &ServerPacket) -> Result<Vec<u8>, WireError> {
    let mut w = Writer::default();
    let t = match p {
        ServerPacket::ProtocolVersionAccepted(a) => {
            w.u8(*a as u8);
            kind::REQUEST_PROTOCOL_VERSION
        }
        ServerPacket::ControllerVersion(v) => {
            for x in [v.major, v.minor, v.bugfix, v.build] {
                w.u32(x);
            }
            kind::GET_URCONTROL_VERSION
        }
        ServerPacket::OutputSetup { recipe, types } => {
            w.u8(*recipe);
            w.bytes(types.join(",").as_bytes());
            kind::SETUP_OUTPUTS
        }
        ServerPacket::InputSetup { recipe, types } => {
            w.u8(*recipe);
            w.bytes(types.join(",").as_bytes());
            kind::SETUP_INPUTS
        }
        ServerPacket::Started(a) => {
            w.u8(*a as u8);
            kind::START
        }
        ServerPacket::Paused(a) => {
            w.u8(*a as u8);
            kind::PAUSE
        }
        ServerPacket::Data { recipe, payload } => {
            w.u8(*recipe);
            w.bytes(payload);
            kind::DATA_PACKAGE
        }
        ServerPacket::Text {
            message,
            source,
            level,
        } => {
            let m = &message.as_bytes()[..message.len().min(255)];
            let s = &source.as_bytes()[..source.len().min(255)];
            w.u8(m.len() as u8);
            w.bytes(m);
            w.u8(s.len() as u8);
            w.bytes(s);
            w.u8(*level);
            kind::TEXT_MESSAGE
        }
    };
    frame(t, &w.buf)
}

/// Decodes the values of a data package whose recipe has `types`. The payload must hold
/// exactly these values.
pub fn decode_data(payload: &[u8], types: &[RtdeType]) -> Result<Vec<RtdeValue>, WireError> {
    let mut r = Reader::new(payload);
    let mut out = Vec::with_capacity(types.len());
    for t in types {
        out.push(match t {
            RtdeType::Bool | RtdeType::Uint8 => RtdeValue::Int(r.u8()? as i128),
            RtdeType::Uint32 => RtdeValue::Int(r.u32()? as i128),
            RtdeType::Int32 => RtdeValue::Int(r.i32()? as i128),
            RtdeType::Uint64 => RtdeValue::Int(r.u64()? as i128),
            RtdeType::Double => RtdeValue::Double(r.f64()?),
            RtdeType::Vector3d => RtdeValue::Vector(vec![r.f64()?, r.f64()?, r.f64()?]),
            RtdeType::Vector6d => {
                RtdeValue::Vector((0..6).map(|_| r.f64()).collect::<Result<Vec<_>, _>>()?)
            }
            RtdeType::Vector6Int32 => RtdeValue::IntVector(
                (0..6)
                    .map(|_| r.i32().map(i64::from))
                    .collect::<Result<Vec<_>, _>>()?,
            ),
            RtdeType::Vector6Uint32 => RtdeValue::IntVector(
                (0..6)
                    .map(|_| r.u32().map(i64::from))
                    .collect::<Result<Vec<_>, _>>()?,
            ),
        });
    }
    if r.remaining() != 0 {
        return Err(WireError::UnexpectedLength {
            got: payload.len(),
            expected: format!("{} bytes", types.iter().map(|t| t.size()).sum::<usize>()),
            version: ControllerVersion::new(0, 0),
        });
    }
    Ok(out)
}

/// Encodes one value as `t` (the emulator's side). Mismatched shapes encode zeros.
pub fn encode_value(w: &mut Vec<u8>, t: RtdeType, v: &RtdeValue) {
    let int = |v: &RtdeValue| match v {
        RtdeValue::Int(i) => *i,
        RtdeValue::Double(d) => *d as i128,
        _ => 0,
    };
    let dbl = |v: &RtdeValue| match v {
        RtdeValue::Double(d) => *d,
        RtdeValue::Int(i) => *i as f64,
        _ => 0.0,
    };
    let vecf = |v: &RtdeValue, n: usize| -> Vec<f64> {
        let mut x = match v {
            RtdeValue::Vector(x) => x.clone(),
            _ => vec![],
        };
        x.resize(n, 0.0);
        x
    };
    match t {
        RtdeType::Bool | RtdeType::Uint8 => w.push(int(v) as u8),
        RtdeType::Uint32 => w.extend_from_slice(&(int(v) as u32).to_be_bytes()),
        RtdeType::Int32 => w.extend_from_slice(&(int(v) as i32).to_be_bytes()),
        RtdeType::Uint64 => w.extend_from_slice(&(int(v) as u64).to_be_bytes()),
        RtdeType::Double => w.extend_from_slice(&dbl(v).to_be_bytes()),
        RtdeType::Vector3d | RtdeType::Vector6d => {
            let n = if t == RtdeType::Vector3d { 3 } else { 6 };
            for x in vecf(v, n) {
                w.extend_from_slice(&x.to_be_bytes());
            }
        }
        RtdeType::Vector6Int32 | RtdeType::Vector6Uint32 => {
            let mut x = match v {
                RtdeValue::IntVector(x) => x.clone(),
                _ => vec![],
            };
            x.resize(6, 0);
            for i in x {
                w.extend_from_slice(&(i as i32).to_be_bytes());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn handshake_packets_round_trip() {
        let c = [
            ClientPacket::RequestProtocolVersion(2),
            ClientPacket::GetControllerVersion,
            ClientPacket::SetupOutputs {
                frequency: Some(125.0),
                names: vec!["timestamp".into(), "actual_q".into()],
            },
            ClientPacket::Start,
            ClientPacket::Pause,
        ];
        for p in c {
            let b = encode_client(&p).unwrap();
            assert_eq!(u16::from_be_bytes([b[0], b[1]]) as usize, b.len());
            assert_eq!(parse_client(&b, 2).unwrap(), p);
        }
        let s = [
            ServerPacket::ProtocolVersionAccepted(true),
            ServerPacket::ControllerVersion(ControllerVersion {
                major: 5,
                minor: 9,
                bugfix: 1,
                build: 10,
            }),
            ServerPacket::OutputSetup {
                recipe: 1,
                types: vec!["DOUBLE".into(), "VECTOR6D".into()],
            },
            ServerPacket::Started(true),
            ServerPacket::Text {
                message: "hello".into(),
                source: "RTDE".into(),
                level: 3,
            },
        ];
        for p in s {
            let b = encode_server(&p).unwrap();
            assert_eq!(parse_server(&b).unwrap(), p);
        }
    }

    #[test]
    fn setup_outputs_wire_layout_is_frequency_then_csv() {
        let b = encode_client(&ClientPacket::SetupOutputs {
            frequency: Some(500.0),
            names: vec!["a".into(), "b".into()],
        })
        .unwrap();
        assert_eq!(b[2], b'O');
        assert_eq!(f64::from_be_bytes(b[3..11].try_into().unwrap()), 500.0);
        assert_eq!(&b[11..], b"a,b");
    }

    #[test]
    fn data_round_trip_every_type() {
        let types = [
            RtdeType::Double,
            RtdeType::Vector6d,
            RtdeType::Int32,
            RtdeType::Uint64,
            RtdeType::Vector6Int32,
            RtdeType::Vector3d,
            RtdeType::Bool,
            RtdeType::Uint32,
        ];
        let vals = [
            RtdeValue::Double(1.5),
            RtdeValue::Vector(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            RtdeValue::Int(-7),
            RtdeValue::Int(1 << 40),
            RtdeValue::IntVector(vec![253; 6]),
            RtdeValue::Vector(vec![0.1, 0.2, 0.3]),
            RtdeValue::Int(1),
            RtdeValue::Int(7),
        ];
        let mut w = Vec::new();
        for (t, v) in types.iter().zip(vals.iter()) {
            encode_value(&mut w, *t, v);
        }
        assert_eq!(w.len(), types.iter().map(|t| t.size()).sum::<usize>());
        assert_eq!(decode_data(&w, &types).unwrap(), vals.to_vec());
        assert!(decode_data(&w[..w.len() - 1], &types).is_err());
        w.push(0);
        assert!(decode_data(&w, &types).is_err());
    }

    #[test]
    fn catalogue_knows_the_recipe_variables_and_version_limits() {
        let cb3 = ControllerVersion::new(3, 10);
        let e = ControllerVersion::new(5, 9);
        assert_eq!(output_type("actual_q", cb3), Some(RtdeType::Vector6d));
        assert_eq!(output_type("robot_mode", cb3), Some(RtdeType::Int32));
        assert_eq!(
            output_type("output_int_register_47", e),
            Some(RtdeType::Int32)
        );
        assert_eq!(output_type("output_int_register_48", e), None);
        assert_eq!(output_type("ft_raw_wrench", cb3), None);
        assert_eq!(output_type("ft_raw_wrench", e), Some(RtdeType::Vector6d));
        assert_eq!(output_type("no_such_thing", e), None);
    }

    proptest! {
        #[test]
        fn parsers_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = parse_server(&bytes);
            let _ = parse_client(&bytes, 2);
            let _ = parse_client(&bytes, 1);
            let _ = split_packet(&bytes);
            let _ = decode_data(&bytes, &[RtdeType::Double, RtdeType::Vector6d, RtdeType::Int32]);
        }

        #[test]
        fn truncated_or_oversized_packets_are_errors(cut in 0usize..40, extra in 1usize..16) {
            let good = encode_server(&ServerPacket::ControllerVersion(ControllerVersion::new(5, 9))).unwrap();
            let cut = cut % good.len();
            prop_assert!(parse_server(&good[..cut]).is_err());
            let mut big = good.clone();
            big.extend(std::iter::repeat_n(1u8, extra));
            prop_assert!(parse_server(&big).is_err());
        }
    }
}
