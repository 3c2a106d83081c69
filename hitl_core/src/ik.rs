//! Numerical inverse kinematics for any [`KinematicChain`]: damped least squares with an
//! adaptive (Levenberg–Marquardt) damping, joint limits enforced by projection after every
//! step, and random restarts from a seedable RNG.
//!
//! Each step solves `Δq = Jᵀ (J Jᵀ + λ I)⁻¹ e` on the weighted 6-D pose error
//! `e = [p* − p; w·ω]` (ω the rotation vector from the current to the target orientation, base
//! frame; `w` = [`IkParams::orientation_weight_m_per_rad`]) with `λ = μ·‖e‖²` (as proposed by
//! Sugihara, 2011). A step that does not reduce ‖e‖ is rejected and μ grows; an accepted step
//! shrinks μ. The first attempt starts from the caller's seed; later attempts from uniform
//! random configurations within the limits. The same `rng_seed`, seeds and targets give the
//! same results on every platform (ChaCha8).

use nalgebra::{Matrix6, Matrix6xX, Vector6};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

use crate::chain::KinematicChain;
use crate::model::{JointKind, KinematicsError};
use crate::se3::{pose_error, Pose};

/// Parameters of the IK solver.
#[derive(Debug, Clone, PartialEq)]
pub struct IkParams {
    /// Success when the tool position is within this distance of the target, metres.
    pub position_tolerance_m: f64,
    /// Success when the tool orientation is within this angle of the target, radians.
    pub orientation_tolerance_rad: f64,
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Attempts in all: the seeded one plus random restarts (≥ 1).
    pub max_attempts: usize,
    /// Weight of orientation error against position error in the least-squares step, m/rad.
    pub orientation_weight_m_per_rad: f64,
    /// Initial damping factor μ (λ = μ·‖e‖²); adapted during the solve.
    pub initial_damping: f64,
    /// Largest change of any joint in one step (rad, or m for prismatic joints).
    pub max_step: f64,
    /// Seed of the restart RNG.
    pub rng_seed: u64,
}

impl Default for IkParams {
    fn default() -> Self {
        Self {
            position_tolerance_m: 1e-4,
            orientation_tolerance_rad: 1e-3,
            max_iterations: 100,
            max_attempts: 50,
            orientation_weight_m_per_rad: 0.2,
            initial_damping: 1.0,
            max_step: 0.4,
            rng_seed: 0,
        }
    }
}

/// A solution.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Chain configuration, within the joint limits.
    pub q: Vec<f64>,
    /// Remaining position error, metres.
    pub position_error_m: f64,
    /// Remaining orientation error, radians.
    pub orientation_error_rad: f64,
    /// Iterations used, over all attempts.
    pub iterations: usize,
    /// Attempts used (1 = converged from the seed).
    pub attempts: usize,
}

/// Why IK failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The seed configuration is invalid for the chain.
    #[error("invalid seed: {0}")]
    Seed(#[from] KinematicsError),
    /// The target pose has non-finite values.
    #[error("target pose is not finite")]
    NonFiniteTarget,
    /// Parameters out of range.
    #[error("invalid IK parameters: {0}")]
    InvalidParams(&'static str),
    /// No attempt converged within the tolerances (or every converged one was rejected).
    #[error(
        "no IK solution in {attempts} attempts ({iterations} iterations): best error {best_position_error_m:.3e} m, \
         {best_orientation_error_rad:.3e} rad; {rejected} converged solutions rejected by the filter"
    )]
    NotConverged {
        /// Attempts made.
        attempts: usize,
        /// Iterations made in all.
        iterations: usize,
        /// Position error of the best configuration found, metres.
        best_position_error_m: f64,
        /// Orientation error of the best configuration found, radians.
        best_orientation_error_rad: f64,
        /// The best configuration found (within limits).
        best_q: Vec<f64>,
        /// Converged solutions that the caller's filter rejected.
        rejected: usize,
    },
}

