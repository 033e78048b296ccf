//! `[controller.escape]`: stall detection, the memory of sensed obstacles and the
//! detour planner that lifts the vehicle out of the avoidance penalty's local minima.
//!
//! Stall detection always runs (it only reads the controller's outcome and is
//! reported in `controller_summary.json`); `enabled` switches on the memory and the
//! detour, which replaces the MPC's set-point by a waypoint while stalled.

use serde::{Deserialize, Serialize};

/// `[controller.escape]`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EscapeConfig {
    /// Plan detours when stalled (memory, planner, waypoints). Default false: the
    /// paper's controller alone, stall detection reported only.
    pub enabled: bool,
    /// Window over which y and y_a must have stopped moving, s. Default 2.
    pub stall_window_s: f64,
    /// Largest distance of any sample of the window from the newest one, for y and
    /// for y_a, that counts as not moving, m. Default 0.05.
    pub stall_motion_m: f64,
    /// Smallest distance ‖y_a − y_t‖ on the avoidance outputs that counts as a
    /// positive offset cost, m. Default 1.
    pub stall_offset_m: f64,
    /// A sensed obstacle whose surface lies within this distance of y or y_a (or a
    /// positive avoidance cost) is in contact with the plan, m. Default 0.5.
    pub stall_contact_m: f64,
    /// Capacity of the memory of sensed obstacles (entries, fixed at start-up).
    /// Default 1024.
    pub memory_size: usize,
    /// A sensed obstacle whose centre lies within this distance of a remembered one
    /// refreshes it instead of taking a new entry, m. Default 0.5.
    pub memory_merge_m: f64,
    /// Entries not seen for this long are forgotten, s. Default 300.
    pub memory_max_age_s: f64,
    /// Clearance the detour keeps from every remembered obstacle's surface and from
    /// the output bounds, m. Default 1.5.
    pub clearance_m: f64,
    /// Edge of the planner's grid cells, m. Default 1.
    pub cell_m: f64,
    /// Wall-clock time the planner may use per control step, ms; a search that needs
    /// more resumes at the next step. Default 1.
    pub planner_budget_ms: f64,
    /// While on a detour, a new plan is started this often, s. Default 1.
    pub replan_s: f64,
    /// The waypoint is this far ahead along the detour of the point nearest to y, m.
    /// Default 3.
    pub lookahead_m: f64,
}

impl Default for EscapeConfig {
    fn default() -> Self {
        EscapeConfig {
            enabled: false,
            stall_window_s: 2.0,
            stall_motion_m: 0.05,
            stall_offset_m: 1.0,
            stall_contact_m: 0.5,
            memory_size: 1024,
            memory_merge_m: 0.5,
            memory_max_age_s: 300.0,
            clearance_m: 1.5,
            cell_m: 1.0,
            planner_budget_ms: 1.0,
            replan_s: 1.0,
            lookahead_m: 3.0,
        }
    }
}

/// The largest memory (entries).
pub const MAX_ESCAPE_MEMORY: usize = 65_536;
/// The largest stall window (samples).
pub const MAX_STALL_WINDOW_SAMPLES: f64 = 100_000.0;
/// The largest planner grid (cells); each cell costs 28 bytes.
pub const MAX_ESCAPE_CELLS: f64 = 1_000_000.0;

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use crate::scenario::Scenario;

    fn scenarios() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
    }

    /// The block scenario with `extra` lines appended to its `[controller.escape]`.
    fn block_with(extra: &str) -> Result<Scenario, String> {
        let path = scenarios().join("uav_block.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let text = text.replace(
            "[controller.escape]\n",
            &format!("[controller.escape]\n{extra}\n"),
        );
        let mut s = Scenario::parse(&text, &path).map_err(|e| e.to_string())?;
        s.validate().map_err(|e| e.to_string())?;
        Ok(s)
    }

    /// Off by default; every bad value is refused naming its key and the value.
    #[test]
    fn escape_keys_default_off_and_errors_name_the_key() {
        let t1 = Scenario::load(scenarios().join("ball_plate_t1.toml")).unwrap();
        assert!(!t1.controller.escape.enabled);
        assert_eq!(t1.controller.escape, super::EscapeConfig::default());
        assert!(block_with("").unwrap().controller.escape.enabled);
        for (line, key, value) in [
            ("stall_window_s = 0.0", "stall_window_s", "0"),
            ("stall_window_s = 0.015", "stall_window_s", "0.015"),
            ("stall_motion_m = -1.0", "stall_motion_m", "-1"),
            ("stall_offset_m = nan", "stall_offset_m", "NaN"),
            ("stall_contact_m = -0.5", "stall_contact_m", "-0.5"),
            ("memory_size = 100000", "memory_size", "100000"),
            ("memory_merge_m = 0.0", "memory_merge_m", "0"),
            ("memory_max_age_s = inf", "memory_max_age_s", "inf"),
            ("clearance_m = -1.0", "clearance_m", "-1"),
            ("cell_m = 0.0", "cell_m", "0"),
            ("planner_budget_ms = 30.0", "planner_budget_ms", "30"),
            ("replan_s = 0.0", "replan_s", "0"),
            ("lookahead_m = -3.0", "lookahead_m", "-3"),
            ("typo = 1", "typo", "typo"),
            ("memory_size = 1.5", "memory_size", "1.5"),
        ] {
            let e = block_with(line).expect_err(line);
            assert!(
                e.contains(&format!("controller.escape.{key}"))
                    || e.contains(&format!("`{key}`"))
                    || e.contains(&format!("{key} =")),
                "{line}: {e}"
            );
            assert!(e.contains(value), "{line}: {e}");
        }
    }
}
