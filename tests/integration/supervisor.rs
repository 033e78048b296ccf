//! The supervisor (`scripts/supervise.sh` → `tmpc-supervise`) off the happy path:
//! a closed stderr, a SIGKILL of the supervisor, a process that never starts, an
//! indented `plant.command`, an unusable `--out`, and a controller restart that keeps
//! the failed instance's records. Every test has its own prefix and output dir.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::support::{
    Guarded, ensure_binaries, find_pid, kill9, read_json, rows, scenario_copy, supervise,
    supervise_command, temp_out, unique, wait_limited, wait_rows,
};

/// The processes of a run with `prefix` that are still alive.
fn alive(prefix: &str) -> Vec<&'static str> {
    ["controller", "lidar-sim", "plant-sim"]
        .into_iter()
        .filter(|exe| find_pid(exe, prefix).is_some())
        .collect()
}

fn ready_files(out: &Path) -> Vec<String> {
    std::fs::read_dir(out)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(".ready-"))
                .collect()
        })
        .unwrap_or_default()
}

fn process_code(s: &serde_json::Value, name: &str) -> serde_json::Value {
    s["processes"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["name"] == name))
        .map(|p| p["code"].clone())
        .unwrap_or_else(|| panic!("no process {name} in {s:#}"))
}

/// A stderr (and stdout) whose reader is gone before the first message: the supervisor
/// must not die of SIGPIPE/EPIPE; the run finishes, the summary is written, nobody is left.
#[test]
fn closed_stderr_does_not_stop_the_run() {
    ensure_binaries();
    let out = temp_out("sup-pipe");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[("duration_s = 15.0", "duration_s = 30.0")],
    );
    let prefix = unique("sup-pipe");
    let mut cmd = supervise_command(&sc, &out, &prefix, false);
    cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut sup = Guarded(cmd.spawn().expect("start supervisor"));
    // Close the read ends: every write of the supervisor now fails with EPIPE.
    drop(sup.0.stdout.take());
    drop(sup.0.stderr.take());
    let st = wait_limited(&mut sup, Duration::from_secs(120), "supervisor");
    let s = read_json(&out.join("summary.json"));
    assert!(st.success(), "supervisor exit {st:?}; summary: {s:#}");
    assert_eq!(s["ok"], true, "{s:#}");
    assert_eq!(s["steps"], 121, "{s:#}");
    assert!(
        alive(&prefix).is_empty(),
        "left running: {:?}",
        alive(&prefix)
    );
    let log = std::fs::read_to_string(out.join("supervisor.log")).unwrap_or_default();
    assert!(log.contains("started plant"), "supervisor.log: {log}");
}

/// SIGKILL to the supervisor: its children die with it (parent-death signal), and no
/// `.ready-*` file is left (each is removed as soon as its process is seen ready).
#[test]
fn sigkill_of_the_supervisor_takes_its_children_along() {
    ensure_binaries();
    let out = temp_out("sup-kill");
    let sc = scenario_copy(
        "uav_cluttered",
        &out,
        &[("duration_s = 130.0", "duration_s = 60.0")],
    );
    let prefix = unique("sup-kill");
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 20, Duration::from_secs(120));
    assert_eq!(alive(&prefix), ["controller", "lidar-sim", "plant-sim"]);
    kill9(sup.id());
    let _ = sup.wait();
    let t0 = Instant::now();
    while !alive(&prefix).is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "still running 5 s after the supervisor was killed: {:?}",
            alive(&prefix)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(ready_files(&out).is_empty(), "{:?}", ready_files(&out));
}

/// A plant command that cannot be executed: the plant is reported as never started
/// (not as a made-up exit code), and the others are stopped.
#[test]
fn a_plant_that_cannot_start_is_reported_as_never_started() {
    ensure_binaries();
    let out = temp_out("sup-never");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[("[plant]\n", "[plant]\ncommand = [\"./no-such-plant\"]\n")],
    );
    let prefix = unique("sup-never");
    let mut sup = supervise(&sc, &out, &prefix);
    let st = wait_limited(&mut sup, Duration::from_secs(60), "supervisor");
    assert!(!st.success());
    let s = read_json(&out.join("summary.json"));
    assert_eq!(process_code(&s, "plant"), serde_json::Value::Null, "{s:#}");
    assert_eq!(process_code(&s, "controller"), 0, "{s:#}");
    let reasons = s["reasons"].to_string();
    assert!(reasons.contains("plant never started"), "{reasons}");
    assert!(alive(&prefix).is_empty());
    assert!(ready_files(&out).is_empty());
}

