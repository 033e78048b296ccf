//! The whole system through `scripts/supervise.sh`: the real plant-sim,
//! lidar-sim and controller processes over iceoryx2, each test with its own
//! prefix and output dir.
//!
//! * ball-on-plate t1/t2 meet their closed-loop criteria
//!   (judged by the independent `tmpc-report` on the plant's true trajectory);
//! * two lockstep runs give bit-identical trajectories;
//! * a short UAV run on the cluttered map senses obstacles and never collides;
//! * both runs' `run.mcap` read back complete ([`crate::run_mcap`]);
//! * a short realtime UAV run reports loop latency;
//! * a set-point sent to a running controller is taken.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::run_mcap;
use crate::support::{
    bin_dir, ensure_binaries, read_json, scenario_copy, supervise, temp_out, unique, wait_limited,
};

fn run(scenario: &Path, out: &Path, name: &str, limit: Duration) -> serde_json::Value {
    ensure_binaries();
    let mut child = supervise(scenario, out, &unique(name));
    let st = wait_limited(&mut child, limit, "supervisor");
    let summary = read_json(&out.join("summary.json"));
    assert!(
        st.success(),
        "supervisor failed ({st}); summary: {summary:#}"
    );
    summary
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("summary.{k} missing or not a number: {v:#}"))
}

#[test]
fn ball_plate_t1_through_processes() {
    let out = temp_out("sys-t1");
    let sc = scenario_copy("ball_plate_t1", &out, &[]);
    let s = run(&sc, &out, "sys-t1", Duration::from_secs(120));
    assert_eq!(s["ok"], true, "{s:#}");
    assert_eq!(s["steps"], 61);
    for e in s["final_error"].as_array().unwrap() {
        assert!(
            e.as_f64().unwrap().abs() <= 2e-3,
            "final error {e} > 2e-3: {s:#}"
        );
    }
    assert_eq!(s["collisions"], 0, "the ball left the plate: {s:#}");
    assert!(f(&s, "min_clearance_m") > 0.0);
    assert!(s["arrival_time_s"].is_number(), "never arrived: {s:#}");
    for p in [
        "trajectory.csv",
        "controller.csv",
        "summary.json",
        "trajectory.png",
        "errors.png",
        "inputs.png",
        "run.mcap",
    ] {
        assert!(out.join(p).is_file(), "missing {p}");
    }
    run_mcap::check_run_mcap(&out);
}

#[test]
fn ball_plate_t2_settles_on_the_boundary() {
    let out = temp_out("sys-t2");
    let sc = scenario_copy("ball_plate_t2", &out, &[]);
    let s = run(&sc, &out, "sys-t2", Duration::from_secs(120));
    assert_eq!(s["ok"], true, "{s:#}");
    assert_eq!(s["collisions"], 0, "{s:#}");
    // The target [1, -0.25] lies outside the plate: the error settles at a positive value
    // and the artificial output stops on the safety boundary g2(y_a) = 0 of Y2.
    let e = f(&s, "final_error_norm");
    assert!(e > 0.1 && e < 0.5, "final error {e}");
    let ya: Vec<f64> = s["artificial_output_final"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let e2 = [[5.8551, 7.3707], [7.3707, 10.6449]];
    let level = ya[0] * (e2[0][0] * ya[0] + e2[0][1] * ya[1])
        + ya[1] * (e2[1][0] * ya[0] + e2[1][1] * ya[1]);
    let g2 = level - 1.0 + 0.15;
    assert!(
        g2.abs() < 2e-3,
        "y_a = {ya:?} is not on the safety boundary of Y2 (g2 = {g2})"
    );
    let y: Vec<f64> = s["final_output"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        (y[0] - ya[0]).abs() < 2e-3 && (y[1] - ya[1]).abs() < 2e-3,
        "y {y:?} has not settled at y_a {ya:?}"
    );
}

#[test]
fn lockstep_runs_are_bit_identical() {
    let traj = |tag: &str| {
        let out = temp_out(tag);
        let sc = scenario_copy(
            "ball_plate_t1",
            &out,
            &[("duration_s = 15.0", "duration_s = 5.0")],
        );
        run(&sc, &out, tag, Duration::from_secs(120));
        // Everything but the wall-clock latency column (the last one) must match bit for bit.
        let text = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
        text.lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(head, _)| head).to_string())
            .collect::<Vec<_>>()
    };
    let a = traj("sys-det-a");
    let b = traj("sys-det-b");
    assert!(a.len() > 100, "{} rows", a.len());
    assert!(a[0].starts_with("t,kind,seq"), "{}", a[0]);
    assert!(a == b, "two lockstep runs with the same seed differ");
}

