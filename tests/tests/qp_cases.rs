//! The core QP solver on constructed cases: infeasibility, the iteration cap, warm starts
//! from the optimal working set, empty problems, capacity limits, ill-conditioned H,
//! badly scaled rows and linearly dependent equalities; which rows the feasibility scan
//! looks at; the certified distance bound and the multipliers it certifies with.
#![allow(clippy::needless_range_loop)] // index loops mirror the maths

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_core::qp::{ActiveConstraint, QpSolver, Settings, Status, WorkingSet};
use teleop_host::qp_format::QpRecord;
use teleop_host::qp_run::{boxed_solver, with_large_stack};
use teleop_tests::qp_ref::{clarabel_solve, random_qp, RandomQpSpec};

const INF: f64 = f64::INFINITY;

/// A small solver (fits any stack) loaded with `rec`.
fn small(rec: &QpRecord) -> Box<QpSolver<8, 8>> {
    let mut s = Box::new(QpSolver::<8, 8>::new());
    rec.load_into(s.problem_mut()).unwrap();
    s
}

/// A QP with identity Hessian on n variables.
fn identity_qp(n: usize, g: Vec<f64>, rows: &[(&[f64], f64, f64)]) -> QpRecord {
    let mut h = vec![0.0; n * n];
    for i in 0..n {
        h[i * n + i] = 1.0;
    }
    QpRecord {
        name: None,
        n,
        m: rows.len(),
        h,
        g,
        a: rows.iter().flat_map(|r| r.0.iter().copied()).collect(),
        lb_a: rows.iter().map(|r| r.1).collect(),
        ub_a: rows.iter().map(|r| r.2).collect(),
        lb: vec![-INF; n],
        ub: vec![INF; n],
        ref_obj: None,
    }
}

#[test]
fn contradictory_constraints_are_reported_infeasible() {
    let s = Settings::default();
    // x0 + x1 ≥ 3 with 0 ≤ x ≤ 1.
    let mut rec = identity_qp(2, vec![0.0, 0.0], &[(&[1.0, 1.0], 3.0, INF)]);
    rec.lb = vec![0.0; 2];
    rec.ub = vec![1.0; 2];
    let mut solver = small(&rec);
    assert_eq!(solver.solve(&s, None), Status::Infeasible);
    assert!(solver.iterations() < 20);
    // The same row twice with disjoint bounds.
    let rec = identity_qp(
        3,
        vec![1.0, 0.0, -1.0],
        &[(&[1.0, 2.0, 0.0], 1.0, INF), (&[1.0, 2.0, 0.0], -INF, 0.0)],
    );
    assert_eq!(small(&rec).solve(&s, None), Status::Infeasible);
    // Inconsistent equalities (parallel rows, different right-hand sides).
    let rec = identity_qp(
        2,
        vec![0.0, 0.0],
        &[(&[1.0, 1.0], 1.0, 1.0), (&[2.0, 2.0], 3.0, 3.0)],
    );
    assert_eq!(small(&rec).solve(&s, None), Status::Infeasible);
    // Contradictory bounds and an all-zero row that cannot hold.
    let mut rec = identity_qp(2, vec![0.0, 0.0], &[]);
    rec.lb = vec![0.0, 2.0];
    rec.ub = vec![1.0, 1.0];
    assert_eq!(small(&rec).solve(&s, None), Status::Infeasible);
    let rec = identity_qp(2, vec![0.0, 0.0], &[(&[0.0, 0.0], 1.0, 2.0)]);
    assert_eq!(small(&rec).solve(&s, None), Status::Infeasible);
}

