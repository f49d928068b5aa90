//! Reference solutions and generated problems for the QP solver tests: Clarabel (interior
//! point, an independent method) with tight tolerances, and random QPs whose optimum is
//! known by construction.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use teleop_host::qp_format::QpRecord;

/// Clarabel's solution (x, objective) of `rec`, or None when it does not report solved.
pub fn clarabel_solve(rec: &QpRecord) -> Option<(Vec<f64>, f64)> {
    let n = rec.n;
    // P: upper triangle of the symmetric part of H, column by column.
    let mut colptr = vec![0usize];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..n {
        for i in 0..=j {
            let v = 0.5 * (rec.h[i * n + j] + rec.h[j * n + i]);
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    let p = CscMatrix::new(n, n, colptr, rowval, nzval);
    // Constraints A x + s = b: equalities (zero cone) first, then inequalities (s ≥ 0).
    let mut eq_rows: Vec<(Vec<f64>, f64)> = Vec::new();
    let mut ineq_rows: Vec<(Vec<f64>, f64)> = Vec::new();
    let mut push = |row: Vec<f64>, lo: f64, hi: f64| {
        if lo == hi {
            eq_rows.push((row, hi));
            return;
        }
        if hi.is_finite() {
            ineq_rows.push((row.clone(), hi));
        }
        if lo.is_finite() {
            ineq_rows.push((row.iter().map(|v| -v).collect(), -lo));
        }
    };
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        push(e, rec.lb[j], rec.ub[j]);
    }
    for i in 0..rec.m {
        push(rec.a[i * n..(i + 1) * n].to_vec(), rec.lb_a[i], rec.ub_a[i]);
    }
    let (ne, ni) = (eq_rows.len(), ineq_rows.len());
    let rows: Vec<Vec<f64>> = eq_rows
        .iter()
        .chain(ineq_rows.iter())
        .map(|r| r.0.clone())
        .collect();
    let b: Vec<f64> = eq_rows
        .iter()
        .chain(ineq_rows.iter())
        .map(|r| r.1)
        .collect();
    let a = if rows.is_empty() {
        CscMatrix::zeros((0, n))
    } else {
        CscMatrix::from(rows.iter().map(|r| r.iter()))
    };
    let mut cones = Vec::new();
    if ne > 0 {
        cones.push(SupportedConeT::ZeroConeT(ne));
    }
    if ni > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(ni));
    }
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(400)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .tol_ktratio(1e-10)
        .presolve_enable(false)
        .build()
        .ok()?;
    let mut solver = DefaultSolver::new(&p, &rec.g, &a, &b, &cones, settings).ok()?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let x = solver.solution.x.clone();
            let obj = rec.objective(&x);
            Some((x, obj))
        }
        _ => None,
    }
}

/// How a random QP is shaped.
#[derive(Clone, Copy, Debug)]
pub struct RandomQpSpec {
    /// Variables.
    pub n: usize,
    /// Rows.
    pub m: usize,
    /// Number of constraints active at the optimum (≤ n).
    pub active: usize,
    /// Probability that an active constraint has a zero multiplier (weakly active).
    pub weak: f64,
    /// Extra redundant rows through the optimum (copies or combinations of active rows).
    pub redundant: usize,
    /// log10 of the largest/smallest variable scaling of H (0 = well conditioned).
    pub h_spread: f64,
    /// log10 of the spread of row norms (0 = rows of comparable size).
    pub row_spread: f64,
    /// The last this many variables get a diagonal H (zero off-diagonal rows and columns),
    /// as slack variables have.
    pub diagonal_tail: usize,
}

