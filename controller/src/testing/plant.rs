//! The nonlinear plant model, integrated by classic RK4 between the samples.
//!
//! The model comes from the plant simulator's crate; this file is the only one
//! of the tests, examples and benches that names its path.

use common::scenario::Scenario;
pub use models::{Model, ModelError, build_model};

/// One RK4 step of ẋ = f(x, u) over `h`, in place.
pub fn rk4(m: &dyn Model, x: &mut [f64], u: &[f64], h: f64) {
    let n = x.len();
    let mut k1 = vec![0.0; n];
    let mut k2 = vec![0.0; n];
    let mut k3 = vec![0.0; n];
    let mut k4 = vec![0.0; n];
    let mut t = vec![0.0; n];
    m.f(x, u, &mut k1);
    for i in 0..n {
        t[i] = x[i] + 0.5 * h * k1[i];
    }
    m.f(&t, u, &mut k2);
    for i in 0..n {
        t[i] = x[i] + 0.5 * h * k2[i];
    }
    m.f(&t, u, &mut k3);
    for i in 0..n {
        t[i] = x[i] + h * k3[i];
    }
    m.f(&t, u, &mut k4);
    for i in 0..n {
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

/// The scenario's nonlinear plant (not its prediction linearisation), held
/// for one sample period `ts` split into `substeps` RK4 steps.
pub struct Plant {
    model: Box<dyn Model>,
    ts: f64,
    substeps: usize,
}

impl Plant {
    /// The plant of `s` with the controller's sample period and the plant's
    /// substeps.
    pub fn from_scenario(s: &Scenario) -> Result<Plant, ModelError> {
        Ok(Plant {
            model: build_model(&s.plant, false)?,
            ts: s.controller.ts,
            substeps: s.plant.substeps as usize,
        })
    }

    /// The model.
    pub fn model(&self) -> &dyn Model {
        self.model.as_ref()
    }

    /// Holds `u` for one sample period from `x`, calling `each` with the state
    /// after every substep.
    pub fn advance_observed(&self, x: &mut [f64], u: &[f64], mut each: impl FnMut(&[f64])) {
        for _ in 0..self.substeps {
            rk4(self.model.as_ref(), x, u, self.ts / self.substeps as f64);
            each(x);
        }
    }

    /// Holds `u` for one sample period from `x`.
    pub fn advance(&self, x: &mut [f64], u: &[f64]) {
        self.advance_observed(x, u, |_| {});
    }
}
