#!/usr/bin/env python3
"""Tables of the QP peer benchmark, from the JSON lines each solver wrote (see `run`).

For every problem set: one row per solver with the median and maximum solve time per QP
(each QP's time being the minimum over R repeats), the median and maximum iteration
counts, and the largest errors against the reference. The reference x is Clarabel's
solution at tight tolerances, polished: its active set is read off, and the KKT system of
that active set is solved directly (kept only if the polished point is feasible, its
multipliers have the right signs and its objective is no worse). The reference objective is
the set's `ref_obj` where the file gives one, else the polished objective.

Writes OUT/results.json (summaries and every QP's numbers) and OUT/results.csv (one row per
solver and QP).
"""

import argparse
import csv
import glob
import json
import os
import platform
import statistics
import sys
from datetime import datetime, timezone

import numpy as np

SOLVERS = [  # file stem, label in the table
    ("teleop", "teleop qp --warm (ours)"),
    ("qpoases", "qpOASES 3.2 hotstart, MPC options"),
    ("daqp", "DAQP warm (working set kept)"),
    ("teleop_reuse", "teleop qp --warm, H and A reused (ours)"),
    ("qpoases_reuse", "qpOASES hotstart, H and A reused"),
    ("daqp_reuse", "DAQP warm, H and A reused"),
    ("clarabel", "Clarabel (default tol, cold)"),
    ("reference", "Clarabel tight tol (reference)"),
]
COLD_LABELS = {
    "teleop": "teleop qp (ours, cold)",
    "qpoases": "qpOASES 3.2 init, MPC options",
    "daqp": "DAQP cold",
}


def load_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def as_arrays(qp):
    n, m = qp["n"], qp["m"]
    inf = float("inf")

    def vec(key, length, null):
        v = qp.get(key)
        if v is None:
            return np.full(length, null)
        return np.array([null if x is None else x for x in v], dtype=float)

    h = np.array(qp["H"], dtype=float).reshape(n, n)
    a = np.array(qp["A"], dtype=float).reshape(m, n) if m else np.zeros((0, n))
    return (h, np.array(qp["g"], dtype=float), a, vec("lbA", m, -inf), vec("ubA", m, inf),
            vec("lb", n, -inf), vec("ub", n, inf))


