//! `run.mcap` of a supervised run read back twice, with the `mcap` crate (the report
//! library's reader) and with the `mcap` Python package (the tests' venv): every channel
//! is present with its schema, each topic holds one message per CSV row it comes from
//! (counted here from the CSV text, independently of the report), and log times never
//! decrease.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use crate::python_env;
use crate::support::repo;

/// Data rows of a CSV file and the index of each header.
fn csv(path: &Path) -> (BTreeMap<String, usize>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or_else(|| panic!("{}: no header", path.display()));
    let cols = header
        .split(',')
        .enumerate()
        .map(|(i, h)| (h.to_string(), i))
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (cols, rows)
}

/// The message count of every topic, from the run's CSV files.
pub fn expected_counts(out: &Path) -> BTreeMap<String, u64> {
    let (cols, traj) = csv(&out.join("trajectory.csv"));
    let (kind, u0) = (cols["kind"], cols["u0"]);
    let samples = traj.iter().filter(|r| r[kind] == "sample");
    let with_input = samples.clone().filter(|r| !r[u0].is_empty()).count();
    let (_, ctrl) = csv(&out.join("controller.csv"));
    let mut want = BTreeMap::from([
        ("/state".to_string(), traj.len() as u64),
        ("/input".to_string(), with_input as u64),
        ("/tf".to_string(), samples.count() as u64),
        ("/telemetry".to_string(), ctrl.len() as u64),
        ("/scene/setpoints".to_string(), ctrl.len() as u64),
        ("/scene/map".to_string(), 1),
        ("/scene/vehicle".to_string(), 1),
        ("/scene/path".to_string(), 1),
    ]);
    let obstacles = out.join("obstacles.csv");
    if obstacles.is_file() {
        let (_, sets) = csv(&obstacles);
        want.insert("/scene/obstacles".to_string(), sets.len() as u64);
    }
    want
}

/// The schema name of each topic.
fn schema_of(topic: &str) -> &'static str {
    match topic {
        "/state" => "tmpc.State",
        "/input" => "tmpc.Input",
        "/telemetry" => "tmpc.Telemetry",
        "/tf" => "foxglove.FrameTransform",
        _ => "foxglove.SceneUpdate",
    }
}

/// Checks `out/run.mcap` against the CSV files of `out` with both readers.
pub fn check_run_mcap(out: &Path) {
    let path = out.join("run.mcap");
    let want = expected_counts(out);
    assert!(want["/state"] > 0 && want["/telemetry"] > 0, "{want:?}");

    // The mcap crate.
    let got = report::mcap::readback::read_topics(&path).expect("run.mcap reads back");
    let keys: Vec<&String> = got.keys().collect();
    assert_eq!(
        keys,
        want.keys().collect::<Vec<_>>(),
        "topics of {}",
        path.display()
    );
    for (topic, n) in &want {
        let t = &got[topic];
        assert_eq!(t.count, *n, "{topic}: messages vs CSV rows");
        assert!(t.monotonic, "{topic}: log times decrease");
        assert_eq!(t.schema, schema_of(topic), "{topic}");
        assert_eq!(
            (t.schema_encoding.as_str(), t.message_encoding.as_str()),
            ("jsonschema", "json")
        );
    }

    // The Python package.
    let o = Command::new(python_env::python())
        .arg(repo().join("scripts/mcap_topics.py"))
        .arg(&path)
        .output()
        .expect("run scripts/mcap_topics.py");
    assert!(
        o.status.success(),
        "mcap_topics.py: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&o.stdout).expect("mcap_topics.py prints JSON");
    let total: u64 = want.values().sum();
    assert_eq!(v["total"], total, "{v}");
    assert_eq!(v["summary_total"], total, "{v}");
    let topics = v["topics"].as_object().expect("topics");
    assert_eq!(topics.len(), want.len(), "{v}");
    for (topic, n) in &want {
        let t = &topics[topic.as_str()];
        assert_eq!(t["count"], *n, "{topic} (Python): {t}");
        assert_eq!(t["monotonic"], true, "{topic} (Python): {t}");
        assert_eq!(t["schema"], schema_of(topic), "{topic} (Python)");
    }
}
