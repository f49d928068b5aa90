//! `teleop sim`: the closed loop without hardware, with its summary, log and plots.

use crate::cli::ros2;
use crate::cli::view::{LiveView, ViewFlags};
use crate::interrupt::{Interrupt, Interrupts};
use crate::live::config::{MAX_PLACEMENT_M, MAX_SCALE, MIN_SCALE};
use crate::pacing::Pacing;
use crate::plot::{figure, Panel, Series};
use crate::qp_format::record_of;
use crate::scenario::default_shoulder;
use crate::scenario::{start_pose, PaperScenario, SampledScenario, Scenario};
use crate::sim::{run, SimArm, SimOptions, StepRecord};
use crate::view::{recording, Scene};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use teleop_core::mpc::MpcQpSolver;
use teleop_core::types::Vec3;

/// Runs the MPC in closed loop on a simulated UR5 (a lagging, acceleration-limited velocity
/// servo) following a hand reference, and writes `summary.json`, `log.csv` and SVG plots
/// (like the paper's Figs. 3–6) into `--out`. Ctrl-C ends the run early; what was simulated
/// is still written. The exit status is an error, with the files still written, when any
/// control step failed (no fresh plan) or the QP export could not be written.
#[derive(Args, Debug)]
pub struct SimArgs {
    /// `paper` (the built-in pick-and-place case study) or a CSV file with the header
    /// `t,px,py,pz,qw,qx,qy,qz` (hand pose in the robot base frame, m and unit quaternion).
    #[arg(long, default_value = "paper", value_name = "NAME|FILE.csv")]
    pub scenario: String,
    /// Recorded human motion instead (CSV `t,px,py,pz,qw,qx,qy,qz`, wrist relative to the
    /// shoulder, as in the mocap data set), mapped onto the robot by --scale, --shoulder and
    /// --heading; its orientation is taken relative to the first frame.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "scenario")]
    pub mocap: Option<PathBuf>,
    /// Scale from the operator's arm to the robot (--mocap only; 0.1 to 10, default 1.7).
    #[arg(long, value_name = "S")]
    pub scale: Option<f64>,
    /// Operator's shoulder in the robot base frame, `x,y,z` (m, each within 3 m of the
    /// base; mocap only). Default: the paper's, the robot's shoulder raised by half of
    /// link 2.
    #[arg(long, value_name = "x,y,z", allow_hyphen_values = true)]
    pub shoulder: Option<String>,
    /// Direction the operator faces (deg, mocap only): the angle about the base z axis from
    /// the base x axis to the recording's forward direction. Default 0 (facing along x).
    #[arg(long, value_name = "DEG", allow_hyphen_values = true)]
    pub heading: Option<f64>,
    /// Simulated time (s), from one control step (0.1) to a day (86400). Default: the
    /// scenario's length (two cycles for `paper`).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Output folder (created if missing; checked to be writable before the run).
    #[arg(long, default_value = "out/sim", value_name = "DIR")]
    pub out: PathBuf,
    /// Also write every QP the SQP solves, in the `teleop qp` format, to FILE (should that
    /// fail, the summary, log and plots are still written, and the exit status is an error).
    #[arg(long, value_name = "FILE")]
    pub export_qps: Option<PathBuf>,
    /// Where the simulated UR5 runs: `emulator` (a UR emulator on loopback, driven through
    /// the UR client in wall time: the live code path) or `in-process` (simulated time,
    /// deterministic and faster than real time).
    #[arg(long, value_enum, default_value_t = ArmChoice::Emulator)]
    pub arm: ArmChoice,
    /// Controller software version the emulator reports (`--arm emulator` only): 1.8 (CB2),
    /// 3.2 (CB3, real-time interface at 125 Hz) or 5.9 (e-Series, RTDE at 500 Hz; the
    /// default).
    #[arg(long, value_name = "VERSION")]
    pub ur_version: Option<String>,
    /// Send the plan's first input as it is, without the command guard (which bounds it
    /// and cuts it back when the arm could not brake clear after it): to see what the
    /// guard does. Logged as `passed` in `log.csv`'s `guard` column.
    #[arg(long)]
    pub no_guard: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// The live 3D view (`--view`, `--view-port`, `--view-bind`).
    #[command(flatten)]
    pub view: ViewFlags,
    /// Join ROS 2 as the node `teleop` (domain `ROS_DOMAIN_ID`): publish /joint_states,
    /// /teleop/tool_pose, /teleop/reference, /teleop/plan, /teleop/obstacles and
    /// /diagnostics at every control sample. An in-process simulation then runs in real
    /// time.
    #[arg(long)]
    pub ros2: bool,
}

