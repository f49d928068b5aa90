//! The MPC in closed loop with the lagging simulated UR5: the paper's case study and the
//! recorded human motions, checked against the constraint bounds on the continuously
//! moving plant; the SQP's QPs against Clarabel; and the SQP's convergence to a KKT point.

use teleop_core::forecast::{HandPredictor, LinearExtrapolation, Pose};
use teleop_core::mpc::{Mpc, MpcConfig, MpcStatus, RobotState, MAX_HORIZON};
use teleop_host::qp_format::record_of;
use teleop_host::qp_format::QpRecord;
use teleop_host::scenario::default_shoulder;
use teleop_host::scenario::{
    start_joints, start_pose, PaperScenario, SampledScenario, Scenario, RECORDED_CLIPS,
};
use teleop_host::sim::{run, SimOptions, Summary};
use teleop_tests::qp_ref::clarabel_solve;
use teleop_tests::repo_root;
use teleop_ur_emulator::plant::{PlantConfig, SimulatedUr5};

fn simulate(scenario: &dyn Scenario, duration: f64) -> Summary {
    let options = SimOptions {
        duration,
        ..Default::default()
    };
    run(scenario, &options, |_| {}, &mut |_| {})
        .unwrap()
        .summary
}

fn print(summary: &Summary) {
    println!(
        "{}: z_min {:.4} m, δ_min {:.4}, |det J|_min {:.3e}, |u|max {:.3}, plant |θ̈|max {:.3}, |θ̇|max {:.3}, RMSE {} over {} steps, solve mean {:.0} µs, failed {}",
        summary.scenario,
        summary.min_type1_z_m,
        summary.min_type2_delta,
        summary.min_det_j,
        summary.max_joint_accel,
        summary.max_plant_accel,
        summary.max_joint_speed,
        match (summary.tracking_rmse_pos_m, summary.tracking_rmse_rot_deg) {
            (Some(p), Some(r)) => format!("{:.1} mm / {:.2}°", p * 1e3, r),
            _ => "n/a".into(),
        },
        summary.tracking_steps,
        summary.solve_us.mean,
        summary.failed_steps,
    );
}

/// The bounds every closed-loop run must meet: the hard input bound (commanded and on the
/// plant), the table, the case, and the manipulability.
fn assert_constraints(s: &Summary, z_min: f64) {
    let cfg = MpcConfig::paper();
    assert!(
        s.max_joint_accel <= cfg.accel_limit + 1e-9,
        "input bound: {}",
        s.max_joint_accel
    );
    assert!(
        s.max_plant_accel <= cfg.accel_limit + 1e-6,
        "plant accel: {}",
        s.max_plant_accel
    );
    assert!(
        s.min_type1_z_m >= z_min,
        "table: lowest z {}",
        s.min_type1_z_m
    );
    assert!(
        s.min_type2_delta >= 0.97,
        "case: lowest δ {}",
        s.min_type2_delta
    );
    // Soft, and not one the command guard holds: when the guard cuts a plan back near the
    // table the arm may pass the bound of 10⁻⁹ m³ (a hair from singular) by a few per cent
    // of it before the MPC brings it back.
    assert!(
        s.min_det_j >= cfg.min_manipulability * 0.95,
        "|det J| {}",
        s.min_det_j
    );
    assert_eq!(s.failed_steps, 0);
}

