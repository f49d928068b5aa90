//! `teleop qp FILE.jsonl`: solve every QP of a JSON-lines file with the core solver and
//! print one JSON result line per QP (the format: `docs/file-formats.md`).

use crate::numbers::{BoundedLines, LineError};
use crate::qp_format::{self, QpRecord};
use crate::qp_run::{
    boxed_solver, solve_record, with_large_stack, HostWorkingSet, SolveStatus, HOST_QP_M, HOST_QP_N,
};
use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::{Map, Value};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use teleop_core::qp::{Settings, Status};

/// Exit status of `teleop qp` when every line was answered but some QPs were not solved to
/// optimality (1 is an input that cannot be read, 2 bad arguments).
pub const EXIT_SOME_UNSOLVED: i32 = 3;

/// Arguments of `teleop qp`.
#[derive(Args, Debug)]
#[command(
    after_help = "Exit status: 0 when every QP was solved to optimality; 3 when every \
line was answered but some QPs were not (infeasible, iteration_limit, numerical_failure or \
too_large; the count is printed on stderr); 1 when the input cannot be read (a line that is \
not a QP, or longer than the largest QP the solver takes can be: the lines before it are \
answered); 2 for bad arguments."
)]
pub struct QpArgs {
    /// JSON-lines file, one QP a line: {"n","m","H","g","A","lbA","ubA","lb","ub"},
    /// matrices dense row-major, `null` for an absent bound; other fields (name, ref_obj,
    /// source) are accepted. `-` reads standard input.
    pub file: PathBuf,
    /// Warm-start each QP from the previous QP's final working set (for sequences of
    /// related QPs, e.g. consecutive MPC samples).
    #[arg(long)]
    pub warm: bool,
    /// Solve each QP R times and report the minimum solve time (each repeat redoes the
    /// whole solve, factorization of the new H included, from the same start).
    #[arg(long, default_value_t = 1, value_name = "R",
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub repeat: usize,
    /// Hard cap on working-set changes per QP.
    #[arg(long, default_value_t = Settings::DEFAULT.max_iterations)]
    pub max_iterations: u32,
    /// With --warm: where a QP has the H and A of the QP before it (bit for bit; only g and
    /// the bounds moved), keep that solve's Cholesky factor and active set instead of
    /// setting them up again (the matrices are compared outside the timed solve, as a
    /// caller that knows its matrices did not change would not compare them at all).
    #[arg(long, requires = "warm")]
    pub reuse_matrices: bool,
}

/// Longest input line `teleop qp` reads (bytes): the numbers of a QP at the solver's
/// capacity (n² of H, m·n of A, 2m row bounds, 3n of g and the variable bounds), 32 bytes
/// each (the longest f64 text is 24 characters, with a separator, a space and brackets to
/// spare), and 1 MiB for the other fields. A longer line cannot be a QP the solver takes, so
/// it is refused after this many bytes instead of being read whole (a 200 MB line took
/// 3.5 GB of memory to parse).
pub const MAX_LINE_BYTES: usize =
    (HOST_QP_N * HOST_QP_N + HOST_QP_M * HOST_QP_N + 2 * HOST_QP_M + 3 * HOST_QP_N) * 32
        + (1 << 20);

/// How many QPs a `teleop qp` run answered, by status.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QpSummary {
    /// QPs answered, by the status name of the output.
    pub by_status: BTreeMap<&'static str, usize>,
}

impl QpSummary {
    /// QPs answered.
    pub fn total(&self) -> usize {
        self.by_status.values().sum()
    }

    /// QPs answered with a status other than `optimal`.
    pub fn unsolved(&self) -> usize {
        self.total()
            - self
                .by_status
                .get(Status::Optimal.as_str())
                .copied()
                .unwrap_or(0)
    }

