//! A UR controller emulator on loopback: primary/secondary (30001/30002), real-time
//! (30003), RTDE (30004) and dashboard (29999) servers around a [`SimulatedUr5`], with
//! faults injected on request (protective stop, dropped connections, latency, lost
//! packets). It speaks the wire formats of `teleop_ur` for the version it emulates, so
//! the controller's own client and third-party clients (ur_rtde, urx) read it.
//!
//! Threads: one physics thread advances the plant every 2 ms of wall time; one listener
//! per port; one thread per connection. All share [`World`] behind a mutex.
#![warn(missing_docs)]

pub mod plant;
mod servers;

use crate::plant::{PlantConfig, SimulatedUr5};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use teleop_core::types::Joints;
use teleop_ur::script::{self, ScriptCommand};
use teleop_ur::{ControllerVersion, Generation, RobotMode, RobotState, SafetyMode};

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

/// A pending script command (applied after the injected latency).
struct Pending {
    at: Instant,
    cmd: ScriptCommand,
}

/// The emulated controller's state.
pub struct World {
    /// The arm.
    pub plant: SimulatedUr5,
    /// Controller time (s since start).
    pub time: f64,
    /// A protective stop is active.
    pub protective_stop: bool,
    /// Commanded joint speeds of the running `speedj` (zero when stopped).
    pub qd_target: Joints,
    /// Controller time at which the running `speedj` ends (then `stopj(a)`).
    speed_until: Option<(f64, f64)>,
    /// A one-line program is running.
    pub program_running: bool,
    /// Currently injected latency and loss.
    pub latency: Duration,
    /// Currently injected packet loss.
    pub loss: f64,
    pending: Vec<Pending>,
    /// Script lines executed (ok) and refused.
    pub scripts_ok: u64,
    /// Script lines refused (with the controller's message).
    pub script_errors: Vec<String>,
    /// Errors to report on the primary interface.
    pub outbox: Vec<String>,
    /// State packets of the real-time and RTDE streams the emulator was due to send.
    pub packets_due: u64,
    /// Of those, the packets the injected loss dropped.
    pub packets_lost: u64,
    rng: u64,
}

impl World {
    fn robot_mode(&self, generation: Generation) -> RobotMode {
        if self.protective_stop && generation == Generation::Cb2 {
            RobotMode::SecurityStopped
        } else {
            RobotMode::Running
        }
    }

    /// The state as the controller reports it.
    pub fn robot_state(&self, generation: Generation) -> RobotState {
        RobotState {
            time: self.time,
            q: self.plant.q(),
            qd: self.plant.qd(),
            robot_mode: self.robot_mode(generation),
            safety_mode: if self.protective_stop {
                SafetyMode::ProtectiveStop
            } else {
                SafetyMode::Normal
            },
        }
    }

    /// A uniform number in [0, 1) (xorshift; deterministic per emulator).
    fn uniform(&mut self) -> f64 {
        let mut x = self.rng;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.rng = x;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Whether to drop the next data packet (injected loss).
    pub fn lose_packet(&mut self) -> bool {
        let lose = self.loss > 0.0 && self.uniform() < self.loss;
        self.packets_due += 1;
        self.packets_lost += u64::from(lose);
        lose
    }

    fn apply(&mut self, cmd: ScriptCommand) {
        match cmd {
            ScriptCommand::Speedj { qd, a, t } => {
                if self.protective_stop {
                    self.refuse("Protective stop: the program cannot be started".into());
                    return;
                }
                self.plant.speedj(qd, a);
                self.qd_target = qd;
                self.program_running = true;
                self.speed_until = t.map(|t| (self.time + t, a));
            }
            ScriptCommand::Stopj { a } => {
                self.plant.stopj(a);
                self.qd_target = Joints::zeros();
                self.program_running = false;
                self.speed_until = None;
            }
        }
        self.scripts_ok += 1;
    }

    fn refuse(&mut self, msg: String) {
        log::warn!("emulator: {msg}");
        self.outbox.push(msg.clone());
        self.script_errors.push(msg);
    }

    /// Enter a protective stop: the arm brakes at the robot's maximum deceleration.
    pub fn trigger_protective_stop(&mut self) {
        if !self.protective_stop {
            log::warn!("emulator: protective stop at t = {:.3} s", self.time);
        }
        self.protective_stop = true;
        let a = self.plant.config().max_accel;
        self.plant.stopj(a);
        self.qd_target = Joints::zeros();
        self.program_running = false;
        self.speed_until = None;
        self.pending.clear();
    }

    fn step(&mut self, dt: f64, now: Instant) {
        let due: Vec<ScriptCommand> = {
            let (ready, wait): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|p| p.at <= now);
            self.pending = wait;
            ready.into_iter().map(|p| p.cmd).collect()
        };
        for c in due {
            self.apply(c);
        }
        if let Some((until, a)) = self.speed_until {
            if self.time >= until {
                // The one-line program ended: the controller stops the arm.
                self.plant.stopj(a);
                self.qd_target = Joints::zeros();
                self.program_running = false;
                self.speed_until = None;
            }
        }
        self.plant.advance(dt);
        self.time += dt;
    }
}