#[test]
fn paper_case_study_tracks_and_keeps_every_constraint() {
    let scenario = PaperScenario::new();
    let s = simulate(&scenario, scenario.duration());
    print(&s);
    assert_constraints(&s, 0.148);
    // The reference does go through both obstacles (the case study's point) ...
    assert!(s.constraints["type1_z_p3"].worst < 0.1501);
    assert!(s.tracking_steps > 100);
    // ... and where it is feasible the arm follows it.
    let (pos, rot) = (
        s.tracking_rmse_pos_m.unwrap(),
        s.tracking_rmse_rot_deg.unwrap(),
    );
    // 21 mm: the plan's own lag under the paper's weights, now that the arm does exactly
    // what the plan says (it ran ahead of its plan before the ramp commands, which made
    // the figure 19.7 mm).
    assert!(pos <= 0.0215, "position RMSE {pos}");
    assert!(rot <= 2.0, "orientation RMSE {rot}");
    // Also over every step of feasible reference, the catching up included.
    let (pos, rot) = (
        s.tracking_rmse_pos_feasible_m.unwrap(),
        s.tracking_rmse_rot_feasible_deg.unwrap(),
    );
    println!(
        "paper: over all {} steps of feasible reference {:.1} mm / {:.2}°",
        s.feasible_steps,
        pos * 1e3,
        rot
    );
    assert!(pos <= 0.02, "position RMSE, every feasible step {pos}");
    assert!(rot <= 2.0, "orientation RMSE, every feasible step {rot}");
}

fn mocap(name: &str) -> SampledScenario {
    let path = repo_root().join("tests/data/mocap").join(name);
    SampledScenario::from_csv(&path)
        .unwrap()
        .mapped_from_shoulder(1.7, default_shoulder(), &start_pose().orientation)
}

/// The recorded clips drive the hand far under the table (a hanging arm, scaled ×1.7) and
/// fast; the same figures as on the case study hold (the checks inside the first interval
/// keep the executed motion from dipping between nodes).
#[test]
fn recorded_human_motions_keep_the_constraints() {
    for clip in RECORDED_CLIPS {
        let scenario = mocap(clip);
        let s = simulate(&scenario, scenario.duration());
        print(&s);
        assert_constraints(&s, 0.148);
    }
}

/// A rehearsal before every sample (as `teleop run` does, to start each sample warm)
/// leaves every plan the same to the bit, on the case study and on every recorded motion.
#[test]
fn rehearsing_before_each_sample_changes_no_plan() {
    let mut scenarios: Vec<Box<dyn Scenario>> = vec![Box::new(PaperScenario::new())];
    for clip in RECORDED_CLIPS {
        scenarios.push(Box::new(mocap(clip)));
    }
    for scenario in &scenarios {
        let commands = |rehearse: bool| {
            let options = SimOptions {
                duration: scenario.duration().min(30.0),
                rehearse,
                ..Default::default()
            };
            let mut out = Vec::new();
            run(
                scenario.as_ref(),
                &options,
                |r| out.push((r.u.map(f64::to_bits), r.qp_iterations, r.status)),
                &mut |_| {},
            )
            .unwrap();
            out
        };
        let plain = commands(false);
        assert!(plain.len() >= 40);
        assert_eq!(plain, commands(true), "{}", scenario.name());
    }
}

/// A hand reference tens of metres away, or at 1e300 m (a wrong mapping, a wild forecast),
/// pulls the plan harder than the soft constraints' L1 price: without the reference radius
/// the arm went 0.8 m through the table. Moved onto the 4 m sphere about the shoulder, it
/// keeps the table within 4 mm of its bound and the case clear.
#[test]
fn a_reference_far_beyond_reach_does_not_pull_the_arm_through_the_table() {
    for depth in [100.0, 1e300] {
        let shoulder = default_shoulder() - nalgebra::Vector3::new(0.0, 0.0, depth);
        let scenario = SampledScenario::from_csv(
            &repo_root().join("tests/data/mocap/cmu_02_10_wash_self.csv"),
        )
        .unwrap()
        .mapped_from_shoulder(1.7, shoulder, &start_pose().orientation);
        let s = simulate(&scenario, scenario.duration());
        print(&s);
        assert_constraints(&s, 0.145);
    }
}

