//! How the closed-loop constraint figures of the recorded human motions depend on the
//! operator-to-robot scale: each clip of `tests/data/mocap` is run on the in-process
//! simulated UR5 at several scales (the default mapping otherwise), and the lowest table
//! clearance z of any test point (m, bound 0.15), the lowest ellipsoid δ (bound 1), the
//! samples the QP work budget cut and the failed samples are printed per run.
//!
//! `cargo run --release -p teleop-host --example mapping_sensitivity [SCALE ...]`
//! (default scales 1.5 1.6 1.7 1.8 1.9; 1.7 is `teleop sim`'s default).

use anyhow::{Context, Result};
use teleop_core::mpc::MpcStatus;
use teleop_host::scenario::default_shoulder;
use teleop_host::scenario::{start_pose, SampledScenario, Scenario, RECORDED_CLIPS};
use teleop_host::sim::{run, SimOptions};

fn main() -> Result<()> {
    let scales: Vec<f64> = match std::env::args().skip(1).collect::<Vec<_>>() {
        args if args.is_empty() => vec![1.5, 1.6, 1.7, 1.8, 1.9],
        args => args
            .iter()
            .map(|a| a.parse().with_context(|| format!("scale {a:?}")))
            .collect::<Result<_>>()?,
    };
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mocap");
    println!(
        "{:<40} {:>5} {:>9} {:>7} {:>6} {:>6}",
        "clip", "scale", "lowest z", "δ", "cut", "failed"
    );
    let mut below = 0;
    let mut runs = 0;
    for clip in RECORDED_CLIPS {
        for &scale in &scales {
            let scenario = SampledScenario::from_csv(&data.join(clip))?.mapped_from_shoulder(
                scale,
                default_shoulder(),
                &start_pose().orientation,
            );
            let options = SimOptions {
                duration: scenario.duration(),
                ..Default::default()
            };
            let mut cut = 0;
            let result = run(
                &scenario,
                &options,
                |r| cut += usize::from(r.status == MpcStatus::WorkBudget),
                &mut |_| {},
            )?;
            let s = &result.summary;
            println!(
                "{:<40} {:>5.2} {:>9.4} {:>7.4} {:>6} {:>6}",
                scenario.name(),
                scale,
                s.min_type1_z_m,
                s.min_type2_delta,
                cut,
                s.failed_steps
            );
            runs += 1;
            below += usize::from(s.min_type1_z_m < 0.148);
        }
    }
    println!("{below} of {runs} runs have a test point below z = 0.148 m");
    Ok(())
}
