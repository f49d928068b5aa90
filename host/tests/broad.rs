//! The tracker's orientation filter on the BROAD recordings (tuning trials 01–12 only).
//!
//! The data (~4 MB a trial) is not in the repository: the test looks for it in
//! `$TELEOP_SHARED_DATA/broad` or in `<repo>/../shared/data/broad`, and skips with a
//! message when neither exists.

use std::path::PathBuf;
use teleop_host::cli::tracker::{eval_broad_mean, parse_trial_set, EvalBroadArgs, FilterKind};

fn broad_dir() -> Option<PathBuf> {
    let from_env = std::env::var_os("TELEOP_SHARED_DATA").map(|d| PathBuf::from(d).join("broad"));
    let beside_repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/broad");
    [from_env, Some(beside_repo)]
        .into_iter()
        .flatten()
        .find(|d| d.is_dir())
}

fn mean_on_tuning_trials(dir: PathBuf, filter: FilterKind) -> f64 {
    let args = EvalBroadArgs {
        dir,
        filter,
        beta: 0.1,
        trials: Some(parse_trial_set("1-12").unwrap()),
    };
    eval_broad_mean(&args).expect("eval-broad failed")
}

#[test]
fn vqf_mean_total_rmse_on_trials_01_to_12_is_at_most_3_degrees() {
    let Some(dir) = broad_dir() else {
        println!(
            "SKIPPED: BROAD data not found (set TELEOP_SHARED_DATA or put it in ../shared/data/broad)"
        );
        return;
    };
    let trials = teleop_tracker_host::broad::trial_files(&dir).unwrap();
    let tuning = trials
        .iter()
        .filter(|f| {
            let stem = f.file_stem().unwrap().to_string_lossy();
            teleop_tracker_host::broad::trial_number(&stem).is_some_and(|n| (1..=12).contains(&n))
        })
        .count();
    assert_eq!(tuning, 12, "expected trials 01–12 in {}", dir.display());
    let vqf = mean_on_tuning_trials(dir.clone(), FilterKind::Vqf);
    let madgwick = mean_on_tuning_trials(dir, FilterKind::Madgwick);
    println!("BROAD 01–12 mean total RMSE: VQF {vqf:.3}°, Madgwick {madgwick:.3}°");
    assert!(vqf <= 3.0, "VQF mean total RMSE {vqf:.3}° > 3°");
    // The peer in the same run: VQF must beat the baseline it replaces.
    assert!(
        vqf < madgwick,
        "VQF {vqf:.3}° not better than Madgwick {madgwick:.3}°"
    );
}
