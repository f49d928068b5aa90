//! Round trips between the UR client and the emulator over loopback, for every emulated
//! controller generation, and the faults the emulator injects.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};
use teleop_core::types::Joints;
use teleop_ur::client::{ClientConfig, ReconnectingClient, SessionError, Transport, UrClient};
use teleop_ur::{ControllerVersion, SafetyMode, WireError};
use teleop_ur_emulator::{Emulator, EmulatorConfig, Faults};

fn emulator(version: (u32, u32)) -> Emulator {
    Emulator::start(EmulatorConfig {
        version: ControllerVersion::new(version.0, version.1),
        ephemeral: true,
        ..EmulatorConfig::default()
    })
    .expect("emulator starts")
}

fn client_config(e: &Emulator) -> ClientConfig {
    let p = e.ports();
    ClientConfig {
        secondary_port: p.secondary,
        realtime_port: p.realtime,
        rtde_port: p.rtde.unwrap_or(1),
        stale_after: Duration::from_millis(200),
        ..ClientConfig::new("127.0.0.1")
    }
}

fn wait_state(c: &UrClient) -> teleop_ur::ArmState {
    let t0 = Instant::now();
    loop {
        if let Ok(s) = c.state() {
            return s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "no state: {:?}",
            c.state()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn dashboard(e: &Emulator, cmd: &str) -> String {
    let s = TcpStream::connect(("127.0.0.1", e.ports().dashboard)).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    assert!(line.starts_with("Connected: Universal Robots Dashboard Server"));
    (&s).write_all(format!("{cmd}\n").as_bytes()).unwrap();
    line.clear();
    r.read_line(&mut line).unwrap();
    line.trim().to_string()
}

/// Streams `speedj(qd)` every 20 ms for `secs`, returning the last state.
fn stream(c: &mut UrClient, qd: Joints, secs: f64) -> teleop_ur::ArmState {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        c.speedj(qd, 4.0, 0.1).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    wait_state(c)
}

#[test]
fn every_generation_round_trips_state_and_speedj() {
    let qd = Joints::from_row_slice(&[0.2, -0.1, 0.0, 0.1, 0.3, -0.2]);
    for (v, transport) in [
        ((1, 8), Transport::Realtime),
        ((3, 2), Transport::Realtime),
        ((5, 9), Transport::Rtde),
    ] {
        let e = emulator(v);
        let mut c = UrClient::connect(&client_config(&e)).expect("client connects");
        assert_eq!(c.version(), ControllerVersion::new(v.0, v.1));
        assert_eq!(c.transport(), transport, "{v:?}");
        let s0 = wait_state(&c);
        assert!((s0.theta - EmulatorConfig::default().q0).amax() < 1e-12);
        assert_eq!(s0.safety_mode, SafetyMode::Normal);
        let s = stream(&mut c, qd, 0.6);
        assert!(
            (s.theta_dot - qd).amax() < 1e-3,
            "{v:?}: qd {:?}",
            s.theta_dot
        );
        // The client's view is the emulator's own state at the packet's controller time:
        // the arm moves at qd, so its angles now, taken back to that time, are the packet's.
        // (Comparing with the angles now would also time the machine: under load the last
        // packet read can be tens of ms old.)
        let (truth, now) = e.with_world(|w| (w.plant.q(), w.time));
        let age = now - s.time;
        assert!((0.0..0.5).contains(&age), "{v:?}: packet {age} s old");
        assert!((s.theta - (truth - qd * age)).amax() < 1e-3, "{v:?}");
        c.stopj(4.0).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        assert!(wait_state(&c).theta_dot.amax() < 1e-9);
        e.shutdown();
    }
}

#[test]
fn speedj_stream_that_stops_arriving_brings_the_arm_to_rest() {
    let e = emulator((5, 9));
    let mut c = UrClient::connect(&client_config(&e)).unwrap();
    let s = stream(&mut c, Joints::repeat(0.5), 0.5);
    assert!(s.theta_dot.amin() > 0.49);
    // No more commands: t = 0.1 s elapses, then stopj(4): rest after 0.1 + 0.5/4 s.
    std::thread::sleep(Duration::from_millis(400));
    assert!(wait_state(&c).theta_dot.amax() < 1e-9);
}

/// A `speedj` whose line would not fit the client's buffer is refused before anything is
/// sent: the next command is a whole line the emulator executes.
#[test]
fn a_command_too_long_for_a_script_line_is_refused_before_sending() {
    let e = emulator((5, 9));
    let mut c = UrClient::connect(&client_config(&e)).unwrap();
    wait_state(&c);
    let err = c.speedj(Joints::repeat(1e300), 4.0, 0.1).unwrap_err();
    assert!(
        matches!(
            err,
            SessionError::Wire(WireError::LineTooLong { what: "speedj" })
        ),
        "{err:?}"
    );
    // The wire error speaks for itself: its text, said once.
    assert_eq!(
        err.to_string(),
        WireError::LineTooLong { what: "speedj" }.to_string()
    );
    let s = stream(&mut c, Joints::repeat(0.3), 0.5);
    assert!(
        (s.theta_dot - Joints::repeat(0.3)).amax() < 1e-3,
        "qd {:?}",
        s.theta_dot
    );
}

/// A protective stop scheduled at t = 0 fires on the first tick (it never fired: the
/// check wanted the tick before it to be earlier than 0).
#[test]
fn a_protective_stop_at_zero_fires() {
    let e = Emulator::start(EmulatorConfig {
        version: ControllerVersion::new(3, 2),
        ephemeral: true,
        faults: Faults {
            protective_stop_at: Some(0.0),
            ..Faults::default()
        },
        ..EmulatorConfig::default()
    })
    .expect("emulator starts");
    let c = UrClient::connect(&client_config(&e)).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(wait_state(&c).safety_mode, SafetyMode::ProtectiveStop);
}

#[test]
fn protective_stop_holds_until_rearmed_from_the_dashboard() {
    let e = emulator((3, 2));
    let mut c = UrClient::connect(&client_config(&e)).unwrap();
    stream(&mut c, Joints::repeat(0.3), 0.3);
    e.protective_stop();
    std::thread::sleep(Duration::from_millis(300));
    let s = wait_state(&c);
    assert_eq!(s.safety_mode, SafetyMode::ProtectiveStop);
    assert!(s.theta_dot.amax() < 1e-9);
    // Commands are refused while stopped.
    let s = stream(&mut c, Joints::repeat(0.3), 0.2);
    assert!(s.theta_dot.amax() < 1e-9);
    assert!(e.with_world(|w| w
        .script_errors
        .iter()
        .any(|m| m.contains("Protective stop"))));
    assert_eq!(dashboard(&e, "safetymode"), "Safetymode: PROTECTIVE_STOP");
    assert_eq!(
        dashboard(&e, "unlock protective stop"),
        "Protective stop releasing"
    );
    std::thread::sleep(Duration::from_millis(250));
    assert_eq!(wait_state(&c).safety_mode, SafetyMode::Normal);
    let s = stream(&mut c, Joints::repeat(0.3), 0.4);
    assert!((s.theta_dot - Joints::repeat(0.3)).amax() < 1e-3);
}

#[test]
fn dropped_connection_is_detected_and_the_client_reconnects() {
    let e = emulator((5, 9));
    let mut rc = ReconnectingClient::new(client_config(&e));
    assert!(rc.poll().is_some());
    std::thread::sleep(Duration::from_millis(100));
    e.drop_connections();
    let t0 = Instant::now();
    // The failure is seen, then a new connection made after the back-off.
    loop {
        let ok = rc.poll().is_some_and(|c| c.state().is_ok());
        if ok && rc.connections >= 2 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "no reconnection");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(rc.connections, 2);
}

#[test]
fn added_latency_delays_the_response_to_a_command() {
    let e = emulator((5, 9));
    let mut c = UrClient::connect(&client_config(&e)).unwrap();
    wait_state(&c);
    e.set_latency(Duration::from_millis(80));
    c.speedj(Joints::repeat(0.2), 4.0, 1.0).unwrap();
    let sent = Instant::now();
    // The command takes effect 80 ms late and the state reaches us another 80 ms late.
    loop {
        if let Ok(s) = c.state() {
            if s.theta_dot.amax() > 1e-6 {
                break;
            }
        }
        assert!(sent.elapsed() < Duration::from_secs(2));
        std::thread::sleep(Duration::from_millis(1));
    }
    let seen = sent.elapsed();
    assert!(
        seen >= Duration::from_millis(155),
        "motion seen after {seen:?}"
    );
}

#[test]
fn unknown_script_lines_are_refused_with_the_controller_message() {
    let e = emulator((3, 2));
    let mut s = TcpStream::connect(("127.0.0.1", e.ports().secondary)).unwrap();
    s.write_all(b"movel(p[0.1,0,0,0,0,0], a=1.2, v=0.25)\nspeedj([0,0,0,0,0,0], 1.0)\n")
        .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let errors = e.with_world(|w| w.script_errors.clone());
    assert!(
        errors
            .iter()
            .any(|m| m.starts_with("Compile error: name 'movel' is not defined")),
        "{errors:?}"
    );
    // On 3.2 speedj's t_min is required.
    assert!(errors.iter().any(|m| m.contains("t_min")), "{errors:?}");
    assert_eq!(dashboard(&e, "robotmode"), "Robotmode: RUNNING");
    assert!(dashboard(&e, "fly away").starts_with("could not understand"));
}

#[test]
fn packet_loss_thins_the_stream_without_breaking_it() {
    let e = emulator((5, 9));
    e.set_loss(0.5);
    let c = UrClient::connect(&client_config(&e)).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    // Stop the stream (lose everything from now on) and count what was due until now; then
    // let the client read what is still under way: it has had exactly the packets the
    // loss let through. (Counting the states a polling loop sees would time the machine.)
    let (due, lost) = e.with_world(|w| {
        w.loss = 1.0;
        (w.packets_due, w.packets_lost)
    });
    // 500 Hz for 0.4 s: about 200 packets due (fewer on a loaded machine), half of them lost.
    assert!(due > 50, "{due} packets due");
    let lost_share = (lost as f64) / (due as f64);
    assert!((0.3..0.7).contains(&lost_share), "{lost} of {due} lost");
    std::thread::sleep(Duration::from_millis(100));
    let delivered = due - lost;
    assert_eq!(e.with_world(|w| w.packets_due - w.packets_lost), delivered);
    assert_eq!(c.packets_received(), delivered);
    assert!(c.is_healthy());
}
