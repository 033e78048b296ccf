//! `tmpc-report` end to end on hand-written records: the keys it computes, nearest-rank
//! timing percentiles, `null` for an empty sample set, and its exit status.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ball_plate_t1.toml")
}

fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tmpc-report-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create run dir");
    d
}

/// Three samples (ball-on-plate: 8 states, 2 inputs) at t = 0, 0.25, 0.5 s with loop
/// latencies 10, 20, 30 µs, answered by controller steps with solve times 5, 7, 9 µs.
fn write_records(dir: &Path, controller_rows: bool) {
    let mut traj =
        String::from("t,kind,seq,x0,x1,x2,x3,x4,x5,x6,x7,u0,u1,input_seq,flags,latency_us\n");
    for (k, lat) in [10.0, 20.0, 30.0].iter().enumerate() {
        let t = k as f64 * 0.25;
        traj.push_str(&format!(
            "{t},sample,{k},0,-0.5,0,0,0,0,0,0,0,0,{k},0,{lat:.1}\n"
        ));
    }
    std::fs::write(dir.join("trajectory.csv"), traj).expect("write trajectory.csv");
    let mut ctrl = String::from("seq,t,status,solve_us,n_obstacles,y_a0,y_a1,target0,target1\n");
    if controller_rows {
        for (k, solve) in [5.0, 7.0, 9.0].iter().enumerate() {
            let t = k as f64 * 0.25;
            ctrl.push_str(&format!(
                "{k},{t:.6},optimal,{solve:.1},0,0,-0.5,-0.85,0.60\n"
            ));
        }
    }
    std::fs::write(dir.join("controller.csv"), ctrl).expect("write controller.csv");
}

fn report(dir: &Path) -> (i32, Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_tmpc-report"))
        .arg("--scenario")
        .arg(scenario())
        .arg("--out")
        .arg(dir)
        .args(["--process", "plant-sim=0", "--no-plots"])
        .output()
        .expect("run tmpc-report");
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json written");
    let v: Value = serde_json::from_str(&text).expect("summary.json is JSON");
    (out.status.code().expect("exit code"), v)
}

#[test]
fn help_says_what_it_does() {
    let out = Command::new(env!("CARGO_BIN_EXE_tmpc-report"))
        .arg("--help")
        .output()
        .expect("run tmpc-report --help");
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("Usage: tmpc-report"), "{help}");
    assert!(
        help.contains("summary.json") && help.contains("pictures"),
        "{help}"
    );
}

#[test]
fn summary_of_a_short_run() {
    let dir = run_dir("short");
    write_records(&dir, true);
    let (code, s) = report(&dir);
    // The run stopped at 0.5 s of its 15 s: not ok, exit status 1.
    assert_eq!(code, 1, "{s}");
    assert_eq!(s["ok"], false);
    assert!(
        s["reasons"][0]
            .as_str()
            .unwrap()
            .contains("before its duration"),
        "{s}"
    );
    assert_eq!(s["steps"], 3);
    assert_eq!(s["sim_time_s"], 0.5);
    assert_eq!(s["collisions"], 0);
    assert_eq!(s["processes"][0]["name"], "plant-sim");
    // Nearest rank of 3 samples: p50 is the 2nd, p90 / p99 / max the 3rd.
    let solve = &s["solve_us"];
    assert_eq!(
        (&solve["n"], &solve["p50"], &solve["p90"], &solve["max"]),
        (
            &Value::from(3),
            &Value::from(7.0),
            &Value::from(9.0),
            &Value::from(9.0)
        )
    );
    assert_eq!(s["loop_latency_us"]["p50"], 20.0);
    // Overhead = latency − solve of the answered step: 5, 13, 21.
    assert_eq!(s["loop_overhead_us"]["p50"], 13.0);
    assert_eq!(s["loop_overhead_us"]["max"], 21.0);
    // The target in force is the controller's.
    assert_eq!(s["target"], serde_json::json!([-0.85, 0.6]));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_controller_steps_give_null_percentiles() {
    let dir = run_dir("empty");
    write_records(&dir, false);
    let (code, s) = report(&dir);
    assert_eq!(code, 1, "{s}");
    assert_eq!(s["solve_us"], Value::Null);
    assert_eq!(s["loop_overhead_us"], Value::Null);
    assert_eq!(s["loop_latency_us"]["n"], 3);
    let _ = std::fs::remove_dir_all(&dir);
}
