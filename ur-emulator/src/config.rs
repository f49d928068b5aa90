//! How an emulator is set up: the controller version, ports, arm and injected faults.

use crate::plant::PlantConfig;
use std::net::{IpAddr, Ipv4Addr};
use std::time::Duration;
use teleop_core::types::Joints;
use teleop_ur::ControllerVersion;

/// Physics step of the emulator (s).
pub const PHYSICS_STEP_S: f64 = 0.002;

/// Faults the emulator injects.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Enter a protective stop this many seconds after start.
    pub protective_stop_at: Option<f64>,
    /// Close every client connection this many seconds after start (listeners stay open,
    /// so clients can reconnect).
    pub drop_connections_at: Option<f64>,
    /// Delay added to every state packet sent and every script command received.
    pub latency: Duration,
    /// Fraction (0–1) of real-time and RTDE data packets silently dropped.
    pub loss: f64,
}

/// Longest injected latency (`--latency-ms`, dashboard `emulate latency-ms`): a minute.
pub const MAX_LATENCY_MS: f64 = 60_000.0;

impl Faults {
    /// The injected latency for `ms` milliseconds, if it is a number from 0 to
    /// [`MAX_LATENCY_MS`].
    pub fn latency_from_ms(ms: f64) -> Option<Duration> {
        (ms.is_finite() && (0.0..=MAX_LATENCY_MS).contains(&ms))
            .then(|| Duration::from_secs_f64(ms / 1000.0))
    }

    /// `p` if it is a packet-loss fraction (0 to 1).
    pub fn loss_fraction(p: f64) -> Option<f64> {
        (0.0..=1.0).contains(&p).then_some(p)
    }
}

/// The controller version `text` names, if the emulator can emulate it: CB2 from 1.8 (the
/// real-time layout before 1.8 differs), any CB3 3.x or e-Series 5.x.
pub fn emulated_version(text: &str) -> anyhow::Result<ControllerVersion> {
    let version = ControllerVersion::parse(text)?;
    version.generation()?;
    if version.major == 1 && version.minor < 8 {
        anyhow::bail!("CB2 versions before 1.8 are not emulated (their real-time layout differs)");
    }
    Ok(version)
}

/// How the emulator is set up.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// Controller version to emulate (selects every wire layout and rate).
    pub version: ControllerVersion,
    /// Address to bind (loopback by default).
    pub bind: IpAddr,
    /// Added to every standard port (30001 + offset …); ignored when `ephemeral`.
    pub port_offset: u16,
    /// Let the OS pick free ports (tests run several emulators in parallel).
    pub ephemeral: bool,
    /// Initial joint angles (rad).
    pub q0: Joints,
    /// The simulated servo.
    pub plant: PlantConfig,
    /// Faults to inject.
    pub faults: Faults,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            version: ControllerVersion::new(3, 2),
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            port_offset: 0,
            ephemeral: false,
            // A typical UR5 working pose, clear of singularities.
            q0: Joints::from_row_slice(&[0.0, -1.57, 1.57, -1.57, -1.57, 0.0]),
            plant: PlantConfig::default(),
            faults: Faults::default(),
        }
    }
}

/// The ports the emulator listens on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ports {
    /// Primary interface.
    pub primary: u16,
    /// Secondary interface.
    pub secondary: u16,
    /// Real-time interface.
    pub realtime: u16,
    /// RTDE (absent on controllers older than 3.3).
    pub rtde: Option<u16>,
    /// Dashboard server.
    pub dashboard: u16,
}
