//! Well-formed but wrong data from a stray publisher on a run's prefix (the
//! [`Injector`]), and pauses of the controller: every run below must end with no
//! collision, the quadrotor inside the map, the controller answering to the end
//! and exiting 0, and the forged messages counted where they were rejected.
//! UAV scenario, 6 s simulated, lockstep unless named; every test has its own prefix.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::inject::Injector;
use crate::support::{
    Guarded, ensure_binaries, read_json, scenario_copy, supervise_env, temp_out, unique,
    wait_limited,
};
use crate::support::{find_pid, kill9, wait_rows};

/// Steps of the 6 s run at Ts = 10 ms, and the last state's seq.
const LAST_SEQ: u64 = 600;

/// The map of `uav_cluttered.toml` (its position bounds of Z).
const MAP: [(f64, f64); 3] = [(-24.0, 24.0), (-15.0, 15.0), (0.0, 20.0)];

struct Run {
    out: PathBuf,
    prefix: String,
    sup: Guarded,
    inj: Injector,
}

/// Starts the UAV scenario for 6 s with `edits`, and an injector on its prefix.
fn start(name: &str, edits: &[(&str, &str)], env: &[(&str, &str)]) -> Run {
    ensure_binaries();
    let out = temp_out(name);
    let mut all = vec![("duration_s = 130.0", "duration_s = 6.0")];
    all.extend_from_slice(edits);
    let sc = scenario_copy("uav_cluttered", &out, &all);
    let prefix = unique(name);
    let inj = Injector::open(&prefix);
    let sup = supervise_env(&sc, &out, &prefix, env);
    Run {
        out,
        prefix,
        sup,
        inj,
    }
}

/// Waits for the run to end and checks what every test must show; returns the
/// controller's summary. `clean`: the supervisor must report success.
fn finish(mut r: Run, clean: bool) -> serde_json::Value {
    let st = wait_limited(&mut r.sup, Duration::from_secs(180), "supervisor");
    let log = std::fs::read_to_string(r.out.join("controller.log")).unwrap_or_default();
    let tail: String = log.lines().rev().take(20).collect::<Vec<_>>().join("\n");
    if clean {
        assert!(
            st.success(),
            "supervisor exited {st}; controller.log tail:\n{tail}"
        );
    }
    let s = read_json(&r.out.join("summary.json"));
    assert_eq!(s["collisions"], 0, "{s:#}");
    check_inside_map(&r.out.join("trajectory.csv"));
    // The controller answered to the end and exited 0.
    let last = last_controller_seq(&r.out.join("controller.csv"));
    assert_eq!(last, LAST_SEQ, "controller.csv ends at seq {last}");
    let procs = s["processes"].as_array().expect("processes");
    assert!(
        procs
            .iter()
            .any(|p| p["name"] == "controller" && p["code"] == 0),
        "controller failed: {s:#}"
    );
    let c = read_json(&r.out.join("controller_summary.json"));
    eprintln!("{}: {c}", r.prefix);
    for (total, kinds) in [
        (
            "rejected_states",
            &["foreign", "malformed", "sequence", "clock"][..],
        ),
        (
            "rejected_obstacles",
            &["foreign", "malformed", "future", "conflicting"][..],
        ),
        ("rejected_setpoints", &["malformed"][..]),
    ] {
        let sum: u64 = kinds
            .iter()
            .map(|k| c[format!("{total}_{k}")].as_u64().unwrap())
            .sum();
        assert_eq!(
            c[total].as_u64(),
            Some(sum),
            "{total} is the sum of its kinds"
        );
    }
    c
}

fn check_inside_map(path: &Path) {
    let text = std::fs::read_to_string(path).expect("trajectory.csv");
    for l in text.lines().skip(1).filter(|l| l.contains(",sample,")) {
        let v: Vec<f64> = l
            .split(',')
            .skip(3)
            .take(3)
            .map(|x| x.parse().unwrap())
            .collect();
        for (i, (lo, hi)) in MAP.iter().enumerate() {
            assert!(
                v[i] >= lo - 0.05 && v[i] <= hi + 0.05,
                "outside the map: {l}"
            );
        }
    }
}

