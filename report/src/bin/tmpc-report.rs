//! `tmpc-report`: writes `summary.json` and the pictures of a finished run (see the
//! `report` library). The supervisor calls it after all processes have exited,
//! passing their exit codes; the exit status is 0 if the run is ok, 1 if not, 2 on error
//! (including a `summary.json` that cannot be written). A closed stdout is not an error.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use common::record::write_atomic;
use report::summary::{ProcessStatus, Records, summarize_records};

/// Turn a finished run's records into summary.json and pictures.
///
/// Reads trajectory.csv, controller.csv and plant_summary.json from the run's output
/// dir and writes there summary.json (tracking error, arrival, collisions and clearance
/// against the true geometry, deadline misses, fallbacks, timing percentiles, process
/// exit codes; `ok` and its reasons) and trajectory.png, errors.png, inputs.png and
/// (with a sensor) obstacles.png, and run.mcap (the records for Foxglove). Prints the summary; exits 0 if the run is ok, 1 if
/// not, 2 on error (summary.json not written, with the file named).
///
/// ok: every process started and exited 0, the records reach the scenario's duration,
/// no deadline miss, no collision and nothing out of bounds (safe), and the target
/// reached if the scenario sets run.expect_arrival.
#[derive(Parser, Debug)]
#[command(name = "tmpc-report", version)]
struct Args {
    /// Scenario file of the run.
    #[arg(long)]
    scenario: PathBuf,
    /// Output dir of the run (holds trajectory.csv, controller.csv, ...).
    #[arg(long)]
    out: PathBuf,
    /// Process exit status as NAME=CODE, NAME#N=CODE for the N-th restarted instance, or
    /// NAME=never_started (repeatable).
    #[arg(long = "process", value_name = "NAME=CODE", value_parser = ProcessStatus::parse)]
    processes: Vec<ProcessStatus>,
    /// Skip the pictures.
    #[arg(long)]
    no_plots: bool,
    /// Skip run.mcap.
    #[arg(long)]
    no_mcap: bool,
}

fn run(a: Args) -> Result<bool> {
    let s = common::Scenario::load(&a.scenario)?;
    let rec = Records::read(&a.out);
    let mut summary = summarize_records(&s, &a.out, &a.processes, &rec)?;
    if !a.no_plots
        && let Err(e) = report::plots::write_plots(&s, &a.out, &rec.traj, &rec.ctrl)
    {
        summary.reasons.push(format!("pictures not written: {e:#}"));
    }
    if !a.no_mcap
        && let Err(e) = report::mcap::write_run_mcap(&s, &a.out, &rec)
    {
        summary.reasons.push(format!("run.mcap not written: {e:#}"));
    }
    let text = serde_json::to_string_pretty(&summary)? + "\n";
    write_atomic(&a.out.join("summary.json"), text.as_bytes())?;
    common::console::print(&text).context("write the summary to stdout")?;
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
