//! # supervisor — `tmpc-supervise`, the run supervisor behind `scripts/supervise.sh`
//!
//! Runs one scenario as its processes: validates it (`controller --check --json`, the
//! only way it reads the scenario), starts the controller, lidar-sim (with a
//! `[sensor]`) and the plant (plant-sim or `plant.command`) in that order with
//! readiness waits, shows a progress line, applies the restart policy, stops the
//! others when the plant is done and writes the report (`tmpc-report`).
//!
//! What it guarantees:
//! * no orphans: every child dies with the supervisor, even when it is SIGKILLed
//!   (parent-death signal), and a stop request (SIGINT, SIGTERM, SIGHUP) is forwarded
//!   as SIGTERM, then SIGKILL after a grace period;
//! * it cannot be silenced: a closed stderr or stdout never stops it (SIGPIPE
//!   ignored, every write best-effort; its messages also go to `supervisor.log`);
//! * no `.ready-*` file is left behind, and an unusable `--out` is refused before
//!   anything starts;
//! * every process is reported with its outcome, `never_started` included, and a
//!   restarted instance's records are kept as `NAME.failedN.EXT`;
//! * every child gets the run's random token in `TMPC_RUN_TOKEN`.
//!
//! Modules: [`plan`] (what is started, how), [`table`] (the process table and the
//! policy), [`report`] (the report's command line, the summary lines) are pure;
//! [`spawn`] (children, signals, bounded waits), [`console`] (best-effort messages)
//! and [`node`] (the run's phases) do the OS work.

pub mod console;
pub mod node;
pub mod plan;
pub mod report;
pub mod spawn;
pub mod table;
