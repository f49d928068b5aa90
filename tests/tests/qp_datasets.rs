//! The core QP solver on public benchmark QPs: the Maros–Meszaros problems that fit the
//! host capacity (to the published optimal value) and a closed-loop MPC sequence (cold and
//! warm started, to the same answers, warm with fewer iterations).
#![allow(clippy::needless_range_loop)] // index loops mirror the maths

use std::path::PathBuf;
use teleop_core::qp::{Settings, Status};
use teleop_host::qp_format::{read_file, QpRecord};
use teleop_host::qp_run::{
    boxed_solver, solve_record, with_large_stack, HostWorkingSet, SolveStatus,
};
use teleop_tests::{repo_root, shared_data};

fn data(name: &str) -> PathBuf {
    repo_root().join("tests").join("data").join("qp").join(name)
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

/// Solves every record; returns (name, status, objective, iterations) per record.
fn solve_all(recs: Vec<QpRecord>, warm: bool) -> Vec<(String, &'static str, f64, u32, Vec<f64>)> {
    with_large_stack(move || {
        let mut solver = boxed_solver();
        let settings = Settings::default();
        let mut ws: Option<HostWorkingSet> = None;
        let mut out = Vec::new();
        for rec in &recs {
            let o = solve_record(&mut *solver, rec, &settings, ws.as_ref(), 1, None);
            if warm && o.status != SolveStatus::TooLarge {
                ws = Some(solver.working_set().clone());
            }
            if o.status == SolveStatus::Solved(Status::Optimal) {
                let kkt = solver.kkt_residuals();
                let scale = rec
                    .h
                    .iter()
                    .chain(&rec.g)
                    .chain(&rec.a)
                    .fold(1.0f64, |a, v| a.max(v.abs()));
                assert!(
                    kkt.stationarity
                        <= 1e-9 * scale.max(o.x.iter().fold(1.0, |a, v| a.max(v.abs()))),
                    "{:?}: {kkt:?}",
                    rec.name
                );
            }
            out.push((
                rec.name.clone().unwrap_or_default(),
                o.status.as_str(),
                o.objective,
                o.iterations,
                o.x,
            ));
        }
        out
    })
}

#[test]
fn maros_meszaros_problems_that_fit_reach_the_published_optimum() {
    let recs = read_file(&data("maros_meszaros_small.jsonl")).unwrap();
    let refs: Vec<f64> = recs.iter().map(|r| r.ref_obj.unwrap()).collect();
    let dims: Vec<usize> = recs.iter().map(|r| r.n).collect();
    let results = solve_all(recs, false);
    assert!(dims.iter().filter(|&&n| n <= 111).count() >= 14);
    for ((name, status, obj, iters, _), r) in results.iter().zip(&refs) {
        println!(
            "{name:10} {status:8} {iters:4} it  obj {obj:.10e}  ref {r:.10e}  rel {:.1e}",
            relative(*obj, *r)
        );
        assert_eq!(*status, "optimal", "{name}");
        assert!(relative(*obj, *r) <= 1e-6, "{name}: {obj} vs {r}");
    }
}

#[test]
fn maros_meszaros_problems_beyond_capacity_are_reported_too_large() {
    let Some(dir) = shared_data() else {
        println!(
            "skipped: ../shared/data is absent (the full Maros–Meszaros file is not in the repo)"
        );
        return;
    };
    let path = dir.join("qp").join("maros_meszaros_pd.jsonl");
    if !path.is_file() {
        println!("skipped: {} is absent", path.display());
        return;
    }
    let recs: Vec<QpRecord> = read_file(&path)
        .unwrap()
        .into_iter()
        .filter(|r| r.n > 144 || r.m > 320)
        .collect();
    assert!(!recs.is_empty());
    for (name, status, ..) in solve_all(recs, false) {
        assert_eq!(status, "too_large", "{name}");
    }
}

#[test]
fn whlipbal_sequence_cold_and_warm_agree_and_warm_needs_fewer_iterations() {
    let recs = read_file(&data("mpc_whlipbal_sequence.jsonl")).unwrap();
    let refs: Vec<f64> = recs.iter().map(|r| r.ref_obj.unwrap()).collect();
    let cold = solve_all(recs.clone(), false);
    let warm = solve_all(recs, true);
    let (mut it_cold, mut it_warm) = (0, 0);
    for ((c, w), r) in cold.iter().zip(&warm).zip(&refs) {
        assert_eq!(c.1, "optimal", "{} cold", c.0);
        assert_eq!(w.1, "optimal", "{} warm", w.0);
        assert!(
            relative(c.2, *r) <= 1e-6,
            "{}: cold {} vs ref {r}",
            c.0,
            c.2
        );
        assert!(
            relative(w.2, c.2) <= 1e-9,
            "{}: warm {} vs cold {}",
            c.0,
            w.2,
            c.2
        );
        let scale = c.4.iter().fold(1.0f64, |a, v| a.max(v.abs()));
        let dx =
            c.4.iter()
                .zip(&w.4)
                .fold(0.0f64, |a, (u, v)| a.max((u - v).abs()));
        assert!(
            dx <= 1e-7 * scale,
            "{}: warm and cold x differ by {dx}",
            c.0
        );
        it_cold += c.3;
        it_warm += w.3;
    }
    println!("WHLIPBAL: {it_cold} iterations cold, {it_warm} warm");
    assert!(it_warm < it_cold, "warm {it_warm} vs cold {it_cold}");
}

#[test]
fn mpc_like_sequence_warm_matches_cold() {
    let recs = teleop_host::qp_gen::mpc_like_sequence(60, 200, 30, 7);
    let cold = solve_all(recs.clone(), false);
    let warm = solve_all(recs.clone(), true);
    let (mut it_cold, mut it_warm) = (0, 0);
    for (c, w) in cold.iter().zip(&warm) {
        assert_eq!(c.1, "optimal", "{}", c.0);
        assert_eq!(w.1, "optimal", "{}", w.0);
        assert!(
            relative(w.2, c.2) <= 1e-9,
            "{}: warm {} vs cold {}",
            c.0,
            w.2,
            c.2
        );
        it_cold += c.3;
        it_warm += w.3;
    }
    println!("MPC-like: {it_cold} iterations cold, {it_warm} warm");
    assert!(it_warm < it_cold);
    // Cross-check a few against Clarabel.
    for (rec, c) in recs.iter().zip(&cold).step_by(10) {
        let (_, obj_ref) = teleop_tests::qp_ref::clarabel_solve(rec).expect("Clarabel solves");
        assert!(
            relative(c.2, obj_ref) <= 1e-7,
            "{}: {} vs Clarabel {obj_ref}",
            c.0,
            c.2
        );
    }
    let _ = Status::Optimal;
}

/// A hard QP of a wild closed-loop sample (full SQP steps, nearly dependent rows), solved
/// from the working set the MPC passed: the solver once kept adding rows that rounding made
/// look independent until the working set outgrew n and the storage (a panic). It must end
/// with a status, at most n active constraints, and Clarabel's answer when optimal.
#[test]
fn a_nearly_dependent_warm_start_stays_within_n_active_constraints() {
    use teleop_core::mpc::MpcQpSolver;
    use teleop_core::qp::{ActiveConstraint, WorkingSet};
    let path = data("mpc_degenerate_warm.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let rec = teleop_host::qp_format::parse_line(text.lines().next().unwrap()).unwrap();
    let json: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let mut warm = WorkingSet::new();
    for entry in json["warm"].as_array().unwrap() {
        let index = entry[1].as_u64().unwrap() as u16;
        let c = match entry[0].as_str().unwrap() {
            "LowerBound" => ActiveConstraint::LowerBound(index),
            "UpperBound" => ActiveConstraint::UpperBound(index),
            "LowerRow" => ActiveConstraint::LowerRow(index),
            _ => ActiveConstraint::UpperRow(index),
        };
        assert!(warm.push(c));
    }
    with_large_stack(move || {
        let mut solver = Box::new(MpcQpSolver::new());
        rec.load_into(solver.problem_mut()).unwrap();
        let status = solver.solve(&Settings::default(), Some(&warm));
        assert!(solver.working_set().len() <= rec.n);
        let reference = teleop_tests::qp_ref::clarabel_solve(&rec);
        match status {
            Status::Optimal => {
                let (_, obj) = reference.expect("Clarabel solves what we call optimal");
                assert!(
                    relative(solver.objective(), obj) < 1e-6,
                    "{} vs {obj}",
                    solver.objective()
                );
            }
            Status::Infeasible => assert!(reference.is_none(), "Clarabel found a solution"),
            other => panic!("status {other:?}"),
        }
        println!(
            "degenerate warm start: {status:?}, {} active",
            solver.working_set().len()
        );
    });
}

/// Warm-started from another problem's working set, QPCBOEI2 ended `infeasible` (after 224
/// changes) although it is feasible: the warm verdict is confirmed from a cold start, which
/// finds the published optimum.
#[test]
fn an_infeasibility_found_from_a_foreign_warm_start_is_confirmed_cold() {
    let recs = read_file(&data("maros_meszaros_small.jsonl")).unwrap();
    let find = |name: &str| {
        recs.iter()
            .find(|r| r.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("{name} is in the file"))
            .clone()
    };
    let (blend, boei2) = (find("QPCBLEND"), find("QPCBOEI2"));
    let reference = boei2.ref_obj.unwrap();
    with_large_stack(move || {
        let mut solver = boxed_solver();
        let settings = Settings::default();
        let first = solve_record(&mut *solver, &blend, &settings, None, 1, None);
        assert_eq!(first.status, SolveStatus::Solved(Status::Optimal));
        let ws: HostWorkingSet = solver.working_set().clone();
        let o = solve_record(&mut *solver, &boei2, &settings, Some(&ws), 1, None);
        assert_eq!(
            o.status,
            SolveStatus::Solved(Status::Optimal),
            "after {} iterations",
            o.iterations
        );
        assert!(
            relative(o.objective, reference) <= 1e-6,
            "{} vs {reference}",
            o.objective
        );
    });
}
