//! The placement sweep behind `teleop sweep`: recorded arm motions replayed on the
//! in-process simulated UR5 from many operator placements (where the operator's shoulder
//! is mapped, which way the operator faces, the arm's scale), to find the placements in
//! which the whole-arm constraints come closest to failing, or fail.
//!
//! A placement is drawn from a seeded generator, so that a sweep is repeatable and each of
//! its runs can be rerun alone with `teleop sim` ([`Placement::sim_args`]).

use crate::scenario::{default_shoulder, start_pose, SampledScenario, Scenario};
use crate::sim::{run, SimOptions, Summary};
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use teleop_core::obstacles::paper_case_ellipsoid;
use teleop_core::types::Vec3;

/// Where the operator stands, as the simulation maps a recorded motion onto the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The operator's shoulder in the robot base frame (m).
    pub shoulder: Vec3,
    /// The direction the operator faces (deg): about the base z axis, from the base x axis
    /// to the recording's forward direction.
    pub heading_deg: f64,
    /// Scale from the operator's arm to the robot.
    pub scale: f64,
}

impl Placement {
    /// The `teleop sim` arguments that run `clip` from this placement alone.
    pub fn sim_args(&self, clip: &Path) -> String {
        let p = self.shoulder;
        // Shortest round-trip forms: parsed back, they are these very numbers.
        format!(
            "--arm in-process --mocap {} --scale {} --shoulder {},{},{} --heading {}",
            clip.display(),
            self.scale,
            p[0],
            p[1],
            p[2],
            self.heading_deg
        )
    }
}

/// How far a placement's shoulder lies from the default one, horizontally (m, in x and in
/// y) and vertically (m). The default maps the operator's shoulder onto the robot's shoulder
/// raised by half of link 2, where the operator's reach, scaled, is centred on the arm's:
/// the UR5 reaches 0.85 m around its shoulder, a human arm about 0.6 m, times 1.4–1.7.
/// Standing up to 0.15 m off in any direction keeps most of each motion within reach, so
/// that what the sweep finds is the controller's, not an unreachable reference's.
pub const SHOULDER_OFFSET_M: [f64; 3] = [0.15, 0.15, 0.10];
/// How far the heading strays (deg) either side of facing the computer case from the
/// shoulder: an operator turned towards the obstacle drives the arm at it, the hardest
/// case for the whole-arm constraints.
pub const HEADING_SPREAD_DEG: f64 = 35.0;
/// The range of scales from the operator's arm to the robot: the mapping's default (1.7)
/// and down to where the recorded motions still cover most of the arm's workspace.
pub const SCALE_RANGE: [f64; 2] = [1.4, 1.7];

/// `count` placements drawn from `seed`: the shoulder uniform in the box
/// [`SHOULDER_OFFSET_M`] around the default, the heading uniform within
/// [`HEADING_SPREAD_DEG`] of facing the computer case's centre from that shoulder, the
/// scale uniform in [`SCALE_RANGE`].
pub fn placements(count: usize, seed: u64) -> Vec<Placement> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let case = paper_case_ellipsoid().center();
    let base = default_shoulder();
    (0..count)
        .map(|_| {
            let offset = Vec3::from_fn(|i, _| {
                rng.random_range(-SHOULDER_OFFSET_M[i]..=SHOULDER_OFFSET_M[i])
            });
            let shoulder = (base + offset).map(|v| rounded(v, 1e4));
            let facing = (case[1] - shoulder[1])
                .atan2(case[0] - shoulder[0])
                .to_degrees();
            let spread = rng.random_range(-HEADING_SPREAD_DEG..=HEADING_SPREAD_DEG);
            Placement {
                shoulder,
                heading_deg: rounded(facing + spread, 1e2),
                scale: rounded(rng.random_range(SCALE_RANGE[0]..=SCALE_RANGE[1]), 1e4),
            }
        })
        .collect()
}

/// `v` rounded to a multiple of 1/`per_unit`: placements are drawn to 0.1 mm, 0.01° and
/// 10⁻⁴ of scale, so that the printed command reruns exactly the same placement.
fn rounded(v: f64, per_unit: f64) -> f64 {
    (v * per_unit).round() / per_unit
}

/// What one run of a sweep found.
#[derive(Debug, Clone)]
pub struct SweepRun {
    /// The recorded motion.
    pub clip: PathBuf,
    /// Where the operator stood.
    pub placement: Placement,
    /// The run's figures (as `teleop sim` writes them into `summary.json`).
    pub summary: Summary,
}

impl SweepRun {
    /// Seconds in which any test point was below a Type-1 plane's bound or inside a
    /// Type-2 ellipsoid (summed over the test points).
    pub fn time_in_violation(&self) -> f64 {
        self.summary
            .constraints
            .iter()
            .filter(|(k, _)| k.starts_with("type1_z") || k.starts_with("type2_delta"))
            .map(|(_, c)| c.time_violated_s)
            .sum()
    }
}

