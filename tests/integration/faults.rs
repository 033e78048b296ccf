//! Process faults with the real processes: `kill -9` of each process
//! mid-run, the supervisor's restart policy, and a plant swap on the same prefix.
//! Every test has its own prefix and output dir.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::{
    Guarded, bin_dir, ensure_binaries, find_pid, kill9, read_json, repo, rows, scenario_copy,
    supervise, temp_out, unique, wait_limited, wait_rows,
};

/// Rows of controller.csv as (seq, status).
fn statuses(path: &Path) -> Vec<(u64, String)> {
    let text = std::fs::read_to_string(path).expect("controller.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let mut it = l.split(',');
            let seq = it.next().and_then(|s| s.parse().ok()).expect("seq");
            let _t = it.next();
            (seq, it.next().expect("status").to_string())
        })
        .collect()
}

#[test]
fn controller_killed_plant_holds_safe_input_and_finishes() {
    ensure_binaries();
    let out = temp_out("fault-ctrl");
    // 300 s (1201 steps): long enough that the kill lands mid-run even when the
    // controller steps in tens of microseconds (the 61 steps of the 15 s scenario
    // could finish before controller.csv showed 12 rows)
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[("duration_s = 15.0", "duration_s = 300.0")],
    );
    let prefix = unique("fault-ctrl");
    let t0 = Instant::now();
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 12, Duration::from_secs(90));
    let pid = find_pid("controller", &prefix).expect("controller pid");
    kill9(pid);
    let st = wait_limited(&mut sup, Duration::from_secs(120), "supervisor");
    assert!(
        !st.success(),
        "the supervisor must report the dead controller"
    );
    // Dead-node detection: the plant did not wait out its 2 s lockstep timeout at every step.
    assert!(
        t0.elapsed() < Duration::from_secs(60),
        "took {:?}",
        t0.elapsed()
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["ok"], false);
    let reasons = s["reasons"].to_string();
    assert!(
        reasons.contains("controller") && reasons.contains("137"),
        "{reasons}"
    );
    // The plant kept simulating and recording to the end, holding its safe input (flag 8).
    assert_eq!(s["steps"], 1201, "{s:#}");
    let p = read_json(&out.join("plant_summary.json"));
    assert_eq!(p["controller_lost"], true, "{p:#}");
    let traj = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    // The final state row carries no input; the one before it is the last applied.
    let samples: Vec<&str> = traj.lines().filter(|l| l.contains(",sample,")).collect();
    let last = samples[samples.len() - 2];
    let flags: u32 = last.split(',').rev().nth(1).unwrap().parse().unwrap();
    assert!(flags & 8 != 0, "last sample not on the safe input: {last}");
    // The controller's records up to the fault are complete and parseable.
    let st = statuses(&out.join("controller.csv"));
    assert!(st.len() >= 12);
    assert!(
        st.windows(2).all(|w| w[1].0 == w[0].0 + 1),
        "gaps in controller.csv"
    );
}

#[test]
fn sensor_killed_controller_uses_last_set_then_safe_stop() {
    ensure_binaries();
    let out = temp_out("fault-lidar");
    let sc = scenario_copy(
        "uav_cluttered",
        &out,
        &[
            ("duration_s = 130.0", "duration_s = 2.0"),
            ("x0 = [-17.0, -12.0, 0.0,", "x0 = [-13.0, -7.0, 7.0,"),
        ],
    );
    let prefix = unique("fault-lidar");
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 20, Duration::from_secs(120));
    let pid = find_pid("lidar-sim", &prefix).expect("lidar pid");
    kill9(pid);
    let killed_at = rows(&out.join("controller.csv")) as u64;
    let st = wait_limited(&mut sup, Duration::from_secs(240), "supervisor");
    assert!(!st.success());
    let s = read_json(&out.join("summary.json"));
    assert!(s["reasons"].to_string().contains("lidar-sim"), "{s:#}");
    assert_eq!(
        s["steps"], 201,
        "the plant and controller carried on: {s:#}"
    );
    let st = statuses(&out.join("controller.csv"));
    // Up to the staleness limit (10 samples) after the last set the controller keeps
    // controlling; afterwards every step is a safe stop.
    let first_safe = st
        .iter()
        .position(|(_, s)| s == "safe_stop")
        .expect("no safe_stop after the sensor died");
    assert!(
        first_safe as u64 >= killed_at.saturating_sub(2),
        "safe stop before the sensor died"
    );
    assert!(
        st[first_safe..].iter().all(|(_, s)| s == "safe_stop"),
        "controlled again without a sensor"
    );
    // No collision claim here: the safe stop holds the last artificial steady state with
    // the terminal law, but x_a was planned against obstacles last seen before the kill.
}

