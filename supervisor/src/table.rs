//! The process table and the supervision policy: which process runs, how each
//! instance ended, whether a failed one is restarted, and what is reported.
//!
//! Pure bookkeeping (no OS calls), so every rule is unit-tested: the node feeds it
//! what it observed (started, never started, exited with a code) and acts on the
//! [`Decision`] it returns.

use common::scenario::RestartPolicy;

/// One supervised process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Proc {
    /// The controller (`controller`), started first.
    Controller,
    /// The obstacle sensor (`lidar-sim`), only with a `[sensor]`.
    LidarSim,
    /// The plant (`plant-sim` or `plant.command`), started last; its end ends the run.
    Plant,
}

impl Proc {
    /// The name used in messages, log files (`NAME.log`) and the report (`--process NAME=…`).
    pub fn name(self) -> &'static str {
        match self {
            Proc::Controller => "controller",
            Proc::LidarSim => "lidar-sim",
            Proc::Plant => "plant",
        }
    }

    /// Whether the process writes `.ready-NAME` in the output dir once it serves.
    pub fn signals_ready(self) -> bool {
        !matches!(self, Proc::Plant)
    }

    /// The record files one instance writes in the output dir; a failed instance's are
    /// renamed by [`failed_name`] before it is restarted, so its rows are kept.
    pub fn records(self) -> &'static [&'static str] {
        match self {
            Proc::Controller => &["controller.csv", "controller_summary.json"],
            Proc::LidarSim => &["obstacles.csv", "lidar_summary.json"],
            Proc::Plant => &["trajectory.csv", "plant_summary.json"],
        }
    }
}

/// `trajectory.csv` → `trajectory.failed2.csv` for the instance that failed `n`-th.
pub fn failed_name(file: &str, n: u32) -> String {
    match file.rsplit_once('.') {
        Some((stem, ext)) => format!("{stem}.failed{n}.{ext}"),
        None => format!("{file}.failed{n}"),
    }
}

/// Where one process stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Not started yet.
    Pending,
    /// An instance runs.
    Running,
    /// The last instance exited with this code (128 + signal when killed).
    Exited(i32),
    /// The last instance was never started: its spawn failed, or an earlier process
    /// failed to become ready.
    NeverStarted,
}

/// What the node does after a process exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Nothing: a clean exit, or the run is being stopped.
    None,
    /// It failed and stays down (reported at the end).
    Failed,
    /// It failed: keep its records as `*.failedN.*` and start it again.
    Restart {
        /// The restart's number (1 for the first).
        n: u32,
    },
}

#[derive(Debug, Clone)]
struct Entry {
    proc: Proc,
    state: State,
    /// Exit codes of the failed instances that were restarted, in order.
    restarted: Vec<i32>,
}

/// All processes of a run, in start order.
#[derive(Debug, Clone)]
pub struct Table {
    entries: Vec<Entry>,
    policy: RestartPolicy,
    max_restarts: u32,
}

impl Table {
    /// The processes in start order: controller, lidar-sim (with a sensor), plant.
    pub fn new(has_sensor: bool, policy: RestartPolicy, max_restarts: u32) -> Table {
        let mut procs = vec![Proc::Controller];
        if has_sensor {
            procs.push(Proc::LidarSim);
        }
        procs.push(Proc::Plant);
        Table {
            entries: procs
                .into_iter()
                .map(|proc| Entry {
                    proc,
                    state: State::Pending,
                    restarted: Vec::new(),
                })
                .collect(),
            policy,
            max_restarts,
        }
    }

    /// The processes in start order.
    pub fn procs(&self) -> Vec<Proc> {
        self.entries.iter().map(|e| e.proc).collect()
    }

    fn entry(&mut self, p: Proc) -> Option<&mut Entry> {
        self.entries.iter_mut().find(|e| e.proc == p)
    }

    /// The state of `p` (`NeverStarted` for a process not in this run).
    pub fn state(&self, p: Proc) -> State {
        self.entries
            .iter()
            .find(|e| e.proc == p)
            .map_or(State::NeverStarted, |e| e.state)
    }

