//! `teleop sweep` through the binary: its figures are those `teleop sim` computes when the
//! printed placement is rerun alone, and bad input is refused.

mod common;

use std::path::PathBuf;
use std::process::Command;

fn teleop(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(args)
        .output()
        .expect("teleop runs")
}

fn clip() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/mocap/cmu_06_14_crossover_dribble_shoot.csv")
}

/// The worst placement by table clearance, rerun with the `teleop sim` arguments the sweep
/// prints, gives the very figures the sweep recorded for it.
#[test]
fn the_worst_placement_reruns_with_the_same_figures() {
    let dir = std::env::temp_dir().join(format!("teleop-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("runs.jsonl");
    let clip = clip();
    let out = teleop(&[
        "sweep",
        "--placements",
        "3",
        "--duration",
        "2",
        "--worst",
        "1",
        "--quiet",
        "--json",
        json.to_str().unwrap(),
        clip.to_str().unwrap(),
    ]);
    common::assert_success(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let all = stdout
        .lines()
        .find(|l| l.starts_with("all "))
        .expect("an overall row");
    assert_eq!(all.split_whitespace().nth(1), Some("3"), "{stdout}");
    let lines: Vec<&str> = stdout.lines().collect();
    let heading = lines
        .iter()
        .position(|l| l.starts_with("worst placements by lowest table z"))
        .expect("the worst placements");
    let command = lines[heading + 1]
        .split("teleop sim ")
        .nth(1)
        .expect("a teleop sim command");
    let runs: Vec<serde_json::Value> = std::fs::read_to_string(&json)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(runs.len(), 3);
    let lowest = runs
        .iter()
        .map(|r| r["summary"]["min_type1_z_m"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);

    let sim_out = dir.join("sim");
    let mut args: Vec<&str> = vec!["sim"];
    args.extend(command.split_whitespace());
    args.extend([
        "--duration",
        "2",
        "--quiet",
        "--out",
        sim_out.to_str().unwrap(),
    ]);
    common::assert_success(&teleop(&args));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim_out.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["min_type1_z_m"].as_f64(), Some(lowest), "{command}");
    let run = runs
        .iter()
        .find(|r| r["summary"]["min_type1_z_m"].as_f64() == Some(lowest))
        .unwrap();
    assert_eq!(
        summary["min_type2_delta"],
        run["summary"]["min_type2_delta"]
    );
    assert_eq!(
        summary["max_joint_speed"],
        run["summary"]["max_joint_speed"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_is_refused_with_the_flag_named() {
    let clip = clip();
    let clip = clip.to_str().unwrap();
    for (args, said) in [
        (vec!["sweep", "--placements", "0", clip], "--placements"),
        (vec!["sweep", "--threads", "0", clip], "--threads"),
        (vec!["sweep", "--duration", "nan", clip], "--duration"),
        (vec!["sweep", "no/such/clip.csv"], "no/such/clip.csv"),
    ] {
        let out = teleop(&args);
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(said), "{args:?}: {stderr}");
    }
}
