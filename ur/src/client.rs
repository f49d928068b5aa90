//! A client for a UR controller: reads the version on the secondary interface, streams
//! the joint state over RTDE where the controller has it (CB3 ≥ 3.3, e-Series) or the
//! real-time interface otherwise, follows robot and safety mode, and streams
//! `speedj`/`stopj` script lines in the syntax of the reported version.
//! [`ReconnectingClient`] adds reconnection with exponential back-off.

use super::primary::{self, PrimaryMessage};
use super::realtime;
use super::rtde::{self, ClientPacket, RtdeType, RtdeValue, ServerPacket};
use super::script::{self, ScriptCommand};
use super::{ports, ArmState, ControllerVersion, RobotMode, SafetyMode, WireError};
use std::borrow::Cow;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use teleop_core::types::Joints;

/// What goes wrong in a session with a controller: the error of [`UrClient`]. A packet the
/// client could not read is [`SessionError::Wire`], which says the parser's [`WireError`]
/// as its own message (and so claims no source that would repeat it).
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A packet from the controller (or a script line for it) that its format does not
    /// allow.
    #[error(transparent)]
    Wire(#[from] WireError),
    /// The controller refused an RTDE request (the protocol version, or starting the
    /// stream).
    #[error("RTDE: controller refused {0}")]
    RtdeRefused(&'static str),
    /// The controller answered the RTDE output setup with `NOT_FOUND` for these variables
    /// (its software is older than the recipe), or with fewer types than names.
    #[error("RTDE: controller does not know output(s) {0}")]
    RtdeNotFound(String),
    /// The controller answered an RTDE handshake request with another kind of packet.
    #[error("unexpected message type 0 (expected {expected})")]
    UnexpectedReply {
        /// The reply the request has.
        expected: &'static str,
    },
    /// RTDE and the secondary interface report different major versions (two
    /// controllers behind one address, or a proxy).
    #[error("bad controller version \"RTDE reports {rtde}, secondary interface {secondary}\"")]
    VersionMismatch {
        /// The version RTDE reports.
        rtde: ControllerVersion,
        /// The version message's version.
        secondary: ControllerVersion,
    },
    /// The controller set up the RTDE recipe with other types than the variables have.
    #[error("malformed field RTDE recipe types: {0:?}")]
    RecipeTypes(Vec<RtdeType>),
    /// A reader (of the state stream or the secondary interface) stopped on this error,
    /// given as text; the connection is no longer usable.
    #[error("malformed field connection: {0}")]
    ReaderStopped(String),
    /// No state sample arrived within the allowed time (s), or a handshake did not finish
    /// within its deadline.
    #[error("robot state stale: no sample for {0:.3} s")]
    Stale(f64),
    /// The controller closed the connection.
    #[error("connection closed by the controller")]
    Closed,
    /// A socket error (including a read that timed out).
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// The RTDE output recipe this client asks for.
pub const RTDE_RECIPE: [&str; 5] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "robot_mode",
    "safety_mode",
];

/// Where and how to connect.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Controller host name or address.
    pub host: String,
    /// Secondary interface port (version, robot mode; script commands go here too).
    pub secondary_port: u16,
    /// Real-time interface port.
    pub realtime_port: u16,
    /// RTDE port.
    pub rtde_port: u16,
    /// Use RTDE when the controller has it.
    pub prefer_rtde: bool,
    /// Timeout for connecting and for each handshake reply.
    pub timeout: Duration,
    /// A state sample older than this is stale ([`SessionError::Stale`]).
    pub stale_after: Duration,
}

impl ClientConfig {
    /// Standard ports on `host`, RTDE preferred, 1 s timeout, stale after 50 ms.
    pub fn new(host: impl Into<String>) -> Self {
        Self {
            host: host.into(),
            secondary_port: ports::SECONDARY,
            realtime_port: ports::REALTIME,
            rtde_port: ports::RTDE,
            prefer_rtde: true,
            timeout: Duration::from_secs(1),
            stale_after: Duration::from_millis(50),
        }
    }
}

/// Which stream carries the joint state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// RTDE (protocol 2).
    Rtde,
    /// The real-time interface.
    Realtime,
}

#[derive(Default)]
struct Latest {
    stream: Option<(ArmState, Instant)>,
    /// State packets received.
    packets: u64,
    protective_stopped: bool,
    emergency_stopped: bool,
    error: Option<String>,
}

