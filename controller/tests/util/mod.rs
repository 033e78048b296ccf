//! Shared test helpers: scenario loading and an RK4 simulation of the nonlinear plant.
#![allow(dead_code)]

use std::path::PathBuf;

use common::scenario::Scenario;
use models::Model;

/// Path of a scenario file in the repository.
pub fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("scenarios")
        .join(name)
}

/// Loads a scenario from `scenarios/`.
pub fn load(name: &str) -> Scenario {
    Scenario::load(scenario_path(name)).expect("scenario loads")
}

/// Parses a scenario from TOML text.
pub fn parse(text: &str) -> Scenario {
    let mut s = Scenario::parse(text, &scenario_path("inline.toml")).expect("parses");
    s.validate().expect("valid");
    s
}

/// One RK4 step of ẋ = f(x, u) over `h`.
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

/// The plate Y1 ∪ Y2 of the paper's ball-on-plate (no margin): max over ellipses of (1 − yᵀE y).
pub fn plate_level(y: &[f64]) -> (f64, f64) {
    let q1 = 16.0 * y[0] * y[0] + 0.5 * y[1] * y[1];
    let q2 = 5.8551 * y[0] * y[0] + 2.0 * 7.3707 * y[0] * y[1] + 10.6449 * y[1] * y[1];
    (q1, q2)
}
