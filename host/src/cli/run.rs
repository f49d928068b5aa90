//! `teleop run --robot HOST --tracker PORT [--config FILE] [--dry-run]`: the live
//! controller. [`run_with`] does everything but build the controller and the tracker
//! link, which the caller passes in (the MPC and the serial tracker link live in their
//! own modules): config, real-time control thread, Ctrl-C, console re-arm, robot link
//! with reconnection, session log.

use crate::cli::ros2;
use crate::cli::view::{LiveView, ViewFlags};
use crate::interrupt::{Interrupt, Interrupts};
use crate::live::config::LiveConfig;
use crate::live::forecast::LinearForecaster;
use crate::live::mpc_controller::MpcController;
use crate::live::session_log::SessionLog;
use crate::live::tracker_source::{Calibration, Plausibility, TrackerPoseSource};
use crate::live::{Controller, Forecaster, LiveLoop, LoopOptions, Operator, PoseSource, RunStats};
use crate::rt;
use crate::view::Scene;
use anyhow::{bail, Context};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use teleop_tracker_host::TrackerLink;
use teleop_ur::client::{ClientConfig, CommandPath, ReconnectingClient};

/// Run the controller on a real (or emulated) UR arm, following the tracked hand.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Robot controller host name or address.
    #[arg(long)]
    pub robot: String,
    /// Serial port of the arm tracker (e.g. /dev/ttyACM0); needed unless `--pose-source
    /// ros2`.
    #[arg(long, required_if_eq("pose_source", "tracker"))]
    pub tracker: Option<String>,
    /// Where the hand pose comes from: `tracker` (the arm tracker on --tracker) or `ros2`
    /// (`/teleop/target_pose`, geometry_msgs/PoseStamped in `base_link`, from any ROS 2
    /// device; implies --ros2). A silent source stops the arm either way.
    #[arg(long, value_enum, default_value_t = PoseSourceChoice::Tracker)]
    pub pose_source: PoseSourceChoice,
    /// Join ROS 2 as the node `teleop` (domain `ROS_DOMAIN_ID`): publish the arm, the plan,
    /// the obstacles and the diagnostics, and serve /teleop/arm and /teleop/disarm
    /// (std_srvs/Trigger).
    #[arg(long)]
    pub ros2: bool,
    /// Baud rate of the tracker's serial port (1200 to 4000000).
    #[arg(long, default_value_t = 460_800,
          value_parser = clap::value_parser!(u32).range(1200..=4_000_000))]
    pub tracker_baud: u32,
    /// The operator's arm for the tracker (a TOML file: segment lengths, optionally the
    /// IMUs' mounting and the pot's map; see `docs/interfaces.md`), told to it every time
    /// its port opens. Default: the tracker image's own.
    #[arg(long, value_name = "FILE")]
    pub tracker_arm: Option<PathBuf>,
    /// TOML configuration (see config/teleop.example.toml); defaults to the paper's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Compute everything but send no command to the robot.
    #[arg(long)]
    pub dry_run: bool,
    /// Session log CSV (default: `teleop-run-<unix time>.csv` in the current directory).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Added to the robot's standard ports (for an emulator started with --port-offset).
    #[arg(long, default_value_t = 0)]
    pub port_offset: u16,
    /// SCHED_FIFO priority of the control thread (1–99).
    #[arg(long, default_value_t = 80,
          value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: i32,
    /// CPU to pin the control thread to (default: the last one).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Arm at start instead of waiting for Enter on the console (the reference still
    /// blends from the tool's pose to the hand, see `[engage]` in the configuration).
    #[arg(long)]
    pub armed: bool,
    /// How speed commands reach the arm: `script` uploads one control program per
    /// session and feeds it the commands through RTDE registers (CB3 3.3+, e-Series; the
    /// program stops the arm by itself 50 ms after the host falls silent); `lines` sends
    /// one speedj line per sample (every controller; each line is a new program); `auto`
    /// takes `script` where the controller has RTDE and falls back to `lines`, with the
    /// controller's message, when it refuses the program.
    #[arg(long, default_value_t = CommandPath::Auto, value_name = "auto|script|lines")]
    pub command_path: CommandPath,
    /// The live 3D view (`--view`, `--view-port`, `--view-bind`); the run's recording is
    /// written beside the session log either way (`<log>.view.jsonl`, for `teleop view`).
    #[command(flatten)]
    pub view: ViewFlags,
}

/// `--pose-source`: where the live loop's hand pose comes from.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSourceChoice {
    /// The arm tracker on `--tracker`.
    Tracker,
    /// `/teleop/target_pose` on ROS 2.
    Ros2,
}

/// Loads and validates the configuration named by `args` (defaults if none).
pub fn load_config(args: &RunArgs) -> anyhow::Result<LiveConfig> {
    Ok(match &args.config {
        Some(p) => LiveConfig::load(p)?,
        None => LiveConfig::default(),
    })
}

