//! The plan of a run: what each process is started with (argv, working directory,
//! log file, scheduling wrapper) and the environment every child gets, from the
//! command line, the scenario's resolved [`RunSettings`] and the environment knobs.
//!
//! Pure: the node probes the OS (may SCHED_FIFO be used, the run token) and passes
//! the answers in.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Duration;

use common::scenario::{RunMode, RunSettings};

use crate::table::Proc;

/// The environment variable carrying the run token to every child (decimal, non-zero).
pub const RUN_TOKEN_VAR: &str = "TMPC_RUN_TOKEN";

/// The environment variable bounding `tmpc-report`'s run time, s (default 120).
pub const REPORT_TIMEOUT_VAR: &str = "TMPC_REPORT_TIMEOUT_S";

/// The resolved command line.
#[derive(Debug, Clone)]
pub struct Options {
    /// The scenario file (absolute).
    pub scenario: PathBuf,
    /// The output dir (absolute, checked usable).
    pub out: PathBuf,
    /// The iceoryx2 service prefix.
    pub prefix: String,
    /// No progress line, no informational messages.
    pub quiet: bool,
    /// Where the release binaries are (controller, plant-sim, lidar-sim, tmpc-report).
    pub bin_dir: PathBuf,
}

/// `SCENARIO` → the scenario's name (file stem), as the default out dir and prefix use it.
pub fn scenario_stem(scenario: &Path) -> String {
    scenario
        .file_stem()
        .map_or_else(|| "scenario".into(), |s| s.to_string_lossy().into_owned())
}

/// The default scenario of `scripts/supervise.sh` under the repository `root`.
pub fn default_scenario(root: &Path) -> PathBuf {
    root.join("scenarios").join("uav_cluttered.toml")
}

/// The default output dir: `ROOT/runs/<name>`.
pub fn default_out(root: &Path, scenario: &Path) -> PathBuf {
    root.join("runs").join(scenario_stem(scenario))
}

/// The default prefix: `tmpc/<name>/<pid>`.
pub fn default_prefix(scenario: &Path, pid: u32) -> String {
    format!("tmpc/{}/{pid}", scenario_stem(scenario))
}

/// The environment knobs.
#[derive(Debug, Clone, PartialEq)]
pub struct Knobs {
    /// `RT_SCHED` (not `0`): real-time scheduling in realtime mode.
    pub rt_sched: bool,
    /// `CONTROLLER_ARGS`, when set (even empty): replaces the controller's extra flags.
    pub controller_args: Option<String>,
    /// `TMPC_REPORT_TIMEOUT_S`: how long `tmpc-report` may run.
    pub report_timeout: Duration,
}

impl Knobs {
    /// Reads the knobs through `get` (the process environment in the node).
    pub fn from_env(get: impl Fn(&str) -> Option<String>) -> Result<Knobs, String> {
        let report_timeout = match get(REPORT_TIMEOUT_VAR) {
            None => Duration::from_secs(120),
            Some(v) => match v.trim().parse::<f64>() {
                Ok(s) if s.is_finite() && s > 0.0 && s < 1e9 => Duration::from_secs_f64(s),
                _ => {
                    return Err(format!(
                        "{REPORT_TIMEOUT_VAR} = `{v}`: expected a positive number of seconds"
                    ));
                }
            },
        };
        Ok(Knobs {
            rt_sched: get("RT_SCHED").is_none_or(|v| v != "0"),
            controller_args: get("CONTROLLER_ARGS"),
            report_timeout,
        })
    }
}

/// The environment every child gets on top of the supervisor's: `IOX2_LOG_LEVEL`
/// (default `Error`), `RUST_LOG` (default `info`) and the run token.
pub fn child_env(get: impl Fn(&str) -> Option<String>, token: u64) -> Vec<(String, String)> {
    vec![
        (
            "IOX2_LOG_LEVEL".into(),
            get("IOX2_LOG_LEVEL").unwrap_or_else(|| "Error".into()),
        ),
        (
            "RUST_LOG".into(),
            get("RUST_LOG").unwrap_or_else(|| "info".into()),
        ),
        (RUN_TOKEN_VAR.into(), token.to_string()),
    ]
}

/// How one process is started.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcSpec {
    /// Which process.
    pub proc: Proc,
    /// Program and arguments, scheduling wrapper included.
    pub argv: Vec<OsString>,
    /// Working directory (the scenario's folder for a custom plant command).
    pub cwd: Option<PathBuf>,
    /// Its log (stdout and stderr, appended): `OUT/NAME.log`.
    pub log: PathBuf,
}

/// Everything the node starts, in start order.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The processes to start (the table's order).
    pub specs: Vec<ProcSpec>,
    /// Messages for the user (scheduling fallbacks, the custom plant).
    pub notes: Vec<String>,
}

