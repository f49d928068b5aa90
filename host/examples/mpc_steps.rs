//! The control samples of `teleop sim --arm in-process`, one JSON line each, for the
//! whole-step peer benchmark (`bench/casadi-peer/`): what the MPC saw, where it started, what
//! it returned and how long it took, natively.
//!
//! For every scenario (the paper case study and the four recorded motions of
//! `tests/data/mocap/`, mapped at scale 1.7 from the default shoulder, as `control_timing`
//! runs them) the closed loop runs once through [`teleop_host::sim::run`]; then its
//! controller is replayed on the measured states and the same hand forecasts
//! ([`HandForecast`], the sim's own), and every replayed first input, shaped by the command
//! guard as the sim shapes it, is checked to equal the sim's command to the bit: the
//! replayed samples are the closed loop's. For the samples asked for, each line holds the
//! state, the forecast, the warm start (the previous plan shifted by one node, the last input
//! repeated), our first input and plan, status and SQP steps, the exact-penalty merit of the
//! warm start and of the plan, the sample solved to convergence on a clone
//! (`Mpc::set_sqp_limits(100, 1e-9)`), and two times of `Mpc::step`: the single pass of
//! the closed loop, and the fastest of `--repeat` passes, each on a clone of the controller
//! taken just before the sample, so that every repeat starts from the same state.
//!
//! ```sh
//! cargo run --release -p teleop-host --example mpc_steps -- --out DIR [--repeat R]
//!     [--scenarios paper,punch,...] [--start S] [--samples K]
//! ```
//!
//! writes `DIR/<scenario>.jsonl` (`:` in a name written `_`): first a `config` line (the problem's numbers), then one
//! `sample` line per recorded sample. Infinite numbers (joint limits without a bound) are
//! written as `null`.

use anyhow::{bail, Context, Result};
use clap::Parser;
use serde_json::{json, Value};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;
use teleop_core::forecast::Pose;
use teleop_core::guard::{CommandGuard, GuardConfig};
use teleop_core::mpc::merit::merit;
use teleop_core::mpc::{Mpc, MpcConfig, RobotState};
use teleop_core::servo::ServoModel;
use teleop_core::types::Joints;
use teleop_host::scenario::{
    default_shoulder, start_pose, PaperScenario, SampledScenario, Scenario, RECORDED_CLIPS,
};
use teleop_host::sim::{run, HandForecast, SimOptions, StepRecord};

/// SQP steps and tolerance (rad/s²) of the solve to convergence.
const CONVERGED_SQP: (usize, f64) = (100, 1e-9);

/// Command line of the example.
#[derive(Parser, Debug)]
#[command(
    about = "Record the control samples of `teleop sim --arm in-process` as JSON lines \
                   (state, forecast, warm start, our first input and time) for \
                   bench/casadi-peer"
)]
struct Args {
    /// Folder for the `<scenario>.jsonl` files (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Timed passes of `Mpc::step` per sample, each on a fresh clone; the fastest is kept.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeat: u32,
    /// Scenarios, comma separated: `paper` or a part of a clip's name (`punch`, `bend`,
    /// `wash`, `crossover`); default all five.
    #[arg(long, value_delimiter = ',')]
    scenarios: Vec<String>,
    /// First sample recorded (the closed loop runs from the start all the same).
    #[arg(long, default_value_t = 0)]
    start: usize,
    /// Samples recorded per scenario from `--start` on (default: all of them).
    #[arg(long)]
    samples: Option<usize>,
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run_all(&args) {
        eprintln!("mpc_steps: error: {e:#}");
        std::process::exit(1);
    }
}

/// Records every scenario `args` selects.
fn run_all(args: &Args) -> Result<()> {
    let scenarios = select(all_scenarios()?, &args.scenarios)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    for scenario in &scenarios {
        let path = args
            .out
            .join(format!("{}.jsonl", file_stem(&scenario.name())));
        let written = record_scenario(scenario.as_ref(), args, &path)
            .with_context(|| format!("scenario {}", scenario.name()))?;
        eprintln!(
            "{:<40} {:>5} samples  ours: own mean {:7.1} µs, single pass mean {:7.1} µs",
            scenario.name(),
            written.samples,
            written.own_us_sum / written.samples.max(1) as f64,
            written.single_us_sum / written.samples.max(1) as f64,
        );
    }
    Ok(())
}

/// The paper case study and the recorded motions, mapped as `teleop sim` and
/// `control_timing` map them.
fn all_scenarios() -> Result<Vec<Box<dyn Scenario>>> {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mocap");
    let mut scenarios: Vec<Box<dyn Scenario>> = vec![Box::new(PaperScenario::new())];
    for clip in RECORDED_CLIPS {
        let s = SampledScenario::from_csv(&data.join(clip))
            .with_context(|| format!("cannot read the recorded motion {clip}"))?;
        scenarios.push(Box::new(s.mapped_from_shoulder(
            1.7,
            default_shoulder(),
            &start_pose().orientation,
        )));
    }
    Ok(scenarios)
}

