//! OS wiring for the supervisor: children that cannot outlive it, stop signals,
//! bounded waits, the run token and the output-dir check.
//!
//! What must hold:
//! * every child is killed by the kernel when the supervisor dies, even by SIGKILL:
//!   it sets `PR_SET_PDEATHSIG(SIGKILL)` between fork and exec and then checks that
//!   its parent is still the supervisor (it may have died before the prctl). The
//!   setting survives exec (it is cleared only for set-user-ID / set-group-ID or
//!   file-capability binaries, which `chrt` and `nice` are not), and it fires when the
//!   *thread* that forked exits, so every child is spawned from the main thread;
//! * each child runs in a process group of its own (the group id is its pid), so a
//!   terminal's Ctrl-C reaches only the supervisor, which forwards SIGTERM to each group;
//! * the supervisor ignores SIGPIPE (a closed stderr must not kill it) and turns
//!   SIGINT, SIGTERM and SIGHUP into a stop request; children start with the default
//!   dispositions.

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{self, Read};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop(_sig: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Ignores SIGPIPE and makes SIGINT, SIGTERM and SIGHUP set the stop request.
pub fn install_signals() -> io::Result<()> {
    // SAFETY: the handler only stores to an atomic (async-signal-safe); the sigaction
    // struct is zero-initialised and filled before use.
    unsafe {
        if libc::signal(libc::SIGPIPE, libc::SIG_IGN) == libc::SIG_ERR {
            return Err(io::Error::last_os_error());
        }
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_stop as *const () as libc::sighandler_t;
        libc::sigemptyset(&mut sa.sa_mask);
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            if libc::sigaction(sig, &sa, std::ptr::null_mut()) != 0 {
                return Err(io::Error::last_os_error());
            }
        }
    }
    Ok(())
}

/// Whether SIGINT, SIGTERM or SIGHUP arrived.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// `128 + signal` for a killed process, as shells report it.
pub fn exit_code(st: ExitStatus) -> i32 {
    st.code()
        .or_else(|| st.signal().map(|s| 128 + s))
        .unwrap_or(255)
}

/// A command whose process dies with the supervisor and runs in its own process group.
pub fn command(argv: &[OsString], cwd: Option<&Path>, env: &[(String, String)]) -> Command {
    let (prog, args) = match argv.split_first() {
        Some((p, a)) => (p.clone(), a),
        None => (OsString::new(), &[][..]),
    };
    let mut cmd = Command::new(prog);
    cmd.args(args).stdin(Stdio::null());
    if let Some(d) = cwd {
        cmd.current_dir(d);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    // SAFETY: getpid is async-signal-safe; the closure below only calls
    // async-signal-safe functions (setpgid, prctl, getppid, signal) and builds errors
    // from raw codes (no allocation), as pre_exec requires.
    let parent = unsafe { libc::getpid() };
    unsafe {
        cmd.pre_exec(move || {
            if libc::setpgid(0, 0) != 0 {
                return Err(io::Error::last_os_error());
            }
            if libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGKILL as libc::c_ulong,
                0,
                0,
                0,
            ) != 0
            {
                return Err(io::Error::last_os_error());
            }
            // The supervisor died before the prctl took effect: do not run orphaned.
            if libc::getppid() != parent {
                return Err(io::Error::from_raw_os_error(libc::ESRCH));
            }
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
            Ok(())
        });
    }
    cmd
}

/// A running child and its process group.
#[derive(Debug)]
pub struct Running {
    child: Child,
}

impl Running {
    /// Spawns `cmd` (built by [`command`]).
    pub fn spawn(mut cmd: Command) -> io::Result<Running> {
        Ok(Running {
            child: cmd.spawn()?,
        })
    }

    /// Spawns `argv` with stdout and stderr appended to `log`.
    pub fn spawn_logged(
        argv: &[OsString],
        cwd: Option<&Path>,
        env: &[(String, String)],
        log: &Path,
    ) -> io::Result<Running> {
        let f = OpenOptions::new().create(true).append(true).open(log)?;
        let mut cmd = command(argv, cwd, env);
        cmd.stdout(f.try_clone()?).stderr(f);
        Running::spawn(cmd)
    }

    /// The child's pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its exit code once it has exited (reaped), `None` while it runs.
    pub fn try_code(&mut self) -> Option<i32> {
        match self.child.try_wait() {
            Ok(Some(st)) => Some(exit_code(st)),
            Ok(None) => None,
            // Not waitable any more (cannot happen for our own child): report it lost.
            Err(_) => Some(255),
        }
    }

    /// Sends `sig` to the child's process group (to the child alone if it left it).
    /// Only called before the child was reaped, so the pid is still this child's.
    pub fn signal(&self, sig: libc::c_int) {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: plain syscalls on the pid of our own unreaped child.
        unsafe {
            if libc::kill(-pid, sig) != 0 {
                libc::kill(pid, sig);
            }
        }
    }

