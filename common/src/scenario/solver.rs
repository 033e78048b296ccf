//! `[controller.solver]`: the QP backend and the SQP and QP settings.

use serde::{Deserialize, Serialize};

/// QP backend for the SQP iterations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QpBackend {
    /// Clarabel interior point (the reference; no warm start in 0.11).
    Clarabel,
    /// Structure-exploiting interior point (block-tridiagonal-arrow LDLᵀ over
    /// stages, equilibrated, warm-started). The default: warm starts save it
    /// iterations that Clarabel, started cold, must spend.
    #[default]
    Structured,
}

impl QpBackend {
    /// The interior-point iteration cap of this backend when
    /// `controller.solver.qp_max_iter` is absent: 60 for `structured`, 50 for
    /// `clarabel`.
    pub fn default_qp_max_iter(self) -> u32 {
        match self {
            QpBackend::Structured => 60,
            QpBackend::Clarabel => 50,
        }
    }
}

/// `[controller.solver]`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// QP backend. Default `structured`.
    pub qp_backend: QpBackend,
    /// Maximum SQP (convexify-and-solve) iterations per step. Default 3.
    pub max_sqp_iters: u32,
    /// Relative cost decrease below which the SQP loop stops. Default 1e-4.
    pub sqp_tol: f64,
    /// QP tolerance (relative gap and feasibility). Default 1e-8: the exact L1
    /// penalties turn a primal residual r into up to ρ·r (`soft_weight`) of V_N,
    /// so a looser tolerance leaves plans above the optimum near the set point.
    /// It is also the dead zone of those penalties in the controller's V_N: a row
    /// that a plan misses by less than `qp_tol`·(1 + the magnitudes of its terms)
    /// is rounding and not priced.
    pub qp_tol: f64,
    /// Maximum interior-point iterations per QP, ≥ 1. Absent: the backend's
    /// default, [`QpBackend::default_qp_max_iter`] (60 for `structured`, 50 for
    /// `clarabel`); read it with [`SolverConfig::qp_max_iter_for`]. The deadline
    /// bounds every QP's time either way.
    pub qp_max_iter: Option<u32>,
    /// Warm start each QP from the last interior-point solution (previous SQP
    /// iteration or previous step), with re-centred slacks and multipliers.
    /// Used by the `structured` backend (Clarabel 0.11 has no warm start). Default true.
    pub qp_warm_start: bool,
    /// L1 weight ρ of the exact-penalty slacks on the terminal constraint, the state
    /// bounds and the general rows. The soft problem equals the paper's hard one
    /// only while ρ exceeds every multiplier of those constraints (about
    /// 2·κ·‖y_a − y_t‖), so ρ must stay well above them. Default 1e6.
    pub soft_weight: f64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            qp_backend: QpBackend::Structured,
            max_sqp_iters: 3,
            sqp_tol: 1e-4,
            qp_tol: 1e-8,
            qp_max_iter: None,
            qp_warm_start: true,
            soft_weight: 1e6,
        }
    }
}

impl SolverConfig {
    /// The interior-point iteration cap per QP for `backend`: `qp_max_iter` if
    /// given, else the backend's default.
    pub fn qp_max_iter_for(&self, backend: QpBackend) -> u32 {
        self.qp_max_iter
            .unwrap_or_else(|| backend.default_qp_max_iter())
    }
}

#[cfg(test)]
mod tests {
    use super::{QpBackend, SolverConfig};
    use crate::scenario::Scenario;

    /// Absent, the cap is the backend's default; given, it is used as is; 0 is
    /// rejected by validation, naming the field.
    #[test]
    fn qp_max_iter_defaults_per_backend() {
        let mut s = SolverConfig::default();
        assert_eq!(s.qp_max_iter, None);
        assert_eq!(s.qp_max_iter_for(QpBackend::Structured), 60);
        assert_eq!(s.qp_max_iter_for(QpBackend::Clarabel), 50);
        s.qp_max_iter = Some(16);
        assert_eq!(s.qp_max_iter_for(QpBackend::Structured), 16);
        assert_eq!(s.qp_max_iter_for(QpBackend::Clarabel), 16);
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/ball_plate_t1.toml");
        let mut sc = Scenario::load(&path).expect("scenario");
        assert_eq!(sc.controller.solver.qp_max_iter, None);
        sc.controller.solver.qp_max_iter = Some(0);
        let e = sc.validate().expect_err("qp_max_iter = 0 accepted");
        assert_eq!(e.field(), Some("controller.solver.qp_max_iter"));
    }
}
