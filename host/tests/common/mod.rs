//! Helpers shared by the tests that run the `teleop` binary.
#![allow(dead_code)] // each test file uses its own subset

use std::process::Output;

/// Fails the test with the binary's stderr unless it exited successfully.
pub fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The binary's stdout as JSON, one value a line.
pub fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("each line is JSON"))
        .collect()
}

/// [`json_lines`] of a run that must have succeeded.
pub fn successful_json_lines(out: &Output) -> Vec<serde_json::Value> {
    assert_success(out);
    json_lines(out)
}
