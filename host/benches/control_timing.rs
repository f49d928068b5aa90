//! Worst-case timing of the control step: the closed loop over the paper case study and the
//! recorded human motions, the control thread pinned to CPU 0 (SCHED_FIFO where allowed)
//! while CPU 1 runs a CPU-and-memory stress load. Prints, per scenario, the mean, median,
//! 99th percentile and maximum of the MPC computation per control step and the deadline
//! misses (steps longer than Ts = 100 ms) and steps over 2 ms; beside them the control
//! thread's CPU time per step and the hypervisor's steal during each scenario, and the
//! lowest table clearance the timed closed loop kept (so that no figure is bought with
//! safety).
//!
//! Every scenario is run several times (`--runs`, default 5), the scenarios taking turns,
//! with a pause between runs so that the kernel never throttles the real-time thread. The
//! commands are the same to the bit in every run, which is checked, so each control step
//! does the same work each time; each step's fastest run (`own`) bounds the computation's
//! cost from below, and every step over 2 ms is listed beside it.
//!
//! Each step over 2 ms is shown with what else happened meanwhile, from CPU 1: whether the
//! stress thread there stood still too (its clock readings, every 20 µs or so, a millisecond
//! or more apart) and which interrupts CPU 0 took (`/proc/interrupts` and `/proc/softirqs`,
//! read every millisecond). A step whose CPU time runs with the wall clock while CPU 0 took
//! only its timer ticks was stopped below the guest kernel, by the hypervisor.
//!
//! By default the steps run back to back, with caches and branch predictors warm from the
//! step before. `--paced` runs one step every Ts of wall time, as `teleop run` does: the
//! thread waits in between and, unless it rehearses the step just before (`--rehearse`),
//! the step starts cold, which on a virtual machine costs about twice the time.
//! `--alternate` measures that cost pair by pair: each run is two closed loops in which
//! every other step waits as live, the other phase in the second, so every step is timed
//! both ways within minutes, on a machine whose speed drifts from one minute to the next.
//!
//! `cargo bench -p teleop-host --bench control_timing [-- --no-stress] [--runs R]
//! [--paced | --alternate] [--rehearse] | [-- --empty-loop S [--no-stress]]`

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use teleop_host::cli::sim::default_shoulder;
use teleop_host::pacing::Pacing;
use teleop_host::rt::{
    make_current_thread_realtime, pin_current_thread, steal_ticks, thread_cpu_time,
};
use teleop_host::scenario::{start_pose, PaperScenario, SampledScenario, Scenario, RECORDED_CLIPS};
use teleop_host::sim::{run, SimOptions, TimeStats};

/// A stretch of wall time in which the stress thread on CPU 1 made no progress: evidence,
/// when it covers a long control step on CPU 0, that the whole virtual machine stood still.
struct Stall {
    /// When the thread last made progress before the stretch.
    start: Instant,
    /// When it made progress again.
    end: Instant,
    /// How far the thread's own CPU clock ran over the stretch: as far as the wall clock
    /// when the guest kernel ran nothing else on CPU 1 (a stop it cannot see, below it).
    cpu: Duration,
}

/// Shortest stretch without progress that the stress thread records as a [`Stall`]: about
/// fifty times a chunk of its work.
const STALL_MIN: Duration = Duration::from_millis(1);

/// Keeps one core busy with arithmetic and random writes over 64 MB (cache and memory
/// bandwidth pressure) until `stop` is set, recording every stretch of [`STALL_MIN`] or
/// more in which it made no progress.
fn stress(stop: Arc<AtomicBool>, cpu: usize, stalls: Arc<Mutex<Vec<Stall>>>) {
    if let Err(e) = pin_current_thread(cpu) {
        eprintln!("stress: cannot pin to CPU {cpu}: {e}");
    }
    let mut buffer = vec![0u64; 8 << 20];
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut last = Instant::now();
    let mut last_cpu = thread_cpu_time();
    while !stop.load(Ordering::Relaxed) {
        // A chunk of some 20 µs between clock readings.
        for _ in 0..200 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let i = (x as usize) % buffer.len();
            buffer[i] = buffer[i].wrapping_add(x);
        }
        let now = Instant::now();
        let now_cpu = thread_cpu_time();
        if now - last >= STALL_MIN {
            let cpu = match (last_cpu, now_cpu) {
                (Some(a), Some(b)) => b.saturating_sub(a),
                _ => Duration::ZERO,
            };
            let stall = Stall {
                start: last,
                end: now,
                cpu,
            };
            if let Ok(mut v) = stalls.lock() {
                v.push(stall);
            }
        }
        last = now;
        last_cpu = now_cpu;
    }
    std::hint::black_box(&buffer);
}

