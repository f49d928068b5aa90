"""Solve recorded control samples with CasADi's sqpmethod (qpOASES and qrqp as the QP
solvers), timed, and write the results beside our own for report.py.

  peer.py SAMPLES.jsonl RESULTS.json [--solvers LIST] [--qrqp-every M]
          [--converged-every M] [--no-jit] [--build-dir DIR]

SAMPLES.jsonl is what host/examples/mpc_steps.rs writes for one scenario. Every sample is
solved once, in order (qrqp: every M-th), the SQP capped at our 5 steps, from our warm
start; each solve is timed (CasADi's qpOASES interface hot-starts every QP from the last
one its instance solved, and that state cannot be set back, so a solve is not repeated).
Every M-th sample is solved once more by each solver to convergence. See README.md beside this
file for the method.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

from ocp import JOINTS, Ocp

HERE = os.path.dirname(os.path.abspath(__file__))
# The SQP to convergence: our converged reference is `Mpc::set_sqp_limits(100, 1e-9)`.
CONVERGED_MAX_ITER = 100
CONVERGED_TOL = 1e-10
# A returned point outside its variable bounds by more than this is a failed solve (qrqp
# can report success on an infeasible QP iterate).
BOUND_SLACK = 1e-6


def fail(message):
    """Stop with a one-line error, never a traceback."""
    print(f"casadi-peer: error: {message}", file=sys.stderr)
    sys.exit(1)


def load_samples(path):
    """The config line and the sample lines of one mpc_steps file."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = [json.loads(line) for line in f if line.strip()]
    except OSError as e:
        fail(f"cannot read {path}: {e.strerror}")
    except json.JSONDecodeError as e:
        fail(f"{path} is not JSON lines (line {e.lineno}: {e.msg})")
    if not lines or lines[0].get("kind") != "config":
        fail(f"{path} does not start with a config line (is it mpc_steps output?)")
    samples = [line for line in lines[1:] if line.get("kind") == "sample"]
    if not samples:
        fail(f"{path} has no samples")
    return lines[0], samples


class Peer:
    """One CasADi solver of the OCP: sqpmethod on a QP solver, capped or to convergence."""

    def __init__(self, ca, ocp, qpsol, converged, functions):
        self.ca = ca
        self.ocp = ocp
        self.qpsol = qpsol
        cfg = ocp.cfg
        fg, jac_fg, hess = functions
        opts = {
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "record_time": True, "error_on_fail": False,
            "calc_lam_p": False,
            # Our SQP: at most `sqp_iterations` QPs a sample, each step halved at most
            # `max_step_halvings` times by the line search (CasADi's default is 3 steps
            # of 0.8).
            "max_iter": CONVERGED_MAX_ITER if converged else cfg["sqp_iterations"],
            "max_iter_ls": cfg["max_step_halvings"],
            "beta": 0.5,
            # The derivatives, and the Gauss-Newton Hessian as ours (ocp.py).
            "jac_fg": jac_fg,
            "hess_lag": hess,
        }
        if converged:
            opts.update({"tol_pr": CONVERGED_TOL, "tol_du": CONVERGED_TOL,
                         "min_step_size": 1e-14})
        if qpsol == "qpoases":
            # Dense qpOASES, hot-started from its previous QP (CasADi's interface does so
            # between calls by itself); iteration cap as ours.
            qp_opts = {"printLevel": "none", "nWSR": cfg["qp_max_iterations"], "error_on_fail": False}
        else:
            # qrqp at its own default cap of 1000 iterations a QP: where it needs more it
            # is lost anyway, and a QP then takes seconds.
            qp_opts = {"print_iter": False, "print_header": False, "print_info": False,
                       "max_iter": 1000, "error_on_fail": False}
            if converged:
                qp_opts.update({"constr_viol_tol": 1e-12, "dual_inf_tol": 1e-12})
        opts.update({"qpsol": qpsol, "qpsol_options": qp_opts})
        self.name = f"{qpsol}_{'converged' if converged else 'capped'}"
        self.fg, self.opts = fg, opts
        self.rebuild()
        self.last_duals = None  # the previous sample's multipliers, if that solve was sound

    def rebuild(self):
        """A new solver instance: with qpOASES, a new qpOASES with no hot-start state."""
        self.solver = self.ca.nlpsol(self.name, "sqpmethod", self.fg, self.opts)

    def initial_duals(self):
        """Multipliers to start from: the previous sample's (see `shifted_duals`)."""
        return shifted_duals(self.ocp, self.last_duals)


    def solve(self, args, keep_duals):
        """One solve; returns the solution and the stats. With `keep_duals`, its
        multipliers become the next sample's warm start (if the point is sound)."""
        started = time.perf_counter()
        sol = self.solver(**args)
        native = time.perf_counter() - started
        stats = self.solver.stats()
        x = np.ravel(np.asarray(sol["x"], dtype=float))
        sound = bool(np.all(np.isfinite(x))
                     and np.all(x >= self.ocp.lbx - BOUND_SLACK)
                     and np.all(x <= self.ocp.ubx + BOUND_SLACK))
        if keep_duals:
            self.last_duals = ((np.ravel(np.asarray(sol["lam_x"], dtype=float)),
                                np.ravel(np.asarray(sol["lam_g"], dtype=float)))
                               if sound else None)
        return x, stats, native, sound


