//! `teleop qp` end to end: output fields, `--warm`, `--repeat`, problems beyond the
//! capacity, and bad input lines.

mod common;

use std::io::Write;
use std::process::Command;

fn teleop() -> Command {
    Command::new(env!("CARGO_BIN_EXE_teleop"))
}

fn write_temp(name: &str, text: &str) -> std::path::PathBuf {
    let path = std::env::temp_dir().join(format!("teleop_qp_cli_{}_{name}", std::process::id()));
    std::fs::File::create(&path)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    path
}

const SMALL: &str = r#"{"name":"box","source":"test","n":2,"m":1,"H":[1,0,0,1],"g":[-1,-1],"A":[1,1],"lbA":[null],"ubA":[1],"lb":[0,null],"ub":null,"ref_obj":-0.75}"#;

#[test]
fn solves_reports_and_flags_too_large() {
    let big_n = 145;
    let big = format!(
        r#"{{"n":{big_n},"m":0,"H":{h:?},"g":{g:?}}}"#,
        h = (0..big_n * big_n)
            .map(|k| if k % (big_n + 1) == 0 { 1.0 } else { 0.0 })
            .collect::<Vec<f64>>(),
        g = vec![0.0; big_n]
    );
    let path = write_temp("ok.jsonl", &format!("{SMALL}\n\n{big}\n{SMALL}\n"));
    let out = teleop()
        .args(["qp", "--warm", "--repeat", "3"])
        .arg(&path)
        .output()
        .unwrap();
    // Every line is answered; the QP that was not solved sets the exit status and is counted.
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(
        err.contains("1 of 3 QPs not solved") && err.contains("1 too_large"),
        "{err}"
    );
    let lines = common::json_lines(&out);
    assert_eq!(lines.len(), 3);
    assert_eq!(lines[0]["name"], "box");
    assert_eq!(lines[0]["status"], "optimal");
    let x: Vec<f64> = serde_json::from_value(lines[0]["x"].clone()).unwrap();
    assert!((x[0] - 0.5).abs() < 1e-12 && (x[1] - 0.5).abs() < 1e-12);
    assert!((lines[0]["obj"].as_f64().unwrap() + 0.75).abs() < 1e-12);
    assert!(lines[0]["solve_us"].as_f64().unwrap() >= 0.0);
    assert_eq!(lines[1]["status"], "too_large");
    assert_eq!(lines[2]["status"], "optimal");
    assert_eq!(
        lines[2]["iterations"], 0,
        "warm start from the same problem"
    );
    std::fs::remove_file(path).ok();
}

#[test]
fn bad_lines_are_named_in_the_error() {
    let path = write_temp(
        "bad.jsonl",
        &format!("{SMALL}\n{{\"n\":2,\"m\":0,\"H\":[1,0,0],\"g\":[0,0]}}\n"),
    );
    let out = teleop().arg("qp").arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("`H`"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The line before the bad one was still answered.
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
    let out = teleop()
        .args(["qp", "/nonexistent/file.jsonl"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open"));
    std::fs::remove_file(path).ok();
}

/// Dimensions a line cannot mean are refused before anything is allocated (10¹⁵ rows
/// aborted the reader); entries near f64::MAX are symmetrized without overflowing; a
/// repeat count of 0 is refused.
#[test]
fn extreme_lines_are_answered_or_refused_with_a_message() {
    let path = write_temp(
        "extreme.jsonl",
        "{\"n\":1,\"m\":0,\"H\":[1e308],\"g\":[1]}\n{\"n\":0,\"m\":1000000000000000,\"H\":[],\"g\":[]}\n",
    );
    let out = teleop().arg("qp").arg(&path).output().unwrap();
    assert!(!out.status.success());
    let lines = common::json_lines(&out);
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0]["status"], "optimal");
    assert_eq!(lines[0]["x"][0].as_f64().unwrap(), -1e-308);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("`m`"), "{err}");
    assert!(
        !err.contains("panicked") && out.status.code() == Some(1),
        "{err}"
    );
    let out = teleop()
        .arg("qp")
        .arg(&path)
        .args(["--repeat", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--repeat"));
    std::fs::remove_file(path).ok();
}

/// `--reuse-matrices` keeps the factorization and active set where consecutive QPs share H
/// and A (the WHLIPBAL sequence of `tests/data/qp` does), and gives the solutions of the
/// plain warm solves; without `--warm` it is refused.
#[test]
fn reusing_the_matrices_gives_the_same_solutions() {
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/qp/mpc_whlipbal_sequence.jsonl");
    let run = |extra: &[&str]| {
        let out = teleop()
            .args(["qp", "--warm"])
            .args(extra)
            .arg(&file)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        common::json_lines(&out)
    };
    let plain = run(&[]);
    let reused = run(&["--reuse-matrices", "--repeat", "3"]);
    assert_eq!(plain.len(), reused.len());
    assert!(plain.len() > 10);
    for (k, (a, b)) in plain.iter().zip(&reused).enumerate() {
        assert_eq!(b["status"], "optimal", "QP {k}");
        let xa: Vec<f64> = serde_json::from_value(a["x"].clone()).unwrap();
        let xb: Vec<f64> = serde_json::from_value(b["x"].clone()).unwrap();
        let dx = xa
            .iter()
            .zip(&xb)
            .fold(0.0f64, |m, (u, v)| m.max((u - v).abs()));
        assert!(dx <= 1e-9, "QP {k}: solutions {dx:e} apart");
    }
    let out = teleop()
        .args(["qp", "--reuse-matrices"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--warm"));
}