/// Runs `teleop run`: the MPC of the configuration, the tracker on its serial port with
/// the configured calibration, the straight-line hand forecast, until Ctrl-C.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    // Arguments first, before the tracker and the robot are opened.
    check_cpu(args.cpu)?;
    robot_ports(args.port_offset)?;
    let config = load_config(args)?;
    let mpc = crate::live::mpc_config::mpc_config(&config)?;
    let controller = MpcController::new(mpc).map_err(|e| anyhow::anyhow!("config: {e}"))?;
    // A replugged tracker (its port failing or closing) is opened again; meanwhile the
    // tracker watchdog holds the arm.
    if args.pose_source == PoseSourceChoice::Ros2 {
        return run_ros2_target(args, config, controller);
    }
    let Some(port) = &args.tracker else {
        anyhow::bail!("--tracker PORT is needed with --pose-source tracker");
    };
    let tell = match &args.tracker_arm {
        Some(path) => crate::tracker_arm::encoded(&crate::tracker_arm::load(path)?),
        None => Vec::new(),
    };
    let link = TrackerLink::open_reopening_telling(port, args.tracker_baud, tell)?;
    let source = TrackerPoseSource::new(
        link,
        Calibration::new(&config.mapping),
        Plausibility::new(config.watchdog.tracker_timeout, config.control.ts),
    );
    run_with(
        args,
        config,
        controller,
        source,
        LinearForecaster::new(),
        ros2::Inputs::default(),
    )?;
    Ok(())
}

/// `teleop run --pose-source ros2`: the loop follows `/teleop/target_pose`.
#[cfg(feature = "ros2")]
fn run_ros2_target(
    args: &RunArgs,
    config: LiveConfig,
    controller: MpcController,
) -> anyhow::Result<()> {
    let (sink, source) = crate::ros2::target::target_channel();
    let extras = ros2::Inputs {
        operator: None,
        target: Some(sink),
    };
    run_with(
        args,
        config,
        controller,
        source,
        LinearForecaster::new(),
        extras,
    )?;
    Ok(())
}

#[cfg(not(feature = "ros2"))]
fn run_ros2_target(_: &RunArgs, _: LiveConfig, _: MpcController) -> anyhow::Result<()> {
    anyhow::bail!("--pose-source ros2: this teleop was built without the `ros2` feature")
}

/// What the operator types on the console, one line each (see [`console_command`]).
const CONSOLE_HELP: &str = "console: Enter engages (arms, and re-arms after every stop); \
h + Enter disengages (the arm stops and holds, move your hand freely, Enter engages \
again from there); q + Enter stops and exits";

/// An operator's console line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ConsoleCommand {
    /// Arm, or engage again.
    Engage,
    /// Disengage: stop and hold.
    Disengage,
    /// Controlled stop and exit.
    Stop,
}

/// The command a console line gives: an empty line engages, `h` / `hold` / `d` /
/// `disengage` disengages, `q` / `quit` / `stop` stops; anything else is none.
fn console_command(line: &str) -> Option<ConsoleCommand> {
    match line.trim().to_ascii_lowercase().as_str() {
        "" | "e" | "engage" | "arm" => Some(ConsoleCommand::Engage),
        "h" | "hold" | "d" | "disengage" => Some(ConsoleCommand::Disengage),
        "q" | "quit" | "stop" => Some(ConsoleCommand::Stop),
        _ => None,
    }
}

/// Reads operator commands from standard input on a thread of its own; `announce` prints
/// the console's help first.
fn console(operator: Arc<Operator>, announce: bool) {
    if announce {
        eprintln!("press Enter to arm");
    }
    eprintln!("{CONSOLE_HELP}");
    std::thread::spawn(move || {
        let mut line = String::new();
        while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
            match console_command(&line) {
                Some(ConsoleCommand::Engage) => operator.arm.store(true, Ordering::SeqCst),
                Some(ConsoleCommand::Disengage) => operator.disengage.store(true, Ordering::SeqCst),
                Some(ConsoleCommand::Stop) => operator.stop.store(true, Ordering::SeqCst),
                None => eprintln!(
                    "console: {:?} is not a command; {CONSOLE_HELP}",
                    line.trim()
                ),
            }
            line.clear();
        }
    });
}

/// The robot's primary, secondary, real-time and RTDE ports moved by `offset`.
fn robot_ports(offset: u16) -> anyhow::Result<[u16; 4]> {
    use teleop_ur::ports::{PRIMARY, REALTIME, RTDE, SECONDARY};
    let port = |base: u16| {
        base.checked_add(offset)
            .with_context(|| format!("--port-offset {offset} puts port {base} beyond 65535"))
    };
    Ok([
        port(PRIMARY)?,
        port(SECONDARY)?,
        port(REALTIME)?,
        port(RTDE)?,
    ])
}