/// A connection to one controller.
pub struct UrClient {
    version: ControllerVersion,
    transport: Transport,
    stale_after: Duration,
    script: TcpStream,
    latest: Arc<Mutex<Latest>>,
    alive: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    sockets: Vec<TcpStream>,
}

fn addr(host: &str, port: u16) -> Result<SocketAddr, SessionError> {
    (host, port).to_socket_addrs()?.next().ok_or_else(|| {
        SessionError::Io(std::io::Error::new(
            ErrorKind::NotFound,
            format!("cannot resolve {host}"),
        ))
    })
}

fn connect(host: &str, port: u16, timeout: Duration) -> Result<TcpStream, SessionError> {
    let s = TcpStream::connect_timeout(&addr(host, port)?, timeout)?;
    s.set_nodelay(true)?;
    s.set_read_timeout(Some(timeout))?;
    Ok(s)
}

/// Reads framed packets from a stream with a splitter; `None` when the peer closed.
struct Framed {
    stream: TcpStream,
    buf: Vec<u8>,
    /// While set (a handshake), `next` fails once it has passed: a peer that trickles a
    /// packet a byte at a time, or floods packets the handshake skips, would otherwise hold
    /// the caller for ever (each byte restarts the socket's own timeout).
    deadline: Option<(Instant, f64)>,
}

impl Framed {
    fn new(stream: TcpStream) -> Self {
        Self {
            stream,
            buf: Vec::new(),
            deadline: None,
        }
    }

    fn next(
        &mut self,
        split: fn(&[u8]) -> Result<Option<super::Split<'_>>, WireError>,
    ) -> Result<Vec<u8>, SessionError> {
        loop {
            if let Some((at, seconds)) = self.deadline {
                if Instant::now() > at {
                    return Err(SessionError::Stale(seconds));
                }
            }
            if let Some((p, _)) = split(&self.buf)? {
                let p = p.to_vec();
                self.buf.drain(..p.len());
                return Ok(p);
            }
            let mut chunk = [0u8; 8192];
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(SessionError::Closed),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Err(SessionError::Io(e))
                }
                Err(e) => return Err(SessionError::Io(e)),
            }
        }
    }
}

impl UrClient {
    /// Connects, reads the version, sets up the state stream.
    pub fn connect(config: &ClientConfig) -> Result<Self, SessionError> {
        let secondary = connect(&config.host, config.secondary_port, config.timeout)?;
        let mut sec = Framed::new(secondary.try_clone()?);
        let handshake = (
            Instant::now() + config.timeout * 2,
            config.timeout.as_secs_f64() * 2.0,
        );
        sec.deadline = Some(handshake);
        let version = loop {
            let m = sec.next(primary::split_message)?;
            if let PrimaryMessage::Version { version, .. } = primary::parse(&m, None)? {
                break version;
            }
        };
        let generation = version.generation()?;
        realtime::expected_length(version)?;
        log::info!("UR controller {} at {}", version, config.host);
        let latest = Arc::new(Mutex::new(Latest::default()));
        let alive = Arc::new(AtomicBool::new(true));
        let mut threads = Vec::new();
        let mut sockets = vec![secondary.try_clone()?];
        // The handshake is over: the stream below has its own timeouts.
        sec.deadline = None;
        // Robot mode / stop flags from the secondary interface.
        {
            let (latest, alive) = (latest.clone(), alive.clone());
            sec.stream
                .set_read_timeout(Some(Duration::from_millis(200)))?;
            threads.push(std::thread::spawn(move || {
                while alive.load(Ordering::SeqCst) {
                    match sec
                        .next(primary::split_message)
                        .and_then(|m| Ok(primary::parse(&m, Some(generation))?))
                    {
                        Ok(PrimaryMessage::RobotState { mode: Some(m), .. }) => {
                            let mut l = latest.lock().unwrap_or_else(|e| e.into_inner());
                            l.protective_stopped = m.protective_stopped;
                            l.emergency_stopped = m.emergency_stopped;
                        }
                        Ok(_) => {}
                        Err(SessionError::Io(e))
                            if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                        Err(e) => {
                            let mut l = latest.lock().unwrap_or_else(|e| e.into_inner());
                            l.error = Some(format!("secondary interface: {e}"));
                            return;
                        }
                    }
                }
            }));
        }
        let transport = if config.prefer_rtde && version.has_rtde() {
            Transport::Rtde
        } else {
            Transport::Realtime
        };
        match transport {
            Transport::Rtde => {
                let s = connect(&config.host, config.rtde_port, config.timeout)?;
                sockets.push(s.try_clone()?);
                let mut f = Framed::new(s);
                f.deadline = Some((
                    Instant::now() + config.timeout * 2,
                    config.timeout.as_secs_f64() * 2.0,
                ));
                let types = rtde_handshake(&mut f, version)?;
                f.deadline = None;
                f.stream
                    .set_read_timeout(Some(Duration::from_millis(200)))?;
                let (latest, alive) = (latest.clone(), alive.clone());
                threads.push(std::thread::spawn(move || {
                    stream_loop(&alive, &latest, || {
                        let p = f.next(rtde::split_packet)?;
                        match rtde::parse_server(&p)? {
                            ServerPacket::Data { payload, .. } => Ok(Some(rtde_state(
                                &rtde::decode_data(&payload, &types)?,
                                generation,
                            )?)),
                            ServerPacket::Text { message, .. } => {
                                log::warn!("RTDE message from the controller: {message}");
                                Ok(None)
                            }
                            _ => Ok(None),
                        }
                    })
                }));
            }
            Transport::Realtime => {
                let s = connect(&config.host, config.realtime_port, config.timeout)?;
                sockets.push(s.try_clone()?);
                let mut f = Framed::new(s);
                f.stream
                    .set_read_timeout(Some(Duration::from_millis(200)))?;
                let (latest, alive) = (latest.clone(), alive.clone());
                threads.push(std::thread::spawn(move || {
                    stream_loop(&alive, &latest, || {
                        let p = f.next(realtime::split_packet)?;
                        Ok(Some(realtime::parse(&p, version)?.state))
                    })
                }));
            }
        }
        Ok(Self {
            version,
            transport,
            stale_after: config.stale_after,
            script: secondary,
            latest,
            alive,
            threads,
            sockets,
        })
    }