/// Shared between the emulator's threads.
pub(crate) struct Shared {
    pub(crate) config: EmulatorConfig,
    pub(crate) world: Mutex<World>,
    pub(crate) stop: AtomicBool,
    /// Incremented to drop every connection.
    pub(crate) epoch: AtomicU64,
    pub(crate) start: Instant,
}

impl Shared {
    pub(crate) fn world(&self) -> MutexGuard<'_, World> {
        // A panicking thread must not take the emulator down: recover the data.
        self.world.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Executes script text received on a script port (one command per line).
    pub(crate) fn execute_script(&self, text: &str) {
        let version = self.config.version;
        let mut w = self.world();
        let at = Instant::now() + w.latency;
        for line in text.lines() {
            match script::parse_line(line, version) {
                Ok(Some(cmd)) => w.pending.push(Pending { at, cmd }),
                Ok(None) => {}
                Err(e) => w.refuse(format!("{e} ({})", line.trim())),
            }
        }
    }
}

/// A running emulator; dropping it (or [`Emulator::shutdown`]) stops every thread.
pub struct Emulator {
    shared: Arc<Shared>,
    ports: Ports,
    threads: Vec<JoinHandle<()>>,
}

impl Emulator {
    /// Binds every port and starts the physics and server threads.
    pub fn start(config: EmulatorConfig) -> std::io::Result<Self> {
        config
            .version
            .generation()
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
        let bind = |std: u16| -> std::io::Result<TcpListener> {
            let port = if config.ephemeral {
                0
            } else {
                std.checked_add(config.port_offset).ok_or_else(|| {
                    std::io::Error::new(std::io::ErrorKind::InvalidInput, "port offset too large")
                })?
            };
            let l = TcpListener::bind(SocketAddr::new(config.bind, port))?;
            l.set_nonblocking(true)?;
            Ok(l)
        };
        use teleop_ur::ports as p;
        let primary = bind(p::PRIMARY)?;
        let secondary = bind(p::SECONDARY)?;
        let realtime = bind(p::REALTIME)?;
        let rtde = if config.version.has_rtde() {
            Some(bind(p::RTDE)?)
        } else {
            None
        };
        let dashboard = bind(p::DASHBOARD)?;
        let port = |l: &TcpListener| l.local_addr().map(|a| a.port());
        let ports = Ports {
            primary: port(&primary)?,
            secondary: port(&secondary)?,
            realtime: port(&realtime)?,
            rtde: rtde.as_ref().map(port).transpose()?,
            dashboard: port(&dashboard)?,
        };
        let world = World {
            plant: SimulatedUr5::new(config.plant, config.q0),
            time: 0.0,
            protective_stop: false,
            qd_target: Joints::zeros(),
            speed_until: None,
            program_running: false,
            latency: config.faults.latency,
            loss: config.faults.loss.clamp(0.0, 1.0),
            pending: Vec::new(),
            scripts_ok: 0,
            script_errors: Vec::new(),
            outbox: Vec::new(),
            packets_due: 0,
            packets_lost: 0,
            rng: 0x9E37_79B9_7F4A_7C15,
        };
        let shared = Arc::new(Shared {
            config,
            world: Mutex::new(world),
            stop: AtomicBool::new(false),
            epoch: AtomicU64::new(0),
            start: Instant::now(),
        });
        let mut threads = Vec::new();
        let s = shared.clone();
        threads.push(std::thread::spawn(move || physics(s)));
        use servers::Kind;
        for (l, kind) in [
            (primary, Kind::Primary),
            (secondary, Kind::Secondary),
            (realtime, Kind::Realtime),
            (dashboard, Kind::Dashboard),
        ]
        .into_iter()
        .chain(rtde.map(|l| (l, Kind::Rtde)))
        {
            let s = shared.clone();
            threads.push(std::thread::spawn(move || servers::listen(s, l, kind)));
        }
        log::info!(
            "emulating UR controller {} on {}: primary {}, secondary {}, real-time {}, RTDE {}, dashboard {}",
            shared.config.version,
            shared.config.bind,
            ports.primary,
            ports.secondary,
            ports.realtime,
            ports.rtde.map_or("none (before 3.3)".to_string(), |p| p.to_string()),
            ports.dashboard
        );
        Ok(Self {
            shared,
            ports,
            threads,
        })
    }

