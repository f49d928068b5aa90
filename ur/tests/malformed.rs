//! The UR client and its parsers on what a faulty robot or network can send: non-finite or
//! malformed fields are errors, not robot state; a peer that trickles a packet a byte at a
//! time, or floods the RTDE handshake with packets it skips, cannot hold `connect` past
//! its deadline.

use std::io::Write;
use std::net::TcpListener;
use std::time::{Duration, Instant};
use teleop_core::types::Joints;
use teleop_ur::client::{ClientConfig, UrClient};
use teleop_ur::{primary, realtime, rtde, ArmState, ControllerVersion, RobotMode, SafetyMode};

fn sample() -> realtime::RealtimeSample {
    realtime::RealtimeSample {
        state: ArmState {
            time: 1.0,
            theta: Joints::repeat(0.1),
            theta_dot: Joints::zeros(),
            robot_mode: RobotMode::Running,
            safety_mode: SafetyMode::Normal,
        },
        q_target: Joints::repeat(0.1),
        qd_target: Joints::zeros(),
        speed_scaling: 1.0,
    }
}

/// Double `index` of a real-time packet (after the 4-byte length) set to `value`.
fn with_double(mut packet: Vec<u8>, index: usize, value: f64) -> Vec<u8> {
    packet[4 + 8 * index..12 + 8 * index].copy_from_slice(&value.to_be_bytes());
    packet
}

#[test]
fn realtime_packets_with_non_finite_or_torn_fields_are_refused() {
    let v = ControllerVersion::new(3, 2);
    let good = realtime::encode(&sample(), true, v).unwrap();
    assert!(realtime::parse(&good, v).is_ok());
    // time (0), q_target[0] (1), speed scaling (117).
    for (index, value) in [
        (0, f64::NAN),
        (1, f64::NAN),
        (117, f64::INFINITY),
        (117, 7.0),
    ] {
        let bad = with_double(good.clone(), index, value);
        assert!(
            realtime::parse(&bad, v).is_err(),
            "double {index} = {value} accepted"
        );
    }
    // A length that is not its field and whole doubles.
    let v = ControllerVersion::new(5, 9);
    let mut torn = realtime::encode(&sample(), true, v).unwrap();
    torn.extend_from_slice(&[0xAA; 3]);
    let len = (torn.len() as i32).to_be_bytes();
    torn[..4].copy_from_slice(&len);
    assert!(realtime::parse(&torn, v).is_err());
}

#[test]
fn a_version_message_with_a_negative_number_is_refused() {
    let mut m = primary::encode_version(ControllerVersion::new(3, 2), 0);
    assert!(primary::parse(&m, None).is_ok());
    // The bugfix number, an i32 after length (4), type (1), timestamp (8), source (1),
    // message type (1), the project name's length (1) and "URControl" (9), major and minor.
    let at = 4 + 1 + 8 + 1 + 1 + 1 + "URControl".len() + 1 + 1;
    m[at..at + 4].copy_from_slice(&(-5i32).to_be_bytes());
    assert!(
        primary::parse(&m, None).is_err(),
        "{:?}",
        primary::parse(&m, None)
    );
}

/// A client config for a fake controller whose secondary port sends `secondary` (or
/// trickles a 60000-byte packet a byte every 100 ms) and whose RTDE port floods text
/// packets when `flood`.
fn fake_controller(trickle: bool, flood: bool) -> ClientConfig {
    let secondary = TcpListener::bind("127.0.0.1:0").unwrap();
    let rtde_port = TcpListener::bind("127.0.0.1:0").unwrap();
    let mut config = ClientConfig::new("127.0.0.1");
    config.secondary_port = secondary.local_addr().unwrap().port();
    config.rtde_port = rtde_port.local_addr().unwrap().port();
    config.realtime_port = config.rtde_port;
    config.timeout = Duration::from_millis(300);
    std::thread::spawn(move || {
        let (mut s, _) = secondary.accept().unwrap();
        if trickle {
            let _ = s.write_all(&60000i32.to_be_bytes());
            while s.write_all(&[0]).is_ok() {
                std::thread::sleep(Duration::from_millis(100));
            }
            return;
        }
        let _ = s.write_all(&primary::encode_version(ControllerVersion::new(5, 9), 0));
        std::thread::sleep(Duration::from_secs(20));
    });
    std::thread::spawn(move || {
        let (mut s, _) = rtde_port.accept().unwrap();
        let text = rtde::encode_server(&rtde::ServerPacket::Text {
            message: "x".into(),
            source: "y".into(),
            level: 3,
        })
        .unwrap();
        while flood && s.write_all(&text).is_ok() {
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_secs(20));
    });
    config
}

/// `connect` with a 300 ms timeout ends with an error within a few seconds.
fn assert_gives_up(config: ClientConfig, what: &str) {
    let (tx, rx) = std::sync::mpsc::channel();
    let t0 = Instant::now();
    std::thread::spawn(move || {
        let _ = tx.send(
            UrClient::connect(&config)
                .map(|_| ())
                .map_err(|e| e.to_string()),
        );
    });
    let result = rx
        .recv_timeout(Duration::from_secs(5))
        .unwrap_or_else(|_| panic!("{what}: connect still blocked after 5 s"));
    assert!(result.is_err(), "{what}: connected");
    assert!(
        t0.elapsed() < Duration::from_secs(3),
        "{what}: {:?}",
        t0.elapsed()
    );
}

#[test]
fn connect_gives_up_on_a_trickling_or_flooding_controller() {
    assert_gives_up(fake_controller(true, false), "a trickled secondary packet");
    assert_gives_up(
        fake_controller(false, true),
        "an RTDE handshake flooded with text",
    );
}
