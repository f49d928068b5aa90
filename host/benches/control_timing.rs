//! Worst-case timing of the control step: the closed loop over the paper case study and the
//! recorded human motions, the control thread pinned to CPU 0 (SCHED_FIFO where allowed)
//! while CPU 1 runs a CPU-and-memory stress load. Prints, per scenario, the mean, median,
//! 99th percentile and maximum of the MPC computation per control step and the deadline
//! misses (steps longer than Ts = 100 ms) and steps over 2 ms; beside them the control
//! thread's CPU time per step and the hypervisor's steal during each scenario, which tell
//! the computation's own worst case from the machine's interruptions, and the lowest table
//! clearance the timed closed loop kept (so that no figure is bought with safety).
//!
//! `cargo bench -p teleop-host --bench control_timing` (add `-- --no-stress` for a quiet run)

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use teleop_host::cli::sim::default_shoulder;
use teleop_host::live::rt::{make_current_thread_realtime, pin_current_thread, steal_ticks};
use teleop_host::scenario::{start_pose, PaperScenario, SampledScenario, Scenario};
use teleop_host::sim::{run, SimOptions, TimeStats};

/// Keeps one core busy with arithmetic and random writes over 64 MB (cache and memory
/// bandwidth pressure) until `stop` is set.
fn stress(stop: Arc<AtomicBool>, cpu: usize) {
    if let Err(e) = pin_current_thread(cpu) {
        eprintln!("stress: cannot pin to CPU {cpu}: {e}");
    }
    let mut buffer = vec![0u64; 8 << 20];
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    while !stop.load(Ordering::Relaxed) {
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let i = (x as usize) % buffer.len();
            buffer[i] = buffer[i].wrapping_add(x);
        }
    }
    std::hint::black_box(&buffer);
}

/// The share of CPU time stolen between two `/proc/stat` readings, as text.
fn steal_share(before: Option<(u64, u64)>, after: Option<(u64, u64)>) -> String {
    match (before, after) {
        (Some((s0, t0)), Some((s1, t1))) if t1 > t0 => {
            format!("{:.0}%", 100.0 * (s1 - s0) as f64 / (t1 - t0) as f64)
        }
        _ => "n/a".into(),
    }
}

fn main() {
    let no_stress = std::env::args().any(|a| a == "--no-stress");
    let cpus = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let stop = Arc::new(AtomicBool::new(false));
    let stressor = (!no_stress && cpus > 1).then(|| {
        let stop = stop.clone();
        std::thread::spawn(move || stress(stop, 1))
    });
    let rt = make_current_thread_realtime(50, Some(0));
    println!(
        "control thread: CPU {:?}, SCHED_FIFO {}, mlockall {}; stress load on CPU 1: {}",
        rt.cpu,
        rt.fifo,
        rt.locked,
        stressor.is_some()
    );
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mocap");
    let mut scenarios: Vec<Box<dyn Scenario>> = vec![Box::new(PaperScenario::new())];
    for clip in [
        "cmu_02_05_punch_strike_reach.csv",
        "cmu_02_06_bend_scoop_lift.csv",
        "cmu_02_10_wash_self.csv",
        "cmu_06_14_crossover_dribble_shoot.csv",
    ] {
        match SampledScenario::from_csv(&data.join(clip)) {
            Ok(s) => scenarios.push(Box::new(s.mapped_from_shoulder(
                1.7,
                default_shoulder(),
                &start_pose().orientation,
            ))),
            Err(e) => eprintln!("skipping {clip}: {e:#}"),
        }
    }
    println!(
        "{:<40} {:>6} {:>8} {:>8} {:>8} {:>8} {:>6} {:>8} {:>8} {:>6} {:>6} {:>8} {:>6}",
        "scenario",
        "steps",
        "mean µs",
        "p50 µs",
        "p99 µs",
        "max µs",
        ">2 ms",
        "cpu mean",
        "cpu max",
        "misses",
        "budget",
        "lowest z",
        "steal"
    );
    let mut all = Vec::new();
    let mut all_cpu = Vec::new();
    for scenario in &scenarios {
        let options = SimOptions {
            duration: scenario.duration(),
            ..Default::default()
        };
        let mut times = Vec::new();
        let mut cpu = Vec::new();
        let steal_before = steal_ticks();
        let result = run(
            scenario.as_ref(),
            &options,
            |r| {
                times.push(r.solve_us);
                cpu.push(r.solve_cpu_us);
            },
            &mut |_| {},
        )
        .expect("simulation runs");
        let t = TimeStats::of(&times);
        let c = TimeStats::of(&cpu);
        let over = times.iter().filter(|v| **v > 2000.0).count();
        println!(
            "{:<40} {:>6} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>6} {:>8.0} {:>8.0} {:>6} {:>6} {:>8.4} {:>6}",
            scenario.name(),
            times.len(),
            t.mean,
            t.p50,
            t.p99,
            t.max,
            over,
            c.mean,
            c.max,
            result.summary.deadline_misses,
            result.summary.work_budget_steps,
            result.summary.min_type1_z_m,
            steal_share(steal_before, steal_ticks())
        );
        all.extend(times);
        all_cpu.extend(cpu);
    }
    let t = TimeStats::of(&all);
    let c = TimeStats::of(&all_cpu);
    println!(
        "{:<40} {:>6} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>6} {:>8.0} {:>8.0}",
        "all",
        all.len(),
        t.mean,
        t.p50,
        t.p99,
        t.max,
        all.iter().filter(|v| **v > 2000.0).count(),
        c.mean,
        c.max
    );
    println!(
        "wall: µs per control step on the clock; cpu: the control thread's CPU time over the \
         same step (wall minus the time it was not running); budget: steps whose QP work \
         budget ran out; lowest z: the lowest table clearance of any test point (m; the bound \
         is 0.15); steal: the share of the machine's CPU time its hypervisor took \
         during the scenario"
    );
    stop.store(true, Ordering::Relaxed);
    if let Some(h) = stressor {
        let _ = h.join();
    }
}