    /// The controller's version.
    pub fn version(&self) -> ControllerVersion {
        self.version
    }

    /// The stream in use.
    pub fn transport(&self) -> Transport {
        self.transport
    }

    /// The latest state, with the safety mode overridden by the secondary interface's stop
    /// flags. Errors when a reader failed ([`SessionError::ReaderStopped`]) or the sample is
    /// stale.
    pub fn state(&self) -> Result<ArmState, SessionError> {
        let l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = &l.error {
            return Err(SessionError::ReaderStopped(e.clone()));
        }
        let (mut s, at) = l.stream.ok_or(SessionError::Stale(f64::INFINITY))?;
        let age = at.elapsed();
        if age > self.stale_after {
            return Err(SessionError::Stale(age.as_secs_f64()));
        }
        if l.emergency_stopped {
            s.safety_mode = SafetyMode::RobotEmergencyStop;
        } else if l.protective_stopped && s.safety_mode == SafetyMode::Normal {
            s.safety_mode = SafetyMode::ProtectiveStop;
        }
        Ok(s)
    }

    /// State packets received on the stream since connecting (the controller sends at a
    /// fixed rate, so against elapsed time this measures the link's loss).
    pub fn packets_received(&self) -> u64 {
        self.latest
            .lock()
            .map(|l| l.packets)
            .unwrap_or_else(|e| e.into_inner().packets)
    }

    /// True while every reader is running.
    pub fn is_healthy(&self) -> bool {
        self.latest
            .lock()
            .map(|l| l.error.is_none())
            .unwrap_or(false)
    }

    /// Sends `speedj(qd, a, t)`. Allocates nothing (the line is built on the stack), so a
    /// real-time loop may call it every sample; a line the controller would refuse, or one
    /// too long for [`script::MAX_LINE`], is an error and nothing is sent.
    pub fn speedj(&mut self, qd: Joints, a: f64, t: f64) -> Result<(), SessionError> {
        self.send(&ScriptCommand::Speedj { qd, a, t: Some(t) })
    }

    /// Sends `stopj(a)`.
    pub fn stopj(&mut self, a: f64) -> Result<(), SessionError> {
        self.send(&ScriptCommand::Stopj { a })
    }

    /// Builds the line on the stack and writes it: no allocation.
    fn send(&mut self, cmd: &ScriptCommand) -> Result<(), SessionError> {
        let line = script::line(cmd, self.version)?;
        self.script.write_all(line.as_bytes())?;
        Ok(())
    }
}

