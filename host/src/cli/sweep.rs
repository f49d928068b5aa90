//! `teleop sweep`: the recorded motions from many operator placements, in process, with
//! the constraint figures per clip and overall and the worst placements to rerun.

use crate::sweep::{
    placements, sweep, SweepOptions, SweepRun, HEADING_SPREAD_DEG, SCALE_RANGE, SHOULDER_OFFSET_M,
};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Replays recorded arm motions on the in-process simulated UR5 from many operator
/// placements (shoulder within ±0.15 m horizontally and ±0.10 m vertically of the default,
/// heading within ±35° of facing the computer case, scale 1.4–1.7, drawn from --seed), and
/// prints per clip and overall the lowest table clearance z, the lowest case δ, the peak
/// joint speed and acceleration, the time in violation and the deadline misses, then the
/// worst placements as `teleop sim` commands that rerun them alone.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// Recorded motions (CSV `t,px,py,pz,qw,qx,qy,qz`, wrist relative to the shoulder).
    /// Default: the four clips in `tests/data/mocap` (run from the repository).
    #[arg(value_name = "CLIP.csv")]
    pub clips: Vec<PathBuf>,
    /// Placements, each run with every clip (1 to 100000).
    #[arg(long, default_value_t = 200, value_name = "N")]
    pub placements: usize,
    /// Seed of the placements: the same seed gives the same placements.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub seed: u64,
    /// Simulated time per run (s, at least one control step). Default: each clip's length.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Runs at the same time. Default: the machine's CPUs.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Worst placements listed, by lowest z and by lowest δ each.
    #[arg(long, default_value_t = 5, value_name = "K")]
    pub worst: usize,
    /// Also write every run's placement and `summary.json` figures to FILE, one JSON
    /// object a line.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Run without the command guard (see `teleop sim --no-guard`).
    #[arg(long)]
    pub no_guard: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The recorded clips of the repository, used when none are given.
const DEFAULT_CLIPS: [&str; 4] = [
    "tests/data/mocap/cmu_02_05_punch_strike_reach.csv",
    "tests/data/mocap/cmu_02_06_bend_scoop_lift.csv",
    "tests/data/mocap/cmu_02_10_wash_self.csv",
    "tests/data/mocap/cmu_06_14_crossover_dribble_shoot.csv",
];

/// Most placements of one sweep.
const MAX_PLACEMENTS: usize = 100_000;

