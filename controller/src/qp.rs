//! The sparse QP behind a small trait, and its Clarabel backend.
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

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};

/// Variable layout of the MPC QP.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Horizon N.
    pub horizon: usize,
    /// State dimension.
    pub nx: usize,
    /// Input dimension.
    pub nu: usize,
    /// Dimension of θ.
    pub ntheta: usize,
    /// Avoidance slack variables per output point.
    pub n_av: usize,
    /// State-bound slacks per stage (0 or 1).
    pub n_sb: usize,
    /// General-row slacks per stage k < N (0 or 1).
    pub n_g: usize,
    /// Terminal slacks (stage N).
    pub n_term: usize,
    /// Offset of x_k, k = 0..=N.
    pub stage_off: Vec<usize>,
    /// Offset of θ.
    pub theta_off: usize,
    /// Offset of the avoidance slacks of y_a.
    pub ya_off: usize,
    /// Total number of variables.
    pub nvar: usize,
}

impl Layout {
    /// Builds the layout.
    pub fn new(
        horizon: usize,
        nx: usize,
        nu: usize,
        ntheta: usize,
        n_av: usize,
        n_sb: usize,
        n_g: usize,
        n_term: usize,
    ) -> Layout {
        let mut stage_off = Vec::with_capacity(horizon + 1);
        let mut off = 0;
        for _ in 0..horizon {
            stage_off.push(off);
            off += nx + nu + n_av + n_sb + n_g;
        }
        stage_off.push(off);
        off += nx + n_av + n_sb + n_term;
        let theta_off = off;
        off += ntheta;
        let ya_off = off;
        off += n_av;
        Layout {
            horizon,
            nx,
            nu,
            ntheta,
            n_av,
            n_sb,
            n_g,
            n_term,
            stage_off,
            theta_off,
            ya_off,
            nvar: off,
        }
    }
    /// Index of x_k\[0\].
    pub fn x(&self, k: usize) -> usize {
        self.stage_off[k]
    }
    /// Index of u_k\[0\] (k < N).
    pub fn u(&self, k: usize) -> usize {
        self.stage_off[k] + self.nx
    }
    /// Index of the first avoidance slack of output point k (k ≤ N), or of y_a for k = N + 1.
    pub fn av(&self, k: usize) -> usize {
        if k > self.horizon {
            self.ya_off
        } else if k == self.horizon {
            self.stage_off[k] + self.nx
        } else {
            self.stage_off[k] + self.nx + self.nu
        }
    }
    /// Index of the state-bound slack of stage k (if `n_sb == 1`).
    pub fn sb(&self, k: usize) -> usize {
        self.av(k) + self.n_av
    }
    /// Index of the general-row slack of stage k < N (if `n_g == 1`).
    pub fn g(&self, k: usize) -> usize {
        self.sb(k) + self.n_sb
    }
    /// Index of the first terminal slack.
    pub fn term(&self) -> usize {
        self.sb(self.horizon) + self.n_sb
    }
}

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