/// `--arm`: where the simulated UR5 runs.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmChoice {
    /// A UR emulator on loopback, through the UR client (wall time).
    Emulator,
    /// In this process (simulated time).
    InProcess,
}

/// The simulated arm the arguments ask for.
fn sim_arm(args: &SimArgs) -> Result<SimArm> {
    match (args.arm, &args.ur_version) {
        (ArmChoice::InProcess, None) => Ok(SimArm::InProcess),
        (ArmChoice::InProcess, Some(_)) => {
            bail!("--ur-version is the emulator's: it needs --arm emulator")
        }
        (ArmChoice::Emulator, version) => Ok(SimArm::Emulator(
            teleop_ur_emulator::emulated_version(version.as_deref().unwrap_or("5.9"))?,
        )),
    }
}

/// Longest `--duration` (s): a day of simulated time.
const MAX_DURATION_S: f64 = 86_400.0;

/// `--duration d` if it lies from one control step `ts` to a day (s), or why not.
pub(crate) fn checked_duration(d: f64, ts: f64) -> Result<f64> {
    if d.is_finite() && (ts..=MAX_DURATION_S).contains(&d) {
        Ok(d)
    } else {
        bail!(
            "--duration must be a number of seconds from one control step ({ts}) to a day \
             ({MAX_DURATION_S})"
        )
    }
}

/// The scenario the arguments ask for.
pub fn load_scenario(args: &SimArgs) -> Result<Box<dyn Scenario>> {
    if let Some(path) = &args.mocap {
        let scale = args.scale.unwrap_or(1.7);
        if !(scale.is_finite() && (MIN_SCALE..=MAX_SCALE).contains(&scale)) {
            bail!(
                "--scale must be a number from {MIN_SCALE} to {MAX_SCALE} (the robot's reach \
                 over the operator's arm)"
            );
        }
        let shoulder = match &args.shoulder {
            Some(s) => {
                Vec3::from(crate::numbers::parse_array::<3>(s).context("--shoulder takes x,y,z")?)
            }
            None => default_shoulder(),
        };
        if !shoulder.iter().all(|c| c.abs() <= MAX_PLACEMENT_M) {
            bail!(
                "--shoulder must be x,y,z in metres, each within {MAX_PLACEMENT_M} m of the \
                 robot's base"
            );
        }
        let heading = args.heading.unwrap_or(0.0);
        if !(heading.is_finite() && heading.abs() <= 360.0) {
            bail!("--heading must be an angle in degrees from -360 to 360");
        }
        let clip = SampledScenario::from_csv(path)?;
        return Ok(Box::new(clip.mapped_with_heading(
            scale,
            shoulder,
            heading.to_radians(),
            &start_pose().orientation,
        )));
    }
    if args.scale.is_some() || args.shoulder.is_some() || args.heading.is_some() {
        bail!("--scale, --shoulder and --heading map a recorded motion: they need --mocap");
    }
    match args.scenario.as_str() {
        "paper" => Ok(Box::new(PaperScenario::new())),
        file if file.ends_with(".csv") => Ok(Box::new(SampledScenario::from_csv(Path::new(file))?)),
        other => bail!("unknown scenario `{other}`: use `paper` or a .csv file"),
    }
}

