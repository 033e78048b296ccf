//! The sparse QP behind a small trait, and its backends.
//!
//! A QP is min ½ zᵀPz + qᵀz s.t. A z + s = b, s ∈ {0}^{n_eq} × ℝ₊^{n_ineq}
//! (Clarabel's form: the first `n_eq` rows are equalities, the rest are
//! A_i z ≤ b_i). P is upper triangular CSC. The sparsity patterns of P and A
//! never change after construction: a backend is built once and then only
//! receives new values of q, A (same pattern) and b.
//!
//! Variables are ordered stage by stage, globals last (see [`Layout`]):
//! `[x0 u0 s0 | x1 u1 s1 | … | x_N s_N | θ s_a]`, so a structure-exploiting
//! backend (Riccati / block-tridiagonal-arrow) can replace Clarabel.
//!
//! Backends: [`ClarabelQp`] (the reference) and [`structured::StructuredQp`]
//! (the default, see [`structured`]).

use std::time::Instant;

use ::clarabel::algebra::CscMatrix;

mod clarabel;
mod layout;
pub mod structured;
mod triplets;

pub use clarabel::{ClarabelOptions, ClarabelQp};
pub use layout::Layout;
pub use structured::{StructuredOptions, StructuredQp};
pub use triplets::Triplets;

/// QP data with fixed sparsity.
#[derive(Debug, Clone)]
pub struct QpData {
    /// Variable layout.
    pub layout: Layout,
    /// Upper-triangular P.
    pub p: CscMatrix<f64>,
    /// Linear cost.
    pub q: Vec<f64>,
    /// Constraint matrix (equalities first).
    pub a: CscMatrix<f64>,
    /// Right-hand side.
    pub b: Vec<f64>,
    /// Number of equality rows (first rows of A).
    pub n_eq: usize,
    /// Constant c of the cost that this QP stands for, ½zᵀPz + qᵀz + c (the offset
    /// cost's κ‖y_eq − y_t‖²; 0 if unknown). It does not change the minimiser; a
    /// backend may use |½zᵀPz + qᵀz + c| as the scale of a relative duality gap, so
    /// that a large constant offset does not loosen the gap test of a small cost.
    pub obj_offset: f64,
}

impl QpData {
    /// Number of inequality rows.
    pub fn n_ineq(&self) -> usize {
        self.b.len() - self.n_eq
    }
    /// ½ zᵀPz + qᵀz.
    pub fn objective(&self, z: &[f64]) -> f64 {
        let mut s = 0.0;
        for j in 0..self.p.n {
            for k in self.p.colptr[j]..self.p.colptr[j + 1] {
                let i = self.p.rowval[k];
                let v = self.p.nzval[k] * z[i] * z[j];
                s += if i == j { 0.5 * v } else { v };
            }
        }
        s + self.q.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
    }
    /// Largest constraint violation of z (equalities |·|, inequalities max(0,·)).
    pub fn violation(&self, z: &[f64]) -> f64 {
        let mut r = vec![0.0; self.b.len()];
        for j in 0..self.a.n {
            for k in self.a.colptr[j]..self.a.colptr[j + 1] {
                r[self.a.rowval[k]] += self.a.nzval[k] * z[j];
            }
        }
        let mut v: f64 = 0.0;
        for (i, ri) in r.iter().enumerate() {
            let e = ri - self.b[i];
            v = v.max(if i < self.n_eq { e.abs() } else { e.max(0.0) });
        }
        v
    }
}

/// Outcome class of one QP solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Solved to tolerance.
    Solved,
    /// Solved to reduced tolerance.
    AlmostSolved,
    /// Iteration limit: the last iterate is returned.
    MaxIterations,
    /// The deadline stopped the solver: the last iterate is returned.
    Deadline,
    /// Infeasible or unbounded (should not happen: the QP is always feasible).
    Infeasible,
    /// Numerical failure.
    Failed,
    /// Stopped early, as asked by [`QpSolver::stop_at_value_bound`]: the iterate
    /// shows that no feasible point brings the objective (plus `obj_offset`)
    /// below the bound, to first order in the iterate's residuals (see
    /// [`structured`]). The iterate itself is not a solution.
    NoDescent,
}

