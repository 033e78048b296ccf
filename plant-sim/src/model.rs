//! Plant models, shared by the simulator (truth) and the controller (linearisation).
//!
//! A model is continuous time, ẋ = f(x, u), y = h(x, u), unless
//! [`Model::time_domain`] says [`TimeDomain::Discrete`] (a user's discrete
//! linear plant, x⁺ = A x + B u at the controller's Ts).
//!
//! Matrices are passed as row-major slices: `a[i * nx + j]` = ∂f_i/∂x_j.

use common::scenario::{BallPlateParams, ModelKind, PlantConfig, TimeDomain};

pub use crate::quadrotor::Quadrotor;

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

/// The paper's ball-on-plate, eq. (27).
///
/// x = [p1 p2 θ1 θ2 ṗ1 ṗ2 θ̇1 θ̇2], u = [a1 a2], y = [p1 p2]:
/// p̈_i = k (p_i θ̇_i² + p_j θ̇_1 θ̇_2 + g sin θ_i), θ̈_i = a_i, with k = m/(m + I_b/r²).
#[derive(Debug, Clone, Copy)]
pub struct BallPlate {
    /// Parameters.
    pub p: BallPlateParams,
    k: f64,
    dist: [f64; 2],
}

impl BallPlate {
    /// Builds the model from its parameters.
    pub fn new(p: BallPlateParams) -> Self {
        BallPlate {
            p,
            k: p.m / (p.m + p.ib / (p.r * p.r)),
            dist: [0.0; 2],
        }
    }

    /// The gain k = m/(m + I_b/r²).
    pub fn gain(&self) -> f64 {
        self.k
    }
}

impl Model for BallPlate {
    fn nx(&self) -> usize {
        8
    }
    fn nu(&self) -> usize {
        2
    }
    fn ny(&self) -> usize {
        2
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        let (p1, p2, t1, t2) = (x[0], x[1], x[2], x[3]);
        let (w1, w2) = (x[6], x[7]);
        dx[0] = x[4];
        dx[1] = x[5];
        dx[2] = w1;
        dx[3] = w2;
        dx[4] = self.k * (p1 * w1 * w1 + p2 * w1 * w2 + self.p.g * t1.sin()) + self.dist[0];
        dx[5] = self.k * (p2 * w2 * w2 + p1 * w1 * w2 + self.p.g * t2.sin()) + self.dist[1];
        dx[6] = u[0];
        dx[7] = u[1];
    }
    fn output(&self, x: &[f64], _u: &[f64], y: &mut [f64]) {
        y[0] = x[0];
        y[1] = x[1];
    }
    fn jacobians(&self, x: &[f64], _u: &[f64], a: &mut [f64], b: &mut [f64]) {
        a.fill(0.0);
        b.fill(0.0);
        let n = 8;
        let (p1, p2, t1, t2) = (x[0], x[1], x[2], x[3]);
        let (w1, w2) = (x[6], x[7]);
        let k = self.k;
        let g = self.p.g;
        a[0 * n + 4] = 1.0;
        a[1 * n + 5] = 1.0;
        a[2 * n + 6] = 1.0;
        a[3 * n + 7] = 1.0;
        // row 4: k (p1 w1² + p2 w1 w2 + g sin t1)
        a[4 * n] = k * w1 * w1;
        a[4 * n + 1] = k * w1 * w2;
        a[4 * n + 2] = k * g * t1.cos();
        a[4 * n + 6] = k * (2.0 * p1 * w1 + p2 * w2);
        a[4 * n + 7] = k * p2 * w1;
        // row 5: k (p2 w2² + p1 w1 w2 + g sin t2)
        a[5 * n] = k * w1 * w2;
        a[5 * n + 1] = k * w2 * w2;
        a[5 * n + 3] = k * g * t2.cos();
        a[5 * n + 6] = k * p1 * w2;
        a[5 * n + 7] = k * (2.0 * p2 * w2 + p1 * w1);
        b[6 * 2] = 1.0;
        b[7 * 2 + 1] = 1.0;
    }
    fn output_jacobians(&self, _x: &[f64], _u: &[f64], c: &mut [f64], d: &mut [f64]) {
        c.fill(0.0);
        d.fill(0.0);
        c[0] = 1.0;
        c[8 + 1] = 1.0;
    }
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![-self.p.a_max; 2], vec![self.p.a_max; 2])
    }
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0; 8], vec![0.0; 2])
    }
    fn disturbance_dim(&self) -> usize {
        2
    }
    fn set_disturbance(&mut self, d: &[f64]) -> Result<(), ModelError> {
        match d.len() {
            0 => self.dist = [0.0; 2],
            2 => self.dist = [d[0], d[1]],
            n => {
                return Err(ModelError::Config(format!(
                    "ball-on-plate disturbance needs 2 entries (m/s² on p̈), got {n}"
                )));
            }
        }
        Ok(())
    }
}