#[test]
fn random_infeasible_qps_are_reported_infeasible() {
    // Rows r_i x ≤ b_i (i < k) and their positive combination Σ c_i r_i x ≥ Σ c_i b_i + 1.
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut solver = boxed_solver();
        for case in 0..200 {
            let n = rng.random_range(2..=40usize);
            let m = rng.random_range(2..=60usize);
            let (mut rec, _) = random_qp(
                &mut rng,
                &RandomQpSpec {
                    n,
                    m,
                    active: n / 2,
                    weak: 0.0,
                    redundant: 0,
                    h_spread: 0.0,
                    row_spread: 0.0,
                    diagonal_tail: 0,
                },
            );
            let k = rng.random_range(1..=m.min(n + 3));
            let mut comb = vec![0.0; n];
            let mut rhs = 1.0;
            for i in 0..k {
                let c = rng.random_range(0.1..2.0);
                rec.ub_a[i] = rec.ub_a[i].min(rec.lb_a[i].max(-5.0) + 1.0);
                if !rec.ub_a[i].is_finite() {
                    rec.ub_a[i] = 1.0;
                }
                rec.lb_a[i] = rec.lb_a[i].min(rec.ub_a[i]);
                for j in 0..n {
                    comb[j] += c * rec.a[i * n + j];
                }
                rhs += c * rec.ub_a[i];
            }
            rec.a.extend_from_slice(&comb);
            rec.lb_a.push(rhs);
            rec.ub_a.push(INF);
            rec.m += 1;
            rec.load_into(solver.problem_mut()).unwrap();
            let status = solver.solve(&Settings::default(), None);
            assert_eq!(
                status,
                Status::Infeasible,
                "case {case} (n {n}, m {m}, k {k})"
            );
            assert!(
                solver.iterations() < 4 * (n + m) as u32,
                "case {case}: {} iterations",
                solver.iterations()
            );
        }
    });
}

#[test]
fn iteration_cap_returns_the_status_and_the_last_iterate() {
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (rec, _) = random_qp(
            &mut rng,
            &RandomQpSpec {
                n: 40,
                m: 120,
                active: 30,
                weak: 0.0,
                redundant: 0,
                h_spread: 0.0,
                row_spread: 0.0,
                diagonal_tail: 0,
            },
        );
        let mut solver = boxed_solver();
        rec.load_into(solver.problem_mut()).unwrap();
        assert_eq!(solver.solve(&Settings::default(), None), Status::Optimal);
        let optimum = solver.objective();
        let full = solver.iterations();
        assert!(full > 10);
        let capped = Settings {
            max_iterations: 5,
            ..Settings::default()
        };
        assert_eq!(solver.solve(&capped, None), Status::IterationLimit);
        assert_eq!(solver.iterations(), 5);
        assert!(solver.x().iter().all(|v| v.is_finite()));
        // The dual method's iterates minimize a relaxation: never above the optimum.
        assert!(solver.objective() <= optimum + 1e-9 * optimum.abs().max(1.0));
        assert!(solver.kkt_residuals().primal > 0.0);
        // Resuming from the capped working set finishes the job.
        let ws = solver.working_set().clone();
        assert_eq!(
            solver.solve(&Settings::default(), Some(&ws)),
            Status::Optimal
        );
        assert!((solver.objective() - optimum).abs() <= 1e-9 * optimum.abs().max(1.0));
    });
}

#[test]
fn warm_start_from_the_optimal_working_set_takes_at_most_one_iteration() {
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut solver = boxed_solver();
        for case in 0..200 {
            let n = rng.random_range(1..=80usize);
            let m = rng.random_range(0..=200usize);
            let active = rng.random_range(0..=n);
            let (rec, _) = random_qp(&mut rng, &RandomQpSpec::plain(n, m, active));
            rec.load_into(solver.problem_mut()).unwrap();
            assert_eq!(solver.solve(&Settings::default(), None), Status::Optimal);
            let x_cold = solver.x().to_vec();
            let ws = solver.working_set().clone();
            assert_eq!(
                solver.solve(&Settings::default(), Some(&ws)),
                Status::Optimal
            );
            assert!(
                solver.iterations() <= 1,
                "case {case}: {} iterations",
                solver.iterations()
            );
            let dx = solver
                .x()
                .iter()
                .zip(&x_cold)
                .fold(0.0f64, |a, (u, v)| a.max((u - v).abs()));
            assert!(dx <= 1e-9, "case {case}: {dx}");
        }
    });
}

