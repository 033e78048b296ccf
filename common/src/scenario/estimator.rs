//! `[controller.estimator]`: the optional disturbance estimator of offset-free
//! tracking, a steady-state Kalman filter on the prediction model augmented with a
//! constant disturbance d:
//!
//! ```text
//! x⁺ = A x + B u + B_d d,   d⁺ = d,   x_m = x + C_d d   (x_m: the measured state)
//! ```
//!
//! Off by default (`kind = "none"`: the measured state is used as is).

use serde::{Deserialize, Serialize};

use super::validate::{Res, invalid};
use super::{ModelKind, PlantConfig, Terminal, TimeDomain};

/// Which estimator the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// The measured state is used as is (default).
    #[default]
    None,
    /// Steady-state Kalman filter on the disturbance-augmented model.
    Kalman,
}

/// Most disturbance channels `bd` may have.
pub const MAX_DISTURBANCES: usize = 16;

/// `[controller.estimator]`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// `none` (default) or `kalman`.
    pub kind: EstimatorKind,
    /// Std-dev of the process noise on x per sample, state units (one value or nx). Default 1e-3.
    pub process_std: Vec<f64>,
    /// Std-dev of the random walk of d per sample, units of d (one value or n_d). Default
    /// 1e-2, except for the quadrotor's yaw torque, 1e-4 N·m (its rotor drag couple is
    /// weak: 1e-2 N·m takes 0.5 N of differential thrust).
    pub disturbance_std: Option<Vec<f64>>,
    /// Std-dev of the noise on the measured state, state units (one value or nx). Default 1e-3.
    pub measurement_std: Vec<f64>,
    /// B_d (nx × n_d, rows): how d enters ẋ (continuous models) or x⁺ (discrete ones).
    /// Default per model: quadrotor, forces on (ẍ, ÿ, z̈) in N and a yaw torque in N·m;
    /// ball-on-plate, accelerations on (p̈1, p̈2) in m/s²; linear plants: required.
    pub bd: Option<Vec<Vec<f64>>>,
    /// C_d (nx × n_d, rows): how d biases the measured state. Default zero.
    pub cd: Option<Vec<Vec<f64>>>,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            kind: EstimatorKind::None,
            process_std: vec![1e-3],
            disturbance_std: None,
            measurement_std: vec![1e-3],
            bd: None,
            cd: None,
        }
    }
}

impl EstimatorConfig {
    /// Whether the Kalman filter is on.
    pub fn is_on(&self) -> bool {
        self.kind == EstimatorKind::Kalman
    }

    /// Number of disturbance channels n_d for a plant of this model.
    pub fn n_d(&self, model: ModelKind) -> usize {
        match (&self.bd, model) {
            (Some(bd), _) => bd.first().map_or(0, Vec::len),
            (None, ModelKind::Quadrotor) => 4,
            (None, ModelKind::BallPlate) => 2,
            (None, ModelKind::Linear) => 0,
        }
    }

    /// The disturbance std-devs in force (n_d entries, or one for all).
    pub fn disturbance_std_for(&self, model: ModelKind) -> Vec<f64> {
        match (&self.disturbance_std, model) {
            (Some(v), _) => v.clone(),
            (None, ModelKind::Quadrotor) if self.bd.is_none() => vec![1e-2, 1e-2, 1e-2, 1e-4],
            (None, _) => vec![1e-2],
        }
    }

    /// `v` expanded to n entries (one value = all).
    pub fn expand(v: &[f64], n: usize) -> Vec<f64> {
        if v.len() == 1 {
            vec![v[0]; n]
        } else {
            v.to_vec()
        }
    }