/// The scenarios named by `wanted` (each the name or a part of exactly one), in the order
/// given; all of them when `wanted` is empty.
fn select(all: Vec<Box<dyn Scenario>>, wanted: &[String]) -> Result<Vec<Box<dyn Scenario>>> {
    if wanted.is_empty() {
        return Ok(all);
    }
    let names: Vec<String> = all.iter().map(|s| s.name()).collect();
    let mut picked = Vec::new();
    for w in wanted {
        let hits: Vec<usize> = (0..names.len())
            .filter(|&i| names[i] == *w || names[i].contains(w.as_str()))
            .collect();
        match hits.as_slice() {
            [i] => picked.push(*i),
            [] => bail!("no scenario matches '{w}'; they are: {}", names.join(", ")),
            _ => bail!(
                "'{w}' matches several scenarios; they are: {}",
                names.join(", ")
            ),
        }
    }
    let mut all: Vec<Option<Box<dyn Scenario>>> = all.into_iter().map(Some).collect();
    let mut out = Vec::new();
    for i in picked {
        match all[i].take() {
            Some(s) => out.push(s),
            None => bail!("scenario {} named twice", names[i]),
        }
    }
    Ok(out)
}

/// A scenario's name as a file name: every character but letters, digits, `-` and `_`
/// replaced by `_` (`mocap:cmu_02_05_…` → `mocap_cmu_02_05_…`).
fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// What one scenario's file got: its samples and the sums of our two times (µs).
struct Written {
    samples: usize,
    own_us_sum: f64,
    single_us_sum: f64,
}

/// Runs `scenario`'s closed loop, replays its controller and writes the samples `args`
/// ask for to `path`.
fn record_scenario(scenario: &dyn Scenario, args: &Args, path: &Path) -> Result<Written> {
    let options = SimOptions {
        duration: scenario.duration(),
        ..Default::default()
    };
    let cfg = options.mpc.clone();
    let closed_loop = run(scenario, &options, |_| {}, &mut |_| {})?.log;
    let end = match args.samples {
        Some(k) => args.start.saturating_add(k).min(closed_loop.len()),
        None => closed_loop.len(),
    };
    if args.start >= end {
        bail!(
            "--start {} leaves no sample (the closed loop has {})",
            args.start,
            closed_loop.len()
        );
    }
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut out = BufWriter::new(file);
    writeln!(out, "{}", config_line(&cfg, &scenario.name(), args))?;

    let mut mpc = Box::new(Mpc::new(cfg.clone())?);
    let arm = *mpc.arm();
    // The sim's guard in process: commands act at their sample, never late.
    let mut guard_config = GuardConfig::of_mpc(&cfg, ServoModel::EMULATED_UR);
    guard_config.late_command_s = 0.0;
    let guard = CommandGuard::new(guard_config, arm);
    let n = cfg.horizon;
    let mut hand = HandForecast::new(scenario.pose(0.0), cfg.ts, n);
    let mut running = Joints::zeros();
    let mut written = Written {
        samples: 0,
        own_us_sum: 0.0,
        single_us_sum: 0.0,
    };
    for (k, rec) in closed_loop.iter().enumerate().take(end) {
        let t = k as f64 * cfg.ts;
        let state = RobotState {
            theta: Joints::from(rec.theta),
            theta_dot: Joints::from(rec.theta_dot),
        };
        hand.observe_frames(scenario, t);
        let forecast: Vec<Pose> = hand.forecast().to_vec();
        let recorded = k >= args.start;
        let snapshot = recorded.then(|| mpc.clone());
        let warm = shifted(mpc.plan());

        let started = Instant::now();
        let report = mpc.step(&state, &forecast);
        let single_us = started.elapsed().as_secs_f64() * 1e6;
        check_replay(k, rec, &guard, &state, &running, &report)?;
        running = Joints::from(rec.u);
        let Some(snapshot) = snapshot else {
            continue;
        };

        let mut own_us = f64::INFINITY;
        for _ in 0..args.repeat {
            let mut c = snapshot.clone();
            let started = Instant::now();
            let again = c.step(&state, &forecast);
            own_us = own_us.min(started.elapsed().as_secs_f64() * 1e6);
            if bits(&again.accel) != bits(&report.accel) {
                bail!("sample {k}: a repeat on a clone returned another first input");
            }
        }
        let mut converged = snapshot.clone();
        converged.set_sqp_limits(CONVERGED_SQP.0, CONVERGED_SQP.1);
        let conv = converged.step(&state, &forecast);

        let reference = snapshot.reference(&forecast[..n]);
        let merit_of =
            |plan: &[Joints]| merit(&cfg, &arm, &state.theta, &state.theta_dot, &reference, plan);
        let line = json!({
            "kind": "sample",
            "k": k,
            "t": t,
            "theta": rec.theta,
            "theta_dot": rec.theta_dot,
            "forecast": forecast[..n].iter().map(pose_array).collect::<Vec<_>>(),
            "warm_start": plans(&warm),
            "merit_warm": merit_of(&warm),
            "accel": report.accel.as_slice(),
            "plan": plans(mpc.plan()),
            "merit_plan": merit_of(mpc.plan()),
            "status": report.status.as_str(),
            "sqp_iterations": report.sqp_iterations,
            "qp_iterations": report.qp_iterations,
            "max_slack": report.max_slack,
            "own_us": own_us,
            "single_us": single_us,
            "converged": {
                "accel": conv.accel.as_slice(),
                "plan": plans(converged.plan()),
                "merit": merit_of(converged.plan()),
                "status": conv.status.as_str(),
                "sqp_iterations": conv.sqp_iterations,
                "last_step": conv.last_step,
            },
        });
        writeln!(out, "{line}")?;
        written.samples += 1;
        written.own_us_sum += own_us;
        written.single_us_sum += single_us;
    }
    out.flush()?;
    Ok(written)
}

