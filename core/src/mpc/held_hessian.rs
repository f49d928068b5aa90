//! The Hessian held over a sample's SQP steps, and the certificate of a step computed
//! with it.
//!
//! The Gauss–Newton Hessian of a step is a sum over the nodes of the pose error's blocks
//! W_k = GᵀQG at the plan's predicted angles, and within one sample the plan moves little
//! from one SQP step to the next: the first step's factorization serves the later ones.
//! A step computed so solves the QP with the step's true gradient, rows and bounds but
//! the held curvature: it is the true QP's exact solution for a linear cost shifted by
//! r = (H − H_held)·d, since it meets the same constraints with the same multipliers. For a
//! strictly convex QP the optimum moves, in the metric of H, by at most ‖r‖ in the metric
//! of H⁻¹ when the linear cost moves by r. So ‖r‖_{H⁻¹} ≤ η‖d‖_H bounds the step's error
//! relative to its size (the norms taken with the held H, the factor at hand, for the
//! step's own). What changes between H and H_held is only the W_k (the speed, input
//! and slack terms are constant), so r costs a few hundred products and one triangular
//! solve, against a factorization per step; ‖d‖²_H is taken from the same terms.
//!
//! The SQP's fixed point does not depend on the curvature model: at a point where the
//! step is zero the true gradient and constraints satisfy the KKT conditions, whatever
//! positive definite H was used, and the line search on the exact merit accepts no
//! ascent (a converged sample's last step, below `sqp_tolerance`, is taken without it).
//! What the held curvature can cost is speed of convergence, which the bound keeps to that
//! of an inexact Newton method with forcing term η.

use super::linearize::coeff;
use super::node_rows::node_changes;
use super::{Mpc, MAX_HORIZON, NUM_JOINTS, QP_VARIABLES};
use crate::types::Joints;

impl Mpc {
    /// Remembers the nodes' Gauss–Newton blocks as those of H in storage.
    pub(super) fn note_hessian(&mut self) {
        let n = self.config.horizon;
        for (held, node) in self.held_w.iter_mut().zip(&self.nodes[..n]) {
            *held = node.w;
        }
    }

    /// True if the last QP's step d, computed with the held H, is within
    /// [`MpcConfig::held_hessian_tolerance`](super::MpcConfig::held_hessian_tolerance) of
    /// the step the nodes' current blocks would give: ‖r‖ ≤ η‖d‖_H with r = (H − H_held)·d,
    /// r measured in the metric of H⁻¹ off the span of the final working set's normals
    /// (see the module documentation).
    pub(super) fn step_certified(&mut self) -> bool {
        let n = self.config.horizon;
        let nu = NUM_JOINTS * n;
        let mut d = [0.0; QP_VARIABLES];
        d[..nu].copy_from_slice(&self.qp_step[..nu]);
        let mut dtheta = [Joints::zeros(); MAX_HORIZON];
        let mut dspeed = [Joints::zeros(); MAX_HORIZON];
        node_changes(&d, self.config.ts, &mut dtheta[..n], &mut dspeed[..n]);
        let r = self.curvature_change(&dtheta);
        let Some(error) = self.solver.inverse_hessian_norm_off_active(&r) else {
            return false;
        };
        let size = self.held_norm_squared(&dtheta, &dspeed, &d);
        error <= self.config.held_hessian_tolerance * crate::math::sqrt(size.max(0.0))
    }

    /// (H − H_held)·d for the input changes whose angle changes are `dtheta` (the slacks'
    /// entries of the result are zero): Σ_{k>j} c(k−j) (W_k − W_k,held) δθ_k for node j's
    /// inputs.
    fn curvature_change(&self, dtheta: &[Joints; MAX_HORIZON]) -> [f64; QP_VARIABLES] {
        let n = self.config.horizon;
        let ts = self.config.ts;
        let mut change = [Joints::zeros(); MAX_HORIZON];
        for k in 1..=n {
            change[k - 1] = (self.nodes[k - 1].w - self.held_w[k - 1]) * dtheta[k - 1];
        }
        let mut r = [0.0; QP_VARIABLES];
        for j in 0..n {
            for k in j + 1..=n {
                let c = coeff(ts, k - j);
                for i in 0..NUM_JOINTS {
                    r[j * NUM_JOINTS + i] += c * change[k - 1][i];
                }
            }
        }
        r
    }

