//! Cross-check of the core QP solver against Clarabel on 2000 random strictly convex QPs
//! (n ≤ 80, m ≤ 300; bounds, one- and two-sided rows, equalities; active sets from empty
//! to full, with weakly active and linearly dependent active constraints), and against
//! the optimum known by construction; 500 more with H diagonal outside a leading block.
#![allow(clippy::needless_range_loop)] // index loops mirror the maths

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_core::qp::{Settings, Status};
use teleop_host::qp_run::{boxed_solver, with_large_stack};
use teleop_tests::qp_ref::{clarabel_solve, random_qp, RandomQpSpec};

/// Worst errors seen over a batch.
#[derive(Default, Debug)]
struct Worst {
    obj_rel: f64,
    x_scaled: f64,
    x_star: f64,
    kkt: f64,
    iterations: u32,
    clarabel_failures: usize,
}

fn run_batch(seed: u64, cases: usize, degenerate: bool, diagonal_tail: bool) -> Worst {
    with_large_stack(move || {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut solver = boxed_solver();
        let settings = Settings::default();
        let mut worst = Worst::default();
        for case in 0..cases {
            let n = rng.random_range(1..=80usize);
            let redundant = if degenerate {
                rng.random_range(0..=6usize)
            } else {
                0
            };
            let m = rng.random_range(0..=300 - redundant);
            let active = match case % 10 {
                0 => 0,
                1 => n,
                _ => rng.random_range(0..=n),
            };
            let spec = RandomQpSpec {
                n,
                m,
                active,
                weak: if degenerate { 0.3 } else { 0.0 },
                redundant,
                h_spread: 0.0,
                row_spread: 0.0,
                diagonal_tail: if diagonal_tail {
                    rng.random_range(0..=n)
                } else {
                    0
                },
            };
            let (rec, x_star) = random_qp(&mut rng, &spec);
            rec.load_into(solver.problem_mut()).unwrap();
            let status = solver.solve(&settings, None);
            assert_eq!(status, Status::Optimal, "case {case} ({spec:?})");
            let x = solver.x().to_vec();
            let obj = rec.objective(&x);
            let kkt = solver.kkt_residuals();
            assert!(
                kkt.max() <= 1e-9,
                "case {case} ({spec:?}): KKT residuals {kkt:?}"
            );
            let xs = x_star.iter().fold(1.0f64, |a, v| a.max(v.abs()));
            let e_star = x
                .iter()
                .zip(&x_star)
                .fold(0.0f64, |a, (u, v)| a.max((u - v).abs()))
                / xs;
            assert!(
                e_star <= 1e-6,
                "case {case} ({spec:?}): |x − x*| = {e_star:e}"
            );
            match clarabel_solve(&rec) {
                Some((x_ref, obj_ref)) => {
                    let obj_rel = (obj - obj_ref).abs() / obj_ref.abs().max(1.0);
                    let scale = x_ref.iter().fold(1.0f64, |a, v| a.max(v.abs()));
                    let x_err = x
                        .iter()
                        .zip(&x_ref)
                        .fold(0.0f64, |a, (u, v)| a.max((u - v).abs()))
                        / scale;
                    assert!(
                        obj_rel <= 1e-7,
                        "case {case} ({spec:?}): objective {obj} vs Clarabel {obj_ref}"
                    );
                    assert!(
                        x_err <= 1e-5,
                        "case {case} ({spec:?}): |x − x_clarabel| = {x_err:e}"
                    );
                    worst.obj_rel = worst.obj_rel.max(obj_rel);
                    worst.x_scaled = worst.x_scaled.max(x_err);
                }
                None => worst.clarabel_failures += 1,
            }
            worst.x_star = worst.x_star.max(e_star);
            worst.kkt = worst.kkt.max(kkt.max());
            worst.iterations = worst.iterations.max(solver.iterations());
        }
        println!(
            "{cases} QPs (degenerate: {degenerate}, diagonal tail: {diagonal_tail}): worst {worst:?}"
        );
        assert!(
            worst.clarabel_failures * 200 <= cases,
            "Clarabel failed too often: {worst:?}"
        );
        worst
    })
}

#[test]
fn thousand_random_qps_match_clarabel() {
    run_batch(11, 1000, false, false);
}

#[test]
fn thousand_degenerate_random_qps_match_clarabel() {
    run_batch(12, 1000, true, false);
}

/// H diagonal outside a leading block (as with the MPC's slacks): the factorization takes
/// the diagonal part as such.
#[test]
fn random_qps_with_a_diagonal_tail_match_clarabel() {
    run_batch(13, 500, false, true);
}