/// Runs `seconds` of the case study and hands every `every`-th QP the SQP solved, with the
/// solver's answer, to `check`.
fn captured_qps(seconds: f64, every: usize) -> Vec<(QpRecord, Vec<f64>)> {
    let scenario = PaperScenario::new();
    let options = SimOptions {
        duration: seconds,
        ..Default::default()
    };
    let mut out = Vec::new();
    let mut count = 0usize;
    run(&scenario, &options, |_| {}, &mut |solver| {
        count += 1;
        if count % every == 0 && solver.status() == teleop_core::qp::Status::Optimal {
            let n = solver.problem().n();
            out.push((
                record_of(solver, format!("qp{count}")),
                solver.x()[..n].to_vec(),
            ));
        }
    })
    .unwrap();
    out
}

#[test]
fn closed_loop_qps_agree_with_clarabel() {
    // 40 s covers reaching, the grasp under the table bound and the carry over the case.
    let qps = captured_qps(40.0, 7);
    assert!(qps.len() > 50);
    let mut worst_obj = 0.0f64;
    let mut worst_x = 0.0f64;
    for (rec, x) in &qps {
        let (x_ref, obj_ref) = clarabel_solve(rec).expect("Clarabel solves the MPC's QP");
        let obj = rec.objective(x);
        let rel = (obj - obj_ref).abs() / obj_ref.abs().max(1.0);
        let scale = x_ref.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        let dx = x
            .iter()
            .zip(&x_ref)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
            / scale;
        worst_obj = worst_obj.max(rel);
        worst_x = worst_x.max(dx);
        assert!(
            rel <= 1e-7,
            "{:?}: objective {obj} vs Clarabel {obj_ref}",
            rec.name
        );
        assert!(dx <= 1e-5, "{:?}: scaled |x − x_ref| {dx}", rec.name);
    }
    println!("{} closed-loop QPs: worst relative objective error {worst_obj:.2e}, worst scaled |x − x_ref| {worst_x:.2e}", qps.len());
}

/// Runs `steps` samples (Ts = 0.1 s, N = 10) of `scenario` in closed loop with the lagging
/// plant from the start joints and the straight-line forecast: `control(step, t, state,
/// forecast)` returns the `speedj` target of the sample.
fn closed_loop(
    scenario: &dyn Scenario,
    steps: usize,
    mut control: impl FnMut(usize, f64, &RobotState, &[Pose]) -> teleop_core::types::Joints,
) {
    let ts = 0.1;
    let mut plant = SimulatedUr5::new(PlantConfig::default(), start_joints());
    let mut predictor = LinearExtrapolation::default();
    let mut forecast = [scenario.pose(0.0); MAX_HORIZON];
    for step in 0..steps {
        let t = step as f64 * ts;
        let state = RobotState {
            theta: plant.q(),
            theta_dot: plant.qd(),
        };
        predictor.observe(t, &scenario.pose(t));
        predictor.forecast(ts, &mut forecast[..10]);
        let command = control(step, t, &state, &forecast[..10]);
        plant.speedj(command, 5.0);
        for _ in 0..10 {
            plant.advance(ts / 10.0);
        }
    }
}

#[test]
fn sqp_converges_to_a_kkt_point_and_five_steps_land_close() {
    // Sample closed-loop states of the case study, then solve each sample's NLP with the
    // iteration cap lifted and compare with the default five steps.
    let mut live = Box::new(Mpc::new(MpcConfig::paper()).unwrap());
    let mut checked = 0;
    let mut worst_gap = 0.0f64;
    closed_loop(&PaperScenario::new(), 400, |step, t, state, forecast| {
        if step % 40 == 20 {
            // The live controller as it stands, run to convergence on this sample.
            let mut exact = live.clone();
            exact.set_sqp_limits(200, 1e-12);
            let report = exact.step(state, forecast);
            let (kkt, last_step) = exact.kkt_residual(state, forecast).unwrap();
            assert!(
                kkt < 1e-6,
                "t = {t}: KKT residual {kkt} (last step {last_step}, {report:?})"
            );
            // The live controller's five warm-started steps against that optimum.
            let five = live.clone().step(state, forecast);
            let gap = (five.accel - report.accel).amax();
            worst_gap = worst_gap.max(gap);
            println!("t = {t:4.1}: KKT {kkt:.1e}; five-step first input within {gap:.2e} rad/s² of the optimum");
            checked += 1;
        }
        live.step(state, forecast).speed_command
    });
    assert!(checked >= 8);
    println!("worst five-step gap {worst_gap:.2e} rad/s²");
}

