//! `tmpc-report`: writes `summary.json` and the pictures of a finished run (see the
//! `report` library). The supervisor calls it after all processes have exited,
//! passing their exit codes; the exit status is 0 if the run is ok, 1 if not, 2 on error.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use report::records::{read_controller, read_trajectory};
use report::summary::{ProcessStatus, summarize};

/// Turn a finished run's records into summary.json and pictures.
///
/// Reads trajectory.csv, controller.csv and plant_summary.json from the run's output
/// dir and writes there summary.json (tracking error, arrival, collisions and clearance
/// against the true geometry, deadline misses, fallbacks, timing percentiles, process
/// exit codes; `ok` and its reasons) and trajectory.png, errors.png, inputs.png and
/// (with a sensor) obstacles.png. Prints the summary; exits 0 if the run is ok, 1 if
/// not, 2 on error.
#[derive(Parser, Debug)]
#[command(name = "tmpc-report", version)]
struct Args {
    /// Scenario file of the run.
    #[arg(long)]
    scenario: PathBuf,
    /// Output dir of the run (holds trajectory.csv, controller.csv, ...).
    #[arg(long)]
    out: PathBuf,
    /// Process exit statuses as NAME=CODE or NAME=never_started (repeatable).
    #[arg(long = "process", value_parser = parse_proc)]
    processes: Vec<ProcessStatus>,
    /// Skip the pictures.
    #[arg(long)]
    no_plots: bool,
}

fn parse_proc(s: &str) -> Result<ProcessStatus, String> {
    let (name, code) = s
        .split_once('=')
        .ok_or_else(|| format!("expected NAME=CODE, got `{s}`"))?;
    let code = match code {
        "never_started" => None,
        c => Some(c.parse().map_err(|_| format!("bad exit code in `{s}`"))?),
    };
    Ok(ProcessStatus {
        name: name.to_string(),
        code,
    })
}

fn run(a: Args) -> Result<bool> {
    let s = common::Scenario::load(&a.scenario)?;
    let mut summary = summarize(&s, &a.out, &a.processes)?;
    if !a.no_plots {
        let traj = read_trajectory(&a.out.join("trajectory.csv")).unwrap_or_default();
        let ctrl = read_controller(&a.out.join("controller.csv")).unwrap_or_default();
        if let Err(e) = report::plots::write_plots(&s, &a.out, &traj, &ctrl) {
            summary.reasons.push(format!("pictures not written: {e:#}"));
        }
    }
    let path = a.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("write {}", path.display()))?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(summary.ok)
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("tmpc-report: {e:#}");
            ExitCode::from(2)
        }
    }
}
