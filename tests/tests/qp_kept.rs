//! The QP solver's kept factorizations: a solve that keeps the Cholesky factor of an
//! unchanged H ([`QpSolver::keep_factorization`]), and one that also keeps the active
//! constraints whose normals did not change ([`QpSolver::keep_active_set`]), against a
//! fresh solver's cold solve of the same problem, on random strictly convex QPs whose
//! linear cost, bounds and some rows move between two solves as an SQP's do.
#![allow(clippy::needless_range_loop)] // index loops mirror the maths

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_core::qp::{ActiveConstraint, Settings, Status};
use teleop_host::qp_format::QpRecord;
use teleop_host::qp_run::{boxed_solver, with_large_stack};
use teleop_tests::qp_ref::{random_qp, RandomQpSpec};

/// The QP moved as an SQP step moves it: the same H; g, every bound and the rows marked in
/// `moved` shifted at random (the others kept to the bit).
fn moved_qp(rng: &mut ChaCha8Rng, rec: &QpRecord, moved: &[bool]) -> QpRecord {
    let mut next = rec.clone();
    let n = rec.n;
    for g in next.g.iter_mut() {
        *g += 0.3 * rng.random_range(-1.0..1.0);
    }
    let mut nudge = |v: &mut f64| {
        if v.is_finite() {
            *v += 0.05 * rng.random_range(-1.0..1.0);
        }
    };
    for i in 0..rec.m {
        let (lo, hi) = (next.lb_a[i], next.ub_a[i]);
        let mut shift = 0.0;
        nudge(&mut shift);
        // Both sides by the same amount: an equality stays one, a range keeps its width.
        next.lb_a[i] = lo + shift;
        next.ub_a[i] = hi + shift;
    }
    for j in 0..n {
        let shift = 0.05 * rng.random_range(-1.0..1.0);
        if next.lb[j] != next.ub[j] {
            next.lb[j] += shift;
            next.ub[j] += shift;
            if next.lb[j] > next.ub[j] {
                next.lb[j] = next.ub[j];
            }
        }
    }
    for (i, &m) in moved.iter().enumerate() {
        if m {
            for a in next.a[i * n..(i + 1) * n].iter_mut() {
                if *a != 0.0 {
                    *a *= 1.0 + 0.2 * rng.random_range(-1.0..1.0);
                }
            }
        }
    }
    next
}

/// How a kept solve is told what it may keep.
#[derive(Clone, Copy, Debug)]
enum Keep {
    Factorization,
    ActiveSet,
}

/// Solves `cases` pairs: a QP cold, then the moved QP warm with `keep`, compared with a
/// fresh solver's cold solve of the moved QP (x and the objective).
fn kept_solves_match_cold_ones(seed: u64, cases: usize, keep: Keep) {
    with_large_stack(move || {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let settings = Settings::default();
        let mut solver = boxed_solver();
        let mut fresh = boxed_solver();
        let mut kept_rows = 0usize;
        for case in 0..cases {
            let n = rng.random_range(2..=80usize);
            let m = rng.random_range(0..=200usize);
            // Drawn in this order: the cases stay those the test has always run.
            let active = rng.random_range(0..=n);
            let diagonal_tail = rng.random_range(0..=n / 4);
            let spec = RandomQpSpec {
                diagonal_tail,
                ..RandomQpSpec::plain(n, m, active)
            };
            let (rec, _) = random_qp(&mut rng, &spec);
            rec.load_into(solver.problem_mut()).unwrap();
            assert_eq!(
                solver.solve(&settings, None),
                Status::Optimal,
                "case {case}"
            );
            let warm = solver.working_set().clone();
            let moved: Vec<bool> = (0..m).map(|_| rng.random_bool(0.3)).collect();
            let next = moved_qp(&mut rng, &rec, &moved);
            next.load_into(solver.problem_mut()).unwrap();
            assert!(
                solver.keep_factorization(),
                "case {case}: a factorization to keep"
            );
            if let Keep::ActiveSet = keep {
                let unchanged = |c: ActiveConstraint| match c {
                    ActiveConstraint::LowerRow(r) | ActiveConstraint::UpperRow(r) => {
                        !moved[r as usize]
                    }
                    _ => true,
                };
                kept_rows += warm.as_slice().iter().filter(|c| unchanged(**c)).count();
                assert!(solver.keep_active_set(unchanged), "case {case}");
            }
            let status = solver.solve(&settings, Some(&warm));
            next.load_into(fresh.problem_mut()).unwrap();
            let reference = fresh.solve(&settings, None);
            assert_eq!(status, reference, "case {case} ({spec:?}, {keep:?})");
            if reference != Status::Optimal {
                continue;
            }
            let kkt = solver.kkt_residuals();
            assert!(kkt.max() <= 1e-9, "case {case}: KKT residuals {kkt:?}");
            let scale = fresh.x().iter().fold(1.0f64, |a, v| a.max(v.abs()));
            let dx = solver
                .x()
                .iter()
                .zip(fresh.x())
                .fold(0.0f64, |a, (u, v)| a.max((u - v).abs()));
            assert!(
                dx <= 1e-7 * scale,
                "case {case} ({spec:?}, {keep:?}): |x − x_cold| = {dx:e}"
            );
        }
        if let Keep::ActiveSet = keep {
            // The test means something only if constraints were kept.
            assert!(kept_rows > cases, "only {kept_rows} kept constraints");
        }
    });
}

#[test]
fn a_kept_factorization_solves_as_a_fresh_one() {
    kept_solves_match_cold_ones(11, 300, Keep::Factorization);
}

#[test]
fn a_kept_active_set_solves_as_a_fresh_one() {
    kept_solves_match_cold_ones(12, 300, Keep::ActiveSet);
}

/// A small random QP of `n` variables and `m` rows, `active` of them active at its optimum.
fn small_qp(seed: u64, n: usize, m: usize, active: usize) -> QpRecord {
    random_qp(
        &mut ChaCha8Rng::seed_from_u64(seed),
        &RandomQpSpec::plain(n, m, active),
    )
    .0
}

#[test]
fn nothing_is_kept_without_a_factorization() {
    with_large_stack(|| {
        let mut solver = boxed_solver();
        let rec = small_qp(13, 5, 3, 2);
        rec.load_into(solver.problem_mut()).unwrap();
        assert!(!solver.keep_factorization(), "nothing factorized yet");
        assert!(!solver.keep_active_set(|_| true));
        assert_eq!(solver.solve(&Settings::default(), None), Status::Optimal);
        // An indefinite H fails to factorize: nothing is left to keep.
        solver.problem_mut().h[0][0] = -1.0;
        assert_eq!(
            solver.solve(&Settings::default(), None),
            Status::NumericalFailure
        );
        assert!(!solver.keep_factorization());
    });
}

/// Builds with debug assertions check the promise.
#[cfg(debug_assertions)]
#[test]
#[should_panic(expected = "H's dense block changed")]
fn a_broken_promise_is_caught_in_debug_builds() {
    with_large_stack(broken_promise);
}

/// Solves a QP, changes its H and promises it unchanged.
#[cfg(debug_assertions)]
fn broken_promise() {
    let mut solver = boxed_solver();
    let rec = small_qp(14, 6, 4, 3);
    rec.load_into(solver.problem_mut()).unwrap();
    assert_eq!(solver.solve(&Settings::default(), None), Status::Optimal);
    solver.problem_mut().h[1][1] += 1.0;
    assert!(solver.keep_factorization());
    let _ = solver.solve(&Settings::default(), None);
}