#[test]
fn a_warm_set_that_does_not_fit_is_ignored_safely() {
    let rec = identity_qp(2, vec![-1.0, -1.0], &[(&[1.0, 1.0], -INF, 1.0)]);
    let mut solver = small(&rec);
    let mut ws = WorkingSet::<8>::new();
    for c in [
        ActiveConstraint::LowerBound(0), // absent bound
        ActiveConstraint::UpperRow(7),   // out of range
        ActiveConstraint::LowerRow(0),   // absent side
        ActiveConstraint::UpperRow(0),   // the right one
        ActiveConstraint::UpperRow(0),   // duplicate
    ] {
        ws.push(c);
    }
    assert_eq!(
        solver.solve(&Settings::default(), Some(&ws)),
        Status::Optimal
    );
    assert!((solver.x()[0] - 0.5).abs() < 1e-12 && (solver.x()[1] - 0.5).abs() < 1e-12);
    assert_eq!(
        solver.working_set().as_slice(),
        &[ActiveConstraint::UpperRow(0)]
    );
}

/// The feasibility scan looks only at rows with a finite side, listed when the problem is
/// validated: a free row is never taken, a row given a finite side by later data is, and
/// dropping rows or variables keeps the list right.
#[test]
fn rows_are_scanned_by_their_current_bounds() {
    let s = Settings::default();
    // min ½‖x‖² − 2x₀ − 2x₁ (free optimum (2, 2)), row 0 = x₀ free, row 1 = x₁ ≤ 1.
    let rec = identity_qp(
        2,
        vec![-2.0, -2.0],
        &[(&[1.0, 0.0], -INF, INF), (&[0.0, 1.0], -INF, 1.0)],
    );
    let mut solver = small(&rec);
    let close = |x: &[f64], want: [f64; 2]| x.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12);
    assert_eq!(solver.solve(&s, None), Status::Optimal);
    assert!(close(solver.x(), [2.0, 1.0]), "{:?}", solver.x());
    assert_eq!(solver.lambda_rows()[0], 0.0);
    // Row 0 gets an upper side under the same sparsity: x₀ ≤ 0.5 now binds.
    solver.scan_row_pattern();
    solver.problem_mut_same_pattern().ub_a[0] = 0.5;
    assert_eq!(solver.solve(&s, None), Status::Optimal);
    assert!(close(solver.x(), [0.5, 1.0]), "{:?}", solver.x());
    // Row 0 free again, warm-started from the set that held it.
    let warm = solver.working_set().clone();
    solver.problem_mut().ub_a[0] = INF;
    assert_eq!(solver.solve(&s, Some(&warm)), Status::Optimal);
    assert!(close(solver.x(), [2.0, 1.0]), "{:?}", solver.x());
    // Row 1 dropped from a validated problem: nothing binds.
    solver.set_dims(2, 1).unwrap();
    assert_eq!(solver.solve(&s, None), Status::Optimal);
    assert!(close(solver.x(), [2.0, 2.0]), "{:?}", solver.x());
}

#[test]
fn empty_problems_are_solved() {
    let s = Settings::default();
    let mut solver = Box::new(QpSolver::<8, 8>::new());
    solver.set_dims(0, 0).unwrap();
    assert_eq!(solver.solve(&s, None), Status::Optimal);
    assert!(solver.x().is_empty());
    // n = 0 with consistent all-zero rows.
    let rec = QpRecord {
        name: None,
        n: 0,
        m: 2,
        h: vec![],
        g: vec![],
        a: vec![],
        lb_a: vec![-1.0, -INF],
        ub_a: vec![1.0, 0.0],
        lb: vec![],
        ub: vec![],
        ref_obj: None,
    };
    assert_eq!(small(&rec).solve(&s, None), Status::Optimal);
    // m = 0: the unconstrained minimizer.
    let rec = identity_qp(3, vec![1.0, -2.0, 3.0], &[]);
    let mut solver = small(&rec);
    assert_eq!(solver.solve(&s, None), Status::Optimal);
    assert_eq!(solver.x(), &[-1.0, 2.0, -3.0]);
    assert_eq!(solver.iterations(), 0);
}