#[test]
fn uav_short_run_senses_and_avoids() {
    let out = temp_out("sys-uav");
    // Start next to the overhang's corner so obstacles are in view within the first second.
    let sc = scenario_copy(
        "uav_cluttered",
        &out,
        &[
            ("duration_s = 130.0", "duration_s = 3.0"),
            ("x0 = [-17.0, -12.0, 0.0,", "x0 = [-13.0, -7.0, 7.0,"),
        ],
    );
    let s = run(&sc, &out, "sys-uav", Duration::from_secs(240));
    assert_eq!(s["ok"], true, "{s:#}");
    assert_eq!(s["steps"], 301);
    assert_eq!(s["collisions"], 0, "{s:#}");
    assert!(f(&s, "min_clearance_m") > 0.5, "{s:#}");
    let obstacles = std::fs::read_to_string(out.join("obstacles.csv")).expect("obstacles.csv");
    let seen = obstacles
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(1).is_some_and(|c| c != "0"))
        .count();
    assert!(
        seen > 0,
        "the lidar never reported an obstacle near the overhang"
    );
    let ctrl = std::fs::read_to_string(out.join("controller.csv")).expect("controller.csv");
    assert_eq!(ctrl.lines().count(), 302, "one telemetry row per step");
    assert!(out.join("obstacles.png").is_file());
    run_mcap::check_run_mcap(&out);
}

#[test]
fn uav_realtime_reports_loop_latency() {
    let out = temp_out("sys-rt");
    let sc = scenario_copy(
        "uav_cluttered",
        &out,
        &[
            ("duration_s = 130.0", "duration_s = 2.0"),
            ("mode = \"lockstep\"", "mode = \"realtime\""),
            ("budget_ms = 40.0", "budget_ms = 6.0"),
        ],
    );
    // Realtime on a shared 2-core machine may miss a deadline, which makes `ok` false and
    // the supervisor exit 1; what must hold is that every process ran to the end and the
    // vehicle stayed safe.
    ensure_binaries();
    let mut child = supervise(&sc, &out, &unique("sys-rt"));
    wait_limited(&mut child, Duration::from_secs(120), "supervisor");
    let s = read_json(&out.join("summary.json"));
    let procs = s["processes"].as_array().unwrap();
    assert_eq!(procs.len(), 3, "{s:#}");
    assert!(procs.iter().all(|p| p["code"] == 0), "{s:#}");
    assert_eq!(s["safe"], true, "{s:#}");
    assert_eq!(s["collisions"], 0, "{s:#}");
    let steps = s["steps"].as_u64().unwrap();
    assert!(
        steps >= 190,
        "realtime plant published {steps} of 201 samples"
    );
    let lat = &s["loop_latency_us"];
    assert!(
        lat["p50"].as_f64().unwrap() > 0.0,
        "no loop latency recorded: {s:#}"
    );
    assert!(lat["max"].as_f64().unwrap() >= lat["p99"].as_f64().unwrap());
}

#[test]
fn setpoint_reaches_running_controller() {
    ensure_binaries();
    let out = temp_out("sys-sp");
    // A long lockstep run; a new target is sent while it runs. Lockstep runs as
    // fast as the solver: 60 s of simulated time took 0.2 s after the first answer,
    // less than spawning the `setpoint` process under load (the target was lost
    // while a build ran beside the tests). 1200 s take about 4 s.
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[("duration_s = 15.0", "duration_s = 1200.0")],
    );
    let prefix = unique("sys-sp");
    let mut child = supervise(&sc, &out, &prefix);
    // Wait until the controller is answering.
    let csv = out.join("controller.csv");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 2 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "controller never answered"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let st = Command::new(bin_dir().join("controller"))
        .args(["setpoint", "--prefix", &prefix, "--y", "0.2", "-0.3"])
        .status()
        .expect("controller setpoint");
    assert!(st.success());
    let st = wait_limited(&mut child, Duration::from_secs(180), "supervisor");
    let s = read_json(&out.join("summary.json"));
    assert!(st.success(), "{s:#}");
    assert_eq!(s["target"], serde_json::json!([0.2, -0.3]), "{s:#}");
    assert!(f(&s, "final_error_norm") < 1e-2, "{s:#}");
}