/// A Hessian held over a sample's SQP steps (`MpcConfig::held_hessian_tolerance`) changes
/// the path to a sample's optimum, never the optimum: at closed-loop samples of the case
/// study and of the fastest recorded motion, the SQP run to convergence with the Hessian
/// held and with a fresh one at every step reaches the same first input and KKT point.
#[test]
fn a_held_hessian_reaches_the_same_optimum() {
    let scenarios: Vec<Box<dyn Scenario>> = vec![
        Box::new(PaperScenario::new()),
        Box::new(mocap("cmu_06_14_crossover_dribble_shoot.csv")),
    ];
    // No work budget: it stops an SQP run to convergence.
    let cfg = MpcConfig {
        qp_budget: 0,
        ..MpcConfig::paper()
    };
    for scenario in &scenarios {
        let mut live = Box::new(Mpc::new(cfg.clone()).unwrap());
        let mut checked = 0;
        let steps = (scenario.duration() / 0.1) as usize;
        closed_loop(
            scenario.as_ref(),
            steps.min(300),
            |step, t, state, forecast| {
                if step % 15 == 7 {
                    let mut held = live.clone();
                    held.set_sqp_limits(300, 1e-11);
                    let a = held.step(state, forecast);
                    let (kkt, _) = held.kkt_residual(state, forecast).unwrap();
                    // The same warm start, with the Hessian of every step its own.
                    let mut fresh = live.clone();
                    fresh.set_sqp_limits(300, 1e-11);
                    fresh.set_held_hessian_tolerance(0.0);
                    let b = fresh.step(state, forecast);
                    let (kkt_b, _) = fresh.kkt_residual(state, forecast).unwrap();
                    println!(
                        "{} t = {t}: held {:?} {} its kkt {kkt:e}; fresh {:?} {} its kkt {kkt_b:e}",
                        scenario.name(),
                        a.status,
                        a.sqp_iterations,
                        b.status,
                        b.sqp_iterations
                    );
                    assert!(
                        kkt < 1e-6,
                        "{} t = {t}: KKT residual {kkt}",
                        scenario.name()
                    );
                    let gap = (a.accel - b.accel).amax();
                    assert!(
                        gap < 1e-6,
                        "{} t = {t}: first inputs {gap:e} rad/s² apart ({a:?} / {b:?})",
                        scenario.name()
                    );
                    checked += 1;
                }
                live.step(state, forecast).speed_command
            },
        );
        assert!(checked >= 2, "{}: {checked} samples", scenario.name());
    }
}

