//! Integration tests of the root package: one test binary, one module per topic
//! (`cargo test --release --test integration`).

mod faults;
mod forged;
mod inject;
mod ipc_bench;
mod plant_trust;
mod python_env;
mod python_plant;
mod records;
mod run_mcap;
mod supervisor;
mod support;
mod system;
mod tools;
