//! Integration tests of the controller library: one test binary, one module per
//! topic (`cargo test --release -p controller --test integration`). Scenarios,
//! the plant model and the closed loop come from `controller::testing`.

mod ball_plate;
mod design;
mod estimator;
mod invariant;
mod qp;
mod solver_trouble;
mod sqp_certificate;