#[test]
fn plant_killed_controller_waits_and_supervisor_reports() {
    ensure_binaries();
    let out = temp_out("fault-plant");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[("duration_s = 15.0", "duration_s = 60.0")],
    );
    let prefix = unique("fault-plant");
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 10, Duration::from_secs(90));
    let pid = find_pid("plant-sim", &prefix).expect("plant pid");
    kill9(pid);
    let n_at_kill = rows(&out.join("controller.csv"));
    let st = wait_limited(&mut sup, Duration::from_secs(60), "supervisor");
    assert!(!st.success());
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["ok"], false);
    assert!(s["reasons"].to_string().contains("plant"), "{s:#}");
    // Nothing stale was published after the plant died: at most the steps in flight.
    // The controller sends input k before it records row k, so at the kill the plant
    // may already have published state k+1 while row k is still unwritten: rows k and
    // k+1 may both land after the count, never a third.
    let after = rows(&out.join("controller.csv"));
    assert!(
        after <= n_at_kill + 2,
        "{after} rows, {n_at_kill} at the kill"
    );
    // The trajectory up to the fault is parseable (the report read it).
    assert!(s["steps"].as_u64().unwrap() >= 10, "{s:#}");
}

#[test]
fn restart_policy_restarts_the_plant_without_restarting_the_controller() {
    ensure_binaries();
    let out = temp_out("fault-restart");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[(
            "duration_s = 15.0",
            "duration_s = 40.0\nrestart = \"on_failure\"\nmax_restarts = 1",
        )],
    );
    let prefix = unique("fault-restart");
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 10, Duration::from_secs(90));
    kill9(find_pid("plant-sim", &prefix).expect("plant pid"));
    let st = wait_limited(&mut sup, Duration::from_secs(180), "supervisor");
    assert!(!st.success(), "a failure with restart is still reported");
    let s = read_json(&out.join("summary.json"));
    assert!(s["reasons"].to_string().contains("plant#1"), "{s:#}");
    assert_eq!(
        s["steps"], 161,
        "the restarted plant ran the whole scenario: {s:#}"
    );
    assert!(
        out.join("trajectory.failed1.csv").is_file(),
        "records of the failed plant kept"
    );
    // The same controller process served both plants: it saw the sequence restart at 0.
    let c = read_json(&out.join("controller_summary.json"));
    assert_eq!(c["plant_restarts"], 1, "{c:#}");
    for e in s["final_error"].as_array().unwrap() {
        assert!(e.as_f64().unwrap().abs() < 2e-3, "{s:#}");
    }
}

/// A plant swap: the Python plant is stopped mid-run and plant-sim takes over on the
/// same prefix; the running controller carries on with the new plant (no restart).
#[test]
fn plant_swap_python_to_plant_sim_on_the_same_prefix() {
    let python = crate::python_env::python();
    ensure_binaries();
    let out = temp_out("fault-swap");
    let ex = repo().join("examples/python_plant");
    let sc = ex.join("scenario.toml");
    let prefix = unique("fault-swap");
    let args = |o: &Path| {
        vec![
            "--scenario".to_string(),
            sc.display().to_string(),
            "--prefix".into(),
            prefix.clone(),
            "--out".into(),
            o.display().to_string(),
        ]
    };
    let spawn = |prog: &Path, extra: &[&str], o: &Path, log: &str| -> Guarded {
        Guarded(
            Command::new(prog)
                .args(extra)
                .args(args(o))
                .current_dir(&ex)
                .env("IOX2_LOG_LEVEL", "Error")
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(out.join(log)).expect("log"))
                .spawn()
                .expect("spawn"),
        )
    };
    let mut ctrl = spawn(&bin_dir().join("controller"), &[], &out, "controller.log");
    let py_out = out.join("python");
    std::fs::create_dir_all(&py_out).unwrap();
    let mut py = spawn(&python, &["plant.py"], &py_out, "python.log");
    wait_rows(&out.join("controller.csv"), 20, Duration::from_secs(60));
    // Stop the Python plant hard (a graceful stop would publish FINAL and end the run),
    // then swap in plant-sim on the same prefix.
    kill9(py.id());
    let _ = py.wait();
    let before = rows(&out.join("controller.csv"));
    let sim_out = out.join("plant-sim");
    std::fs::create_dir_all(&sim_out).unwrap();
    let mut sim = spawn(&bin_dir().join("plant-sim"), &[], &sim_out, "plant-sim.log");
    let st = wait_limited(&mut sim, Duration::from_secs(120), "plant-sim");
    assert!(st.success(), "plant-sim exit {st}");
    // The controller answered the new plant's whole run, then exited on its FINAL state.
    let st = wait_limited(&mut ctrl, Duration::from_secs(30), "controller");
    assert!(st.success(), "controller exit {st}");
    let c = read_json(&out.join("controller_summary.json"));
    assert_eq!(c["plant_restarts"], 1, "{c:#}");
    let after = rows(&out.join("controller.csv"));
    let p = read_json(&sim_out.join("plant_summary.json"));
    let steps = p["steps"].as_u64().unwrap_or(0) as usize;
    assert!(
        after >= before + steps,
        "controller rows {before} → {after}, plant-sim steps {steps}"
    );
    assert_eq!(p["misses"], 0, "plant-sim was not served: {p:#}");
}