    /// An instance of `p` was spawned.
    pub fn started(&mut self, p: Proc) {
        if let Some(e) = self.entry(p) {
            e.state = State::Running;
        }
    }

    /// `p` could not be spawned.
    pub fn never_started(&mut self, p: Proc) {
        if let Some(e) = self.entry(p) {
            e.state = State::NeverStarted;
        }
    }

    /// The run ends: every process still pending never started.
    pub fn close(&mut self) {
        for e in &mut self.entries {
            if e.state == State::Pending {
                e.state = State::NeverStarted;
            }
        }
    }

    /// The instance of `p` exited with `code`. A failure (non-zero code) while the run
    /// is not being stopped is restarted under `on_failure`, at most `max_restarts`
    /// times per process. A plant that exits 0 has finished the run.
    pub fn exited(&mut self, p: Proc, code: i32, stopping: bool) -> Decision {
        let (policy, max) = (self.policy, self.max_restarts);
        let Some(e) = self.entry(p) else {
            return Decision::None;
        };
        e.state = State::Exited(code);
        if code == 0 || stopping {
            return Decision::None;
        }
        let done = e.restarted.len() as u32;
        if policy == RestartPolicy::OnFailure && done < max {
            e.restarted.push(code);
            Decision::Restart { n: done + 1 }
        } else {
            Decision::Failed
        }
    }

    /// The run's supervision is over once the plant no longer runs (finished, failed
    /// for good, or never started).
    pub fn plant_done(&self) -> bool {
        !matches!(self.state(Proc::Plant), State::Running | State::Pending)
    }

    /// The `--process` arguments of `tmpc-report`: `NAME#N=CODE` for each restarted
    /// failed instance, then `NAME=CODE` (or `NAME=never_started`) for every process.
    pub fn report_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        for e in &self.entries {
            for (i, c) in e.restarted.iter().enumerate() {
                args.push("--process".into());
                args.push(format!("{}#{}={c}", e.proc.name(), i + 1));
            }
        }
        for e in &self.entries {
            args.push("--process".into());
            args.push(format!("{}={}", e.proc.name(), outcome(e.state)));
        }
        args
    }

    /// One line per process that did not end well, and one for the restarts.
    pub fn failure_lines(&self, out: &str) -> Vec<String> {
        let mut lines = Vec::new();
        for e in &self.entries {
            let name = e.proc.name();
            match e.state {
                State::Exited(0) => {}
                State::Exited(c) => lines.push(format!(
                    "FAILED: {name} exited with {c} (log: {out}/{name}.log)"
                )),
                State::NeverStarted | State::Pending => lines.push(format!(
                    "FAILED: {name} never started (log: {out}/{name}.log)"
                )),
                State::Running => lines.push(format!("FAILED: {name} still running")),
            }
        }
        let restarted: Vec<String> = self
            .entries
            .iter()
            .flat_map(|e| {
                e.restarted
                    .iter()
                    .enumerate()
                    .map(move |(i, c)| format!("{}#{}={c}", e.proc.name(), i + 1))
            })
            .collect();
        if !restarted.is_empty() {
            lines.push(format!(
                "FAILED: restarted after a failure: {}",
                restarted.join(" ")
            ));
        }
        lines
    }

    /// The supervisor's exit status: 130 when stopped by a signal; else 0 only if every
    /// process exited 0 without restarts and the report says ok.
    pub fn exit_status(&self, interrupted: bool, report_ok: bool) -> u8 {
        if interrupted {
            return 130;
        }
        let clean = self
            .entries
            .iter()
            .all(|e| e.state == State::Exited(0) && e.restarted.is_empty());
        if clean && report_ok { 0 } else { 1 }
    }
}

