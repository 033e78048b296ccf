//! The Python environment of the tests that run Python with iceoryx2 or mcap: a venv under
//! the target dir (`CARGO_TARGET_TMPDIR`) with the pinned wheels, created on first use and
//! reused, so `cargo test --workspace --release` needs nothing but `python3` (with its
//! `venv` module) and access to the package index on the first run.
//!
//! Creation is safe against concurrent test threads (one `OnceLock`) and concurrent test
//! processes (each builds in its own temporary dir and renames the finished venv into
//! place; a loser of the rename race uses the winner's). A venv is only ever visible
//! complete, so a killed creation leaves a temporary dir, never a half-installed venv.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The wheels the tests need: the iceoryx2 wheel of the Rust crate's version (the
/// Python plant, `check_types.py`) and the MCAP reader (`scripts/mcap_topics.py`).
pub const REQUIREMENTS: [&str; 2] = ["iceoryx2==0.10.0", "mcap==1.6.0"];

/// The venv's folder name: changes with the pins, so a new pin gets a new venv.
fn venv_name() -> String {
    let key = REQUIREMENTS.join(" ");
    // FNV-1a: stable across builds and platforms (unlike `DefaultHasher`).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in key.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("pyvenv-{h:016x}")
}

/// Runs `cmd`; on failure an error naming `what`, the command's output and `hint`.
fn run(cmd: &mut Command, what: &str, hint: &str) -> Result<(), String> {
    match cmd.output() {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "{what} failed ({}): {cmd:?}\n{}{}\n{hint}",
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )),
        Err(e) => Err(format!("{what}: cannot run {cmd:?}: {e}\n{hint}")),
    }
}

/// Builds a venv with [`REQUIREMENTS`] in `tmp`, then renames it to `dst`.
fn create(tmp: &Path, dst: &Path) -> Result<(), String> {
    let _ = std::fs::remove_dir_all(tmp);
    run(
        Command::new("python3").arg("-m").arg("venv").arg(tmp),
        "creating the test venv (python3 -m venv)",
        "the Python tests need python3 with its venv module (Debian/Ubuntu: apt install python3-venv)",
    )?;
    run(
        Command::new(tmp.join("bin/python"))
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--no-input",
            ])
            .args(REQUIREMENTS),
        "installing the test wheels into the venv (pip install)",
        "pip needs access to the package index (PyPI or PIP_INDEX_URL) on the first test run",
    )?;
    match std::fs::rename(tmp, dst) {
        Ok(()) => Ok(()),
        // Another test process finished first: use its venv.
        Err(_) if dst.join("bin/python").is_file() => {
            let _ = std::fs::remove_dir_all(tmp);
            Ok(())
        }
        Err(e) => Err(format!(
            "cannot move the finished venv {} to {}: {e}",
            tmp.display(),
            dst.display()
        )),
    }
}

/// The venv's folder, created on first use; panics with the reason if it cannot be made.
fn venv() -> &'static Path {
    static VENV: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let r = VENV.get_or_init(|| {
        let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        let dst = root.join(venv_name());
        if !dst.join("bin/python").is_file() {
            std::fs::create_dir_all(&root)
                .map_err(|e| format!("cannot create {}: {e}", root.display()))?;
            let t0 = std::time::Instant::now();
            let tmp = root.join(format!("{}.tmp-{}", venv_name(), std::process::id()));
            eprintln!(
                "creating the test venv {} ({})",
                dst.display(),
                REQUIREMENTS.join(", ")
            );
            create(&tmp, &dst)?;
            eprintln!("test venv ready in {:.1} s", t0.elapsed().as_secs_f64());
        }
        run(
            Command::new(dst.join("bin/python")).args(["-c", "import iceoryx2, mcap"]),
            "importing the test wheels from the venv",
            &format!(
                "remove {} to have it created again on the next run",
                dst.display()
            ),
        )?;
        Ok(dst)
    });
    match r {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    }
}

/// The venv's `python`.
pub fn python() -> PathBuf {
    venv().join("bin/python")
}

/// `PATH` with the venv's `bin` first, for processes that start `python3` by name (a
/// scenario's `plant.command`).
pub fn path_with_venv() -> String {
    let bin = venv().join("bin");
    match std::env::var("PATH") {
        Ok(p) if !p.is_empty() => format!("{}:{p}", bin.display()),
        _ => bin.display().to_string(),
    }
}
