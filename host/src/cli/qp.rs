//! `teleop qp FILE.jsonl`: solve every QP of a JSON-lines file with the core solver and
//! print one JSON result line per QP (the format: `docs/file-formats.md`).

use crate::qp_format;
use crate::qp_run::{boxed_solver, solve_record, with_large_stack, HostWorkingSet, SolveStatus};
use anyhow::{Context, Result};
use clap::Args;
use serde_json::{Map, Value};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use teleop_core::qp::Settings;

/// Arguments of `teleop qp`.
#[derive(Args, Debug)]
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
}

/// Runs `teleop qp`: writes one JSON object per input QP to stdout with `x`, `status`,
/// `iterations`, `solve_us` (µs), `obj` and, if the input had one, `name`.
pub fn run(args: QpArgs) -> Result<()> {
    with_large_stack(move || run_on_this_thread(&args))
}

fn run_on_this_thread(args: &QpArgs) -> Result<()> {
    let reader: Box<dyn BufRead> = if args.file.as_os_str() == "-" {
        Box::new(std::io::BufReader::new(std::io::stdin()))
    } else {
        let file = std::fs::File::open(&args.file)
            .with_context(|| format!("cannot open {}", args.file.display()))?;
        Box::new(std::io::BufReader::new(file))
    };
    let settings = Settings {
        max_iterations: args.max_iterations,
        ..Settings::DEFAULT
    };
    let mut solver = boxed_solver();
    let mut warm: Option<HostWorkingSet> = None;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut count = 0usize;
    for (k, line) in reader.lines().enumerate() {
        let line =
            line.with_context(|| format!("{}: line {}: read failed", args.file.display(), k + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        let rec = qp_format::parse_line(&line)
            .with_context(|| format!("{}: line {}", args.file.display(), k + 1))?;
        let outcome = solve_record(&mut *solver, &rec, &settings, warm.as_ref(), args.repeat);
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
        writeln!(out, "{}", Value::Object(o)).context("cannot write to stdout")?;
        count += 1;
        if count % 100 == 0 {
            log::info!("{count} QPs solved");
        }
    }
    out.flush().context("cannot write to stdout")?;
    log::debug!("{count} QPs solved");
    Ok(())
}
