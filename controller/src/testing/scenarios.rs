//! The reference scenarios of `scenarios/` by file name, and scenarios written
//! inline in a test.

use std::path::PathBuf;

use common::scenario::{Scenario, ScenarioError};

/// Path of a file under the repository's `scenarios/` (e.g.
/// `"ball_plate_t1.toml"`, `"fixtures/invalid-rank.toml"`).
pub fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("scenarios")
        .join(name)
}

/// Loads and validates the scenario `name` of `scenarios/`.
pub fn try_load(name: &str) -> Result<Scenario, ScenarioError> {
    Scenario::load(scenario_path(name))
}

/// [`try_load`] for tests: panics with the scenario's error.
pub fn load(name: &str) -> Scenario {
    try_load(name).unwrap_or_else(|e| panic!("scenario {name} loads: {e}"))
}

/// Parses a scenario from TOML text without validating it (relative paths
/// resolve against `scenarios/`); panics on a parse error.
pub fn parse_unvalidated(text: &str) -> Scenario {
    Scenario::parse(text, &scenario_path("inline.toml"))
        .unwrap_or_else(|e| panic!("inline scenario parses: {e}"))
}

/// Parses and validates a scenario from TOML text; panics on an error.
pub fn parse(text: &str) -> Scenario {
    let mut s = parse_unvalidated(text);
    s.validate()
        .unwrap_or_else(|e| panic!("inline scenario is valid: {e}"));
    s
}