impl Plan {
    /// How `p` is started, if it is part of the run.
    pub fn spec(&self, p: Proc) -> Option<&ProcSpec> {
        self.specs.iter().find(|s| s.proc == p)
    }
}

fn os(v: &[&str]) -> Vec<OsString> {
    v.iter().map(OsString::from).collect()
}

/// Builds the plan. Realtime runs (unless `RT_SCHED=0`) wrap the plant in
/// `chrt -f 30` (when `fifo_permitted`), give the controller `--fifo 20` (unless
/// `CONTROLLER_ARGS` is set) and run lidar-sim at `nice -n 10`: the plant's tick and
/// input wake-up are the loop's edges, the controller comes next, and the sensor's ray
/// casts must delay neither. Both wrappers exec their target, so the child keeps its
/// pid and its parent-death signal.
pub fn plan(s: &RunSettings, o: &Options, k: &Knobs, fifo_permitted: bool) -> Plan {
    let mut notes = Vec::new();
    let common: Vec<OsString> = vec![
        "--scenario".into(),
        o.scenario.clone().into(),
        "--prefix".into(),
        o.prefix.clone().into(),
        "--out".into(),
        o.out.clone().into(),
    ];
    let realtime = s.mode == RunMode::Realtime && k.rt_sched;
    let mut plant_wrap = Vec::new();
    let mut lidar_wrap = Vec::new();
    let mut controller_args: Vec<OsString> = match &k.controller_args {
        Some(a) => a.split_whitespace().map(OsString::from).collect(),
        None => Vec::new(),
    };
    if realtime {
        if fifo_permitted {
            plant_wrap = os(&["chrt", "-f", "30"]);
        } else {
            notes.push(
                "warning: SCHED_FIFO not permitted; the plant runs with the default scheduler"
                    .into(),
            );
        }
        lidar_wrap = os(&["nice", "-n", "10"]);
        if k.controller_args.is_none() {
            controller_args = os(&["--fifo", "20"]);
        }
    }
    let log = |p: Proc| o.out.join(format!("{}.log", p.name()));
    let mut specs = Vec::new();
    let mut argv = vec![o.bin_dir.join("controller").into_os_string()];
    argv.extend(common.iter().cloned());
    argv.extend(controller_args);
    specs.push(ProcSpec {
        proc: Proc::Controller,
        argv,
        cwd: None,
        log: log(Proc::Controller),
    });
    if s.has_sensor {
        let mut argv = lidar_wrap;
        argv.push(o.bin_dir.join("lidar-sim").into_os_string());
        argv.extend(common.iter().cloned());
        specs.push(ProcSpec {
            proc: Proc::LidarSim,
            argv,
            cwd: None,
            log: log(Proc::LidarSim),
        });
    }
    let mut argv = plant_wrap;
    let mut cwd = None;
    match s.plant_command.as_deref() {
        Some([prog, rest @ ..]) => {
            notes.push(
                format!("custom plant: {prog} {}", rest.join(" "))
                    .trim_end()
                    .to_string(),
            );
            // A relative program with a slash names a file in the scenario's folder.
            let p = Path::new(prog);
            if p.is_relative() && prog.contains('/') {
                argv.push(s.base_dir.join(p).into_os_string());
            } else {
                argv.push(prog.into());
            }
            argv.extend(rest.iter().map(OsString::from));
            cwd = Some(s.base_dir.clone());
        }
        _ => argv.push(o.bin_dir.join("plant-sim").into_os_string()),
    }
    argv.extend(common);
    specs.push(ProcSpec {
        proc: Proc::Plant,
        argv,
        cwd,
        log: log(Proc::Plant),
    });
    Plan { specs, notes }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::scenario::RestartPolicy;

    fn settings(mode: RunMode, sensor: bool, cmd: Option<&[&str]>) -> RunSettings {
        RunSettings {
            name: "s".into(),
            scenario: "/sc/s.toml".into(),
            base_dir: "/sc".into(),
            mode,
            output_dir: "/runs/s".into(),
            has_sensor: sensor,
            plant_command: cmd.map(|c| c.iter().map(|s| s.to_string()).collect()),
            restart: RestartPolicy::Never,
            max_restarts: 3,
            duration_s: 1.0,
            ts: 0.1,
            check: "OK /sc/s.toml\n".into(),
        }
    }

    fn opts() -> Options {
        Options {
            scenario: "/sc/s.toml".into(),
            out: "/o".into(),
            prefix: "p".into(),
            quiet: true,
            bin_dir: "/b".into(),
        }
    }

    fn knobs(env: &[(&str, &str)]) -> Knobs {
        Knobs::from_env(|k| {
            env.iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        })
        .expect("knobs")
    }

    fn argv(p: &Plan, proc: Proc) -> Vec<String> {
        p.spec(proc)
            .expect("spec")
            .argv
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect()
    }

    const COMMON: [&str; 6] = ["--scenario", "/sc/s.toml", "--prefix", "p", "--out", "/o"];

    #[test]
    fn lockstep_runs_the_binaries_plainly() {
        let p = plan(
            &settings(RunMode::Lockstep, true, None),
            &opts(),
            &knobs(&[]),
            true,
        );
        assert_eq!(p.specs.len(), 3);
        let mut c = vec!["/b/controller"];
        c.extend(COMMON);
        assert_eq!(argv(&p, Proc::Controller), c);
        assert_eq!(argv(&p, Proc::LidarSim)[0], "/b/lidar-sim");
        assert_eq!(argv(&p, Proc::Plant)[0], "/b/plant-sim");
        assert_eq!(p.spec(Proc::Plant).unwrap().log, Path::new("/o/plant.log"));
        assert!(p.notes.is_empty());
    }

    #[test]
    fn realtime_wraps_and_knobs_override() {
        let s = settings(RunMode::Realtime, true, None);
        let p = plan(&s, &opts(), &knobs(&[]), true);
        assert_eq!(
            argv(&p, Proc::Plant)[..4],
            ["chrt", "-f", "30", "/b/plant-sim"]
        );
        assert_eq!(argv(&p, Proc::LidarSim)[..3], ["nice", "-n", "10"]);
        assert_eq!(argv(&p, Proc::Controller)[7..], ["--fifo", "20"]);
        let p = plan(&s, &opts(), &knobs(&[("CONTROLLER_ARGS", "")]), false);
        assert_eq!(argv(&p, Proc::Controller).len(), 7);
        assert_eq!(argv(&p, Proc::Plant)[0], "/b/plant-sim");
        assert!(p.notes[0].contains("SCHED_FIFO not permitted"));
        let p = plan(&s, &opts(), &knobs(&[("RT_SCHED", "0")]), true);
        assert_eq!(argv(&p, Proc::Plant)[0], "/b/plant-sim");
        assert_eq!(argv(&p, Proc::LidarSim)[0], "/b/lidar-sim");
        let p = plan(
            &settings(RunMode::Lockstep, false, None),
            &opts(),
            &knobs(&[("CONTROLLER_ARGS", "--cpu 0  --mlockall")]),
            true,
        );
        assert_eq!(
            argv(&p, Proc::Controller)[7..],
            ["--cpu", "0", "--mlockall"]
        );
        assert!(p.spec(Proc::LidarSim).is_none());
    }

    #[test]
    fn custom_plant_runs_in_the_scenario_folder() {
        let s = settings(
            RunMode::Lockstep,
            false,
            Some(&["python3", "plant.py", "--drag", "0.3"]),
        );
        let p = plan(&s, &opts(), &knobs(&[]), true);
        let mut want = vec!["python3", "plant.py", "--drag", "0.3"];
        want.extend(COMMON);
        assert_eq!(argv(&p, Proc::Plant), want);
        assert_eq!(
            p.spec(Proc::Plant).unwrap().cwd.as_deref(),
            Some(Path::new("/sc"))
        );
        assert!(p.notes[0].contains("custom plant: python3 plant.py"));
        let s = settings(RunMode::Lockstep, false, Some(&["./bin/plant"]));
        let p = plan(&s, &opts(), &knobs(&[]), true);
        assert_eq!(argv(&p, Proc::Plant)[0], "/sc/./bin/plant");
    }

    #[test]
    fn knobs_are_checked() {
        let k = knobs(&[]);
        assert!(k.rt_sched && k.controller_args.is_none());
        assert_eq!(k.report_timeout, Duration::from_secs(120));
        assert!(!knobs(&[("RT_SCHED", "0")]).rt_sched);
        assert!(knobs(&[("RT_SCHED", "")]).rt_sched);
        let bad = Knobs::from_env(|k| (k == REPORT_TIMEOUT_VAR).then(|| "-1".into()));
        assert!(bad.unwrap_err().contains("TMPC_REPORT_TIMEOUT_S = `-1`"));
        let env = child_env(|_| None, 7);
        assert!(env.contains(&(RUN_TOKEN_VAR.into(), "7".into())));
        assert!(env.contains(&("IOX2_LOG_LEVEL".into(), "Error".into())));
    }

    #[test]
    fn defaults_follow_the_scenario_name() {
        let sc = Path::new("/r/scenarios/ball_plate_t1.toml");
        assert_eq!(
            default_out(Path::new("/r"), sc),
            Path::new("/r/runs/ball_plate_t1")
        );
        assert_eq!(default_prefix(sc, 42), "tmpc/ball_plate_t1/42");
        assert_eq!(
            default_scenario(Path::new("/r")),
            Path::new("/r/scenarios/uav_cluttered.toml")
        );
    }
}