#[test]
fn dimensions_beyond_capacity_are_refused_and_bad_data_reported() {
    let mut solver = Box::new(QpSolver::<8, 8>::new());
    assert!(solver.set_dims(9, 0).is_err());
    assert!(solver.set_dims(8, 9).is_err());
    assert!(solver.set_dims(8, 8).is_ok());
    // Not positive definite.
    let mut rec = identity_qp(2, vec![0.0, 0.0], &[]);
    rec.h = vec![1.0, 2.0, 2.0, 1.0];
    assert_eq!(
        small(&rec).solve(&Settings::default(), None),
        Status::NumericalFailure
    );
    // NaN in the data.
    let mut rec = identity_qp(2, vec![f64::NAN, 0.0], &[]);
    assert_eq!(
        small(&rec).solve(&Settings::default(), None),
        Status::NumericalFailure
    );
    rec.g = vec![0.0, 0.0];
    rec.h[1] = f64::NAN;
    assert_eq!(
        small(&rec).solve(&Settings::default(), None),
        Status::NumericalFailure
    );
}

#[test]
fn dependent_equalities_and_duplicate_rows_are_handled() {
    // x0 + x1 = 1 given three times (scaled), plus x0 − x1 ≤ 0 twice.
    let rec = identity_qp(
        3,
        vec![-2.0, 1.0, 0.5],
        &[
            (&[1.0, 1.0, 0.0], 1.0, 1.0),
            (&[2.0, 2.0, 0.0], 2.0, 2.0),
            (&[-3.0, -3.0, 0.0], -3.0, -3.0),
            (&[1.0, -1.0, 0.0], -INF, 0.0),
            (&[10.0, -10.0, 0.0], -INF, 0.0),
        ],
    );
    let mut solver = small(&rec);
    assert_eq!(solver.solve(&Settings::default(), None), Status::Optimal);
    let (x_ref, obj_ref) = clarabel_solve(&rec).unwrap();
    assert!(
        (solver.objective() - obj_ref).abs() < 1e-8,
        "{} vs {obj_ref}",
        solver.objective()
    );
    for (a, b) in solver.x().iter().zip(&x_ref) {
        assert!((a - b).abs() < 1e-6);
    }
    assert!(
        solver.kkt_residuals().max() < 1e-12,
        "{:?}",
        solver.kkt_residuals()
    );
}

/// Random QPs with a known optimum but badly conditioned H or badly scaled rows.
fn run_hard(seed: u64, h_spread: f64, row_spread: f64) {
    with_large_stack(move || {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut solver = boxed_solver();
        let mut worst = (0.0f64, 0.0f64);
        for case in 0..150 {
            let n = rng.random_range(2..=60usize);
            let m = rng.random_range(0..=150usize);
            let active = rng.random_range(0..=n);
            let spec = RandomQpSpec {
                n,
                m,
                active,
                weak: 0.1,
                redundant: 2,
                h_spread,
                row_spread,
                diagonal_tail: 0,
            };
            let (rec, x_star) = random_qp(&mut rng, &spec);
            rec.load_into(solver.problem_mut()).unwrap();
            assert_eq!(
                solver.solve(&Settings::default(), None),
                Status::Optimal,
                "case {case} {spec:?}"
            );
            let obj_star = rec.objective(&x_star);
            let obj_rel = (solver.objective() - obj_star).abs() / obj_star.abs().max(1.0);
            let kkt = solver.kkt_residuals();
            // Relative to the data's size: gradients reach ‖H‖·‖x‖.
            let h_max = rec.h.iter().fold(1.0f64, |a, v| a.max(v.abs()));
            let a_max = rec.a.iter().fold(1.0f64, |a, v| a.max(v.abs()));
            let kkt_rel = (kkt.stationarity / h_max).max(kkt.primal / a_max);
            assert!(
                obj_rel <= 1e-7,
                "case {case} {spec:?}: objective off by {obj_rel:e}"
            );
            assert!(kkt_rel <= 1e-9, "case {case} {spec:?}: {kkt:?}");
            worst = (worst.0.max(obj_rel), worst.1.max(kkt_rel));
        }
        println!("h_spread {h_spread}, row_spread {row_spread}: worst objective error {:.1e}, KKT {:.1e}", worst.0, worst.1);
    });
}