/// An IK solver bound to one chain, holding its buffers and RNG (no allocation per iteration).
#[derive(Debug)]
pub struct IkSolver<'a> {
    chain: &'a KinematicChain,
    params: IkParams,
    rng: ChaCha8Rng,
    jac: Matrix6xX<f64>,
    q: Vec<f64>,
    q_try: Vec<f64>,
    dq: Vec<f64>,
}

impl<'a> IkSolver<'a> {
    /// A solver for `chain`.
    pub fn new(chain: &'a KinematicChain, params: IkParams) -> Result<Self, IkError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(params.position_tolerance_m) || !positive(params.orientation_tolerance_rad) {
            return Err(IkError::InvalidParams("tolerances must be finite and > 0"));
        }
        if params.max_attempts == 0 || params.max_iterations == 0 {
            return Err(IkError::InvalidParams(
                "max_attempts and max_iterations must be >= 1",
            ));
        }
        if !positive(params.orientation_weight_m_per_rad)
            || !positive(params.initial_damping)
            || !positive(params.max_step)
        {
            return Err(IkError::InvalidParams(
                "orientation_weight_m_per_rad, initial_damping and max_step must be finite and > 0",
            ));
        }
        let n = chain.dof();
        Ok(Self {
            chain,
            rng: ChaCha8Rng::seed_from_u64(params.rng_seed),
            params,
            jac: Matrix6xX::zeros(n),
            q: vec![0.0; n],
            q_try: vec![0.0; n],
            dq: vec![0.0; n],
        })
    }

    /// The parameters.
    pub fn params(&self) -> &IkParams {
        &self.params
    }

    /// Restarts the RNG stream from `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// A configuration drawn uniformly within the chain's limits (continuous joints in
    /// [−π, π]; unbounded prismatic joints within ±1 m of 0).
    pub fn random_configuration(&mut self, out: &mut [f64]) {
        for (i, v) in out.iter_mut().enumerate() {
            let (mut lo, mut hi) = (self.chain.lower_limits()[i], self.chain.upper_limits()[i]);
            if !lo.is_finite() || !hi.is_finite() {
                let half = if self.chain.joint_kinds()[i] == JointKind::Prismatic {
                    1.0
                } else {
                    std::f64::consts::PI
                };
                lo = lo.max(-half);
                hi = hi.min(half);
            }
            *v = if hi > lo {
                self.rng.random_range(lo..=hi)
            } else {
                lo
            };
        }
    }

    /// Solves for the tool pose `target` (base frame), starting from `seed`.
    pub fn solve(&mut self, target: &Pose, seed: &[f64]) -> Result<IkSolution, IkError> {
        self.solve_filtered(target, seed, |_| true)
    }

    /// Like [`Self::solve`], but a converged configuration is returned only if `accept` says
    /// so (e.g. collision-free); otherwise the search goes on with the next restart.
    pub fn solve_filtered(
        &mut self,
        target: &Pose,
        seed: &[f64],
        mut accept: impl FnMut(&[f64]) -> bool,
    ) -> Result<IkSolution, IkError> {
        let n = self.chain.dof();
        if seed.len() != n {
            return Err(KinematicsError::ConfigLength {
                expected: n,
                got: seed.len(),
            }
            .into());
        }
        if let Some((index, &value)) = seed.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(KinematicsError::NonFinite { index, value }.into());
        }
        let finite = target.translation.vector.iter().all(|v| v.is_finite())
            && target.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(IkError::NonFiniteTarget);
        }
        let mut iterations = 0;
        let mut rejected = 0;
        let mut best_cost = f64::INFINITY;
        let mut best = (f64::INFINITY, f64::INFINITY, seed.to_vec());
        for attempt in 0..self.params.max_attempts {
            let mut start = std::mem::take(&mut self.q);
            if attempt == 0 {
                start.copy_from_slice(seed);
                self.chain.clamp_to_limits(&mut start);
            } else {
                self.random_configuration(&mut start);
            }
            self.q = start;
            let (pos, ang, its) = self.descend(target);
            iterations += its;
            let cost = pos / self.params.position_tolerance_m
                + ang / self.params.orientation_tolerance_rad;
            let converged = pos <= self.params.position_tolerance_m
                && ang <= self.params.orientation_tolerance_rad;
            if converged {
                if accept(&self.q) {
                    return Ok(IkSolution {
                        q: self.q.clone(),
                        position_error_m: pos,
                        orientation_error_rad: ang,
                        iterations,
                        attempts: attempt + 1,
                    });
                }
                rejected += 1;
            } else if cost < best_cost {
                best_cost = cost;
                best = (pos, ang, self.q.clone());
            }
        }
        Err(IkError::NotConverged {
            attempts: self.params.max_attempts,
            iterations,
            best_position_error_m: best.0,
            best_orientation_error_rad: best.1,
            best_q: best.2,
            rejected,
        })
    }

    /// Weighted error vector and its unweighted position / angle parts at `q`.
    fn error(&self, q: &[f64], target: &Pose) -> (Vector6<f64>, f64, f64) {
        let e = pose_error(&self.chain.forward_unchecked(q), target);
        self.weigh(e)
    }

    fn weigh(&self, mut e: Vector6<f64>) -> (Vector6<f64>, f64, f64) {
        let pos = e.fixed_rows::<3>(0).norm();
        let ang = e.fixed_rows::<3>(3).norm();
        let w = self.params.orientation_weight_m_per_rad;
        e.fixed_rows_mut::<3>(3).scale_mut(w);
        (e, pos, ang)
    }

    /// One attempt of damped least squares from `self.q`; leaves the result in `self.q` and
    /// returns (position error, orientation error, iterations).
    fn descend(&mut self, target: &Pose) -> (f64, f64, usize) {
        let p = &self.params;
        let w = p.orientation_weight_m_per_rad;
        let (mut e, mut pos, mut ang) = self.error(&self.q, target);
        let mut cost = e.norm_squared();
        let mut mu = p.initial_damping;
        for it in 0..p.max_iterations {
            if pos <= p.position_tolerance_m && ang <= p.orientation_tolerance_rad {
                return (pos, ang, it);
            }
            let tool = self.chain.jacobian_unchecked(&self.q, &mut self.jac);
            // The Jacobian's tool pose equals forward(q); the error is already current.
            debug_assert!(tool.translation.vector.iter().all(|v| v.is_finite()));
            for mut col in self.jac.column_iter_mut() {
                col.fixed_rows_mut::<3>(3).scale_mut(w);
            }
            let jjt: Matrix6<f64> = &self.jac * self.jac.transpose();
            let lambda = mu * cost + 1e-12;
            let a = jjt + Matrix6::identity() * lambda;
            let Some(chol) = a.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let y = chol.solve(&e);
            let mut largest = 0.0f64;
            for (i, d) in self.dq.iter_mut().enumerate() {
                *d = self.jac.column(i).dot(&y);
                largest = largest.max(d.abs());
            }
            let scale = if largest > p.max_step {
                p.max_step / largest
            } else {
                1.0
            };
            for i in 0..self.q.len() {
                self.q_try[i] = self.q[i] + scale * self.dq[i];
            }
            self.chain.clamp_to_limits(&mut self.q_try);
            let (e_try, pos_try, ang_try) = self.error(&self.q_try, target);
            let cost_try = e_try.norm_squared();
            if cost_try < cost {
                std::mem::swap(&mut self.q, &mut self.q_try);
                let improvement = (cost - cost_try) / cost.max(1e-300);
                (e, pos, ang, cost) = (e_try, pos_try, ang_try, cost_try);
                mu = (mu * 0.5).max(1e-6);
                if improvement < 1e-10 {
                    return (pos, ang, it + 1);
                }
            } else {
                mu *= 4.0;
                if mu > 1e8 {
                    return (pos, ang, it + 1);
                }
            }
        }
        (pos, ang, p.max_iterations)
    }
}
