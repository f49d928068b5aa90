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
//!
//! The parts: [`args`] the command line, [`helpers`] the threads on CPU 1 ([`stress`] the
//! load, [`watcher`] the interrupts and what was seen during each long step), [`runs`] the
//! closed loops, [`empty_loop`] the empty loop, [`report`] the printing.

mod args;
mod empty_loop;
mod helpers;
mod limits;
mod report;
mod runs;
mod stress;
mod watcher;

use args::Args;
use helpers::Helpers;
use limits::CONTROL_CPU;
use teleop_host::rt::make_current_thread_realtime;

/// Parses the command line, starts the helpers on CPU 1, runs the empty loop or the
/// scenarios on the control thread, stops the helpers and prints what was measured.
fn main() {
    let args = Args::from_command_line();
    // The interrupt watcher only describes long control steps: none with the empty loop.
    let helpers = Helpers::start(!args.no_stress, args.empty_loop.is_none());
    let rt = make_current_thread_realtime(50, Some(CONTROL_CPU));
    report::print_setup(&rt, helpers.stress_runs(), &args);
    if let Some(total) = args.empty_loop {
        let gaps = empty_loop::spin(total);
        report::print_empty_loop(&gaps);
        helpers.stop();
        return;
    }
    let scenarios = runs::scenarios();
    let runs = runs::run_all(&scenarios, &args, &helpers).unwrap_or_else(|e| fail(&e));
    let stalls = helpers.stop();
    runs::check_same_work(&scenarios, &runs).unwrap_or_else(|e| fail(&e));
    report::print_runs(&scenarios, &runs, stalls.as_deref(), args.alternate);
}

/// Says why the bench cannot go on and exits with status 1.
fn fail(why: &str) -> ! {
    eprintln!("control_timing: {why}");
    std::process::exit(1);
}