/// Fails unless `cpu` (`--cpu`) is one of this machine's CPUs.
fn check_cpu(cpu: Option<usize>) -> anyhow::Result<()> {
    if let Some(c) = cpu {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        if c >= cpus {
            bail!("--cpu {c}: this machine has CPUs 0 to {}", cpus - 1);
        }
    }
    Ok(())
}

/// Runs the live loop with `config` (validated), `controller`, `source` and `forecaster`
/// until Ctrl-C.
pub fn run_with<C, P, F>(
    args: &RunArgs,
    config: LiveConfig,
    controller: C,
    source: P,
    forecaster: F,
    extras: ros2::Inputs,
) -> anyhow::Result<RunStats>
where
    C: Controller + Send + 'static,
    P: PoseSource + Send + 'static,
    F: Forecaster + Send + 'static,
{
    let log_path = args.log.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!("teleop-run-{t}.csv"))
    });
    let geometry = crate::live::mpc_config::mpc_config(&config)?;
    let log = SessionLog::create(&log_path, &geometry)
        .with_context(|| format!("creating the session log {}", log_path.display()))?;
    log::info!("session log: {}", log_path.display());
    let operator = Arc::new(Operator::default());
    {
        let op = operator.clone();
        let mut interrupts = Interrupts::default();
        ctrlc::set_handler(move || match interrupts.on_interrupt(Instant::now()) {
            Interrupt::End => {
                op.stop.store(true, Ordering::SeqCst);
                eprintln!("interrupt: controlled stop (press Ctrl-C again to exit at once)");
            }
            Interrupt::Repeated => {}
            Interrupt::Exit => {
                eprintln!("second interrupt: exiting now");
                std::process::exit(130);
            }
        })
        .context("installing the Ctrl-C handler")?;
    }
    if args.armed {
        operator.arm.store(true, Ordering::SeqCst);
    }
    // The ROS 2 node (--ros2, --pose-source ros2) takes the operator's switches for its
    // services, and publishes the frames the view's worker makes.
    let wanted = args.ros2 || args.pose_source == PoseSourceChoice::Ros2;
    let mut inputs = extras;
    inputs.operator = Some(operator.clone());
    let (_ros_node, ros_sinks) = ros2::attach(wanted, &Scene::of_mpc(&geometry, "UR5"), inputs)?;
    // The recording beside the session log, and with --view the live page; a port in use
    // ends the run here, before the robot is driven.
    let view = LiveView::start(
        &args.view,
        Scene::of_mpc(&geometry, "UR5"),
        &recording_path(&log_path),
        false,
        ros_sinks,
    )?;
    let tap = view.tap();
    console(operator.clone(), !args.armed);
    check_cpu(args.cpu)?;
    let [primary_port, secondary_port, realtime_port, rtde_port] = robot_ports(args.port_offset)?;
    let client = ReconnectingClient::new(ClientConfig {
        primary_port,
        secondary_port,
        realtime_port,
        rtde_port,
        stale_after: Duration::from_secs_f64(config.watchdog.robot_stale),
        // A dry run sends nothing, not even the control program.
        command_path: if args.dry_run {
            CommandPath::Lines
        } else {
            args.command_path
        },
        stop_decel: config.limits.accel,
        ..ClientConfig::new(args.robot.clone())
    });
    let (prio, cpu, dry_run) = (args.rt_priority, args.cpu, args.dry_run);
    if dry_run {
        log::warn!("dry run: no command will be sent to the robot");
    }
    let handle = std::thread::Builder::new()
        .name("teleop-control".into())
        .spawn(move || {
            let st = rt::make_current_thread_realtime(prio, cpu);
            log::info!(
                "control thread: SCHED_FIFO {}, memory locked {}, CPU {:?}",
                st.fifo,
                st.locked,
                st.cpu
            );
            let mut lp = LiveLoop::new(
                config,
                controller,
                source,
                forecaster,
                client,
                LoopOptions {
                    operator,
                    log: Some(log),
                    dry_run,
                    view: Some(tap),
                },
            );
            lp.run(None)
        })
        .context("starting the control thread")?;
    let stats = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
    log::info!("run ended: {stats:?}");
    view.finish()?;
    Ok(stats)
}

/// The recording of the run whose session log is `log`: beside it, `<log stem>.view.jsonl`.
fn recording_path(log: &Path) -> PathBuf {
    let stem = log
        .file_stem()
        .map_or_else(|| "teleop-run".into(), |s| s.to_string_lossy());
    log.with_file_name(format!("{stem}.view.jsonl"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn console_lines_name_their_commands() {
        assert_eq!(console_command("\n"), Some(ConsoleCommand::Engage));
        assert_eq!(console_command(" H \n"), Some(ConsoleCommand::Disengage));
        assert_eq!(
            console_command("disengage"),
            Some(ConsoleCommand::Disengage)
        );
        assert_eq!(console_command("q\n"), Some(ConsoleCommand::Stop));
        assert_eq!(console_command("jump"), None);
    }
}
