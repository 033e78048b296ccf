//! `controller --check [--json]`: validate a scenario and the controller design.
//!
//! The plain output is for people (its first line, `OK <file>`, is what the supervisor
//! shows); `--json` prints the same check as one [`RunSettings`] object, which is how
//! the supervisor reads a scenario (it never parses the TOML itself).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use common::scenario::{RunMode, RunSettings, Scenario};

/// Loads and validates `path`, designs the controller, and returns the scenario with
/// the plain `--check` text (`OK <file>`, the run mode and Ts, the design report).
pub fn check(path: &Path) -> Result<(Scenario, String)> {
    let s = Scenario::load(path)?;
    let report = crate::control::check_scenario(&s)?;
    let mode = match s.run.mode {
        RunMode::Lockstep => "lockstep",
        RunMode::Realtime => "realtime",
    };
    let mut text = String::new();
    let _ = writeln!(text, "OK {}", path.display());
    let _ = writeln!(text, "run: mode={mode} ts={} s", s.controller.ts);
    let _ = writeln!(text, "{report}");
    Ok((s, text))
}

/// The `--check --json` output: the resolved [`RunSettings`] as one JSON line.
pub fn check_json(path: &Path) -> Result<String> {
    let (s, text) = check(path)?;
    Ok(serde_json::to_string(&RunSettings::new(&s, text))?)
}