/// Fails unless the replayed sample `k` is the closed loop's: the same status and SQP
/// steps, and the guard, shaping the replayed first input as the sim did (the arm on the
/// ramp `running`), sends the sim's command to the bit.
fn check_replay(
    k: usize,
    rec: &StepRecord,
    guard: &CommandGuard,
    state: &RobotState,
    running: &Joints,
    report: &teleop_core::mpc::StepReport,
) -> Result<()> {
    let sent = guard.shape(state, running, &report.accel).accel;
    if bits(&sent) != bits(&Joints::from(rec.u))
        || report.status != rec.status
        || report.sqp_iterations != rec.sqp_iterations
    {
        bail!(
            "the replayed controller left the closed loop at sample {k} \
             (status {} against {}, command {:?} against {:?})",
            report.status,
            rec.status,
            sent.as_slice(),
            rec.u
        );
    }
    Ok(())
}

/// The plan shifted by one node, the last input repeated: the warm start `Mpc::step` plans
/// from.
fn shifted(plan: &[Joints]) -> Vec<Joints> {
    let mut out: Vec<Joints> = plan.iter().skip(1).copied().collect();
    out.push(*plan.last().expect("the horizon has at least one node"));
    out
}

/// A pose as `[px, py, pz, qw, qx, qy, qz]`.
fn pose_array(p: &Pose) -> [f64; 7] {
    let (x, q) = (&p.position, &p.orientation);
    [x[0], x[1], x[2], q[0], q[1], q[2], q[3]]
}

/// A plan as one array of six accelerations per node.
fn plans(plan: &[Joints]) -> Vec<[f64; 6]> {
    plan.iter().map(|u| (*u).into()).collect()
}

/// The bits of six numbers, to compare them exactly.
fn bits(v: &Joints) -> [u64; 6] {
    [0, 1, 2, 3, 4, 5].map(|i| v[i].to_bits())
}

/// The `config` line: every number of the problem, for the peer to build the same one.
fn config_line(cfg: &MpcConfig, scenario: &str, args: &Args) -> Value {
    let finite = |v: f64| if v.is_finite() { json!(v) } else { Value::Null };
    let joints = |j: &Joints| j.iter().map(|v| finite(*v)).collect::<Vec<_>>();
    let point = |p: &teleop_core::test_points::TestPoint| json!({"frame": p.frame, "offset": p.offset.as_slice(), "radius": p.radius});
    json!({
        "kind": "config",
        "scenario": scenario,
        "repeat": args.repeat,
        "converged_sqp": {"max_iter": CONVERGED_SQP.0, "tolerance": CONVERGED_SQP.1},
        "ts": cfg.ts,
        "horizon": cfg.horizon,
        "dh": {
            "a": cfg.dh.a, "d": cfg.dh.d, "alpha": cfg.dh.alpha,
            "theta_offset": cfg.dh.theta_offset,
        },
        "weight_pose": cfg.weight_pose,
        "weight_speed": cfg.weight_speed,
        "weight_accel": cfg.weight_accel,
        "accel_limit": cfg.accel_limit,
        "speed_limit": cfg.speed_limit,
        "joint_lower": joints(&cfg.joint_lower),
        "joint_upper": joints(&cfg.joint_upper),
        "min_manipulability": cfg.min_manipulability,
        "reference_radius": cfg.reference_radius,
        "planes": cfg.planes.iter()
            .map(|p| json!({"normal": p.normal().as_slice(), "offset": p.offset()}))
            .collect::<Vec<_>>(),
        "type1_points": cfg.type1_points.iter().map(point).collect::<Vec<_>>(),
        "ellipsoids": cfg.ellipsoids.iter()
            .map(|e| {
                let m = e.shape();
                let rows: Vec<[f64; 3]> =
                    (0..3).map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]]).collect();
                json!({"center": e.center().as_slice(), "shape": rows})
            })
            .collect::<Vec<_>>(),
        "type2_points": cfg.type2_points.iter().map(point).collect::<Vec<_>>(),
        "interval_checks": cfg.interval_checks,
        "slack_l1": cfg.slack_l1,
        "slack_l2": cfg.slack_l2,
        "sqp_iterations": cfg.sqp_iterations,
        "sqp_tolerance": cfg.sqp_tolerance,
        "max_step_halvings": cfg.max_step_halvings,
        "qp_max_iterations": cfg.qp.max_iterations,
        "qp_budget": cfg.qp_budget,
    })
}