/// Triplet list that remembers where every entry lands in the CSC value array.
#[derive(Debug, Default, Clone)]
pub struct Triplets {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl Triplets {
    /// Adds an entry and returns its handle (duplicates are summed).
    pub fn push(&mut self, r: usize, c: usize, v: f64) -> usize {
        self.rows.push(r);
        self.cols.push(c);
        self.vals.push(v);
        self.rows.len() - 1
    }
    /// Number of entries pushed.
    pub fn len(&self) -> usize {
        self.rows.len()
    }
    /// Whether no entry was pushed.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
    /// Builds the m×n CSC matrix (explicit zeros kept) and the map handle → nz index.
    pub fn to_csc(&self, m: usize, n: usize) -> (CscMatrix<f64>, Vec<usize>) {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by_key(|&t| (self.cols[t], self.rows[t]));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(self.len());
        let mut nzval: Vec<f64> = Vec::with_capacity(self.len());
        let mut pos = vec![0usize; self.len()];
        let mut last: Option<(usize, usize)> = None;
        for &t in &order {
            let key = (self.cols[t], self.rows[t]);
            if last == Some(key) {
                let k = nzval.len() - 1;
                nzval[k] += self.vals[t];
                pos[t] = k;
                continue;
            }
            last = Some(key);
            rowval.push(self.rows[t]);
            nzval.push(self.vals[t]);
            pos[t] = nzval.len() - 1;
            colptr[self.cols[t] + 1] += 1;
        }
        for j in 0..n {
            colptr[j + 1] += colptr[j];
        }
        (CscMatrix::new(m, n, colptr, rowval, nzval), pos)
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
    /// [`crate::qp_structured`]). The iterate itself is not a solution.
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
/// and telemetry; see the structured backend's module docs for the methods).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SolverCounters {
    /// Solves finished by the active-set start.
    pub active_set_solved: u64,
    /// Factorisations the active-set start spent on solves it handed on to the
    /// interior-point method.
    pub active_set_wasted: u64,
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
}

/// Settings of the Clarabel backend.
#[derive(Debug, Clone, Copy)]
pub struct ClarabelOptions {
    /// Gap and feasibility tolerance.
    pub tol: f64,
    /// Maximum interior-point iterations.
    pub max_iter: u32,
}

/// Clarabel 0.11 backend: persistent solver, in-place updates, deadline by
/// termination callback (`time_limit` would count the one-off setup time).
pub struct ClarabelQp {
    solver: DefaultSolver<f64>,
    base: Instant,
    deadline_ns: Arc<AtomicU64>,
}

impl ClarabelQp {
    /// Settings used: tolerance `tol`, iterative refinement off, equilibration on,
    /// presolve off (so data updates are allowed), QDLDL, quiet.
    pub fn settings(opt: ClarabelOptions) -> DefaultSettings<f64> {
        DefaultSettings {
            max_iter: opt.max_iter,
            verbose: false,
            tol_gap_abs: opt.tol,
            tol_gap_rel: opt.tol,
            tol_feas: opt.tol,
            iterative_refinement_enable: false,
            presolve_enable: false,
            equilibrate_enable: true,
            input_sparse_dropzeros: false,
            direct_solve_method: "qdldl".to_string(),
            max_threads: 1,
            ..DefaultSettings::default()
        }
    }

    /// Sets up the solver (equilibration, KKT assembly, symbolic factorisation).
    pub fn new(data: &QpData, opt: ClarabelOptions) -> Result<ClarabelQp, QpError> {
        let cones: Vec<SupportedConeT<f64>> = vec![
            ZeroConeT(data.n_eq),
            NonnegativeConeT(data.b.len() - data.n_eq),
        ];
        let mut solver = DefaultSolver::new(
            &data.p,
            &data.q,
            &data.a,
            &data.b,
            &cones,
            Self::settings(opt),
        )
        .map_err(|e| QpError(e.to_string()))?;
        if !solver.is_data_update_allowed() {
            return Err(QpError("Clarabel does not allow data updates".into()));
        }
        let base = Instant::now();
        let deadline_ns = Arc::new(AtomicU64::new(u64::MAX));
        let dl = deadline_ns.clone();
        solver.set_termination_callback(move |_info| {
            let d = dl.load(Ordering::Relaxed);
            d != u64::MAX && (base.elapsed().as_nanos() as u64) >= d
        });
        Ok(ClarabelQp {
            solver,
            base,
            deadline_ns,
        })
    }
}

impl QpSolver for ClarabelQp {
    fn name(&self) -> &'static str {
        "clarabel"
    }
    fn update(&mut self, data: &QpData) -> Result<(), QpError> {
        self.solver
            .update_q(&data.q)
            .map_err(|e| QpError(e.to_string()))?;
        self.solver
            .update_A(&data.a.nzval)
            .map_err(|e| QpError(e.to_string()))?;
        self.solver
            .update_b(&data.b)
            .map_err(|e| QpError(e.to_string()))?;
        Ok(())
    }
    fn solve(&mut self, deadline: Option<Instant>) -> QpOutcome {
        let d = match deadline {
            Some(t) => t.saturating_duration_since(self.base).as_nanos() as u64,
            None => u64::MAX,
        };
        self.deadline_ns.store(d, Ordering::Relaxed);
        self.solver.solve();
        let sol = &self.solver.solution;
        let status = match sol.status {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::MaxIterations | SolverStatus::InsufficientProgress => {
                QpStatus::MaxIterations
            }
            SolverStatus::CallbackTerminated | SolverStatus::MaxTime => QpStatus::Deadline,
            SolverStatus::PrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::AlmostDualInfeasible => QpStatus::Infeasible,
            _ => QpStatus::Failed,
        };
        QpOutcome {
            status,
            iterations: sol.iterations,
        }
    }
    fn solution(&self) -> &[f64] {
        &self.solver.solution.x
    }
}