impl Drop for UrClient {
    fn drop(&mut self) {
        self.alive.store(false, Ordering::SeqCst);
        for s in &self.sockets {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn stream_loop(
    alive: &AtomicBool,
    latest: &Mutex<Latest>,
    mut next: impl FnMut() -> Result<Option<ArmState>, SessionError>,
) {
    while alive.load(Ordering::SeqCst) {
        match next() {
            Ok(Some(s)) => {
                let mut l = latest.lock().unwrap_or_else(|e| e.into_inner());
                l.stream = Some((s, Instant::now()));
                l.packets += 1;
            }
            Ok(None) => {}
            Err(SessionError::Io(e))
                if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) => {
                if alive.load(Ordering::SeqCst) {
                    log::warn!("robot state stream ended: {e}");
                }
                latest.lock().unwrap_or_else(|e| e.into_inner()).error =
                    Some(format!("state stream: {e}"));
                return;
            }
        }
    }
}

fn rtde_send(f: &mut Framed, p: &ClientPacket) -> Result<ServerPacket, SessionError> {
    f.stream.write_all(&rtde::encode_client(p)?)?;
    loop {
        let reply = rtde::parse_server(&f.next(rtde::split_packet)?)?;
        match reply {
            ServerPacket::Text { message, .. } => log::warn!("RTDE: {message}"),
            ServerPacket::Data { .. } => {}
            r => return Ok(r),
        }
    }
}

fn rtde_handshake(
    f: &mut Framed,
    version: ControllerVersion,
) -> Result<Vec<RtdeType>, SessionError> {
    match rtde_send(
        f,
        &ClientPacket::RequestProtocolVersion(rtde::PROTOCOL_VERSION),
    )? {
        ServerPacket::ProtocolVersionAccepted(true) => {}
        ServerPacket::ProtocolVersionAccepted(false) => {
            return Err(SessionError::RtdeRefused("protocol version 2"))
        }
        _ => {
            return Err(SessionError::UnexpectedReply {
                expected: "protocol version reply",
            })
        }
    }
    match rtde_send(f, &ClientPacket::GetControllerVersion)? {
        ServerPacket::ControllerVersion(v) if v.major == version.major => {}
        ServerPacket::ControllerVersion(rtde) => {
            return Err(SessionError::VersionMismatch {
                rtde,
                secondary: version,
            })
        }
        _ => {
            return Err(SessionError::UnexpectedReply {
                expected: "controller version reply",
            })
        }
    }
    let names: Vec<String> = RTDE_RECIPE.iter().map(|s| s.to_string()).collect();
    let types = match rtde_send(
        f,
        &ClientPacket::SetupOutputs {
            frequency: Some(version.stream_hz()),
            names: names.clone(),
        },
    )? {
        ServerPacket::OutputSetup { types, .. } => types,
        _ => {
            return Err(SessionError::UnexpectedReply {
                expected: "output setup reply",
            })
        }
    };
    let missing: Vec<&String> = names
        .iter()
        .zip(
            types
                .iter()
                .map(String::as_str)
                .chain(std::iter::repeat("NOT_FOUND")),
        )
        .filter(|(_, t)| RtdeType::from_name(t).is_none())
        .map(|(n, _)| n)
        .collect();
    if !missing.is_empty() || types.len() != names.len() {
        return Err(SessionError::RtdeNotFound(format!("{missing:?}")));
    }
    let types: Vec<RtdeType> = types
        .iter()
        .filter_map(|t| RtdeType::from_name(t))
        .collect();
    let expected = [
        RtdeType::Double,
        RtdeType::Vector6d,
        RtdeType::Vector6d,
        RtdeType::Int32,
        RtdeType::Int32,
    ];
    if types != expected {
        return Err(SessionError::RecipeTypes(types));
    }
    match rtde_send(f, &ClientPacket::Start)? {
        ServerPacket::Started(true) => Ok(types),
        _ => Err(SessionError::RtdeRefused("start")),
    }
}

fn rtde_state(v: &[RtdeValue], generation: super::Generation) -> Result<ArmState, WireError> {
    let bad = |field| WireError::Malformed {
        field,
        detail: Cow::Borrowed("wrong shape"),
    };
    let joints = |x: &RtdeValue, f: &'static str| match x {
        RtdeValue::Vector(v) if v.len() == 6 && v.iter().all(|x| x.is_finite()) => {
            Ok(Joints::from_row_slice(v))
        }
        _ => Err(bad(f)),
    };
    let int = |x: &RtdeValue, f: &'static str| match x {
        RtdeValue::Int(i) => Ok(*i as i32),
        _ => Err(bad(f)),
    };
    match v {
        [RtdeValue::Double(t), q, qd, rm, sm] if t.is_finite() => Ok(ArmState {
            time: *t,
            theta: joints(q, "actual_q")?,
            theta_dot: joints(qd, "actual_qd")?,
            robot_mode: RobotMode::from_code(int(rm, "robot_mode")?, generation),
            safety_mode: SafetyMode::from_code(int(sm, "safety_mode")?),
        }),
        _ => Err(bad("RTDE data package")),
    }
}