fn outcome(s: State) -> String {
    match s {
        State::Exited(c) => c.to_string(),
        State::Running => "255".into(),
        State::Pending | State::NeverStarted => "never_started".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(t: &Table) -> Vec<String> {
        t.report_args()
            .into_iter()
            .filter(|a| a != "--process")
            .collect()
    }

    #[test]
    fn start_order_and_clean_run() {
        let mut t = Table::new(true, RestartPolicy::Never, 3);
        assert_eq!(t.procs(), [Proc::Controller, Proc::LidarSim, Proc::Plant]);
        for p in t.procs() {
            t.started(p);
        }
        assert!(!t.plant_done());
        for p in t.procs() {
            assert_eq!(t.exited(p, 0, false), Decision::None);
        }
        assert!(t.plant_done());
        assert_eq!(args(&t), ["controller=0", "lidar-sim=0", "plant=0"]);
        assert!(t.failure_lines("o").is_empty());
        assert_eq!(t.exit_status(false, true), 0);
        assert_eq!(t.exit_status(false, false), 1);
        assert_eq!(t.exit_status(true, true), 130);
    }

    #[test]
    fn processes_not_started_are_reported_as_never_started() {
        let mut t = Table::new(true, RestartPolicy::Never, 3);
        t.started(Proc::Controller);
        t.never_started(Proc::LidarSim);
        t.exited(Proc::Controller, 0, true);
        t.close();
        assert!(t.plant_done());
        assert_eq!(
            args(&t),
            [
                "controller=0",
                "lidar-sim=never_started",
                "plant=never_started"
            ]
        );
        let lines = t.failure_lines("o").join("\n");
        assert!(lines.contains("plant never started"), "{lines}");
        assert_eq!(t.exit_status(false, true), 1);
    }

    #[test]
    fn restarts_are_bounded_and_reported_per_instance() {
        let mut t = Table::new(false, RestartPolicy::OnFailure, 2);
        t.started(Proc::Controller);
        t.started(Proc::Plant);
        assert_eq!(
            t.exited(Proc::Controller, 137, false),
            Decision::Restart { n: 1 }
        );
        t.started(Proc::Controller);
        assert_eq!(
            t.exited(Proc::Controller, 1, false),
            Decision::Restart { n: 2 }
        );
        t.started(Proc::Controller);
        assert_eq!(t.exited(Proc::Controller, 9, false), Decision::Failed);
        // A failure while stopping is not restarted.
        assert_eq!(t.exited(Proc::Plant, 143, true), Decision::None);
        assert_eq!(
            args(&t),
            [
                "controller#1=137",
                "controller#2=1",
                "controller=9",
                "plant=143"
            ]
        );
        let lines = t.failure_lines("o").join("\n");
        assert!(lines.contains("controller#1=137 controller#2=1"), "{lines}");
    }

    #[test]
    fn a_restarted_process_that_then_succeeds_still_fails_the_run() {
        let mut t = Table::new(false, RestartPolicy::OnFailure, 1);
        t.started(Proc::Plant);
        assert_eq!(
            t.exited(Proc::Plant, 137, false),
            Decision::Restart { n: 1 }
        );
        t.started(Proc::Plant);
        assert!(!t.plant_done());
        t.exited(Proc::Plant, 0, false);
        t.started(Proc::Controller);
        t.exited(Proc::Controller, 0, false);
        assert_eq!(args(&t), ["plant#1=137", "controller=0", "plant=0"]);
        assert_eq!(t.exit_status(false, true), 1);
    }

    #[test]
    fn never_policy_reports_without_restart() {
        let mut t = Table::new(false, RestartPolicy::Never, 3);
        t.started(Proc::Plant);
        assert_eq!(t.exited(Proc::Plant, 3, false), Decision::Failed);
        assert!(t.plant_done());
    }

    #[test]
    fn failed_names_keep_the_extension() {
        assert_eq!(failed_name("trajectory.csv", 1), "trajectory.failed1.csv");
        assert_eq!(
            failed_name("controller_summary.json", 2),
            "controller_summary.failed2.json"
        );
        assert_eq!(failed_name("log", 1), "log.failed1");
    }
}