    /// The unsolved counts in words, e.g. `2 infeasible, 1 too_large`.
    pub fn unsolved_breakdown(&self) -> String {
        self.by_status
            .iter()
            .filter(|(status, _)| **status != Status::Optimal.as_str())
            .map(|(status, count)| format!("{count} {status}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Runs `teleop qp`: writes one JSON object per input QP to stdout with `x`, `status`,
/// `iterations`, `solve_us` (µs), `obj` and, if the input had one, `name`. When some QP was
/// not solved to optimality it says how many on stderr and exits with
/// [`EXIT_SOME_UNSOLVED`].
pub fn run(args: QpArgs) -> Result<()> {
    let summary = solve_file(args)?;
    if summary.unsolved() > 0 {
        eprintln!(
            "teleop qp: {} of {} QPs not solved to optimality ({})",
            summary.unsolved(),
            summary.total(),
            summary.unsolved_breakdown()
        );
        std::process::exit(EXIT_SOME_UNSOLVED);
    }
    Ok(())
}

/// Solves every QP of `args.file`, printing the result lines, and counts the statuses.
pub fn solve_file(args: QpArgs) -> Result<QpSummary> {
    with_large_stack(move || run_on_this_thread(&args))
}

fn run_on_this_thread(args: &QpArgs) -> Result<QpSummary> {
    let reader: Box<dyn BufRead> = if args.file.as_os_str() == "-" {
        Box::new(std::io::BufReader::new(std::io::stdin()))
    } else {
        let file = std::fs::File::open(&args.file)
            .with_context(|| format!("cannot open {}", args.file.display()))?;
        Box::new(std::io::BufReader::new(file))
    };
    let name = args.file.display().to_string();
    solve_lines(args, reader, &name, std::io::stdout().lock())
}

/// Solves every QP of `input` (named `name` in errors) with the settings of `args`, writing
/// the result lines to `out`. Each line is read within [`MAX_LINE_BYTES`]. Call it on a
/// thread from [`with_large_stack`].
pub fn solve_lines(
    args: &QpArgs,
    input: impl BufRead,
    name: &str,
    mut out: impl Write,
) -> Result<QpSummary> {
    let settings = Settings {
        max_iterations: args.max_iterations,
        ..Settings::DEFAULT
    };
    let mut solver = boxed_solver();
    let mut spare = args.reuse_matrices.then(boxed_solver);
    // The matrices of the QP solved last, and whether it ended optimal.
    let mut last: Option<(QpRecord, bool)> = None;
    let mut warm: Option<HostWorkingSet> = None;
    let mut summary = QpSummary::default();
    let mut lines = BoundedLines::new(input, MAX_LINE_BYTES);
    while let Some(next) = lines.next_line() {
        let (number, bytes) = match next {
            Ok(line) => line,
            Err(err @ LineError::TooLong { .. }) => bail!(
                "{name}: {err}: no QP the solver takes (n ≤ {HOST_QP_N}, m ≤ {HOST_QP_M}) \
                 needs that much"
            ),
            Err(err) => return Err(err).context(format!("cannot read {name}")),
        };
        let Ok(line) = String::from_utf8(bytes) else {
            bail!("{name}: line {number}: not UTF-8 text");
        };
        if line.trim().is_empty() {
            continue;
        }
        let rec = qp_format::parse_line(&line).with_context(|| format!("{name}: line {number}"))?;
        let same = last.as_ref().is_some_and(|(prev, optimal)| {
            *optimal && prev.n == rec.n && prev.m == rec.m && prev.h == rec.h && prev.a == rec.a
        });
        let reuse = spare.as_deref_mut().filter(|_| same);
        let outcome = solve_record(
            &mut *solver,
            &rec,
            &settings,
            warm.as_ref(),
            args.repeat,
            reuse,
        );
        if args.reuse_matrices {
            let optimal = outcome.status == SolveStatus::Solved(Status::Optimal);
            last = Some((rec.clone(), optimal));
        }
        if args.warm && outcome.status != SolveStatus::TooLarge {
            warm = Some(solver.working_set().clone());
        }
        let mut o = Map::new();
        if let Some(name) = &rec.name {
            o.insert("name".into(), Value::from(name.clone()));
        }
        o.insert("x".into(), Value::from(outcome.x));
        o.insert("status".into(), Value::from(outcome.status.as_str()));
        o.insert("iterations".into(), Value::from(outcome.iterations));
        o.insert("solve_us".into(), Value::from(outcome.solve_us));
        let obj = if outcome.objective.is_finite() {
            Value::from(outcome.objective)
        } else {
            Value::Null
        };
        o.insert("obj".into(), obj);
        writeln!(out, "{}", Value::Object(o)).context("cannot write the results")?;
        *summary
            .by_status
            .entry(outcome.status.as_str())
            .or_default() += 1;
        let count = summary.total();
        if count % 100 == 0 {
            log::info!("{count} QPs answered");
        }
    }
    out.flush().context("cannot write the results")?;
    log::debug!("{} QPs answered", summary.total());
    Ok(summary)
}
