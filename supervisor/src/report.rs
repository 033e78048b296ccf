//! The end of a run: the `tmpc-report` command line and the summary lines printed
//! from the `summary.json` it writes.

use std::ffi::OsString;
use std::path::Path;

/// The keys of `summary.json` the supervisor prints, in this order.
pub const SUMMARY_KEYS: [&str; 13] = [
    "steps",
    "sim_time_s",
    "final_error_norm",
    "arrival_time_s",
    "collisions",
    "min_clearance_m",
    "deadline_misses",
    "fallbacks",
    "safe_stops",
    "solve_us",
    "loop_latency_us",
    "ok",
    "reasons",
];

/// `tmpc-report --scenario S --out DIR --process …` (the program itself excluded).
pub fn report_args(scenario: &Path, out: &Path, processes: &[String]) -> Vec<OsString> {
    let mut a: Vec<OsString> = vec![
        "--scenario".into(),
        scenario.into(),
        "--out".into(),
        out.into(),
    ];
    a.extend(processes.iter().map(OsString::from));
    a
}

/// `  key: value` for each of [`SUMMARY_KEYS`] (JSON values; `null` when missing), or
/// nothing when `text` is not a JSON object.
pub fn summary_lines(text: &str) -> Vec<String> {
    let Ok(serde_json::Value::Object(m)) = serde_json::from_str::<serde_json::Value>(text) else {
        return Vec::new();
    };
    SUMMARY_KEYS
        .iter()
        .map(|k| {
            let v = m.get(*k).unwrap_or(&serde_json::Value::Null);
            format!("  {k}: {v}")
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_lines_follow_the_keys() {
        let l = summary_lines(r#"{"steps": 61, "ok": true, "reasons": []}"#);
        assert_eq!(l.len(), SUMMARY_KEYS.len());
        assert_eq!(l[0], "  steps: 61");
        assert_eq!(l[1], "  sim_time_s: null");
        assert_eq!(l[11], "  ok: true");
        assert_eq!(l[12], "  reasons: []");
        assert!(summary_lines("not json").is_empty());
        assert!(summary_lines("[1]").is_empty());
    }

    #[test]
    fn report_args_pass_the_processes() {
        let a = report_args(
            Path::new("/s.toml"),
            Path::new("/o"),
            &["--process".into(), "plant=never_started".into()],
        );
        assert_eq!(a.len(), 6);
        assert_eq!(a[5], "plant=never_started");
    }
}