/// What a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// The recorded motions (CSV `t,px,py,pz,qw,qx,qy,qz`, wrist relative to the shoulder).
    pub clips: Vec<PathBuf>,
    /// The placements, each run with every clip.
    pub placements: Vec<Placement>,
    /// Simulated time per run (s); `None`: each clip's length.
    pub duration: Option<f64>,
    /// Runs at the same time.
    pub threads: usize,
    /// Shape the commands by the command guard (as `teleop sim` does unless `--no-guard`).
    pub guard: bool,
}

/// Runs every clip from every placement on the in-process arm, `threads` at a time;
/// `on_run` sees each run as it ends (progress output). The runs come back in the order
/// of the clips, then of the placements.
pub fn sweep(options: &SweepOptions, on_run: impl Fn(&SweepRun) + Sync) -> Result<Vec<SweepRun>> {
    let clips = options
        .clips
        .iter()
        .map(|path| {
            SampledScenario::from_csv(path)
                .with_context(|| format!("recorded motion {}", path.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let jobs: Vec<(usize, Placement)> = (0..clips.len())
        .flat_map(|c| options.placements.iter().map(move |p| (c, *p)))
        .collect();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<SweepRun>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let worker = || loop {
        let k = next.fetch_add(1, Ordering::Relaxed);
        let Some(&(c, placement)) = jobs.get(k) else {
            return;
        };
        let outcome = run_one(&clips[c], &options.clips[c], placement, options);
        if let Ok(r) = &outcome {
            on_run(r);
        }
        results.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(outcome);
    };
    std::thread::scope(|scope| {
        for _ in 0..options.threads.max(1) {
            // The MPC's fixed storage is built on the stack before it is boxed.
            std::thread::Builder::new()
                .stack_size(MPC_THREAD_STACK)
                .spawn_scoped(scope, worker)
                .map(drop)?;
        }
        Ok::<_, std::io::Error>(())
    })
    .context("cannot start the sweep's threads")?;
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(anyhow::anyhow!("a run of the sweep did not end"))))
        .collect()
}

/// Stack of a thread that builds an MPC: its fixed storage (about 0.6 MB) is made on the
/// stack before it is boxed, and copies of it may be there at the same time.
const MPC_THREAD_STACK: usize = 16 << 20;

fn run_one(
    clip: &SampledScenario,
    path: &Path,
    placement: Placement,
    sweep: &SweepOptions,
) -> Result<SweepRun> {
    let scenario = clip.clone().mapped_with_heading(
        placement.scale,
        placement.shoulder,
        placement.heading_deg.to_radians(),
        &start_pose().orientation,
    );
    let options = SimOptions {
        duration: sweep.duration.unwrap_or_else(|| scenario.duration()),
        guard: sweep.guard,
        ..Default::default()
    };
    let result = run(&scenario, &options, |_| {}, &mut |_| {})?;
    Ok(SweepRun {
        clip: path.to_path_buf(),
        placement,
        summary: result.summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placements_are_repeatable_and_within_their_ranges() {
        let a = placements(500, 7);
        assert_eq!(a, placements(500, 7));
        assert_ne!(a, placements(500, 8));
        let case = paper_case_ellipsoid().center();
        let base = default_shoulder();
        for p in &a {
            for i in 0..3 {
                assert!(
                    (p.shoulder[i] - base[i]).abs() <= SHOULDER_OFFSET_M[i] + 1e-4,
                    "{p:?}"
                );
            }
            let facing = (case[1] - p.shoulder[1])
                .atan2(case[0] - p.shoulder[0])
                .to_degrees();
            assert!(
                (p.heading_deg - facing).abs() <= HEADING_SPREAD_DEG + 0.01,
                "{p:?}"
            );
            assert!(
                (SCALE_RANGE[0]..=SCALE_RANGE[1]).contains(&p.scale),
                "{p:?}"
            );
        }
        // The draws cover their ranges, not a corner of them.
        let spread = |f: fn(&Placement) -> f64| {
            let (lo, hi) = a
                .iter()
                .map(f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                    (l.min(v), h.max(v))
                });
            hi - lo
        };
        assert!(spread(|p| p.scale) > 0.25);
        assert!(spread(|p| p.shoulder[0]) > 0.25);
        assert!(spread(|p| p.shoulder[2]) > 0.15);
    }

    #[test]
    fn the_printed_placement_parses_back_to_itself() {
        for p in placements(50, 3) {
            let args = p.sim_args(Path::new("clip.csv"));
            let value = |flag: &str| {
                let words: Vec<&str> = args.split_whitespace().collect();
                let k = words.iter().position(|w| *w == flag).unwrap();
                words[k + 1].to_string()
            };
            assert_eq!(value("--scale").parse::<f64>().unwrap(), p.scale);
            assert_eq!(value("--heading").parse::<f64>().unwrap(), p.heading_deg);
            let s: Vec<f64> = value("--shoulder")
                .split(',')
                .map(|v| v.parse().unwrap())
                .collect();
            assert_eq!(s, [p.shoulder[0], p.shoulder[1], p.shoulder[2]]);
        }
    }
}
