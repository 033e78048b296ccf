//! The resolved run settings a supervisor needs, as `controller --check --json` prints
//! them: one JSON object, so no tool has to read the TOML file itself.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{RestartPolicy, RunMode, Scenario};

/// What `controller --scenario F --check --json` prints on stdout (one JSON object).
///
/// Every path is resolved against the scenario file's folder; the values are the ones
/// the processes will use (defaults applied).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct RunSettings {
    /// Scenario name (the file stem).
    pub name: String,
    /// The scenario file.
    pub scenario: PathBuf,
    /// Folder of the scenario file: the working directory of a custom plant command.
    pub base_dir: PathBuf,
    /// `lockstep` or `realtime`.
    pub mode: RunMode,
    /// `run.output_dir`, resolved.
    pub output_dir: PathBuf,
    /// The scenario has a `[sensor]`: a lidar-sim process runs.
    pub has_sensor: bool,
    /// `plant.command` (argv of a custom plant process), or null for plant-sim.
    pub plant_command: Option<Vec<String>>,
    /// `run.restart`.
    pub restart: RestartPolicy,
    /// `run.max_restarts`.
    pub max_restarts: u32,
    /// `run.duration_s`, s.
    pub duration_s: f64,
    /// `controller.ts`, s.
    pub ts: f64,
    /// The plain `--check` output (its first line is `OK <scenario>`).
    pub check: String,
}

impl RunSettings {
    /// The settings of a loaded scenario, with the checker's plain output.
    pub fn new(s: &Scenario, check: String) -> RunSettings {
        RunSettings {
            name: s.name(),
            scenario: s.source.clone(),
            base_dir: s.base_dir.clone(),
            mode: s.run.mode,
            output_dir: s.output_dir(),
            has_sensor: s.sensor.is_some(),
            plant_command: s.plant.command.clone(),
            restart: s.run.restart,
            max_restarts: s.run.max_restarts,
            duration_s: s.run.duration_s,
            ts: s.controller.ts,
            check,
        }
    }
}