/// Samples of trajectory.csv as (t, x, flags).
fn samples(path: &Path) -> Vec<(f64, Vec<f64>, u32)> {
    let text = std::fs::read_to_string(path).expect("trajectory.csv");
    text.lines()
        .skip(1)
        .filter(|l| l.contains(",sample,"))
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let x = c[3..15].iter().map(|v| v.parse().expect("x")).collect();
            let flags = c[c.len() - 2].parse().expect("flags");
            (c[0].parse().expect("t"), x, flags)
        })
        .collect()
}

/// The quadrotor's failsafe (`plant.failsafe = "hold"`, its default): the controller is
/// killed while the UAV flies; the plant's own hold brings it to rest near where the
/// failsafe engaged, without a collision and inside the map.
#[test]
fn controller_killed_uav_hold_brings_it_to_rest() {
    ensure_binaries();
    let out = temp_out("fault-hold");
    let sc = scenario_copy(
        "uav_cluttered",
        &out,
        &[
            ("duration_s = 130.0", "duration_s = 9.0"),
            ("x0 = [-17.0, -12.0, 0.0,", "x0 = [-13.0, -7.0, 7.0,"),
            ("substeps = 2", "substeps = 2\nfailsafe = \"hold\""),
        ],
    );
    let prefix = unique("fault-hold");
    let mut sup = supervise(&sc, &out, &prefix);
    // 1.5 s into the flight: the controller is accelerating the vehicle towards the target.
    wait_rows(&out.join("controller.csv"), 150, Duration::from_secs(120));
    kill9(find_pid("controller", &prefix).expect("controller pid"));
    let st = wait_limited(&mut sup, Duration::from_secs(240), "supervisor");
    assert!(
        !st.success(),
        "the supervisor must report the dead controller"
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["steps"], 901, "{s:#}");
    assert_eq!(s["collisions"], 0, "{s:#}");
    let p = read_json(&out.join("plant_summary.json"));
    assert_eq!(p["controller_lost"], true, "{p:#}");
    let rows = samples(&out.join("trajectory.csv"));
    let engaged = rows
        .iter()
        .position(|r| r.2 & 8 != 0)
        .expect("the failsafe never engaged");
    let speed = |x: &[f64]| (x[6] * x[6] + x[7] * x[7] + x[8] * x[8]).sqrt();
    let (t0, x0, _) = &rows[engaged];
    assert!(
        speed(x0) > 0.3,
        "not moving when the failsafe engaged: {x0:?}"
    );
    assert!(*t0 < 6.0, "engaged too late to settle: t = {t0}");
    // Every later sample on the failsafe, inside the map and within the braking distance.
    for (t, x, f) in &rows[engaged..rows.len() - 1] {
        assert!(f & 8 != 0, "t = {t}: not on the failsafe");
        assert!(
            x[0].abs() <= 24.0 && x[1].abs() <= 15.0 && (0.0..=20.0).contains(&x[2]),
            "t = {t}: left the map at {x:?}"
        );
        let d = (0..3).map(|i| (x[i] - x0[i]).powi(2)).sum::<f64>().sqrt();
        assert!(d < 4.0, "t = {t}: {d} m from the engage point");
    }
    // At rest: level, not rotating, not moving.
    let fin: Vec<f64> = p["final_state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(speed(&fin) < 0.1, "still moving: {fin:?}");
    assert!(
        fin[3].abs() < 0.02 && fin[4].abs() < 0.02,
        "not level: {fin:?}"
    );
    assert!(
        fin[9..12].iter().all(|w| w.abs() < 0.05),
        "rotating: {fin:?}"
    );
}

/// Realtime: the plant logs a dead controller once and records it, as lockstep does.
#[test]
fn realtime_plant_records_a_lost_controller() {
    ensure_binaries();
    let out = temp_out("fault-rt-ctrl");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[
            ("duration_s = 15.0", "duration_s = 5.0"),
            ("mode = \"lockstep\"", "mode = \"realtime\""),
        ],
    );
    let prefix = unique("fault-rt-ctrl");
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 4, Duration::from_secs(60));
    kill9(find_pid("controller", &prefix).expect("controller pid"));
    let st = wait_limited(&mut sup, Duration::from_secs(60), "supervisor");
    assert!(!st.success());
    let p = read_json(&out.join("plant_summary.json"));
    assert_eq!(p["mode"], "realtime", "{p:#}");
    assert_eq!(p["controller_lost"], true, "{p:#}");
    assert!(p["misses"].as_u64().unwrap_or(0) >= 3, "{p:#}");
    let log = std::fs::read_to_string(out.join("plant.log")).unwrap_or_default();
    assert_eq!(
        log.matches("controller process is dead").count(),
        1,
        "plant.log: {log}"
    );
}
