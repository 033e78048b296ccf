//! Integration tests of the lidar simulator: one test binary, one module per
//! topic (`cargo test --release -p lidar-sim --test integration`).

mod process;
mod sensor;
mod support;