/// Runs `teleop sweep`.
pub fn run(args: &SweepArgs) -> Result<()> {
    let clips: Vec<PathBuf> = if args.clips.is_empty() {
        DEFAULT_CLIPS.iter().map(PathBuf::from).collect()
    } else {
        args.clips.clone()
    };
    if let Some(missing) = clips.iter().find(|c| !c.is_file()) {
        bail!(
            "no recorded motion at {} (give CLIP.csv files, or run from the repository for \
             the default clips)",
            missing.display()
        );
    }
    if !(1..=MAX_PLACEMENTS).contains(&args.placements) {
        bail!("--placements must be from 1 to {MAX_PLACEMENTS}");
    }
    let ts = crate::sim::SimOptions::default().mpc.ts;
    let duration = args
        .duration
        .map(|d| crate::cli::sim::checked_duration(d, ts))
        .transpose()?;
    let threads = match args.threads {
        Some(0) => bail!("--threads must be 1 or more"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let mut json = match &args.json {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    let options = SweepOptions {
        clips,
        placements: placements(args.placements, args.seed),
        duration,
        threads,
        guard: !args.no_guard,
    };
    let total = options.clips.len() * options.placements.len();
    log::info!(
        "sweep: {} clips × {} placements (seed {}; shoulder within ±{:.2}/±{:.2}/±{:.2} m of \
         the default, heading ±{HEADING_SPREAD_DEG}° of facing the case, scale {}–{}), {threads} \
         at a time",
        options.clips.len(),
        options.placements.len(),
        args.seed,
        SHOULDER_OFFSET_M[0],
        SHOULDER_OFFSET_M[1],
        SHOULDER_OFFSET_M[2],
        SCALE_RANGE[0],
        SCALE_RANGE[1],
    );
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total as u64).with_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} (eta {eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    };
    let runs = sweep(&options, |_| bar.inc(1))?;
    bar.finish_and_clear();
    if let Some(w) = &mut json {
        for r in &runs {
            let line = serde_json::json!({
                "clip": r.clip.display().to_string(),
                "shoulder": [r.placement.shoulder[0], r.placement.shoulder[1], r.placement.shoulder[2]],
                "heading_deg": r.placement.heading_deg,
                "scale": r.placement.scale,
                "summary": r.summary,
            });
            writeln!(w, "{line}")?;
        }
        w.flush().context("writing the sweep's JSON lines")?;
    }
    let mut out = std::io::stdout().lock();
    let extra = if args.no_guard { " --no-guard" } else { "" };
    report(&mut out, &options.clips, &runs, args.worst, extra)?;
    Ok(())
}

/// Prints the sweep's figures per clip and overall, and its `worst` runs as `teleop sim`
/// commands (with `extra` appended: the flags the sweep ran with).
fn report(
    out: &mut impl Write,
    clips: &[PathBuf],
    runs: &[SweepRun],
    worst: usize,
    extra: &str,
) -> Result<()> {
    writeln!(
        out,
        "{:<40} {:>5} {:>9} {:>8} {:>9} {:>9} {:>11} {:>7} {:>7}",
        "clip",
        "runs",
        "lowest z",
        "lowest δ",
        "peak |θ̇|",
        "peak |θ̈|",
        "violated s",
        "misses",
        "failed"
    )?;
    for clip in clips {
        let of_clip: Vec<&SweepRun> = runs.iter().filter(|r| &r.clip == clip).collect();
        row(out, &clip_name(clip), &of_clip)?;
    }
    row(out, "all", &runs.iter().collect::<Vec<_>>())?;
    let lowest_z = |r: &SweepRun| r.summary.min_type1_z_m;
    let lowest_delta = |r: &SweepRun| r.summary.min_type2_delta;
    for (what, key) in [
        ("table z", &lowest_z as &dyn Fn(&SweepRun) -> f64),
        ("δ", &lowest_delta),
    ] {
        let mut sorted: Vec<&SweepRun> = runs.iter().collect();
        sorted.sort_by(|a, b| key(a).total_cmp(&key(b)));
        writeln!(
            out,
            "\nworst placements by lowest {what} (rerun with teleop sim):"
        )?;
        for r in sorted.iter().take(worst) {
            worst_line(out, r, extra)?;
        }
    }
    Ok(())
}

fn clip_name(clip: &Path) -> String {
    clip.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| clip.display().to_string())
}

/// One line of the table: the worst of `runs` in every column.
fn row(out: &mut impl Write, name: &str, runs: &[&SweepRun]) -> Result<()> {
    let worst = |f: fn(&SweepRun) -> f64, lowest: bool| {
        runs.iter().map(|r| f(r)).fold(
            if lowest {
                f64::INFINITY
            } else {
                f64::NEG_INFINITY
            },
            |a, b| if lowest { a.min(b) } else { a.max(b) },
        )
    };
    writeln!(
        out,
        "{:<40} {:>5} {:>9.4} {:>8.4} {:>9.3} {:>9.3} {:>11.2} {:>7} {:>7}",
        name,
        runs.len(),
        worst(|r| r.summary.min_type1_z_m, true),
        worst(|r| r.summary.min_type2_delta, true),
        worst(|r| r.summary.max_joint_speed, false),
        worst(|r| r.summary.max_plant_accel, false),
        runs.iter().map(|r| r.time_in_violation()).sum::<f64>(),
        runs.iter()
            .map(|r| r.summary.deadline_misses)
            .sum::<usize>(),
        runs.iter().map(|r| r.summary.failed_steps).sum::<usize>(),
    )?;
    Ok(())
}

fn worst_line(out: &mut impl Write, r: &SweepRun, extra: &str) -> Result<()> {
    writeln!(
        out,
        "  z {:.4}  δ {:.4}  teleop sim {}{extra}",
        r.summary.min_type1_z_m,
        r.summary.min_type2_delta,
        r.placement.sim_args(&r.clip)
    )?;
    Ok(())
}