/// Runs `teleop sim`.
pub fn run_cli(args: &SimArgs) -> Result<()> {
    let scenario = load_scenario(args)?;
    let mut options = SimOptions {
        guard: !args.no_guard,
        ..Default::default()
    };
    let ts = options.mpc.ts;
    let duration = match args.duration {
        Some(d) => checked_duration(d, ts)?,
        None => {
            let d = scenario.duration();
            if !(d.is_finite() && (ts..=MAX_DURATION_S).contains(&d)) {
                bail!(
                    "scenario {} lasts {d} s (its last time): give --duration, from {ts} to \
                     {MAX_DURATION_S} s",
                    scenario.name()
                );
            }
            d
        }
    };
    options.duration = duration;
    options.arm = sim_arm(args)?;
    options.checks_per_step = options.arm.checks_per_step(ts);
    create_out_folder(&args.out)?;
    // Ctrl-C ends the run early, and what was simulated is still written.
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let mut interrupts = Interrupts::default();
        if let Err(e) = ctrlc::set_handler(move || match interrupts.on_interrupt(Instant::now()) {
            Interrupt::End => {
                stop.store(true, Ordering::SeqCst);
                eprintln!(
                    "interrupt: ending the simulation and writing what it has (again to exit at once)"
                );
            }
            Interrupt::Repeated => {}
            Interrupt::Exit => std::process::exit(130),
        }) {
            log::debug!("no Ctrl-C handler for sim: {e}");
        }
    }
    options.stop = Some(stop);
    // Every run is recorded for `teleop view`; with --view it is also shown live, with
    // --ros2 published, and an in-process run then keeps wall time.
    let scene = Scene::of_mpc(&options.mpc, "UR5");
    let (_ros_node, ros_sinks) = ros2::attach(args.ros2, &scene, ros2::Inputs::default())?;
    let view = LiveView::start(
        &args.view,
        scene,
        &args.out.join(recording::FILE_NAME),
        true,
        ros_sinks,
    )?;
    options.view = Some(view.tap());
    if (args.view.view || args.ros2) && options.arm == SimArm::InProcess {
        options.pacing = Pacing::Live;
        log::info!("the in-process arm runs in real time, {duration:.0} s, to be watched");
    }
    if options.arm != SimArm::InProcess {
        log::info!("the arm runs in a UR emulator on loopback: {duration:.0} s of wall time");
    }
    let steps = (duration / options.mpc.ts).round() as u64;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(steps)
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} steps {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("sim {}", scenario.name()));
    let mut export = match &args.export_qps {
        Some(path) => Some(BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    let mut export_error: Option<std::io::Error> = None;
    let mut qp_count = 0usize;
    let mut on_qp = |solver: &MpcQpSolver| {
        if let Some(w) = export.as_mut() {
            qp_count += 1;
            let record = record_of(solver, format!("sim-{qp_count}"));
            if let Err(e) = writeln!(w, "{}", record.to_json()) {
                export_error.get_or_insert(e);
            }
        }
    };
    let result = run(
        scenario.as_ref(),
        &options,
        |r: &StepRecord| {
            bar.inc(1);
            if r.t.fract() < 1e-9 || (r.t * 10.0).round() as u64 % 50 == 0 {
                bar.set_message(format!("t = {:.0} s, solve {:.0} µs", r.t, r.solve_us));
            }
        },
        &mut on_qp,
    )?;
    bar.finish_and_clear();
    options.view = None;
    // A recording that could not be written is reported after the results are written.
    let view_result = view.finish();
    // The QP export's failure is reported after the results are written.
    let export_result = match (export_error, export) {
        (Some(e), _) => Err(e),
        (None, Some(mut w)) => w.flush().map(|()| log::info!("wrote {qp_count} QPs")),
        (None, None) => Ok(()),
    };
    let summary_path = args.out.join("summary.json");
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&result.summary)? + "\n",
    )
    .with_context(|| format!("cannot write {}", summary_path.display()))?;
    crate::sim::write_log(&args.out.join("log.csv"), &result.log)?;
    write_plots(&args.out, &result.log, &options)?;
    let s = &result.summary;
    let mut out = std::io::stdout().lock();
    // A closed pipe (`| head`) is not an error worth a panic: the files are written.
    let tracking = match (s.tracking_rmse_pos_m, s.tracking_rmse_rot_deg) {
        (Some(pos), Some(rot)) => format!(
            "tracking RMSE {:.1} mm / {:.2}° over {} steps of feasible reference",
            pos * 1e3,
            rot,
            s.tracking_steps
        ),
        _ => format!(
            "no stretch of feasible reference (tracking RMSE over all steps {:.0} mm)",
            s.tracking_rmse_pos_all_m * 1e3
        ),
    };
    let _ = writeln!(
        out,
        "{}: {} steps; {tracking}; lowest table z {:.4} m; lowest δ {:.3}; solve µs mean {:.0} p99 {:.0} max {:.0}; deadline misses {}; work budget spent {}",
        s.scenario, s.steps,
        s.min_type1_z_m, s.min_type2_delta, s.solve_us.mean, s.solve_us.p99, s.solve_us.max, s.deadline_misses,
        s.work_budget_steps
    );
    if s.interrupted {
        let _ = writeln!(
            out,
            "interrupted: the figures cover the first {} steps",
            s.steps
        );
    }
    if s.failed_steps > 0 {
        let _ = writeln!(
            out,
            "{} of {} control steps failed (their status is in log.csv)",
            s.failed_steps, s.steps
        );
    }
    let _ = writeln!(out, "wrote {}", args.out.display());
    view_result?;
    if let Some(path) = &args.export_qps {
        export_result.with_context(|| {
            format!(
                "writing --export-qps {} (the summary, log and plots are written)",
                path.display()
            )
        })?;
    }
    verdict(s)
}

