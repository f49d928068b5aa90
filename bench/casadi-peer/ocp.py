"""The MPC's optimal control problem in CasADi (SX), built from the `config` line that
host/examples/mpc_steps.rs writes: the same functions as core/src/mpc/, written anew.

The NLP (one control sample):

  variables  w = (u_0 .. u_{N-1}, s_1 .. s_N): the 6N joint accelerations, node-major
             (u_k[i] at 6k + i), then two slacks per node (s_k = (joint group, Cartesian
             group) at 6N + 2(k-1) and 6N + 2(k-1) + 1), the layout of our QP;
  parameters p = (theta_0, theta_dot_0, the N reference poses (px, py, pz, qw, qx, qy, qz)
             already moved within `reference_radius` of the shoulder, see `bounded`);
  objective  sum_k 1/2 |x_e(theta_k) - ref_k|^2_Q + 1/2 w_v |theta_dot_k|^2
                 + sum_k 1/2 w_u |u_k|^2 + sum_k (l1 s_k + 1/2 l2 s_k^2),
             the quaternion of x_e taken with the sign nearest the reference's;
  bounds     |u| <= u_max (hard), s >= 0;
  rows       per node k = 1..N, in our row order: the joint speeds
             -v_max <= theta_dot_k[i] -/+ s_joint,k; the joint limits of every joint with a
             finite one, lower <= theta_k[i] -/+ s_joint,k <= upper; every Type-1 point
             against every plane, margin - r + s_cart,k >= 0; every Type-2 point against
             every ellipsoid, delta - 1 + s_cart,k >= 0; |det J| - omega + s_cart,k >= 0.
             Then the planes and ellipsoids at the `interval_checks` instants inside the
             first interval, theta(t) = theta_0 + theta_dot_0 t + u_0 t^2/2, with node 1's
             Cartesian slack.

The states are the exact zero-order-hold double integrator per joint:
theta_k = theta_{k-1} + Ts theta_dot_{k-1} + Ts^2/2 u_{k-1}, theta_dot_k = theta_dot_{k-1} +
Ts u_{k-1}. With the slacks as variables, the minimum over s of this NLP is, for every u,
our exact-penalty merit (core/src/mpc/merit.rs): s_k is then the largest violation of its
group (or 0), which is what the merit charges.

The Gauss-Newton Hessian is J_r^T J_r of the residual vector r(w) whose half squared norm
is the objective's quadratic part (weighted pose errors, speeds, accelerations, slacks):
our QP's Hessian (core/src/mpc/linearize.rs), with no curvature of the constraints.
"""

import hashlib
import math
import os
import subprocess

import casadi as ca
import numpy as np

JOINTS = 6


def _snap(v):
    """Round the exact right angles' trigonometry to 0 / +-1, as core's `Arm::new` does."""
    for exact in (0.0, 1.0, -1.0):
        if abs(v - exact) < 1e-15:
            return exact
    return v