/// The interrupts CPU 0 took, read off `/proc/interrupts` and `/proc/softirqs` about every
/// millisecond from CPU 1: which of them came during a long control step.
#[derive(Default)]
struct InterruptLog {
    /// The counters' names (`LOC`, `CAL`, `softirq TIMER`, ...), in file order.
    names: Vec<String>,
    /// Each reading's time and the counters that rose since the one before (none, at
    /// times): (index into `names`, increase). Cleared after every closed-loop run, once
    /// its long steps are described.
    readings: Vec<(Instant, Vec<(usize, u64)>)>,
    /// When the watcher stopped reading (a counter line came or went): steps after it are
    /// not watched.
    stopped: Option<Instant>,
}

/// CPU 0's count of every interrupt and softirq, named, in file order; empty if the files
/// cannot be read (not Linux).
fn cpu0_interrupts() -> Vec<(String, u64)> {
    let mut counts = Vec::new();
    for (file, prefix) in [("/proc/interrupts", ""), ("/proc/softirqs", "softirq ")] {
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        let mut lines = text.lines();
        let cpus = lines.next().map_or(0, |h| h.split_whitespace().count());
        for line in lines {
            let mut fields = line.split_whitespace();
            let Some(name) = fields.next() else { continue };
            let per_cpu: Vec<u64> = fields.take(cpus).map_while(|f| f.parse().ok()).collect();
            // Lines with one number for the whole machine (ERR, MIS) are not CPU 0's.
            if cpus > 0 && per_cpu.len() == cpus {
                counts.push((
                    format!("{prefix}{}", name.trim_end_matches(':')),
                    per_cpu[0],
                ));
            }
        }
    }
    counts
}

/// Reads CPU 0's interrupt counts about every millisecond into `log` until `stop` is set.
fn watch_interrupts(stop: Arc<AtomicBool>, cpu: usize, log: Arc<Mutex<InterruptLog>>) {
    let _ = pin_current_thread(cpu);
    let mut last = cpu0_interrupts();
    if let Ok(mut l) = log.lock() {
        l.names = last.iter().map(|(name, _)| name.clone()).collect();
    }
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(1));
        let now = cpu0_interrupts();
        if now.len() != last.len() || now.is_empty() {
            // A line came or went: the indices no longer match.
            if let Ok(mut l) = log.lock() {
                l.stopped = Some(Instant::now());
            }
            break;
        }
        let rose: Vec<(usize, u64)> = now
            .iter()
            .zip(&last)
            .enumerate()
            .filter(|(_, (a, b))| a.1 > b.1)
            .map(|(i, (a, b))| (i, a.1 - b.1))
            .collect();
        // Kept even when nothing rose: a step with no reading over it was not watched.
        if let Ok(mut l) = log.lock() {
            l.readings.push((Instant::now(), rose));
        }
        last = now;
    }
}

/// When a control step of `wall_us` that ended by `end` started.
fn step_start(end: Instant, wall_us: f64) -> Instant {
    end.checked_sub(Duration::from_secs_f64(wall_us * 1e-6))
        .unwrap_or(end)
}

