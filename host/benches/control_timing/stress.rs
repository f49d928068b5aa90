//! The stress load on CPU 1: arithmetic and random writes over 64 MB, which also notes
//! every stretch in which it made no progress (evidence that the machine stood still).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use teleop_host::rt::{pin_current_thread, thread_cpu_time};

/// A stretch of wall time in which the stress thread on CPU 1 made no progress: evidence,
/// when it covers a long control step on CPU 0, that the whole virtual machine stood still.
pub struct Stall {
    /// When the thread last made progress before the stretch.
    pub start: Instant,
    /// When it made progress again.
    pub end: Instant,
    /// How far the thread's own CPU clock ran over the stretch: as far as the wall clock
    /// when the guest kernel ran nothing else on CPU 1 (a stop it cannot see, below it).
    pub cpu: Duration,
}

/// Shortest stretch without progress that the stress thread records as a [`Stall`]: about
/// fifty times a chunk of its work.
pub const STALL_MIN: Duration = Duration::from_millis(1);

/// Keeps one core busy with arithmetic and random writes over 64 MB (cache and memory
/// bandwidth pressure) until `stop` is set, recording every stretch of [`STALL_MIN`] or
/// more in which it made no progress.
pub fn stress(stop: Arc<AtomicBool>, cpu: usize, stalls: Arc<Mutex<Vec<Stall>>>) {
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
