//! The repository's reference scenarios by name, for this binary's tests.

use std::path::PathBuf;

use common::Scenario;

/// Path of a file under the repository's `scenarios/`.
pub fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("scenarios")
        .join(name)
}

/// Loads and validates the scenario `name` of `scenarios/`.
pub fn load(name: &str) -> Scenario {
    Scenario::load(scenario_path(name)).unwrap_or_else(|e| panic!("scenario {name} loads: {e}"))
}
