//! Typed scenario files (TOML): the single source of truth for all three processes.
//!
//! A scenario is loaded with [`Scenario::load`], which parses with
//! `deny_unknown_fields`, resolves relative paths against the scenario file's
//! folder and runs [`Scenario::validate`]. Every error names the field and the
//! offending value.
//!
//! # Sections
//! * `[run]` — [`RunConfig`]: duration, mode, seed, output directory.
//! * `[plant]` — [`PlantConfig`]: model, parameters, `x0`, RK4 substeps, noise.
//! * `[controller]` — [`ControllerConfig`]: Ts, N, weights, bounds, target, avoidance.
//! * `[sensor]` (optional) — [`SensorConfig`]: map, range, mode, beams.
//!
//! [`RunSettings`] is what a supervisor reads of a scenario (`controller --check --json`).
//!
//! Units are SI throughout: seconds, metres, radians, newtons, kilograms.
//!
//! Each section's types live in their own submodule (`run`, `plant`, `controller`
//! with `avoidance` and `solver`, `sensor`), the checks in `validate`, the resource
//! limits and estimates in [`limits`]; every type is re-exported here.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod avoidance;
mod controller;
mod escape;
mod estimator;
pub mod limits;
mod plant;
mod run;
mod sensor;
mod settings;
mod solver;
mod validate;

pub use avoidance::{AvoidanceConfig, Epsilon, Region};
pub use controller::{
    ControllerConfig, Discretization, GeneralRows, InvariantSetConfig, LinPoint, SetpointChange,
    Terminal, Weight,
};
pub use escape::{EscapeConfig, MAX_ESCAPE_CELLS, MAX_ESCAPE_MEMORY, MAX_STALL_WINDOW_SAMPLES};
pub use estimator::{EstimatorConfig, EstimatorKind, MAX_DISTURBANCES, detectability_rank};
pub use plant::{
    BallPlateParams, FailsafeKind, LinearParams, ModelKind, NoiseConfig, PlantConfig,
    QuadrotorParams, TimeDomain, WindStep,
};
pub use run::{RestartPolicy, RunConfig, RunMode};
pub use sensor::{BeamPattern, SensorConfig, SensorMode, SensorNoise};
pub use settings::RunSettings;
pub use solver::{QpBackend, SolverConfig};
pub use validate::{matrix_rank, rank_condition};

/// Why a scenario was rejected.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario `{path}`: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key or a wrong type (the message names the key and line).
    #[error("cannot parse scenario `{path}`: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A field has an invalid value.
    #[error("invalid scenario field `{field}` = {value}: {reason}")]
    Invalid {
        /// Dotted key of the field, e.g. `controller.q`.
        field: String,
        /// The offending value, formatted.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
}

impl ScenarioError {
    /// The dotted field name for `Invalid`, `None` otherwise.
    pub fn field(&self) -> Option<&str> {
        match self {
            ScenarioError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// A complete scenario.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Run settings.
    pub run: RunConfig,
    /// The plant.
    pub plant: PlantConfig,
    /// The controller.
    pub controller: ControllerConfig,
    /// The obstacle sensor; absent means no lidar-sim process.
    #[serde(default)]
    pub sensor: Option<SensorConfig>,
    /// Folder of the scenario file (relative paths resolve against it). Not read from TOML.
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The scenario file itself. Not read from TOML.
    #[serde(skip)]
    pub source: PathBuf,
}

impl Scenario {
    /// Reads, parses, resolves and validates a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut s = Self::parse(&text, path)?;
        s.validate()?;
        Ok(s)
    }

    /// Parses TOML text (no validation). `path` is used for messages and to resolve relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Scenario, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        s.source = path.to_path_buf();
        s.base_dir = path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        if s.base_dir.as_os_str().is_empty() {
            s.base_dir = PathBuf::from(".");
        }
        Ok(s)
    }

    /// The scenario's name (file stem).
    pub fn name(&self) -> String {
        self.source
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scenario".into())
    }

    /// Resolves a path relative to the scenario file's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// The output folder (resolved).
    pub fn output_dir(&self) -> PathBuf {
        match &self.run.output_dir {
            Some(p) => self.resolve(p),
            None => self.base_dir.join("..").join("runs").join(self.name()),
        }
    }

    /// The resolved map path, if there is a sensor.
    pub fn map_path(&self) -> Option<PathBuf> {
        self.sensor.as_ref().map(|s| self.resolve(&s.map))
    }

    /// Effective input bounds (controller override, else actuator limits).
    pub fn input_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let (lo, hi) = self.plant.actuator_limits();
        (
            self.controller.u_min.clone().unwrap_or(lo),
            self.controller.u_max.clone().unwrap_or(hi),
        )
    }

    /// Effective state bounds (±inf where unbounded).
    pub fn state_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let (nx, _, _) = self.plant.dims();
        (
            self.controller
                .x_min
                .clone()
                .unwrap_or_else(|| vec![f64::NEG_INFINITY; nx]),
            self.controller
                .x_max
                .clone()
                .unwrap_or_else(|| vec![f64::INFINITY; nx]),
        )
    }
}