impl QpStatus {
    /// Solved or almost solved.
    pub fn converged(self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }
    /// An iterate is available (converged, or stopped early).
    pub fn has_iterate(self) -> bool {
        matches!(
            self,
            QpStatus::Solved
                | QpStatus::AlmostSolved
                | QpStatus::MaxIterations
                | QpStatus::Deadline
                | QpStatus::NoDescent
        )
    }
}

/// Result of one QP solve.
#[derive(Debug, Clone, Copy)]
pub struct QpOutcome {
    /// Status.
    pub status: QpStatus,
    /// Interior-point (or other) iterations. The structured backend counts its
    /// KKT factorisations: its interior-point iterations plus those of its
    /// active-set start.
    pub iterations: u32,
}

/// Why a backend rejected data.
#[derive(Debug, thiserror::Error)]
#[error("QP backend: {0}")]
pub struct QpError(pub String);

/// A QP backend with fixed sparsity.
pub trait QpSolver: Send {
    /// Backend name.
    fn name(&self) -> &'static str;
    /// Loads new values of q, A (same pattern as at construction) and b. P is constant.
    fn update(&mut self, data: &QpData) -> Result<(), QpError>;
    /// Solves the current QP, stopping at `deadline` (if any) with the last iterate.
    fn solve(&mut self, deadline: Option<Instant>) -> QpOutcome;
    /// The primal solution (or last iterate) of the last solve.
    fn solution(&self) -> &[f64];
    /// Hint for the next [`QpSolver::solve`]: the QP changed little since the last
    /// solve (the next SQP iteration of the same step, or the next step at a short
    /// sample time), so a backend that can warm start from the last primal–dual
    /// point may do so. Backends without a warm start (Clarabel 0.11) ignore it.
    fn warm_start_next(&mut self, _enable: bool) {}
    /// Lets the next [`QpSolver::solve`] (that one only) stop with
    /// [`QpStatus::NoDescent`] as soon as it shows that the QP's optimal value,
    /// ½zᵀPz + qᵀz + `obj_offset`, is at least `floor`: the caller only needs to
    /// know that the QP cannot improve its current point by more than a
    /// tolerance. Backends that cannot tell early (Clarabel 0.11) ignore it and
    /// solve to their tolerance.
    ///
    /// `confirming` tells that the QP is the last one re-linearised at its own
    /// solution (an SQP iteration after a full step), so that the last solve's
    /// end point is likely to prove the bound by itself: a warm-starting backend
    /// may then test it there before any factorisation.
    fn stop_at_value_bound(&mut self, _floor: f64, _confirming: bool) {}
    /// What the backend did since construction (diagnostics); all zero for a
    /// backend that does not count.
    fn counters(&self) -> SolverCounters {
        SolverCounters::default()
    }
}

/// Counters of a [`QpSolver`] since its construction (diagnostics, for replays
/// and telemetry; `docs/structured-qp.md` describes the methods).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SolverCounters {
    /// Solves finished by the active-set start.
    pub active_set_solved: u64,
    /// Factorisations the active-set start spent on solves it handed on to the
    /// interior-point method.
    pub active_set_wasted: u64,
    /// Their wall time, ns: what running the interior-point method alone
    /// would have saved on those solves (an upper bound for a parallel start).
    pub active_set_wasted_ns: u64,
    /// Active-set starts that began from the previous solve's factorisation.
    pub factorisations_reused: u64,
    /// Stalled interior-point solves that the polish finished exactly.
    pub stalls_polished: u64,
    /// Updates that took the in-place path (scaling kept).
    pub in_place_updates: u64,
    /// Iterations whose Riccati factorisation fell back to the generic one.
    pub riccati_fallbacks: u64,
    /// Solves ended with [`QpStatus::NoDescent`] by the warm start's own value
    /// bound, before any factorisation.
    pub bounded_at_start: u64,
    /// Factorisations of the KKT matrix.
    pub factorisations: u64,
    /// Their wall time, ns (two clock reads each, so that a replay shows where a
    /// step's time goes).
    pub factor_ns: u64,
    /// Solves with the factorisation (refinement included).
    pub kkt_solves: u64,
    /// Their wall time, ns.
    pub kkt_solve_ns: u64,
}
