//! The statistics of one case and the report: the machine, the table.

use serde_json::{Value, json};

use crate::measure::Samples;

/// The reported percentiles (nearest rank, `common::stats`): (key, p in percent).
pub const QS: [(&str, f64); 5] = [
    ("p50", 50.0),
    ("p90", 90.0),
    ("p99", 99.0),
    ("p999", 99.9),
    ("max", 100.0),
];

/// The statistics of one case as JSON (µs; null where there is no sample).
pub fn stats_json(s: &Samples) -> Value {
    let mut v = s.rtt_ns.clone();
    v.sort_unstable();
    let us = |ns: u64| ns as f64 / 1e3;
    let mut o = json!({
        "n": v.len(),
        "n_requested": s.requested,
        "truncated": s.truncated,
        "lost": s.lost,
        "min_us": us(v.first().copied().unwrap_or(0)),
        "mean_us": if v.is_empty() { 0.0 } else { us(v.iter().sum::<u64>() / v.len() as u64) },
    });
    for (k, p) in QS {
        o[format!("{k}_us")] = match common::stats::percentile(&v, p) {
            Some(ns) => json!(us(ns)),
            None => Value::Null,
        };
    }
    if v.is_empty() {
        o["min_us"] = Value::Null;
        o["mean_us"] = Value::Null;
    }
    o
}

/// The machine: CPU model, cores, kernel and load average.
pub fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .map(|s| s.trim().to_string())
            .unwrap_or_default()
    };
    json!({
        "cpu": cpu,
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "kernel": read("/proc/sys/kernel/osrelease"),
        "loadavg_start": read("/proc/loadavg"),
    })
}

/// A µs value for the table (fewer decimals for larger values; `-` for none).
fn fmt_us(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x >= 10_000.0 => format!("{:.0}", x),
        Some(x) if x >= 100.0 => format!("{:.1}", x),
        Some(x) => format!("{:.2}", x),
        None => "-".into(),
    }
}

/// Prints the table of all cases, then its footnotes.
pub fn print_table(results: &[Value]) {
    println!(
        "{:<10} {:>7} {:<6} {:<10} {:>6} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7}",
        "payload",
        "bytes",
        "pacing",
        "transport",
        "n",
        "lost",
        "p50 µs",
        "p90 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "×p50",
        "×p99"
    );
    for r in results {
        let s = |k: &str| match &r[k] {
            Value::String(x) => x.clone(),
            Value::Null => "-".to_string(),
            v => v.to_string(),
        };
        if let Some(e) = r.get("error").and_then(Value::as_str) {
            println!(
                "{:<10} {:>7} {:<6} {:<10} FAILED: {e}",
                s("payload"),
                s("bytes"),
                s("pacing"),
                s("transport")
            );
            continue;
        }
        let ratio = |k: &str| match r["ratio_to_ours"][k].as_f64() {
            Some(x) => format!("{x:.2}"),
            None => "-".into(),
        };
        println!(
            "{:<10} {:>7} {:<6} {:<10} {:>6} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7}",
            s("payload"),
            s("bytes"),
            s("pacing"),
            s("transport"),
            if r["truncated"] == json!(true) {
                format!("{}*", s("n"))
            } else {
                s("n")
            },
            s("lost"),
            fmt_us(&r["p50_us"]),
            fmt_us(&r["p90_us"]),
            fmt_us(&r["p99_us"]),
            fmt_us(&r["p999_us"]),
            fmt_us(&r["max_us"]),
            ratio("p50"),
            ratio("p99"),
        );
    }
    if results.iter().any(|r| r["truncated"] == json!(true)) {
        println!(
            "* the case hit its wall-clock cap (--case-secs) before all round trips were done."
        );
    }
    println!(
        "RTT = two process hops (one-way ≈ RTT/2); ×p50/×p99 = baseline ÷ iox-event (ours) at the same payload and pacing (> 1: ours is faster)."
    );
}
