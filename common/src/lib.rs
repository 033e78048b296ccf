//! # common — the contract between the processes
//!
//! This crate holds only what the three processes (`plant-sim`, `lidar-sim`,
//! `controller`) and any foreign plant must agree on:
//!
//! * [`msg`] — `#[repr(C)]` wire messages with explicit `#[type_name]`s;
//! * [`topics`] — service names bound to their payload types, with the paired
//!   event services used for wake-up, under a configurable prefix;
//! * [`scenario`] — the typed, validated scenario file read by every process;
//! * [`map`] — the obstacle map format;
//! * [`token`] — the run token that tells this run's messages from anyone else's.
//!
//! Besides the contract it holds small utilities every process shares:
//!
//! * [`record`] — record files written in whole rows, summaries written atomically;
//! * [`console`] — standard output of the tools, quiet on a closed pipe;
//! * [`stats`] — the one percentile definition (nearest rank) of all summaries;
//! * [`rt`] — realtime settings (CPU affinity, `SCHED_FIFO`, `mlockall`, PM QoS) and
//!   the periodic timerfd of the realtime loops.
//!
//! It never depends on the solver (clarabel) or the geometry engine (parry).

pub mod console;
pub mod map;
pub mod msg;
pub mod record;
pub mod rt;
pub mod scenario;
pub mod stats;
pub mod token;
pub mod topics;

pub use map::Map;
pub use msg::{
    Input, InputStatus, Obstacle, ObstacleKind, ObstacleSet, SetPoint, State, Telemetry,
};
pub use scenario::{Scenario, ScenarioError};
pub use token::{RUN_TOKEN_ENV, RunToken};

#[cfg(test)]
mod tests;
