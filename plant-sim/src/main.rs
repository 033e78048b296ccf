//! `plant-sim` — the simulated plant process (see `plant_sim::node::run`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use common::Scenario;
use common::token::RunToken;
use iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use plant_sim::node::{RunOptions, run};

/// Simulated plant (ball-on-plate, quadrotor or linear) publishing its state over iceoryx2.
///
/// Lockstep mode publishes state k and waits for the input answering k (deterministic,
/// faster than real time); realtime mode advances on a periodic timer and applies the
/// newest input. Writes `trajectory.csv` and `plant_summary.json` into the output folder
/// and exits 0 at the scenario's duration or on SIGINT/SIGTERM.
#[derive(Debug, Parser)]
#[command(name = "plant-sim", version, about, long_about)]
struct Cli {
    /// Scenario file (TOML).
    #[arg(long, value_name = "FILE")]
    scenario: PathBuf,
    /// Service prefix [default: tmpc/<scenario name>].
    #[arg(long, value_name = "P")]
    prefix: Option<String>,
    /// Output folder [default: the scenario's run.output_dir].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Validate the scenario, print `OK <scenario>` and exit without touching IPC.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let sc = match Scenario::load(&cli.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    // The run token: a malformed value is a configuration error, like a bad scenario.
    let token = match RunToken::from_env() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if cli.check {
        // Also build the truth model and simulator, which checks what the scenario validation does not.
        if let Err(e) = plant_sim::sim::Simulator::from_scenario(&sc) {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
        for w in sc.warnings() {
            eprintln!("warning: {w}");
        }
        // A closed stdout (`| head -1`) is not an error; any other write error is.
        if let Err(e) = common::console::println(&format!("OK {}", cli.scenario.display())) {
            eprintln!("error: stdout: {e}");
            return ExitCode::from(2);
        }
        return ExitCode::SUCCESS;
    }
    set_log_level_from_env_or(LogLevel::Warn);
    let mut opts = RunOptions::defaults(&sc);
    opts.token = token;
    if let Some(p) = cli.prefix {
        opts.prefix = p;
    }
    if let Some(o) = cli.out {
        opts.out_dir = o;
    }
    match run(&sc, &opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("plant-sim: {e}");
            ExitCode::FAILURE
        }
    }
}