fn last_controller_seq(path: &Path) -> u64 {
    let text = std::fs::read_to_string(path).expect("controller.csv");
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .max()
        .unwrap_or(0)
}

fn signal(sig: &str, pid: u32) {
    let st = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
}

fn u(c: &serde_json::Value, key: &str) -> u64 {
    c[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing: {c:#}"))
}

/// Forged with the run's own token (a tool of the same user): the sequence rule, not
/// the token, must stop it.
#[test]
fn forged_state_far_ahead_is_rejected_and_never_adopted() {
    let r = start("forged-state-seq", &[], &[]);
    let s = r
        .inj
        .wait_seq(100, Duration::from_secs(60))
        .expect("run started");
    let x = s.values().to_vec();
    let n = 5;
    for _ in 0..n {
        let seq = 1_000_000_000_000u64;
        r.inj.state_with_token(seq, seq * 10_000_000, &x, s.token);
        std::thread::sleep(Duration::from_millis(50));
    }
    let c = finish(r, true);
    let seen = u(&c, "rejected_states_sequence");
    assert!((1..=n).contains(&seen), "{c:#}");
    assert_eq!(u(&c, "sequence_resyncs"), 0, "{c:#}");
}

/// Forged with the run's own token: the future-seq rule must stop it.
#[test]
fn forged_obstacle_set_far_ahead_is_rejected_as_future() {
    let r = start("forged-set-seq", &[], &[]);
    let s = r
        .inj
        .wait_seq(100, Duration::from_secs(60))
        .expect("run started");
    let n = 5;
    for _ in 0..n {
        r.inj.empty_obstacles_with_token(1_000_000_000_000, s.token);
        std::thread::sleep(Duration::from_millis(50));
    }
    let c = finish(r, true);
    assert_eq!(u(&c, "rejected_obstacles_future"), n, "{c:#}");
    assert!(u(&c, "missing_obstacles") <= 2, "{c:#}");
}

/// With the supervisor's run token, valid empty sets at the current seq and states of a
/// stray publisher (token 0) are rejected as foreign, for 1 s of the run. (Without a
/// token they cannot be told from the sensor's: iceoryx2 drains each publisher's queue
/// in turn, so arrival order does not tell them apart either.)
#[test]
fn foreign_empty_sets_and_states_are_rejected_with_a_run_token() {
    let r = start("forged-token", &[], &[]);
    let s = r
        .inj
        .wait_seq(50, Duration::from_secs(60))
        .expect("run started");
    let token = s.token;
    assert_ne!(token, 0, "the supervised plant stamps the run token");
    let x = s.values().to_vec();
    // Aim at the plant's own states only (the injector also hears its forgeries).
    let mut real = 0;
    let t0 = std::time::Instant::now();
    while real < 100 && t0.elapsed() < Duration::from_secs(20) {
        let Some(st) = r.inj.next_state(Duration::from_secs(2)) else {
            break;
        };
        if st.token != token {
            continue;
        }
        real += 1;
        r.inj.empty_obstacles(st.seq);
        r.inj.state(st.seq + 1, (st.seq + 1) * 10_000_000, &x);
    }
    assert_eq!(real, 100, "the run ended early");
    let c = finish(r, true);
    assert!(u(&c, "rejected_obstacles_foreign") > 50, "{c:#}");
    assert!(u(&c, "rejected_states_foreign") > 0, "{c:#}");
}

/// A plant killed and restarted by the supervisor: the controller and the sensor
/// forget the old run (its obstacle set and sequence) and serve the new one.
#[test]
fn plant_restart_with_a_sensor_resets_the_runs_expectations() {
    let r = start(
        "forged-restart",
        &[(
            "mode = \"lockstep\"",
            "mode = \"lockstep\"\nrestart = \"on_failure\"\nmax_restarts = 1",
        )],
        &[],
    );
    wait_rows(&r.out.join("controller.csv"), 300, Duration::from_secs(90));
    kill9(find_pid("plant-sim", &r.prefix).expect("plant pid"));
    let out = r.out.clone();
    let c = finish(r, false);
    assert_eq!(u(&c, "plant_restarts"), 1, "{c:#}");
    assert!(u(&c, "missing_obstacles") <= 3, "{c:#}");
    assert!(u(&c, "rejected_obstacles") <= 2, "{c:#}");
    let l = read_json(&out.join("lidar_summary.json"));
    assert_eq!(l["plant_restarts"], 1, "{l:#}");
}

/// `clean`: in realtime the plant misses the inputs of the pause, so the run is not `ok`.
fn pause_controller(mode: &str, edits: &[(&str, &str)]) -> serde_json::Value {
    let r = start(&format!("forged-pause-{mode}"), edits, &[]);
    wait_rows(&r.out.join("controller.csv"), 100, Duration::from_secs(90));
    let pid = find_pid("controller", &r.prefix).expect("controller pid");
    signal("-STOP", pid);
    std::thread::sleep(Duration::from_millis(500));
    signal("-CONT", pid);
    finish(r, mode == "lockstep")
}

#[test]
fn paused_controller_resumes_in_lockstep() {
    let c = pause_controller("lockstep", &[]);
    assert_eq!(u(&c, "rejected_states"), 0, "{c:#}");
}

#[test]
fn paused_controller_resumes_in_realtime_and_counts_missed_states() {
    let c = pause_controller(
        "realtime",
        &[
            ("mode = \"lockstep\"", "mode = \"realtime\""),
            ("budget_ms = 40.0", "budget_ms = 6.0"),
        ],
    );
    assert!(u(&c, "missed_states") >= 30, "{c:#}");
}

#[test]
fn far_and_absurd_setpoints_are_projected_or_rejected() {
    let r = start("forged-setpoint", &[], &[]);
    r.inj
        .wait_seq(100, Duration::from_secs(60))
        .expect("run started");
    r.inj.setpoint(&[1e6, 1e6, 1e6, 0.0]);
    r.inj
        .wait_seq(200, Duration::from_secs(60))
        .expect("run goes on");
    r.inj.setpoint(&[1.7e308, -1.7e308, 1.7e308, 0.0]);
    r.inj.setpoint(&[f64::INFINITY, 0.0, 0.0, 0.0]);
    let c = finish(r, true);
    assert_eq!(u(&c, "setpoints_projected"), 1, "{c:#}");
    assert_eq!(u(&c, "rejected_setpoints_malformed"), 2, "{c:#}");
}

/// NaN/±inf states (with the run's own token) are rejected before anything waits on
/// them: each costs no lockstep obstacle wait, and they are counted.
#[test]
fn non_finite_states_are_rejected_and_counted() {
    let r = start("forged-nan", &[], &[]);
    let s = r
        .inj
        .wait_seq(100, Duration::from_secs(60))
        .expect("run started");
    let n = 12u64;
    for i in 0..n {
        let Some(st) = r.inj.next_state(Duration::from_secs(2)) else {
            break;
        };
        let mut x = s.values().to_vec();
        x[(i % 3) as usize] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][(i % 3) as usize];
        r.inj
            .state_with_token(st.seq + 1, (st.seq + 1) * 10_000_000, &x, s.token);
        std::thread::sleep(Duration::from_millis(20));
    }
    let c = finish(r, true);
    let seen = u(&c, "rejected_states_malformed");
    assert!(seen >= n / 2 && seen <= n, "{seen} of {n}: {c:#}");
    assert!(u(&c, "missing_obstacles") <= n, "{c:#}");
}

#[test]
fn setpoint_flood_is_logged_once_a_second() {
    let r = start("forged-flood", &[], &[]);
    r.inj
        .wait_seq(50, Duration::from_secs(60))
        .expect("run started");
    for i in 0..3000 {
        let d = (i % 10) as f64 * 0.01;
        r.inj.setpoint(&[18.75 - d, 8.0, 15.0, 0.0]);
        if i % 50 == 0 {
            std::thread::sleep(Duration::from_millis(4));
        }
    }
    r.inj.setpoint(&[18.75, 8.0, 15.0, 0.0]);
    let out = r.out.clone();
    finish(r, true);
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    let lines = log.lines().filter(|l| l.contains("set-point")).count();
    assert!(lines < 100, "{lines} set-point lines in controller.log");
}