    /// dᵀH_held d for input changes `d` (the first 6N entries read) with angle and speed
    /// changes `dtheta` and `dspeed`, by the Hessian's terms rather than a dense product:
    /// Σ_k δθ_kᵀ W_k,held δθ_k + w_v Σ_k ‖δθ̇_k‖² + w_u ‖d‖².
    fn held_norm_squared(
        &self,
        dtheta: &[Joints; MAX_HORIZON],
        dspeed: &[Joints; MAX_HORIZON],
        d: &[f64; QP_VARIABLES],
    ) -> f64 {
        let n = self.config.horizon;
        let mut size = 0.0;
        for k in 0..n {
            size += dtheta[k].dot(&(self.held_w[k] * dtheta[k]))
                + self.config.weight_speed * dspeed[k].norm_squared();
        }
        size + self.config.weight_accel * d[..NUM_JOINTS * n].iter().map(|v| v * v).sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Mpc, RobotState};
    use super::*;
    use crate::forecast::Pose;
    use crate::mpc::config::MpcConfig;
    use crate::types::Vec3;

    /// The structured (H − H_held)·d equals the product with the two Hessians as written
    /// into the QP, at two plans far apart, and the structured ‖d‖²_H the held one's dense
    /// dᵀH_held d (speed and input weights unequal, so that neither term stands in for the
    /// other).
    #[test]
    fn the_curvature_change_is_the_change_of_the_written_hessian() {
        let mut config = MpcConfig::paper();
        config.weight_speed = 3e-2;
        config.weight_accel = 7e-3;
        let mut mpc = Mpc::new(config).unwrap();
        let state = RobotState {
            theta: Joints::new(0.3, -1.1, 1.4, -1.9, -1.5, 0.2),
            theta_dot: Joints::new(0.2, -0.1, 0.3, 0.1, -0.2, 0.05),
        };
        let pose = Pose {
            position: Vec3::new(0.45, 0.15, 0.35),
            orientation: nalgebra::Vector4::new(0.0, 1.0, 0.0, 0.0),
        };
        let nu = 60;
        mpc.build_qp(&state, &[pose; 10], true);
        mpc.note_hessian();
        let held: [[f64; QP_VARIABLES]; QP_VARIABLES] = mpc.solver.problem().h;
        for (k, u) in mpc.plan.iter_mut().enumerate() {
            *u = Joints::from_fn(|i, _| libm::sin(0.7 * (k * 6 + i) as f64) * 2.0);
        }
        mpc.build_qp(&state, &[pose; 10], true);
        let now = &mpc.solver.problem().h;
        let d: [f64; QP_VARIABLES] = core::array::from_fn(|j| {
            if j < nu {
                libm::cos(1.3 * j as f64)
            } else {
                0.0
            }
        });
        let mut dtheta = [Joints::zeros(); MAX_HORIZON];
        let mut dspeed = [Joints::zeros(); MAX_HORIZON];
        node_changes(&d, mpc.config.ts, &mut dtheta[..10], &mut dspeed[..10]);
        let r = mpc.curvature_change(&dtheta);
        let size = mpc.held_norm_squared(&dtheta, &dspeed, &d);
        let quadratic = |h: &[[f64; QP_VARIABLES]; QP_VARIABLES]| -> f64 {
            (0..nu)
                .map(|a| d[a] * (0..nu).map(|b| h[a][b] * d[b]).sum::<f64>())
                .sum()
        };
        let (with_held, with_now) = (quadratic(&held), quadratic(now));
        assert!(
            libm::fabs(size - with_held) <= 1e-12 * with_held,
            "{size} vs {with_held}"
        );
        // The current blocks would give another size: the held ones are the ones read.
        assert!(
            libm::fabs(size - with_now) > 1e-6 * with_held,
            "{size} vs {with_now}"
        );
        let mut largest = 0.0f64;
        for a in 0..nu {
            let dense: f64 = (0..nu).map(|b| (now[a][b] - held[a][b]) * d[b]).sum();
            largest = largest.max(libm::fabs(dense));
            assert!(
                libm::fabs(r[a] - dense) <= 1e-12 * (1.0 + libm::fabs(dense)),
                "{a}: {} vs {dense}",
                r[a]
            );
        }
        // The plans are far apart: the curvature did change.
        assert!(largest > 1e-3, "{largest}");
    }
}
