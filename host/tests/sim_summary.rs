//! `sim::run`'s summary and log against figures recomputed from the log itself: an
//! interrupted run's all-steps RMSE is over the steps it ran, and each step's plant
//! acceleration is the largest of all its substeps, not of the ones the constraints are
//! checked at.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use teleop_core::servo::ServoModel;
use teleop_core::types::Joints;
use teleop_host::scenario::{start_joints, PaperScenario, Scenario};
use teleop_host::sim::{run, SimOptions};
use teleop_ur_emulator::plant::{PlantConfig, SimulatedUr5};

#[test]
fn an_interrupted_runs_all_steps_rmse_is_over_the_steps_it_ran() {
    let stop = Arc::new(AtomicBool::new(false));
    let options = SimOptions {
        duration: 60.0,
        stop: Some(stop.clone()),
        ..Default::default()
    };
    let mut squares = Vec::new();
    let result = run(
        &PaperScenario::new(),
        &options,
        |r| {
            let e: f64 = (0..3).map(|i| (r.ee[i] - r.reference[i]).powi(2)).sum();
            squares.push(e);
            if squares.len() == 150 {
                stop.store(true, Ordering::Relaxed);
            }
        },
        &mut |_| {},
    )
    .unwrap();
    let s = &result.summary;
    assert!(s.interrupted);
    assert_eq!(s.steps, 150);
    let rmse = (squares.iter().sum::<f64>() / squares.len() as f64).sqrt();
    assert!(
        (s.tracking_rmse_pos_all_m - rmse).abs() <= 1e-9 * rmse,
        "summary {} vs log {rmse}",
        s.tracking_rmse_pos_all_m
    );
}

#[test]
fn the_logged_plant_acceleration_is_the_peak_over_every_substep() {
    let options = SimOptions {
        duration: PaperScenario::new().duration().min(30.0),
        ..Default::default()
    };
    let mut logged = Vec::new();
    let mut commands = Vec::new();
    run(
        &PaperScenario::new(),
        &options,
        |r| {
            logged.push(r.plant_accel_max);
            commands.push(r.u);
        },
        &mut |_| {},
    )
    .unwrap();
    // Replay the same ramp commands on a plant advanced 1 ms at a time and take the
    // peak of every millisecond.
    let mut plant = SimulatedUr5::new(PlantConfig::default(), start_joints());
    let ts = options.mpc.ts;
    let mut under = 0;
    for (k, u) in commands.iter().enumerate() {
        let command = ServoModel::EMULATED_UR.ramp(&plant.qd(), &Joints::from(*u), ts);
        plant.speedj(command.target, command.accel);
        let mut peak = 0.0f64;
        for _ in 0..100 {
            plant.advance(0.001);
            peak = peak.max(plant.qdd().amax());
        }
        if logged[k] < peak - 1e-9 {
            under += 1;
        }
    }
    assert_eq!(
        under, 0,
        "steps whose logged peak is below the substeps' peak"
    );
}

#[test]
fn sqp_steps_go_on_past_five_only_where_an_obstacle_is_near() {
    let run = |near: usize| {
        let mut options = SimOptions {
            duration: PaperScenario::new().duration(),
            ..Default::default()
        };
        options.mpc.sqp_extra_near_obstacles = near;
        let mut steps = Vec::new();
        let result = run(
            &PaperScenario::new(),
            &options,
            |r| steps.push(r.clone()),
            &mut |_| {},
        )
        .unwrap();
        (result.summary, steps)
    };
    let (usual, _) = run(0);
    assert!(usual.sqp_iterations_max <= 5, "{usual:?}");
    let (extended, steps) = run(10);
    // The case study presses the tool on the table and passes over the case: somewhere
    // there the SQP goes on.
    let long: Vec<_> = steps.iter().filter(|r| r.sqp_iterations > 5).collect();
    assert!(!long.is_empty(), "{extended:?}");
    assert!(extended.sqp_iterations_max <= 15);
    // Each long step had a test point near the table (within what the arm covers while it
    // brakes from full speed) or the case.
    for r in &long {
        let nearest_z = r.type1_z.iter().fold(f64::INFINITY, |m, z| m.min(*z));
        let nearest_delta = r.type2_delta.iter().fold(f64::INFINITY, |m, d| m.min(*d));
        assert!(
            nearest_z < 0.15 + 0.3 || nearest_delta < 2.0,
            "t {}: z {nearest_z} δ {nearest_delta}",
            r.t
        );
    }
}