/// The line search's merit and the QP model describe the same problem: at closed-loop
/// samples of the case study, the gradient of the QP (in the plan change) equals the
/// central difference of the merit along every input, wherever no soft constraint is near
/// its bound (there the merit's penalty has a kink the QP models with its slacks).
#[test]
fn qp_gradient_is_the_merit_gradient() {
    use teleop_core::mpc::merit::merit;
    let cfg = MpcConfig::paper();
    let arm = teleop_core::kinematics::Arm::ur5();
    let mut live = Box::new(Mpc::new(cfg.clone()).unwrap());
    let n = cfg.horizon;
    let mut checked = 0;
    closed_loop(&PaperScenario::new(), 300, |step, t, state, forecast| {
        if step % 30 == 15 {
            // The plan the next sample linearizes at: the current one shifted by a node.
            let mut plan: Vec<_> = live.plan()[1..].to_vec();
            plan.push(live.plan()[n - 1]);
            let mut probe = live.clone();
            probe.set_sqp_limits(1, 1e-12);
            let mut g = Vec::new();
            let mut slack_free = true;
            probe.step_observed(state, forecast, &mut |solver| {
                g = solver.problem().g[..6 * n].to_vec();
                // Only rows far from their bound: the penalty is then locally zero.
                let p = solver.problem();
                slack_free = (0..p.m()).all(|r| {
                    // Rows read a·Δ (+ slack) against bounds given relative to the plan's
                    // values: a margin of 1e-3 either side.
                    p.lb_a[r] < -1e-3 && p.ub_a[r] > 1e-3
                });
            });
            if slack_free {
                let value = |plan: &[teleop_core::types::Joints]| {
                    merit(&cfg, &arm, &state.theta, &state.theta_dot, forecast, plan)
                };
                let h = 1e-6;
                let mut worst = 0.0f64;
                for (v, gv) in g.iter().enumerate() {
                    let (k, i) = (v / 6, v % 6);
                    let mut up = plan.clone();
                    let mut down = plan.clone();
                    up[k][i] += h;
                    down[k][i] -= h;
                    let fd = (value(&up) - value(&down)) / (2.0 * h);
                    worst = worst.max((fd - gv).abs() / (1.0 + gv.abs()));
                }
                println!(
                    "t = {t:4.1}: merit gradient vs QP gradient, worst relative gap {worst:.1e}"
                );
                assert!(worst < 1e-6, "t = {t}: gap {worst}");
                checked += 1;
            }
        }
        live.step(state, forecast).speed_command
    });
    assert!(
        checked >= 3,
        "only {checked} samples were free of active constraints"
    );
}

/// Solving each QP with only the slacks it needs (first none; the others fixed at zero,
/// kept so when their bound multipliers come out non-negative) gives the soft QP's optimum:
/// in closed loop on the case study and on a recorded motion that presses the arm onto the
/// table, the plans of the two formulations agree at every sample.
#[test]
fn hard_first_qps_give_the_soft_qps_plans() {
    let scenarios: Vec<Box<dyn Scenario>> = vec![
        Box::new(PaperScenario::new()),
        Box::new(mocap("cmu_02_06_bend_scoop_lift.csv")),
    ];
    for scenario in &scenarios {
        // Without the work budget: it may cut the two formulations' SQP steps differently.
        let mut hard_cfg = MpcConfig::paper();
        hard_cfg.qp_budget = 0;
        let mut soft_cfg = hard_cfg.clone();
        soft_cfg.hard_qp_first = false;
        let mut hard_first = Box::new(Mpc::new(hard_cfg).unwrap());
        let mut soft = Box::new(Mpc::new(soft_cfg).unwrap());
        let mut worst = 0.0f64;
        let steps = (scenario.duration().min(30.0) / 0.1) as usize;
        closed_loop(scenario.as_ref(), steps, |_, t, state, forecast| {
            let a = hard_first.step(state, forecast);
            let b = soft.step(state, forecast);
            assert_eq!(a.status, b.status, "{} t = {t}", scenario.name());
            for (pa, pb) in hard_first.plan().iter().zip(soft.plan()) {
                worst = worst.max((pa - pb).amax());
            }
            a.speed_command
        });
        println!(
            "{}: {steps} samples, plans within {worst:.1e} rad/s²",
            scenario.name()
        );
        assert!(worst < 1e-6, "{}: plans differ by {worst}", scenario.name());
    }
}