#[test]
fn ill_conditioned_hessians_are_solved() {
    // Variable scalings over 10⁴ give cond(H) up to about 10⁸ times that of BᵀB/n + μI.
    run_hard(31, 4.0, 0.0);
}

#[test]
fn badly_scaled_rows_are_solved() {
    // Row norms spread over six orders of magnitude.
    run_hard(32, 0.0, 6.0);
}

#[test]
fn solves_are_deterministic_and_reset_clears_in_place() {
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let spec = RandomQpSpec {
            n: 50,
            m: 150,
            active: 30,
            weak: 0.2,
            redundant: 3,
            h_spread: 1.0,
            row_spread: 1.0,
            diagonal_tail: 0,
        };
        let (rec, _) = random_qp(&mut rng, &spec);
        let mut a = boxed_solver();
        let mut b = boxed_solver();
        rec.load_into(a.problem_mut()).unwrap();
        rec.load_into(b.problem_mut()).unwrap();
        assert_eq!(a.solve(&Settings::default(), None), Status::Optimal);
        assert_eq!(b.solve(&Settings::default(), None), Status::Optimal);
        let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(a.x()), bits(b.x()));
        assert_eq!(bits(a.lambda_rows()), bits(b.lambda_rows()));
        assert_eq!(a.working_set(), b.working_set());
        a.reset();
        assert_eq!(a.status(), Status::Unsolved);
        assert_eq!(a.problem().n(), 0);
        assert!(a.working_set().is_empty());
        rec.load_into(a.problem_mut()).unwrap();
        assert_eq!(a.solve(&Settings::default(), None), Status::Optimal);
        assert_eq!(bits(a.x()), bits(b.x()));
    });
}

/// `distance_bound` is a true bound: after a solve, perturb the gradient (the constraints,
/// hence the feasibility of the old optimum, unchanged), and the bound from the old
/// optimum and multipliers with H's exact smallest eigenvalue covers the distance to the
/// new optimum, and shrinks with the perturbation.
#[test]
fn distance_bound_covers_the_distance_to_the_new_optimum() {
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut solver = boxed_solver();
        let settings = Settings::default();
        let mut certified = 0;
        for case in 0..300 {
            let n = rng.random_range(2..=40usize);
            let m = rng.random_range(0..=60usize);
            let spec = RandomQpSpec::plain(n, m, rng.random_range(0..=n));
            let (rec, _) = random_qp(&mut rng, &spec);
            let modulus = smallest_eigenvalue_from_below(&rec.h, n);
            rec.load_into(solver.problem_mut()).unwrap();
            assert_eq!(solver.solve(&settings, None), Status::Optimal);
            let x0 = solver.x().to_vec();
            let (lambda_bounds, lambda_rows) = (
                solver.lambda_bounds().to_vec(),
                solver.lambda_rows().to_vec(),
            );
            let scale = 10f64.powf(rng.random_range(-8.0..-1.0));
            let mut perturbed = rec.clone();
            for g in perturbed.g.iter_mut() {
                *g += scale * rng.random_range(-1.0..1.0);
            }
            perturbed.load_into(solver.problem_mut()).unwrap();
            let Ok(bound) =
                solver.distance_bound(&x0, &lambda_bounds, &lambda_rows, modulus, &settings)
            else {
                panic!("case {case}: the old optimum is feasible, a bound must exist");
            };
            // The bound is computed from the old multipliers: solve afterwards.
            assert_eq!(solver.solve(&settings, None), Status::Optimal);
            let distance = solver
                .x()
                .iter()
                .zip(&x0)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            assert!(
                bound >= distance * (1.0 - 1e-9) - 1e-12,
                "case {case}: bound {bound:e} < distance {distance:e}"
            );
            if scale < 1e-6 {
                assert!(
                    bound < 1e-3,
                    "case {case}: bound {bound:e} at scale {scale:e}"
                );
            }
            certified += 1;
        }
        assert_eq!(certified, 300);
    });
}

