//! How far each QP of the control samples moves its working set, against the iterations it
//! takes: the census behind "The QPs change about as little of their working sets as the
//! problems allow" in `bench/README.md`.
//!
//! For every scenario (the paper case study and the four recorded motions of
//! `tests/data/mocap/`, mapped at scale 1.7 from the default shoulder, as `control_timing`
//! runs them) the closed loop runs once through [`teleop_host::sim::run`]; its controller is
//! then replayed on the measured states and the sim's own hand forecasts. For every QP of a
//! sample, by its place in the sample, it prints the mean QP iterations (constraints added
//! and dropped) and the mean symmetric difference between the working set the QP started
//! from and the one it ended with: for a sample's first QP the previous sample's last set
//! shifted a node ([`Mpc::shifted_working_set`]), for the later ones the QP before. For the
//! first QPs it also counts the constraints that entered and left by kind.
//!
//! ```sh
//! cargo run --release -p teleop-host --example working_set_census
//! ```

use anyhow::{Context, Result};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use teleop_core::forecast::Pose;
use teleop_core::mpc::{Mpc, MpcConfig, RobotState};
use teleop_core::qp::ActiveConstraint;
use teleop_core::types::{Joints, NUM_JOINTS};
use teleop_host::scenario::{
    default_shoulder, start_pose, PaperScenario, SampledScenario, Scenario, RECORDED_CLIPS,
};
use teleop_host::sim::{run, HandForecast, SimOptions};

/// QPs of a sample told apart (the later ones are pooled in the last).
const PLACES: usize = 6;

/// What a constraint of the MPC's QPs is, for the first QPs' count.
fn kind(c: ActiveConstraint, cfg: &MpcConfig) -> &'static str {
    let rows = cfg.rows_per_node();
    let joint_rows = 2 * NUM_JOINTS;
    let limit_rows = 2 * cfg.limited_joints().count();
    match c {
        ActiveConstraint::LowerBound(j) | ActiveConstraint::UpperBound(j) => {
            if (j as usize) < NUM_JOINTS * cfg.horizon {
                "input bound"
            } else {
                "slack bound"
            }
        }
        ActiveConstraint::LowerRow(r) | ActiveConstraint::UpperRow(r) => {
            let r = r as usize;
            if r >= rows * cfg.horizon {
                "first-interval check"
            } else if r % rows < joint_rows {
                "speed row"
            } else if r % rows < joint_rows + limit_rows {
                "joint-limit row"
            } else {
                "Cartesian row"
            }
        }
    }
}

/// Per place in a sample: QPs, iterations, and the symmetric difference summed.
#[derive(Default, Clone, Copy)]
struct Tally {
    qps: u64,
    iterations: u64,
    difference: u64,
}

fn census(name: &str, scenario: &dyn Scenario) -> Result<()> {
    let options = SimOptions {
        duration: scenario.duration(),
        ..Default::default()
    };
    let cfg = options.mpc.clone();
    let log = run(scenario, &options, |_| {}, &mut |_| {})
        .with_context(|| format!("{name}: the closed loop"))?
        .log;
    let mut mpc = Box::new(Mpc::new(cfg.clone())?);
    let n = cfg.horizon;
    let mut hand = HandForecast::new(scenario.pose(0.0), cfg.ts, n);
    let mut tally = [Tally::default(); PLACES];
    let mut entered = BTreeMap::<&str, u64>::new();
    let mut left = BTreeMap::<&str, u64>::new();
    let mut last = None;
    for (k, rec) in log.iter().enumerate() {
        let state = RobotState {
            theta: Joints::from(rec.theta),
            theta_dot: Joints::from(rec.theta_dot),
        };
        hand.observe_frames(scenario, k as f64 * cfg.ts);
        let forecast: Vec<Pose> = hand.forecast().to_vec();
        let mut start: Option<HashSet<ActiveConstraint>> = last.as_ref().map(|ws| {
            mpc.shifted_working_set(ws)
                .as_slice()
                .iter()
                .copied()
                .collect()
        });
        let mut place = 0;
        mpc.step_observed(&state, &forecast, &mut |solver| {
            let end: HashSet<ActiveConstraint> =
                solver.working_set().as_slice().iter().copied().collect();
            if let Some(start) = &start {
                let t = &mut tally[place.min(PLACES - 1)];
                t.qps += 1;
                t.iterations += u64::from(solver.iterations());
                t.difference += (end.symmetric_difference(start).count()) as u64;
                if place == 0 {
                    for &c in end.difference(start) {
                        *entered.entry(kind(c, &cfg)).or_default() += 1;
                    }
                    for &c in start.difference(&end) {
                        *left.entry(kind(c, &cfg)).or_default() += 1;
                    }
                }
            }
            last = Some(solver.working_set().clone());
            start = Some(end);
            place += 1;
        });
    }
    let mut line = format!("{name:<10}");
    for (place, t) in tally.iter().enumerate().filter(|(_, t)| t.qps > 0) {
        let per = |v: u64| v as f64 / t.qps as f64;
        line += &format!(
            "  QP {}{}: {:.2} / {:.2}",
            place + 1,
            if place + 1 == PLACES { "+" } else { "" },
            per(t.iterations),
            per(t.difference)
        );
    }
    println!("{line}");
    let first = tally[0].qps.max(1) as f64;
    for (what, counts) in [("entered", &entered), ("left", &left)] {
        let parts: Vec<String> = counts
            .iter()
            .map(|(k, v)| format!("{k} {:.2}", *v as f64 / first))
            .collect();
        println!(
            "{:<10}  first QP {what}, a sample: {}",
            "",
            parts.join(", ")
        );
    }
    Ok(())
}

fn main() -> Result<()> {
    println!("mean QP iterations / working-set difference, by the QP's place in its sample");
    census("paper", &PaperScenario::new())?;
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mocap");
    for clip in RECORDED_CLIPS {
        let sampled = SampledScenario::from_csv(&data.join(clip))
            .with_context(|| format!("reading {clip}"))?;
        let scenario =
            sampled.mapped_from_shoulder(1.7, default_shoulder(), &start_pose().orientation);
        let name = clip.split('_').nth(3).unwrap_or(clip);
        census(name, &scenario)?;
    }
    Ok(())
}