impl RandomQpSpec {
    /// A well-conditioned QP of `n` variables and `m` rows, `active` of them active at the
    /// optimum with positive multipliers: no weak or redundant rows, no spread of scales, a
    /// dense H.
    pub fn plain(n: usize, m: usize, active: usize) -> RandomQpSpec {
        RandomQpSpec {
            n,
            m,
            active,
            weak: 0.0,
            redundant: 0,
            h_spread: 0.0,
            row_spread: 0.0,
            diagonal_tail: 0,
        }
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A strictly convex, feasible QP with known optimum x* (returned): H, A, x* random;
/// `active` constraints chosen to hold at x* with multipliers of the right sign (zero for
/// weakly active ones), the others held off by a margin; g from stationarity.
pub fn random_qp(rng: &mut ChaCha8Rng, spec: &RandomQpSpec) -> (QpRecord, Vec<f64>) {
    let RandomQpSpec { n, m, .. } = *spec;
    let m_total = m + spec.redundant;
    // H = D (BᵀB/n + μI) D.
    let b: Vec<f64> = (0..n * n).map(|_| normal(rng)).collect();
    let mu = 10f64.powf(rng.random_range(-2.0..0.0));
    let d: Vec<f64> = (0..n)
        .map(|_| 10f64.powf(spec.h_spread * (rng.random::<f64>() - 0.5)))
        .collect();
    let mut h = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s: f64 = (0..n).map(|k| b[k * n + i] * b[k * n + j]).sum::<f64>() / n as f64;
            if i == j {
                s += mu;
            }
            s *= d[i] * d[j];
            h[i * n + j] = s;
            h[j * n + i] = s;
        }
    }
    for i in n - spec.diagonal_tail.min(n)..n {
        for j in 0..n {
            if j != i {
                h[i * n + j] = 0.0;
                h[j * n + i] = 0.0;
            }
        }
    }
    let x: Vec<f64> = (0..n).map(|_| normal(rng)).collect();
    let mut a = vec![0.0; m_total * n];
    for i in 0..m {
        let scale = 10f64.powf(spec.row_spread * (rng.random::<f64>() - 0.5));
        for j in 0..n {
            a[i * n + j] = scale * normal(rng);
        }
    }
    let ax = |a: &[f64], i: usize| -> f64 { (0..n).map(|j| a[i * n + j] * x[j]).sum() };
    // Choose which of the n bounds and m rows are active (at most n of them).
    let mut order: Vec<usize> = (0..n + m).collect();
    for i in (1..order.len()).rev() {
        let k = rng.random_range(0..=i);
        order.swap(i, k);
    }
    let active = spec.active.min(n).min(n + m);
    let mut lb = vec![f64::NEG_INFINITY; n];
    let mut ub = vec![f64::INFINITY; n];
    let mut lb_a = vec![f64::NEG_INFINITY; m_total];
    let mut ub_a = vec![f64::INFINITY; m_total];
    let mut lam = vec![0.0; n + m_total]; // λ of bounds then rows (positive = lower side)
    let mut active_rows = Vec::new();
    for (rank, &c) in order.iter().enumerate() {
        let value = if c < n { x[c] } else { ax(&a, c - n) };
        let kind = rng.random_range(0..10u32); // 0..3 lower, 4..7 upper, 8 two-sided, 9 eq
        let (lo, hi, l) = if rank < active {
            let mag = if rng.random::<f64>() < spec.weak {
                0.0
            } else {
                rng.random_range(0.1..2.0)
            };
            let width = rng.random_range(0.1..2.0);
            match kind {
                0..=3 => (
                    value,
                    if kind == 3 {
                        value + width
                    } else {
                        f64::INFINITY
                    },
                    mag,
                ),
                4..=7 => (
                    if kind == 7 {
                        value - width
                    } else {
                        f64::NEG_INFINITY
                    },
                    value,
                    -mag,
                ),
                8 => (value, value + width, mag),
                _ => (value, value, if rng.random::<bool>() { mag } else { -mag }),
            }
        } else {
            let lo_gap = rng.random_range(0.05..1.5);
            let hi_gap = rng.random_range(0.05..1.5);
            match kind {
                0..=3 => (value - lo_gap, f64::INFINITY, 0.0),
                4..=7 => (f64::NEG_INFINITY, value + hi_gap, 0.0),
                8 => (value - lo_gap, value + hi_gap, 0.0),
                _ if c >= n && rng.random::<bool>() => (f64::NEG_INFINITY, f64::INFINITY, 0.0),
                _ => (value - lo_gap, value + hi_gap, 0.0),
            }
        };
        if c < n {
            lb[c] = lo;
            ub[c] = hi;
            lam[c] = l;
        } else {
            lb_a[c - n] = lo;
            ub_a[c - n] = hi;
            lam[c] = l;
            if rank < active {
                active_rows.push(c - n);
            }
        }
    }
    // Redundant rows: positive multiples or nonnegative combinations of active rows,
    // holding at x* on the same side (zero multiplier), so active constraints are
    // linearly dependent.
    for r in 0..spec.redundant {
        let i = m + r;
        if active_rows.is_empty() {
            lb_a[i] = f64::NEG_INFINITY;
            ub_a[i] = f64::INFINITY;
            continue;
        }
        let k1 = active_rows[rng.random_range(0..active_rows.len())];
        let k2 = active_rows[rng.random_range(0..active_rows.len())];
        let (c1, c2) = (rng.random_range(0.2..3.0), rng.random_range(0.0..1.0));
        // Same orientation: both ≥ or both ≤ at x*; combine like-oriented rows only.
        let lower1 = lb_a[k1] == ax(&a, k1) && lb_a[k1] != ub_a[k1];
        let lower2 = lb_a[k2] == ax(&a, k2) && lb_a[k2] != ub_a[k2];
        let c2 = if lower1 == lower2 && lb_a[k2] != ub_a[k2] {
            c2
        } else {
            0.0
        };
        for j in 0..n {
            a[i * n + j] = c1 * a[k1 * n + j] + c2 * a[k2 * n + j];
        }
        let v = ax(&a, i);
        if lb_a[k1] == ub_a[k1] && c2 == 0.0 {
            lb_a[i] = v;
            ub_a[i] = v;
        } else if lower1 {
            lb_a[i] = v;
        } else {
            ub_a[i] = v;
        }
    }
    // g = −H x* + λ_x + Aᵀ λ_A.
    let mut g = vec![0.0; n];
    for i in 0..n {
        g[i] = -(0..n).map(|j| h[i * n + j] * x[j]).sum::<f64>() + lam[i];
    }
    for i in 0..m_total {
        let l = lam[n + i];
        if l != 0.0 {
            for j in 0..n {
                g[j] += l * a[i * n + j];
            }
        }
    }
    let rec = QpRecord {
        name: None,
        n,
        m: m_total,
        h,
        g,
        a,
        lb_a,
        ub_a,
        lb,
        ub,
        ref_obj: None,
    };
    (rec, x)
}