/// `command = [...]` indented under `[plant]` is valid TOML: that command runs (it
/// leaves a marker and exits 3), not plant-sim.
#[test]
fn an_indented_plant_command_is_run() {
    ensure_binaries();
    let out = temp_out("sup-indent");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[(
            "[plant]\n",
            "[plant]\n    command = [\"sh\", \"-c\", \"echo \\\"$TMPC_RUN_TOKEN\\\" > plant-marker; exit 3\"]\n",
        )],
    );
    let prefix = unique("sup-indent");
    let mut sup = supervise(&sc, &out, &prefix);
    let st = wait_limited(&mut sup, Duration::from_secs(60), "supervisor");
    assert!(!st.success());
    // It ran in the scenario's folder (the output dir here), with the run token.
    let marker = std::fs::read_to_string(out.join("plant-marker")).expect("the command ran");
    let token: u64 = marker
        .trim()
        .parse()
        .expect("TMPC_RUN_TOKEN is a decimal u64");
    assert_ne!(token, 0);
    assert!(
        !out.join("trajectory.csv").exists(),
        "plant-sim ran instead"
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(process_code(&s, "plant"), 3, "{s:#}");
}

/// An `--out` that is a file, lies under a file, or is a directory nobody can write
/// (`/proc`, even for root) is refused with exit 2 before anything starts or is written.
#[test]
fn an_unusable_out_is_refused_before_anything_starts() {
    ensure_binaries();
    let base = temp_out("sup-out");
    let sc = scenario_copy("ball_plate_t1", &base, &[]);
    let file = base.join("not-a-dir");
    std::fs::write(&file, "keep\n").expect("write");
    let listing = || {
        let mut v: Vec<String> = std::fs::read_dir(&base)
            .expect("list")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    let before = listing();
    for bad in [
        file.clone(),
        file.join("sub"),
        Path::new("/proc").to_path_buf(),
    ] {
        let prefix = unique("sup-out");
        let mut cmd = supervise_command(&sc, &bad, &prefix, false);
        cmd.stderr(Stdio::piped());
        let mut sup = Guarded(cmd.spawn().expect("start supervisor"));
        let st = wait_limited(&mut sup, Duration::from_secs(30), "supervisor");
        let mut err = String::new();
        if let Some(mut e) = sup.0.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut e, &mut err);
        }
        assert_eq!(st.code(), Some(2), "--out {}: {st:?}, {err}", bad.display());
        assert!(err.contains("--out"), "{err}");
        assert!(alive(&prefix).is_empty());
    }
    assert_eq!(listing(), before, "something was written next to --out");
    assert_eq!(
        std::fs::read_to_string(&file).ok().as_deref(),
        Some("keep\n")
    );
}

/// `run.restart = "on_failure"` and the controller killed mid-run: the failed
/// instance's rows are kept in controller.failed1.csv, from seq 0 without gaps.
#[test]
fn a_restarted_controller_keeps_the_failed_instance_records() {
    ensure_binaries();
    let out = temp_out("sup-restart");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[(
            "duration_s = 15.0",
            "duration_s = 300.0\nrestart = \"on_failure\"\nmax_restarts = 1",
        )],
    );
    let prefix = unique("sup-restart");
    let mut sup = supervise(&sc, &out, &prefix);
    wait_rows(&out.join("controller.csv"), 12, Duration::from_secs(90));
    let pid = find_pid("controller", &prefix).expect("controller pid");
    kill9(pid);
    let n_at_kill = rows(&out.join("controller.csv"));
    let st = wait_limited(&mut sup, Duration::from_secs(180), "supervisor");
    assert!(!st.success(), "a failure with restart is still reported");
    let kept = out.join("controller.failed1.csv");
    let text = std::fs::read_to_string(&kept).expect("controller.failed1.csv kept");
    let seqs: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .next()
                .and_then(|s| s.parse().ok())
                .expect("seq")
        })
        .collect();
    assert!(
        seqs.len() >= n_at_kill,
        "{} rows kept, {n_at_kill} at the kill",
        seqs.len()
    );
    assert!(
        seqs.iter().enumerate().all(|(i, s)| *s == i as u64),
        "rows of the failed instance missing or out of order"
    );
    let s = read_json(&out.join("summary.json"));
    assert!(s["reasons"].to_string().contains("controller#1"), "{s:#}");
    assert!(alive(&prefix).is_empty());
    assert!(ready_files(&out).is_empty());
}
