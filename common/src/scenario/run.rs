//! `[run]`: duration, mode, seed, output folder, supervision.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Whether the plant waits for each input (deterministic) or runs on a wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// Publish state k, wait for the input answering k, integrate. Deterministic.
    #[default]
    Lockstep,
    /// Advance on a periodic absolute-time timer; apply the newest input.
    Realtime,
}

/// What the supervisor does when a process dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RestartPolicy {
    /// Report and stop the run.
    #[default]
    Never,
    /// Restart the failed process, at most `run.max_restarts` times.
    OnFailure,
}

/// `[run]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Simulated duration, s. Must be > 0.
    pub duration_s: f64,
    /// `lockstep` (default) or `realtime`.
    #[serde(default)]
    pub mode: RunMode,
    /// Seed of every random stream (noise, sensor faults). Default 0.
    #[serde(default)]
    pub seed: u64,
    /// Output folder, relative to the scenario file. Default `../runs/<scenario name>`.
    #[serde(default)]
    pub output_dir: Option<PathBuf>,
    /// Lockstep: how long the plant waits for the answering input before holding the last one, ms. Default 2000.
    #[serde(default = "d_lockstep_timeout")]
    pub lockstep_timeout_ms: f64,
    /// Supervisor restart policy. Default `never`.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// Maximum restarts per process under `on_failure`. Default 3.
    #[serde(default = "d_max_restarts")]
    pub max_restarts: u32,
    /// The run must reach its target: `summary.json` is `ok` only if the output arrived
    /// (‖y − y_t‖ < 0.05 held for 2 s). Default false: a run that does not arrive (an
    /// unreachable target, a run shorter than the transit) is reported with
    /// `arrived: false` among the reasons, and `ok` is not affected.
    #[serde(default)]
    pub expect_arrival: bool,
}

fn d_lockstep_timeout() -> f64 {
    2000.0
}
fn d_max_restarts() -> u32 {
    3
}