/// A client that reconnects with exponential back-off (0.1 s doubling to 2 s) whenever
/// the connection fails.
pub struct ReconnectingClient {
    config: ClientConfig,
    client: Option<UrClient>,
    backoff: Duration,
    next_attempt: Instant,
    /// Number of successful connections so far.
    pub connections: u32,
}

impl ReconnectingClient {
    /// Back-off after the first failure.
    pub const BACKOFF_MIN: Duration = Duration::from_millis(100);
    /// Longest back-off.
    pub const BACKOFF_MAX: Duration = Duration::from_secs(2);

    /// Does not connect yet: the first `poll` does.
    pub fn new(config: ClientConfig) -> Self {
        Self {
            config,
            client: None,
            backoff: Self::BACKOFF_MIN,
            next_attempt: Instant::now(),
            connections: 0,
        }
    }

    /// Drops a broken connection and, when the back-off allows, tries to connect.
    /// Returns the client if connected.
    pub fn poll(&mut self) -> Option<&mut UrClient> {
        if self.client.as_ref().is_some_and(|c| !c.is_healthy()) {
            log::warn!("robot connection lost; reconnecting");
            self.client = None;
            self.next_attempt = Instant::now() + self.backoff;
        }
        if self.client.is_none() && Instant::now() >= self.next_attempt {
            match UrClient::connect(&self.config) {
                Ok(c) => {
                    self.connections += 1;
                    log::info!(
                        "connected to the robot ({:?}, attempt after {:?} back-off)",
                        c.transport(),
                        self.backoff
                    );
                    self.backoff = Self::BACKOFF_MIN;
                    self.client = Some(c);
                }
                Err(e) => {
                    log::warn!(
                        "cannot connect to the robot: {e}; next attempt in {:?}",
                        self.backoff
                    );
                    self.next_attempt = Instant::now() + self.backoff;
                    self.backoff = (self.backoff * 2).min(Self::BACKOFF_MAX);
                }
            }
        }
        self.client.as_mut()
    }

    /// The connected client, if any (no reconnection attempt).
    pub fn client(&mut self) -> Option<&mut UrClient> {
        self.client.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn session_errors_read_as_before_the_split() {
        let (rtde, secondary) = (ControllerVersion::new(3, 10), ControllerVersion::new(5, 9));
        assert_eq!(
            SessionError::VersionMismatch { rtde, secondary }.to_string(),
            format!(
                "bad controller version {:?}",
                format!("RTDE reports {rtde}, secondary interface {secondary}")
            )
        );
        assert_eq!(
            SessionError::UnexpectedReply {
                expected: "start reply"
            }
            .to_string(),
            "unexpected message type 0 (expected start reply)"
        );
        assert_eq!(
            SessionError::RecipeTypes(vec![RtdeType::Double]).to_string(),
            "malformed field RTDE recipe types: [Double]"
        );
        assert_eq!(
            SessionError::ReaderStopped("state stream: x".into()).to_string(),
            "malformed field connection: state stream: x"
        );
    }

    /// A wire error inside a session error is said once: its own text, and no source that
    /// would repeat it in an error chain (`{:#}`); it stays reachable by matching.
    #[test]
    fn a_wire_error_speaks_for_itself() {
        let wire = WireError::InvalidLength(-1);
        let text = wire.to_string();
        let e = SessionError::from(wire);
        assert_eq!(e.to_string(), text);
        assert!(e.source().is_none());
        assert!(matches!(
            e,
            SessionError::Wire(WireError::InvalidLength(-1))
        ));
        let chain = format!("{:#}", anyhow::Error::from(e));
        assert_eq!(chain, text);
        assert!(SessionError::Closed.source().is_none());
    }
}