/// The exit status of a run that wrote `summary`: an error if any control step failed (no
/// fresh plan: the arm ran on the previous ones meanwhile, so the figures are not the
/// controller's result).
fn verdict(summary: &crate::sim::Summary) -> Result<()> {
    let s = summary;
    if s.steps > 0 && s.failed_steps == s.steps {
        bail!("every control step failed: the reference or the state is not usable");
    }
    if s.failed_steps > 0 {
        bail!(
            "{} of {} control steps failed, and the arm ran on the previous plans meanwhile: \
             the figures are no result (the files are written; the statuses are in log.csv)",
            s.failed_steps,
            s.steps
        );
    }
    Ok(())
}

/// Creates the output folder `dir` if missing and checks that it can be written into,
/// before the run, so that no result is lost at its end.
fn create_out_folder(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        bail!(
            "--out must name a folder, and {} is a file: give a folder (it is created if \
             missing)",
            dir.display()
        );
    }
    if let Err(e) = std::fs::create_dir_all(dir) {
        // A file in the way further up the path gives the same OS error as above.
        let blocked = dir.ancestors().skip(1).find(|a| a.exists() && !a.is_dir());
        match blocked {
            Some(file) => bail!(
                "cannot create the folder {}: {} is a file",
                dir.display(),
                file.display()
            ),
            None => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
        }
    }
    check_writable(dir)
}