def polish(qp, x0, act_tol=1e-7, feas_tol=1e-9):
    """Solve the KKT system on the active set of x0; returns (x, polished?)."""
    h, g, a, lba, uba, lb, ub = as_arrays(qp)
    n = qp["n"]
    c = np.vstack([np.eye(n), a])
    lo = np.concatenate([lb, lba])
    hi = np.concatenate([ub, uba])
    x0 = np.asarray(x0, dtype=float)
    r = c @ x0
    scale = 1.0 + np.abs(r)
    at_lo = np.isfinite(lo) & (np.abs(r - lo) <= act_tol * scale)
    at_hi = np.isfinite(hi) & (np.abs(r - hi) <= act_tol * scale) & ~at_lo
    act = np.flatnonzero(at_lo | at_hi)
    rhs_b = np.where(at_lo, lo, hi)[act]
    ca = c[act]
    k = len(act)
    kkt = np.block([[h, ca.T], [ca, np.zeros((k, k))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([-g, rhs_b]), rcond=None)[0]
    x, nu = sol[:n], sol[n:]
    # Multiplier signs: Hx + g + C_a^T nu = 0 with nu >= 0 at upper, nu <= 0 at lower bounds.
    nu_tol = 1e-7 * (1.0 + np.abs(nu).max(initial=0.0))
    signs_ok = np.all(nu[at_hi[act]] >= -nu_tol) and np.all(nu[at_lo[act]] <= nu_tol)
    rx = c @ x
    viol = np.maximum(np.maximum(lo - rx, rx - hi), 0.0)
    feas_ok = np.all(viol <= feas_tol * (1.0 + np.abs(rx)))

    def obj(v):
        return 0.5 * v @ h @ v + g @ v

    better = obj(x) <= obj(x0) + 1e-12 * (1.0 + abs(obj(x0)))
    if signs_ok and feas_ok and better and np.all(np.isfinite(x)):
        return x, True
    return x0, False


def objective(qp, x):
    h, g = as_arrays(qp)[:2]
    x = np.asarray(x, dtype=float)
    return float(0.5 * x @ h @ x + g @ x)


def load_passes(folder, stem, count, set_name):
    """A solver's results over all passes (FOLDER/STEM.pK.jsonl, or FOLDER/STEM.jsonl): the
    first pass's answers, each QP with its fastest time over the passes."""
    paths = sorted(glob.glob(os.path.join(folder, glob.escape(stem) + ".p*.jsonl")))
    if not paths and os.path.exists(os.path.join(folder, stem + ".jsonl")):
        paths = [os.path.join(folder, stem + ".jsonl")]
    runs = []
    for path in paths:
        rows = load_jsonl(path)
        if len(rows) == count:
            runs.append(rows)
        else:
            print(f"## {set_name}/{os.path.basename(path)}: {len(rows)} results for {count} QPs;"
                  " left out", file=sys.stderr)
    if not runs:
        return None
    merged = [dict(r) for r in runs[0]]
    for k, r in enumerate(merged):
        times = [run[k].get("solve_us") for run in runs if run[k].get("solve_us") is not None]
        r["solve_us"] = min(times) if times else None
        r["passes"] = len(runs)
    return merged


def summarize(rows, problems, ref_x, ref_obj, mode, common):
    """Per-solver summary over one set. Times and iterations are over `common`, the QPs
    that every solver solved; warm sets also leave the cold first QP out of median/max."""
    per_qp = []
    for i, (r, qp, xr, obr) in enumerate(zip(rows, problems, ref_x, ref_obj)):
        ok = (r.get("status") == "optimal" and isinstance(r.get("x"), list)
              and len(r["x"]) == qp["n"])
        obj_err = x_err = None
        if ok:
            x = np.asarray(r["x"], dtype=float)
            obj_err = abs(objective(qp, x) - obr) / max(1.0, abs(obr))
            x_err = float(np.abs(x - xr).max(initial=0.0))
        per_qp.append({
            "i": i, "name": qp.get("name", ""), "status": r.get("status"),
            "iterations": r.get("iterations"), "solve_us": r.get("solve_us"),
            "rel_obj_err": obj_err, "max_abs_x_err": x_err,
        })
    timed = [p for k, p in enumerate(per_qp)
             if k in common and not (mode == "warm" and k == 0 and len(per_qp) > 1)]
    us = [p["solve_us"] for p in timed if p["solve_us"] is not None]
    its = [p["iterations"] for p in timed if p["iterations"] is not None]
    errs_o = [p["rel_obj_err"] for p in per_qp if p["rel_obj_err"] is not None]
    errs_x = [p["max_abs_x_err"] for p in per_qp if p["max_abs_x_err"] is not None]
    return {
        "passes": rows[0].get("passes", 1) if rows else 1,
        "qps": len(per_qp),
        "optimal": sum(p["status"] == "optimal" for p in per_qp),
        "statuses": sorted({str(p["status"]) for p in per_qp}),
        "cold_first_us": per_qp[0]["solve_us"] if per_qp and mode == "warm" else None,
        "median_us": statistics.median(us) if us else None,
        "max_us": max(us) if us else None,
        "median_iterations": statistics.median(its) if its else None,
        "max_iterations": max(its) if its else None,
        "max_rel_obj_err": max(errs_o) if errs_o else None,
        "max_abs_x_err": max(errs_x) if errs_x else None,
    }, per_qp


def fmt(v, kind):
    if v is None:
        return "-"
    if kind == "us":
        return f"{v:.1f}" if v < 1000 else f"{v:.0f}"
    if kind == "it":
        return f"{v:g}"
    if kind == "err":
        return f"{v:.1e}"
    if kind == "ratio":
        return f"{v:.2f}"
    return str(v)


def print_table(name, file, mode, summaries, repeat, clarabel_repeat, polished, n_qps,
                n_common):
    print()
    what = ("warm: QP k starts from QP k-1's final state; median/max over QPs 1..N-1, "
            "QP 0 (cold) in its own column") if mode == "warm" else "every QP cold"
    print(f"## {name}: {os.path.basename(file)}, {n_qps} QPs ({what})")
    passes = max((s.get("passes") or 1) for s in summaries.values()) if summaries else 1
    print(f"   time per QP = min over {repeat} repeats ({clarabel_repeat} for Clarabel) "
          f"x {passes} passes; "
          f"reference x = Clarabel tight, polished on its active set for {polished}/{n_qps} QPs")
    if n_common < n_qps:
        print(f"   times and iterations over the {n_common} QPs that every solver solved "
              f"(see the ok column)")
    ours = summaries.get("teleop", {}).get("median_us")
    head = ["solver", "ok", "median us", "max us", "vs ours", "QP0 cold us",
            "median it", "max it", "max rel obj err", "max |x-xref|"]
    table = [head]
    for stem, label in SOLVERS:
        s = summaries.get(stem)
        if s is None:
            continue
        if mode != "warm":
            label = COLD_LABELS.get(stem, label)
        ratio = s["median_us"] / ours if ours and s["median_us"] else None
        table.append([label, f"{s['optimal']}/{s['qps']}", fmt(s["median_us"], "us"),
                      fmt(s["max_us"], "us"), fmt(ratio, "ratio"),
                      fmt(s["cold_first_us"], "us"), fmt(s["median_iterations"], "it"),
                      fmt(s["max_iterations"], "it"), fmt(s["max_rel_obj_err"], "err"),
                      fmt(s["max_abs_x_err"], "err")])
    widths = [max(len(row[c]) for row in table) for c in range(len(head))]
    for k, row in enumerate(table):
        cells = [row[0].ljust(widths[0])] + [row[c].rjust(widths[c]) for c in range(1, len(row))]
        print("  ".join(cells))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    if "teleop" not in summaries:
        print("   (our solver: no results; see the messages above)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", nargs=4, action="append", default=[],
                    metavar=("NAME", "FILE", "MODE", "DIR"),
                    help="a problem set: name, its QP file, warm|cold, folder of results")
    ap.add_argument("--repeat", type=int, required=True)
    ap.add_argument("--clarabel-repeat", type=int, required=True)
    ap.add_argument("--out", required=True, help="folder for results.json and results.csv")
    args = ap.parse_args()

    everything = {
        "generated_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": os.cpu_count(), "load_average": list(os.getloadavg())},
        "repeat": args.repeat, "clarabel_repeat": args.clarabel_repeat, "sets": {},
    }
    csv_rows = []
    for name, file, mode, folder in args.set:
        problems = load_jsonl(file)
        ref_path = os.path.join(folder, "reference.jsonl")
        if not os.path.exists(ref_path):
            print(f"\n## {name}: no reference (Clarabel tight) results; set skipped", file=sys.stderr)
            continue
        reference = load_jsonl(ref_path)
        if len(reference) != len(problems):
            print(f"\n## {name}: reference has {len(reference)} of {len(problems)} QPs; set skipped",
                  file=sys.stderr)
            continue
        ref_x, ref_obj, polished = [], [], 0
        for qp, r in zip(problems, reference):
            x, did = polish(qp, r["x"]) if r.get("x") is not None else (None, False)
            polished += did
            ref_x.append(x)
            ref_obj.append(qp["ref_obj"] if qp.get("ref_obj") is not None else objective(qp, x))
        summaries, set_out, results = {}, {}, {}
        for stem, _ in SOLVERS:
            rows = load_passes(folder, stem, len(problems), name)
            if rows is not None:
                results[stem] = rows
        # Times are compared on the QPs that every solver solved (e.g. not on QPs beyond our
        # solver's capacity), so that the medians are over the same QPs.
        common = {k for k in range(len(problems))
                  if all(rows[k].get("status") == "optimal" for rows in results.values())}
        for stem, rows in results.items():
            s, per_qp = summarize(rows, problems, ref_x, ref_obj, mode, common)
            summaries[stem] = s
            set_out[stem] = {"summary": s, "per_qp": per_qp}
            for p in per_qp:
                csv_rows.append({"set": name, "solver": stem, **p})
        everything["sets"][name] = {"file": os.path.basename(file), "mode": mode,
                                    "reference_polished": polished, "solvers": set_out}
        everything["sets"][name]["timed_qps"] = sorted(common)
        print_table(name, file, mode, summaries, args.repeat, args.clarabel_repeat, polished,
                    len(problems), len(common))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(everything, f, indent=1)
    with open(os.path.join(args.out, "results.csv"), "w", newline="") as f:
        fields = ["set", "solver", "i", "name", "status", "iterations", "solve_us",
                  "rel_obj_err", "max_abs_x_err"]
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(csv_rows)
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"\nmachine: {os.cpu_count()} CPUs, load average {load} (1, 5, 15 min) at the end;"
          " other work on the machine shows up mostly in the max column")
    print(f"raw results: {os.path.join(args.out, 'results.json')} and results.csv")


if __name__ == "__main__":
    main()
