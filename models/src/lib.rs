//! # models — the plant models
//!
//! Shared by the simulator (`plant-sim`, the truth), the controller (linearisation)
//! and the run report (the output map y = h(x, u)).
//!
//! A model is continuous time, ẋ = f(x, u), y = h(x, u), unless
//! [`Model::time_domain`] says [`TimeDomain::Discrete`] (a user's discrete
//! linear plant, x⁺ = A x + B u at the controller's Ts).
//!
//! Matrices are passed as row-major slices: `a[i * nx + j]` = ∂f_i/∂x_j.
//!
//! * [`ball_plate`] — the paper's ball-on-plate, eq. (27);
//! * [`quadrotor`] — the quadrotor rigid body (Newton–Euler about the geometric centre);
//! * [`linear`] — a user's linear plant from `[plant.linear]`;
//! * [`build_model`] — the model a scenario's `[plant]` configures.

pub mod ball_plate;
pub mod linear;
pub mod quadrotor;

use common::scenario::{ModelKind, PlantConfig, TimeDomain};

pub use ball_plate::BallPlate;
pub use linear::Linear;
pub use quadrotor::Quadrotor;

/// Why a model could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The scenario lacks data the model needs.
    #[error("plant model: {0}")]
    Config(String),
}

/// A plant model: dynamics, output map, their Jacobians and actuator limits.
pub trait Model: Send {
    /// State dimension.
    fn nx(&self) -> usize;
    /// Input dimension.
    fn nu(&self) -> usize;
    /// Output dimension.
    fn ny(&self) -> usize;
    /// Continuous (ẋ = f) or discrete (x⁺ = f) time.
    fn time_domain(&self) -> TimeDomain {
        TimeDomain::Continuous
    }
    /// Evaluates f(x, u) into `dx` (length nx).
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]);
    /// Evaluates y = h(x, u) into `y` (length ny).
    fn output(&self, x: &[f64], u: &[f64], y: &mut [f64]);
    /// Analytic Jacobians of f: `a` (nx·nx) = ∂f/∂x, `b` (nx·nu) = ∂f/∂u, row-major.
    fn jacobians(&self, x: &[f64], u: &[f64], a: &mut [f64], b: &mut [f64]);
    /// Jacobians of h: `c` (ny·nx), `d` (ny·nu), row-major.
    fn output_jacobians(&self, x: &[f64], u: &[f64], c: &mut [f64], d: &mut [f64]);
    /// Actuator limits (u_min, u_max); ±inf where unbounded.
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>);
    /// The default linearisation point (x_eq, u_eq) with f(x_eq, u_eq) = 0 (or x_eq for discrete).
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>);
    /// Length of the constant disturbance vector [`Model::set_disturbance`] accepts (0 = none).
    fn disturbance_dim(&self) -> usize {
        0
    }
    /// Sets a constant external disturbance (the `[plant.noise] wind`), model-specific:
    /// quadrotor — world-frame force at the centre of mass (N, 3 entries);
    /// ball-on-plate — additive on [p̈1 p̈2] (m/s², 2 entries); linear — additive on ẋ (or x⁺), nx entries.
    /// An empty slice clears it. The default accepts only an empty slice.
    fn set_disturbance(&mut self, d: &[f64]) -> Result<(), ModelError> {
        if d.is_empty() {
            Ok(())
        } else {
            Err(ModelError::Config(
                "this model accepts no disturbance".into(),
            ))
        }
    }
}

/// Builds the model configured in `[plant]`.
///
/// `prediction = true` builds the controller's prediction model, which may
/// neglect effects the simulator keeps: the quadrotor's centre-of-mass offset r_G is
/// set to zero (rigid body about its CoM = geometric centre); the simulator
/// (`prediction = false`) keeps r_G with the equations written about the geometric centre.
pub fn build_model(cfg: &PlantConfig, prediction: bool) -> Result<Box<dyn Model>, ModelError> {
    match cfg.model {
        ModelKind::BallPlate => Ok(Box::new(BallPlate::new(cfg.ball_plate))),
        ModelKind::Linear => {
            let l = cfg.linear.as_ref().ok_or_else(|| {
                ModelError::Config("model = \"linear\" needs [plant.linear]".into())
            })?;
            Ok(Box::new(Linear::from_config(l)))
        }
        ModelKind::Quadrotor => Ok(Box::new(if prediction {
            Quadrotor::prediction(cfg.quadrotor)
        } else {
            Quadrotor::new(cfg.quadrotor)
        })),
    }
}
