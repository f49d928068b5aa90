"""Tables of the whole-step peer benchmark from peer.py's results (one JSON per scenario).

  report.py RESULTS.json ... [--check-converged TOL] [--cap-tol TOL]

Prints per scenario our time per step and CasADi's (with and without the time its stats
give to evaluating the NLP's functions), their ratios, and how far CasADi's first input
is from ours: at the 5-step cap and solved to convergence. With --check-converged TOL it
exits 1 unless every converged sample that both solved (ours `converged`, CasADi
`Solve_Succeeded`) with qpOASES has the same first input within TOL (rad/s^2).
"""

import argparse
import json
import sys

import numpy as np

SOLVERS = ("qpoases", "qrqp")
LABEL = {"qpoases": "CasADi+qpOASES", "qrqp": "CasADi+qrqp"}


def fail(message):
    """Stop with a one-line error, never a traceback."""
    print(f"casadi-peer: error: {message}", file=sys.stderr)
    sys.exit(1)


def load(path):
    """One scenario's results."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except OSError as e:
        fail(f"cannot read {path}: {e.strerror}")
    except json.JSONDecodeError as e:
        fail(f"{path} is not peer.py's results ({e.msg})")


def short(name):
    """A scenario's name without the `mocap:cmu_NN_NN_` prefix."""
    if name.startswith("mocap:cmu_"):
        return name.split("_", 3)[-1]
    return name


def timing_rows(res):
    """Per solver: (samples, ours single-pass mean over them (us), total mean, total max,
    without-functions mean, without-functions max (ms)), over the sound solves."""
    rows = {}
    for name in SOLVERS:
        got = [s for s in res["samples"] if name in s["solvers"] and s["solvers"][name]["sound"]]
        if not got:
            continue
        own = np.array([s["single_us"] for s in got])
        total = np.array([s["solvers"][name]["total_s"] for s in got]) * 1e3
        bare = total - np.array([s["solvers"][name]["function_s"] for s in got]) * 1e3
        rows[name] = (len(got), own.mean(), total.mean(), total.max(), bare.mean(), bare.max())
    return rows