/// `distance_bound` certifies with the multipliers it is given, not with the solver's own:
/// after a solve, multipliers of half the size (still of the right signs) give exactly the
/// formula's bound, (‖r‖ + √(‖r‖² + 2μC)) / μ with r = Hx₀ + g − λ_x − Aᵀλ_A and C the
/// complementarity gap, recomputed here from the problem's data.
#[test]
fn distance_bound_uses_the_multipliers_passed() {
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let mut solver = boxed_solver();
        let settings = Settings::default();
        let modulus = 0.5;
        let mut with_active_rows = 0;
        for case in 0..50 {
            let n = rng.random_range(2..=30usize);
            let m = rng.random_range(1..=40usize);
            let spec = RandomQpSpec::plain(n, m, rng.random_range(1..=n.min(m)));
            let (rec, _) = random_qp(&mut rng, &spec);
            rec.load_into(solver.problem_mut()).unwrap();
            assert_eq!(solver.solve(&settings, None), Status::Optimal);
            let x0 = solver.x().to_vec();
            let half = |l: &[f64]| l.iter().map(|v| 0.5 * v).collect::<Vec<_>>();
            let lambda_bounds = half(solver.lambda_bounds());
            let lambda_rows = half(solver.lambda_rows());
            with_active_rows += usize::from(lambda_rows.iter().any(|l| *l != 0.0));
            let bound = solver
                .distance_bound(&x0, &lambda_bounds, &lambda_rows, modulus, &settings)
                .unwrap_or_else(|_| panic!("case {case}: the optimum is feasible"));

            let mut r: Vec<f64> = (0..n)
                .map(|i| {
                    let hx: f64 = (0..n).map(|j| rec.h[i * n + j] * x0[j]).sum();
                    hx + rec.g[i] - lambda_bounds[i]
                })
                .collect();
            let gap_of = |value: f64, lo: f64, hi: f64, l: f64| {
                if l > 0.0 {
                    l * (value - lo).max(0.0)
                } else if l < 0.0 {
                    -l * (hi - value).max(0.0)
                } else {
                    0.0
                }
            };
            let mut gap = 0.0;
            for j in 0..n {
                gap += gap_of(x0[j], rec.lb[j], rec.ub[j], lambda_bounds[j]);
            }
            for i in 0..m {
                let row = &rec.a[i * n..(i + 1) * n];
                let value: f64 = row.iter().zip(&x0).map(|(a, x)| a * x).sum();
                gap += gap_of(value, rec.lb_a[i], rec.ub_a[i], lambda_rows[i]);
                for j in 0..n {
                    r[j] -= lambda_rows[i] * row[j];
                }
            }
            let r_norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
            let expected = (r_norm + (r_norm * r_norm + 2.0 * modulus * gap).sqrt()) / modulus;
            assert!(
                (bound - expected).abs() <= 1e-9 * (1.0 + expected),
                "case {case}: bound {bound:e}, formula {expected:e}"
            );
        }
        assert!(
            with_active_rows >= 25,
            "{with_active_rows} of 50 cases have an active row"
        );
    });
}

/// A lower bound on the smallest eigenvalue of the symmetric positive definite n×n `h`
/// (row-major), within 1e-9 relative: bisection on the positive definiteness of H − tI.
fn smallest_eigenvalue_from_below(h: &[f64], n: usize) -> f64 {
    let positive_definite = |t: f64| {
        let mut l = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let mut s = h[i * n + j] - if i == j { t } else { 0.0 };
                for k in 0..j {
                    s -= l[i * n + k] * l[j * n + k];
                }
                if i == j {
                    if s <= 0.0 {
                        return false;
                    }
                    l[i * n + i] = s.sqrt();
                } else {
                    l[i * n + j] = s / l[j * n + j];
                }
            }
        }
        true
    };
    let (mut lo, mut hi) = (
        0.0,
        (0..n).map(|i| h[i * n + i]).fold(f64::INFINITY, f64::min),
    );
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if positive_definite(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-9 * hi {
            break;
        }
    }
    lo
}

