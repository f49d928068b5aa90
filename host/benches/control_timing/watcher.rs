//! The machine watcher: CPU 0's interrupts read off `/proc/interrupts` and
//! `/proc/softirqs` from CPU 1, and what the helpers there saw during each long control
//! step (the stress thread's stalls, the interrupts); and the hypervisor's steal share.

use crate::limits::LONG_STEP_US;
use crate::stress::Stall;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use teleop_host::rt::pin_current_thread;

/// The interrupts CPU 0 took, read off `/proc/interrupts` and `/proc/softirqs` about every
/// millisecond from CPU 1: which of them came during a long control step.
#[derive(Default)]
pub struct InterruptLog {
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
pub fn watch_interrupts(stop: Arc<AtomicBool>, cpu: usize, log: Arc<Mutex<InterruptLog>>) {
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
pub struct LongStep {
    /// Its index in the run.
    pub step: usize,
    /// Whether CPU 1 stood still over it with its CPU clock running on.
    pub cpu1_stopped: bool,
    /// What CPU 1's stress thread did meanwhile, in words.
    pub on_cpu1: String,
    /// CPU 0's interrupts over it, in words.
    pub interrupts: String,
}

/// What CPU 1 saw during each step over 2 ms of a run whose steps took `wall` (µs) and
/// ended by `ends`; then empties the interrupt log, so that it holds one run at most.
/// `stress_ran`: whether the stress thread watched for stalls.
pub fn long_steps(
    wall: &[f64],
    ends: &[Instant],
    stalls: &Mutex<Vec<Stall>>,
    interrupts: &Mutex<InterruptLog>,
    stress_ran: bool,
) -> Vec<LongStep> {
    let (Ok(stalls), Ok(mut log)) = (stalls.lock(), interrupts.lock()) else {
        return Vec::new();
    };
    let mut long = Vec::new();
    for (k, w) in wall.iter().enumerate().filter(|(_, w)| **w > LONG_STEP_US) {
        let (cpu1_stopped, on_cpu1) = cpu1_during(&stalls, ends[k], *w, stress_ran);
        long.push(LongStep {
            step: k,
            cpu1_stopped,
            on_cpu1,
            interrupts: interrupts_during(&log, ends[k], *w),
        });
    }
    log.readings.clear();
    long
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
pub fn steal_share(before: Option<(u64, u64)>, after: Option<(u64, u64)>) -> Option<f64> {
    match (before, after) {
        (Some((s0, t0)), Some((s1, t1))) if t1 > t0 => {
            Some(100.0 * s1.saturating_sub(s0) as f64 / (t1 - t0) as f64)
        }
        _ => None,
    }
}
