//! The structured backend's diagnostic counters.

/// What the structured backend did since its construction (diagnostics, for
/// tests, replays and telemetry; [`crate::qp::SolverCounters`] reports most of
/// them through the trait).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Rows re-equilibrated alone by in-place updates.
    pub rows_rescaled: u64,
    /// Updates that took the in-place path (scaling kept).
    pub in_place_updates: u64,
    /// Iterative-refinement steps taken in the last solve.
    pub ir_steps: u32,
    /// Solves that the active-set start finished.
    pub as_solved: u64,
    /// Factorisations the active-set start spent on solves it handed to the
    /// interior-point method.
    pub as_wasted: u64,
    /// Their wall time (the whole failed start), ns.
    pub as_wasted_ns: u64,
    /// Active-set starts that began from the factorisation of the previous
    /// solve instead of a new one.
    pub as_reused: u64,
    /// Solves that the last point's value bound ended before any factorisation.
    pub warm_bounds: u64,
    /// Stalled interior-point solves that the polish finished exactly.
    pub polish_solved: u64,
    /// Factorisations all polishes spent.
    pub polish_facts: u64,
    /// Factorisations that fell back from the Riccati to the generic path.
    pub riccati_fallbacks: u64,
    /// Assemblies and factorisations of the KKT matrix (either path, whole or partial).
    pub factorisations: u64,
    /// Their wall time, ns.
    pub factor_ns: u64,
    /// Solves with the factorisation (refinement included).
    pub kkt_solves: u64,
    /// Their wall time, ns.
    pub kkt_solve_ns: u64,
}