/// From a state with the end effector 5 cm under the table bound, at rest, the table rows
/// cannot be met at the first nodes: the hard QP is infeasible and the slacks of the rows
/// that block it come in (they come out positive), without all the others, and the plans
/// are the soft-only formulation's.
#[test]
fn hard_first_falls_back_to_the_soft_qp_when_the_constraints_cannot_be_met() {
    let arm = teleop_core::kinematics::Arm::ur5();
    let mut theta = start_joints();
    while arm.frames(&theta).ee_position()[2] > 0.10 {
        theta[1] += 0.005;
    }
    let mut reference = start_pose();
    reference.position =
        arm.frames(&theta).ee_position() - teleop_core::types::Vec3::new(0.0, 0.0, 0.05);
    let forecast = [reference; MAX_HORIZON];
    let mut soft_cfg = MpcConfig::paper();
    soft_cfg.hard_qp_first = false;
    let mut hard_first = Box::new(Mpc::new(MpcConfig::paper()).unwrap());
    let mut soft = Box::new(Mpc::new(soft_cfg).unwrap());
    let mut plant = SimulatedUr5::new(PlantConfig::default(), theta);
    let mut softened = 0;
    // Variables of the QPs the hard-first controller solved with some but not all slacks.
    let mut partial = 0;
    for _ in 0..10 {
        let state = RobotState {
            theta: plant.q(),
            theta_dot: plant.qd(),
        };
        let a = hard_first.step_observed(&state, &forecast[..10], &mut |solver| {
            let n = solver.problem().n();
            if n > 60 && n < 80 {
                partial += 1;
            }
        });
        let b = soft.step(&state, &forecast[..10]);
        assert!(a.status.is_ok() && b.status.is_ok(), "{a:?} {b:?}");
        if a.max_slack > 1e-6 {
            softened += 1;
        }
        for (pa, pb) in hard_first.plan().iter().zip(soft.plan()) {
            assert!((pa - pb).amax() < 1e-6, "{pa:?} vs {pb:?}");
        }
        plant.speedj(a.speed_command, 5.0);
        for _ in 0..10 {
            plant.advance(0.01);
        }
    }
    assert!(softened >= 1, "the soft QP was never needed");
    assert!(partial >= 1, "no QP carried only some of the slacks");
}

