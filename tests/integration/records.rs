//! The records a run leaves, under faults: a record file that cannot be written ends
//! its process with the file named and the supervisor reports it; `kill -9` of the
//! sensor leaves `obstacles.csv` with complete rows only; the tools' stdout into a
//! closed pipe is not a panic.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::{
    Guarded, bin_dir, ensure_binaries, repo, scenario_copy, supervise, temp_out, unique,
    wait_limited,
};
use crate::support::{find_pid, kill9};

/// `controller.csv` is a symlink to /dev/full (every write fails with ENOSPC): the
/// controller exits non-zero with a message naming the file, and the supervisor fails
/// naming the controller.
#[test]
fn unwritable_record_ends_the_process_naming_the_file() {
    ensure_binaries();
    let out = temp_out("rec-full");
    let sc = scenario_copy(
        "ball_plate_t1",
        &out,
        &[("duration_s = 15.0", "duration_s = 3.0")],
    );
    std::os::unix::fs::symlink("/dev/full", out.join("controller.csv")).expect("symlink");
    let sup_log = out.join("supervise.stderr");
    let child = Command::new("bash")
        .arg(repo().join("scripts/supervise.sh"))
        .arg(&sc)
        .args(["--out", &out.display().to_string()])
        .args(["--prefix", &unique("rec-full"), "--no-build", "--quiet"])
        .env("CARGO_TARGET_DIR", bin_dir().parent().expect("target dir"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&sup_log).expect("log"))
        .spawn()
        .expect("start supervisor");
    let mut sup = Guarded(child);
    let st = wait_limited(&mut sup, Duration::from_secs(120), "supervisor");
    assert!(
        !st.success(),
        "the supervisor must report the failed controller"
    );
    let log = std::fs::read_to_string(out.join("controller.log")).expect("controller.log");
    assert!(
        log.contains("controller.csv") && log.contains("No space left on device"),
        "the controller's message must name the file: {log}"
    );
    assert!(!log.contains("panicked"), "{log}");
    let said = std::fs::read_to_string(&sup_log).expect("supervisor stderr");
    assert!(said.contains("controller"), "{said}");
}

/// Rows of `obstacles.csv` after the header; panics on a torn row: every row must end
/// with a newline and hold `seq,count,overflow` plus 4 numbers per sphere.
fn complete_rows(path: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(path).expect("obstacles.csv");
    assert!(
        text.ends_with('\n'),
        "torn last row: {:?}",
        text.lines().last()
    );
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let count: usize = f.get(1).and_then(|c| c.parse().ok()).expect("count");
            assert_eq!(f.len(), 3 + 4 * count, "torn row: {l}");
            assert!(f.iter().all(|v| v.parse::<f64>().is_ok()), "torn row: {l}");
            f[0].parse().expect("seq")
        })
        .collect()
}

/// `kill -9` of lidar-sim mid-run: `obstacles.csv` holds every scan answered up to the
/// kill as a complete row, consecutive in seq, and no partial row.
#[test]
fn killed_sensor_leaves_complete_obstacle_rows() {
    ensure_binaries();
    let out = temp_out("rec-lidar");
    let sc = scenario_copy(
        "uav_cluttered",
        &out,
        &[
            ("duration_s = 130.0", "duration_s = 2.0"),
            ("x0 = [-17.0, -12.0, 0.0,", "x0 = [-13.0, -7.0, 7.0,"),
        ],
    );
    let prefix = unique("rec-lidar");
    let mut sup = supervise(&sc, &out, &prefix);
    let csv = out.join("obstacles.csv");
    let t0 = Instant::now();
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 30 {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the sensor never answered"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    kill9(find_pid("lidar-sim", &prefix).expect("lidar pid"));
    let seqs = complete_rows(&csv);
    assert!(seqs.len() >= 29, "{} rows", seqs.len());
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "rows missing before the kill: {seqs:?}"
    );
    let st = wait_limited(&mut sup, Duration::from_secs(240), "supervisor");
    assert!(
        !st.success(),
        "the supervisor must report the killed sensor"
    );
    assert_eq!(complete_rows(&csv), seqs, "rows written after the kill");
}

/// Every tool's stdout into a pipe closed before it writes: no panic, exit 0.
#[test]
fn closed_stdout_is_not_a_panic() {
    ensure_binaries();
    let uav = repo().join("scenarios/uav_cluttered.toml");
    let uav = uav.display().to_string();
    let out = temp_out("rec-pipe");
    let cases: Vec<(&str, Vec<&str>)> = vec![
        ("controller", vec!["--scenario", &uav, "--check"]),
        ("plant-sim", vec!["--scenario", &uav, "--check"]),
        ("lidar-sim", vec!["--scenario", &uav, "--check"]),
        ("tmpc-report", vec!["--help"]),
    ];
    for (bin, args) in cases {
        let mut child = Command::new(bin_dir().join(bin))
            .args(&args)
            .current_dir(&out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        drop(child.stdout.take());
        let o = child.wait_with_output().expect("wait");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{bin}: {err}");
        assert!(o.status.success(), "{bin}: exit {:?}: {err}", o.status);
    }
}
