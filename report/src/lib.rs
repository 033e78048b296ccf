//! # report — the run report
//!
//! Turns the records a finished run leaves in its output dir (`trajectory.csv`,
//! `controller.csv`, `plant_summary.json`, the scenario's map) into `summary.json` and
//! pictures. The binary `tmpc-report` is what `scripts/supervise.sh` calls after all
//! processes have exited.
//!
//! * [`records`] — reading the CSV records;
//! * [`safety`] — the true geometry a run is judged against ([`nearest`]: the exact
//!   nearest-distance query it uses for the plate boundary);
//! * [`summary`] — the keys of `summary.json` ([`summary::summarize`]);
//! * [`plots`] — the PNG figures ([`plots::write_plots`]);
//! * [`mcap`] — `run.mcap`, the records for Foxglove ([`mcap::write_run_mcap`]).

pub mod mcap;
pub mod nearest;
pub mod plots;
pub mod records;
pub mod safety;
pub mod summary;