/// Fails unless a file can be created in `dir` (found out before a long run, not after).
fn check_writable(dir: &Path) -> Result<()> {
    let probe = dir.join(".teleop-sim-write-check");
    std::fs::write(&probe, b"").with_context(|| format!("cannot write into {}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

fn mk(v: &[(String, Vec<f64>)]) -> Vec<Series<'_>> {
    v.iter()
        .map(|(l, s)| Series {
            label: l.clone(),
            values: s,
        })
        .collect()
}

fn write_plots(dir: &Path, log: &[StepRecord], options: &SimOptions) -> Result<()> {
    let cfg = &options.mpc;
    let t: Vec<f64> = log.iter().map(|r| r.t).collect();
    let col = |f: &dyn Fn(&StepRecord) -> f64| -> Vec<f64> { log.iter().map(f).collect() };
    let u: Vec<Vec<f64>> = (0..6).map(|i| col(&|r| r.u[i])).collect();
    let qd: Vec<Vec<f64>> = (0..6).map(|i| col(&|r| r.theta_dot[i])).collect();
    let series = |v: &[Vec<f64>], name: &str| -> Vec<(String, Vec<f64>)> {
        v.iter()
            .enumerate()
            .map(|(i, s)| (format!("{name}{}", i + 1), s.clone()))
            .collect()
    };
    let u_s = series(&u, "u");
    let qd_s = series(&qd, "θ̇");
    let theta4 = col(&|r| r.theta[3]);
    let theta5 = col(&|r| r.theta[4]);
    let det = col(&|r| r.det_j);
    figure(
        &dir.join("fig3_joints.svg"),
        &t,
        &[
            Panel {
                title: "joint accelerations u (rad/s²)".into(),
                series: mk(&u_s),
                bounds: vec![-cfg.accel_limit, cfg.accel_limit],
            },
            Panel {
                title: "joint speeds θ̇ (rad/s)".into(),
                series: mk(&qd_s),
                bounds: vec![-cfg.speed_limit, cfg.speed_limit],
            },
            Panel {
                title: "θ4 (rad)".into(),
                series: vec![Series {
                    label: "θ4".into(),
                    values: &theta4,
                }],
                bounds: vec![cfg.joint_lower[3], cfg.joint_upper[3]],
            },
            Panel {
                title: "θ5 (rad)".into(),
                series: vec![Series {
                    label: "θ5".into(),
                    values: &theta5,
                }],
                bounds: vec![cfg.joint_lower[4], cfg.joint_upper[4]],
            },
            Panel {
                title: "manipulability |det J| (m³)".into(),
                series: vec![Series {
                    label: "|det J|".into(),
                    values: &det,
                }],
                bounds: vec![cfg.min_manipulability],
            },
        ],
    )?;
    let n1 = log.first().map(|r| r.type1_z.len()).unwrap_or(0);
    let n2 = log.first().map(|r| r.type2_delta.len()).unwrap_or(0);
    let mut z_s: Vec<(String, Vec<f64>)> = (0..n1)
        .map(|i| (format!("z(p{})", i + 1), col(&|r| r.type1_z[i])))
        .collect();
    z_s.push(("z̄ (perfect tracking)".into(), col(&|r| r.ref_z)));
    let mut d_s: Vec<(String, Vec<f64>)> = (0..n2)
        .map(|i| (format!("δ{}", i + 1), col(&|r| r.type2_delta[i])))
        .collect();
    d_s.push((
        "δ̄ (perfect tracking)".into(),
        col(&|r| r.ref_delta.min(5.0)),
    ));
    let z_bound = cfg.type1_points.first().map(|p| p.radius).unwrap_or(0.0);
    figure(
        &dir.join("fig4_obstacles.svg"),
        &t,
        &[
            Panel {
                title: "Type-1 test points: z (m)".into(),
                series: mk(&z_s),
                bounds: vec![z_bound],
            },
            Panel {
                title: "Type-2 test points: δ (reference clipped at 5)".into(),
                series: mk(&d_s),
                bounds: vec![1.0],
            },
        ],
    )?;
    let names = ["px (m)", "py (m)", "pz (m)", "qw", "qx", "qy", "qz"];
    let pose: Vec<(Vec<f64>, Vec<f64>)> = (0..7)
        .map(|i| (col(&|r| r.ee[i]), col(&|r| r.reference[i])))
        .collect();
    let panels: Vec<Panel> = (0..7)
        .map(|i| Panel {
            title: format!("end effector {} against the reference", names[i]),
            series: vec![
                Series {
                    label: "robot".into(),
                    values: &pose[i].0,
                },
                Series {
                    label: "reference".into(),
                    values: &pose[i].1,
                },
            ],
            bounds: vec![],
        })
        .collect();
    figure(&dir.join("fig5_pose.svg"), &t, &panels)?;
    let solve = col(&|r| r.solve_us);
    figure(
        &dir.join("fig6_solve_time.svg"),
        &t,
        &[Panel {
            title: "MPC computation time per sample (µs)".into(),
            series: vec![Series {
                label: "solve".into(),
                values: &solve,
            }],
            bounds: vec![],
        }],
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Summary;

    /// 49 of 80 steps `invalid_input` (what a scale of 1e308 once gave) is no result.
    #[test]
    fn a_run_with_failed_steps_exits_with_an_error() {
        let ok = Summary {
            steps: 80,
            ..Default::default()
        };
        assert!(verdict(&ok).is_ok());
        for failed in [1, 49, 80] {
            let s = Summary {
                failed_steps: failed,
                ..ok.clone()
            };
            let e = verdict(&s).unwrap_err().to_string();
            assert!(e.contains("failed"), "{e}");
        }
    }
}
