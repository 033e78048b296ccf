//! One supervised run, wired to the OS: validation, start order with readiness
//! waits, the supervision loop (progress, restarts, stop requests), the stop of the
//! others when the plant is done, and the report.
//!
//! Every exit path after the children started goes through one finish step: all
//! children reaped (TERM, then KILL), `controller cleanup`, no `.ready-*` left, the
//! report written. A SIGKILL of the supervisor itself is covered by the children's
//! parent-death signal ([`crate::spawn`]).

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::scenario::RunSettings;

use crate::console::Console;
use crate::plan::{self, Knobs, Options, Plan};
use crate::report;
use crate::spawn::{self, Bounded, Running};
use crate::table::{Decision, Proc, State, Table, failed_name};

/// How long a controller or lidar-sim may take to become ready.
const READY_LIMIT: Duration = Duration::from_secs(30);
/// After the plant is done: how long the others may take to finish on the FINAL state.
const FINISH_LIMIT: Duration = Duration::from_secs(5);
/// After SIGTERM: how long before SIGKILL.
const TERM_GRACE: Duration = Duration::from_secs(2);
/// After a stop request: how long the plant may take to stop before everything is killed.
const STOP_GRACE: Duration = Duration::from_secs(5);
/// Bound on each `controller cleanup`.
const CLEANUP_LIMIT: Duration = Duration::from_secs(30);
/// Supervision loop period.
const TICK: Duration = Duration::from_millis(100);

/// The command line as given.
#[derive(Debug, Clone)]
pub struct Request {
    /// `SCENARIO` (default: `ROOT/scenarios/uav_cluttered.toml`).
    pub scenario: Option<PathBuf>,
    /// `--out DIR` (default `ROOT/runs/<name>`).
    pub out: Option<PathBuf>,
    /// `--prefix P` (default `tmpc/<name>/<pid>`).
    pub prefix: Option<String>,
    /// `--quiet`.
    pub quiet: bool,
    /// The repository root (for the defaults).
    pub root: PathBuf,
    /// Where the binaries are.
    pub bin_dir: PathBuf,
}

/// Runs the supervisor; returns its exit status (0 ok, 1 failed, 2 bad usage or
/// scenario, 130 stopped by a signal).
pub fn run(req: &Request) -> u8 {
    let mut con = Console::new(req.quiet);
    if let Err(e) = spawn::install_signals() {
        con.error(&format!("cannot install signal handlers: {e}"));
        return 2;
    }
    match prepare(req, &mut con) {
        Ok(mut r) => {
            if r.start_all() {
                r.supervise();
            }
            r.finish()
        }
        Err(code) => code,
    }
}

/// Everything up to the first spawn: arguments, output dir, binaries, validation.
fn prepare(req: &Request, con: &mut Console) -> Result<Run, u8> {
    let scenario = req
        .scenario
        .clone()
        .unwrap_or_else(|| plan::default_scenario(&req.root));
    if !scenario.is_file() {
        con.error(&format!("scenario not found: {}", scenario.display()));
        return Err(2);
    }
    let scenario = scenario.canonicalize().map_err(|e| {
        con.error(&format!("scenario {}: {e}", scenario.display()));
        2u8
    })?;
    let out_arg = req
        .out
        .clone()
        .unwrap_or_else(|| plan::default_out(&req.root, &scenario));
    let out = spawn::usable_out_dir(&out_arg).map_err(|e| {
        con.error(&format!("{e}; nothing started"));
        2u8
    })?;
    let knobs = Knobs::from_env(|k| std::env::var(k).ok()).map_err(|e| {
        con.error(&e);
        2u8
    })?;
    for b in ["controller", "plant-sim", "lidar-sim", "tmpc-report"] {
        let p = req.bin_dir.join(b);
        if !p.is_file() {
            con.error(&format!(
                "missing binary {} (run without --no-build)",
                p.display()
            ));
            return Err(2);
        }
    }
    con.log_to(&out.join("supervisor.log"));
    let opts = Options {
        prefix: req
            .prefix
            .clone()
            .unwrap_or_else(|| plan::default_prefix(&scenario, std::process::id())),
        scenario,
        out,
        quiet: req.quiet,
        bin_dir: req.bin_dir.clone(),
    };
    // A token given in the environment is kept, so tools of the same user can join the
    // run on purpose; otherwise each run draws its own.
    let token = match common::RunToken::from_env() {
        Ok(t) if t.is_set() => t.value(),
        Ok(_) => spawn::run_token(),
        Err(e) => {
            con.error(&e.to_string());
            return Err(2);
        }
    };
    let env = plan::child_env(|k| std::env::var(k).ok(), token);
    let settings = validate(&opts, &env, con)?;
    con.info(settings.check.lines().next().unwrap_or(""));
    let plan = plan::plan(&settings, &opts, &knobs, spawn::fifo_permitted());
    for n in &plan.notes {
        con.info(n);
    }
    Ok(Run {
        table: Table::new(settings.has_sensor, settings.restart, settings.max_restarts),
        max_restarts: settings.max_restarts,
        opts,
        knobs,
        plan,
        env,
        con: std::mem::replace(con, Console::new(req.quiet)),
        running: Vec::new(),
        ready_watch: Vec::new(),
        stop_at: None,
    })
}

