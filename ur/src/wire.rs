//! The error of every parser and encoder, [`WireError`], and a bounds-checked big-endian
//! reader and a writer: the only way parsers touch bytes.

use super::ControllerVersion;
use std::borrow::Cow;
use teleop_core::types::Joints;

/// What is wrong with one packet, message or script line: the error of the parsers and
/// encoders of every UR wire format (real-time, primary/secondary, RTDE, URScript) and of
/// reading a version. It is about the bytes alone; what goes wrong in a conversation with
/// a controller is a [`SessionError`](crate::client::SessionError), which wraps this.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// The packet is shorter than its header or than the length its header declares (the
    /// controller's stream ended or was cut in the middle of a packet).
    #[error("truncated packet: need {needed} bytes, have {have}")]
    Truncated {
        /// Bytes the packet needs.
        needed: usize,
        /// Bytes available.
        have: usize,
    },
    /// The declared length is possible but not what a controller of this version sends
    /// (a real-time packet of another generation's layout, an RTDE data package that does
    /// not match its recipe).
    #[error("unexpected packet length {got} for controller {version} (expected {expected})")]
    UnexpectedLength {
        /// Declared length.
        got: usize,
        /// What this version's layout has.
        expected: String,
        /// Version the layout was chosen for (0.0 where no version applies).
        version: ControllerVersion,
    },
    /// A declared length that no packet can have: negative, smaller than the length field
    /// and type, or larger than the format allows (a framing error: the stream is out of
    /// step with its packet boundaries).
    #[error("invalid declared length {0}")]
    InvalidLength(i64),
    /// A message or RTDE packet type byte the parser does not know in this direction.
    #[error("unexpected message type {got} (expected {expected})")]
    UnexpectedType {
        /// Type received.
        got: u8,
        /// What was expected.
        expected: &'static str,
    },
    /// A field whose value cannot be: a NaN or infinite joint angle, a robot mode that is
    /// not a whole number, a speed scaling outside 0–1, a negative version number, invalid
    /// UTF-8 in a name list, or a `speedj`/`stopj` argument the controller would refuse.
    #[error("malformed field {field}: {detail}")]
    Malformed {
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: Cow<'static, str>,
    },
    /// A URScript line does not fit the buffer it is written into (a finite but huge
    /// argument, such as a speed of 1e300 rad/s printed in full).
    #[error("{what} line does not fit its buffer")]
    LineTooLong {
        /// The command.
        what: &'static str,
    },
    /// A version string that is not `major.minor[.bugfix[.build]]` in decimal numbers.
    #[error("bad controller version {0:?}")]
    BadVersion(String),
    /// A controller generation (or a version of it) whose wire layouts this crate does not
    /// know: anything but CB2 from 1.8, CB3 3.x and e-Series 5.x.
    #[error("unsupported controller version {0}")]
    UnsupportedVersion(ControllerVersion),
}

/// Reads big-endian values from a slice; every read checks the remaining length.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        if self.remaining() < n {
            return Err(WireError::Truncated {
                needed: self.pos + n,
                have: self.buf.len(),
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    pub(crate) fn skip(&mut self, n: usize) -> Result<(), WireError> {
        self.take(n).map(|_| ())
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    pub(crate) fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.array::<1>()?[0])
    }
    pub(crate) fn bool(&mut self) -> Result<bool, WireError> {
        Ok(self.u8()? != 0)
    }
    pub(crate) fn u16(&mut self) -> Result<u16, WireError> {
        Ok(u16::from_be_bytes(self.array()?))
    }
    pub(crate) fn i32(&mut self) -> Result<i32, WireError> {
        Ok(i32::from_be_bytes(self.array()?))
    }
    pub(crate) fn u32(&mut self) -> Result<u32, WireError> {
        Ok(u32::from_be_bytes(self.array()?))
    }
    pub(crate) fn u64(&mut self) -> Result<u64, WireError> {
        Ok(u64::from_be_bytes(self.array()?))
    }
    pub(crate) fn f64(&mut self) -> Result<f64, WireError> {
        Ok(f64::from_be_bytes(self.array()?))
    }
    pub(crate) fn rest(&mut self) -> &'a [u8] {
        let s = &self.buf[self.pos..];
        self.pos = self.buf.len();
        s
    }
}

/// Appends big-endian values to a byte vector.
#[derive(Default)]
pub(crate) struct Writer {
    pub(crate) buf: Vec<u8>,
}

impl Writer {
    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub(crate) fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }
    pub(crate) fn u16(&mut self, v: u16) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub(crate) fn i32(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub(crate) fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub(crate) fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub(crate) fn bytes(&mut self, b: &[u8]) {
        self.buf.extend_from_slice(b);
    }
}

/// Checks that a joint vector is finite (a NaN from the wire must not reach the controller).
pub(crate) fn finite(j: &Joints, field: &'static str) -> Result<(), WireError> {
    if j.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(WireError::Malformed {
            field,
            detail: Cow::Borrowed("non-finite value"),
        })
    }
}