    /// The ports in use.
    pub fn ports(&self) -> Ports {
        self.ports
    }

    /// The emulated controller version.
    pub fn version(&self) -> ControllerVersion {
        self.shared.config.version
    }

    /// Runs `f` on the emulator's state (for tests and logs).
    pub fn with_world<R>(&self, f: impl FnOnce(&mut World) -> R) -> R {
        f(&mut self.shared.world())
    }

    /// Triggers a protective stop now.
    pub fn protective_stop(&self) {
        self.shared.world().trigger_protective_stop();
    }

    /// Closes every client connection now.
    pub fn drop_connections(&self) {
        self.shared.epoch.fetch_add(1, Ordering::SeqCst);
    }

    /// Sets the injected latency.
    pub fn set_latency(&self, latency: Duration) {
        self.shared.world().latency = latency;
    }

    /// Sets the injected packet loss (0–1).
    pub fn set_loss(&self, loss: f64) {
        self.shared.world().loss = loss.clamp(0.0, 1.0);
    }

    /// True once every thread has stopped.
    pub fn is_stopped(&self) -> bool {
        self.shared.stop.load(Ordering::SeqCst)
    }

    /// Stops every thread and waits for them.
    pub fn shutdown(mut self) {
        self.stop_threads();
    }

    fn stop_threads(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop_threads();
    }
}

fn physics(shared: Arc<Shared>) {
    let step = Duration::from_secs_f64(PHYSICS_STEP_S);
    let mut last = Instant::now();
    let mut next = last + step;
    let mut dropped = false;
    let mut protective_stop_fired = false;
    while !shared.stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now < next {
            std::thread::sleep(next - now);
            continue;
        }
        next += step;
        if now > next + step * 50 {
            next = now + step;
        }
        // Controller time follows wall time (a late tick integrates the whole interval,
        // capped at 50 ms so a suspended process does not jump).
        let dt = (now - last).as_secs_f64().min(0.05);
        last = now;
        let mut w = shared.world();
        w.step(dt, now);
        let t = w.time;
        let f = &shared.config.faults;
        if let Some(ps) = f.protective_stop_at {
            // Once, on the first tick at or after `ps` (at 0: the first tick).
            if t >= ps && !protective_stop_fired {
                protective_stop_fired = true;
                w.trigger_protective_stop();
            }
        }
        if let Some(d) = f.drop_connections_at {
            if t >= d && !dropped {
                dropped = true;
                log::warn!("emulator: dropping every connection at t = {t:.3} s");
                shared.epoch.fetch_add(1, Ordering::SeqCst);
            }
        }
    }
}
