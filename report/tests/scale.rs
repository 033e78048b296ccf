//! `tmpc-report` on a long synthetic run: the summary and the pictures of 200 000
//! samples come out (the report is O(n log n) in the run length; no timing is asserted).
//! `run.mcap` is left out (`--no-mcap`; `tests/mcap.rs` covers it).
//! `TMPC_REPORT_SAMPLES` changes the length.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn samples() -> usize {
    std::env::var("TMPC_REPORT_SAMPLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200_000)
}

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../scenarios/{name}.toml"))
}

fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tmpc-report-scale-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create run dir");
    d
}

/// n samples of a state of `nx` entries whose first three follow `pos(k)`, with `nu`
/// inputs; one controller row per sample with `ny` outputs; a plant summary.
fn write_records(
    dir: &Path,
    n: usize,
    (nx, nu, ny): (usize, usize, usize),
    ts: f64,
    pos: impl Fn(usize) -> [f64; 3],
) {
    let mut t = String::from("t,kind,seq");
    (0..nx).for_each(|i| write!(t, ",x{i}").unwrap());
    (0..nu).for_each(|i| write!(t, ",u{i}").unwrap());
    t.push_str(",input_seq,flags,latency_us\n");
    let mut c = String::from("seq,t,status,solve_us,n_obstacles");
    (0..ny).for_each(|i| write!(c, ",y_a{i}").unwrap());
    (0..ny).for_each(|i| write!(c, ",target{i}").unwrap());
    c.push('\n');
    for k in 0..n {
        let p = pos(k);
        write!(t, "{},sample,{k}", k as f64 * ts).unwrap();
        for i in 0..nx {
            write!(t, ",{}", if i < 3 { p[i] } else { 0.0 }).unwrap();
        }
        (0..nu).for_each(|_| t.push_str(",0.1"));
        writeln!(t, ",{k},0,100.0").unwrap();
        write!(c, "{k},{:.6},optimal,50.0,1", k as f64 * ts).unwrap();
        (0..ny).for_each(|i| write!(c, ",{}", p[i.min(2)]).unwrap());
        (0..ny).for_each(|_| c.push_str(",0.5"));
        c.push('\n');
    }
    std::fs::write(dir.join("trajectory.csv"), t).expect("write trajectory.csv");
    std::fs::write(dir.join("controller.csv"), c).expect("write controller.csv");
    std::fs::write(dir.join("plant_summary.json"), "{\"misses\": 0}\n").expect("plant summary");
}

fn report(scenario: &Path, dir: &Path) -> Value {
    let st = Command::new(env!("CARGO_BIN_EXE_tmpc-report"))
        .arg("--scenario")
        .arg(scenario)
        .arg("--out")
        .arg(dir)
        .args(["--process", "plant-sim=0", "--no-mcap"])
        .output()
        .expect("run tmpc-report");
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json written");
    let v: Value = serde_json::from_str(&text).expect("summary.json is JSON");
    // Exit 0 when ok, 1 when not; never an error.
    let ok = v["ok"].as_bool().expect("ok is a bool");
    assert_eq!(st.status.code(), Some(if ok { 0 } else { 1 }), "{v:#}");
    v
}

#[test]
fn a_long_plate_run_is_summarized_and_drawn() {
    let n = samples();
    let dir = run_dir("plate");
    // A slow circle of radius 0.2 m on the plate (the exact plate clearance per sample).
    write_records(&dir, n, (8, 2, 2), 0.25, |k| {
        let a = k as f64 * 1e-3;
        [0.2 * a.cos(), 0.2 * a.sin(), 0.0]
    });
    let s = report(&scenario("ball_plate_t1"), &dir);
    assert_eq!(s["steps"], n);
    assert_eq!(s["collisions"], 0, "{s:#}");
    assert!(s["min_clearance_m"].as_f64().unwrap() > 0.0);
    for p in ["trajectory.png", "errors.png", "inputs.png"] {
        assert!(dir.join(p).is_file(), "{p} missing");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_long_uav_run_is_summarized_and_drawn() {
    let n = samples();
    let dir = run_dir("uav");
    // Back and forth at 15 m height, then through the floor for the last 10 samples.
    write_records(&dir, n, (12, 4, 4), 0.01, |k| {
        let z = if k + 10 >= n { -1.0 } else { 15.0 };
        [-20.0 + (k % 4000) as f64 * 0.01, -12.0, z]
    });
    let s = report(&scenario("uav_cluttered"), &dir);
    assert_eq!(s["steps"], n);
    assert_eq!(s["out_of_bounds"], 10, "{s:#}");
    assert_eq!(s["collisions"], 10, "{s:#}");
    assert_eq!(s["safe"], false);
    assert!(dir.join("obstacles.png").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `arrived` follows the records, and an unreached target fails `ok` only where the
/// scenario expects arrival (`run.expect_arrival`); it is always named in `reasons`.
#[test]
fn an_unreached_target_is_named_and_fails_only_when_arrival_is_expected() {
    let dir = run_dir("arrival");
    let text = std::fs::read_to_string(scenario("ball_plate_t1")).expect("scenario");
    let expecting = dir.join("expecting.toml");
    std::fs::write(
        &expecting,
        text.replace("[run]\n", "[run]\nexpect_arrival = true\n"),
    )
    .expect("write scenario");
    let reasons = |s: &Value| s["reasons"].to_string();
    // Held on the target (0.5, 0.5) of the controller rows for the whole run.
    write_records(&dir, 100, (8, 2, 2), 0.25, |_| [0.5, 0.5, 0.0]);
    let s = report(&expecting, &dir);
    assert_eq!(s["arrived"], true, "{s:#}");
    assert!(!reasons(&s).contains("target not reached"), "{s:#}");
    // Held 0.3 m away from it.
    write_records(&dir, 100, (8, 2, 2), 0.25, |_| [0.2, 0.5, 0.0]);
    let s = report(&scenario("ball_plate_t1"), &dir);
    assert_eq!(s["arrived"], false, "{s:#}");
    assert!(reasons(&s).contains("target not reached"), "{s:#}");
    assert_eq!(
        s["ok"], s["safe"],
        "without expect_arrival, arrival does not decide ok: {s:#}"
    );
    let s = report(&expecting, &dir);
    assert_eq!(s["ok"], false, "{s:#}");
    assert!(reasons(&s).contains("run.expect_arrival"), "{s:#}");
    let _ = std::fs::remove_dir_all(&dir);
}