/// `controller --scenario F --check --json`: its plain check text goes to check.txt
/// (the rejection, stdout and stderr, when it fails); the settings are returned.
fn validate(o: &Options, env: &[(String, String)], con: &mut Console) -> Result<RunSettings, u8> {
    let check_txt = o.out.join("check.txt");
    let mut cmd = spawn::command(
        &[
            o.bin_dir.join("controller").into_os_string(),
            "--scenario".into(),
            o.scenario.clone().into(),
            "--check".into(),
            "--json".into(),
        ],
        None,
        env,
    );
    let res = cmd.output();
    let output = match res {
        Ok(out) => out,
        Err(e) => {
            con.error(&format!("cannot run the controller's --check: {e}"));
            return Err(2);
        }
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        let text = format!("{stdout}{stderr}");
        let _ = std::fs::write(&check_txt, &text);
        con.error("scenario rejected:");
        con.raw(&text, true);
        return Err(2);
    }
    match serde_json::from_str::<RunSettings>(stdout.trim()) {
        Ok(s) => {
            if let Err(e) = std::fs::write(&check_txt, &s.check) {
                con.error(&format!("cannot write {}: {e}", check_txt.display()));
            }
            Ok(s)
        }
        Err(e) => {
            con.error(&format!(
                "the controller's --check --json output is not the expected settings: {e}"
            ));
            Err(2)
        }
    }
}

/// A run in progress.
struct Run {
    opts: Options,
    knobs: Knobs,
    plan: Plan,
    env: Vec<(String, String)>,
    con: Console,
    table: Table,
    max_restarts: u32,
    running: Vec<(Proc, Running)>,
    /// Processes whose `.ready-NAME` is still to be removed once it appears.
    ready_watch: Vec<Proc>,
    /// When the stop request was seen.
    stop_at: Option<Instant>,
}

impl Run {
    fn out(&self) -> &Path {
        &self.opts.out
    }

    fn ready_file(&self, p: Proc) -> PathBuf {
        self.out().join(format!(".ready-{}", p.name()))
    }

    /// `controller cleanup`: removes the iceoryx2 resources of dead nodes.
    fn cleanup(&mut self) {
        let argv: Vec<OsString> = vec![
            self.opts.bin_dir.join("controller").into_os_string(),
            "cleanup".into(),
        ];
        let log = self.out().join("supervisor.log");
        match spawn::run_bounded(&argv, &self.env, &log, false, CLEANUP_LIMIT) {
            Ok(Bounded::Exited(_)) => {}
            Ok(Bounded::TimedOut) => self.con.error("controller cleanup hung; stopped"),
            Err(e) => self
                .con
                .error(&format!("cannot run controller cleanup: {e}")),
        }
    }

