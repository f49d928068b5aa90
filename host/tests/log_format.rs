//! `teleop sim`'s `log.csv` against the library's own simulation and log writer.

use clap::Parser;

#[derive(Parser)]
struct Sim {
    #[command(flatten)]
    args: teleop_host::cli::sim::SimArgs,
}

/// `teleop sim`'s own log.csv and this module's, for the same (deterministic) run, agree
/// in every column but the wall-clock solve time.
#[test]
fn same_format_as_teleop_sims_log() {
    let dir = std::env::temp_dir().join(format!("teleop-logcsv-{}", std::process::id()));
    let out = dir.join("sim");
    let sim = Sim::parse_from([
        "sim",
        "--duration",
        "1.5",
        "--arm",
        "in-process",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    teleop_host::cli::sim::run_cli(&sim.args).unwrap();
    let theirs = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let scenario = teleop_host::scenario::PaperScenario::new();
    let options = teleop_host::sim::SimOptions {
        duration: 1.5,
        ..Default::default()
    };
    let result = teleop_host::sim::run(&scenario, &options, |_| {}, &mut |_| {}).unwrap();
    let ours_path = dir.join("ours.csv");
    teleop_host::sim::write_log(&ours_path, &result.log).unwrap();
    let ours = std::fs::read_to_string(&ours_path).unwrap();
    let (h_theirs, h_ours) = (theirs.lines().next().unwrap(), ours.lines().next().unwrap());
    assert_eq!(h_theirs, h_ours);
    let solve = h_ours.split(',').position(|c| c == "solve_us").unwrap();
    let strip = |l: &str| {
        l.split(',')
            .enumerate()
            .filter(|(i, _)| *i != solve)
            .map(|(_, f)| f.to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(theirs.lines().count(), ours.lines().count());
    assert!(theirs.lines().count() > 10);
    for (a, b) in theirs.lines().zip(ours.lines()) {
        assert_eq!(strip(a), strip(b));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
