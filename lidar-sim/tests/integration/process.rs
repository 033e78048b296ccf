//! The lidar process over iceoryx2: lockstep answers every state (and duplicates), realtime
//! scans on its timer from the newest state, FINAL and SIGTERM end the run with records.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::Scenario;
use common::msg::{ObstacleSet, State};
use common::scenario::RunMode;
use common::topics::{ObstacleTopic, Receiver, Sender, StateTopic, create_node};
use lidar_sim::node::{RunOptions, run};
use lidar_sim::{RunSummary, Sensor, position_from_state};

use crate::support::scenario_path;

fn scenario() -> Scenario {
    crate::support::load("uav_cluttered.toml")
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lidar-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// States along the start → goal line (12 states, x0 = start).
fn states(sc: &Scenario) -> Vec<State> {
    let x0 = sc.plant.x0.clone();
    let goal = &sc.controller.target;
    (0..12u64)
        .map(|k| {
            let s = k as f64 / 11.0;
            let mut x = x0.clone();
            for i in 0..3 {
                x[i] = x0[i] + s * (goal[i] - x0[i]);
            }
            State::new(k, k * 10_000_000, &x)
        })
        .collect()
}

/// Publishes `s` (re-publishing every 100 ms, as the plant does) until a set with `seq` arrives.
fn exchange(tx: &Sender<StateTopic>, rx: &Receiver<ObstacleTopic>, s: &State) -> ObstacleSet {
    let t0 = Instant::now();
    let mut last_send = None::<Instant>;
    loop {
        if last_send.is_none_or(|t| t.elapsed() > Duration::from_millis(100)) {
            tx.send(s).expect("send state");
            last_send = Some(Instant::now());
        }
        let mut got = None;
        rx.for_each(|o| {
            if o.seq == s.seq {
                got = Some(*o);
            }
        })
        .expect("receive");
        if let Some(o) = got {
            return o;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no answer to state {}",
            s.seq
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn spawn(sc: Scenario, opts: RunOptions) -> std::thread::JoinHandle<anyhow::Result<RunSummary>> {
    std::thread::spawn(move || run(&sc, &opts))
}

#[test]
fn lockstep_answers_every_state_and_ends_on_final() {
    let sc = scenario();
    let out = out_dir("lockstep");
    let prefix = format!("test/lidar-lockstep-{}", std::process::id());
    let lidar = spawn(
        sc.clone(),
        RunOptions {
            prefix: prefix.clone(),
            out_dir: out.clone(),
            node_name: "lidar-test-lockstep".into(),
            token: common::RunToken::NONE,
        },
    );
    let node = create_node("lidar-test-plant-lockstep").expect("node");
    let tx = Sender::<StateTopic>::open(&node, &prefix).expect("state sender");
    let rx = Receiver::<ObstacleTopic>::open(&node, &prefix).expect("obstacle receiver");

    // Independent expectation: the same sensor in-process.
    let cfg = sc.sensor.clone().expect("sensor");
    let map = common::Map::load(&sc.resolve(&cfg.map)).expect("map");
    let mut reference = Sensor::from_config(&map, &cfg, sc.run.seed).expect("sensor");

    let mut seen_any = 0;
    let list = states(&sc);
    for s in &list {
        let got = exchange(&tx, &rx, s);
        got.check().expect("valid set");
        let mut want = ObstacleSet::default();
        let p = position_from_state(s, cfg.position_indices).expect("position");
        reference.scan(p, s.seq, &mut want);
        assert_eq!(got.valid(), want.valid(), "seq {}", s.seq);
        assert_eq!(got.overflow, want.overflow);
        seen_any += got.count;
    }
    assert!(
        seen_any > 0,
        "the line passes obstacles; something must be seen"
    );
    // A duplicate of the last state is answered again with the same content.
    let dup = exchange(&tx, &rx, &list[list.len() - 1]);
    assert_eq!(dup.seq, list[list.len() - 1].seq);
    let mut fin = list[list.len() - 1];
    fin.seq += 1;
    fin.flags |= State::FLAG_FINAL;
    tx.send(&fin).expect("final");
    let summary = lidar.join().expect("thread").expect("run ok");
    assert!(summary.final_seen);
    assert_eq!(summary.rays_per_scan, 180 * 89 + 2);
    assert!(summary.scans >= list.len() as u64);
    assert!(summary.duplicates >= 1);
    let csv = std::fs::read_to_string(out.join("obstacles.csv")).expect("csv");
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows[0], "seq,count,overflow,cx,cy,cz,r");
    // One row per distinct state answered, each `seq,count,overflow` + 4 numbers per sphere.
    assert_eq!(rows.len() - 1, summary.scans as usize);
    for r in &rows[1..] {
        let f: Vec<&str> = r.split(',').collect();
        let count: usize = f[1].parse().expect("count");
        assert_eq!(f.len(), 3 + 4 * count, "{r}");
    }
    let js: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("lidar_summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(js["scans"].as_u64(), Some(summary.scans));
    assert!(js["scan_time"]["p50_us"].as_f64().is_some());
}

#[test]
fn realtime_scans_newest_state_on_timer() {
    let mut sc = scenario();
    sc.run.mode = RunMode::Realtime;
    let out = out_dir("realtime");
    let prefix = format!("test/lidar-realtime-{}", std::process::id());
    let lidar = spawn(
        sc.clone(),
        RunOptions {
            prefix: prefix.clone(),
            out_dir: out.clone(),
            node_name: "lidar-test-realtime".into(),
            token: common::RunToken::NONE,
        },
    );
    let node = create_node("lidar-test-plant-realtime").expect("node");
    let tx = Sender::<StateTopic>::open(&node, &prefix).expect("state sender");
    let rx = Receiver::<ObstacleTopic>::open(&node, &prefix).expect("obstacle receiver");
    let list = states(&sc);
    for s in &list[..3] {
        let got = exchange(&tx, &rx, s);
        assert_eq!(got.seq, s.seq);
    }
    // Without new states the timer keeps re-sending the newest state's set.
    std::thread::sleep(Duration::from_millis(100));
    let mut fin = list[3];
    fin.flags |= State::FLAG_FINAL;
    tx.send(&fin).expect("final");
    let summary = lidar.join().expect("thread").expect("run ok");
    assert!(summary.final_seen);
    assert_eq!(summary.run_mode, "realtime");
    assert!(summary.scans >= 3);
    assert!(
        summary.duplicates > 0,
        "ticks without a new state re-send the cached set"
    );
}

#[test]
fn binary_check_and_sigterm() {
    let exe = env!("CARGO_BIN_EXE_lidar-sim");
    let ok = std::process::Command::new(exe)
        .args(["--check", "--scenario"])
        .arg(scenario_path("uav_cluttered.toml"))
        .output()
        .expect("run");
    assert!(ok.status.success());
    assert_eq!(
        String::from_utf8_lossy(&ok.stdout).trim(),
        "OK uav_cluttered"
    );
    let bad = std::process::Command::new(exe)
        .args(["--check", "--scenario"])
        .arg(scenario_path("fixtures/invalid-sensor-range.toml"))
        .output()
        .expect("run");
    assert!(!bad.status.success());

    let out = out_dir("sigterm");
    let mut child = std::process::Command::new(exe)
        .arg("--scenario")
        .arg(scenario_path("uav_cluttered.toml"))
        .args([
            "--prefix",
            &format!("test/lidar-sigterm-{}", std::process::id()),
        ])
        .arg("--out")
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    // Wait until it is up (it creates obstacles.csv before entering the loop).
    let t0 = Instant::now();
    while !out.join("obstacles.csv").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "lidar-sim did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: signalling our own child by its pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().expect("wait");
    assert!(status.success(), "exit status {status:?}");
    let js: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("lidar_summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(js["final_seen"].as_bool(), Some(false));
}
