//! A structure-exploiting interior-point QP backend for the multistage MPC QP.
//!
//! The same QP as [`crate::qp`]: min ½zᵀPz + qᵀz s.t. A_E z = b_E (the first
//! `n_eq` rows of A) and A_I z + s = b_I, s ≥ 0 (the remaining rows).
//!
//! * **Method**: a Mehrotra predictor–corrector primal–dual interior-point
//!   method on the Ruiz-equilibrated data (`ipm`, `equilibration`), whose
//!   reduced KKT system is factorised by a Riccati recursion over the stage
//!   blocks (`riccati`) or, as its fallback, by a block-tridiagonal-arrow
//!   LDLᵀ (`block_ldl`), both on a structure *detected* from the layout and
//!   the patterns of P and A (`structure`, `kkt_map`).
//! * **Warm solves** start from the last solve's end point (`start`) and
//!   first solve on its active set (`active_set`), which consecutive
//!   closed-loop QPs tend to share: held as equalities, solved exactly by a
//!   multiplier iteration on the same factorisation, accepted only by the
//!   interior-point method's own convergence test.
//! * **Updates** keep the equilibration while it still fits and rescale only
//!   the entries that moved (`update`).
//! * **Allocation**: every buffer is allocated in [`StructuredQp::new`];
//!   `update` and `solve` do not allocate.
//!
//! The method, its safeguards and the reasons for its rules are described in
//! `docs/structured-qp.md`.

use std::time::Instant;

use crate::qp::{QpData, QpError, QpOutcome, QpSolver, SolverCounters};

mod active_set;
mod block_ldl;
mod build;
mod data;
mod dense;
mod equilibration;
mod ipm;
mod iterate;
mod kkt;
mod kkt_map;
mod newton;
mod options;
mod pace;
mod pairs;
mod residuals;
mod riccati;
mod start;
mod stats;
mod structure;
mod update;

#[cfg(test)]
mod tests;

#[doc(hidden)]
pub use options::Formulation;
pub use options::StructuredOptions;
pub use stats::Stats;

use active_set::ActiveSet;
use data::{Given, ScaledData};
use equilibration::Scaling;
use iterate::Point;
use kkt::{Kkt, KktAssembly};
use newton::{Direction, Work};
use pace::Pace;
use residuals::Products;
use update::UpdateMap;

/// The structured interior-point backend (see the module docs).
#[derive(Debug, Clone)]
pub struct StructuredQp {
    opt: StructuredOptions,
    /// Variables, equality rows and inequality rows.
    n: usize,
    me: usize,
    mi: usize,
    /// The problem data as given.
    given: Given,
    /// The Ruiz equilibration.
    scale: Scaling,
    /// The scaled data the iteration works on.
    data: ScaledData,
    /// The in-place update's map.
    upd: UpdateMap,
    /// How the reduced KKT matrix is assembled.
    asm: KktAssembly,
    /// The factorisation and its KKT-ordered vectors.
    kkt: Kkt,
    /// The current iterate and the best one of the solve (scaled).
    it: Point,
    best: Point,
    /// The end point of the last solve, unscaled (warm start), and whether it
    /// holds one.
    warm: Point,
    has_point: bool,
    /// The last solve ended at its deadline: its point is an interior iterate,
    /// not an optimum, so the next warm solve continues the interior-point
    /// method from it instead of guessing an active set from it.
    cut_last: bool,
    /// The returned solution, unscaled.
    sol: Vec<f64>,
    /// The residual vectors and products of the current point.
    res: Products,
    /// The Newton direction.
    dir: Direction,
    /// The barrier weights, right-hand sides and scratch.
    work: Work,
    /// The active-set start's state.
    aset: ActiveSet,
    /// What the caller asked of the next solve.
    req: Requests,
    /// The iteration clocks of the interior-point loop and of the active-set
    /// loop (start and polish), across solves.
    ipm_pace: Pace,
    as_pace: Pace,
    /// What the backend did since construction (diagnostics).
    pub stats: Stats,
}

impl StructuredQp {
    /// Whether the detected structure takes the Riccati recursion (else the
    /// generic block LDLᵀ factorises every iteration).
    pub fn riccati_plan(&self) -> bool {
        self.kkt.ldl.ric.is_some()
    }
}

/// What the caller asked of the next solve.
#[derive(Debug, Clone, Copy, Default)]
struct Requests {
    /// Warm start the next solve (set by [`QpSolver::warm_start_next`]).
    warm_next: bool,
    /// Floor of [`QpSolver::stop_at_value_bound`] for the next solve.
    value_floor: Option<f64>,
    /// The next solve's value floor may be tested at the last point first
    /// ([`QpSolver::stop_at_value_bound`]'s `confirming`).
    floor_at_start: bool,
}

impl QpSolver for StructuredQp {
    fn name(&self) -> &'static str {
        "structured"
    }

    fn update(&mut self, data: &QpData) -> Result<(), QpError> {
        self.update_data(data)
    }

    fn solve(&mut self, deadline: Option<Instant>) -> QpOutcome {
        self.solve_qp(deadline)
    }

    fn solution(&self) -> &[f64] {
        &self.sol
    }

    fn warm_start_next(&mut self, enable: bool) {
        self.req.warm_next = enable;
    }

    fn counters(&self) -> SolverCounters {
        SolverCounters {
            active_set_solved: self.stats.as_solved,
            active_set_wasted: self.stats.as_wasted,
            active_set_wasted_ns: self.stats.as_wasted_ns,
            factorisations_reused: self.stats.as_reused,
            stalls_polished: self.stats.polish_solved,
            in_place_updates: self.stats.in_place_updates,
            riccati_fallbacks: self.stats.riccati_fallbacks,
            bounded_at_start: self.stats.warm_bounds,
            factorisations: self.stats.factorisations,
            factor_ns: self.stats.factor_ns,
            kkt_solves: self.stats.kkt_solves,
            kkt_solve_ns: self.stats.kkt_solve_ns,
        }
    }

    fn stop_at_value_bound(&mut self, floor: f64, confirming: bool) {
        self.req.value_floor = Some(floor);
        self.req.floor_at_start = confirming;
    }
}
