//! The Clarabel backend (the reference).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};

use super::{QpData, QpError, QpOutcome, QpSolver, QpStatus};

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