/// A sparse random problem (each row nonzero on a random subset of columns) and a copy of
/// it with new values on the same sparsity: solved through `problem_mut_same_pattern`
/// after a structural scan, it gives bit for bit the solution of a solver that scans the
/// new problem itself; with its trailing variables dropped (the kept supports cut, the
/// scanned ones found afresh, so sums run in another order) the same to rounding.
#[test]
fn a_kept_row_pattern_gives_the_scanned_solution() {
    with_large_stack(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (n, m) = (30, 60);
        let mask: Vec<bool> = (0..n * m).map(|_| rng.random_bool(0.4)).collect();
        let spec = RandomQpSpec {
            n,
            m,
            active: 8,
            weak: 0.2,
            redundant: 0,
            h_spread: 1.0,
            row_spread: 1.0,
            diagonal_tail: 0,
        };
        let sparse = |rng: &mut ChaCha8Rng| {
            let (mut rec, _) = random_qp(rng, &spec);
            for (v, keep) in rec.a.iter_mut().zip(&mask) {
                if !keep {
                    *v = 0.0;
                }
            }
            // Keep x = 0 feasible, so that the sparser rows stay a feasible problem.
            for (lo, hi) in rec.lb_a.iter_mut().zip(rec.ub_a.iter_mut()) {
                *lo = lo.min(0.0);
                *hi = hi.max(0.0);
            }
            for (lo, hi) in rec.lb.iter_mut().zip(rec.ub.iter_mut()) {
                *lo = lo.min(0.0);
                *hi = hi.max(0.0);
            }
            rec
        };
        let first = sparse(&mut rng);
        let second = sparse(&mut rng);
        let mut kept = boxed_solver();
        // The structure: a one wherever a row may be nonzero.
        let mut structure = first.clone();
        for (v, keep) in structure.a.iter_mut().zip(&mask) {
            *v = if *keep { 1.0 } else { 0.0 };
        }
        structure.load_into(kept.problem_mut()).unwrap();
        kept.scan_row_pattern();
        let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for (rec, vars) in [(&first, n), (&second, n), (&second, n - 5)] {
            rec.load_into(kept.problem_mut_same_pattern()).unwrap();
            kept.set_dims(vars, m).unwrap();
            let mut scanned = boxed_solver();
            rec.load_into(scanned.problem_mut()).unwrap();
            scanned.set_dims(vars, m).unwrap();
            assert_eq!(kept.solve(&Settings::default(), None), Status::Optimal);
            assert_eq!(scanned.solve(&Settings::default(), None), Status::Optimal);
            if vars == n {
                assert_eq!(bits(kept.x()), bits(scanned.x()));
                assert_eq!(bits(kept.lambda_rows()), bits(scanned.lambda_rows()));
            } else {
                for (a, b) in kept.x().iter().zip(scanned.x()) {
                    assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
            assert!(
                kept.working_set().len() > 3,
                "too few active constraints to tell"
            );
        }
    });
}

/// A row that leaves the sparsity it was promised to keep is caught (in builds with debug
/// assertions, as the tests run).
#[cfg(debug_assertions)]
#[test]
#[should_panic(expected = "left its promised sparsity")]
fn a_broken_row_pattern_promise_is_caught() {
    with_large_stack(|| {
        let mut solver = boxed_solver();
        let rec = identity_qp(3, vec![1.0, 1.0, 1.0], &[(&[1.0, 0.0, 0.0], -1.0, 1.0)]);
        rec.load_into(solver.problem_mut()).unwrap();
        solver.scan_row_pattern();
        solver.problem_mut_same_pattern().a[0][2] = 1.0;
        solver.solve(&Settings::default(), None);
    });
}
