//! Integration tests of the plant simulator: one test binary, one module per
//! topic (`cargo test --release -p plant-sim --test integration`).

mod process;
mod sim;
mod support;
