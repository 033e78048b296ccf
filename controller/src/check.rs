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
/// the plain `--check` text (`OK <file>`, the run mode and Ts, the design report, and
/// the warnings, e.g. records estimated above the warning size).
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
    for w in s.warnings() {
        let _ = writeln!(text, "warning: {w}");
    }
    Ok((s, text))
}

/// The `--check --json` output: the resolved [`RunSettings`] as one JSON line.
pub fn check_json(path: &Path) -> Result<String> {
    let (s, text) = check(path)?;
    Ok(serde_json::to_string(&RunSettings::new(&s, text))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::scenario::RestartPolicy;

    fn scenario(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(name)
    }

    #[test]
    fn json_settings_round_trip_and_match_the_plain_check() {
        let path = scenario("ball_plate_t1.toml");
        let json = check_json(&path).expect("check");
        assert!(!json.contains('\n'), "one line: {json}");
        let s: RunSettings = serde_json::from_str(&json).expect("settings");
        assert_eq!(s.name, "ball_plate_t1");
        assert_eq!(s.mode, RunMode::Lockstep);
        assert!(!s.has_sensor && s.plant_command.is_none());
        assert_eq!((s.restart, s.max_restarts), (RestartPolicy::Never, 3));
        assert_eq!((s.duration_s, s.ts), (15.0, 0.25));
        assert_eq!(s.check, check(&path).expect("check").1);
        assert!(s.check.starts_with("OK "));
        let v: serde_json::Value = serde_json::from_str(&json).expect("json");
        assert_eq!(v["mode"], "lockstep");
        assert_eq!(v["plant_command"], serde_json::Value::Null);
    }

    #[test]
    fn indented_keys_are_read_like_any_other() {
        let text = std::fs::read_to_string(scenario("ball_plate_t1.toml")).expect("read");
        let text = text
            .replace(
                "[plant]\n",
                "[plant]\n    command = [\"python3\", \"plant.py\"]\n",
            )
            .replace(
                "seed = 1\n",
                "seed = 1\n  restart = \"on_failure\"\n\tmax_restarts = 5\n",
            );
        let dir = std::env::temp_dir().join(format!("tmpc-check-json-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("indented.toml");
        std::fs::write(&path, text).expect("write");
        let s: RunSettings =
            serde_json::from_str(&check_json(&path).expect("check")).expect("json");
        assert_eq!(
            s.plant_command.as_deref(),
            Some(&["python3".to_string(), "plant.py".to_string()][..])
        );
        assert_eq!((s.restart, s.max_restarts), (RestartPolicy::OnFailure, 5));
        assert_eq!(s.base_dir, dir);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
