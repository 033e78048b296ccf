//! Helpers shared by the integration tests: locating the release binaries,
//! unique iceoryx2 prefixes and output dirs, bounded waits.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `target/<profile>`: where cargo put the workspace's binaries for this very test
/// build (the test executable itself runs from `target/<profile>/deps`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("path of the test executable");
    exe.parent()
        .and_then(Path::parent)
        .expect("the test executable lies in target/<profile>/deps")
        .to_path_buf()
}

/// Newest modification time of the workspace's sources (`*.rs`, `Cargo.toml`).
fn newest_source() -> std::time::SystemTime {
    fn walk(dir: &Path, newest: &mut std::time::SystemTime) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name();
            if p.is_dir() {
                if name != "target" && name != ".git" && name != "runs" {
                    walk(&p, newest);
                }
            } else if (p.extension().is_some_and(|x| x == "rs") || name == "Cargo.toml")
                && let Ok(t) = e.metadata().and_then(|m| m.modified())
            {
                *newest = (*newest).max(t);
            }
        }
    }
    let mut newest = std::time::SystemTime::UNIX_EPOCH;
    walk(&repo(), &mut newest);
    newest
}

/// Makes sure the release binaries the supervisor needs exist and are not older than
/// the sources (`CARGO_BIN_EXE_*` only covers this package). `cargo test --workspace
/// --release` builds them all (every process crate has integration tests), so CI never
/// rebuilds here; a stale local tree gets one `cargo build`.
pub fn ensure_binaries() {
    static ONCE: Mutex<bool> = Mutex::new(false);
    let mut done = ONCE.lock().unwrap_or_else(|e| e.into_inner());
    if *done {
        return;
    }
    let dir = bin_dir();
    assert!(
        dir.ends_with("release"),
        "the supervisor runs release binaries; run the tests with --release ({})",
        dir.display()
    );
    let newest = newest_source();
    let stale: Vec<&str> = [
        "controller",
        "plant-sim",
        "lidar-sim",
        "tmpc-report",
        "tmpc-supervise",
        "tmpc-campaign",
    ]
    .into_iter()
    .filter(|b| {
        std::fs::metadata(dir.join(b))
            .and_then(|m| m.modified())
            .map_or(true, |t| t < newest)
    })
    .collect();
    if !stale.is_empty() {
        eprintln!("building release binaries (missing or stale: {stale:?})");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let target = dir.parent().expect("target dir");
        let st = Command::new(cargo)
            .args(["build", "--release", "--workspace", "--bins", "-q"])
            .current_dir(repo())
            .env("CARGO_TARGET_DIR", target)
            .status()
            .expect("run cargo build");
        assert!(
            st.success(),
            "cargo build --release --workspace --bins failed"
        );
    }
    *done = true;
}

pub fn unique(name: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("tmpc-test/{name}/{}/{nanos}", std::process::id())
}

pub fn temp_out(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(unique(name).replace('/', "-"));
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// Waits for `child` at most `limit`; on timeout panics, and the guard's drop stops
/// the process (SIGTERM, so a supervisor stops its children; then SIGKILL).
pub fn wait_limited(child: &mut Guarded, limit: Duration, what: &str) -> ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(st) = child.try_wait().expect("wait for child") {
            return st;
        }
        assert!(
            start.elapsed() <= limit,
            "{what} did not finish within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Writes a copy of a reference scenario with `edits` applied, its map path made absolute.
pub fn scenario_copy(name: &str, out: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let src = controller::testing::scenario_path(&format!("{name}.toml"));
    let mut text = std::fs::read_to_string(&src).expect("read scenario");
    let maps = controller::testing::scenario_path("maps");
    text = text.replace("map = \"maps/", &format!("map = \"{}/", maps.display()));
    for (a, b) in edits {
        assert!(text.contains(a), "edit `{a}` does not apply to {name}");
        text = text.replace(a, b);
    }
    let dst = out.join(format!("{name}.toml"));
    std::fs::write(&dst, text).expect("write scenario copy");
    dst
}

/// A child process stopped when dropped, so a failing test (a panic while it runs)
/// leaves no supervisor, plant, controller or sensor behind to load the machine for
/// the tests after it. SIGTERM first (the supervisor forwards it to its children),
/// then SIGKILL after 3 s.
pub struct Guarded(pub Child);

impl std::ops::Deref for Guarded {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Guarded {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for Guarded {
    fn drop(&mut self) {
        if !matches!(self.0.try_wait(), Ok(None)) {
            return;
        }
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            if !matches!(self.0.try_wait(), Ok(None)) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `scripts/supervise.sh SCENARIO --out OUT --prefix P --no-build [--quiet]` on this
/// build's binaries, its stdout and stderr discarded.
pub fn supervise_command(scenario: &Path, out: &Path, prefix: &str, quiet: bool) -> Command {
    let mut cmd = Command::new("bash");
    cmd.arg(repo().join("scripts/supervise.sh"))
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--prefix", prefix, "--no-build"])
        .env("CARGO_TARGET_DIR", bin_dir().parent().expect("target dir"))
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if quiet {
        cmd.arg("--quiet");
    }
    cmd
}

pub fn supervise(scenario: &Path, out: &Path, prefix: &str) -> Guarded {
    supervise_env(scenario, out, prefix, &[])
}

/// [`supervise`] with extra environment variables for the supervisor and its children.
pub fn supervise_env(scenario: &Path, out: &Path, prefix: &str, env: &[(&str, &str)]) -> Guarded {
    Guarded(
        supervise_command(scenario, out, prefix, true)
            .envs(env.iter().copied())
            .spawn()
            .expect("start supervisor"),
    )
}

/// Pid of the process whose executable is `exe` and whose arguments contain `prefix`.
pub fn find_pid(exe: &str, prefix: &str) -> Option<u32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args
            .first()
            .is_some_and(|a| a.ends_with(&format!("/{exe}")))
            && args.iter().any(|a| a == prefix)
        {
            return Some(pid);
        }
    }
    None
}

/// `kill -9 PID`; it must succeed.
pub fn kill9(pid: u32) {
    let st = Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
}

/// Data rows of a CSV file (0 while it does not exist).
pub fn rows(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// Waits until `path` has at least `n` data rows.
pub fn wait_rows(path: &Path, n: usize, limit: Duration) {
    let t0 = Instant::now();
    while rows(path) < n {
        assert!(
            t0.elapsed() < limit,
            "{} never reached {n} rows",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}