def shifted_duals(ocp, last):
    """Multipliers to start a sample from: `last` (the previous sample's lam_x, lam_g)
    moved a node back, or, with none, every slack at its bound 0 (multiplier -l1) and
    nothing else active, as our first QP of a sample starts with the slacks fixed at 0."""
    cold = np.zeros(ocp.nw)
    cold[ocp.nu:] = -ocp.cfg["slack_l1"]
    if last is None:
        return cold, np.zeros(ocp.ng)
    lam_x, lam_g = ocp.shift_duals(*last)
    # The new last node's slacks have no multipliers to inherit: at their bound.
    lam_x[ocp.nu + 2 * (ocp.n - 1):] = -ocp.cfg["slack_l1"]
    return lam_x, lam_g


def function_time(stats):
    """Seconds CasADi's stats attribute to evaluating the NLP's functions, and the keys
    summed (t_wall_nlp_fg, t_wall_nlp_jac_fg, t_wall_nlp_hess_l, t_wall_nlp_grad ...)."""
    keys = sorted(k for k in stats if k.startswith("t_wall_nlp_"))
    return sum(float(stats[k]) for k in keys), keys


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("samples", help="an mpc_steps JSON-lines file (one scenario)")
    ap.add_argument("results", help="where the results go (JSON)")
    ap.add_argument("--qrqp-every", type=int, default=10, metavar="M",
                    help="solve only every M-th sample with qrqp (default 10; 1: all)")
    ap.add_argument("--solvers", default="qpoases,qrqp",
                    help="comma-separated QP solvers of sqpmethod (default qpoases,qrqp)")
    ap.add_argument("--converged-every", type=int, default=20, metavar="M",
                    help="solve every M-th sample to convergence too (default 20; 0: none)")
    ap.add_argument("--no-jit", action="store_true",
                    help="evaluate the NLP's functions in CasADi's virtual machine instead "
                         "of compiling them with gcc")
    ap.add_argument("--build-dir", default=os.path.join(HERE, ".build"),
                    help="where the compiled functions are kept (default .build/ here)")
    a = ap.parse_args()
    solvers = [s for s in a.solvers.split(",") if s]
    for s in solvers:
        if s not in ("qpoases", "qrqp"):
            fail(f"unknown solver '{s}' (qpoases or qrqp)")
    if a.qrqp_every < 1 or a.converged_every < 0:
        fail("--qrqp-every takes a whole number >= 1, --converged-every one >= 0")

    # qpOASES prints its banner on stdout: keep stdout for nothing but that.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        import casadi as ca
    except ImportError:
        fail("the casadi package is not installed (bench/casadi-peer/run installs it)")
    if hasattr(ca.GlobalOptions, "setNumpyMode"):
        ca.GlobalOptions.setNumpyMode(1)
    cfg, samples = load_samples(a.samples)
    started = time.perf_counter()
    ocp = Ocp(cfg)
    if a.no_jit:
        functions = ocp.functions()
    else:
        try:
            functions = ocp.compiled_functions(
                a.build_dir, lambda m: print(f"casadi-peer: {m}", file=sys.stderr))
        except (OSError, RuntimeError) as e:
            fail(f"cannot compile the OCP's functions ({e}); try --no-jit")
    capped = {s: Peer(ca, ocp, s, False, functions) for s in solvers}
    converged = ({s: Peer(ca, ocp, s, True, functions) for s in solvers}
                 if a.converged_every else {})
    setup_s = time.perf_counter() - started

    results = []
    fun_keys = set()
    for index, sample in enumerate(samples):
        p = ocp.parameters(sample["theta"], sample["theta_dot"], sample["forecast"])
        warm = np.asarray(sample["warm_start"], dtype=float)
        # Our warm start; its slacks the least that make it meet every row (see README).
        x0 = np.concatenate([warm.ravel(), ocp.least_slacks(warm, p)])
        base = dict(x0=x0, p=p, lbx=ocp.lbx, ubx=ocp.ubx, lbg=ocp.lbg, ubg=ocp.ubg)
        ours = np.asarray(sample["accel"], dtype=float)
        # The same problem: this NLP's objective at the least slacks is our merit.
        merit_check = abs(ocp.merit(warm, p) - sample["merit_warm"]) / max(
            1.0, abs(sample["merit_warm"]))
        row = {"merit_check": merit_check, "k": sample["k"], "own_us": sample["own_us"], "single_us": sample["single_us"],
               "status": sample["status"], "sqp_iterations": sample["sqp_iterations"],
               "accel": sample["accel"], "solvers": {}}
        # Every solver starts from the previous sample's multipliers, shifted: its own,
        # except qrqp beside qpOASES, which runs on every M-th sample only and so takes
        # qpOASES's of the sample before (the same NLP's multipliers).
        duals = {}
        for name, peer in capped.items():
            source = peer
            if name == "qrqp" and "qpoases" in capped:
                source = capped["qpoases"]
            duals[name] = source.initial_duals()
        for name, peer in capped.items():
            if name == "qrqp" and index % a.qrqp_every != 0:
                continue
            lam_x0, lam_g0 = duals[name]
            args = dict(base, lam_x0=lam_x0, lam_g0=lam_g0)
            x, stats, native, sound = peer.solve(args, keep_duals=True)
            restarted = False
            if (name == "qpoases" and stats["return_status"] == "Search_Direction_Becomes_Too_Small"
                    and int(stats["iter_count"]) <= 1):
                # A qpOASES hot start that fails leaves CasADi's qpOASES instance failing
                # every later QP with a zero step: start a new instance (cold) and solve the
                # sample again, as a controller would have to; that solve is the one timed.
                peer.rebuild()
                x, stats, native, sound = peer.solve(args, keep_duals=True)
                restarted = True
            fun, keys = function_time(stats)
            fun_keys.update(keys)
            best = {"total_s": float(stats["t_wall_total"]), "function_s": fun,
                    "native_s": native, "iterations": int(stats["iter_count"]),
                    "return_status": stats["return_status"], "sound": sound,
                    "restarted": restarted, "accel": x[:JOINTS].tolist(),
                    "diff": float(np.max(np.abs(x[:JOINTS] - ours)))}
            best["merit"] = ocp.merit(x[: ocp.nu].reshape(ocp.n, JOINTS), p)
            row["solvers"][name] = best
        if a.converged_every and index % a.converged_every == 0:
            conv_ours = np.asarray(sample["converged"]["accel"], dtype=float)
            row["converged"] = {"status": sample["converged"]["status"],
                                "sqp_iterations": sample["converged"]["sqp_iterations"],
                                "merit": sample["converged"]["merit"], "solvers": {}}
            for name, peer in converged.items():
                if name == "qrqp" and index % a.qrqp_every != 0:
                    continue
                lam_x0, lam_g0 = duals[name]
                x, stats, _, sound = peer.solve(dict(base, lam_x0=lam_x0, lam_g0=lam_g0),
                                                keep_duals=False)
                row["converged"]["solvers"][name] = {
                    "iterations": int(stats["iter_count"]),
                    "return_status": stats["return_status"], "sound": sound,
                    "diff": float(np.max(np.abs(x[:JOINTS] - conv_ours))),
                    "merit": ocp.merit(x[: ocp.nu].reshape(ocp.n, JOINTS), p)}
        results.append(row)
        if (index + 1) % 50 == 0:
            print(f"  {cfg['scenario']}: {index + 1}/{len(samples)} samples",
                  file=sys.stderr)

    out = {"scenario": cfg["scenario"], "casadi": ca.__version__, "compiled": not a.no_jit,
           "qrqp_every": a.qrqp_every, "our_repeat": cfg["repeat"],
           "setup_s": setup_s, "function_keys": sorted(fun_keys), "samples": results}
    try:
        with open(a.results, "w", encoding="utf-8") as f:
            json.dump(out, f)
    except OSError as e:
        fail(f"cannot write {a.results}: {e.strerror}")


if __name__ == "__main__":
    main()