/// The obstacle rows inside the first interval are the linearization, in the first node's
/// inputs, of every Type-1 and Type-2 margin at the instants Ts·c/(checks + 1): their bound
/// is the margin on the plan the QP linearizes at, and their coefficients match central
/// differences of the margin through the forward kinematics along θ(t) = θ₀ + θ̇₀t + u₀t²/2.
#[test]
fn first_interval_rows_are_the_linearized_margins_between_the_nodes() {
    let cfg = MpcConfig::paper();
    assert!(cfg.interval_checks > 0);
    let arm = teleop_core::kinematics::Arm::ur5();
    let n = cfg.horizon;
    let mut live = Box::new(Mpc::new(cfg.clone()).unwrap());
    let mut checked = 0;
    let scenario = mocap("cmu_02_06_bend_scoop_lift.csv");
    closed_loop(&scenario, 80, |step, _, state, forecast| {
        if step % 20 == 10 {
            let u0 = live.plan()[1]; // the first input of the shifted plan
            let mut probe = live.clone();
            probe.set_sqp_limits(1, 1e-12);
            let mut rows = Vec::new();
            probe.step_observed(state, forecast, &mut |solver| {
                let p = solver.problem();
                for r in cfg.rows_per_node() * n..p.m() {
                    rows.push((p.a[r][..6].to_vec(), p.a[r][6 * n + 1], p.lb_a[r]));
                }
            });
            assert_eq!(rows.len(), cfg.interval_checks * cfg.obstacle_rows());
            let margins = |u: &teleop_core::types::Joints| {
                let mut out = Vec::new();
                for c in 1..=cfg.interval_checks {
                    let t = cfg.ts * c as f64 / (cfg.interval_checks + 1) as f64;
                    let theta = state.theta + state.theta_dot * t + u * (0.5 * t * t);
                    let frames = arm.frames(&theta);
                    for plane in cfg.planes.iter() {
                        for point in cfg.type1_points.iter() {
                            out.push(plane.margin(&point.position(&frames)) - point.radius);
                        }
                    }
                    for e in cfg.ellipsoids.iter() {
                        for point in cfg.type2_points.iter() {
                            out.push(e.delta(&point.position(&frames)) - 1.0);
                        }
                    }
                }
                out
            };
            let at_plan = margins(&u0);
            let h = 1e-6;
            for (r, (a, slack, lb)) in rows.iter().enumerate() {
                assert_eq!(*slack, 1.0, "row {r} shares node 1's Cartesian slack");
                assert!((-lb - at_plan[r]).abs() < 1e-12, "row {r}: bound {lb}");
                for i in 0..6 {
                    let mut up = u0;
                    let mut down = u0;
                    up[i] += h;
                    down[i] -= h;
                    let fd = (margins(&up)[r] - margins(&down)[r]) / (2.0 * h);
                    assert!(
                        (fd - a[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "row {r}, input {i}: {} vs {fd}",
                        a[i]
                    );
                }
            }
            checked += 1;
        }
        live.step(state, forecast).speed_command
    });
    assert_eq!(checked, 4);
}

/// The sample's QP work budget bounds the work of every sample, its QPs' set-ups and
/// working-set changes over the SQP steps and hard-first attempts together, and the samples
/// it cut say so; the plans stay usable (no failed step) on a recorded motion whose hardest
/// samples need more.
#[test]
fn the_work_budget_bounds_every_sample() {
    let scenario = mocap("cmu_02_10_wash_self.csv");
    let mut options = SimOptions {
        duration: 6.0,
        ..Default::default()
    };
    options.mpc.qp_budget = 40;
    let mut most = 0;
    let mut cut = 0;
    let result = run(
        &scenario,
        &options,
        |r| {
            most = most.max(r.qp_work);
            cut += usize::from(r.status == MpcStatus::WorkBudget);
            // Hard-QP changes count once, soft-QP changes 1.5 times, and every QP's set-up
            // besides: a unit for each solve (one at least a step), four for the first
            // step's factorization.
            let set_up = r.sqp_iterations + if r.sqp_iterations > 0 { 4 } else { 0 };
            assert!(
                r.qp_iterations + set_up <= r.qp_work,
                "{} changes over {} SQP steps, work {}",
                r.qp_iterations,
                r.sqp_iterations,
                r.qp_work
            );
        },
        &mut |_| {},
    )
    .unwrap();
    println!("budget 40: most QP work of a sample {most}, {cut} samples cut");
    assert!(most <= 40, "a sample spent {most}");
    assert!(cut > 0, "the budget never bound");
    assert_eq!(result.summary.failed_steps, 0);
}

/// The budget charges each QP's set-up, not its working-set changes alone: on the case
/// study, whose QPs change their working sets about once a solve, a budget of a few units
/// cuts samples that made only a couple of changes, while every sample keeps within it and
/// takes at least its first SQP step.
#[test]
fn the_work_budget_counts_each_qps_set_up() {
    let mut options = SimOptions {
        duration: 20.0,
        ..Default::default()
    };
    options.mpc.qp_budget = 8;
    let (mut samples, mut cut, mut cut_by_set_up) = (0u32, 0u32, 0u32);
    let result = run(
        &PaperScenario::new(),
        &options,
        |r| {
            samples += 1;
            if r.status == MpcStatus::WorkBudget {
                cut += 1;
                // Changes alone would have left 6 of the 8 units unspent.
                cut_by_set_up += u32::from(r.qp_iterations <= 2);
            }
            assert!(r.qp_work <= 8, "a sample spent {}", r.qp_work);
            assert!(r.sqp_iterations >= 1, "a sample took no SQP step");
        },
        &mut |_| {},
    )
    .unwrap();
    println!("budget 8: {cut} of {samples} samples cut, {cut_by_set_up} with two changes or fewer");
    assert!(
        cut_by_set_up > samples / 10,
        "{cut_by_set_up} of {samples} cut by their set-ups"
    );
    assert_eq!(result.summary.failed_steps, 0);
}
