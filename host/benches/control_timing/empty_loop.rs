//! `--empty-loop`: an empty loop on the control thread, counting the stretches the
//! machine stopped it, which a control step in its place would have lost too.

use std::time::{Duration, Instant};
use teleop_host::rt::thread_cpu_time;

/// Lower ends (µs) of the classes of [`spin`]'s gaps.
pub const GAP_CLASSES_US: [u64; 6] = [100, 500, 1000, 2000, 5000, 10_000];

/// What an empty loop saw: the gaps between its clock readings.
#[derive(Default)]
pub struct Gaps {
    /// The time spun, without the sleeps between pieces.
    pub spun: Duration,
    /// How many gaps were [`GAP_CLASSES_US`] or more, class by class.
    pub counts: [u64; GAP_CLASSES_US.len()],
    /// The longest gap.
    pub longest: Duration,
    /// The wall time from the CPU clock reading before the longest gap to the one after.
    pub stretch: Duration,
    /// The thread's CPU time over that stretch.
    pub stretch_cpu: Duration,
}

/// Length of one piece of spinning.
const PIECE: Duration = Duration::from_millis(500);

/// Spins an empty loop reading the clock for `total` (in half-second pieces with 100 ms
/// of sleep between, so that the kernel never throttles the real-time thread) and counts
/// how often consecutive readings were [`GAP_CLASSES_US`] or more apart, with the longest
/// gap and its CPU time: the time the machine took from the thread while it computed
/// nothing, which a control step in its place would have lost too.
pub fn spin(total: Duration) -> Gaps {
    let mut gaps = Gaps::default();
    while gaps.spun < total {
        let spun = spin_piece(&mut gaps);
        gaps.spun += spun;
        std::thread::sleep(Duration::from_millis(100));
    }
    gaps
}

/// Spins one [`PIECE`], noting its gaps in `gaps`; the time it spun.
fn spin_piece(gaps: &mut Gaps) -> Duration {
    let start = Instant::now();
    let mut last = start;
    let (mut last_cpu, mut last_cpu_at) = (thread_cpu_time(), start);
    while last - start < PIECE {
        let now = Instant::now();
        let gap = now - last;
        if gap >= Duration::from_micros(GAP_CLASSES_US[0]) {
            let now_cpu = thread_cpu_time();
            let us = gap.as_micros() as u64;
            for (c, lo) in gaps.counts.iter_mut().zip(GAP_CLASSES_US) {
                *c += u64::from(us >= lo);
            }
            if gap > gaps.longest {
                gaps.longest = gap;
                gaps.stretch = now - last_cpu_at;
                gaps.stretch_cpu = match (last_cpu, now_cpu) {
                    (Some(a), Some(b)) => b.saturating_sub(a),
                    _ => Duration::ZERO,
                };
            }
            (last_cpu, last_cpu_at) = (now_cpu, Instant::now());
        }
        last = now;
    }
    last - start
}
