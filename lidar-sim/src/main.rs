//! `lidar-sim` — the obstacle sensor process.
//!
//! `lidar-sim --scenario FILE [--prefix P] [--out DIR] [--check]` (protocol: `docs/plant-contract.md`).
//! All logic lives in the library ([`lidar_sim::node::run`]).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use common::Scenario;
use iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use lidar_sim::node::{RunOptions, run};

/// Lidar-like obstacle sensing on a map, publishing obstacle sets over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "lidar-sim", version, about)]
struct Cli {
    /// Scenario file (TOML).
    #[arg(long)]
    scenario: PathBuf,
    /// Service prefix; default `tmpc/<scenario name>`.
    #[arg(long)]
    prefix: Option<String>,
    /// Output directory; default the scenario's output dir.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Validate the scenario (and build the world), print `OK <scenario>` and exit.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    set_log_level_from_env_or(LogLevel::Warn);
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse();
    let scenario = match Scenario::load(&cli.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    if cli.check {
        return match check(&scenario) {
            // A closed stdout (`| head -1`) is not an error; any other write error is.
            Ok(()) => match common::console::println(&format!("OK {}", scenario.name())) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("stdout: {e}");
                    ExitCode::from(2)
                }
            },
            Err(e) => {
                eprintln!("{e:#}");
                ExitCode::from(2)
            }
        };
    }
    let token = match common::RunToken::from_env() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("lidar-sim: {e}");
            return ExitCode::from(2);
        }
    };
    let prefix = cli
        .prefix
        .unwrap_or_else(|| format!("tmpc/{}", scenario.name()));
    let opts = RunOptions {
        node_name: common::topics::node_name("lidar", &prefix),
        prefix,
        out_dir: cli.out.unwrap_or_else(|| scenario.output_dir()),
        token,
    };
    match run(&scenario, &opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `--check`: the scenario is already validated; also build the world from its map.
fn check(scenario: &Scenario) -> anyhow::Result<()> {
    let cfg = scenario
        .sensor
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("scenario `{}` has no [sensor] section", scenario.name()))?;
    let map = common::Map::load(&scenario.resolve(&cfg.map))?;
    lidar_sim::Sensor::from_config(&map, cfg, scenario.run.seed)?;
    Ok(())
}
