//! Multi-process smoke tests: the built `plant-sim` binary against a controller
//! played by this test process over iceoryx2 (unique prefix per test).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::msg::{Input, InputStatus, State};
use common::topics::{InputTopic, Receiver, Sender, StateTopic, create_node};
use plant_sim::record::TrajectoryWriter;
use plant_sim::run::{Link, LockstepConfig, RunError, Wake, run_lockstep};
use plant_sim::sim::Simulator;

const SCENARIO: &str = r#"
[run]
duration_s = DURATION
mode = "MODE"
seed = 3
lockstep_timeout_ms = 2000.0

[plant]
model = "linear"
x0 = [0.5, 0.0]
substeps = 4

[plant.linear]
a = [[0.0, 1.0], [0.0, 0.0]]
b = [[0.0], [1.0]]
c = [[1.0, 0.0]]
u_min = [-1.0]
u_max = [1.0]

[controller]
ts = TS
horizon = 10
q = [1.0, 1.0]
r = [0.1]
kappa = [100.0]
lambda = 0.99
x_min = [-5.0, -5.0]
x_max = [5.0, 5.0]
target = [0.0]
"#;

fn scenario_file(test: &str, mode: &str, duration: f64, ts: f64) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("plant-sim-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = SCENARIO
        .replace("DURATION", &format!("{duration:?}"))
        .replace("MODE", mode)
        .replace("TS", &format!("{ts:?}"));
    let path = dir.join(format!("{test}.toml"));
    std::fs::write(&path, text).unwrap();
    (path, dir.join("out"))
}

/// Removes the test's temp folder (on success only, so failures can be inspected).
fn cleanup(out: &std::path::Path) {
    if let Some(dir) = out.parent() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn spawn(scenario: &PathBuf, prefix: &str, out: &PathBuf) -> Child {
    Command::new(env!("CARGO_BIN_EXE_plant-sim"))
        .arg("--scenario")
        .arg(scenario)
        .arg("--prefix")
        .arg(prefix)
        .arg("--out")
        .arg(out)
        .env("IOX2_LOG_LEVEL", "Error")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap()
}

fn wait_exit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("plant-sim did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The test's control law (saturates at the start: |u| ≤ 1).
fn law(x: &[f64]) -> f64 {
    -3.0 * x[0] - 2.5 * x[1]
}

/// Plays the controller: answers every state k with Input seq = k until FINAL.
fn answer_until_final(prefix: &str, limit: Duration) -> Vec<u64> {
    let node = create_node("plant-sim-test").unwrap();
    let rx = Receiver::<StateTopic>::open(&node, prefix).unwrap();
    let tx = Sender::<InputTopic>::open(&node, prefix).unwrap();
    let start = Instant::now();
    let mut seen = vec![];
    loop {
        assert!(start.elapsed() < limit, "no FINAL state within {limit:?}");
        let _ = rx.listener().timed_wait(|_| {}, Duration::from_millis(50));
        if let Some(s) = rx.latest().unwrap() {
            if s.flags & State::FLAG_FINAL != 0 {
                seen.push(s.seq);
                return seen;
            }
            if seen.last() != Some(&s.seq) {
                seen.push(s.seq);
            }
            let mut inp = Input::new(s.seq, &[law(s.values())], InputStatus::Optimal);
            inp.state_stamp_ns = s.stamp_ns;
            tx.send(&inp).unwrap();
        }
    }
}

struct LawLink(Vec<Input>);
impl Link for LawLink {
    fn publish(&mut self, s: &mut State) -> Result<(), RunError> {
        self.0
            .push(Input::new(s.seq, &[law(s.values())], InputStatus::Optimal));
        Ok(())
    }
    fn wait(&mut self, _t: Duration) -> Result<Wake, RunError> {
        Ok(Wake::Ready)
    }
    fn drain(&mut self, f: &mut dyn FnMut(&Input)) -> Result<(), RunError> {
        self.0.drain(..).for_each(|i| f(&i));
        Ok(())
    }
}

/// Drops the latency column (wall-clock, not part of the trajectory).
fn strip_latency(csv: &str) -> Vec<String> {
    csv.lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
        .collect()
}

#[test]
fn lockstep_process_matches_the_in_process_run() {
    let (scn, out) = scenario_file("lockstep", "lockstep", 1.0, 0.1);
    let prefix = format!("tmpc-test/plant-lockstep-{}", std::process::id());
    let mut child = spawn(&scn, &prefix, &out);
    let seen = answer_until_final(&prefix, Duration::from_secs(20));
    let status = wait_exit(&mut child, Duration::from_secs(10));
    assert!(status.success(), "exit status {status:?}");
    assert_eq!(seen.last(), Some(&10));
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    // The same scenario in-process with the same law gives the same trajectory, bit for bit.
    let sc = common::Scenario::load(&scn).unwrap();
    let mut sim = Simulator::from_scenario(&sc).unwrap();
    let mut rec = TrajectoryWriter::new(Vec::new(), 2, 1).unwrap();
    let cfg = LockstepConfig::new(1.0, 2000.0);
    run_lockstep(&mut sim, &mut LawLink(vec![]), &mut rec, &cfg).unwrap();
    let reference = String::from_utf8(rec.into_inner()).unwrap();
    assert_eq!(strip_latency(&csv), strip_latency(&reference));
    assert_eq!(csv.lines().filter(|l| l.contains(",sample,")).count(), 11);
    assert_eq!(csv.lines().filter(|l| l.contains(",sub,")).count(), 30);
    // The first inputs saturate (|−3·0.5| > 1): flag 1 on sample 0.
    let row0 = csv.lines().nth(1).unwrap();
    assert!(row0.starts_with("0,sample,0,0.5,0,-1,0,1,"), "{row0}");
    assert!(!row0.ends_with(','), "latency recorded: {row0}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plant_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["steps"], 10);
    assert_eq!(summary["misses"], 0);
    assert_eq!(summary["end"], "duration");
    assert!(summary["saturations"].as_u64().unwrap() >= 1);
    assert!(summary["latency_us"]["n"].as_u64().unwrap() >= 10);
    cleanup(&out);
}

#[test]
fn realtime_process_runs_on_the_timer_and_records_jitter() {
    let (scn, out) = scenario_file("realtime", "realtime", 0.3, 0.01);
    let prefix = format!("tmpc-test/plant-realtime-{}", std::process::id());
    let mut child = spawn(&scn, &prefix, &out);
    let seen = answer_until_final(&prefix, Duration::from_secs(20));
    let status = wait_exit(&mut child, Duration::from_secs(10));
    assert!(status.success(), "exit status {status:?}");
    assert_eq!(seen.last(), Some(&30));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plant_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["steps"], 30);
    assert_eq!(summary["mode"], "realtime");
    let jit = &summary["jitter_us"];
    assert!(jit["n"].as_u64().unwrap() >= 1);
    assert!(jit["p50"].as_f64().unwrap() >= 0.0);
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| l.contains(",sample,")).count(), 31);
    cleanup(&out);
}

