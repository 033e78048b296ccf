//! The campaign folder without running anything: generated scenarios are valid and
//! self-contained, and merging synthetic results gives the expected statistics.

use std::path::{Path, PathBuf};

use campaign::case::{case_dir, generate_all, read_cases};
use campaign::generator::GenConfig;
use campaign::merge::merge;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fresh(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn generate(name: &str, n: usize) -> PathBuf {
    let dir = fresh(name);
    let cfg = GenConfig {
        n,
        seed: 3,
        wind_max: 1.5,
        measurement_std: 0.001,
        ..GenConfig::default()
    };
    generate_all(&dir, &repo().join("scenarios/campaign/uav_base.toml"), &cfg).expect("generate");
    dir
}

#[test]
fn generated_cases_are_valid_self_contained_scenarios() {
    let dir = generate("valid", 4);
    let cases = read_cases(&dir).expect("cases.json");
    assert_eq!(cases.len(), 4);
    let list = std::fs::read_to_string(dir.join("cases.txt")).expect("cases.txt");
    assert_eq!(list.lines().next(), Some("0\tcases/0000/scenario.toml"));
    for c in &cases {
        // Moved away from the repository: nothing may point back into it.
        let sc = common::scenario::Scenario::load(case_dir(&dir, c.index).join("scenario.toml"))
            .unwrap_or_else(|e| panic!("case {}: {e}", c.index));
        assert_eq!(sc.plant.x0[..3], c.start);
        assert_eq!(sc.controller.target[..3], c.target);
        assert_eq!(sc.plant.noise.wind, c.wind.to_vec());
        assert!(sc.run.expect_arrival);
        let map = sc.sensor.as_ref().expect("sensor").map.clone();
        assert_eq!(sc.resolve(&map), case_dir(&dir, c.index).join("map.json"));
    }
}

fn write(p: &Path, text: &str) {
    std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
    std::fs::write(p, text).expect("write");
}

fn summary(
    ok: bool,
    arrived: bool,
    arrival: &str,
    collisions: u32,
    clearance: f64,
    p99: f64,
) -> String {
    format!(
        r#"{{"ok": {ok}, "arrived": {arrived}, "arrival_time_s": {arrival}, "collisions": {collisions},
        "out_of_bounds": 0, "min_clearance_m": {clearance}, "fallbacks": 2, "safe_stops": 0,
        "deadline_misses": 0, "solve_us": {{"p50": 100.0, "p99": {p99}, "max": {}}},
        "reasons": [{}]}}"#,
        p99 * 2.0,
        if collisions > 0 { "\"collision\"" } else { "" }
    )
}

#[test]
fn merge_of_synthetic_results_counts_arrivals_collisions_and_lists_failures() {
    let dir = generate("merge", 4);
    let run = |i: usize| case_dir(&dir, i).join("run/summary.json");
    write(&run(0), &summary(true, true, "20.0", 0, 1.5, 500.0));
    write(&run(1), &summary(true, true, "30.0", 0, 0.5, 700.0));
    write(&run(2), &summary(false, false, "null", 3, -0.1, 900.0));
    // Case 3 never ran: it must show up as failed, not vanish.
    let s = merge(&repo(), &dir).expect("merge");
    assert_eq!((s.cases, s.completed, s.arrived), (4, 3, 2));
    assert_eq!(s.arrival_rate, 0.5);
    assert_eq!((s.collision_cases, s.collision_samples), (1, 3));
    assert_eq!(s.clearance_m.n, 3);
    assert_eq!(s.clearance_m.min, Some(-0.1));
    assert_eq!(s.clearance_m.p50, Some(0.5));
    assert_eq!(s.arrival_time_s.max, Some(30.0));
    assert_eq!(s.solve_p99_us.max, Some(900.0));
    assert_eq!(s.solve_max_us, Some(1800.0));
    assert_eq!(s.fallback_steps, 6);
    let failed: Vec<usize> = s.failures.iter().map(|f| f.index).collect();
    assert_eq!(failed, [2, 3]);
    assert!(s.failures[0].reasons.contains("collision"));
    assert!(s.failures[1].reasons.contains("no summary"));
    assert!(s.failures[1].replay.ends_with(&format!(
        "scripts/campaign.sh run {} --index 3",
        dir.display()
    )));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("campaign.json")).expect("json"))
            .expect("campaign.json parses");
    assert_eq!(json["arrived"], 2);
    let csv = std::fs::read_to_string(dir.join("campaign.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 5, "{csv}");
    assert!(
        csv.lines()
            .next()
            .is_some_and(|h| h.starts_with("index,boxes,distance_m"))
    );
    for png in ["clearance.png", "arrival_time.png", "solve_p99.png"] {
        assert!(
            std::fs::metadata(dir.join(png)).is_ok_and(|m| m.len() > 1000),
            "{png}"
        );
    }
}