    /// Checks the keys against the plant (dimensions, finiteness, signs) and, for a
    /// linear plant, the detectability condition rank [A−I, B_d; I, C_d] = nx + n_d
    /// (A instead of A − I in continuous time). Built-in models with a user `bd` are
    /// checked by the controller's design, on the linearised model.
    pub(super) fn validate(&self, plant: &PlantConfig, terminal: Terminal, nx: usize) -> Res {
        if !self.is_on() {
            return Ok(());
        }
        if terminal == Terminal::InvariantSet {
            return Err(invalid(
                "controller.estimator.kind",
                "kalman",
                "needs controller.terminal = \"equality\" (the invariant set is computed about the undisturbed equilibrium)",
            ));
        }
        let nd = self.n_d(plant.model);
        if nd == 0 || nd > MAX_DISTURBANCES {
            return Err(invalid(
                "controller.estimator.bd",
                &self.bd,
                format!(
                    "needs 1..={MAX_DISTURBANCES} columns (required for a linear plant), got {nd}"
                ),
            ));
        }
        for (f, m) in [
            ("controller.estimator.bd", &self.bd),
            ("controller.estimator.cd", &self.cd),
        ] {
            if let Some(m) = m {
                check_rows(f, m, nx, nd)?;
            }
        }
        for (f, v, n, zero_ok) in [
            (
                "controller.estimator.process_std",
                &self.process_std,
                nx,
                true,
            ),
            (
                "controller.estimator.disturbance_std",
                &self.disturbance_std_for(plant.model),
                nd,
                false,
            ),
            (
                "controller.estimator.measurement_std",
                &self.measurement_std,
                nx,
                false,
            ),
        ] {
            if !(v.len() == 1 || v.len() == n) {
                return Err(invalid(f, v, format!("must have 1 or {n} entries")));
            }
            for (i, x) in v.iter().enumerate() {
                let ok = x.is_finite() && (*x > 0.0 || (zero_ok && *x == 0.0));
                if !ok {
                    let need = if zero_ok { "≥ 0" } else { "> 0" };
                    return Err(invalid(
                        format!("{f}[{i}]"),
                        format!("{x}"),
                        format!("must be finite and {need}"),
                    ));
                }
            }
        }
        if let (Some(l), Some(bd)) = (&plant.linear, &self.bd) {
            let a = nalgebra::DMatrix::from_fn(nx, nx, |i, j| {
                let v = l.a[i][j];
                if l.time == TimeDomain::Discrete && i == j {
                    v - 1.0
                } else {
                    v
                }
            });
            let rank = detectability_rank(&a, bd, self.cd.as_deref());
            if rank != nx + nd {
                return Err(invalid(
                    "controller.estimator.bd",
                    bd,
                    format!(
                        "the disturbance is not detectable: rank [A−I, B_d; I, C_d] = {rank}, needs nx + n_d = {}",
                        nx + nd
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// rank [A−I, B_d; I, C_d] with `a_minus_i` = A − I (or A in continuous time), C_d = 0
/// when absent.
pub fn detectability_rank(
    a_minus_i: &nalgebra::DMatrix<f64>,
    bd: &[Vec<f64>],
    cd: Option<&[Vec<f64>]>,
) -> usize {
    let nx = a_minus_i.nrows();
    let nd = bd.first().map_or(0, Vec::len);
    let mut m = nalgebra::DMatrix::zeros(2 * nx, nx + nd);
    m.view_mut((0, 0), (nx, nx)).copy_from(a_minus_i);
    for i in 0..nx {
        m[(nx + i, i)] = 1.0;
        for j in 0..nd {
            m[(i, nx + j)] = bd[i][j];
            m[(nx + i, nx + j)] = cd.map_or(0.0, |c| c[i][j]);
        }
    }
    super::matrix_rank(&m)
}

fn check_rows(field: &str, m: &[Vec<f64>], rows: usize, cols: usize) -> Res {
    if m.len() != rows || m.iter().any(|r| r.len() != cols) {
        return Err(invalid(
            field,
            m,
            format!("must be {rows}×{cols} (nx rows of n_d entries)"),
        ));
    }
    for (i, r) in m.iter().enumerate() {
        for (j, v) in r.iter().enumerate() {
            if !v.is_finite() {
                return Err(invalid(
                    format!("{field}[{i}][{j}]"),
                    format!("{v}"),
                    "must be finite",
                ));
            }
        }
    }
    Ok(())
}
