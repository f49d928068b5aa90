//! The helper threads on CPU 1, the stress load and the interrupt watcher: started before
//! the runs, asked what they saw after each, stopped at the end.

use crate::stress::{stress, Stall};
use crate::watcher::{long_steps, watch_interrupts, InterruptLog, LongStep};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

/// The CPU the helpers are pinned to, beside the control thread's.
const HELPER_CPU: usize = 1;

/// The running helper threads and what they record.
pub struct Helpers {
    /// Set to stop both threads.
    stop: Arc<AtomicBool>,
    /// The stress thread's stretches without progress.
    stalls: Arc<Mutex<Vec<Stall>>>,
    /// The interrupt watcher's readings.
    interrupts: Arc<Mutex<InterruptLog>>,
    /// The stress thread, if it runs.
    stressor: Option<JoinHandle<()>>,
    /// The interrupt watcher, if it runs.
    watcher: Option<JoinHandle<()>>,
}

impl Helpers {
    /// Starts, if the machine has a second CPU, the stress load there when `stress_load` and the
    /// interrupt watcher when `watch`.
    pub fn start(stress_load: bool, watch: bool) -> Helpers {
        let cpus = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        let stop = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(Mutex::new(Vec::new()));
        let stressor = (stress_load && cpus > 1).then(|| {
            let (stop, stalls) = (stop.clone(), stalls.clone());
            std::thread::spawn(move || stress(stop, HELPER_CPU, stalls))
        });
        let interrupts = Arc::new(Mutex::new(InterruptLog::default()));
        let watcher = (watch && cpus > 1).then(|| {
            let (stop, log) = (stop.clone(), interrupts.clone());
            std::thread::spawn(move || watch_interrupts(stop, HELPER_CPU, log))
        });
        Helpers {
            stop,
            stalls,
            interrupts,
            stressor,
            watcher,
        }
    }

    /// Whether the stress load runs on CPU 1.
    pub fn stress_runs(&self) -> bool {
        self.stressor.is_some()
    }

    /// What CPU 1 saw during each step over 2 ms of the run just done, whose steps took
    /// `wall` (µs) and ended by `ends`; forgets the run's interrupts.
    pub fn long_steps(&self, wall: &[f64], ends: &[Instant]) -> Vec<LongStep> {
        long_steps(
            wall,
            ends,
            &self.stalls,
            &self.interrupts,
            self.stress_runs(),
        )
    }

    /// Stops the helper threads and waits for them; the stress thread's stretches without
    /// progress, if it ran.
    pub fn stop(self) -> Option<Vec<Stall>> {
        let stressed = self.stress_runs();
        self.stop.store(true, Ordering::Relaxed);
        for h in [self.stressor, self.watcher].into_iter().flatten() {
            let _ = h.join();
        }
        let stalls = self
            .stalls
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default();
        stressed.then_some(stalls)
    }
}
