//! The filter's offline design: the disturbance model B_d, C_d (per built-in model
//! or from the scenario), its discretisation, the detectability check, the
//! steady-state Kalman gain from a DARE and the map from d̂ to the disturbed
//! equilibrium.

use common::scenario::{EstimatorConfig, ModelKind, Scenario, TimeDomain};
use nalgebra::DMatrix;

use crate::design::{Design, DesignError, discretize, solve_dare};

/// The offline part of the filter, in deviation coordinates about (x_eq, u_eq).
#[derive(Debug, Clone)]
pub struct FilterDesign {
    /// Number of disturbance channels.
    pub nd: usize,
    /// Discrete B_d (nx × n_d).
    pub bd: DMatrix<f64>,
    /// C_d (nx × n_d).
    pub cd: DMatrix<f64>,
    /// Steady-state Kalman gain L ((nx + n_d) × nx): ẑ = ẑ⁻ + L (x_m − [I C_d] ẑ⁻).
    pub gain: DMatrix<f64>,
    /// [x_s; u_s] = S d̂ ((nx + nu) × n_d), the minimum-norm solution of
    /// (A − I) x_s + B u_s = −B_d d̂.
    pub shift: DMatrix<f64>,
    /// Relative residual of the filter DARE.
    pub dare_residual: f64,
}

/// The continuous-time B_d of a built-in model (or the scenario's `bd`).
fn continuous_bd(s: &Scenario, nx: usize) -> Result<DMatrix<f64>, DesignError> {
    let e = &s.controller.estimator;
    if let Some(bd) = &e.bd {
        let nd = bd.first().map_or(0, Vec::len);
        return Ok(DMatrix::from_fn(nx, nd, |i, j| bd[i][j]));
    }
    match s.plant.model {
        ModelKind::Quadrotor => {
            // forces (N) on the world-frame accelerations, a torque (N·m) on ψ̈
            let q = &s.plant.quadrotor;
            let mut m = DMatrix::zeros(nx, 4);
            for a in 0..3 {
                m[(6 + a, a)] = 1.0 / q.m;
            }
            m[(11, 3)] = 1.0 / q.izz;
            Ok(m)
        }
        ModelKind::BallPlate => {
            // accelerations (m/s²) on p̈1, p̈2
            let mut m = DMatrix::zeros(nx, 2);
            m[(4, 0)] = 1.0;
            m[(5, 1)] = 1.0;
            Ok(m)
        }
        ModelKind::Linear => Err(DesignError::Invalid(
            "controller.estimator.bd is required for a linear plant".into(),
        )),
    }
}

fn diag_sq(v: &[f64], n: usize) -> DMatrix<f64> {
    let v = EstimatorConfig::expand(v, n);
    DMatrix::from_fn(n, n, |i, j| if i == j { v[i] * v[i] } else { 0.0 })
}

impl FilterDesign {
    /// Designs the filter for `design` (the controller's prediction model).
    pub fn new(s: &Scenario, design: &Design) -> Result<FilterDesign, DesignError> {
        let (nx, nu) = (design.nx, design.nu);
        let e = &s.controller.estimator;
        let bd_c = continuous_bd(s, nx)?;
        let nd = bd_c.ncols();
        let model = models::build_model(&s.plant, true)
            .map_err(|err| DesignError::Model(err.to_string()))?;
        let bd = if model.time_domain() == TimeDomain::Discrete {
            bd_c
        } else {
            let mut av = vec![0.0; nx * nx];
            let mut bv = vec![0.0; nx * nu];
            model.jacobians(
                design.x_eq.as_slice(),
                design.u_eq.as_slice(),
                &mut av,
                &mut bv,
            );
            let ac = DMatrix::from_row_slice(nx, nx, &av);
            discretize(&ac, &bd_c, design.ts, design.discretization).1
        };
        let cd = match &e.cd {
            Some(c) => DMatrix::from_fn(nx, nd, |i, j| c[i][j]),
            None => DMatrix::zeros(nx, nd),
        };
        let eye = DMatrix::<f64>::identity(nx, nx);
        let mut det = DMatrix::zeros(2 * nx, nx + nd);
        det.view_mut((0, 0), (nx, nx))
            .copy_from(&(&design.a - &eye));
        det.view_mut((0, nx), (nx, nd)).copy_from(&bd);
        det.view_mut((nx, 0), (nx, nx)).copy_from(&eye);
        det.view_mut((nx, nx), (nx, nd)).copy_from(&cd);
        let rank = common::scenario::matrix_rank(&det);
        if rank != nx + nd {
            return Err(DesignError::Invalid(format!(
                "controller.estimator.bd: the disturbance is not detectable, rank [A−I, B_d; I, C_d] = {rank}, needs nx + n_d = {}",
                nx + nd
            )));
        }
        let nz = nx + nd;
        let mut a_aug = DMatrix::<f64>::identity(nz, nz);
        a_aug.view_mut((0, 0), (nx, nx)).copy_from(&design.a);
        a_aug.view_mut((0, nx), (nx, nd)).copy_from(&bd);
        let mut c_aug = DMatrix::zeros(nx, nz);
        c_aug.view_mut((0, 0), (nx, nx)).copy_from(&eye);
        c_aug.view_mut((0, nx), (nx, nd)).copy_from(&cd);
        let mut q_w = DMatrix::zeros(nz, nz);
        q_w.view_mut((0, 0), (nx, nx))
            .copy_from(&diag_sq(&e.process_std, nx));
        q_w.view_mut((nx, nx), (nd, nd))
            .copy_from(&diag_sq(&e.disturbance_std_for(s.plant.model), nd));
        let r_v = diag_sq(&e.measurement_std, nx);
        // The filter DARE is the LQR one of the dual pair (Aᵀ, Cᵀ).
        let (p, _, dare_residual) = solve_dare(&a_aug.transpose(), &c_aug.transpose(), &q_w, &r_v)
            .map_err(|err| DesignError::Invalid(format!("controller.estimator: {err}")))?;
        let s_mat = &c_aug * &p * c_aug.transpose() + &r_v;
        let gain = s_mat
            .cholesky()
            .ok_or_else(|| {
                DesignError::Invalid(
                    "controller.estimator: C P Cᵀ + R is not positive definite".into(),
                )
            })?
            .solve(&(&c_aug * &p))
            .transpose();
        let mut m = DMatrix::zeros(nx, nx + nu);
        m.view_mut((0, 0), (nx, nx)).copy_from(&(&design.a - &eye));
        m.view_mut((0, nx), (nx, nu)).copy_from(&design.b);
        let pinv = m
            .clone()
            .pseudo_inverse(1e-12)
            .map_err(|err| DesignError::Invalid(format!("controller.estimator: {err}")))?;
        let shift = -(pinv * &bd);
        let resid = (&m * &shift + &bd).norm() / bd.norm().max(1e-300);
        if resid.is_nan() || resid >= 1e-8 {
            return Err(DesignError::Invalid(format!(
                "controller.estimator.bd: some disturbances admit no steady state ((A−I) x + B u = −B_d d unsolvable, relative residual {resid:.2e})"
            )));
        }
        if !gain.iter().chain(shift.iter()).all(|v| v.is_finite()) {
            return Err(DesignError::Invalid(
                "controller.estimator: the filter gain is not finite".into(),
            ));
        }
        Ok(FilterDesign {
            nd,
            bd,
            cd,
            gain,
            shift,
            dare_residual,
        })
    }
}