    /// Waits at most `limit` for the exit code.
    pub fn wait_for(&mut self, limit: Duration) -> Option<i32> {
        let t0 = Instant::now();
        loop {
            if let Some(c) = self.try_code() {
                return Some(c);
            }
            if t0.elapsed() >= limit {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL to the group, then the exit code.
    pub fn kill(&mut self) -> i32 {
        if let Some(c) = self.try_code() {
            return c;
        }
        self.signal(libc::SIGKILL);
        match self.child.wait() {
            Ok(st) => exit_code(st),
            Err(_) => 255,
        }
    }
}

/// How a bounded command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bounded {
    /// It exited with this code.
    Exited(i32),
    /// It ran past the limit and was killed.
    TimedOut,
}

/// Runs `argv` with stdout and stderr to `log` (appended, or truncated with `truncate`),
/// killing it after `limit`.
pub fn run_bounded(
    argv: &[OsString],
    env: &[(String, String)],
    log: &Path,
    truncate: bool,
    limit: Duration,
) -> io::Result<Bounded> {
    let f = if truncate {
        File::create(log)?
    } else {
        OpenOptions::new().create(true).append(true).open(log)?
    };
    let mut cmd = command(argv, None, env);
    cmd.stdout(f.try_clone()?).stderr(f);
    let mut r = Running::spawn(cmd)?;
    match r.wait_for(limit) {
        Some(c) => Ok(Bounded::Exited(c)),
        None => {
            r.kill();
            Ok(Bounded::TimedOut)
        }
    }
}

/// Whether SCHED_FIFO may be used here (`chrt -f 30 true` succeeds).
pub fn fifo_permitted() -> bool {
    Command::new("chrt")
        .args(["-f", "30", "true"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A random non-zero token for this run (`/dev/urandom`; the clock and pid if that
/// cannot be read).
pub fn run_token() -> u64 {
    let mut b = [0u8; 8];
    if let Ok(mut f) = File::open("/dev/urandom") {
        for _ in 0..4 {
            if f.read_exact(&mut b).is_ok() && u64::from_ne_bytes(b) != 0 {
                return u64::from_ne_bytes(b);
            }
        }
    }
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    (nanos ^ (u64::from(std::process::id()) << 32)) | 1
}

/// Creates `out` if needed and checks that it is a writable directory (by creating and
/// removing a probe file, which also holds for root on a read-only mount); returns
/// it absolute. Nothing else is written.
pub fn usable_out_dir(out: &Path) -> Result<PathBuf, String> {
    let shown = out.display();
    if out.exists() && !out.is_dir() {
        return Err(format!("--out {shown}: exists and is not a directory"));
    }
    std::fs::create_dir_all(out).map_err(|e| format!("--out {shown}: cannot create it: {e}"))?;
    let abs = out
        .canonicalize()
        .map_err(|e| format!("--out {shown}: cannot resolve it: {e}"))?;
    if !abs.is_dir() {
        return Err(format!("--out {shown}: not a directory"));
    }
    let probe = abs.join(format!(".tmpc-write-probe-{}", std::process::id()));
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(|e| format!("--out {shown}: not writable: {e}"))?;
    let _ = std::fs::remove_file(&probe);
    Ok(abs)
}

/// Removes every `.ready-*` file in `out`.
pub fn remove_ready_files(out: &Path) {
    let Ok(rd) = std::fs::read_dir(out) else {
        return;
    };
    for e in rd.flatten() {
        if e.file_name().to_string_lossy().starts_with(".ready-") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_non_zero_and_differ() {
        let a = run_token();
        let b = run_token();
        assert!(a != 0 && b != 0 && a != b);
    }

    #[test]
    fn out_dir_checks() {
        let base = std::env::temp_dir().join(format!("tmpc-sup-out-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let ok = usable_out_dir(&base.join("a/b")).expect("creatable");
        assert!(ok.is_dir() && ok.is_absolute());
        assert_eq!(std::fs::read_dir(&ok).map(|d| d.count()).ok(), Some(0));
        let file = base.join("f");
        std::fs::write(&file, "x").expect("write");
        let e = usable_out_dir(&file).unwrap_err();
        assert!(e.contains("not a directory"), "{e}");
        let e = usable_out_dir(&file.join("sub")).unwrap_err();
        assert!(e.contains("cannot create"), "{e}");
        // /proc is a directory nobody (root included) can create files in.
        let e = usable_out_dir(Path::new("/proc")).unwrap_err();
        assert!(e.contains("not writable"), "{e}");
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn bounded_commands_time_out_and_report_codes() {
        let dir = std::env::temp_dir();
        let log = dir.join(format!("tmpc-sup-bounded-{}.log", std::process::id()));
        let sh = |s: &str| -> Vec<OsString> { vec!["sh".into(), "-c".into(), s.into()] };
        let r = run_bounded(&sh("exit 3"), &[], &log, true, Duration::from_secs(10));
        assert_eq!(r.ok(), Some(Bounded::Exited(3)));
        let t0 = Instant::now();
        let r = run_bounded(&sh("sleep 30"), &[], &log, true, Duration::from_millis(200));
        assert_eq!(r.ok(), Some(Bounded::TimedOut));
        assert!(t0.elapsed() < Duration::from_secs(10));
        let r = run_bounded(&sh("kill -9 $$"), &[], &log, false, Duration::from_secs(10));
        assert_eq!(r.ok(), Some(Bounded::Exited(137)));
        let _ = std::fs::remove_file(&log);
    }

    #[test]
    fn children_get_the_environment_and_their_own_group() {
        let dir = std::env::temp_dir();
        let log = dir.join(format!("tmpc-sup-env-{}.log", std::process::id()));
        let argv: Vec<OsString> = vec![
            "sh".into(),
            "-c".into(),
            "read -r _ _ _ _ g _ < /proc/$$/stat; echo $TMPC_RUN_TOKEN $g $$".into(),
        ];
        let env = [("TMPC_RUN_TOKEN".to_string(), "42".to_string())];
        let r = run_bounded(&argv, &env, &log, true, Duration::from_secs(10));
        assert_eq!(r.ok(), Some(Bounded::Exited(0)));
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        let w: Vec<&str> = text.split_whitespace().collect();
        assert_eq!(w.len(), 3, "{text}");
        assert_eq!(w[0], "42", "{text}");
        assert_eq!(w[1], w[2], "not a group leader: {text}");
        let _ = std::fs::remove_file(&log);
    }
}
