//! `controller --check` from the command line: a scenario that would crash or never
//! finish is refused with the field and the value named; a closed stdout is not a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `uav_cluttered.toml` with `from` replaced by `to`, written next to the reference
/// (so the map path resolves) under a unique name.
fn variant(tag: &str, from: &str, to: &str) -> PathBuf {
    let src = repo().join("scenarios/uav_cluttered.toml");
    let text = std::fs::read_to_string(&src).expect("read scenario");
    assert!(text.contains(from), "`{from}` not in the scenario");
    let dir = std::env::temp_dir().join(format!("ctrl-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let maps = repo().join("scenarios/maps");
    let text = text
        .replace(from, to)
        .replace("map = \"maps/", &format!("map = \"{}/", maps.display()));
    let path = dir.join("uav_cluttered.toml");
    std::fs::write(&path, text).expect("write scenario");
    path
}

#[test]
fn check_refuses_what_would_not_finish_naming_the_field() {
    for (tag, from, to, field, value) in [
        (
            "duration",
            "duration_s = 130.0",
            "duration_s = 1e9",
            "run.duration_s",
            "1000000000",
        ),
        (
            "timeout",
            "seed = 1",
            "seed = 1\nlockstep_timeout_ms = 1e300",
            "run.lockstep_timeout_ms",
            "1e300",
        ),
        (
            "horizon",
            "horizon = 50",
            "horizon = 2000",
            "controller.horizon",
            "2000",
        ),
        (
            "substeps",
            "substeps = 2",
            "substeps = 10000",
            "plant.substeps",
            "10000",
        ),
        (
            "rate",
            "rate_hz = 100.0",
            "rate_hz = 1e-300",
            "sensor.rate_hz",
            "1e-300",
        ),
    ] {
        let sc = variant(tag, from, to);
        let out = Command::new(env!("CARGO_BIN_EXE_controller"))
            .arg("--scenario")
            .arg(&sc)
            .arg("--check")
            .output()
            .expect("run controller --check");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{tag}: accepted");
        assert!(err.contains(field) && err.contains(value), "{tag}: {err}");
        assert!(!err.contains("panicked"), "{tag}: {err}");
        let _ = std::fs::remove_dir_all(sc.parent().expect("dir"));
    }
}

#[test]
fn check_into_a_closed_pipe_does_not_panic() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_controller"))
        .arg("--scenario")
        .arg(repo().join("scenarios/uav_cluttered.toml"))
        .arg("--check")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn controller --check");
    // Close the reading end before the design is done: every write meets EPIPE.
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success(), "exit {:?}: {err}", out.status);
}