def _quat_mul(a, b):
    """Hamilton product a (x) b of quaternions (w, x, y, z) given as 4-lists."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]


class Kinematics:
    """UR forward kinematics (standard DH) of one configuration, symbolic."""

    def __init__(self, dh, theta):
        self.dh = dh
        cos_alpha = [_snap(math.cos(a)) for a in dh["alpha"]]
        sin_alpha = [_snap(math.sin(a)) for a in dh["alpha"]]
        # Frame i from frame i-1: R_i = R_{i-1} Rz(theta_i) Rx(alpha_i), by columns, and
        # o_i = o_{i-1} + a_i x_i + d_i z_{i-1} (core/src/kinematics/forward.rs).
        rot = [[ca.SX(1), ca.SX(0), ca.SX(0)], [ca.SX(0), ca.SX(1), ca.SX(0)],
               [ca.SX(0), ca.SX(0), ca.SX(1)]]  # columns x, y, z
        origin = [ca.SX(0), ca.SX(0), ca.SX(0)]
        self.rotation = [rot]
        self.origin = [origin]
        self.sin = []
        self.cos = []
        # The end effector's quaternion as the product of the joints' and twists'
        # quaternions: the same rotation as the flange frame's, +-q of core's
        # `ee_quaternion` (whose sign is chosen later against the reference anyway).
        quat = [ca.SX(1), ca.SX(0), ca.SX(0), ca.SX(0)]
        for i in range(JOINTS):
            angle = theta[i] + dh["theta_offset"][i]
            st, ct = ca.sin(angle), ca.cos(angle)
            self.sin.append(st)
            self.cos.append(ct)
            ca_, sa = cos_alpha[i], sin_alpha[i]
            x0, y0, z0 = rot
            x = [x0[r] * ct + y0[r] * st for r in range(3)]
            y_rot = [y0[r] * ct - x0[r] * st for r in range(3)]
            y = [y_rot[r] * ca_ + z0[r] * sa for r in range(3)]
            z = [z0[r] * ca_ - y_rot[r] * sa for r in range(3)]
            origin = [origin[r] + x[r] * dh["a"][i] + z0[r] * dh["d"][i] for r in range(3)]
            rot = [x, y, z]
            self.rotation.append(rot)
            self.origin.append(origin)
            half = 0.5 * angle
            quat = _quat_mul(quat, [ca.cos(half), 0, 0, ca.sin(half)])
            half_alpha = 0.5 * dh["alpha"][i]
            quat = _quat_mul(quat, [_snap(math.cos(half_alpha)), _snap(math.sin(half_alpha)),
                                    0, 0])
        self.quaternion = ca.vertcat(*quat)

    def point(self, frame, offset):
        """Base-frame position of a point fixed at `offset` in DH frame `frame` (<= 6)."""
        frame = min(frame, JOINTS)
        rot, o = self.rotation[frame], self.origin[frame]
        return ca.vertcat(*[o[r] + sum(rot[c][r] * offset[c] for c in range(3))
                            for r in range(3)])

    def ee_position(self):
        """The flange's position (frame 6's origin)."""
        return ca.vertcat(*self.origin[JOINTS])

    def det_j(self):
        """det J of the geometric Jacobian in closed form for the UR layout
        (core/src/kinematics/manipulability.rs)."""
        s, c = self.sin, self.cos
        a2, a3, d5 = self.dh["a"][1], self.dh["a"][2], self.dh["d"][4]
        s23 = s[1] * c[2] + c[1] * s[2]
        c23 = c[1] * c[2] - s[1] * s[2]
        s234 = s23 * c[3] + c23 * s[3]
        wrist = a2 * c[1] + a3 * c23 + d5 * s234
        return a2 * a3 * s[2] * s[4] * wrist


def obstacle_margins(cfg, kin):
    """Every Type-1 point against every plane (m past the plane moved in by the point's
    radius), then every Type-2 point against every ellipsoid (delta - 1): >= 0 when met
    (core/src/test_points.rs `clearances`)."""
    out = []
    for plane in cfg["planes"]:
        n = plane["normal"]
        for pt in cfg["type1_points"]:
            p = kin.point(pt["frame"], pt["offset"])
            out.append(plane["offset"] - (n[0] * p[0] + n[1] * p[1] + n[2] * p[2])
                       - pt["radius"])
    for ell in cfg["ellipsoids"]:
        c = ell["center"]
        m = ell["shape"]
        for pt in cfg["type2_points"]:
            p = kin.point(pt["frame"], pt["offset"])
            e = [p[r] - c[r] for r in range(3)]
            delta = sum(e[r] * m[r][q] * e[q] for r in range(3) for q in range(3))
            out.append(delta - 1.0)
    return out


def _limit(v):
    """A joint limit from the config line: null there means none (infinite)."""
    return None if v is None else float(v)


class Ocp:
    """The NLP of one control sample, symbolic, and the pieces a solver needs."""

    def __init__(self, cfg):
        self.cfg = cfg
        n = cfg["horizon"]
        ts = cfg["ts"]
        self.n = n
        self.nu = JOINTS * n
        self.nw = self.nu + 2 * n
        w = ca.SX.sym("w", self.nw)
        p = ca.SX.sym("p", 2 * JOINTS + 7 * n)
        self.w, self.p = w, p
        u = [w[JOINTS * k: JOINTS * (k + 1)] for k in range(n)]
        s_joint = [w[self.nu + 2 * k] for k in range(n)]
        s_cart = [w[self.nu + 2 * k + 1] for k in range(n)]
        theta0, theta_dot0 = p[0:JOINTS], p[JOINTS:2 * JOINTS]
        refs = [p[2 * JOINTS + 7 * k: 2 * JOINTS + 7 * (k + 1)] for k in range(n)]
        lower = [_limit(v) for v in cfg["joint_lower"]]
        upper = [_limit(v) for v in cfg["joint_upper"]]
        wq = cfg["weight_pose"]
        residuals = []  # r(w): the objective's quadratic part is 1/2 |r|^2
        linear = 0      # the slacks' L1 price
        g, lbg, ubg = [], [], []
        theta, theta_dot = theta0, theta_dot0
        for k in range(n):
            theta = theta + ts * theta_dot + 0.5 * ts * ts * u[k]
            theta_dot = theta_dot + ts * u[k]
            kin = Kinematics(cfg["dh"], theta)
            ref = refs[k]
            pos_err = kin.ee_position() - ref[0:3]
            q = kin.quaternion
            q = ca.if_else(ca.dot(q, ref[3:7]) < 0, -q, q)  # the sign nearest the reference
            quat_err = q - ref[3:7]
            for a in range(3):
                residuals.append(math.sqrt(wq[a]) * pos_err[a])
            for a in range(4):
                residuals.append(math.sqrt(wq[3 + a]) * quat_err[a])
            residuals.append(math.sqrt(cfg["weight_speed"]) * theta_dot)
            residuals.append(math.sqrt(cfg["weight_accel"]) * u[k])
            # Joint speeds: theta_dot - s <= v_max and theta_dot + s >= -v_max.
            for i in range(JOINTS):
                g += [theta_dot[i] - s_joint[k], theta_dot[i] + s_joint[k]]
                lbg += [-ca.inf, -cfg["speed_limit"]]
                ubg += [cfg["speed_limit"], ca.inf]
            # Joint limits, for every joint with a finite one.
            for i in range(JOINTS):
                if lower[i] is None and upper[i] is None:
                    continue
                if upper[i] is not None:
                    g.append(theta[i] - s_joint[k])
                    lbg.append(-ca.inf)
                    ubg.append(upper[i])
                if lower[i] is not None:
                    g.append(theta[i] + s_joint[k])
                    lbg.append(lower[i])
                    ubg.append(ca.inf)
            # The Cartesian group: obstacles, then the manipulability.
            for margin in obstacle_margins(cfg, kin):
                g.append(margin + s_cart[k])
                lbg.append(0.0)
                ubg.append(ca.inf)
            if cfg["min_manipulability"] > 0:
                g.append(ca.fabs(kin.det_j()) - cfg["min_manipulability"] + s_cart[k])
                lbg.append(0.0)
                ubg.append(ca.inf)
        self.node_rows = len(g) // n
        # The checks inside the first interval, with node 1's Cartesian slack.
        checks = cfg["interval_checks"]
        for c in range(1, checks + 1):
            t = ts * c / (checks + 1)
            kin = Kinematics(cfg["dh"], theta0 + theta_dot0 * t + u[0] * (0.5 * t * t))
            for margin in obstacle_margins(cfg, kin):
                g.append(margin + s_cart[0])
                lbg.append(0.0)
                ubg.append(ca.inf)
        for k in range(n):
            residuals.append(math.sqrt(cfg["slack_l2"]) * ca.vertcat(s_joint[k], s_cart[k]))
            linear += cfg["slack_l1"] * (s_joint[k] + s_cart[k])
        r = ca.vertcat(*residuals)
        self.f = 0.5 * ca.dot(r, r) + linear
        self.g = ca.vertcat(*g)
        self.lbg = np.array(lbg, dtype=float)
        self.ubg = np.array(ubg, dtype=float)
        self.ng = self.g.shape[0]
        u_max = cfg["accel_limit"]
        self.lbx = np.concatenate([np.full(self.nu, -u_max), np.zeros(2 * n)])
        self.ubx = np.concatenate([np.full(self.nu, u_max), np.full(2 * n, np.inf)])
        # Gauss-Newton Hessian of the Lagrangian: lam_f J_r^T J_r, nothing from the rows.
        jr = ca.jacobian(r, w)
        self.lam_f = ca.SX.sym("lam_f")
        self.lam_g = ca.SX.sym("lam_g", self.ng)
        self.hess_expr = self.lam_f * ca.mtimes(jr.T, jr)
        self.hess_gn = ca.Function(
            "nlp_hess_l", [w, p, self.lam_f, self.lam_g], [self.hess_expr],
            ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        # The row values and the objective as numeric functions (checks, slacks).
        self.eval_fg = ca.Function("fg", [w, p], [self.f, self.g])

    def nlp(self):
        """The NLP dictionary for `casadi.nlpsol`."""
        return {"x": self.w, "p": self.p, "f": self.f, "g": self.g}

    def functions(self):
        """The functions sqpmethod evaluates, as SX Functions: the objective and rows
        (`nlp_fg`), their derivatives (`nlp_jac_fg`), the Gauss-Newton Hessian
        (`nlp_hess_l`)."""
        fg = ca.Function("nlp_fg", [self.w, self.p], [self.f, self.g], ["x", "p"],
                         ["f", "g"])
        jac_fg = ca.Function(
            "nlp_jac_fg", [self.w, self.p],
            [self.f, ca.gradient(self.f, self.w), self.g, ca.jacobian(self.g, self.w)],
            ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
        return fg, jac_fg, self.hess_gn

    def compiled_functions(self, build_dir, log):
        """`functions()` generated as C and compiled by gcc into a shared library (in
        `build_dir`, named by the hash of the code, so a second run reuses it), loaded as
        external Functions. `nlp_fg` carries its Jacobian (`jac_nlp_fg`) so that
        sqpmethod can derive the few functions it builds but never calls in a solve."""
        fg, jac_fg, hess = self.functions()
        os.makedirs(build_dir, exist_ok=True)
        cg = ca.CodeGenerator("casadi_peer_ocp.c", {"with_header": False})
        for f in (fg, fg.jacobian(), jac_fg, hess):
            cg.add(f)
        source = os.path.join(build_dir, "casadi_peer_ocp.c")
        cg.generate(build_dir + os.sep)
        with open(source, "rb") as f:
            digest = hashlib.sha256(f.read()).hexdigest()[:16]
        library = os.path.join(build_dir, f"casadi_peer_ocp_{digest}.so")
        if not os.path.exists(library):
            log(f"compiling the OCP's functions with gcc -O1 (about a minute, once): "
                f"{os.path.basename(library)}")
            partial = library + ".part"
            done = subprocess.run(["gcc", "-O1", "-fPIC", "-shared", source, "-o", partial],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"gcc failed on {source}: {done.stderr.strip()[:500]}")
            os.replace(partial, library)
        return tuple(ca.external(name, library)
                     for name in ("nlp_fg", "nlp_jac_fg", "nlp_hess_l"))

    def parameters(self, theta, theta_dot, forecast):
        """The parameter vector of a sample: state and the bounded reference poses."""
        refs = [bounded(pose, self.cfg) for pose in forecast[: self.n]]
        return np.concatenate([theta, theta_dot, np.concatenate(refs)])

    def least_slacks(self, plan, p):
        """The smallest slacks that make `plan` meet every row: per node and group the
        largest violation (0 when none), the slacks our merit charges."""
        w = np.concatenate([np.asarray(plan, dtype=float).ravel(), np.zeros(2 * self.n)])
        _, g = self.eval_fg(w, p)
        g = np.asarray(g).ravel()
        viol = np.maximum(self.lbg - g, g - self.ubg)  # > 0 where a row is violated
        slacks = np.zeros(2 * self.n)
        for row, v in enumerate(viol):
            slacks[self.slack_of_row(row)] = max(slacks[self.slack_of_row(row)], v)
        return slacks

    def slack_of_row(self, row):
        """Index (among the slacks) of the slack that softens row `row`."""
        n = self.n
        if row >= self.node_rows * n:
            return 1  # a check inside the first interval: node 1's Cartesian slack
        k, r = divmod(row, self.node_rows)
        joint_rows = 2 * JOINTS + sum(
            (self.cfg["joint_lower"][i] is not None) + (self.cfg["joint_upper"][i] is not None)
            for i in range(JOINTS))
        return 2 * k + (0 if r < joint_rows else 1)

    def merit(self, plan, p):
        """The objective at `plan` with the least slacks: our exact-penalty merit."""
        s = self.least_slacks(plan, p)
        w = np.concatenate([np.asarray(plan, dtype=float).ravel(), s])
        f, _ = self.eval_fg(w, p)
        return float(f)

    def shift_duals(self, lam_x, lam_g):
        """Multipliers of the previous sample moved a node back, as our working set is
        (core/src/mpc/warm_start.rs): node k+1's go to node k, the last node inherits its
        rows' from the node before it (not its input bounds'), the checks inside the first
        interval keep theirs."""
        n, nu, rows = self.n, self.nu, self.node_rows
        lx = np.zeros(self.nw)
        lx[: nu - JOINTS] = lam_x[JOINTS:nu]
        lx[nu: nu + 2 * (n - 1)] = lam_x[nu + 2:]
        lg = np.array(lam_g, dtype=float)
        lg[: rows * (n - 1)] = lam_g[rows: rows * n]
        if n >= 2:
            lg[rows * (n - 1): rows * n] = lam_g[rows * (n - 1): rows * n]
        return lx, lg


def bounded(pose, cfg):
    """A reference pose (7 numbers) with its position moved onto the sphere of
    `reference_radius` about the shoulder (0, 0, d1) when outside it
    (core/src/mpc/reference.rs)."""
    pose = np.asarray(pose, dtype=float)
    center = np.array([0.0, 0.0, cfg["dh"]["d"][0]])
    d = pose[:3] - center
    largest = np.max(np.abs(d))
    if largest == 0.0:
        return pose
    unit_scaled = d / largest
    scaled_norm = np.linalg.norm(unit_scaled)
    if largest * scaled_norm <= cfg["reference_radius"]:
        return pose
    out = pose.copy()
    out[:3] = center + unit_scaled * (cfg["reference_radius"] / scaled_norm)
    return out