def percentile(values, q):
    """The q-th percentile, or nan for no values."""
    return float(np.percentile(values, q)) if len(values) else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", help="peer.py result files")
    ap.add_argument("--cap-tol", type=float, default=1e-6,
                    help="first inputs at the cap closer than this count as the same "
                         "iterate (rad/s^2, default 1e-6)")
    ap.add_argument("--check-converged", type=float, metavar="TOL",
                    help="fail unless the converged first inputs agree within TOL")
    a = ap.parse_args()
    all_res = [load(p) for p in a.results]
    first = all_res[0]
    print(f"\nCasADi {first['casadi']}, functions "
          f"{'compiled (gcc -O1)' if first['compiled'] else 'in the CasADi VM'}; "
          f"every solve timed once in the closed loop's order (qrqp: every "
          f"{first['qrqp_every']}th sample); ours also as the fastest of "
          f"{first['our_repeat']} runs on clones ('own')")
    worst = max(s["merit_check"] for r in all_res for s in r["samples"])
    print(f"same OCP: CasADi's objective at the least slacks vs our merit at every warm "
          f"start: largest relative difference {worst:.1g}")
    print(f"function evaluation = {' + '.join(first['function_keys'])} "
          f"(subtracted from t_wall_total for 'bare')\n")

    head = (f"{'scenario':<26} {'n':>4} {'ours µs':>12} {'own µs':>12} {'qpOASES ms':>13} "
            f"{'bare ms':>13} {'ratio':>11} {'qrqp n':>6} {'qrqp ms':>15} {'bare ms':>9} "
            f"{'ratio':>10}")
    print("Time per control step: mean / max; ratio = CasADi mean / ours mean, single "
          "passes (with / without CasADi's function evaluation)")
    print(head)
    print("-" * len(head))
    for res in all_res:
        own = np.array([s["own_us"] for s in res["samples"]])
        single = np.array([s["single_us"] for s in res["samples"]])
        rows = timing_rows(res)
        line = (f"{short(res['scenario']):<26} {len(own):>4} {single.mean():>5.0f} / "
                f"{single.max():<5.0f} {own.mean():>5.0f} / {own.max():<5.0f}")
        if "qpoases" in rows:
            n, own_m, tm, tx, bm, bx = rows["qpoases"]
            line += (f" {tm:>6.2f} / {tx:<5.1f} {bm:>6.2f} / {bx:<5.1f}"
                     f" {tm * 1e3 / own_m:>5.1f} / {bm * 1e3 / own_m:<4.1f}")
        if "qrqp" in rows:
            n, own_m, tm, tx, bm, bx = rows["qrqp"]
            line += (f" {n:>6} {tm:>7.0f} / {tx:<6.0f} {bm:>9.0f}"
                     f" {tm * 1e3 / own_m:>5.0f} / {bm * 1e3 / own_m:<4.0f}")
        print(line)
    restarts = sum(s["solvers"]["qpoases"].get("restarted", False) for r in all_res
                   for s in r["samples"] if "qpoases" in s["solvers"])
    print(f"(own: the fastest of the repeats on clones; qpOASES instances restarted after "
          f"a failed hot start: {restarts})")

    print(f"\nFirst input |CasADi - ours| (rad/s^2), max over joints, per sample; "
          f"'same' = within {a.cap_tol:g}")
    head = (f"{'scenario':<26} {'solver':<15} {'n':>4} {'same':>6} {'p50':>9} {'p95':>9} "
            f"{'max':>9} {'failed':>6} | {'conv n':>6} {'max':>9} {'other opt':>9}")
    print(head)
    print("-" * len(head))
    worst_converged = 0.0
    checked = 0
    for res in all_res:
        for name in SOLVERS:
            got = [s for s in res["samples"] if name in s["solvers"]]
            if not got:
                continue
            sound = [s for s in got if s["solvers"][name]["sound"]]
            d = np.array([s["solvers"][name]["diff"] for s in sound])
            same = int(np.sum(d <= a.cap_tol))
            conv = [s for s in res["samples"]
                    if name in s.get("converged", {}).get("solvers", {})]
            both = [s for s in conv if s["converged"]["status"] == "converged"
                    and s["converged"]["solvers"][name]["return_status"] == "Solve_Succeeded"]
            cd = np.array([s["converged"]["solvers"][name]["diff"] for s in both])
            # A different local optimum: the first inputs differ and so do the merits.
            other = sum(1 for s in both if s["converged"]["solvers"][name]["diff"] > 1e-6
                        and abs(s["converged"]["solvers"][name]["merit"]
                                - s["converged"]["merit"]) > 1e-9)
            cmax = float(cd.max()) if len(cd) else float("nan")
            print(f"{short(res['scenario']):<26} {LABEL[name]:<15} {len(got):>4} "
                  f"{same:>6} {percentile(d, 50):>9.2g} {percentile(d, 95):>9.2g} "
                  f"{(d.max() if len(d) else float('nan')):>9.2g} {len(got) - len(sound):>6} | "
                  f"{len(both):>2}/{len(conv):<3} {cmax:>9.2g} {other:>9}")
            if name == "qpoases" and len(cd):
                worst_converged = max(worst_converged, cmax)
                checked += len(cd)
    print("\n'failed': CasADi returned a point outside the variable bounds (qrqp can report "
          "success on one); left out of the figures.\n'conv n': converged samples that both "
          "solved (ours `converged` in 100 SQP steps, CasADi Solve_Succeeded) / solved to "
          "convergence; 'other opt': of those, first inputs apart by more than 1e-6 with "
          "different merits (another local optimum).")
    if a.check_converged is not None:
        if checked == 0:
            fail("no sample was solved to convergence by both ours and CasADi+qpOASES")
        if worst_converged > a.check_converged:
            fail(f"converged first inputs differ by {worst_converged:.3g} rad/s^2 "
                 f"(tolerance {a.check_converged:g})")
        print(f"\nconverged check: {checked} samples, largest difference "
              f"{worst_converged:.2g} rad/s^2 <= {a.check_converged:g}")


if __name__ == "__main__":
    main()