#[test]
fn sigterm_ends_the_run_cleanly_with_flushed_records() {
    let (scn, out) = scenario_file("sigterm", "lockstep", 100.0, 0.1);
    let prefix = format!("tmpc-test/plant-sigterm-{}", std::process::id());
    let node = create_node("plant-sim-test").unwrap();
    let rx = Receiver::<StateTopic>::open(&node, &prefix).unwrap();
    let mut child = spawn(&scn, &prefix, &out);
    // Wait for state 0 (the plant then waits ≥ 10 s for an input that never comes).
    let start = Instant::now();
    loop {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no state published"
        );
        let _ = rx.listener().timed_wait(|_| {}, Duration::from_millis(50));
        if rx.latest().unwrap().is_some() {
            break;
        }
    }
    // SAFETY: sending SIGTERM to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = wait_exit(&mut child, Duration::from_secs(5));
    assert!(status.success(), "exit status {status:?}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plant_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["end"], "signal");
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "header + the final sample row");
    cleanup(&out);
}

#[test]
fn check_flag_validates_without_ipc() {
    let (scn, out_dir) = scenario_file("check", "lockstep", 1.0, 0.1);
    let out = Command::new(env!("CARGO_BIN_EXE_plant-sim"))
        .args(["--check", "--scenario"])
        .arg(&scn)
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("OK "));
    let bad = Command::new(env!("CARGO_BIN_EXE_plant-sim"))
        .args(["--check", "--scenario"])
        .arg(crate::support::scenario_path(
            "fixtures/invalid-x0-dim.toml",
        ))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("plant.x0"));
    assert!(!out_dir.exists(), "--check writes nothing");
    cleanup(&out_dir);
}

#[test]
fn sigint_stops_a_running_lockstep_loop_with_flushed_records() {
    let (scn, out) = scenario_file("sigint", "lockstep", 1000.0, 0.1);
    let prefix = format!("tmpc-test/plant-sigint-{}", std::process::id());
    let node = create_node("plant-sim-test").unwrap();
    let rx = Receiver::<StateTopic>::open(&node, &prefix).unwrap();
    let tx = Sender::<InputTopic>::open(&node, &prefix).unwrap();
    let mut child = spawn(&scn, &prefix, &out);
    let start = Instant::now();
    let mut signalled = false;
    let mut last_seq;
    // Answer promptly (so the plant rarely blocks); interrupt once state 20 is seen.
    loop {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "plant did not stop"
        );
        let _ = rx.listener().timed_wait(|_| {}, Duration::from_millis(20));
        if let Some(s) = rx.latest().unwrap() {
            last_seq = s.seq;
            if s.flags & State::FLAG_FINAL != 0 {
                break;
            }
            let mut inp = Input::new(s.seq, &[law(s.values())], InputStatus::Optimal);
            inp.state_stamp_ns = s.stamp_ns;
            tx.send(&inp).unwrap();
            if s.seq >= 20 && !signalled {
                // SAFETY: sending SIGINT to our own child process.
                unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
                signalled = true;
            }
        }
    }
    let status = wait_exit(&mut child, Duration::from_secs(5));
    assert!(status.success(), "exit status {status:?}");
    assert!(last_seq < 10_000, "stopped early, at {last_seq}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plant_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["end"], "signal");
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let samples = csv.lines().filter(|l| l.contains(",sample,")).count() as u64;
    assert_eq!(
        samples,
        summary["steps"].as_u64().unwrap() + 1,
        "every step flushed plus the final row"
    );
    cleanup(&out);
}
