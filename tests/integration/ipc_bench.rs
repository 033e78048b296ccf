//! `ipc-bench --quick` end to end: the tool spawns its pong peer for every transport and
//! payload, and its table and JSON are complete and self-consistent. No timing is
//! asserted — only the structure of the report and the arithmetic it claims (percentile
//! order, counts, ratios). Bad flag values are refused with an error naming the flag.

use std::process::Command;

use serde_json::Value;

const TRANSPORTS: [&str; 4] = ["iox-event", "iox-busy", "uds", "udp"];
const PAYLOADS: [(&str, usize); 2] = [
    ("state", size_of::<common::msg::State>()),
    ("obstacles", size_of::<common::msg::ObstacleSet>()),
];
const PACINGS: [&str; 3] = ["b2b", "1kHz", "100Hz"];

#[test]
fn quick_run_reports_every_mode() {
    let json_path =
        std::env::temp_dir().join(format!("ipc-bench-test-{}.json", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_ipc-bench"))
        .args(["--quick", "--json"])
        .arg(&json_path)
        .env("IOX2_LOG_LEVEL", "Error")
        .output()
        .expect("run ipc-bench");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "ipc-bench failed: {}\n{stdout}\n{stderr}",
        out.status
    );

    // The table: the header and one row per payload × pacing × transport.
    let header = stdout
        .lines()
        .find(|l| l.starts_with("payload"))
        .expect("table header");
    for col in ["p50", "p90", "p99", "p99.9", "max", "×p50", "×p99"] {
        assert!(header.contains(col), "header lacks {col}: {header}");
    }
    for (payload, bytes) in PAYLOADS {
        for pacing in PACINGS {
            for transport in TRANSPORTS {
                let rows = stdout
                    .lines()
                    .filter(|l| {
                        let f: Vec<&str> = l.split_whitespace().collect();
                        f.len() >= 4
                            && f[0] == payload
                            && f[1] == bytes.to_string()
                            && f[2] == pacing
                            && f[3] == transport
                    })
                    .count();
                assert_eq!(rows, 1, "row {payload} {pacing} {transport} in\n{stdout}");
            }
        }
    }

    // The JSON.
    let text = std::fs::read_to_string(&json_path).expect("json written");
    let _ = std::fs::remove_file(&json_path);
    let doc: Value = serde_json::from_str(&text).expect("valid json");
    assert_eq!(doc["tool"], "ipc-bench");
    assert!(doc["machine"]["cores"].as_u64().unwrap_or(0) >= 1);
    assert_eq!(doc["settings"]["quick"], true);
    let results = doc["results"].as_array().expect("results array");
    assert_eq!(
        results.len(),
        TRANSPORTS.len() * PAYLOADS.len() * PACINGS.len()
    );
    let f = |r: &Value, k: &str| -> f64 {
        r[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {r}"))
    };
    for (payload, bytes) in PAYLOADS {
        for pacing in PACINGS {
            let find = |t: &str| {
                let m: Vec<&Value> = results
                    .iter()
                    .filter(|r| {
                        r["payload"] == payload && r["pacing"] == pacing && r["transport"] == t
                    })
                    .collect();
                assert_eq!(m.len(), 1, "{payload} {pacing} {t}");
                m[0]
            };
            let ours = find("iox-event");
            assert_eq!(ours["ours"], true);
            for t in TRANSPORTS {
                let r = find(t);
                assert!(r.get("error").is_none(), "case failed: {r}");
                assert_eq!(r["bytes"].as_u64(), Some(bytes as u64));
                let n = r["n"].as_u64().expect("n");
                let lost = r["lost"].as_u64().expect("lost");
                let req = r["n_requested"].as_u64().expect("n_requested");
                assert!(n + lost > 0, "no round trip at all: {r}");
                if n == 0 {
                    // Every round trip was lost (possible under heavy load); no statistics.
                    assert_eq!(r["p50_us"], Value::Null);
                    continue;
                }
                if r["truncated"] == false {
                    assert_eq!(n + lost, req, "{r}");
                } else {
                    assert!(n + lost < req, "{r}");
                }
                let rate = match pacing {
                    "b2b" => Value::Null,
                    "1kHz" => 1000.into(),
                    _ => 100.into(),
                };
                assert_eq!(r["rate_hz"], rate);
                // Order statistics of one sample set are ordered.
                let keys = ["min_us", "p50_us", "p90_us", "p99_us", "p999_us", "max_us"];
                for w in keys.windows(2) {
                    assert!(f(r, w[0]) <= f(r, w[1]), "{} > {} in {r}", w[0], w[1]);
                }
                assert!(f(r, "min_us") > 0.0);
                assert!(f(r, "min_us") <= f(r, "mean_us") && f(r, "mean_us") <= f(r, "max_us"));
                // Ratios are this row over ours, percentile by percentile.
                if ours["p50_us"].is_null() {
                    continue;
                }
                for (k, key) in [("p50", "p50_us"), ("p99", "p99_us"), ("max", "max_us")] {
                    let ratio = r["ratio_to_ours"][k].as_f64().expect("ratio");
                    let want = f(r, key) / f(ours, key);
                    assert!(
                        (ratio - want).abs() <= 1e-9 * want.abs(),
                        "{t} {k}: {ratio} vs {want}"
                    );
                }
            }
        }
    }
}

/// A bad flag value is refused by the parser before anything runs, with an error
/// naming the flag and the value; `--help` says that every setting is a flag.
#[test]
fn bad_flag_values_are_named() {
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_ipc-bench"))
            .args(args)
            .output()
            .expect("run ipc-bench")
    };
    for (flag, value) in [
        ("--rates", "0"),
        ("--rates", "100,fast"),
        ("--paced-secs", "-1"),
        ("--case-secs", "inf"),
        ("--rounds", "0"),
        ("--n-b2b", "0"),
        ("--fifo", "100"),
        ("--transports", "tcp"),
    ] {
        let out = run(&[flag, value]);
        assert!(!out.status.success(), "{flag} {value} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        let shown = value.rsplit(',').next().unwrap_or(value);
        assert!(
            err.contains(flag) && err.contains(&format!("'{shown}'")),
            "{flag} {value}: {err}"
        );
    }
    let help = run(&["--help"]);
    assert!(help.status.success());
    assert!(
        String::from_utf8_lossy(&help.stdout).contains("Every setting is a flag"),
        "--help does not say how the tool is configured"
    );
}