    /// Spawns `p`; false (and `p` never started) when the spawn fails.
    fn start(&mut self, p: Proc) -> bool {
        let Some(spec) = self.plan.spec(p).cloned() else {
            self.table.never_started(p);
            return false;
        };
        let _ = std::fs::remove_file(self.ready_file(p));
        match Running::spawn_logged(&spec.argv, spec.cwd.as_deref(), &self.env, &spec.log) {
            Ok(r) => {
                self.con
                    .info(&format!("started {} (pid {})", p.name(), r.pid()));
                self.table.started(p);
                self.running.push((p, r));
                if p.signals_ready() {
                    self.ready_watch.push(p);
                }
                true
            }
            Err(e) => {
                let prog = spec.argv.first().map(|a| a.to_string_lossy().into_owned());
                self.con.error(&format!(
                    "cannot start {} ({}): {e}",
                    p.name(),
                    prog.unwrap_or_default()
                ));
                self.table.never_started(p);
                false
            }
        }
    }

    fn running_mut(&mut self, p: Proc) -> Option<&mut Running> {
        self.running
            .iter_mut()
            .find(|(q, _)| *q == p)
            .map(|(_, r)| r)
    }

    /// Waits until `p` wrote its ready file (removed at once), exited, or the limit passed.
    fn wait_ready(&mut self, p: Proc) -> bool {
        let t0 = Instant::now();
        let file = self.ready_file(p);
        loop {
            if file.exists() {
                let _ = std::fs::remove_file(&file);
                self.ready_watch.retain(|q| *q != p);
                return true;
            }
            let code = self.running_mut(p).and_then(Running::try_code);
            if let Some(c) = code {
                self.running.retain(|(q, _)| *q != p);
                self.table.exited(p, c, true);
                return false;
            }
            if spawn::stop_requested() {
                return false;
            }
            if t0.elapsed() > READY_LIMIT {
                self.con.error(&format!(
                    "{} not ready after {} s",
                    p.name(),
                    READY_LIMIT.as_secs()
                ));
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Start order: controller, lidar-sim, plant; each of the first two must become
    /// ready before the next starts. After a failure (or a stop request) the rest never
    /// start and false is returned.
    fn start_all(&mut self) -> bool {
        spawn::remove_ready_files(self.out());
        for f in ["summary.json", "progress.txt"] {
            let _ = std::fs::remove_file(self.out().join(f));
        }
        self.cleanup();
        for p in self.table.procs() {
            if spawn::stop_requested() {
                return false;
            }
            if !self.start(p) {
                return false;
            }
            if p.signals_ready() && !self.wait_ready(p) {
                if !spawn::stop_requested() {
                    let log = self.out().join(format!("{}.log", p.name()));
                    self.con.error(&format!(
                        "{} failed to start, see {}",
                        p.name(),
                        log.display()
                    ));
                }
                return false;
            }
        }
        true
    }

    fn signal_all(&self, sig: libc::c_int) {
        for (_, r) in &self.running {
            r.signal(sig);
        }
    }

    /// Reaps exited children and applies the policy (restarts while not stopping).
    fn reap(&mut self, stopping: bool) {
        let mut exited = Vec::new();
        for (p, r) in &mut self.running {
            if let Some(c) = r.try_code() {
                exited.push((*p, c));
            }
        }
        for (p, code) in exited {
            self.running.retain(|(q, _)| *q != p);
            self.ready_watch.retain(|q| *q != p);
            let _ = std::fs::remove_file(self.ready_file(p));
            if !stopping && code != 0 {
                self.con
                    .error(&format!("process {} died (exit {code})", p.name()));
            }
            if let Decision::Restart { n } = self.table.exited(p, code, stopping) {
                self.restart(p, n);
            }
        }
    }

    /// Keeps the failed instance's records as `NAME.failedN.EXT` and starts `p` again.
    fn restart(&mut self, p: Proc, n: u32) {
        self.con.info(&format!(
            "restarting {} (restart {n} of {})",
            p.name(),
            self.max_restarts
        ));
        for f in p.records() {
            let from = self.out().join(f);
            if from.exists() {
                let to = self.out().join(failed_name(f, n));
                if let Err(e) = std::fs::rename(&from, &to) {
                    self.con
                        .error(&format!("cannot keep {}: {e}", from.display()));
                }
            }
        }
        self.cleanup();
        self.start(p);
    }

    /// The supervision loop: runs until the plant is done, or a stop request's grace
    /// period is over.
    fn supervise(&mut self) {
        let progress = self.out().join("progress.txt");
        loop {
            if self.stop_at.is_none() && spawn::stop_requested() {
                self.con.info("signal received, stopping");
                self.signal_all(libc::SIGTERM);
                self.stop_at = Some(Instant::now());
            }
            let stopping = self.stop_at.is_some();
            self.reap(stopping);
            let watch: Vec<Proc> = self.ready_watch.clone();
            for p in watch {
                let f = self.ready_file(p);
                if f.exists() {
                    let _ = std::fs::remove_file(&f);
                    self.ready_watch.retain(|q| *q != p);
                }
            }
            if self.table.plant_done() || self.stop_at.is_some_and(|t| t.elapsed() > STOP_GRACE) {
                break;
            }
            if let Ok(line) = std::fs::read_to_string(&progress) {
                self.con.progress(&line);
            }
            std::thread::sleep(TICK);
        }
        self.con.end_progress();
    }

    /// Waits at most `limit` for every child to exit by itself.
    fn wait_all(&mut self, limit: Duration) {
        let t0 = Instant::now();
        while !self.running.is_empty() && t0.elapsed() < limit {
            self.reap(true);
            std::thread::sleep(Duration::from_millis(20));
        }
        self.reap(true);
    }

    /// Stops the others (FINAL state, then TERM, then KILL), cleans up, reports.
    /// Without a plant that ran (a failed start) nobody finishes by itself: TERM at once.
    fn finish(mut self) -> u8 {
        if matches!(self.table.state(Proc::Plant), State::Exited(_)) {
            self.wait_all(FINISH_LIMIT);
        }
        self.signal_all(libc::SIGTERM);
        self.wait_all(TERM_GRACE);
        let left = std::mem::take(&mut self.running);
        for (p, mut r) in left {
            let c = r.kill();
            self.table.exited(p, c, true);
        }
        self.table.close();
        self.cleanup();
        spawn::remove_ready_files(self.out());
        let interrupted = spawn::stop_requested();
        let out = self.out().display().to_string();
        for line in self.table.failure_lines(&out) {
            self.con.error(&line);
        }
        let report_ok = self.report();
        self.con.info(&format!("summary: {out}/summary.json"));
        let text = std::fs::read_to_string(self.out().join("summary.json")).unwrap_or_default();
        let lines = report::summary_lines(&text);
        if !lines.is_empty() {
            self.con.raw(&(lines.join("\n") + "\n"), false);
        }
        self.table.exit_status(interrupted, report_ok)
    }

    /// `tmpc-report` with every process's outcome, bounded in time; true if it says ok.
    fn report(&mut self) -> bool {
        let mut argv = vec![self.opts.bin_dir.join("tmpc-report").into_os_string()];
        argv.extend(report::report_args(
            &self.opts.scenario,
            self.out(),
            &self.table.report_args(),
        ));
        let log = self.out().join("report.txt");
        let limit = self.knobs.report_timeout;
        match spawn::run_bounded(&argv, &self.env, &log, true, limit) {
            Ok(Bounded::Exited(0)) => true,
            Ok(Bounded::Exited(_)) => false,
            Ok(Bounded::TimedOut) => {
                self.con.error(&format!(
                    "FAILED: tmpc-report did not finish within {} s and was stopped (log: {})",
                    limit.as_secs_f64(),
                    log.display()
                ));
                false
            }
            Err(e) => {
                self.con
                    .error(&format!("FAILED: cannot run tmpc-report: {e}"));
                false
            }
        }
    }
}
