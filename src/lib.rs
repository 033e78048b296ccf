//! # tracking-mpc (root package)
//!
//! Hosts the integration tests (`tests/`), the benchmarks (`benches/`) and the
//! run-report tool `tmpc-report`, which turns the records of a run into
//! `summary.json` and pictures:
//!
//! * [`report`] — reading the CSV records and computing the summary keys;
//! * [`plots`] — the PNG figures.

pub mod plots;
pub mod report;