/// A user's linear plant from `[plant.linear]`.
#[derive(Debug, Clone)]
pub struct Linear {
    nx: usize,
    nu: usize,
    ny: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: Vec<f64>,
    time: TimeDomain,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    dist: Vec<f64>,
}

impl Linear {
    /// Builds the model from validated scenario matrices.
    pub fn from_config(l: &common::scenario::LinearParams) -> Self {
        let nx = l.a.len();
        let nu = l.b.first().map_or(0, |r| r.len());
        let ny = l.c.len();
        let flat = |m: &[Vec<f64>]| m.iter().flatten().copied().collect::<Vec<f64>>();
        Linear {
            nx,
            nu,
            ny,
            a: flat(&l.a),
            b: flat(&l.b),
            c: flat(&l.c),
            d: l.d.as_ref().map_or_else(|| vec![0.0; ny * nu], |d| flat(d)),
            time: l.time,
            u_min: l
                .u_min
                .clone()
                .unwrap_or_else(|| vec![f64::NEG_INFINITY; nu]),
            u_max: l.u_max.clone().unwrap_or_else(|| vec![f64::INFINITY; nu]),
            dist: vec![0.0; nx],
        }
    }
}

impl Model for Linear {
    fn nx(&self) -> usize {
        self.nx
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn ny(&self) -> usize {
        self.ny
    }
    fn time_domain(&self) -> TimeDomain {
        self.time
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        for i in 0..self.nx {
            let mut s = 0.0;
            for j in 0..self.nx {
                s += self.a[i * self.nx + j] * x[j];
            }
            for j in 0..self.nu {
                s += self.b[i * self.nu + j] * u[j];
            }
            dx[i] = s + self.dist[i];
        }
    }
    fn output(&self, x: &[f64], u: &[f64], y: &mut [f64]) {
        for i in 0..self.ny {
            let mut s = 0.0;
            for j in 0..self.nx {
                s += self.c[i * self.nx + j] * x[j];
            }
            for j in 0..self.nu {
                s += self.d[i * self.nu + j] * u[j];
            }
            y[i] = s;
        }
    }
    fn jacobians(&self, _x: &[f64], _u: &[f64], a: &mut [f64], b: &mut [f64]) {
        a.copy_from_slice(&self.a);
        b.copy_from_slice(&self.b);
    }
    fn output_jacobians(&self, _x: &[f64], _u: &[f64], c: &mut [f64], d: &mut [f64]) {
        c.copy_from_slice(&self.c);
        d.copy_from_slice(&self.d);
    }
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>) {
        (self.u_min.clone(), self.u_max.clone())
    }
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0; self.nx], vec![0.0; self.nu])
    }
    fn disturbance_dim(&self) -> usize {
        self.nx
    }
    fn set_disturbance(&mut self, d: &[f64]) -> Result<(), ModelError> {
        if d.is_empty() {
            self.dist.fill(0.0);
        } else if d.len() == self.nx {
            self.dist.copy_from_slice(d);
        } else {
            return Err(ModelError::Config(format!(
                "linear-plant disturbance needs nx = {} entries, got {}",
                self.nx,
                d.len()
            )));
        }
        Ok(())
    }
}