/// The interrupts CPU 0 took during a control step of `wall_us` that ended by `end`, give
/// or take the log's millisecond: `name ×count`, most first (`none`, or `not watched`).
fn interrupts_during(log: &InterruptLog, end: Instant, wall_us: f64) -> String {
    let start = step_start(end, wall_us);
    if log.names.is_empty() || log.stopped.is_some_and(|t| t < end) {
        return "not watched".into();
    }
    // A reading covers the millisecond or so before it.
    let to = end + Duration::from_micros(1500);
    let mut totals = vec![0u64; log.names.len()];
    let mut read = false;
    for (_, rose) in log
        .readings
        .iter()
        .filter(|(at, _)| *at > start && *at <= to)
    {
        read = true;
        for &(i, d) in rose {
            totals[i] += d;
        }
    }
    if !read {
        return "not read (the watcher on CPU 1 did not run meanwhile)".into();
    }
    let mut named: Vec<(u64, &str)> = totals
        .iter()
        .zip(&log.names)
        .filter(|(d, _)| **d > 0)
        .map(|(d, n)| (*d, n.as_str()))
        .collect();
    named.sort_by_key(|n| std::cmp::Reverse(n.0));
    if named.is_empty() {
        return "none".into();
    }
    named
        .iter()
        .map(|(d, n)| format!("{n} ×{d}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A control step over 2 ms and what CPU 1 saw meanwhile.
struct LongStep {
    /// Its index in the run.
    step: usize,
    /// Whether CPU 1 stood still over it with its CPU clock running on.
    cpu1_stopped: bool,
    /// What CPU 1's stress thread did meanwhile, in words.
    on_cpu1: String,
    /// CPU 0's interrupts over it, in words.
    interrupts: String,
}

/// Notes in `run` what CPU 1 saw during each of its steps over 2 ms, then empties the
/// interrupt log, so that it holds one run at most.
fn describe_long_steps(
    run: &mut Run,
    stalls: &Mutex<Vec<Stall>>,
    interrupts: &Mutex<InterruptLog>,
    stress_ran: bool,
) {
    let (Ok(stalls), Ok(mut log)) = (stalls.lock(), interrupts.lock()) else {
        return;
    };
    for (k, w) in run.wall.iter().enumerate().filter(|(_, w)| **w > 2000.0) {
        let (cpu1_stopped, on_cpu1) = cpu1_during(&stalls, run.ends[k], *w, stress_ran);
        run.long_steps.push(LongStep {
            step: k,
            cpu1_stopped,
            on_cpu1,
            interrupts: interrupts_during(&log, run.ends[k], *w),
        });
    }
    log.readings.clear();
}

/// What CPU 1 saw during a control step of `wall_us` that ended by `end`: whether it
/// stood still with its CPU clock running on, and in words.
fn cpu1_during(stalls: &[Stall], end: Instant, wall_us: f64, watched: bool) -> (bool, String) {
    let Some(s) = stall_during(stalls, end, wall_us) else {
        let words = if watched {
            "CPU 1 ran on"
        } else {
            "CPU 1 not watched"
        };
        return (false, words.into());
    };
    let (wall, cpu) = ((s.end - s.start).as_secs_f64(), s.cpu.as_secs_f64());
    let stopped = cpu >= 0.8 * wall;
    let words = if stopped {
        format!(
            "CPU 1 stood still {:.1} ms over it, its thread's CPU clock running on \
             ({:.1} ms): stopped below the guest kernel",
            wall * 1e3,
            cpu * 1e3
        )
    } else {
        format!(
            "CPU 1's stress thread made no progress for {:.1} ms over it, running {:.1} ms \
             of them (the guest ran something else there)",
            wall * 1e3,
            cpu * 1e3
        )
    };
    (stopped, words)
}

/// The longest of `stalls` that overlaps a control step of `wall_us` that ended by `end`
/// (its record reached the bench within a millisecond of the step's end).
fn stall_during(stalls: &[Stall], end: Instant, wall_us: f64) -> Option<&Stall> {
    let start = step_start(end, wall_us);
    let start = start.checked_sub(Duration::from_millis(1)).unwrap_or(start);
    stalls
        .iter()
        .filter(|s| s.start < end && s.end > start)
        .max_by_key(|s| s.end - s.start)
}

/// The share of CPU time stolen between two `/proc/stat` readings (%).
fn steal_share(before: Option<(u64, u64)>, after: Option<(u64, u64)>) -> Option<f64> {
    match (before, after) {
        (Some((s0, t0)), Some((s1, t1))) if t1 > t0 => {
            Some(100.0 * s1.saturating_sub(s0) as f64 / (t1 - t0) as f64)
        }
        _ => None,
    }
}

/// Stops the helper threads on CPU 1 (the stress load, the interrupt watcher) and waits
/// for them.
fn stop_helpers(stop: &AtomicBool, helpers: [Option<std::thread::JoinHandle<()>>; 2]) {
    stop.store(true, Ordering::Relaxed);
    for h in helpers.into_iter().flatten() {
        let _ = h.join();
    }
}

/// The CPU the control thread is pinned to (the stress load takes CPU 1).
const CONTROL_CPU: usize = 0;

/// What the command line asks for.
struct Args {
    /// Leave CPU 1 idle instead of running the stress load on it.
    no_stress: bool,
    /// Times each scenario is run.
    runs: usize,
    /// One control step every Ts of wall time, as the live loop runs, instead of back to
    /// back.
    paced: bool,
    /// Every other step paced, in two closed loops of opposite phase per run.
    alternate: bool,
    /// Rehearse each step shortly before it, as the live loop does.
    rehearse: bool,
    /// Instead of the scenarios, time an empty loop on the control thread for this long.
    empty_loop: Option<Duration>,
}

const USAGE: &str = "\
usage: cargo bench -p teleop-host --bench control_timing [-- OPTIONS]

  --no-stress   no stress load on CPU 1 (a quiet run; the interrupt watcher still reads
                /proc there every millisecond, except with --empty-loop)
  --runs R      run every scenario R times, the scenarios taking turns (default 5, or 1
                with --paced or --alternate; 1..=100); the `own` columns take each step's
                fastest run
  --paced       one control step every Ts (100 ms) of wall time, as `teleop run` steps,
                instead of back to back: the caches and predictors go cold in between, as
                they do live (1300 steps take 130 s a run)
  --alternate   pace every other step as --paced does and run the rest back to back, in
                two closed loops per run with opposite phases, and compare each step's
                paced time with its time back to back (a run takes about as long as a
                paced one: two loops, each waiting at half the steps)
  --rehearse    rehearse every step on the last state, untimed, as `teleop run` does
                (when paced: from 5 ms before the step, again and again while one more
                fits, the step then starting straight after the last), so that the step
                starts warm
  --empty-loop S
                instead of the scenarios, spin an empty loop on the control thread for S
                seconds (1..=3600, in half-second pieces 100 ms apart) and count the
                stretches it was stopped: what the machine takes from any step
  --help        this text";

/// Parses the arguments after `--`; `--bench`, which cargo adds, is ignored.
fn parse_args() -> Result<Option<Args>, String> {
    let mut args = Args {
        no_stress: false,
        runs: 0,
        paced: false,
        alternate: false,
        rehearse: false,
        empty_loop: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--bench" => {}
            "--no-stress" => args.no_stress = true,
            "--paced" => args.paced = true,
            "--alternate" => args.alternate = true,
            "--rehearse" => args.rehearse = true,
            "--runs" => {
                let v = it.next().ok_or("--runs needs a number")?;
                args.runs = v
                    .parse()
                    .ok()
                    .filter(|r| (1..=100).contains(r))
                    .ok_or_else(|| {
                        format!("--runs takes a whole number from 1 to 100, not '{v}'")
                    })?;
            }
            "--empty-loop" => {
                let v = it.next().ok_or("--empty-loop needs a number of seconds")?;
                let secs: u64 = v
                    .parse()
                    .ok()
                    .filter(|s| (1..=3600).contains(s))
                    .ok_or_else(|| {
                        format!("--empty-loop takes whole seconds from 1 to 3600, not '{v}'")
                    })?;
                args.empty_loop = Some(Duration::from_secs(secs));
            }
            "-h" | "--help" => return Ok(None),
            other => return Err(format!("unknown argument '{other}'")),
        }
    }
    if args.paced && args.alternate {
        return Err("--paced and --alternate are two ways to pace: give one".into());
    }
    if args.runs == 0 {
        args.runs = if args.paced || args.alternate { 1 } else { 5 };
    }
    Ok(Some(args))
}

/// One closed-loop run of one scenario, as timed.
struct Run {
    /// Wall time of each control step's computation (µs).
    wall: Vec<f64>,
    /// The control thread's CPU time over each step (µs).
    cpu: Vec<f64>,
    /// When each step's record reached the bench, just after the step.
    ends: Vec<Instant>,
    /// The joint accelerations commanded at each step, as bits: with the same commands
    /// the closed loop, and so every step's problem, is the same.
    plan: Vec<[u64; 6]>,
    /// Steps longer than Ts.
    misses: usize,
    /// Steps whose QP work budget ran out.
    budget: usize,
    /// Lowest table clearance of any test point (m).
    lowest_z: f64,
    /// Share of the machine's CPU time its hypervisor took during the run (%), if known.
    steal: Option<f64>,
    /// The steps over 2 ms, with what was seen meanwhile.
    long_steps: Vec<LongStep>,
}

/// Runs `scenario` once in closed loop, timing every control step, paced as `pacing` says
/// and rehearsed as `args` ask.
fn run_once(scenario: &dyn Scenario, args: &Args, pacing: Pacing) -> anyhow::Result<Run> {
    let options = SimOptions {
        duration: scenario.duration(),
        pacing,
        rehearse: args.rehearse,
        ..Default::default()
    };
    let (mut wall, mut cpu, mut plan, mut ends) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let steal_before = steal_ticks(CONTROL_CPU);
    let result = run(
        scenario,
        &options,
        |r| {
            wall.push(r.solve_us);
            cpu.push(r.solve_cpu_us);
            plan.push(r.u.map(f64::to_bits));
            ends.push(Instant::now());
        },
        &mut |_| {},
    )?;
    Ok(Run {
        wall,
        cpu,
        ends,
        plan,
        misses: result.summary.deadline_misses,
        budget: result.summary.work_budget_steps,
        lowest_z: result.summary.min_type1_z_m,
        steal: steal_share(steal_before, steal_ticks(CONTROL_CPU)),
        long_steps: Vec::new(),
    })
}

/// Each step's fastest time over `runs` (µs): the computation's own cost.
fn own_times(runs: &[Run]) -> Vec<f64> {
    (0..runs[0].wall.len())
        .map(|k| runs.iter().map(|r| r.wall[k]).fold(f64::INFINITY, f64::min))
        .collect()
}

/// The paired comparison of `--alternate`: per scenario, the mean of the steps that
/// waited as live and of the same steps run back to back, and their ratio. The runs of a
/// scenario come in pairs of phase 0 then 1; the first step never waits and is left out.
fn print_pairs(scenarios: &[Box<dyn Scenario>], runs: &[Vec<Run>]) {
    println!(
        "\n{:<40} {:>6} {:>11} {:>13} {:>6}",
        "scenario", "pairs", "paced µs", "back to back", "ratio"
    );
    let row = |name: &str, paced: f64, b2b: f64, n: usize| {
        if n > 0 {
            println!(
                "{:<40} {:>6} {:>11.0} {:>13.0} {:>6.2}",
                name,
                n,
                paced / n as f64,
                b2b / n as f64,
                paced / b2b
            );
        }
    };
    let (mut all_paced, mut all_b2b, mut all_n) = (0.0, 0.0, 0);
    for (scenario, done) in scenarios.iter().zip(runs) {
        let (mut paced, mut b2b, mut n) = (0.0, 0.0, 0);
        for pair in done.chunks_exact(2) {
            for k in 1..pair[0].wall.len() {
                let (waited, straight) = if (Pacing::Alternate { phase: 0 }).waits(k) {
                    (pair[0].wall[k], pair[1].wall[k])
                } else {
                    (pair[1].wall[k], pair[0].wall[k])
                };
                paced += waited;
                b2b += straight;
                n += 1;
            }
        }
        row(&scenario.name(), paced, b2b, n);
        all_paced += paced;
        all_b2b += b2b;
        all_n += n;
    }
    row("all", all_paced, all_b2b, all_n);
    println!(
        "pairs: steps timed both ways; paced: the mean of those steps where they waited as \
         live; back to back: the same steps where they followed the step before at once"
    );
}

/// Lower ends (µs) of the classes of [`empty_loop`]'s gaps.
const GAP_CLASSES_US: [u64; 6] = [100, 500, 1000, 2000, 5000, 10_000];

/// Spins an empty loop reading the clock for `total` (in half-second pieces with 100 ms
/// of sleep between, so that the kernel never throttles the real-time thread) and prints
/// how often consecutive readings were [`GAP_CLASSES_US`] or more apart, with the longest
/// gap and its CPU time: the time the machine took from the thread while it computed
/// nothing, which a control step in its place would have lost too.
fn empty_loop(total: Duration) {
    let piece = Duration::from_millis(500);
    let mut counts = [0u64; GAP_CLASSES_US.len()];
    // The longest gap, and over the stretch from the CPU clock reading before it to the
    // one after: the wall time and the thread's CPU time.
    let (mut longest, mut stretch, mut stretch_cpu) =
        (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let mut spun = Duration::ZERO;
    while spun < total {
        let start = Instant::now();
        let mut last = start;
        let (mut last_cpu, mut last_cpu_at) = (thread_cpu_time(), start);
        while last - start < piece {
            let now = Instant::now();
            let gap = now - last;
            if gap >= Duration::from_micros(GAP_CLASSES_US[0]) {
                let now_cpu = thread_cpu_time();
                let us = gap.as_micros() as u64;
                for (c, lo) in counts.iter_mut().zip(GAP_CLASSES_US) {
                    *c += u64::from(us >= lo);
                }
                if gap > longest {
                    longest = gap;
                    stretch = now - last_cpu_at;
                    stretch_cpu = match (last_cpu, now_cpu) {
                        (Some(a), Some(b)) => b.saturating_sub(a),
                        _ => Duration::ZERO,
                    };
                }
                (last_cpu, last_cpu_at) = (now_cpu, Instant::now());
            }
            last = now;
        }
        spun += last - start;
        std::thread::sleep(Duration::from_millis(100));
    }
    let classes: Vec<String> = GAP_CLASSES_US
        .iter()
        .zip(counts)
        .map(|(lo, c)| format!("≥ {} ms: {c}", *lo as f64 / 1000.0))
        .collect();
    println!(
        "empty loop on the control thread, {:.0} s: gaps between clock readings {}; longest \
         {:.2} ms, in a stretch of {:.2} ms over which the thread's CPU clock ran {:.2} ms",
        spun.as_secs_f64(),
        classes.join(", "),
        longest.as_secs_f64() * 1e3,
        stretch.as_secs_f64() * 1e3,
        stretch_cpu.as_secs_f64() * 1e3
    );
}

/// The table's header line.
fn print_header() {
    println!(
        "{:<40} {:>5} {:>7} {:>7} {:>7} {:>7} {:>6} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6} {:>8} {:>7}",
        "scenario",
        "steps",
        "mean µs",
        "p50 µs",
        "p99 µs",
        "max µs",
        ">2 ms",
        "cpu mean",
        "cpu max",
        "own mean",
        "own max",
        "misses",
        "budget",
        "lowest z",
        "steal"
    );
}

/// One line of the table over `runs` of one scenario (or of all, concatenated).
fn print_line(name: &str, wall: &[f64], cpu: &[f64], own: &[f64], runs: &[&Run]) {
    let t = TimeStats::of(wall);
    let c = TimeStats::of(cpu);
    let o = TimeStats::of(own);
    let steal: Vec<f64> = runs.iter().filter_map(|r| r.steal).collect();
    let steal = match (
        steal.iter().copied().reduce(f64::min),
        steal.iter().copied().reduce(f64::max),
    ) {
        (Some(lo), Some(hi)) if hi - lo >= 0.5 => format!("{lo:.0}-{hi:.0}%"),
        (Some(lo), Some(_)) => format!("{lo:.0}%"),
        _ => "n/a".into(),
    };
    println!(
        "{:<40} {:>5} {:>7.0} {:>7.0} {:>7.0} {:>7.0} {:>6} {:>8.0} {:>7.0} {:>8.0} {:>7.0} {:>6} {:>6} {:>8.4} {:>7}",
        name,
        own.len(),
        t.mean,
        t.p50,
        t.p99,
        t.max,
        wall.iter().filter(|v| **v > 2000.0).count(),
        c.mean,
        c.max,
        o.mean,
        o.max,
        runs.iter().map(|r| r.misses).sum::<usize>(),
        runs.iter().map(|r| r.budget).sum::<usize>(),
        runs.iter().map(|r| r.lowest_z).fold(f64::INFINITY, f64::min),
        steal
    );
}

fn main() {
    let args = match parse_args() {
        Ok(Some(args)) => args,
        Ok(None) => {
            println!("{USAGE}");
            return;
        }
        Err(e) => {
            eprintln!("control_timing: {e}\n\n{USAGE}");
            std::process::exit(2);
        }
    };
    let cpus = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let stop = Arc::new(AtomicBool::new(false));
    let stalls = Arc::new(Mutex::new(Vec::new()));
    let stressor = (!args.no_stress && cpus > 1).then(|| {
        let (stop, stalls) = (stop.clone(), stalls.clone());
        std::thread::spawn(move || stress(stop, 1, stalls))
    });
    let interrupts = Arc::new(Mutex::new(InterruptLog::default()));
    let watcher = (cpus > 1 && args.empty_loop.is_none()).then(|| {
        let (stop, log) = (stop.clone(), interrupts.clone());
        std::thread::spawn(move || watch_interrupts(stop, 1, log))
    });
    let rt = make_current_thread_realtime(50, Some(CONTROL_CPU));
    if let Some(total) = args.empty_loop {
        println!(
            "control thread: CPU {:?}, SCHED_FIFO {}, mlockall {}; stress load on CPU 1: {}",
            rt.cpu,
            rt.fifo,
            rt.locked,
            stressor.is_some()
        );
        empty_loop(total);
        stop_helpers(&stop, [stressor, watcher]);
        return;
    }
    println!(
        "control thread: CPU {:?}, SCHED_FIFO {}, mlockall {}; stress load on CPU 1: {}; {} runs of each scenario, {}",
        rt.cpu,
        rt.fifo,
        rt.locked,
        stressor.is_some(),
        args.runs,
        match (args.paced, args.alternate, args.rehearse) {
            (true, _, true) => "a step every Ts as live, each rehearsed from 5 ms before it",
            (true, _, false) => "a step every Ts, not rehearsed",
            (_, true, true) => "every other step paced as live and rehearsed, in two phases",
            (_, true, false) => "every other step paced as live, not rehearsed, in two phases",
            (_, _, true) => "steps back to back, each rehearsed first",
            _ => "steps back to back",
        }
    );
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mocap");
    let mut scenarios: Vec<Box<dyn Scenario>> = vec![Box::new(PaperScenario::new())];
    for clip in RECORDED_CLIPS {
        match SampledScenario::from_csv(&data.join(clip)) {
            Ok(s) => scenarios.push(Box::new(s.mapped_from_shoulder(
                1.7,
                default_shoulder(),
                &start_pose().orientation,
            ))),
            Err(e) => eprintln!("skipping {clip}: {e:#}"),
        }
    }
    let mut runs: Vec<Vec<Run>> = scenarios.iter().map(|_| Vec::new()).collect();
    for pass in 0..args.runs {
        eprintln!("run {} of {}", pass + 1, args.runs);
        for (scenario, done) in scenarios.iter().zip(&mut runs) {
            let pacings: &[Pacing] = if args.alternate {
                &[
                    Pacing::Alternate { phase: 0 },
                    Pacing::Alternate { phase: 1 },
                ]
            } else if args.paced {
                &[Pacing::Live]
            } else {
                &[Pacing::BackToBack]
            };
            for &pacing in pacings {
                let mut run = match run_once(scenario.as_ref(), &args, pacing) {
                    Ok(r) => r,
                    Err(e) => {
                        eprintln!("control_timing: {} failed: {e:#}", scenario.name());
                        std::process::exit(1);
                    }
                };
                // A real-time thread busy for most of a second is throttled by the kernel
                // (sched_rt_runtime_us): a pause keeps that stall out of the figures. It
                // also lets the watcher read past the last step.
                std::thread::sleep(Duration::from_millis(100));
                describe_long_steps(&mut run, &stalls, &interrupts, stressor.is_some());
                done.push(run);
            }
        }
    }
    let stressor_ran = stressor.is_some();
    stop_helpers(&stop, [stressor, watcher]);
    for (scenario, done) in scenarios.iter().zip(&runs) {
        if done.iter().any(|r| r.plan != done[0].plan) {
            eprintln!(
                "control_timing: {} commanded differently from one run to the next, so \
                 its runs are not the same work and cannot be compared step by step",
                scenario.name()
            );
            std::process::exit(1);
        }
    }
    print_header();
    let owns: Vec<Vec<f64>> = runs.iter().map(|done| own_times(done)).collect();
    let (mut all_wall, mut all_cpu, mut all_own, mut all_runs) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for ((scenario, done), own) in scenarios.iter().zip(&runs).zip(&owns) {
        let wall: Vec<f64> = done.iter().flat_map(|r| r.wall.iter().copied()).collect();
        let cpu: Vec<f64> = done.iter().flat_map(|r| r.cpu.iter().copied()).collect();
        let refs: Vec<&Run> = done.iter().collect();
        print_line(&scenario.name(), &wall, &cpu, own, &refs);
        all_wall.extend(wall);
        all_cpu.extend(cpu);
        all_own.extend_from_slice(own);
        all_runs.extend(refs);
    }
    print_line("all", &all_wall, &all_cpu, &all_own, &all_runs);
    if args.alternate {
        print_pairs(&scenarios, &runs);
    }
    let stalls = stalls
        .lock()
        .map(|mut v| std::mem::take(&mut *v))
        .unwrap_or_default();
    let (mut long, mut stood_still) = (0, 0);
    for ((scenario, done), own) in scenarios.iter().zip(&runs).zip(&owns) {
        for (i, r) in done.iter().enumerate() {
            let which = if args.alternate {
                format!("run {}, phase {}", i / 2 + 1, i % 2)
            } else {
                format!("run {}", i + 1)
            };
            for LongStep {
                step: k,
                cpu1_stopped,
                on_cpu1,
                interrupts: irqs,
            } in &r.long_steps
            {
                long += 1;
                stood_still += usize::from(*cpu1_stopped);
                println!(
                    "over 2 ms: {} step {k} in {which}: {:.0} µs (cpu {:.0} µs), its fastest run {:.0} µs; {on_cpu1}; CPU 0's interrupts over it: {irqs}",
                    scenario.name(),
                    r.wall[*k],
                    r.cpu[*k],
                    own[*k],
                );
            }
        }
    }
    if stressor_ran {
        let longest = stalls
            .iter()
            .map(|s| s.end - s.start)
            .max()
            .unwrap_or_default();
        let with_long = if long == 0 {
            "no control step took over 2 ms".to_string()
        } else {
            format!(
                "over {stood_still} of the {long} steps over 2 ms it stood still with its CPU \
                 clock running on"
            )
        };
        println!(
            "CPU 1's stress thread made no progress {} times for {} ms or more during the \
             bench (longest {:.1} ms); {with_long}",
            stalls.len(),
            STALL_MIN.as_millis(),
            longest.as_secs_f64() * 1e3
        );
    }
    println!(
        "steps: control steps of one run; wall (mean to >2 ms): µs per control step on the \
         clock, over all runs; cpu: the control thread's CPU time over the same steps (wall \
         minus the time the guest kernel ran something else, interrupts included); own: \
         each step's fastest run, a lower bound on the computation's cost that falls as \
         runs are added; misses: steps longer than Ts, over all runs; budget: \
         steps whose QP work budget ran out, over all runs; lowest z: the lowest table \
         clearance of any test point (m; the bound is 0.15); steal: the share of CPU \
         0's time its hypervisor reported taking during a run, in whole clock ticks \
         (lowest-highest)"
    );
}
